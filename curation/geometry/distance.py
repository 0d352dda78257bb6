"""Exact point-to-surface distances for meshes of small triangles (the repair's marching-cubes outputs).

Faces are bucketed by the grid cell of their centroid (one sort of the cell keys); each query
point searches the cells in growing Chebyshev rings around its own and stops as soon as its
best distance is no larger than the distance any unvisited face can have (ring k leaves
every unvisited centroid at least k cells away, and no face reaches farther than r_max from
its centroid). Points still unresolved after a few rings, and meshes whose triangles are not
small against the cell, are searched best-first over the bounding boxes of coarse cells
(8^3 cells each), or by the exact BVH of Open3D when there are many of them; the answer is
exact either way, only the time differs (a BVH over millions of triangles costs seconds).
"""

import numba
import numpy as np

RINGS = 2                                                    # rings searched for every point
COARSE = 8                                                   # cells per coarse box side, for the unresolved points
MAX_FAR = 2000                                               # searched box by box when at most this many (else BVH)


def point_surface_distance(points: np.ndarray, v: np.ndarray, f: np.ndarray, cell: float) -> np.ndarray:
    """Unsigned distance (n,) float64 from points (n, 3) to the triangles (v (k, 3), f (m, 3)), same frame.

    cell: bucket size in the frame's units (about the triangle size: the voxel for a repaired mesh).
    """
    points = np.ascontiguousarray(points, np.float64)
    v = np.ascontiguousarray(v, np.float64)
    f = np.ascontiguousarray(f, np.int64 if len(v) >= 2**31 - 1 else np.int32)
    cen, r_max = _centroids(v, f)
    if len(f) == 0:
        return np.full(len(points), np.inf)
    if not np.isfinite(r_max) or r_max > 2.0 * cell:
        return _bvh_distance(points, v, f)
    lo = np.minimum(cen.min(axis=0), points.min(axis=0)) - cell
    dims = (np.floor((np.maximum(cen.max(axis=0), points.max(axis=0)) - lo) / cell) + 2).astype(np.int64)
    cc = np.floor((cen - lo) / cell).astype(np.int64)
    del cen
    cdims = dims // COARSE + 1
    keys = _cell_keys(cc, cdims)                             # coarse cell major: one sort serves both searches
    order = np.argsort(keys).astype(np.int64)
    skeys = keys[order]
    d, done = _ring_search(points, v, f, skeys, order, lo, float(cell), dims, cdims, float(r_max), RINGS)
    far = np.flatnonzero(~done)
    if 0 < len(far) <= MAX_FAR:                              # a few far points: best-first over coarse boxes
        sk = skeys // COARSE ** 3
        starts = np.flatnonzero(np.r_[True, sk[1:] != sk[:-1]])
        box = _boxes(v, f, order, starts)
        d[far] = _best_first(points[far], v, f, order, np.r_[starts, len(sk)], box)
    elif len(far):
        d[far] = _bvh_distance(points[far], v, f)
    return d


def _bvh_distance(points, v, f) -> np.ndarray:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(v, np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(f, np.uint32)))
    q = o3d.core.Tensor(np.ascontiguousarray(points, np.float32))
    return scene.compute_distance(q, nthreads=1).numpy().astype(np.float64)


@numba.njit(cache=True, nogil=True)
def _centroids(v, f):
    m = f.shape[0]
    cen = np.empty((m, 3), np.float64)
    r_max = 0.0
    for i in range(m):
        for a in range(3):
            cen[i, a] = (v[f[i, 0], a] + v[f[i, 1], a] + v[f[i, 2], a]) / 3.0
        for c in range(3):
            r = 0.0
            for a in range(3):
                r += (v[f[i, c], a] - cen[i, a]) ** 2
            r_max = max(r_max, np.sqrt(r))
    return cen, r_max


@numba.njit(cache=True, nogil=True)
def _tri_dist2(p0, p1, p2, a, b, c):
    """Squared distance from p to triangle (a, b, c) (Ericson, Real-Time Collision Detection 5.1.5)."""
    ab0, ab1, ab2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    ac0, ac1, ac2 = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    ap0, ap1, ap2 = p0 - a[0], p1 - a[1], p2 - a[2]
    d1 = ab0 * ap0 + ab1 * ap1 + ab2 * ap2
    d2 = ac0 * ap0 + ac1 * ap1 + ac2 * ap2
    if d1 <= 0.0 and d2 <= 0.0:
        return ap0 * ap0 + ap1 * ap1 + ap2 * ap2
    bp0, bp1, bp2 = p0 - b[0], p1 - b[1], p2 - b[2]
    d3 = ab0 * bp0 + ab1 * bp1 + ab2 * bp2
    d4 = ac0 * bp0 + ac1 * bp1 + ac2 * bp2
    if d3 >= 0.0 and d4 <= d3:
        return bp0 * bp0 + bp1 * bp1 + bp2 * bp2
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        x0, x1, x2 = ap0 - t * ab0, ap1 - t * ab1, ap2 - t * ab2
        return x0 * x0 + x1 * x1 + x2 * x2
    cp0, cp1, cp2 = p0 - c[0], p1 - c[1], p2 - c[2]
    d5 = ab0 * cp0 + ab1 * cp1 + ab2 * cp2
    d6 = ac0 * cp0 + ac1 * cp1 + ac2 * cp2
    if d6 >= 0.0 and d5 <= d6:
        return cp0 * cp0 + cp1 * cp1 + cp2 * cp2
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        x0, x1, x2 = ap0 - t * ac0, ap1 - t * ac1, ap2 - t * ac2
        return x0 * x0 + x1 * x1 + x2 * x2
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        x0 = bp0 - t * (c[0] - b[0])
        x1 = bp1 - t * (c[1] - b[1])
        x2 = bp2 - t * (c[2] - b[2])
        return x0 * x0 + x1 * x1 + x2 * x2
    den = 1.0 / (va + vb + vc)
    s, t = vb * den, vc * den
    x0, x1, x2 = ap0 - ab0 * s - ac0 * t, ap1 - ab1 * s - ac1 * t, ap2 - ab2 * s - ac2 * t
    return x0 * x0 + x1 * x1 + x2 * x2


@numba.njit(cache=True, nogil=True)
def _cell_keys(cc, cdims):
    """Sort key of fine cells (m, 3): coarse cell index, then the fine cell's place inside it."""
    out = np.empty(cc.shape[0], np.int64)
    for i in range(cc.shape[0]):
        out[i] = _key(cc[i, 0], cc[i, 1], cc[i, 2], cdims)
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _key(x, y, z, cdims):
    c = (x // COARSE * cdims[1] + y // COARSE) * cdims[2] + z // COARSE
    return (c * COARSE + x % COARSE) * COARSE ** 2 + (y % COARSE) * COARSE + z % COARSE


@numba.njit(cache=True, nogil=True)
def _ring_search(points, v, f, skeys, order, lo, cell, dims, cdims, r_max, rings):
    n = points.shape[0]
    out = np.full(n, np.inf)
    done = np.zeros(n, np.bool_)
    a = np.empty(3)
    b = np.empty(3)
    c = np.empty(3)
    for i in range(n):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        cx = int(np.floor((px - lo[0]) / cell))
        cy = int(np.floor((py - lo[1]) / cell))
        cz = int(np.floor((pz - lo[2]) / cell))
        best = np.inf
        for k in range(rings + 1):
            for x in range(cx - k, cx + k + 1):
                if x < 0 or x >= dims[0]:
                    continue
                for y in range(cy - k, cy + k + 1):
                    if y < 0 or y >= dims[1]:
                        continue
                    edge_xy = x == cx - k or x == cx + k or y == cy - k or y == cy + k
                    zstep = 1 if edge_xy else 2 * k
                    z = cz - k
                    while z <= cz + k:
                        if 0 <= z < dims[2]:
                            key = _key(x, y, z, cdims)
                            j = np.searchsorted(skeys, key)
                            while j < skeys.shape[0] and skeys[j] == key:
                                t = order[j]
                                for q in range(3):
                                    a[q] = v[f[t, 0], q]
                                    b[q] = v[f[t, 1], q]
                                    c[q] = v[f[t, 2], q]
                                d2 = _tri_dist2(px, py, pz, a, b, c)
                                if d2 < best:
                                    best = d2
                                j += 1
                        if zstep == 0:
                            break
                        z += zstep
            bound = k * cell - r_max                          # unvisited faces are at least this far
            if bound > 0 and best <= bound * bound:
                done[i] = True
                break
        out[i] = np.sqrt(best)
    return out, done


@numba.njit(cache=True, nogil=True)
def _boxes(v, f, order, starts):
    """(k, 6) bounding box (min xyz, max xyz) of the faces of each coarse cell (faces order[starts[i]:...])."""
    k = starts.shape[0]
    box = np.empty((k, 6))
    for i in range(k):
        end = starts[i + 1] if i + 1 < k else order.shape[0]
        for a in range(3):
            box[i, a] = np.inf
            box[i, 3 + a] = -np.inf
        for j in range(starts[i], end):
            t = order[j]
            for c in range(3):
                for a in range(3):
                    x = v[f[t, c], a]
                    box[i, a] = min(box[i, a], x)
                    box[i, 3 + a] = max(box[i, 3 + a], x)
    return box


@numba.njit(cache=True, nogil=True)
def _best_first(points, v, f, order, bounds, box):
    """Exact distances: coarse cells in increasing box distance until the box distance exceeds the best."""
    n, k = points.shape[0], box.shape[0]
    out = np.empty(n)
    lb = np.empty(k)
    a = np.empty(3)
    b = np.empty(3)
    c = np.empty(3)
    for i in range(n):
        p = points[i]
        for j in range(k):
            s = 0.0
            for q in range(3):
                g = max(box[j, q] - p[q], 0.0, p[q] - box[j, 3 + q])
                s += g * g
            lb[j] = s
        best = np.inf
        for j in np.argsort(lb):
            if lb[j] > best:
                break
            for r in range(bounds[j], bounds[j + 1]):
                t = order[r]
                for q in range(3):
                    a[q] = v[f[t, 0], q]
                    b[q] = v[f[t, 1], q]
                    c[q] = v[f[t, 2], q]
                best = min(best, _tri_dist2(p[0], p[1], p[2], a, b, c))
        out[i] = np.sqrt(best)
    return out
