"""Fast signed distance to a watertight triangle mesh: exact near the surface, bounded error far away.

Why not just ``RaycastingScene.compute_signed_distance``: Embree's closest-point query cannot prune
far from the surface (deep inside a sphere every triangle is about equally far), so it runs at
~5-100 K points/s there against ~0.5 M points/s near the surface. A k-d tree over surface samples
has the same problem (measured: 1-30 K points/s inside a sphere).

Algorithm (:class:`MeshDistance`), with ``h`` the grid step and ``eps_c = cover_spacing / sqrt(3)``:

1. Sign: for exact (near) points, from the closest point's angle-weighted pseudo-normal (face, edge
   or vertex; exact for a closed, consistently wound mesh), cross-checked against ray parity on
   1000 points (fallback to rays everywhere on disagreement or inconsistent winding); for far
   points, the sign of their grid region: voxels certified free of surface (step 4's lower bound at
   the centre exceeds the half diagonal) are grouped into 6-connected regions, which the surface
   cannot cross, so each region has one sign, found once by ray parity (Open3D
   ``compute_occupancy``, 9 rays, majority) from one of its voxel centres. A point whose voxel is
   not certified free (or that lies outside the grid) gets its own ``n_rays`` parity rays.
   Negative inside.
2. Covering samples S: every vertex, plus a barycentric lattice on each face longer than the cover
   spacing. Every point of a triangle lies within (longest edge) / sqrt(3) of a corner (the
   circumradius of an acute triangle, at most half an edge otherwise), so every surface point is
   within ``eps_c`` of a sample.
3. Grid: the voxels (step h, over ``domain``) holding a sample are marked, one sample kept per
   voxel; ``scipy.ndimage.distance_transform_edt`` gives every voxel centre n its exact distance
   E(n) to the nearest marked centre and which one it is (linear time, no matter how deep).
4. For a query x and the 8 voxel centres n_i around it: upper bound U = min_i |x - s_i| over the
   samples kept in the nearest marked voxels of the n_i (samples lie on the surface, so U >= |d|);
   lower bound L = max_i (E(n_i) - |x - n_i|) - eps_c - h*sqrt(3)/2 (1-Lipschitz; every surface point
   is within eps_c + h*sqrt(3)/2 of a marked centre), minus x's distance to the grid if outside it.
5. Points with L <= band (which includes every point with |d| <= band) get the exact Embree
   closest point, which is fast there. The others get U (or a caller's tighter known upper bound).
6. The exact queries run in Z-order (Morton) of their points: Embree is ~1.8x faster on coherent
   batches; the grid look-ups of the other points run in voxel order.

Guarantee: exact (float32) wherever ``|d| <= band``; elsewhere ``0 <= |d_est| - |d| <= U - L``,
reported per call (``far_bound_max``) and never above ``2*sqrt(3)*h + eps_c`` (the worst case:
0.073 at the default 128 cells over [-1.26, 1.26]^3; per call typically ~0.055). Measured on
armadillo / an icosphere: mean overestimate 1.8e-3 / 0.8e-3, p99 8e-3 / 4e-3, max 0.016 / 0.011
(bench/bench_sampling.py).
"""

import math
import time

import numpy as np
from scipy import ndimage

from curation.constants import (SDF_BAND, SDF_COVER_FRACTION, SDF_GRID_RESOLUTION, SDF_MAX_COVER_SAMPLES,
                                SDF_RAYS, SIGN_CHECK_CLEARANCE, SIGN_CHECK_MAX_DISAGREE, SIGN_CHECK_POINTS)
from curation.mesh.pseudo_normals import PseudoNormals


_REGION_RAYS = 9   # parity rays cast from one voxel centre per surface-free grid region (its sign)


def _o3d():
    """Open3D, imported lazily (it is slow to import and only this module needs it)."""
    import open3d as o3d
    return o3d


def _scene(vertices: np.ndarray, faces: np.ndarray, n_threads: int):
    o3d = _o3d()
    scene = o3d.t.geometry.RaycastingScene(nthreads=n_threads)
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)))
    return scene


def _spread_bits(x: np.ndarray) -> np.ndarray:
    """Interleave two zero bits after each of the low 21 bits of x (int64): the Morton-code step."""
    x = x & 0x1FFFFF
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        x = (x | (x << shift)) & mask
    return x


def morton_order(points: np.ndarray, bits: int = 10) -> np.ndarray:
    """(k,) int64 permutation sorting (k, 3) points along a Z-order curve over their bounding box.

    Embree's queries run about 1.8x faster on spatially coherent batches (measured, armadillo).
    """
    lo, hi = points.min(0), points.max(0)
    g = ((points - lo) / max(float((hi - lo).max()), 1e-30) * ((1 << bits) - 1)).astype(np.int64)
    code = _spread_bits(g[:, 0]) | (_spread_bits(g[:, 1]) << 1) | (_spread_bits(g[:, 2]) << 2)
    return np.argsort(code)


def cover_samples(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> np.ndarray:
    """Points on the surface such that every surface point is within ``spacing / sqrt(3)`` of one.

    vertices: (n, 3) float64; faces: (m, 3) int64; spacing: the longest lattice edge, same units.
    Returns (k, 3) float64: the referenced vertices plus barycentric lattices on faces whose
    longest edge exceeds ``spacing`` (points shared by neighbouring faces may repeat).
    """
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    longest = np.sqrt(np.max([((b - a) ** 2).sum(1), ((c - b) ** 2).sum(1), ((a - c) ** 2).sum(1)], axis=0))
    steps = np.ceil(longest / spacing).astype(np.int64)
    parts = [vertices[np.bincount(faces.ravel(), minlength=len(vertices)) > 0]]
    for k in np.unique(steps[steps > 1]):
        sel = np.flatnonzero(steps == k)
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        keep = (i + j <= k) & ~(((i == 0) | (i == k)) & (j == 0) | ((i == 0) & (j == k)))
        u, w = i[keep] / k, j[keep] / k                                   # (p,) barycentric of b and c
        pts = a[sel, None] + u[None, :, None] * (b - a)[sel, None] + w[None, :, None] * (c - a)[sel, None]
        parts.append(pts.reshape(-1, 3))
    return np.concatenate(parts)


def _n_cover(faces_longest: np.ndarray, n_vertices: int, spacing: float) -> int:
    """How many points :func:`cover_samples` makes (to coarsen before allocating)."""
    k = np.maximum(np.ceil(faces_longest / spacing), 1)
    return int(n_vertices + ((k + 1) * (k + 2) / 2 - 3).sum())


class MeshDistance:
    """Prepared signed-distance queries against one watertight mesh (build once, query many times).

    vertices: (n, 3) float64, faces: (m, 3) int64, any frame (distances come out in its units).
    domain: (lo (3,), hi (3,)) box of the far-field grid (queries outside it stay correct, with a
    looser bound); default the mesh bounding box grown by 25% of its longest side on every side.
    band: |d| up to this is exact; resolution: grid cells along the domain's longest side;
    n_rays: odd number of parity rays for the sign; n_threads: 0 = all cores.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, domain: tuple | None = None,
                 band: float = SDF_BAND, resolution: int = SDF_GRID_RESOLUTION, n_rays: int = SDF_RAYS,
                 n_threads: int = 0):
        t0 = time.perf_counter()
        vertices = np.asarray(vertices, np.float64)
        faces = np.asarray(faces, np.int64)
        self.band, self.n_rays, self.n_threads = float(band), int(n_rays), int(n_threads)
        self.scene = _scene(vertices, faces, self.n_threads)
        self.pseudo = PseudoNormals(vertices, faces)
        if domain is None:
            lo, hi = vertices.min(0), vertices.max(0)
            pad = 0.25 * float((hi - lo).max())
            domain = (lo - pad, hi + pad)
        self._build_grid(vertices, faces, np.asarray(domain[0], np.float64), np.asarray(domain[1], np.float64),
                         int(resolution))
        self.build_s = time.perf_counter() - t0

    def _build_grid(self, vertices, faces, lo, hi, resolution):
        self.h = float((hi - lo).max()) / resolution
        self.shape = tuple(int(n) for n in np.maximum(np.ceil((hi - lo) / self.h), 2))
        self.lo = lo
        a, b, c = (vertices[faces[:, i]] for i in range(3))
        longest = np.sqrt(np.max([((b - a) ** 2).sum(1), ((c - b) ** 2).sum(1), ((a - c) ** 2).sum(1)], axis=0))
        spacing = SDF_COVER_FRACTION * self.h
        while _n_cover(longest, len(vertices), spacing) > SDF_MAX_COVER_SAMPLES:
            spacing *= 1.5
        samples = cover_samples(vertices, faces, spacing)
        cell = np.floor((samples - lo) / self.h).astype(np.int64)
        contained = bool(np.all((cell >= 0) & (cell < np.array(self.shape))))   # else no region signs
        cell = np.clip(cell, 0, np.array(self.shape) - 1)
        flat = np.ravel_multi_index(cell.T, self.shape)
        sample_of = np.full(int(np.prod(self.shape)), -1, np.int64)
        sample_of[flat] = np.arange(len(flat))                   # one sample kept per marked voxel
        empty = (sample_of < 0).reshape(self.shape)
        # outside the samples' voxels the shift to the centre is at most half the diagonal
        self.eps = spacing / math.sqrt(3.0) + self.h * math.sqrt(3.0) / 2.0
        index = ndimage.distance_transform_edt(empty, return_distances=False, return_indices=True)
        nearest = np.ravel_multi_index(tuple(index), self.shape).ravel()          # nearest marked voxel
        sq = np.zeros(self.shape, np.float32)
        for k in range(3):
            axis = np.arange(self.shape[k], dtype=np.int32).reshape([-1 if i == k else 1 for i in range(3)])
            sq += np.square((index[k] - axis).astype(np.float32))
        self.node_e = (np.sqrt(sq) * np.float32(self.h)).ravel()                 # E(n), exact
        self.node_s = samples.astype(np.float32)[sample_of[nearest]]             # its kept sample
        # voxels certified free of surface (d(centre) >= E - eps > half diagonal), 6-connected regions
        free = contained & (self.node_e > np.float32(self.eps + self.h * math.sqrt(3.0) / 2.0) * np.float32(1.0 + 1e-5))
        labels, self.n_regions = ndimage.label(free.reshape(self.shape))
        self.region = labels.ravel()
        self._region_inside = None
        self.n_cover_samples = len(samples)
        self.cover_spacing = spacing

    def _tensor(self, points: np.ndarray):
        return _o3d().core.Tensor(np.ascontiguousarray(points, np.float32))

    def is_inside(self, points: np.ndarray) -> np.ndarray:
        """(k,) bool: ray-parity inside test (majority of ``n_rays`` rays) for (k, 3) points."""
        occ = self.scene.compute_occupancy(self._tensor(points), nthreads=self.n_threads, nsamples=self.n_rays)
        return occ.numpy() > 0.5

    def exact_distance(self, points: np.ndarray) -> np.ndarray:
        """(k,) float32 exact unsigned distance (Embree closest point); slow far from the surface."""
        if len(points) == 0:
            return np.zeros(0, np.float32)
        return self.scene.compute_distance(self._tensor(points), nthreads=self.n_threads).numpy()

    def exact_signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(k,) float64 exact signed distance: Embree closest point, sign from its pseudo-normal."""
        if len(points) == 0:
            return np.zeros(0)
        p32 = np.ascontiguousarray(points, np.float32)
        r = self.scene.compute_closest_points(_o3d().core.Tensor(p32), nthreads=self.n_threads)
        diff = p32.astype(np.float64) - r["points"].numpy()
        normal = self.pseudo.normal(r["primitive_ids"].numpy().astype(np.int64), r["primitive_uvs"].numpy())
        dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        return np.where(np.einsum("ij,ij->i", diff, normal) < 0, -dist, dist)

    def _signs_agree(self, points: np.ndarray, signed: np.ndarray) -> bool:
        """Cross-check pseudo-normal signs against ray parity on a few points clear of the surface.

        A self-intersecting or doubly covered mesh can be consistently wound and still have
        pseudo-normal signs that contradict parity; then the caller uses rays everywhere.
        """
        clear = np.flatnonzero(np.abs(signed) > SIGN_CHECK_CLEARANCE)
        if len(clear) == 0:
            return True
        pick = clear[np.linspace(0, len(clear) - 1, min(len(clear), SIGN_CHECK_POINTS)).astype(np.int64)]
        disagree = np.mean(self.is_inside(points[pick]) != (signed[pick] < 0))
        return bool(disagree <= SIGN_CHECK_MAX_DISAGREE)

    def _corners(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flat index (k,) of the lower voxel centre around each point, x - that centre (k, 3) float32,
        and each point's distance (k,) to the box of voxel centres (0 inside)."""
        g = (points - self.lo) / self.h - 0.5                   # voxel-centre coordinates
        inside = np.clip(g, 0.0, np.array(self.shape) - 1.0)
        outside = np.linalg.norm(g - inside, axis=1) * self.h
        base = np.minimum(np.floor(inside).astype(np.int64), np.array(self.shape) - 2)
        frac = ((inside - base) * self.h).astype(np.float32)
        return np.ravel_multi_index(base.T, self.shape), frac, outside

    def _region_signs(self) -> np.ndarray:
        """(n_regions + 1,) bool: inside flag per free region (index 0 unused), by parity rays cast from
        one voxel centre of each region (``_REGION_RAYS`` rays, majority), computed once."""
        if self._region_inside is None:
            rep = np.zeros(self.n_regions + 1, np.int64)
            rep[self.region] = np.arange(len(self.region))           # any voxel of each region
            centre = self.lo + (np.stack(np.unravel_index(rep[1:], self.shape), axis=1) + 0.5) * self.h
            occ = self.scene.compute_occupancy(self._tensor(centre), nthreads=self.n_threads,
                                               nsamples=max(self.n_rays, _REGION_RAYS))
            self._region_inside = np.concatenate([[False], occ.numpy() > 0.5])
        return self._region_inside

    def region_inside(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For (k, 3) points: (k,) bool resolved (the point's voxel is a certified surface-free voxel,
        so it shares the sign of its whole region) and (k,) bool inside (meaningful where resolved)."""
        cell = np.floor((points - self.lo) / self.h).astype(np.int64)
        ok = np.all((cell >= 0) & (cell < np.array(self.shape)), axis=1)
        label = np.zeros(len(points), np.int64)
        label[ok] = self.region[np.ravel_multi_index(cell[ok].T, self.shape)]
        resolved = label > 0
        if not resolved.any():
            return resolved, resolved.copy()
        return resolved, self._region_signs()[label]

    def _strides(self):
        return zip(np.ndindex(2, 2, 2), np.ravel_multi_index(np.array(list(np.ndindex(2, 2, 2))).T, self.shape))

    def grid_lower(self, points: np.ndarray) -> np.ndarray:
        """(k,) float64 certified lower bound on the unsigned distance of (k, 3) points (module doc, step 4)."""
        return self._lower(*self._corners(points))

    def _lower(self, flat: np.ndarray, frac: np.ndarray, outside: np.ndarray) -> np.ndarray:
        lower = np.full(len(flat), -np.inf, np.float32)
        h = np.float32(self.h)
        sq = [(np.square(frac[:, k]), np.square(h - frac[:, k])) for k in range(3)]   # per axis, corner 0 / 1
        for (i, j, k), stride in self._strides():
            to_node = np.sqrt(sq[0][i] + sq[1][j] + sq[2][k])                        # |x - n_ijk|
            lower = np.maximum(lower, self.node_e[flat + stride] - to_node)
        lower = lower.astype(np.float64)
        return np.maximum(lower - self.eps - outside - 1e-6 * (1.0 + np.abs(lower)), 0.0)   # float32 slack

    def grid_upper(self, points: np.ndarray) -> np.ndarray:
        """(k,) float64 upper bound (the estimate): distance to the nearest of 8 kept surface samples."""
        return self._upper(points, self._corners(points)[0])

    def _upper(self, points: np.ndarray, flat: np.ndarray) -> np.ndarray:
        p32 = points.astype(np.float32)
        upper = np.full(len(points), np.inf, np.float32)
        for _, stride in self._strides():
            t = p32 - self.node_s[flat + stride]
            upper = np.minimum(upper, np.einsum("ij,ij->i", t, t))
        return np.sqrt(upper).astype(np.float64)

    def grid_bounds(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Certified (lower, upper) bounds (k,) float64 on the unsigned distance of (k, 3) points."""
        return self.grid_lower(points), self.grid_upper(points)

    def split(self, points: np.ndarray, upper_bound: np.ndarray | None) -> tuple:
        """Which points need the exact query: (near index, far index, far estimate, far lower bound)."""
        n = len(points)
        bound = np.full(n, np.inf) if upper_bound is None else np.asarray(upper_bound, np.float64)
        near = bound <= self.band
        rest = np.flatnonzero(~near)
        flat, frac, outside = self._corners(points[rest])
        by_cell = np.argsort(flat)                                  # coherent grid gathers below
        rest, flat, frac, outside = rest[by_cell], flat[by_cell], frac[by_cell], outside[by_cell]
        lower = self._lower(flat, frac, outside)
        is_far = lower > self.band
        near[rest[~is_far]] = True
        far = rest[is_far]
        estimate = np.minimum(self._upper(points[far], flat[is_far]), bound[far])
        return np.flatnonzero(near), far, estimate, lower[is_far]

    def signed_distance(self, points: np.ndarray, upper_bound: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
        """(k,) float32 signed distance, negative inside, and an info dict (counts, seconds, error bound).

        points: (k, 3) float, mesh frame; upper_bound: optional (k,) float, known ``>= |d|`` per point.
        Exact where ``|d| <= band`` (sign from pseudo-normals, or rays if the winding is inconsistent);
        elsewhere the grid estimate, overestimating ``|d|`` by at most ``info["far_bound_max"]``,
        with the ray-parity sign.
        """
        points = np.asarray(points, np.float64).reshape(-1, 3)
        if len(points) == 0:
            return np.zeros(0, np.float32), {"n_points": 0, "n_exact": 0, "n_far": 0}
        t0 = time.perf_counter()
        near, far, estimate, lower = self.split(points, upper_bound)
        near = near[morton_order(points[near])] if len(near) else near                   # only the exact queries need Z-order
        t1 = time.perf_counter()
        out = np.empty(len(points), np.float64)
        use_pseudo = self.pseudo.ok
        near_points = points[near]
        if use_pseudo:
            out[near] = exact = self.exact_signed_distance(near_points)
            use_pseudo = self._signs_agree(near_points, exact)
        else:
            out[near] = self.exact_distance(near_points)
        out[far] = estimate
        t2 = time.perf_counter()
        signed = far if use_pseudo else np.arange(len(points))
        resolved, inside = self.region_inside(points[signed])
        ray = signed[~resolved]
        if len(ray):
            inside[~resolved] = self.is_inside(points[ray])
        out[signed] = np.where(inside, -np.abs(out[signed]), np.abs(out[signed]))
        width = estimate - lower
        info = {"n_points": len(points), "n_exact": int(len(near)), "n_far": int(len(far)),
                "n_rays_cast": int(len(ray)) * self.n_rays, "n_region_sign": int(resolved.sum()), "grid_s": t1 - t0, "exact_s": t2 - t1,
                "sign_s": time.perf_counter() - t2, "far_bound_max": float(width.max()) if len(far) else 0.0,
                "far_bound_mean": float(width.mean()) if len(far) else 0.0, "pseudo_normal_sign": use_pseudo}
        return out.astype(np.float32), info


def signed_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                    upper_bound: np.ndarray | None = None, band: float = SDF_BAND,
                    resolution: int = SDF_GRID_RESOLUTION, n_rays: int = SDF_RAYS,
                    n_threads: int = 0) -> tuple[np.ndarray, dict]:
    """Signed distance from (k, 3) points to a watertight mesh, negative inside.

    vertices: (n, 3) float64, faces: (m, 3) int64; points: (k, 3) float, same frame and units.
    upper_bound: optional (k,) float with ``|d| <= upper_bound`` known per point (saves grid work).
    Returns (values (k,) float32, info dict). Exact (float32) wherever ``|d| <= band``; elsewhere
    ``|values|`` overestimates ``|d|`` by at most ``info["far_bound_max"]`` (certified, per call).
    The grid spans the bounding box of the mesh and the points. Build a :class:`MeshDistance` to
    query one mesh repeatedly.
    """
    points = np.asarray(points, np.float64).reshape(-1, 3)
    both = np.concatenate([np.asarray(vertices, np.float64), points])
    lo, hi = both.min(0), both.max(0)
    pad = 0.02 * float((hi - lo).max())
    field = MeshDistance(vertices, faces, domain=(lo - pad, hi + pad), band=band, resolution=resolution,
                         n_rays=n_rays, n_threads=n_threads)
    values, info = field.signed_distance(points, upper_bound)
    info.update(build_s=field.build_s, n_cover_samples=field.n_cover_samples, grid_step=field.h)
    return values, info


def signed_distance_naive(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                          n_threads: int = 0) -> np.ndarray:
    """Reference: Open3D ``RaycastingScene.compute_signed_distance`` (exact everywhere, slow far away).

    Same frames and sign as :func:`signed_distance`; returns (k,) float32.
    """
    scene = _scene(vertices, faces, n_threads)
    query = _o3d().core.Tensor(np.ascontiguousarray(points, np.float32))
    return scene.compute_signed_distance(query, nthreads=n_threads).numpy()
