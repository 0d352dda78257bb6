"""Fast signed distance to a watertight triangle mesh: exact near the surface, bounded error far away.

Why not just ``RaycastingScene.compute_signed_distance``: Embree's closest-point query cannot prune
far from the surface (deep inside a sphere every triangle is about equally far), so it runs at
~5-100 K points/s there against ~0.5 M points/s near the surface. A k-d tree over surface samples
has the same problem (measured: 1-30 K points/s inside a sphere). So: exact only in the band, where
a closest-face search prunes well, and a certified grid bound beyond it.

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
   voxel; a separable feature transform (:func:`feature_transform`, Felzenszwalb-Huttenlocher
   lower envelopes, exact) gives every voxel centre n its distance E(n) to the nearest marked
   centre and which one it is (linear time, no matter how deep).
4. For a query x and the 8 voxel centres n_i around it: upper bound U = min_i |x - s_i| over the
   samples kept in the nearest marked voxels of the n_i (samples lie on the surface, so U >= |d|);
   lower bound L = max_i (E(n_i) - |x - n_i|) - eps_c - h*sqrt(3)/2 (1-Lipschitz; every surface point
   is within eps_c + h*sqrt(3)/2 of a marked centre), minus x's distance to the grid if outside it.
   A caller's known upper bound (a near-surface point's offset length) <= band skips this step.
5. Points with L <= band (which includes every point with |d| <= band) get an exact closest-face
   query (:mod:`curation.sampling.bvh`: a compiled BVH with per-leaf candidate lists), started
   from a seed face (the face the point was drawn from, or the face of the sample that gave U) and
   capped just above the band: a point with no face under the cap is certified |d| > band and
   joins the far points, with its seed face's distance (<= U) as estimate and L := band. The others
   get U (or a caller's tighter known upper bound). The exact queries run in the tree's face order
   of their seeds (coherent: they reuse cached nodes).

Guarantee: exact (float64 arithmetic on the float64 mesh, stored as float32) wherever
``|d| <= band``; elsewhere ``0 <= |d_est| - |d| <= U - L``, reported per call (``far_bound_max``)
and never above ``2*sqrt(3)*h + eps_c`` (the worst case: 0.073 at the default 128 cells over
[-1.26, 1.26]^3; per call typically 0.055-0.061; tested as a property in
tests/curation/sampling/test_sdf.py). Measured on armadillo / an icosphere (bench/bench_sampling.py,
20000 random SDF points): max |error| in the band 6e-8 / 9e-8 against Open3D (float32); far
points: mean overestimate 1.9e-3 / 1.0e-3, p99 8.5e-3 / 5.3e-3, max 0.014 / 0.011; sign agreement
1.0 on both.

Cost: the exact band dominates (~1 us per point on one thread, ~2-3x faster than Embree's
closest-point query on the same points); the kernels are numba-compiled and cached on disk
(the first process pays ~20 CPU-s of compile, later ones ~1 CPU-s of loading: bench ``--cold``).
"""

import math
import time

import numpy as np
from numba import njit
from scipy import ndimage

from curation.constants import (SDF_BAND, SDF_COVER_FRACTION, SDF_GRID_RESOLUTION, SDF_MAX_COVER_SAMPLES,
                                SDF_RAYS, SDF_TREE_MAX_FACES, SIGN_CHECK_CLEARANCE, SIGN_CHECK_MAX_DISAGREE, SIGN_CHECK_POINTS)
from curation.geometry.distance import inside, mesh_scene, tensor
from curation.sampling.bvh import TriangleBVH, aligned_f32, morton_codes
from curation.sampling.pseudo_normals import PseudoNormals


_REGION_RAYS = 9   # parity rays cast from one voxel centre per surface-free grid region (its sign)


def morton_order(points: np.ndarray, bits: int = 10) -> np.ndarray:
    """(k,) int64 permutation sorting (k, 3) points along a Z-order curve over their bounding box."""
    return np.argsort(morton_codes(points, bits))


def cover_samples(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> np.ndarray:
    """Points on the surface such that every surface point is within ``spacing / sqrt(3)`` of one.

    vertices: (n, 3) float64; faces: (m, 3) int64; spacing: the longest lattice edge, same units.
    Returns (k, 3) float64: the referenced vertices plus barycentric lattices on faces whose
    longest edge exceeds ``spacing`` (points shared by neighbouring faces may repeat).
    """
    return _cover(vertices, faces, spacing)[0]


def _cover(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`cover_samples` and (k,) int64 a face holding each sample."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    longest = np.sqrt(np.max([((b - a) ** 2).sum(1), ((c - b) ** 2).sum(1), ((a - c) ** 2).sum(1)], axis=0))
    steps = np.ceil(longest / spacing).astype(np.int64)
    vertex_face = np.full(len(vertices), -1, np.int64)
    vertex_face[faces.ravel()] = np.repeat(np.arange(len(faces)), 3)          # a face at each vertex
    used = vertex_face >= 0
    parts, owner = [vertices[used]], [vertex_face[used]]
    for k in np.unique(steps[steps > 1]):
        sel = np.flatnonzero(steps == k)
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        keep = (i + j <= k) & ~(((i == 0) | (i == k)) & (j == 0) | ((i == 0) & (j == k)))
        u, w = i[keep] / k, j[keep] / k                                   # (p,) barycentric of b and c
        pts = a[sel, None] + u[None, :, None] * (b - a)[sel, None] + w[None, :, None] * (c - a)[sel, None]
        parts.append(pts.reshape(-1, 3))
        owner.append(np.repeat(sel, len(u)))
    return np.concatenate(parts), np.concatenate(owner)


def _n_cover(faces_longest: np.ndarray, n_vertices: int, spacing: float) -> int:
    """How many points :func:`cover_samples` makes (to coarsen before allocating)."""
    k = np.maximum(np.ceil(faces_longest / spacing), 1)
    return int(n_vertices + ((k + 1) * (k + 2) / 2 - 3).sum())


@njit(cache=True, error_model="numpy")
def _grid_kernel(points, index, lo, h, shape, cell, celli, eps):
    """Per point points[index[i]]: the certified lower bound (module doc, step 4), the upper bound
    (nearest of the 8 corners' kept samples), that sample's face, and the region label of the
    point's voxel (0: not a certified surface-free voxel, or outside the grid). cell: (n_voxels, 8)
    float32 records (kept sample xyz, E, then as int32 bits its face and the voxel's region)."""
    k = index.shape[0]
    ny, nz = shape[1], shape[2]
    lower = np.empty(k, np.float64)
    upper = np.empty(k, np.float64)
    face = np.empty(k, np.int64)
    label = np.zeros(k, np.int64)
    base = np.empty(3, np.int64)
    frac = np.empty(3, np.float64)
    p = np.empty(3, np.float64)
    own = np.empty(3, np.int64)
    for i in range(k):
        q = index[i]
        out2 = 0.0
        cell_ok = True
        for a in range(3):
            p[a] = np.float64(points[q, a])
            u = (p[a] - lo[a]) / h
            c = np.floor(u)
            if c < 0.0 or c >= shape[a]:
                cell_ok = False
            own[a] = np.int64(c) if cell_ok else 0
            g = u - 0.5                                            # voxel-centre coordinates
            inside = min(max(g, 0.0), shape[a] - 1.0)
            out2 += (g - inside) * (g - inside)
            b = min(np.int64(np.floor(inside)), shape[a] - 2)
            base[a] = b
            frac[a] = (inside - b) * h
        if cell_ok:
            label[i] = celli[(own[0] * ny + own[1]) * nz + own[2], 5]
        best_l = -np.inf
        best_u = np.inf
        best_f = -1
        for di in range(2):
            ox = frac[0] if di == 0 else h - frac[0]
            for dj in range(2):
                oy = frac[1] if dj == 0 else h - frac[1]
                for dk in range(2):
                    oz = frac[2] if dk == 0 else h - frac[2]
                    node = ((base[0] + di) * ny + base[1] + dj) * nz + base[2] + dk
                    best_l = max(best_l, np.float64(cell[node, 3]) - np.sqrt(ox * ox + oy * oy + oz * oz))
                    sx, sy, sz = p[0] - cell[node, 0], p[1] - cell[node, 1], p[2] - cell[node, 2]
                    d2 = sx * sx + sy * sy + sz * sz
                    if d2 < best_u:
                        best_u, best_f = d2, celli[node, 4]
        lower[i] = max(best_l - eps - np.sqrt(out2) * h - 1e-6 * (1.0 + abs(best_l)), 0.0)   # float32 slack
        upper[i] = np.sqrt(best_u)
        face[i] = best_f
    return lower, upper, face, label


@njit(cache=True, error_model="numpy")
def _envelope_pass(g, feat, bases, length, step, g_out, feat_out):
    """One separable pass of the squared Euclidean distance transform with features (the lower
    envelope of parabolas, Felzenszwalb & Huttenlocher 2012): on each line (start ``bases[i]``,
    ``length`` sites ``step`` apart of the flat arrays), g_out[q] = min over sites p of
    g[p] + (q - p)^2 and feat_out[q] = feat[that p]. g: float32 integers, inf where there is no site
    (the envelope's breakpoints are computed in float64)."""
    v = np.empty(length, np.int64)
    z = np.empty(length + 1, np.float64)
    for base in bases:
        k = -1
        s = -np.inf
        for p in range(length):
            gp = np.float64(g[base + p * step])
            if gp == np.inf:
                continue
            while k >= 0:
                q = v[k]
                s = ((gp + p * p) - (np.float64(g[base + q * step]) + q * q)) / (2.0 * (p - q))
                if s > z[k]:
                    break
                k -= 1
            k += 1
            v[k] = p
            z[k] = -np.inf if k == 0 else s
        if k < 0:
            for q in range(length):
                g_out[base + q * step] = np.inf
                feat_out[base + q * step] = -1
            continue
        z[k + 1] = np.inf
        j = 0
        for q in range(length):
            while z[j + 1] < q:
                j += 1
            p = v[j]
            g_out[base + q * step] = g[base + p * step] + np.float32((q - p) * (q - p))
            feat_out[base + q * step] = feat[base + p * step]


def feature_transform(marked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact squared distance (in voxels, float32: integers) from every voxel of a 3D grid to the
    nearest marked voxel, and that voxel's flat index (int32); both flat (C order). marked: 3D bool,
    not all False, fewer than 2^31 voxels."""
    shape = marked.shape
    flat = marked.ravel()
    g = np.where(flat, np.float32(0.0), np.float32(np.inf))                # integers: exact in float32
    feat = np.where(flat, np.arange(flat.size, dtype=np.int32), np.int32(-1))
    g2, feat2 = np.empty_like(g), np.empty_like(feat)
    strides = (shape[1] * shape[2], shape[2], 1)
    for axis in (2, 1, 0):
        others = [np.arange(n) * st for a, (n, st) in enumerate(zip(shape, strides)) if a != axis]
        bases = (others[0][:, None] + others[1][None, :]).ravel()
        _envelope_pass(g, feat, bases, shape[axis], strides[axis], g2, feat2)
        g, g2, feat, feat2 = g2, g, feat2, feat
    return g, feat


@njit(cache=True, error_model="numpy")
def _cell_records(sq, feat, h, samples, sample_face, sample_of, cell, celli):
    """Fill the grid records from the feature transform (sq: squared voxel distance to the nearest
    marked voxel, feat: its flat index): E (the distance, float32), its kept sample and its face."""
    hf = np.float32(h)
    for v in range(sq.shape[0]):
        s = sample_of[feat[v]]
        cell[v, 0] = samples[s, 0]
        cell[v, 1] = samples[s, 1]
        cell[v, 2] = samples[s, 2]
        cell[v, 3] = np.sqrt(np.float32(sq[v])) * hf
        celli[v, 4] = sample_face[s]


class MeshDistance:
    """Prepared signed-distance queries against one watertight mesh (build once, query many times).

    vertices: (n, 3) float64, faces: (m, 3) int64, any frame (distances come out in its units).
    domain: (lo (3,), hi (3,)) box of the far-field grid (queries outside it stay correct, with a
    looser bound); default the mesh bounding box grown by 25% of its longest side on every side.
    band: |d| up to this is exact; resolution: grid cells along the domain's longest side;
    n_rays: odd number of parity rays for the sign; n_threads: Open3D ray threads (0 = all cores;
    the exact and grid kernels run on one thread).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, domain: tuple | None = None,
                 band: float = SDF_BAND, resolution: int = SDF_GRID_RESOLUTION, n_rays: int = SDF_RAYS,
                 n_threads: int = 0, tree_max_faces: int = SDF_TREE_MAX_FACES):
        t0 = time.perf_counter()
        vertices = np.asarray(vertices, np.float64)
        faces = np.asarray(faces, np.int64)
        self.band, self.n_rays, self.n_threads = float(band), int(n_rays), int(n_threads)
        self.scene = mesh_scene(vertices, faces, self.n_threads)
        self.pseudo = PseudoNormals(vertices, faces)
        # The compiled tree wins on meshes up to ~1e5-1e6 faces; on multi-million-face repaired meshes its
        # leaf lists cost more memory and time than Embree's BVH (measured 2026-12-16 on armadillo repaired at
        # 1024, 5.1M faces: sample_object 47 vs 34 CPU-s, peak 6.5 vs 3.8 GB), so those use Embree.
        self.bvh = TriangleBVH(vertices, faces, self.pseudo) if len(faces) <= tree_max_faces else None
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
        samples, sample_face = _cover(vertices, faces, spacing)
        cell = np.floor((samples - lo) / self.h).astype(np.int64)
        contained = bool(np.all((cell >= 0) & (cell < np.array(self.shape))))   # else no region signs
        cell = np.clip(cell, 0, np.array(self.shape) - 1)
        flat = np.ravel_multi_index(cell.T, self.shape)
        sample_of = np.full(int(np.prod(self.shape)), -1, np.int64)
        sample_of[flat] = np.arange(len(flat))                   # one sample kept per marked voxel
        empty = (sample_of < 0).reshape(self.shape)
        # outside the samples' voxels the shift to the centre is at most half the diagonal
        self.eps = spacing / math.sqrt(3.0) + self.h * math.sqrt(3.0) / 2.0
        sq, nearest = feature_transform(~empty)                             # nearest marked voxel, exact
        self.cell = aligned_f32(int(np.prod(self.shape)), 8)          # per voxel: kept sample, E, face, region
        celli = self.cell.view(np.int32)
        _cell_records(sq, nearest, self.h, samples.astype(np.float32), sample_face, sample_of, self.cell, celli)
        self.node_e = self.cell[:, 3]                                        # E(n), exact (float32)
        # voxels certified free of surface (d(centre) >= E - eps > half diagonal), 6-connected regions
        free = contained & (self.node_e > np.float32(self.eps + self.h * math.sqrt(3.0) / 2.0) * np.float32(1.0 + 1e-5))
        labels, self.n_regions = ndimage.label(free.reshape(self.shape))
        self.region = labels.ravel()
        celli[:, 5] = self.region
        self._region_inside = None
        self.n_cover_samples = len(samples)
        self.cover_spacing = spacing

    def is_inside(self, points: np.ndarray) -> np.ndarray:
        """(k,) bool: ray-parity inside test (majority of ``n_rays`` rays) for (k, 3) points."""
        return inside(points, scene=self.scene, n_rays=self.n_rays, n_threads=self.n_threads)

    def exact_distance(self, points: np.ndarray, seed_face: np.ndarray | None = None) -> np.ndarray:
        """(k,) float64 exact unsigned distance (closest face, :mod:`curation.sampling.bvh`, or Embree)."""
        if self.bvh is None:
            return np.abs(self._embree_signed(_points(points), signed=False))
        return self.bvh.closest(_points(points), seed_face, signed=False)[0]

    def _embree_signed(self, points: np.ndarray, signed: bool = True) -> np.ndarray:
        """(k,) float64 exact distance by Embree's closest point; sign from its pseudo-normal if ``signed``."""
        if len(points) == 0:
            return np.zeros(0)
        p32 = np.ascontiguousarray(points, np.float32)
        r = self.scene.compute_closest_points(tensor(p32), nthreads=self.n_threads)
        diff = p32.astype(np.float64) - r["points"].numpy()
        dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        if not signed:
            return dist
        normal = self.pseudo.normal(r["primitive_ids"].numpy().astype(np.int64), r["primitive_uvs"].numpy())
        return np.where(np.einsum("ij,ij->i", diff, normal) < 0, -dist, dist)

    def exact_signed_distance(self, points: np.ndarray, seed_face: np.ndarray | None = None) -> np.ndarray:
        """(k,) float64 exact signed distance: closest face, sign from its pseudo-normal (needs
        ``self.pseudo.ok``). seed_face: optional (k,) face ids near the points (-1: none)."""
        if self.bvh is None:
            return self._embree_signed(_points(points))
        dist, _, sign = self.bvh.closest(_points(points), seed_face)
        return dist * sign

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

    def _region_signs(self) -> np.ndarray:
        """(n_regions + 1,) bool: inside flag per free region (index 0 unused), by parity rays cast from
        one voxel centre of each region (``_REGION_RAYS`` rays, majority), computed once."""
        if self._region_inside is None:
            rep = np.zeros(self.n_regions + 1, np.int64)
            rep[self.region] = np.arange(len(self.region))           # any voxel of each region
            centre = self.lo + (np.stack(np.unravel_index(rep[1:], self.shape), axis=1) + 0.5) * self.h
            self._region_inside = np.concatenate([[False], inside(centre, scene=self.scene, n_threads=self.n_threads,
                                                                  n_rays=max(self.n_rays, _REGION_RAYS))])
        return self._region_inside

    def _grid(self, points: np.ndarray, index: np.ndarray) -> tuple:
        """(lower, upper, face, label) (k,) of points[index] (:func:`_grid_kernel`)."""
        return _grid_kernel(points, np.asarray(index, np.int64), self.lo, self.h, np.array(self.shape, np.int64),
                            self.cell, self.cell.view(np.int32), self.eps)

    def region_inside(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For (k, 3) points: (k,) bool resolved (the point's voxel is a certified surface-free voxel,
        so it shares the sign of its whole region) and (k,) bool inside (meaningful where resolved)."""
        points = _points(points)
        return self._resolve(self._grid(points, np.arange(len(points)))[3])

    def _resolve(self, label: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        resolved = label > 0
        if not resolved.any():
            return resolved, resolved.copy()
        return resolved, self._region_signs()[label]

    def grid_lower(self, points: np.ndarray) -> np.ndarray:
        """(k,) float64 certified lower bound on the unsigned distance of (k, 3) points (module doc, step 4)."""
        return self.grid_bounds(points)[0]

    def grid_upper(self, points: np.ndarray) -> np.ndarray:
        """(k,) float64 upper bound (the estimate): distance to the nearest of 8 kept surface samples."""
        return self.grid_bounds(points)[1]

    def grid_bounds(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Certified (lower, upper) bounds (k,) float64 on the unsigned distance of (k, 3) points."""
        points = _points(points)
        lower, upper, _, _ = self._grid(points, np.arange(len(points)))
        return lower, upper

    def signed_distance(self, points: np.ndarray, upper_bound: np.ndarray | None = None,
                        seed_face: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
        """(k,) float32 signed distance, negative inside, and an info dict (counts, seconds, error bound).

        points: (k, 3) float, mesh frame; upper_bound: optional (k,) float, known ``>= |d|`` per point;
        seed_face: optional (k,) int64 id of a face near each point (e.g. the face a near-surface point
        was drawn from; -1: none), a start for the exact search (the result does not depend on it).
        Exact where ``|d| <= band`` (sign from pseudo-normals, or rays if the winding is inconsistent);
        elsewhere the grid estimate, overestimating ``|d|`` by at most ``info["far_bound_max"]``,
        with the sign of its surface-free grid region (or ray parity).
        """
        points = _points(points).reshape(-1, 3)
        n = len(points)
        if n == 0:
            return np.zeros(0, np.float32), {"n_points": 0, "n_exact": 0, "n_far": 0}
        t0 = time.perf_counter()
        bound = np.full(n, np.inf) if upper_bound is None else np.asarray(upper_bound, np.float64)
        seed = np.full(n, -1, np.int64) if seed_face is None else np.array(seed_face, np.int64)
        near_mask = bound <= self.band
        rest = np.flatnonzero(~near_mask)
        lower, upper, face, label = self._grid(points, rest)
        is_far = lower > self.band
        far, far_label = rest[is_far], label[is_far]
        estimate = np.minimum(upper[is_far], bound[far])
        near_rest = rest[~is_far]
        g_lower, g_upper, g_label = (np.empty(n, x.dtype) for x in (lower, upper, label))
        g_lower[near_rest], g_upper[near_rest], g_label[near_rest] = lower[~is_far], upper[~is_far], label[~is_far]
        lower = lower[is_far]
        seed[near_rest] = face[~is_far]                           # the grid's face: tighter than a drawn one
        near_mask[near_rest] = True
        near = np.flatnonzero(near_mask)
        if self.bvh is not None:
            near = near[self.bvh.tree_order(seed[near])]           # coherent: queries reuse cached nodes
        elif len(near):
            near = near[np.argsort(morton_codes(points[near]), kind="stable")]
        t1 = time.perf_counter()
        out = np.empty(n, np.float64)
        near_points = points[near]                                  # contiguous: sequential reads in the kernel
        if self.bvh is not None:
            use_pseudo = self.bvh.signed
            # no face closer than the cap (just above the band): |d| > band, so a far point after all
            dist, _, sign = self.bvh.closest_at(near_points, np.arange(len(near)), seed[near], signed=use_pseudo,
                                                cap=self.band * (1.0 + 1e-9) + 1e-12)
            capped = sign == 0
        else:
            use_pseudo = self.pseudo.ok
            signed_d = self._embree_signed(near_points, signed=use_pseudo)
            dist, sign = np.abs(signed_d), np.where(signed_d < 0, -1.0, 1.0)
            capped = np.zeros(len(near), bool)                     # exact everywhere: nothing to cap
        out[near] = exact = dist * sign
        if use_pseudo:
            use_pseudo = self._signs_agree(near_points, exact)    # capped: exact 0, never picked
        if capped.any():                                           # only points that went through the grid
            c = near[capped]
            far = np.concatenate([far, c])
            far_label = np.concatenate([far_label, g_label[c]])
            estimate = np.concatenate([estimate, np.minimum(np.minimum(dist[capped], g_upper[c]), bound[c])])
            lower = np.concatenate([lower, np.maximum(g_lower[c], self.band)])
            near = near[~capped]
        out[far] = estimate
        t2 = time.perf_counter()
        if use_pseudo:
            signed, resolved, inside = far, *self._resolve(far_label)
        else:
            signed = np.arange(n)
            resolved, inside = self._resolve(self._grid(points, signed)[3])
        ray = signed[~resolved]
        if len(ray):
            inside[~resolved] = self.is_inside(points[ray])
        out[signed] = np.where(inside, -np.abs(out[signed]), np.abs(out[signed]))
        width = estimate - lower
        info = {"n_points": n, "n_exact": int(len(near)), "n_far": int(len(far)), "n_capped": int(capped.sum()),
                "n_rays_cast": int(len(ray)) * self.n_rays, "n_region_sign": int(resolved.sum()), "grid_s": t1 - t0, "exact_s": t2 - t1,
                "sign_s": time.perf_counter() - t2, "far_bound_max": float(width.max()) if len(far) else 0.0,
                "far_bound_mean": float(width.mean()) if len(far) else 0.0, "pseudo_normal_sign": use_pseudo}
        return out.astype(np.float32), info


def _points(points: np.ndarray) -> np.ndarray:
    """(k, 3) C-contiguous float32 or float64 view or copy of points."""
    points = np.asarray(points)
    if points.dtype != np.float32:
        points = points.astype(np.float64, copy=False)
    return np.ascontiguousarray(points).reshape(-1, 3)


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
    scene = mesh_scene(vertices, faces, n_threads)
    return scene.compute_signed_distance(tensor(points), nthreads=n_threads).numpy()
