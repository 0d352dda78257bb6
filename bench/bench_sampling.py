"""Benchmark: surface + SDF sampling (curation.sampling.sample) against the naive Open3D signed distance.

For each mesh (default: the corpus armadillo, 86K faces, and an 82K-face icosphere), normalized,
with UltraShape's default counts (1.9 M points, 1.3 M of them SDF queries), it times, interleaved
and repeated, on the same number of threads (``--threads``, default 1, the funnel's):

- ours:  ``sample_object`` end to end (draws, tree + grid build, exact band, far field, signs);
- naive: the same draws plus ``RaycastingScene.compute_signed_distance`` on the same 1.3 M points
  (scene build included), i.e. what the step costs without curation.sampling.sdf.

It prints the medians of CPU seconds (process time: the fair figure on a shared machine) and wall
seconds, the ratios, the phase breakdown of ours, and the far-field error of ours against the exact
distance on a subsample (plus the exact-band check). The timed runs follow a warm-up call, so they
exclude numba's one-off load of its compiled kernels; ``--cold`` also times the first call in fresh
processes, with an empty kernel cache (compile) and with the cache on disk. Run it niced:

    OMP_NUM_THREADS=1 nice -n 10 python bench/bench_sampling.py --repeats 3 --cold
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from curation.geometry.normalize import NormalizeConfig, normalize  # noqa: E402
from curation.sampling.sample import SampleConfig, _Surface, sample_object, sample_surface  # noqa: E402
from curation.sampling.sdf import morton_order, signed_distance_naive  # noqa: E402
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


def _timed(fn):
    c, w = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c, time.perf_counter() - w


def bench_mesh(name: str, cfg: SampleConfig, repeats: int, n_check: int, naive_sorted: bool) -> None:
    mesh = _load(name)
    if mesh is None:
        print(f"{name}: corpus not found at {CORPUS}, skipped")
        return
    v, f = mesh
    sample_object(v, f, cfg, seed=10_000)                    # warm-up: numba loads its compiled kernels
    ours_c, ours_w, naive_c, naive_w = [], [], [], []
    for rep in range(repeats):
        (samples, metrics), c, w = _timed(lambda: sample_object(v, f, cfg, seed=rep))
        ours_c.append(c)
        ours_w.append(w)
        pts, values = _sdf_points(samples)
        _, c, w = _timed(lambda: signed_distance_naive(v, f, pts, n_threads=cfg.n_threads))
        naive_c.append(c + metrics["draw_s"])                 # + the same draws (their time in ours)
        naive_w.append(w + metrics["draw_s"])
        extra = ""
        if naive_sorted:                      # how much of the gain is only the Z-order of the queries
            order = morton_order(pts)
            _, c, _ = _timed(lambda: signed_distance_naive(v, f, pts[order], n_threads=cfg.n_threads))
            extra = f", naive SDF on Z-ordered points {c:.2f} CPU-s"
        print(f"  rep {rep}: ours {ours_c[-1]:.2f} CPU-s ({ours_w[-1]:.2f} s wall), naive {naive_c[-1]:.2f} CPU-s "
              f"({naive_w[-1]:.2f} s wall){extra}", flush=True)
    oc, nc = statistics.median(ours_c), statistics.median(naive_c)
    ow, nw = statistics.median(ours_w), statistics.median(naive_w)
    print(f"{name}: {len(f)} faces, {len(pts)} SDF points + {len(samples['surface_points'])} surface points, "
          f"{cfg.n_threads} thread(s) both sides")
    print(f"  median of {repeats}: ours {oc:.2f} CPU-s | naive {nc:.2f} CPU-s | speed-up {nc / oc:.2f}x  "
          f"(wall: ours {ow:.2f} s | naive {nw:.2f} s | {nw / ow:.2f}x)")
    phases = ("draw_s", "sdf_build_s", "sdf_grid_s", "sdf_exact_s", "sdf_sign_s")
    print("  ours, last run, wall s: " + ", ".join(f"{k}={metrics[k]:.3f}" for k in phases)
          + f", sample_s={metrics['sample_s']:.3f}")
    keys = ("sdf_n_exact", "sdf_n_far", "sdf_n_capped", "sdf_n_region_sign", "sdf_n_rays_cast", "sdf_far_bound_max",
            "sdf_far_bound_mean", "sdf_grid_step", "sdf_cover_samples")
    print("  " + ", ".join(f"{k}={metrics[k]:.4g}" if isinstance(metrics[k], float) else f"{k}={metrics[k]}"
                           for k in keys))
    print(_errors(v, f, pts, values, n_check, cfg.sdf_band, np.random.default_rng(0)), flush=True)


def _best(fn, repeats: int) -> tuple[float, object]:
    """(median CPU seconds over ``repeats`` calls, the last result)."""
    times = []
    for _ in range(repeats):
        out, c, _ = _timed(fn)
        times.append(c)
    return statistics.median(times), out


def bench_draws(name: str, repeats: int, n: int = 600_000) -> None:
    """The shards' draw against sample_surface and trimesh's, n points, per-face set-up excluded."""
    import trimesh

    mesh = _load(name)
    if mesh is None:
        return
    v, f = mesh
    surface = _Surface(v, f, SampleConfig().curvature_uniform_mix)
    tm = trimesh.Trimesh(v, f, process=False)
    surface.draw(np.random.default_rng(0), 1000, False)                   # numba load
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    _ = tm.area_faces                                                      # cached by trimesh: set-up, not draw
    shard, _ = _best(lambda: surface.draw(np.random.default_rng(0), n, False), repeats)
    ours, _ = _best(lambda: sample_surface(v, f, n, 0, area=area), repeats)
    lib, _ = _best(lambda: trimesh.sample.sample_surface(tm, n, seed=0), repeats)
    print(f"draws, {name} ({len(f)} faces), {n} points, median of {repeats}: shards' draw {shard:.3f} CPU-s | "
          f"sample_surface {ours:.3f} ({ours / shard:.2f}x) | trimesh.sample.sample_surface {lib:.3f} "
          f"({lib / shard:.2f}x)", flush=True)


def bench_distance(repeats: int) -> None:
    """Embree against the compiled tree, build included: repair's metric queries and the SDF's band."""
    from curation.geometry.distance import surface_distance
    from curation.sampling.bvh import TriangleBVH

    for level in (7, 8):                                   # 0.33 M and 1.3 M faces: a finely repaired surface
        v, f = meshes.icosphere(level)
        p = sample_surface(v, f, 30_000, 1)[0] + np.random.default_rng(2).normal(0, 0.002, (30_000, 3))
        emb, d_e = _best(lambda: surface_distance(p, v, f), repeats)
        bvh, d_b = _best(lambda: TriangleBVH(v, f).closest(p, signed=False)[0], repeats)
        print(f"distance, metric workload: 30000 points, icosphere {len(f)} faces, median of {repeats}: "
              f"Embree {emb:.3f} CPU-s | tree {bvh:.3f} ({bvh / emb:.2f}x); max |diff| "
              f"{np.abs(d_e - d_b).max():.1e}", flush=True)
    mesh = _load("armadillo") or meshes.icosphere(6)
    v, f = mesh
    p, _, face = sample_surface(v, f, 1_000_000, 3)
    p = p + np.random.default_rng(4).normal(0, 0.01, p.shape)
    tree = TriangleBVH(v, f)
    tree.closest(p[:1000], face[:1000], signed=False)                      # numba load
    order = tree.tree_order(face)
    p, face = p[order], face[order]                                         # the SDF's query order
    emb, _ = _best(lambda: surface_distance(p, v, f), repeats)
    bvh, _ = _best(lambda: TriangleBVH(v, f).closest(p, face, signed=False), repeats)
    print(f"distance, SDF workload: 1 M seeded near-surface points, {len(f)} faces, median of {repeats}: "
          f"Embree {emb:.3f} CPU-s | tree {bvh:.3f} ({emb / bvh:.2f}x faster)", flush=True)


_COLD = """
import sys, time
c, w = time.process_time(), time.perf_counter()
sys.path.insert(0, {root!r}); sys.path.insert(0, {bench!r})
import bench_sampling as b
from curation.sampling.sample import SampleConfig, sample_object
ci, wi = time.process_time() - c, time.perf_counter() - w
v, f = b._load({name!r})
c, w = time.process_time(), time.perf_counter()
sample_object(v, f, SampleConfig(n_threads={threads}), seed=0)
print(f"{{ci:.2f}} {{wi:.2f}} {{time.process_time() - c:.2f}} {{time.perf_counter() - w:.2f}}")
"""


def bench_cold(name: str, threads: int) -> None:
    """First call of sample_object in fresh processes: compile (empty numba cache) and cached."""
    root = Path(__file__).resolve().parents[1]
    code = _COLD.format(root=str(root), bench=str(root / "bench"), name=name, threads=threads)
    with tempfile.TemporaryDirectory() as cache:
        for label in ("empty kernel cache (compile)", "kernel cache on disk"):
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            ci, wi, c, w = out.stdout.split()
            print(f"  {name} cold, {label}: imports {ci} CPU-s ({wi} s), first sample_object {c} CPU-s ({w} s)",
                  flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--meshes", default="armadillo,icosphere", help="comma list: armadillo, icosphere, box")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--check", type=int, default=20000, help="SDF points checked against the exact distance")
    ap.add_argument("--threads", type=int, default=1, help="threads of both sides (Open3D), 0 = all cores")
    ap.add_argument("--naive-sorted", action="store_true", help="also time the naive SDF on Z-ordered points")
    ap.add_argument("--resolution", type=int, default=SampleConfig().sdf_grid_resolution)
    ap.add_argument("--cold", action="store_true", help="also time first calls in fresh processes")
    ap.add_argument("--draws", action="store_true", help="only: the surface draws (shards', sample_surface, trimesh)")
    ap.add_argument("--distance", action="store_true", help="only: the exact distance engines (Embree, tree)")
    args = ap.parse_args()
    cfg = SampleConfig(n_threads=args.threads, sdf_grid_resolution=args.resolution)
    if args.draws or args.distance:
        for name in args.meshes.split(",") if args.draws else ():
            bench_draws(name.strip(), args.repeats)
        if args.distance:
            bench_distance(args.repeats)
        return
    for name in args.meshes.split(","):
        bench_mesh(name.strip(), cfg, args.repeats, args.check, args.naive_sorted)
        if args.cold:
            bench_cold(name.strip(), args.threads)


if __name__ == "__main__":
    main()
