"""Fit the ensemble's two weights (geometric, learned) on held-out real canonical meshes.

    python -m curation.canon.training.fit_ensemble --folder DIR [--folder DIR2:all] [--n-rot 2] [--seed 30000]
        [--model-path M.onnx|SET.json] [--geometric-path W.json]

The meshes are the held-out tenth of each ``DIR`` (``dataset.folder_split`` 'val', never trained on; ``DIR:all``:
every file of a folder held out as a whole, whose ``poses.json`` may name files with no front), each under
``--n-rot`` axis-aligned and as many uniformly random rotations. For every case the canonicalizer's option
terms are computed once (``Canonicalizer.score_terms``); each grid point (w_geometric, w_learned) is then
scored by the accuracy of its best option (up within 10 deg; pose: and the front, taken as the canonicalizer
takes it with ``ensemble_front: learned`` -- the learned term's best option sharing that up -- within 15 deg),
before the up snap and the symmetric front, which are the same for every weight. Prints the grid and the best
weights (objective: up accuracy + pose accuracy; with several ``--folder``, their mean over the folders, each
folder weighing the same whatever its size); ``--write`` stores them in the model's JSON (a model set's
own JSON for a set), where the canonicalizer reads them (config ``canonicalize.ensemble_weights: []``). The evaluation corpus is not used.
"""

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np

from curation import constants as K
from curation.canon.training import evaluate as canon_eval
from curation.canon.canonicalize import DEFAULT_MODEL, CanonicalizeConfig, make_canonicalizer, option_rotations
from curation.canon.training import dataset

GRID = (0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0)


def cases(folder: str, canon, n_rot: int, seed: int, max_files: int, split: str = "val"):
    """Yield (terms, up_ok (M, 24) bool, front_ok (M, 24) bool or None: no front) per held-out mesh and rotation."""
    no_front = dataset.folder_no_front(folder)
    for j, (name, v, f, origin) in enumerate(dataset.folder_meshes(folder, split, origins=True)):
        if max_files and j >= max_files:
            break
        rng = np.random.default_rng(seed + j)
        a = canon_eval.true_rotation((0, 0, 1))
        for i, (_, rt) in enumerate(canon_eval.test_rotations(n_rot, rng)):
            vr, o = canon_eval.turned_case(v, rt, origin)
            r_true = a @ rt.T
            terms = canon.score_terms(vr, f, (seed + j) * 1000 + i, o)
            opts = option_rotations(terms["frames"])
            up_ok = opts[:, :, 1] @ r_true[1] >= np.cos(np.radians(canon_eval.UP_TOL_DEG))
            front_ok = opts[:, :, 2] @ r_true[2] >= np.cos(np.radians(canon_eval.FRONT_TOL_DEG))
            terms["ups"] = opts[:, :, 1].reshape(-1, 3)
            yield terms, up_ok, (None if name in no_front else front_ok)


def score_grid(rows, grid=GRID, front: str = "learned") -> list[dict]:
    """Accuracy per weight pair; rows: (terms, up_ok (M, 24), front_ok (M, 24) or None). The front is the best
    option sharing the chosen up (10 deg) by the learned term (``front="learned"``, as ``ensemble_front``) or by
    the combined score; pose is over the rows with a front."""
    out = []
    cos_same = np.cos(np.radians(K.CANON_SAME_UP_DEG))
    for wg, wl in itertools.product(grid, grid):
        if wg == wl == 0.0:
            continue
        up = pose = 0
        n_front = max(1, sum(fo is not None for _, _, fo in rows))
        for t, up_ok, front_ok in rows:
            s = (wg * t["geometric"] + wl * t["learned"] + t.get("rest", 0.0) + t.get("origin", 0.0)).ravel()
            k = int(np.argmax(s))
            ok_up = bool(up_ok.ravel()[k])
            same = np.flatnonzero(t["ups"] @ t["ups"][k] > cos_same) if "ups" in t else np.array([k])
            by = t["learned"].ravel() if front == "learned" else s
            kf = int(same[np.argmax(by[same])])
            up += ok_up
            pose += ok_up and front_ok is not None and bool(front_ok.ravel()[kf])
        out.append({"w_geometric": wg, "w_learned": wl, "up": up / len(rows), "pose": pose / n_front,
                    "cases": len(rows)})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="fit the ensemble weights on held-out real canonical meshes")
    ap.add_argument("--folder", action="append", required=True,
                    help="DIR (its held-out tenth) or DIR:all (every file); repeatable: the objective is the mean over folders")
    ap.add_argument("--n-rot", type=int, default=2)
    ap.add_argument("--seed", type=int, default=30_000)
    ap.add_argument("--max-files", type=int, default=0)
    ap.add_argument("--model-path", default="")
    ap.add_argument("--geometric-path", default="", help="the geometric scores' weights ('' = shipped)")
    ap.add_argument("--write", action="store_true", help="store the best weights in the model's (or model set's) JSON "
                    "(``ensemble_weights``, read by the canonicalizer when the config leaves them empty)")
    a = ap.parse_args(argv)
    canon = make_canonicalizer(CanonicalizeConfig(enabled=True, method="ensemble", model_path=a.model_path,
                                                  geometric_path=a.geometric_path, ensemble_weights=(1.0, 1.0)))
    canon.setup()
    per_folder = []
    for spec in a.folder:
        folder, _, split = spec.rpartition(":") if spec.endswith(":all") else (spec, "", "val")
        per_folder.append(score_grid(list(cases(folder, canon, a.n_rot, a.seed, a.max_files, split))))
    grid = [{**g, "up": float(np.mean([pf[i]["up"] for pf in per_folder])),
             "pose": float(np.mean([pf[i]["pose"] for pf in per_folder])),
             "folders": [(pf[i]["up"], pf[i]["pose"]) for pf in per_folder]} for i, g in enumerate(per_folder[0])]
    n_cases = sum(pf[0]["cases"] for pf in per_folder)
    for g in sorted(grid, key=lambda g: -(g["up"] + g["pose"]))[:12]:
        each = "; ".join(f"{u:.3f} / {p:.3f}" for u, p in g["folders"]) if len(per_folder) > 1 else ""
        print(f"w_geometric {g['w_geometric']:.2f} w_learned {g['w_learned']:.2f}: up {g['up']:.3f} pose {g['pose']:.3f}"
              + (f"  (per folder up / pose: {each})" if each else ""))
    eq = next(g for g in grid if g["w_geometric"] == g["w_learned"] == 1.0)
    print(f"(1, 1): up {eq['up']:.3f} pose {eq['pose']:.3f}; {n_cases} cases")
    if a.write:
        best = max(grid, key=lambda g: g["up"] + g["pose"])
        path = Path(a.model_path or DEFAULT_MODEL).with_suffix(".json")
        meta = json.loads(path.read_text())
        meta["ensemble_weights"] = [best["w_geometric"], best["w_learned"]]
        meta["ensemble_fit"] = {"command": "python -m curation.canon.training.fit_ensemble " + " ".join(argv or sys.argv[1:]),
                                "cases": n_cases, "up": round(best["up"], 4), "pose": round(best["pose"], 4),
                                "up_at_1_1": round(eq["up"], 4), "pose_at_1_1": round(eq["pose"], 4),
                                **({"per_folder": {spec: [round(u, 4), round(p, 4)] for spec, (u, p)
                                                   in zip(a.folder, best["folders"])}} if len(a.folder) > 1 else {})}
        path.write_text(json.dumps(meta, indent=1) + "\n")
        print(f"wrote ensemble_weights {meta['ensemble_weights']} to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
