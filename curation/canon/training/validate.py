"""Procedural validation of the canonicalizers: the corpus evaluation's metrics on held-out procedural shapes.

    python -m curation.canon.training.validate --per-category 2 --n-rot 2 --seed 20000 \
        --methods geometric,learned,ensemble [--model-path M.onnx|SET.json] [--json OUT]

Shapes are drawn from ``procedural`` with a seed no training run uses (training: 0, validation inside
``train.py``: seed + 10000; here 20000 by default), warped and augmented like the training data, then
scored exactly like ``curation.canon.training.evaluate`` scores the corpus (the whole canonicalizer, rest prior,
snapping and symmetric front included): ``--n-rot`` axis-aligned and as many uniformly random rotations
each; up within 10 deg, pose = up and front within 15 deg, over the categories that have a front.

``--folder DIR`` scores the held-out tenth of a folder of real canonical meshes instead (the files
``dataset.folder_split`` keeps out of training, e.g. the Sweet Home 3D meshes of ``curation.canon.training.sh3d``);
``--split train --every 8`` scores every eighth training file instead (the gap to the held-out figure is what the
model memorises); ``--split all`` every file, for a folder that is held out as a whole (the CGAL figures and
animals of ``curation.canon.training.cgal``). A folder's ``poses.json`` may list files with no front (``"no_front"``):
they count for up only.
"""

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np

from curation.canon.training import evaluate as canon_eval
from curation.canon.training import dataset, procedural

NO_FRONT = {"lamp", "bottle", "tree", "round_table", "sdf_vase"}     # turned about up they look the same


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="canonicalizer accuracy on held-out procedural shapes")
    ap.add_argument("--per-category", type=int, default=2)
    ap.add_argument("--n-rot", type=int, default=2)
    ap.add_argument("--seed", type=int, default=20_000)
    ap.add_argument("--warp", type=float, default=0.08)
    ap.add_argument("--methods", default="geometric,learned,ensemble")
    ap.add_argument("--categories", default="", help="comma-separated subset of procedural.CATEGORIES ('' = all)")
    ap.add_argument("--folder", default="", help="score the held-out files (dataset.folder_split 'val') of this "
                    "folder of canonical meshes instead of procedural shapes (front +Z, except the no_front of its poses.json)")
    ap.add_argument("--max-files", type=int, default=0, help="with --folder: at most this many files (0 = all)")
    ap.add_argument("--split", default="val", choices=("val", "train", "all"),
                    help="with --folder: the held-out files (default), the training ones (how much a model memorises) "
                    "or all (a folder held out as a whole)")
    ap.add_argument("--every", type=int, default=1, help="with --folder: every k-th file of the split")
    canon_eval.add_canonicalizer_args(ap)
    ap.add_argument("--repair", type=int, default=0,
                    help="repair each rotated copy at this resolution first, as the funnel does (0 = raw mesh)")
    ap.add_argument("--json", default="")
    a = ap.parse_args(argv)
    methods = [m for m in a.methods.split(",") if m]
    canons = canon_eval.canonicalizers(methods, a)
    cats = [c for c in a.categories.split(",") if c] or list(procedural.CATEGORIES)
    rng = np.random.default_rng(a.seed)
    rows, j = [], 0
    if a.folder:
        no_front = dataset.folder_no_front(a.folder)
        files = itertools.islice(dataset.folder_meshes(a.folder, a.split, origins=True), 0, None, max(1, a.every))
        for j, (name, v, f, o) in enumerate(files):
            if a.max_files and j >= a.max_files:
                break
            front = None if name in no_front else (0, 0, 1)
            rows += canon_eval.evaluate_asset(name, v, f, front, canons, a.n_rot, a.seed + j, a.repair, a.sample_seed,
                                              o)
    else:
        for i in range(a.per_category):
            for cat in cats:
                v, f = procedural.make_object(cat, rng, warp=a.warp if i % 2 else 0.0, augment=True)
                front = None if cat in NO_FRONT else (0, 0, 1)
                rows += canon_eval.evaluate_asset(cat, v, f, front, canons, a.n_rot, a.seed + j, a.repair, a.sample_seed)
                j += 1
    summary = canon_eval.summarize(rows, methods)
    print(canon_eval.format_table(summary))
    print()
    print(canon_eval.per_asset_table(rows, methods))
    if a.json:
        Path(a.json).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
