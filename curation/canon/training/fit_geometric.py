"""Fit the scores of the geometric canonicalizer; print (``--write``: store) the weights.

    python -m curation.canon.training.fit_geometric --per-category 15 --rotations 1 --seed 1 [--write]
    python -m curation.canon.training.fit_geometric --per-category 5 --folder DATA_DIR/sh3d_ply \
        --folder DATA_DIR/zeroad_static --folder DATA_DIR/megaglest --rotations 1 --axis-rotations 1 --up-only \
        --balance [--mlp 64 --epochs 60] --cache DIR [--weights-path OUT.json] [--write]

The up score is a conditional logit over the 6 axis ups of every candidate frame (features: ``up_features``;
target: the option nearest the true up), the front score one over the 4 fronts of the target up
(``front_features``), both with a small L2 penalty. With ``--mlp H`` the up score is an MLP instead
(``canonicalize.UpMLP``: two SiLU layers of H) of each up's features with their context (``features.up_context``:
the opposite up's features and the frame's mean), trained as the same conditional logit with torch (AdamW).

The examples are procedural shapes (``--per-category`` per category, 0 for none) and the training files
(``dataset.folder_split``) of each ``--folder`` of canonical meshes, each under ``--rotations`` uniformly random
turns and ``--axis-rotations`` quarter turns (seen with the file-axes frame, as ``dataset.example`` makes them).
``--up-only`` fits the up score alone and keeps the front weights of ``--weights-path`` (the real folders' fronts
are often undefined); ``--balance`` weighs every source (procedural, each folder) equally. The held-out tenth of
each folder is scored with the new and with the ``--weights-path`` weights (up accuracy: the option picked is
within 10 deg of the true up). ``--write`` stores the weights (linear ones to 3 decimals), the command and the
accuracies in ``--weights-path`` (default ``curation/models/canon_geometric.json``), where
``canonicalize.geometric_weights`` reads them.
"""

import argparse
import itertools
import json
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import cKDTree

from curation import constants as K
from curation.canon import features as cf
from curation.canon import canonicalize as cc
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
    nu = dataset.M_MAX * 6
    return (np.stack(up_x) if up_x else np.zeros((0, nu, cf.UP_FEATURES)),
            np.stack(up_m) if up_m else np.zeros((0, nu), bool), np.asarray(up_y, np.int64),
            np.stack(fr_x) if fr_x else np.zeros((0, 4, cf.FRONT_FEATURES)), np.asarray(fr_y, np.int64))


KEYS = ("ux", "um", "uy", "fx", "fy")


def source_features(meshes, rotations: int, axis_rotations: int, seed: int, cache: Path | None = None,
                    chunk: int = 16) -> dict[str, np.ndarray]:
    """The up / front examples (``KEYS``) of meshes (name, vertices, faces), each under ``rotations`` random and
    ``axis_rotations`` quarter turns; built ``chunk`` meshes at a time (the 4096-point frames of a few hundred
    examples fit in memory); read from / written to the ``cache`` npz when given."""
    if cache is not None and cache.is_file():
        with np.load(cache) as z:
            return {k: z[k] for k in KEYS}
    kw = {"keep_points": K.CANON_SAMPLE_POINTS, "with_normals": True}
    parts, it, i = [], iter(meshes), 0
    while batch := list(itertools.islice(it, chunk)):
        for n, axis in ((rotations, False), (axis_rotations, True)):
            if n:
                parts.append(_features(dataset.build(batch, n, seed + 7919 * i + int(axis), axis=axis, **kw)))
        i += 1
    parts = parts or [_features({"target": []})]
    out = {k: np.concatenate([p[j] for p in parts]) for j, k in enumerate(KEYS)}
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache, **out)
    return out


def fit_logit(x: np.ndarray, y: np.ndarray, mask: np.ndarray | None = None, l2: float = 1e-3,
              weight: np.ndarray | None = None) -> np.ndarray:
    """Conditional-logit weights (d,) for candidates x (e, c, d) with chosen index y (e,); mask (e, c) valid ones;
    ``weight`` (e,) per example (None: equal), normalized to mean 1."""
    off = np.where(mask, 0.0, -1e9) if mask is not None else np.zeros(x.shape[:2])
    wt = _mean_one(weight, len(y))

    def loss(w):
        s = x @ w + off
        s = s - s.max(1, keepdims=True)
        lse = np.log(np.exp(s).sum(1))
        pr = np.exp(s - lse[:, None])
        nll = (wt * (lse - s[np.arange(len(y)), y])).mean() + l2 * w @ w
        grad = (np.einsum("e,ec,ecd->d", wt, pr, x) - wt @ x[np.arange(len(y)), y]) / len(y) + 2 * l2 * w
        return nll, grad
    return minimize(loss, np.zeros(x.shape[2]), jac=True, method="L-BFGS-B").x


def _mean_one(weight: np.ndarray | None, n: int) -> np.ndarray:
    """Per-example weights (n,) scaled to mean 1 (None: all 1)."""
    return np.ones(n) if weight is None else np.asarray(weight, float) * n / np.sum(weight)


def context(x: np.ndarray) -> np.ndarray:
    """``features.up_context`` of every frame of up options x (e, M * 6, UP_FEATURES): (e, M * 6,
    UP_CONTEXT_FEATURES)."""
    frames = cf.up_context(x.reshape(len(x), -1, 6, cf.UP_FEATURES))
    return frames.reshape(len(x), x.shape[1], cf.UP_CONTEXT_FEATURES)


def fit_mlp(x: np.ndarray, y: np.ndarray, mask: np.ndarray, weight: np.ndarray | None = None, hidden: int = 64,
            epochs: int = 60, seed: int = 0, lr: float = 3e-3, weight_decay: float = 1e-2) -> cc.UpMLP:
    """An ``UpMLP`` (two SiLU layers of ``hidden``) trained as a conditional logit over the up options x (e, c,
    UP_FEATURES) with chosen y (e,) among the valid ones (mask), weighted per example; AdamW, batches of 256."""
    import torch

    torch.manual_seed(seed)
    xc = context(x)
    mean, std = xc[mask].mean(0), xc[mask].std(0) + 1e-6
    net = torch.nn.Sequential(torch.nn.Linear(cf.UP_CONTEXT_FEATURES, hidden), torch.nn.SiLU(),
                              torch.nn.Linear(hidden, hidden), torch.nn.SiLU(), torch.nn.Linear(hidden, 1))
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
    wt = _mean_one(weight, len(y))
    tx, tm = torch.tensor((xc - mean) / std, dtype=torch.float32), torch.tensor(mask)
    ty, tw = torch.tensor(y), torch.tensor(wt, dtype=torch.float32)
    for _ in range(epochs):
        perm = torch.randperm(len(y))
        for i in range(0, len(y), 256):
            b = perm[i:i + 256]
            s = net(tx[b]).squeeze(-1).masked_fill(~tm[b], -1e9)
            loss = (tw[b] * torch.nn.functional.cross_entropy(s, ty[b], reduction="none")).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    return cc.UpMLP(mean, std, [(m.weight.detach().double().numpy(), m.bias.detach().double().numpy()) for m in lin])


def up_scores(x: np.ndarray, up) -> np.ndarray:
    """Scores (e, c) of options x (e, c, d) under linear weights (d,) or, for up options, an ``UpMLP``."""
    if not isinstance(up, cc.UpMLP):
        return x @ up
    return up(x.reshape(len(x), -1, 6, cf.UP_FEATURES)).reshape(x.shape[:2])


def accuracy(x, y, w, mask=None) -> float:
    s = up_scores(x, w) + (np.where(mask, 0.0, -1e9) if mask is not None else 0.0)
    return float(np.mean(np.argmax(s, axis=1) == y))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-category", type=int, default=40, help="procedural shapes per category (0: none)")
    ap.add_argument("--folder", action="append", default=[], help="a folder of canonical meshes (its training files)")
    ap.add_argument("--rotations", type=int, default=2, help="random turns per shape")
    ap.add_argument("--axis-rotations", type=int, default=0, help="quarter turns per shape")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--warp", type=float, default=0.0, help="bend every other procedural shape up to this much")
    ap.add_argument("--up-only", action="store_true", help="fit the up weights; keep --weights-path's front weights")
    ap.add_argument("--balance", action="store_true", help="every source weighs the same in the fit")
    ap.add_argument("--mlp", type=int, default=0, help="> 0: the up score is an MLP with hidden layers this wide "
                    "(canon-geometric-mlp-v1), trained --epochs epochs (torch); else linear")
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--cache", default="", help="a folder for each source's examples (npz)")
    ap.add_argument("--write", action="store_true", help="store the weights in --weights-path")
    ap.add_argument("--weights-path", default=str(GEOMETRIC_WEIGHTS),
                    help="default: the shipped curation/models/canon_geometric.json, which the canonicalizer reads")
    a = ap.parse_args(argv)
    cache = Path(a.cache) if a.cache else None

    def cached(name):
        return cache / f"geo-{name}-n{K.CANON_SAMPLE_POINTS}.npz" if cache else None

    train, val = {}, {}
    rot = f"r{a.rotations}-a{a.axis_rotations}-s{a.seed}"
    if a.per_category:
        tag = f"procedural-{a.per_category}-w{a.warp}"
        train["procedural"] = source_features(dataset.procedural_meshes(a.per_category, a.seed, a.warp), a.rotations,
                                              a.axis_rotations, a.seed, cached(f"{tag}-{rot}"))
        val["procedural"] = source_features(dataset.procedural_meshes(max(4, a.per_category // 4), a.seed + 1000,
                                                                      a.warp), 1, min(1, a.axis_rotations),
                                            a.seed + 1000, cached(f"{tag}-val-s{a.seed + 1000}"))
    for folder in a.folder:
        name = Path(folder).name
        train[name] = source_features(dataset.folder_meshes(folder, "train"), a.rotations, a.axis_rotations, a.seed,
                                      cached(f"{name}-train-{rot}"))
        val[name] = source_features(dataset.folder_meshes(folder, "val"), 1, 1, a.seed + 1000,
                                    cached(f"{name}-val-s{a.seed + 1000}"))
    if not train:
        raise SystemExit("no examples: give --per-category > 0 or a --folder")
    ux, um, uy = (np.concatenate([t[k] for t in train.values()]) for k in ("ux", "um", "uy"))
    wt = np.concatenate([np.full(len(t["uy"]), 1.0 / max(1, len(t["uy"])) if a.balance else 1.0)
                         for t in train.values()])
    w_up = fit_mlp(ux, uy, um, wt, a.mlp, a.epochs, a.seed) if a.mlp else fit_logit(ux, uy, um, weight=wt)
    base_up, base_fr = (np.asarray(w) for w in cc.geometric_weights(Path(a.weights_path)))
    if a.up_only:
        w_fr = base_fr
    else:
        fx, fy = (np.concatenate([t[k] for t in train.values()]) for k in ("fx", "fy"))
        w_fr = fit_logit(fx, fy)
    acc = {"up_train": accuracy(ux, uy, w_up, um)}
    print(f"examples: train {dict((k, len(t['uy'])) for k, t in train.items())}, "
          f"held out {dict((k, len(t['uy'])) for k, t in val.items())}")
    print(f"up accuracy (option within 10 deg picked), train {acc['up_train']:.3f}")
    for name, t in val.items():
        if len(t["uy"]):
            acc[f"up_val_{name}"] = accuracy(t["ux"], t["uy"], w_up, t["um"])
            print(f"  held out {name} ({len(t['uy'])}): {acc[f'up_val_{name}']:.3f} "
                  f"(the weights of {a.weights_path}: {accuracy(t['ux'], t['uy'], base_up, t['um']):.3f})")
        if not a.up_only and len(t["fy"]):
            acc[f"front_val_{name}"] = accuracy(t["fx"], t["fy"], w_fr)
    command = ("python -m curation.canon.training.fit_geometric "
               f"--per-category {a.per_category} --rotations {a.rotations} --seed {a.seed}"
               + (f" --warp {a.warp}" if a.warp else "")
               + (f" --axis-rotations {a.axis_rotations}" if a.axis_rotations else "")
               + "".join(f" --folder {f}" for f in a.folder) + (" --up-only" if a.up_only else "")
               + (" --balance" if a.balance else "") + (f" --mlp {a.mlp} --epochs {a.epochs}" if a.mlp else ""))
    data = ", ".join(f"{k} ({len(t['uy'])} examples)" for k, t in train.items())
    meta = weights_record(w_up, w_fr, command, len(uy), sum(len(t["uy"]) for t in val.values()), acc, data)
    if "up_weights" in meta:
        print("up_weights =", meta["up_weights"])
    print("front_weights =", meta["front_weights"])
    if a.write:
        write_weights(a.weights_path, meta)
        print(f"wrote {a.weights_path}")


def weights_record(w_up, w_fr, command: str, n_train: int, n_val: int, acc: dict,
                   data: str = "procedural shapes") -> dict:
    """The JSON ``canonicalize.geometric_weights`` reads: the weights (linear ones to 3 decimals, an ``UpMLP``'s
    exactly) and how they were fitted."""
    fit = {"command": command, "data": data + " (never a test set of the protocol)",
           "examples": {"train": n_train, "val": n_val}, **{k: round(v, 4) for k, v in acc.items()}}
    front = [round(float(w), 3) for w in w_fr]
    if isinstance(w_up, cc.UpMLP):
        return {"format": cc.GEOMETRIC_MLP_FORMAT,
                "about": "the geometric canonicalizer's scores: an up's score is curation.canon.canonicalize.UpMLP "
                         "(up_mlp) of curation.canon.features.up_context of the frame's up_features, a front's (given "
                         "its up) front_features @ front_weights (curation.canon.canonicalize.geometric_scores; "
                         "methods geometric and ensemble)",
                "up_mlp": {"mean": w_up.mean.tolist(), "std": w_up.std.tolist(),
                           "layers": [[w.tolist(), b.tolist()] for w, b in w_up.layers]},
                "front_weights": front, "fit": fit}
    return {"format": GEOMETRIC_FORMAT,
            "about": "the geometric canonicalizer's linear scores: an up's score is "
                     "curation.canon.features.up_features (columns) @ up_weights, a front's (given its up) "
                     "front_features @ front_weights (curation.canon.canonicalize.geometric_scores; methods geometric "
                     "and ensemble)",
            "up_weights": [round(float(w), 3) for w in w_up], "front_weights": front, "fit": fit}


def write_weights(path, meta: dict) -> None:
    """Write a weights record as indented JSON with each array of an MLP on one line (a short diff per refit)."""
    mlp = meta.get("up_mlp")
    text = json.dumps({**meta, "up_mlp": "@MLP@"} if mlp else meta, indent=1)
    if mlp:
        rows = ([f'  "mean": {json.dumps(mlp["mean"])}', f'  "std": {json.dumps(mlp["std"])}', '  "layers": [']
                + [f"   [{json.dumps(w)}, {json.dumps(b)}]" + ("," if i < len(mlp["layers"]) - 1 else "")
                   for i, (w, b) in enumerate(mlp["layers"])] + ["  ]"])
        text = text.replace('"@MLP@"', "{\n" + ",\n".join(rows[:3]) + "\n" + "\n".join(rows[3:]) + "\n }")
    Path(path).write_text(text + "\n")


if __name__ == "__main__":
    main()
