"""Seconds per pose-canonicalizer call, per method and point-subset count, against the geometric method.

    OMP_NUM_THREADS=1 python bench/bench_canon.py [--corpus ../shared/corpus] [--repeat 3] [--compare-model OLD.onnx]
        [--compare-geometric OLD.json]

Meshes: six corpus files of various sizes when ``--corpus`` holds them (duck, armadillo, office chair, Spot,
milk truck, ogre), else six procedural shapes (chair, car, sdf_quadruped, lamp, sofa, sdf_biped). Each is
canonicalized ``--repeat`` times by every variant (x4 with and without ``learned_mirror``'s mirror images, the
ensemble also without the ``open_base`` cue and without the ``origin_base`` cue; every call is given the file's
origin, as the funnel gives it),
interleaved (so machine noise hits all alike), in one process on one thread. Prints the median seconds per
call and the ratio to ``geometric``. ``--compare-model`` adds the learned x4 and ensemble x4 variants run with
another ONNX file (a previous export, say) to the same loop; ``--compare-geometric`` the geometric and ensemble x4
variants with another geometric weights file (``canonicalize.geometric_path``).
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from curation.canon.canonicalize import CanonicalizeConfig, make_canonicalizer  # noqa: E402

CORPUS = ["duck.glb", "armadillo.obj", "office_chair.obj", "spot.obj", "cesium_milk_truck.glb", "ogre.obj"]
SHAPES = ["chair", "car", "sdf_quadruped", "lamp", "sofa", "sdf_biped"]
# name -> (method, learned_subsets, learned_mirror, open_base, origin_base); "ensemble x4" is the funnel's default
VARIANTS = {"geometric": ("geometric", 1, False, True, True), "learned x1": ("learned", 1, True, True, True),
            "learned x4, no mirror": ("learned", 4, False, True, True), "learned x4": ("learned", 4, True, True, True),
            "ensemble x1": ("ensemble", 1, True, True, True), "ensemble x4, no mirror": ("ensemble", 4, False, True, True),
            "ensemble x4, no open base": ("ensemble", 4, True, False, True),
            "ensemble x4, no origin cue": ("ensemble", 4, True, True, False), "ensemble x4": ("ensemble", 4, True, True, True)}


def meshes(corpus: str):
    root = Path(corpus) if corpus else None
    if root is not None and all((root / n).is_file() for n in CORPUS):
        from curation.canon.training.evaluate import load_normalized
        return [(n, *load_normalized(root / n, origin=True)) for n in CORPUS]
    print(f"corpus files not found under {corpus!r}: timing procedural shapes instead")
    from curation.canon.training import procedural
    rng = np.random.default_rng(0)
    return [(n, *procedural.make_object(n, rng), np.zeros(3)) for n in SHAPES]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", default=str(Path(__file__).resolve().parents[2] / "shared" / "corpus"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--compare-model", default="", help="also time learned x4 / ensemble x4 with this ONNX file")
    ap.add_argument("--compare-geometric", default="", help="also time geometric / ensemble x4 with these weights")
    a = ap.parse_args(argv)
    canons = {k: make_canonicalizer(CanonicalizeConfig(enabled=True, method=m, learned_subsets=s, learned_mirror=mi,
                                                       open_base=ob, origin_base=og))
              for k, (m, s, mi, ob, og) in VARIANTS.items()}
    if a.compare_model:
        for m in ("learned", "ensemble"):
            canons[f"{m} x4, {Path(a.compare_model).name}"] = make_canonicalizer(
                CanonicalizeConfig(enabled=True, method=m, learned_subsets=4, model_path=a.compare_model))
    if a.compare_geometric:
        for m, s in (("geometric", 1), ("ensemble", 4)):
            canons[f"{m} x{s}, {Path(a.compare_geometric).name}"] = make_canonicalizer(
                CanonicalizeConfig(enabled=True, method=m, learned_subsets=s, geometric_path=a.compare_geometric))
    for c in canons.values():
        c.setup()
    times = {k: [] for k in canons}
    items = meshes(a.corpus)
    for _, v, f, origin in items:
        for rep in range(a.repeat):
            for k, c in canons.items():
                t0 = time.perf_counter()
                c(v, f, rep, origin=origin)
                times[k].append(time.perf_counter() - t0)
    base = float(np.median(times["geometric"]))
    print(f"{len(items)} meshes x {a.repeat} calls per variant")
    print("| variant | median s/call | ratio to geometric |")
    print("| --- | --- | --- |")
    for k, t in times.items():
        print(f"| {k} | {np.median(t):.3f} | {np.median(t) / base:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
