"""Benchmark: surface + SDF sampling (curation.mesh.sample) against the naive Open3D signed distance.

For each mesh (default: the corpus armadillo, 86K faces, and an 82K-face icosphere), normalized,
with UltraShape's default counts (1.9 M points, 1.3 M of them SDF queries), it times, interleaved
and repeated:

- ours:  ``sample_object`` end to end (draws, grid build, exact band, far field, signs);
- naive: the same draws plus ``RaycastingScene.compute_signed_distance`` on the same 1.3 M points
  (scene build included), i.e. what the step costs without curation.mesh.sdf.

It prints the medians, the ratio, the phase breakdown, and the far-field error of ours against the
exact distance on a subsample (plus the exact-band check). Run it niced on a shared machine:

    nice -n 10 python bench/bench_sampling.py --repeats 3
"""

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from curation.mesh.normalize import NormalizeConfig, normalize  # noqa: E402
from curation.mesh.sample import SampleConfig, sample_object  # noqa: E402
from curation.mesh.sdf import morton_order, signed_distance_naive  # noqa: E402
from schemas.samples import SDF_SETS, sdf_columns  # noqa: E402
from tests import meshes  # noqa: E402

CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "corpus"


def _load(name: str):
    if name == "armadillo":
        import trimesh
        path = CORPUS / "armadillo.obj"
        if not path.is_file():
            return None
        m = trimesh.load(path, force="mesh")
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
    elif name == "icosphere":
        v, f = meshes.icosphere(6)
    elif name == "box":
        v, f = meshes.box()
        for _ in range(6):
            v, f = meshes._subdivide(v, f)
    else:
        raise SystemExit(f"unknown mesh {name!r}: armadillo, icosphere, box")
    x, _, _, _ = normalize(v, NormalizeConfig())
    return x, np.asarray(f, np.int64)


def _sdf_points(samples: dict) -> tuple[np.ndarray, np.ndarray]:
    pts = np.concatenate([samples[sdf_columns(s)[0]] for s in SDF_SETS])
    val = np.concatenate([samples[sdf_columns(s)[1]] for s in SDF_SETS])
    return pts, val


def _errors(v, f, pts, ours, n_check: int, band: float, rng) -> str:
    idx = rng.choice(len(pts), min(n_check, len(pts)), replace=False)
    exact = signed_distance_naive(v, f, pts[idx])
    got = ours[idx]
    near = np.abs(exact) <= band
    over = np.abs(got[~near]) - np.abs(exact[~near])
    sign = np.mean(np.sign(got) == np.sign(exact))
    return (f"  check on {len(idx)} random SDF points: sign agreement {sign:.6f}; |d|<={band}: n={near.sum()} "
            f"max|err|={np.abs(got[near] - exact[near]).max():.2e}; far: n={len(over)} "
            f"overestimate mean={over.mean():.2e} p99={np.quantile(over, 0.99):.2e} max={over.max():.2e} "
            f"min={over.min():.1e}")


def bench_mesh(name: str, cfg: SampleConfig, repeats: int, n_check: int, naive_sorted: bool) -> None:
    mesh = _load(name)
    if mesh is None:
        print(f"{name}: corpus not found at {CORPUS}, skipped")
        return
    v, f = mesh
    ours_s, naive_s, naive_sdf_s = [], [], []
    for rep in range(repeats):
        t0 = time.perf_counter()
        samples, metrics = sample_object(v, f, cfg, seed=rep)
        ours_s.append(time.perf_counter() - t0)
        pts, values = _sdf_points(samples)
        t0 = time.perf_counter()
        signed_distance_naive(v, f, pts, n_threads=cfg.n_threads)
        naive_sdf_s.append(time.perf_counter() - t0)
        naive_s.append(naive_sdf_s[-1] + metrics["draw_s"])
        extra = ""
        if naive_sorted:                      # how much of the gain is only the Z-order of the queries
            order = morton_order(pts)
            t0 = time.perf_counter()
            signed_distance_naive(v, f, pts[order], n_threads=cfg.n_threads)
            extra = f", naive SDF on Z-ordered points {time.perf_counter() - t0:.2f} s"
        print(f"  rep {rep}: ours {ours_s[-1]:.2f} s, naive {naive_s[-1]:.2f} s "
              f"(its SDF {naive_sdf_s[-1]:.2f} s{extra})", flush=True)
    o, n = statistics.median(ours_s), statistics.median(naive_s)
    print(f"{name}: {len(f)} faces, {len(pts)} SDF points + {len(samples['surface_points'])} surface points")
    print(f"  median ours {o:.2f} s | naive {n:.2f} s (SDF alone {statistics.median(naive_sdf_s):.2f} s) "
          f"| speed-up {n / o:.2f}x")
    keys = ("draw_s", "sdf_build_s", "sdf_grid_s", "sdf_exact_s", "sdf_sign_s", "sdf_n_exact", "sdf_n_far",
            "sdf_far_bound_max", "sdf_far_bound_mean", "sdf_grid_step", "sdf_cover_samples")
    print("  last run: " + ", ".join(f"{k}={metrics[k]:.4g}" if isinstance(metrics[k], float) else f"{k}={metrics[k]}"
                                     for k in keys))
    print(_errors(v, f, pts, values, n_check, cfg.sdf_band, np.random.default_rng(0)), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--meshes", default="armadillo,icosphere", help="comma list: armadillo, icosphere, box")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--check", type=int, default=20000, help="SDF points checked against the exact distance")
    ap.add_argument("--threads", type=int, default=0, help="Open3D / k threads, 0 = all cores")
    ap.add_argument("--naive-sorted", action="store_true", help="also time the naive SDF on Z-ordered points")
    ap.add_argument("--resolution", type=int, default=SampleConfig().sdf_grid_resolution)
    args = ap.parse_args()
    cfg = SampleConfig(n_threads=args.threads, sdf_grid_resolution=args.resolution)
    for name in args.meshes.split(","):
        bench_mesh(name.strip(), cfg, args.repeats, args.check, args.naive_sorted)


if __name__ == "__main__":
    main()
