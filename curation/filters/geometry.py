"""Geometric quality rules: cheap measurements of a mesh and one reason code per rule.

Input: the repaired, watertight mesh in the normalized frame (bounding-box centre at the
origin, longest side about 2, +Y up once canonicalized), which is what the funnel holds
after ``repair`` and ``canonicalize``. The rules also run on raw, open meshes (the
calibration report does that before repair exists): there the enclosed volume comes
from filling the 128^3 surface voxels instead of the divergence theorem.

``score_geometry`` measures; ``decide_geometry`` compares with the thresholds in
``GeometryFilterConfig`` and returns the first failing rule as a ``Reject`` (or None).
Rules, in the order ``decide_geometry`` checks them:

- ``filter.geometry.degenerate``: surface area below ``min_area`` or the middle bounding-box
  extent below ``min_middle_extent`` (a needle or a point).
- ``filter.geometry.too_many_parts``: more than ``max_parts`` significant connected parts (of the loaded file,
  which the funnel asks before the repair: :func:`parts_before_repair`).
- ``filter.geometry.thin_shell``: mean thickness ``2 V / A`` below ``thin_max_thickness``
  (a sheet repaired into a closed skin has almost no volume for its area).
- ``filter.geometry.too_few_voxels``: fewer occupied 128^3 surface voxels than ``min_occupied_voxels``.
- ``filter.geometry.primitive``: few vertices and mostly axis-aligned faces; or a convex
  polyhedron with few face directions (a box, tetrahedron, slab, however finely tessellated);
  or a sphere.
- ``filter.geometry.ground_plane``: a thin slab at the bottom (along ``up_axis``) whose
  underside and exposed top both cover most of the footprint (projected areas), with the
  object rising above it.
- ``filter.geometry.scene_like``: more than ``max_scene_objects`` well-separated clusters of parts.
"""

import dataclasses

import numpy as np
import scipy.ndimage
import scipy.sparse
import scipy.sparse.csgraph
from scipy.spatial import ConvexHull, QhullError

from curation import constants as C
from curation.errors import Reject
from curation.sampling.sample import sample_surface


@dataclasses.dataclass(frozen=True)
class GeometryFilterConfig:
    enabled: bool = True
    score_only: bool = False              # record the scores, never reject (calibration)
    up_axis: str = "+y"                   # the ground plane lies below the object along this axis
    min_area: float = 0.02                # units^2 of the normalized frame (a 2x2 square is 4)
    min_middle_extent: float = 0.01       # second-largest bbox side below this -> a needle
    thin_max_thickness: float = 0.02      # mean thickness 2V/A below this -> thin shell (repair.resolution >= 256)
    voxel_resolution: int = C.VOXEL_GRID_TOKENS   # occupied-voxel grid over [-1, 1]^3
    min_occupied_voxels: int = 2048       # the generator's token count
    primitive_max_vertices: int = 24      # rule 1: this few vertices ...
    primitive_min_axis_frac: float = 0.8  # ... and this much area on axis-aligned faces
    primitive_max_directions: int = 16    # rule 2: 95% of the area on this few face directions ...
    primitive_min_hull_fill: float = 0.9  # ... and volume / convex-hull volume above this
    primitive_max_sphere_dev: float = 0.01    # rule 3: radial std / mean radius below this
    ground_max_thickness: float = 0.08    # slab: its top within this of the bottom
    ground_min_cover: float = 0.5         # exposed slab top / bbox footprint above this
    ground_min_height: float = 0.4        # the object rises at least this above the bottom
    part_min_area_frac: float = 0.002     # parts below this fraction of the area are not counted
    max_parts: int = 64                   # significant parts above this -> too_many_parts
    scene_gap: float = 0.15               # parts whose boxes come within this join one cluster
    scene_min_cluster_frac: float = 0.04  # a cluster with this much of the area is an object
    max_scene_objects: int = 4            # more objects than this -> scene_like
    seed: int = 0                         # surface samples for the voxel count


# --- measurements ------------------------------------------------------------

def _face_geometry(vertices, faces):
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    normals = cross / np.maximum(area2, 1e-30)[:, None]
    return tri, normals, 0.5 * area2


def _is_closed(faces: np.ndarray) -> bool:
    """Every undirected edge used by exactly two faces."""
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(e[:, 0] * np.int64(faces.max() + 1) + e[:, 1], return_counts=True)
    return bool(len(counts) and (counts == 2).all())


def _parts(n_vertices: int, faces: np.ndarray) -> np.ndarray:
    """Part label (n,) per vertex: vertices joined through faces (unused vertices get their own label)."""
    rows = np.repeat(faces[:, 0], 2)
    cols = faces[:, 1:].ravel()
    graph = scipy.sparse.coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n_vertices, n_vertices))
    _, labels = scipy.sparse.csgraph.connected_components(graph, directed=False)
    return labels


def _voxels(vertices, faces, area, res, seed, surface_points=None) -> tuple[int, int]:
    """(occupied surface voxels, filled voxels) of a res^3 grid over [-1, 1]^3."""
    vs = 2.0 * C.GRID_BOUND / res
    if surface_points is None:
        n = int(min(C.GEOM_MAX_VOXEL_SAMPLES, max(10_000, C.GEOM_VOXEL_SAMPLES_PER_VOXEL * area.sum() / vs ** 2)))
        pts = np.concatenate([sample_surface(vertices, faces, n, seed, area=area)[0], vertices])
    else:
        pts = np.asarray(surface_points)[:, :3]
    ijk = np.clip(np.floor((pts + C.GRID_BOUND) / vs).astype(np.int64), 0, res - 1)
    ijk -= ijk.min(0) - 2                                               # crop to the occupied box + margin
    grid = np.zeros(tuple(ijk.max(0) + 3), bool)
    grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    # close sampling gaps (a dilated shell cannot leak), fill, then give back the dilation
    ball = scipy.ndimage.generate_binary_structure(3, 3)
    solid = scipy.ndimage.binary_fill_holes(scipy.ndimage.binary_dilation(grid, ball))
    filled = scipy.ndimage.binary_erosion(solid, ball, border_value=0) | grid
    return int(grid.sum()), int(filled.sum())


def _primitive_scores(vertices, normals, area, volume) -> dict:
    axis_frac = float(area[(np.abs(normals) >= C.GEOM_AXIS_COS).any(1)].sum() / area.sum())
    q = np.round(normals * 20.0).astype(np.int64) + 20                  # ~3 degree direction bins
    per_dir = np.bincount((q[:, 0] * 41 + q[:, 1]) * 41 + q[:, 2], weights=area)
    per_dir = np.sort(per_dir[per_dir > 0])[::-1]
    n_dirs = int(np.searchsorted(np.cumsum(per_dir) / per_dir.sum(), 0.95) + 1)
    if len(vertices) > C.GEOM_MAX_HULL_POINTS:                          # hull of a seeded subsample (dense meshes)
        vertices = vertices[np.random.default_rng(0).choice(len(vertices), C.GEOM_MAX_HULL_POINTS, replace=False)]
    try:
        hull_fill = float(volume / ConvexHull(vertices).volume)
    except (QhullError, ValueError):
        hull_fill = 0.0
    r = np.linalg.norm(vertices - vertices.mean(0), axis=1)
    sphere_dev = float(r.std() / max(r.mean(), 1e-12))
    return {"axis_aligned_frac": axis_frac, "n_face_directions": n_dirs, "hull_fill": hull_fill,
            "sphere_dev": sphere_dev}


def _ground_scores(vertices, tri, normals, up_axis: str) -> dict:
    axis = "xyz".index(up_axis[-1])
    sign = -1.0 if up_axis.startswith("-") else 1.0
    h = sign * tri[..., axis].mean(1)                                  # face centroid height
    lo = sign * vertices[:, axis]
    bottom = lo.min()
    others = [a for a in range(3) if a != axis]
    ext = vertices.max(0) - vertices.min(0)
    footprint = max(float(ext[others[0]] * ext[others[1]]), 1e-12)
    nu = sign * normals[:, axis]
    return {"height": float(lo.max() - bottom), "footprint": footprint, "_h": h - bottom, "_nu": nu}


def _ground_cover(g: dict, area: np.ndarray, cfg) -> float:
    """Projected area of a thin slab at the bottom over the footprint: min(its underside, its exposed top).

    Projected (area times the normal's up component) so that a repaired, stair-stepped
    slab counts like a flat one.
    """
    h, nu = g.pop("_h"), g.pop("_nu")
    down = (nu < 0) & (h <= cfg.ground_max_thickness * 0.5)
    top = (nu > 0) & (h > 0) & (h <= cfg.ground_max_thickness)
    return float(min(-(area * nu)[down].sum(), (area * nu)[top].sum()) / g["footprint"])


def _cluster_parts(vertices, faces, area, cfg) -> tuple[int, int, int]:
    """(parts, significant parts, significant clusters of parts whose boxes come within ``cfg.scene_gap``)."""
    used = np.zeros(len(vertices), bool)
    used[faces.ravel()] = True
    vlab = _parts(len(vertices), faces)
    _, vlab = np.unique(vlab, return_inverse=True)
    n = int(vlab.max()) + 1
    part_area = np.bincount(vlab[faces[:, 0]], weights=area, minlength=n)
    order = np.argsort(vlab[used], kind="stable")
    pts, lab = vertices[used][order], vlab[used][order]
    starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    lo[lab[starts]] = np.minimum.reduceat(pts, starts, axis=0)
    hi[lab[starts]] = np.maximum.reduceat(pts, starts, axis=0)
    n_parts = int(len(starts))
    keep = np.argsort(part_area)[::-1][:C.GEOM_MAX_CLUSTER_PARTS]
    lo, hi, pa = lo[keep] - cfg.scene_gap / 2, hi[keep] + cfg.scene_gap / 2, part_area[keep]
    touch = ((lo[:, None, :] <= hi[None, :, :]) & (hi[:, None, :] >= lo[None, :, :])).all(-1)
    _, cl = scipy.sparse.csgraph.connected_components(scipy.sparse.csr_matrix(touch), directed=False)
    cl_area = np.bincount(cl, weights=pa)
    total = area.sum()
    return (n_parts, int((part_area >= cfg.part_min_area_frac * total).sum()),
            int((cl_area >= cfg.scene_min_cluster_frac * total).sum()))


def score_geometry(vertices: np.ndarray, faces: np.ndarray, cfg: GeometryFilterConfig = GeometryFilterConfig(),
                   surface_points: np.ndarray | None = None, parts_mesh: tuple | None = None) -> dict:
    """Measure a mesh for the geometric rules; plain Python numbers, normalized-frame units.

    vertices: (n, 3) float, normalized frame; faces: (m, 3) int. surface_points: optional
    (k, >=3) float surface samples (xyz first) used for the occupied-voxel count instead of
    sampling the faces here. parts_mesh: optional (vertices, faces) of the mesh before repair,
    same frame: the part and scene counts are measured on it when given (repair fuses touching
    and nearby parts into one surface, so after repair nearly everything is one part). Keys: n_vertices, n_faces, area, volume (|signed volume| when
    closed, else the volume of the voxels strictly inside the filled surface voxels), is_closed, extent_min/mid/max, thickness (2V/A),
    occupied_voxels, filled_voxels, axis_aligned_frac, n_face_directions, hull_fill,
    sphere_dev, height, footprint, horizontal_frac (area share of faces facing up or down),
    ground_cover, n_parts (significant), n_parts_total,
    n_scene_objects.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    ext = np.sort(v.max(0) - v.min(0)) if len(v) else np.zeros(3)
    out = {"n_vertices": int(len(v)), "n_faces": int(len(f)), "extent_min": float(ext[0]),
           "extent_mid": float(ext[1]), "extent_max": float(ext[2])}
    tri, normals, area = _face_geometry(v, f) if len(f) else (np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0))
    out["area"] = float(area.sum())
    if out["area"] <= 0.0:
        return out
    occupied, filled = _voxels(v, f, area, cfg.voxel_resolution, cfg.seed, surface_points)
    closed = _is_closed(f)
    vs = 2.0 * C.GRID_BOUND / cfg.voxel_resolution
    volume = abs(float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)) if closed \
        else (filled - occupied) * vs ** 3                             # open: interior voxels, a lower bound
    out.update(is_closed=closed, volume=volume, thickness=2.0 * volume / out["area"],
               occupied_voxels=occupied, filled_voxels=filled)
    out.update(_primitive_scores(v, normals, area, volume))
    g = _ground_scores(v, tri, normals, cfg.up_axis)
    out["horizontal_frac"] = float(area[np.abs(g["_nu"]) >= C.GEOM_HORIZONTAL_COS].sum() / out["area"])
    out["ground_cover"] = _ground_cover(g, area, cfg)
    out.update(g)
    if parts_mesh is not None:
        pv, pf = np.asarray(parts_mesh[0], np.float64), np.asarray(parts_mesh[1], np.int64).reshape(-1, 3)
        v, f, area = pv, pf, _face_geometry(pv, pf)[2]
    out["n_parts_total"], out["n_parts"], out["n_scene_objects"] = _cluster_parts(v, f, area, cfg) \
        if len(f) else (0, 0, 0)
    return out


def _rules(s: dict, cfg: GeometryFilterConfig):
    """(code, failed, detail) for each rule, in decision order."""
    yield ("filter.geometry.degenerate", s["area"] < cfg.min_area or s["extent_mid"] < cfg.min_middle_extent,
           f"area {s['area']:.4g} (min {cfg.min_area}), middle extent {s['extent_mid']:.4g} "
           f"(min {cfg.min_middle_extent})")
    yield ("filter.geometry.too_many_parts", s["n_parts"] > cfg.max_parts,
           f"{s['n_parts']} significant parts > {cfg.max_parts}")
    yield ("filter.geometry.thin_shell", s["thickness"] < cfg.thin_max_thickness,
           f"mean thickness 2V/A {s['thickness']:.4g} < {cfg.thin_max_thickness}")
    yield ("filter.geometry.too_few_voxels", s["occupied_voxels"] < cfg.min_occupied_voxels,
           f"{s['occupied_voxels']} occupied {cfg.voxel_resolution}^3 voxels < {cfg.min_occupied_voxels}")
    few = s["n_vertices"] <= cfg.primitive_max_vertices and s["axis_aligned_frac"] >= cfg.primitive_min_axis_frac
    poly = s["n_face_directions"] <= cfg.primitive_max_directions and s["hull_fill"] >= cfg.primitive_min_hull_fill
    sphere = s["sphere_dev"] <= cfg.primitive_max_sphere_dev
    yield ("filter.geometry.primitive", few or poly or sphere,
           f"{s['n_vertices']} vertices, axis-aligned {s['axis_aligned_frac']:.2f}, "
           f"{s['n_face_directions']} face directions, hull fill {s['hull_fill']:.3f}, sphere dev {s['sphere_dev']:.4f}")
    yield ("filter.geometry.ground_plane",
           s["ground_cover"] >= cfg.ground_min_cover and s["height"] >= cfg.ground_min_height,
           f"slab top covers {s['ground_cover']:.2f} of the footprint (>= {cfg.ground_min_cover})")
    yield ("filter.geometry.scene_like", s["n_scene_objects"] > cfg.max_scene_objects,
           f"{s['n_scene_objects']} separated objects > {cfg.max_scene_objects}")


def thin_shell_early(vertices: np.ndarray, area: float, volume: float,
                     cfg: GeometryFilterConfig = GeometryFilterConfig()) -> Reject | None:
    """The ``thin_shell`` rule on a closed mesh whose area and signed volume are known (the repair's check measures
    them), before anything costlier is spent on it: the funnel asks this of the un-budgeted repair, so that a sheet
    rejected here never pays for its face budget. The one rule before it, ``too_many_parts``, is taken as passed
    (the funnel asks it of the loaded file before the repair: :func:`parts_before_repair`). ``Reject`` with the
    rule's code, detail and scores (area, volume, thickness, extents); None when the mesh is not a thin shell, or is near enough to ``degenerate`` (area or
    middle extent under twice its limits, which a later rotation could move) that the full rules must decide."""
    ext = np.sort(np.asarray(vertices).max(0) - np.asarray(vertices).min(0))
    area, volume = float(area), abs(float(volume))
    if area < 2 * cfg.min_area or ext[1] < 2 * cfg.min_middle_extent:
        return None
    s = {"area": area, "volume": volume, "thickness": 2.0 * volume / area, "extent_min": float(ext[0]),
         "extent_mid": float(ext[1]), "extent_max": float(ext[2])}
    rules = _rules({**s, "n_parts": 0}, cfg)     # the rule as decide_geometry applies it (lazy: only the first three)
    next(rules)                                  # degenerate: ruled out above, with the margin
    next(rules)                                  # too_many_parts: the funnel asked it of the loaded file already
    code, failed, detail = next(rules)
    assert code == "filter.geometry.thin_shell"
    return Reject(code, f"{detail} (the repair before its face budget)", metrics=s) if failed else None


def parts_before_repair(vertices: np.ndarray, faces: np.ndarray,
                        cfg: GeometryFilterConfig = GeometryFilterConfig()) -> Reject | None:
    """The ``too_many_parts`` rule on the loaded mesh (normalized frame, open or not), which is where the gate counts
    parts (``score_geometry(parts_mesh=...)``): the funnel asks it before the repair, so that a soup of parts
    costs no repair. ``Reject`` with the rule's code, detail and part counts (``n_parts``, ``n_parts_total``); None
    when the mesh passes it, or is near enough to ``degenerate`` (area or middle extent under twice its limits) that
    the full rules must decide."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    if len(f) == 0:
        return None
    area = _face_geometry(v, f)[2]
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    ext = np.sort(v[used].max(0) - v[used].min(0))
    if area.sum() < 2 * cfg.min_area or ext[1] < 2 * cfg.min_middle_extent:
        return None
    n_total, n_parts, _ = _cluster_parts(v, f, area, cfg)
    s = {"area": float(area.sum()), "extent_mid": float(ext[1]), "n_parts": n_parts, "n_parts_total": n_total}
    rules = _rules(s, cfg)                       # as decide_geometry applies them (lazy: only the first two)
    next(rules)                                  # degenerate: ruled out above, with the margin
    code, failed, detail = next(rules)
    assert code == "filter.geometry.too_many_parts"
    return Reject(code, f"{detail} (the loaded file, before the repair)",
                  metrics={"n_parts": n_parts, "n_parts_total": n_total}) if failed else None


def _may_fail_shape_rules(vertices, faces, area: float, volume: float, cfg: GeometryFilterConfig) -> bool:
    """Whether ``primitive`` (its rules 2 and 3) or ``ground_plane`` may fail on this closed mesh, measured for little:
    the hull fill (on the seeded vertex subsample the full scores use), the sphere deviation of that subsample,
    the face directions and the slab's cover from a seeded sample of ``GEOM_SCREEN_FACES`` faces (area-weighted
    sums, scaled to the known area; the bottom and footprint from the vertex subsample), each with a margin. A miss
    costs time, never a verdict: the gate after the face budget still applies every rule."""
    if len(faces) > C.GEOM_SCREEN_FACES:
        faces = faces[np.random.default_rng(0).integers(0, len(faces), C.GEOM_SCREEN_FACES)]
    tri, normals, a = _face_geometry(vertices, faces)
    if a.sum() <= 0.0:
        return False
    pts = vertices
    if len(pts) > C.GEOM_MAX_HULL_POINTS:                       # the full scores' hull subsample (same seed), kept for
        pts = pts[np.random.default_rng(0).choice(len(pts), C.GEOM_MAX_HULL_POINTS, replace=False)]   # the ground too
    p = _primitive_scores(pts, normals, a, volume)
    if p["sphere_dev"] <= 2.0 * cfg.primitive_max_sphere_dev:
        return True
    if p["hull_fill"] >= cfg.primitive_min_hull_fill - 0.05 and p["n_face_directions"] <= 2 * cfg.primitive_max_directions:
        return True
    g = _ground_scores(pts, tri, normals, cfg.up_axis)          # bottom, height, footprint of the subsample
    return g["height"] >= cfg.ground_min_height and \
        _ground_cover(g, a * (area / a.sum()), cfg) >= 0.8 * cfg.ground_min_cover


def rules_before_budget(vertices: np.ndarray, faces: np.ndarray, area: float, volume: float,
                        cfg: GeometryFilterConfig = GeometryFilterConfig(), parts_mesh: tuple | None = None,
                        pose_final: bool = True) -> Reject | None:
    """The gate's verdict on the un-budgeted repair (closed; its area and signed volume known from the repair's check)
    where it can be had for little, so that what the gate rejects pays no face budget. First ``thin_shell_early``;
    then, when the pose is final (no canonicalization between here and the gate: ``ground_plane`` and the
    axis-aligned share depend on it) and a cheap screen says ``primitive`` or ``ground_plane`` may fail, the full
    rules (``score_geometry`` with ``parts_mesh``, ``decide_geometry``) on this mesh. ``Reject`` with the rule's code,
    detail and scores; None when the gate after the budget must decide."""
    verdict = thin_shell_early(vertices, area, volume, cfg)
    if verdict is not None or not pose_final:
        return verdict
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64).reshape(-1, 3)
    if not _may_fail_shape_rules(v, f, float(area), abs(float(volume)), cfg):
        return None
    verdict = decide_geometry(score_geometry(v, f, cfg, parts_mesh=parts_mesh), cfg)
    if verdict is None:
        return None
    return Reject(verdict.code, f"{verdict.detail} (the repair before its face budget)", metrics=verdict.metrics)


def decide_geometry(scores: dict, cfg: GeometryFilterConfig = GeometryFilterConfig()) -> Reject | None:
    """The first failing rule as ``Reject(code, detail, metrics=scores)``; None when all pass (in score-only mode too:
    keeping the object and recording ``geometry.would_reject`` is the stage's business)."""
    if scores.get("area", 0.0) <= 0.0:
        return Reject("filter.geometry.degenerate", "no surface area", metrics=scores)
    for code, failed, detail in _rules(scores, cfg):
        if failed:
            return Reject(code, detail, metrics=scores)
    return None
