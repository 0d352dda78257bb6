"""Surface and SDF sampling of a watertight mesh in the normalized frame (UltraShape's point sets).

Sets (counts from :class:`SampleConfig`, defaults UltraShape's, 1.9 M points in all):

- surface: ``n_surface_uniform`` area-uniform points, then ``n_surface_curvature`` curvature-weighted
  points, each with the unit outward normal of its face.
- near_uniform: area-uniform surface points plus Gaussian offsets, equal groups per sigma
  (0.005, 0.05), each coordinate clipped to +-near_clip.
- near_curvature: curvature-weighted surface points plus offsets, six equal groups (0.001..0.04).
- space: uniform in [-space_bound, space_bound]^3.

"Curvature-weighted" (our choice): face f is drawn with probability
``(1 - mix) * w_f / sum(w) + mix * A_f / sum(A)`` where ``w_f = sum over f's edges of
|e| * theta_e / 4`` is f's share of the integrated absolute mean curvature (``theta_e`` the angle
between the normals of the edge's two faces, so a sharp crease of length l and angle theta
carries l * theta / 2, split between its faces), ``A_f`` the face area and ``mix =
curvature_uniform_mix`` a uniform floor, so flat-faced shapes still cover their faces. Points are
uniform inside the drawn face. Faces are drawn as multinomial counts, then the points are
shuffled (the same law as independent draws). On a smooth fine mesh ``w_f ~ A_f * |H|``; on a
CAD shape the faces along creases dominate.

Signed distances come from :mod:`curation.sampling.sdf` (negative inside), exact within ``sdf_band``.

:func:`sample_surface` is the area-uniform sampler of every other stage (repair's quality metrics and
face budget, the geometry and VAE filters, the canonicalizer's features). The shards' draw (``_Surface.draw``)
is a second algorithm for the same law, kept for speed (multinomial face counts and one compiled
float32 pass: bench/bench_sampling.py ``--draws``) and because the shards' points are fixed by it.
"""

import dataclasses
import time

import numpy as np
from numba import njit

from curation.constants import (GRID_BOUND, SDF_BAND, SDF_GRID_RESOLUTION, SDF_RAYS, SIGN_CHECK_SIGMAS,
                                SIGN_CHECK_SLACK, VOXEL_GRID_TOKENS)
from curation.errors import Reject
from curation.repair.check import cross_rows, face_areas
from curation.sampling.pseudo_normals import edge_order
from curation.sampling.sdf import MeshDistance


@dataclasses.dataclass(frozen=True)
class SampleConfig:
    n_surface_uniform: int = 300_000
    n_surface_curvature: int = 300_000
    n_near_uniform: int = 600_000
    near_uniform_sigmas: tuple[float, ...] = (0.005, 0.05)
    near_clip: float = 0.25
    n_near_curvature: int = 300_000
    near_curvature_sigmas: tuple[float, ...] = (0.001, 0.003, 0.006, 0.01, 0.02, 0.04)
    n_space: int = 400_000
    space_bound: float = 1.05
    seed: int = 0                       # run-level salt, mixed with the per-object seed
    curvature_uniform_mix: float = 0.1  # uniform floor of the curvature-weighted draw, in [0, 1]
    sdf_band: float = SDF_BAND          # |sdf| up to this is exact; beyond, bounded (curation.sampling.sdf)
    sdf_grid_resolution: int = SDF_GRID_RESOLUTION  # far-field grid cells along the domain's side
    sdf_rays: int = SDF_RAYS            # parity rays per point for the sign (odd)
    n_threads: int = 1                  # Open3D / distance threads (0 = all cores; a funnel worker has one CPU)
    check_sign: bool = True             # reject when the space points' inside fraction contradicts the volume


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng, area: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n area-uniform surface samples: points (n, 3) float64, unit face normals (n, 3) float64 (winding
    as given) and the (n,) int64 faces they lie on.

    vertices (v, 3), faces (m, 3), any frame; rng: a ``np.random.Generator`` or an int seed
    (``default_rng(seed)``); area: optional (m,) face areas (any common scale), else computed (one
    compiled pass, so millions of faces cost about their index arrays). The draw, for a given
    generator: faces by ``rng.choice(m, n, p=area / area.sum())``, then ``r1, r2 = rng.random((2, n))``
    and the point ``(1 - sqrt r1) a + sqrt r1 (1 - r2) b + sqrt r1 r2 c``. Zero-area faces are never
    drawn. Raises Reject("sample.failed") when the mesh has no area. Hand-written, not
    ``trimesh.sample.sample_surface``: that one draws other points for the same seed (a folded
    parallelogram), which would move every seeded figure downstream, and is ~1.2x slower (bench ``--draws``).
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces).reshape(-1, 3)
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    area = face_areas(v, f) if area is None else np.asarray(area, np.float64)
    total = area.sum()
    if not total > 0:
        raise Reject("sample.failed", "the mesh has no surface area")
    idx = rng.choice(len(f), n, p=area / total)
    r1, r2 = rng.random((2, n, 1))
    a, b, c = (v[f[idx, k]] for k in range(3))
    s = np.sqrt(r1)
    points = a * (1 - s) + b * (s * (1 - r2)) + c * (s * r2)
    cross = cross_rows(b - a, c - a)
    return points, cross / np.maximum(np.linalg.norm(cross, axis=1), 1e-300)[:, None], idx


class _Surface:
    """Per-face data of a mesh for drawing surface points: corners, unit outward normals, weights."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, mix: float):
        self.a, self.b, self.c = (vertices[faces[:, k]] for k in range(3))
        cross = np.cross(self.b - self.a, self.c - self.a)
        norm = np.linalg.norm(cross, axis=1)
        self.area = 0.5 * norm
        if not self.area.sum() > 0:
            raise Reject("sample.failed", "the mesh has no area")
        self.volume = float(np.einsum("ij,ij->i", self.a, cross).sum() / 6.0)
        self.inverted = self.volume < 0                       # inward winding: flip normals to point out
        self.normal = cross / np.where(norm > 0, norm, 1.0)[:, None] * (-1.0 if self.inverted else 1.0)
        self.p_uniform = self.area / self.area.sum()
        self.curvature = _face_curvature(vertices, faces, self.normal)
        total = self.curvature.sum()
        if total > 0 and mix < 1.0:
            self.p_curvature = (1.0 - mix) * self.curvature / total + mix * self.p_uniform
        else:
            self.p_curvature = self.p_uniform
        # float32 copies for drawing (the stored points are float32; the near bounds carry 1e-6 slack)
        self._a, self._e1, self._e2 = (x.astype(np.float32) for x in (self.a, self.b - self.a, self.c - self.a))
        self._normal = self.normal.astype(np.float32)
        self._p = {False: self.p_uniform / self.p_uniform.sum(), True: self.p_curvature / self.p_curvature.sum()}

    def draw(self, rng: np.random.Generator, n: int, curvature: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """n points (n, 3) float32 on the surface, their (n, 3) float32 unit outward face normals and
        (n,) int64 face ids."""
        # kept beside sample_surface for speed: 3-4x less CPU for 600 K points (bench_sampling.py --draws)
        # multinomial face counts, then a uniform shuffle: the same law as n i.i.d. face draws, without
        # a binary search per point; then one compiled pass makes the points (no temporaries)
        face = np.repeat(np.arange(len(self.area)), rng.multinomial(n, self._p[curvature]))
        r1, r2 = rng.random(n, np.float32), rng.random(n, np.float32)
        face = face[rng.permutation(n)]
        return (*_points_on_faces(face, r1, r2, self._a, self._e1, self._e2, self._normal), face)


@njit(cache=True, error_model="numpy")
def _points_on_faces(face, r1, r2, a, e1, e2, normal):
    """Point i uniform on face[i] from two uniforms: a + sqrt(r1) * ((1 - r2) * e1 + r2 * e2), and its
    face normal; (n, 3) float32 each."""
    n = face.shape[0]
    pts = np.empty((n, 3), np.float32)
    nrm = np.empty((n, 3), np.float32)
    for i in range(n):
        f = face[i]
        s = np.sqrt(r1[i])
        u, w = s * (np.float32(1.0) - r2[i]), s * r2[i]
        for k in range(3):
            pts[i, k] = a[f, k] + u * e1[f, k] + w * e2[f, k]
            nrm[i, k] = normal[f, k]
    return pts, nrm


def _face_curvature(vertices: np.ndarray, faces: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(m,) float64 share of integrated |mean curvature| per face: sum over its edges of |e| * theta / 4."""
    m = len(faces)
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = np.minimum(directed[:, 0], directed[:, 1]) * np.int64(len(vertices)) + directed.max(axis=1)
    order = edge_order(key)
    pair = np.flatnonzero(key[order[1:]] == key[order[:-1]])
    if len(pair) == 0:
        return np.zeros(m)
    pair = pair[(np.r_[pair[1:] != pair[:-1] + 1, True]) & (np.r_[True, pair[1:] != pair[:-1] + 1])]  # exactly 2
    e1, e2 = order[pair], order[pair + 1]
    f1, f2 = e1 // 3, e2 // 3
    theta = np.arccos(np.clip(np.einsum("ij,ij->i", normal[f1], normal[f2]), -1.0, 1.0))
    length = np.linalg.norm(vertices[directed[e1, 0]] - vertices[directed[e1, 1]], axis=1)
    w = length * theta / 4.0
    return np.bincount(f1, w, minlength=m) + np.bincount(f2, w, minlength=m)


def _split(n: int, k: int) -> np.ndarray:
    """k group sizes summing to n, as equal as possible (the first groups take the remainder)."""
    return np.full(k, n // k) + (np.arange(k) < n % k)


def _near(surface: _Surface, rng: np.random.Generator, n: int, sigmas, clip: float, curvature: bool):
    """Near-surface points (n, 3) float32, upper bounds (n,) on their |sdf| (the offset lengths) and
    (n,) int64 the faces they were drawn from (a start for the exact distance search)."""
    base, _, face = surface.draw(rng, n, curvature)
    sigma = np.repeat(np.asarray(sigmas, np.float32), _split(n, len(sigmas)))
    offset = np.clip(rng.standard_normal((n, 3), np.float32) * sigma[:, None], -clip, clip)
    # distances are computed at the stored float32 points; the slack covers their rounding (and the base's)
    bound = np.sqrt(np.einsum("ij,ij->i", offset, offset, dtype=np.float64)) + 1e-6 * (1.0 + np.abs(base).max())
    return base + offset, bound, face


def _check_sign(values: np.ndarray, volume: float, bound: float) -> dict:
    """Compare the inside fraction of the uniform space points with |volume| / box volume."""
    n = len(values)
    expected = min(abs(volume) / (2.0 * bound) ** 3, 1.0)
    got = float((values < 0).mean()) if n else expected
    tol = SIGN_CHECK_SIGMAS * np.sqrt(max(expected * (1 - expected), 1e-12) / max(n, 1)) + SIGN_CHECK_SLACK
    if n and abs(got - expected) > tol:
        raise Reject("sample.failed", f"sign test failed: {got:.4f} of space points inside, volume says {expected:.4f}")
    return {"space_inside_fraction": got, "space_inside_expected": expected}


def occupied_voxels(points: np.ndarray, resolution: int = VOXEL_GRID_TOKENS, bound: float = GRID_BOUND) -> int:
    """Unique occupied voxels of a resolution^3 grid over [-bound, bound]^3 (points outside clipped in)."""
    idx = np.clip(np.floor((points + bound) / (2 * bound) * resolution).astype(np.int64), 0, resolution - 1)
    flat = (idx[:, 0] * resolution + idx[:, 1]) * resolution + idx[:, 2]
    return int(np.count_nonzero(np.bincount(flat, minlength=resolution ** 3)))


def sample_object(vertices: np.ndarray, faces: np.ndarray, cfg: SampleConfig, seed: int) -> tuple[dict, dict]:
    """Surface points, normals and SDF samples of a watertight mesh.

    vertices: (n, 3) float64, normalized frame (fits [-1, 1]^3); faces: (m, 3) int64, closed.
    seed: per-object seed (mixed with cfg.seed); equal inputs give bit-identical outputs.
    Returns (samples, metrics). samples has the samples-schema keys: surface_points (N, 3) float32,
    surface_normals (N, 3) float32 unit outward, n_surface_uniform int, sdf_{near_uniform,
    near_curvature,space}_points (M, 3) float32 and _values (M,) float32 signed distance
    (negative inside, normalized units), n_occupied_voxels_128 int.
    Raises Reject("sample.failed") for a mesh without area or when the sign test fails.
    """
    t0 = time.perf_counter()
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    surface = _Surface(v, f, cfg.curvature_uniform_mix)
    rng = [np.random.default_rng(s) for s in np.random.SeedSequence([int(seed), int(cfg.seed)]).spawn(5)]
    pu, nu, _ = surface.draw(rng[0], cfg.n_surface_uniform, curvature=False)
    pc, nc, _ = surface.draw(rng[1], cfg.n_surface_curvature, curvature=True)
    near_u, bound_u, face_u = _near(surface, rng[2], cfg.n_near_uniform, cfg.near_uniform_sigmas, cfg.near_clip, False)
    near_c, bound_c, face_c = _near(surface, rng[3], cfg.n_near_curvature, cfg.near_curvature_sigmas, cfg.near_clip,
                                    True)
    space = rng[4].uniform(-cfg.space_bound, cfg.space_bound, (cfg.n_space, 3)).astype(np.float32)
    t_draw = time.perf_counter() - t0
    values, sdf_info = _distances(v, f, cfg, [near_u, near_c, space], [bound_u, bound_c, None], [face_u, face_c, None])
    samples = {
        "surface_points": np.concatenate([pu, pc]),
        "surface_normals": np.concatenate([nu, nc]),
        "n_surface_uniform": int(cfg.n_surface_uniform),
    }
    for name, pts, val in zip(("near_uniform", "near_curvature", "space"), (near_u, near_c, space), values):
        samples[f"sdf_{name}_points"] = pts
        samples[f"sdf_{name}_values"] = val
    samples["n_occupied_voxels_128"] = occupied_voxels(samples["surface_points"])
    metrics = {"inverted_winding": bool(surface.inverted), "volume": abs(surface.volume),
               "area": float(surface.area.sum()), "draw_s": t_draw, **sdf_info}
    if cfg.check_sign:
        metrics.update(_check_sign(values[2], surface.volume, cfg.space_bound))
    metrics["sample_s"] = time.perf_counter() - t0
    return samples, metrics


def _distances(v: np.ndarray, f: np.ndarray, cfg: SampleConfig, sets: list, bounds: list,
               seeds: list) -> tuple[list, dict]:
    """Signed distances of several point sets in one query (per set: its |sdf| upper bounds and the
    faces its points were drawn from, or None); returns per-set (k,) float32 and sdf metrics."""
    reach = max(cfg.space_bound, float(np.abs(v).max()) + cfg.near_clip) + 0.01
    field = MeshDistance(v, f, domain=(np.full(3, -reach), np.full(3, reach)), band=cfg.sdf_band,
                         resolution=cfg.sdf_grid_resolution, n_rays=cfg.sdf_rays, n_threads=cfg.n_threads)
    points = np.concatenate(sets)
    upper = np.concatenate([np.full(len(p), np.inf) if b is None else b for p, b in zip(sets, bounds)])
    seed = np.concatenate([np.full(len(p), -1, np.int64) if s is None else s for p, s in zip(sets, seeds)])
    values, info = field.signed_distance(points, upper, seed)
    split = np.cumsum([len(p) for p in sets])[:-1]
    metrics = {f"sdf_{k}": val for k, val in info.items()}
    metrics.update(sdf_build_s=field.build_s, sdf_grid_step=field.h, sdf_cover_samples=field.n_cover_samples)
    return np.split(values, split), metrics
