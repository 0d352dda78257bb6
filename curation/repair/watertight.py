"""Watertight sparse-voxel repair: any triangle soup -> one closed, manifold, outward exterior surface.

The UltraShape-style repair step. The mesh is scan-converted into exact crossings of
lattice edges (``crossings``), a narrow band of 8^3 bricks around them holds all
per-node data (``bricks``), the exterior is flood-filled through a wall dilated by
``max_hole_voxels / 2`` and eroded back (holes up to that width are sealed, wider openings
stay open), shell nodes get their side from uncrossed edges, sheets are thickened, inner
shells vanish (``field``), marching cubes runs per brick with stitched
borders (``surface``), flat boxes of that surface are retriangulated from their borders
(``planar``), and a face budget reduces the rest (``simplify``). Normals and winding of the input
are never trusted.
Memory and time grow with the surface area at the target resolution, not with R^3.

Frame: input and output in the normalized frame (the input fits in [-1, 1]^3).
"""

import dataclasses
import resource
import time

import numpy as np

from curation.constants import REPAIR_BRICK, REPAIR_MAX_HOLE, REPAIR_PAD_BRICKS, REPAIR_RETRY_SHIFT
from curation.errors import Reject
from curation.geometry.metrics import normal_consistency
from curation.repair.simplify import budget_faces, drop_unused
from curation.geometry.distance import surface_distance
from curation.repair.check import count_parts, drop_cavities
from curation.repair.crossings import count_crossings, find_crossings, lattice_coords
from curation.repair.field import build_field
from curation.repair.planar import merge_flat_regions
from curation.repair.surface import extract_surface
from curation.sampling.sample import sample_surface


@dataclasses.dataclass(frozen=True)
class RepairConfig:
    enabled: bool = True
    resolution: int = 1024            # voxels across [-1, 1] (256-2048); voxel = 2 / resolution
    max_hole_voxels: int = 6          # gaps up to about this many voxels wide are sealed (0-8)
    thicken_voxels: float = 1.0       # open sheets / sub-voxel plates become solids about this thick (0.1-2)
    max_crossings: int = 10_000_000   # memory bound: with more lattice-edge crossings than this at `resolution`
                                      # (they grow as R^2) the resolution is lowered to fit (metrics: resolution); 0 = off
    max_surface_faces: int = 6_000_000  # memory bound of the face budget (it holds ~180 B per face over the
                                      # mesh it is given; 450 B through pyfqmr): a surface (after the flat boxes) with more faces is made again at a
                                      # resolution lowered to fit (metrics: resolution, surface_retry); 0 = off
    flat_tolerance_voxels: float = 0.025  # flat boxes of the surface are retriangulated from their borders when
                                      # every vertex is within this of one plane (moves the surface <= 2x this;
                                      # curation.repair.planar); 0 = keep every marching-cubes triangle
    max_error: float = 1e-4           # face budget after repair (0 = none): quadric collapse while every merged face's plane
                                      # stays within this of its vertex (normalized units; curation.repair.simplify), kept
                                      # only if still closed, 2-manifold, with the same parts and genus
    max_faces: int = 2_000_000        # cap (0 = none): a bounded mesh with more faces is collapsed on past the bound
    max_deviation_voxels: float = 4.0  # largest distance of un-budgeted surface samples to the kept mesh, voxels
    require_watertight: bool = True   # raise Reject("repair.not_watertight") if the output fails the check
    quality_metrics: bool = True      # Chamfer / F-score / normal consistency against the input (costs time)
    metric_points: int = 30000        # surface samples per mesh for the quality metrics
    seed: int = 0                     # for the metric sampling only


def make_watertight(vertices: np.ndarray, faces: np.ndarray, cfg: RepairConfig,
                    before_budget=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Repair a mesh into a watertight, 2-manifold, outward-oriented exterior surface.

    vertices: (n, 3) float64, normalized frame (fits in [-1, 1]^3); faces: (m, 3) int64.
    Returns (vertices (v, 3) float64 normalized frame, faces (f, 3) int64, metrics dict with
    is_watertight, is_manifold, components/faces in and out, volume, chamfer_l1, fscore@0.005,
    fscore@0.01, normal_consistency, seconds_<step>, peak_rss_mb, band counts).
    Raises Reject("repair.failed") when no surface results, and Reject("repair.not_watertight") when
    cfg.require_watertight and the output fails the closed / 2-manifold / outward check.
    before_budget: optional ``f(vertices, faces, topology, metrics)`` called with the repaired mesh before the face
    budget (a cheap gate: it may raise ``Reject``, which then carries the repair's metrics so far).
    """
    _check_config(cfg)
    vertices = np.asarray(vertices, np.float64).reshape(-1, 3)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    metrics: dict = {"resolution": cfg.resolution, "resolution_requested": cfg.resolution, "faces_in": int(len(faces))}
    timer = _Timer(metrics)
    if len(faces) == 0 or not np.all(np.isfinite(vertices)):
        raise Reject("repair.failed", "no finite triangles")
    if np.abs(vertices).max() > 1.0 + 1e-6:
        raise ValueError("make_watertight expects the normalized frame: vertices must fit in [-1, 1]^3")
    out_v, out_f, topo = _repair(vertices, faces, cfg, metrics, timer, 0.0)
    metrics["surface_retry"] = False
    if 0 < cfg.max_surface_faces < len(out_f) and metrics["resolution"] > 64:   # faces grow as R^2
        metrics["surface_retry"], metrics["faces_first_surface"] = True, int(len(out_f))
        metrics["resolution"] = _fitted_resolution(metrics["resolution"], cfg.max_surface_faces, len(out_f))
        del out_v, out_f
        out_v, out_f, topo = _repair(vertices, faces, cfg, metrics, timer, 0.0)
    metrics["lattice_retry"] = False
    if not (topo["is_watertight"] and topo["is_manifold"]):   # a rare marching-cubes defect: shift the lattice
        metrics["lattice_retry"] = True
        del out_v, out_f
        out_v, out_f, topo = _repair(vertices, faces, cfg, metrics, timer, REPAIR_RETRY_SHIFT)
    if before_budget is not None and topo["is_watertight"] and topo["is_manifold"]:
        before_budget(out_v, out_f, topo, metrics)
    out_v, out_f, topo = _budget(out_v, out_f, topo, cfg, metrics, timer)
    out_f = out_f.astype(np.int64)
    _add_metrics(vertices, faces, out_v, out_f, topo, cfg, metrics, timer)
    if cfg.require_watertight and not (topo["is_watertight"] and topo["is_manifold"] and topo["volume"] > 0):
        raise Reject("repair.not_watertight", f"watertight={topo['is_watertight']} manifold={topo['is_manifold']}",
                     metrics=metrics)
    return out_v, out_f, metrics


def _check_config(cfg: RepairConfig) -> None:
    if not 16 <= cfg.resolution <= 4096:
        raise ValueError(f"repair.resolution must be in [16, 4096], got {cfg.resolution}")
    if not 0 <= cfg.max_hole_voxels <= REPAIR_MAX_HOLE:
        raise ValueError(f"repair.max_hole_voxels must be in [0, {REPAIR_MAX_HOLE}] (wall radius <= B / 2)")
    if not 0.0 <= cfg.max_error <= 1e-2:
        raise ValueError("repair.max_error must be in [0, 0.01]")
    if not 0.0 <= cfg.flat_tolerance_voxels <= 0.5:
        raise ValueError("repair.flat_tolerance_voxels must be in [0, 0.5]")
    if not 0.0 < cfg.thicken_voxels <= 2.0:
        raise ValueError("repair.thicken_voxels must be in (0, 2]")


def _fitted_resolution(res: int, limit: int, count: int) -> int:
    """A lower resolution (a multiple of 16, at least 64) at which a count that grows as R^2 (lattice crossings,
    surface faces) falls under ``limit``, with 2% to spare."""
    return max(64, int(res * np.sqrt(limit / count) * 0.98) // 16 * 16)


def _crossings(vertices, faces, cfg, metrics, shift: float):
    """Lattice-edge crossings at metrics['resolution'], lowered first (and recorded) when over cfg.max_crossings."""
    res, pad = metrics["resolution"], REPAIR_PAD_BRICKS * REPAIR_BRICK
    while cfg.max_crossings > 0 and res > 64:
        k = count_crossings(lattice_coords(vertices, res, pad) + shift, faces)
        if k <= cfg.max_crossings:
            break
        res = _fitted_resolution(res, cfg.max_crossings, k)
    crossings = find_crossings(lattice_coords(vertices, res, pad) + shift, faces)
    metrics["resolution"], metrics["n_crossings"] = res, int(sum(len(c.t) for c in crossings))
    return res, crossings


def _repair(vertices, faces, cfg, metrics, timer, shift: float):
    res, crossings = _crossings(vertices, faces, cfg, metrics, shift)
    size, pad = REPAIR_BRICK, REPAIR_PAD_BRICKS * REPAIR_BRICK
    grid = -(-(res + 1 + 2 * pad) // size)
    n_nodes = grid * size
    timer("voxelize")
    radius = -(-cfg.max_hole_voxels // 2)
    bricks, field, coarse_ext, counts = build_field(crossings, size, grid, radius, 0.5 * cfg.thicken_voxels, timer)
    del crossings
    metrics.update(counts)
    if bricks is None:
        raise Reject("repair.failed", "the mesh crosses no lattice edge at this resolution")
    lat_v, out_f, face_start = extract_surface(field, bricks, coarse_ext, n_nodes, face_start=True)
    del field
    timer("surface")
    if len(out_f) == 0:
        raise Reject("repair.failed", "the signed field has no zero crossing")
    metrics["faces_marching_cubes"] = int(len(out_f))
    if cfg.flat_tolerance_voxels > 0:
        lat_v, out_f, flat = merge_flat_regions(lat_v, out_f, face_start, bricks.coords, size, cfg.flat_tolerance_voxels)
        metrics.update(flat)
        timer("flat")
    del face_start
    lat_v -= shift                                           # in place: normalized_coords(lat_v - shift)
    lat_v -= pad
    lat_v *= 2.0 / res
    lat_v -= 1.0
    out_v = lat_v
    out_f, metrics["n_cavities_removed"], topo = drop_cavities(out_v, out_f, orient=True)
    if metrics["n_cavities_removed"]:
        out_v, out_f = drop_unused(out_v, out_f)
    timer("check")
    return out_v, out_f, topo


def _budget(v, f, topo, cfg, metrics, timer):
    """The face budget (``simplify.budget_faces``); its metrics go in as ``budget_<key>``."""
    voxel = 2.0 / metrics["resolution"]
    bv, bf, m = budget_faces(v, f, cfg.max_faces, cfg.max_error, cfg.max_deviation_voxels * voxel, cfg.metric_points,
                             seed=cfg.seed, topology=topo)
    topo = m.pop("topology", topo)
    metrics.update({f"budget_{k}": val for k, val in m.items()})
    timer("budget")
    return bv, bf, topo


def _add_metrics(vin, fin, vout, fout, st, cfg, metrics, timer):
    metrics.update(faces_out=st["n_faces"], vertices_out=int(len(vout)), components_out=st["n_components"],
                   is_watertight=st["is_watertight"], is_manifold=st["is_manifold"],
                   is_winding_consistent=st["is_winding_consistent"], volume=st["volume"], area_out=st["area"])
    if cfg.quality_metrics:
        metrics["components_in"] = count_parts(fin, len(vin))
        rng = np.random.default_rng(cfg.seed)
        pa, na, _ = sample_surface(vout, fout, cfg.metric_points, rng)
        pb, nb, _ = sample_surface(vin, fin, cfg.metric_points, rng)
        metrics.update(surface_chamfer(pa, pb, (vout, fout), (vin, fin), (0.005, 0.01)))
        metrics.update(normal_consistency(pa, na, pb, nb))
    timer("metrics")
    metrics["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    metrics["seconds_repair"] = sum(v for k, v in metrics.items()
                                    if k.startswith("seconds_") and k not in ("seconds_check", "seconds_metrics", "seconds_budget"))
    metrics["seconds_total"] = sum(v for k, v in metrics.items() if k.startswith("seconds_") and k != "seconds_repair")


def surface_chamfer(points_a, points_b, mesh_a, mesh_b, taus=(0.005, 0.01), scenes=(None, None)) -> dict:
    """Chamfer-L1 and F-scores from point-to-surface distances (not point-to-point).

    points_a: (n, 3) samples of mesh_a = (vertices, faces); points_b likewise of mesh_b; same frame.
    Distances of a's samples to b's triangles and back (exact, Open3D), so the figure does not
    depend on the sampling density. Keys as ``metrics.chamfer_fscore``. scenes: optional prebuilt
    ``curation.geometry.distance.mesh_scene`` of (mesh_a, mesh_b), to share one BVH between several queries.
    """
    d_ab, d_ba = (surface_distance(p, *m, scene=sc)
                  for p, m, sc in ((points_a, mesh_b, scenes[1]), (points_b, mesh_a, scenes[0])))
    out = {"chamfer_a_to_b": float(d_ab.mean()), "chamfer_b_to_a": float(d_ba.mean())}
    out["chamfer_l1"] = 0.5 * (out["chamfer_a_to_b"] + out["chamfer_b_to_a"])
    for tau in taus:
        p, r = float((d_ab <= tau).mean()), float((d_ba <= tau).mean())
        out[f"precision@{tau:g}"], out[f"recall@{tau:g}"] = p, r
        out[f"fscore@{tau:g}"] = 0.0 if p + r == 0 else 2 * p * r / (p + r)
    return out


class _Timer:
    """Records CPU seconds of this process since the previous call under metrics['seconds_<name>']
    (CPU time, so a shared, oversubscribed machine does not inflate the per-step figures), and the
    wall-clock total under metrics['wall_seconds']."""

    def __init__(self, metrics: dict):
        self.metrics, self.t, self.wall0 = metrics, time.process_time(), time.perf_counter()

    def __call__(self, name: str) -> None:
        now = time.process_time()
        self.metrics[f"seconds_{name}"] = self.metrics.get(f"seconds_{name}", 0.0) + now - self.t
        self.metrics["wall_seconds"] = time.perf_counter() - self.wall0
        self.t = now
