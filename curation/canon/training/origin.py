"""How much the file's origin says about its up: the measurement behind ``CANON_ORIGIN_WEIGHT``.

    python -m curation.canon.training.origin --folder DIR [--folder DIR ...] [--split train]

Modelling tools and game engines put an object's pivot at the middle of its base, and exporters keep it: a file
turned by its exporter (a +Z-up export) or posed on its side keeps its origin at its base along its true up.
``features.origin_base`` marks the ups under which the origin is there. For each folder of canonical meshes
(+Y up, as the converters of this package write them, origins as their authors left them: no converter moves
them) this counts how often the cue marks the true up (+Y) and how often a wrong axis up (the other five), and
prints the weight the canonicalizer adds to a marked option: the log-likelihood ratio of the cue being there
minus that of it being absent, pooled over the folders with each folder weighed equally (so the largest source
does not set it alone). Read it on training files only (``--split train``, the default).
"""

import argparse
import math
from pathlib import Path

import numpy as np
import trimesh

from curation import constants as K
from curation.canon import features as cf
from curation.canon.training import dataset

TRUE_UP = 2                      # +y among the ups +x, -x, +y, -y, +z, -z (features.rotations_24 order)


def folder_cues(folder: str, split: str = "train") -> np.ndarray:
    """(files, 6) bool: the cue under each axis up of every mesh of ``folder`` (``dataset.folder_split``)."""
    out = []
    for path in sorted(Path(folder).rglob("*")):
        if path.suffix.lower() not in K.MESH_EXTENSIONS or (split != "all" and dataset.folder_split(path.name) != split):
            continue
        m = trimesh.load(str(path), force="mesh", process=False)
        if not len(getattr(m, "faces", [])):
            continue
        out.append(cf.origin_base(np.asarray(m.vertices, float), np.zeros(3), np.eye(3)[None])[0, ::4])
    return np.array(out, bool).reshape(-1, 6)


def rates(cues: np.ndarray) -> tuple[float, float]:
    """(P(cue | true up), P(cue | a wrong axis up)) of folder_cues' rows."""
    wrong = np.delete(cues, TRUE_UP, axis=1)
    return float(cues[:, TRUE_UP].mean()), float(wrong.mean())


def weight(pairs: list[tuple[float, float]]) -> float:
    """The log-score a marked option gains over an unmarked one, from the folders' (P(true), P(wrong)) pooled
    with equal weights: ln(pt / pw) - ln((1 - pt) / (1 - pw))."""
    pt, pw = np.mean(pairs, axis=0)
    return math.log(pt / pw) - math.log((1 - pt) / (1 - pw))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--folder", action="append", required=True, help="a folder of canonical (+Y up) meshes")
    ap.add_argument("--split", default="train", choices=("train", "val", "all"))
    a = ap.parse_args(argv)
    pairs = []
    print("| folder | files | P(cue, true up) | P(cue, wrong up) |\n| --- | --- | --- | --- |")
    for folder in a.folder:
        cues = folder_cues(folder, a.split)
        if not len(cues):
            raise SystemExit(f"{folder}: no mesh of split {a.split}")
        pairs.append(rates(cues))
        print(f"| {Path(folder).name} | {len(cues)} | {pairs[-1][0]:.3f} | {pairs[-1][1]:.4f} |")
    pt, pw = np.mean(pairs, axis=0)
    print(f"pooled (folders weighed equally): P(true) {pt:.3f}, P(wrong) {pw:.4f}; weight {weight(pairs):.2f} "
          f"(CANON_ORIGIN_WEIGHT = {K.CANON_ORIGIN_WEIGHT})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
