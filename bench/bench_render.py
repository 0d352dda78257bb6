"""Seconds per render of the CPU raycast renderer, against trimesh's ray caster as a peer.

    OMP_NUM_THREADS=1 python bench/bench_render.py [--faces 100000] [--mesh PATH] [--repeat 5]

Renders a 2x2 grid of 512^2 views and the 16 condition views at 256^2 of a ~100K-face
mesh (an icosphere cut to ``--faces``, or ``--mesh`` normalized) on one thread, best of
``--repeat``. The peer casts the same rays of one 128^2 view with
``trimesh.ray.ray_triangle`` (first hits, no shading), scaled per ray; the table prints
seconds and the per-ray ratio.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from curation import render  # noqa: E402


def _mesh(args):
    if args.mesh:
        from curation.geometry.normalize import NormalizeConfig, normalize
        from curation.io.load import LoadConfig, load_mesh
        asset, _ = load_mesh(args.mesh, LoadConfig())
        return normalize(asset.vertices, NormalizeConfig(margin=0.01))[0], asset.faces, asset
    import trimesh
    m = trimesh.creation.icosphere(subdivisions=7, radius=0.9)
    return m.vertices, m.faces[: args.faces], None


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _peer_seconds_per_ray(v, f) -> float:
    import trimesh
    mesh = trimesh.Trimesh(v, f, process=False)
    rays = render.camera_rays(render.orbit_cameras(1, distance=3.6), 40.0, 128).reshape(-1, 6)
    caster = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
    t0 = time.perf_counter()
    caster.intersects_first(rays[:, :3].astype(np.float64), rays[:, 3:].astype(np.float64))
    return (time.perf_counter() - t0) / len(rays)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=100_000)
    ap.add_argument("--mesh", default="")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-peer", action="store_true")
    args = ap.parse_args()
    v, f, asset = _mesh(args)
    cfg = render.RenderConfig(threads=1)
    grid = render.orbit_cameras(4, distance=3.6)
    cond = render.condition_cameras(16, seed=0, distance=3.6)
    render.render_views(v, f, grid[:1], 40.0, 64, asset, cfg)                 # warm up (imports)
    t_grid = _best(lambda: render.render_views(v, f, grid, 40.0, 512, asset, cfg), args.repeat)
    t_cond = _best(lambda: render.render_views(v, f, cond, 40.0, 256, asset, cfg), args.repeat)
    print(f"mesh: {len(f)} faces, textured={asset is not None and bool(asset.materials)}, 1 thread")
    print(f"{'case':34s} {'seconds':>8s} {'us/ray':>8s}")
    for name, t, rays in (("2x2 grid, 512^2", t_grid, 4 * 512 ** 2), ("16 condition views, 256^2", t_cond,
                                                                       16 * 256 ** 2)):
        print(f"{name:34s} {t:8.3f} {1e6 * t / rays:8.3f}")
    if not args.no_peer:
        peer = _peer_seconds_per_ray(v, f)
        ours = t_grid / (4 * 512 ** 2)
        print(f"{'peer: trimesh ray_triangle (hits)':34s} {peer * 4 * 512 ** 2:8.3f} {1e6 * peer:8.3f}"
              f"   ratio peer/ours per ray: {peer / ours:.1f}x")


if __name__ == "__main__":
    main()
