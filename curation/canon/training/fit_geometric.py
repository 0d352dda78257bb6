"""Fit the linear scores of the geometric canonicalizer on procedural shapes; print (``--write``: store) the weights.

    python -m curation.canon.training.fit_geometric --per-category 15 --rotations 1 --seed 1 [--write]

The up score is a conditional logit over the 6 axis ups of every candidate frame (features:
``up_features``; target: the option nearest the true up), the front score one over the 4 fronts of the
target up (``front_features``), both with a small
L2 penalty. ``--write`` stores the weights (3 decimals), the command and the accuracies in
``--weights-path`` (default ``curation/models/canon_geometric.json``), where ``canonicalize.geometric_weights`` reads them.
"""

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import cKDTree

from curation import constants as K
from curation.canon import features as cf
from curation.canon.canonicalize import GEOMETRIC_FORMAT, GEOMETRIC_WEIGHTS
from curation.canon.training import dataset


def _features(data: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Up options (e, M*6, d) with a validity mask (e, M*6) and targets (e,); front options (e', 4, d'), targets."""
    up_x, up_m, up_y, fr_x, fr_y = [], [], [], [], []
    for ex in range(len(data["target"])):
        feats, fronts = [], []
        for m in range(dataset.M_MAX):
            if not data["mask"][ex, m]:
                feats.append(np.zeros((6, cf.UP_FEATURES)))
                fronts.append(None)
                continue
            p, n = data["framed"][ex, m].astype(float), data["normals"][ex, m].astype(float)
            sub = p[:: max(1, len(p) // 2048)]
            sym = cf.symmetry_residuals(sub, cKDTree(sub))
            feats.append(cf.up_features(p, n, sym))
            fronts.append((p, sym))
        up_err = data["up_err"][ex].ravel()
        best = int(np.argmin(up_err))
        if up_err[best] > 10.0:
            continue
        up_x.append(np.concatenate(feats))
        up_m.append(np.repeat(data["mask"][ex], 6))
        up_y.append(best)
        m, u = divmod(best, 6)
        ferr = data["front_err"][ex, m, 4 * u: 4 * u + 4]
        if ferr.min() <= 15.0:
            up = np.eye(3)[u // 2] * (1 if u % 2 == 0 else -1)
            fr_x.append(cf.front_features(fronts[m][0], up, fronts[m][1]))
            fr_y.append(int(np.argmin(ferr)))
    return np.stack(up_x), np.stack(up_m), np.asarray(up_y), np.stack(fr_x), np.asarray(fr_y)


def fit_logit(x: np.ndarray, y: np.ndarray, mask: np.ndarray | None = None, l2: float = 1e-3) -> np.ndarray:
    """Conditional-logit weights (d,) for candidates x (e, c, d) with chosen index y (e,); mask (e, c) valid ones."""
    off = np.where(mask, 0.0, -1e9) if mask is not None else np.zeros(x.shape[:2])

    def loss(w):
        s = x @ w + off
        s = s - s.max(1, keepdims=True)
        lse = np.log(np.exp(s).sum(1))
        pr = np.exp(s - lse[:, None])
        nll = (lse - s[np.arange(len(y)), y]).mean() + l2 * w @ w
        grad = (np.einsum("ec,ecd->d", pr, x) - x[np.arange(len(y)), y].sum(0)) / len(y) + 2 * l2 * w
        return nll, grad
    return minimize(loss, np.zeros(x.shape[2]), jac=True, method="L-BFGS-B").x


def accuracy(x, y, w, mask=None) -> float:
    s = x @ w + (np.where(mask, 0.0, -1e9) if mask is not None else 0.0)
    return float(np.mean(np.argmax(s, axis=1) == y))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-category", type=int, default=40)
    ap.add_argument("--rotations", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--warp", type=float, default=0.0, help="bend every other procedural shape up to this much")
    ap.add_argument("--write", action="store_true", help="store the weights in --weights-path")
    ap.add_argument("--weights-path", default=str(GEOMETRIC_WEIGHTS),
                    help="default: the shipped curation/models/canon_geometric.json, which the canonicalizer reads")
    a = ap.parse_args(argv)
    kw = {"keep_points": K.CANON_SAMPLE_POINTS, "with_normals": True}
    train = dataset.build(dataset.procedural_meshes(a.per_category, a.seed, a.warp), a.rotations, a.seed, **kw)
    val = dataset.build(dataset.procedural_meshes(max(4, a.per_category // 4), a.seed + 1000, a.warp), 1, a.seed + 1000, **kw)
    ux, um, uy, fx, fy = _features(train)
    vux, vum, vuy, vfx, vfy = _features(val)
    w_up, w_fr = fit_logit(ux, uy, um), fit_logit(fx, fy)
    acc = {"up_train": accuracy(ux, uy, w_up, um), "up_val": accuracy(vux, vuy, w_up, vum),
           "front_train": accuracy(fx, fy, w_fr), "front_val": accuracy(vfx, vfy, w_fr)}
    print(f"examples train={len(uy)} val={len(vuy)}")
    print(f"up accuracy (option within 10 deg picked) train={acc['up_train']:.3f} val={acc['up_val']:.3f}")
    print(f"front|up accuracy train={acc['front_train']:.3f} val={acc['front_val']:.3f}")
    command = (f"python -m curation.canon.training.fit_geometric --per-category {a.per_category} "
               f"--rotations {a.rotations} --seed {a.seed}" + (f" --warp {a.warp}" if a.warp else ""))
    meta = weights_record(w_up, w_fr, command, len(uy), len(vuy), acc)
    print("up_weights =", meta["up_weights"])
    print("front_weights =", meta["front_weights"])
    if a.write:
        Path(a.weights_path).write_text(json.dumps(meta, indent=1) + "\n")
        print(f"wrote {a.weights_path}")


def weights_record(w_up, w_fr, command: str, n_train: int, n_val: int, acc: dict) -> dict:
    """The JSON ``canonicalize.geometric_weights`` reads: the weights (3 decimals) and how they were fitted."""
    return {"format": GEOMETRIC_FORMAT,
            "about": "the geometric canonicalizer's linear scores: an up's score is curation.canon.features.up_features "
                     "(columns) @ up_weights, a front's (given its up) front_features @ front_weights "
                     "(curation.canon.canonicalize.geometric_scores; methods geometric and ensemble)",
            "up_weights": [round(float(w), 3) for w in w_up],
            "front_weights": [round(float(w), 3) for w in w_fr],
            "fit": {"command": command,
                    "data": "procedural shapes (never the evaluation corpus)",
                    "examples": {"train": n_train, "val": n_val}, **{k: round(v, 4) for k, v in acc.items()}}}


if __name__ == "__main__":
    main()
