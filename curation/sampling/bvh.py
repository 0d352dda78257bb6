"""Exact closest-point queries on a triangle mesh: a compiled (numba) bounding-volume hierarchy.

Used by :mod:`curation.sampling.sdf` for its exact band, where Open3D's Embree closest-point query
(``RaycastingScene.compute_closest_points``) ran ~0.5 M points/s on one thread. Here:

- Tree (:class:`TriangleBVH`): top-down, each node's faces split at the median of their centroids
  along the longest side of the centroids' box (Hoare selection), down to ``leaf_size`` faces;
  one 32-byte record per node (float32 box rounded outward, child or face count, first face),
  siblings side by side on one cache line; faces stored in tree order.
- Leaf lists: per leaf, every face whose box meets the leaf box grown by ``reach`` (a fraction of
  the median leaf side), stored per axis so that the box pre-test of a whole list vectorizes.
- Query (:meth:`TriangleBVH.closest_at`): from a seed face per point (a face known to be near: the
  face a near-surface point was drawn from, or the face of a grid sample), whose exact distance is
  an upper bound. If the point lies in its seed leaf's grown box, the leaf's list is scanned; if
  then the ball through the best face lies inside the grown box, no other face can be closer.
  Otherwise the search walks down the seed's path, stacking each sibling subtree closer than the
  bound, and searches them depth-first (nearest first, nearer child first), skipping every node
  whose box is not strictly closer than the best face so far. The result is the exact (float64)
  minimum over all faces, whatever the seed; a good seed only prunes more. An optional cap stops
  the search at a radius (a point with no face under it is reported as such, sign 0).
- Point-triangle distance: Ericson's Voronoi-region test (Real-Time Collision Detection, 5.1.5),
  with guarded divisions and a fall-back to the three edges for a zero-area face.
- Sign: the angle-weighted pseudo-normal (:class:`curation.sampling.pseudo_normals.PseudoNormals`) of the
  feature (face, edge or vertex, same barycentric tolerance) holding the closest point.

Everything runs on one thread in point order, so results are deterministic. Compiled functions are
cached on disk (``cache=True``): the first process on a machine pays the compile (~20 CPU-s,
bench/bench_sampling.py ``--cold``), later ones only load it (~1 s).
"""

import numpy as np
from numba import njit

from curation.constants import BVH_LEAF_SIZE, BVH_LIST_REACH, PSEUDO_NORMAL_TOL


def spread_bits(x: np.ndarray) -> np.ndarray:
    """Interleave two zero bits after each of the low 21 bits of x (int64): the Morton-code step."""
    x = x & 0x1FFFFF
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        x = (x | (x << shift)) & mask
    return x


def morton_codes(points: np.ndarray, bits: int = 10) -> np.ndarray:
    """(k,) int64 Z-order codes of (k, 3) points over their bounding box, ``bits`` per axis."""
    lo, hi = points.min(0), points.max(0)
    g = ((points - lo) / max(float((hi - lo).max()), 1e-30) * ((1 << bits) - 1)).astype(np.int64)
    return spread_bits(g[:, 0]) | (spread_bits(g[:, 1]) << 1) | (spread_bits(g[:, 2]) << 2)


@njit(cache=True, error_model="numpy", inline="always")
def _segment(px, py, pz, ax, ay, az, bx, by, bz):
    """Squared distance from p to segment ab and the parameter t in [0, 1] of the closest point."""
    ex, ey, ez = bx - ax, by - ay, bz - az
    ee = ex * ex + ey * ey + ez * ez
    t = 0.0
    if ee > 0.0:
        t = ((px - ax) * ex + (py - ay) * ey + (pz - az) * ez) / ee
        t = min(max(t, 0.0), 1.0)
    dx, dy, dz = px - (ax + t * ex), py - (ay + t * ey), pz - (az + t * ez)
    return dx * dx + dy * dy + dz * dz, t


@njit(cache=True, error_model="numpy", inline="always")
def _point_triangle(px, py, pz, tri, t):
    """Squared distance from p to face t (row of tri: a, b, c, 9 float64) and the barycentric
    weights (wa, wb, wc) of the closest point (Ericson 5.1.5)."""
    ax, ay, az = np.float64(tri[t, 0]), np.float64(tri[t, 1]), np.float64(tri[t, 2])
    bx, by, bz = np.float64(tri[t, 3]), np.float64(tri[t, 4]), np.float64(tri[t, 5])
    cx, cy, cz = np.float64(tri[t, 6]), np.float64(tri[t, 7]), np.float64(tri[t, 8])
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return apx * apx + apy * apy + apz * apz, 1.0, 0.0, 0.0
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bpx * bpx + bpy * bpy + bpz * bpz, 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3) if d1 > d3 else 0.0
        wa, wb, wc = 1.0 - v, v, 0.0
    else:
        cpx, cpy, cpz = px - cx, py - cy, pz - cz
        d5 = abx * cpx + aby * cpy + abz * cpz
        d6 = acx * cpx + acy * cpy + acz * cpz
        if d6 >= 0.0 and d5 <= d6:
            return cpx * cpx + cpy * cpy + cpz * cpz, 0.0, 0.0, 1.0
        vb = d5 * d2 - d1 * d6
        if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            w = d2 / (d2 - d6) if d2 > d6 else 0.0
            wa, wb, wc = 1.0 - w, 0.0, w
        else:
            va = d3 * d6 - d5 * d4
            if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
                den = (d4 - d3) + (d5 - d6)
                w = (d4 - d3) / den if den > 0.0 else 0.0
                wa, wb, wc = 0.0, 1.0 - w, w
            else:
                s = va + vb + vc
                if not s > 0.0:                                  # degenerate face: its three edges
                    e0, t0 = _segment(px, py, pz, ax, ay, az, bx, by, bz)
                    e1, t1 = _segment(px, py, pz, bx, by, bz, cx, cy, cz)
                    e2, t2 = _segment(px, py, pz, cx, cy, cz, ax, ay, az)
                    if e0 <= e1 and e0 <= e2:
                        return e0, 1.0 - t0, t0, 0.0
                    if e1 <= e2:
                        return e1, 0.0, 1.0 - t1, t1
                    return e2, t2, 0.0, 1.0 - t2
                wb, wc = vb / s, vc / s
                wa = 1.0 - wb - wc
    qx = wa * ax + wb * bx + wc * cx
    qy = wa * ay + wb * by + wc * cy
    qz = wa * az + wb * bz + wc * cz
    dx, dy, dz = px - qx, py - qy, pz - qz
    return dx * dx + dy * dy + dz * dz, wa, wb, wc


@njit(cache=True, error_model="numpy", inline="always")
def _box2(px, py, pz, box, i):
    """Squared distance from p to node box i (row: lo xyz, hi xyz); inf for an empty box."""
    dx = max(box[i, 0] - px, 0.0, px - box[i, 3])
    dy = max(box[i, 1] - py, 0.0, py - box[i, 4])
    dz = max(box[i, 2] - pz, 0.0, pz - box[i, 5])
    return dx * dx + dy * dy + dz * dz


@njit(cache=True, error_model="numpy", inline="always")
def _test_face(px, py, pz, tri, tri_box, t, best, best_t, wa, wb, wc):
    """The closer of the best so far and face t (box pre-test first)."""
    if _box2(px, py, pz, tri_box, t) < best:
        d, a, b, c = _point_triangle(px, py, pz, tri, t)
        if d < best:
            return d, t, a, b, c
    return best, best_t, wa, wb, wc


@njit(cache=True, error_model="numpy", fastmath=True, inline="always")
def _list_box2(items, p0, p1, px, py, pz, out):
    """out[j] = squared float32 distance from p to the box of list entry p0 + j (items: (6, n) rows
    lo x, y, z, hi x, y, z; vectorizes)."""
    zero = np.float32(0.0)
    for e in range(p0, p1):
        dx = max(items[0, e] - px, px - items[3, e], zero)
        dy = max(items[1, e] - py, py - items[4, e], zero)
        dz = max(items[2, e] - pz, pz - items[5, e], zero)
        out[e - p0] = dx * dx + dy * dy + dz * dz


@njit(cache=True, error_model="numpy", inline="always")
def _sign(px, py, pz, tri, t, wa, wb, wc, face_n, edge_n, vert_n, tol):
    """-1 if p is inside by the pseudo-normal of the feature of face t holding the closest point
    (barycentric weights wa, wb, wc: a vertex if two are below tol, an edge if one), else +1."""
    n_small = (wa < tol) + (wb < tol) + (wc < tol)
    if n_small >= 2:                                           # at a vertex: the heaviest corner
        corner = 0
        if wb > wa and wb >= wc:
            corner = 1
        elif wc > wa and wc > wb:
            corner = 2
        nx, ny, nz = vert_n[t, corner, 0], vert_n[t, corner, 1], vert_n[t, corner, 2]
    elif n_small == 1:                                         # on the edge opposite the small corner
        corner = 0 if wa < tol else (1 if wb < tol else 2)
        nx, ny, nz = edge_n[t, corner, 0], edge_n[t, corner, 1], edge_n[t, corner, 2]
    else:
        nx, ny, nz = face_n[t, 0], face_n[t, 1], face_n[t, 2]
    qx = wa * tri[t, 0] + wb * tri[t, 3] + wc * tri[t, 6]
    qy = wa * tri[t, 1] + wb * tri[t, 4] + wc * tri[t, 7]
    qz = wa * tri[t, 2] + wb * tri[t, 5] + wc * tri[t, 8]
    return -1 if (px - qx) * nx + (py - qy) * ny + (pz - qz) * nz < 0.0 else 1


@njit(cache=True, error_model="numpy", inline="always")
def _finish(q, px, py, pz, best, best_t, s_t, seed_d, wa, wb, wc, tri, face_n, edge_n, vert_n, tol, signed, dist,
            face, sign):
    """Write point q's result; with no face under the cap (best_t < 0): the seed's distance, sign 0."""
    if best_t < 0:
        dist[q] = np.sqrt(seed_d)
        face[q] = s_t
        sign[q] = 0
        return
    dist[q] = np.sqrt(best)
    face[q] = best_t
    if signed:
        sign[q] = _sign(px, py, pz, tri, best_t, wa, wb, wc, face_n, edge_n, vert_n, tol)


@njit(cache=True, error_model="numpy")
def _closest_kernel(points, index, seed, cap2, tri, tri_box, node, nodei, leaf_of, list_ptr, items, list_face,
                    reach, face_n, edge_n, vert_n, tol, signed):
    """Per point points[index[i]]: exact distance (float64), face in tree order, pseudo-normal sign (+-1).

    From the seed face's distance (an upper bound), the search walks down to the seed's leaf,
    stacking each sibling subtree whose box is closer than that bound. At the leaf it scans the
    leaf's candidate list (every face whose box meets the leaf box grown by ``reach``); when the
    ball around the point through the best face lies inside that grown box, no other face can be
    closer and the point is done. Otherwise the stacked subtrees are searched depth-first (deepest,
    i.e. nearest, first; nearer child first), each skipped when its box is no closer than the
    best face so far. Every face that could be closer is tested: the result is the exact minimum
    whatever the seed (a good seed only prunes more).
    """
    k = index.shape[0]
    dist = np.empty(k, np.float64)
    face = np.empty(k, np.int64)
    sign = np.ones(k, np.int8)
    stack = np.empty(256, np.int64)
    stack_d = np.empty(256, np.float64)
    longest = 0
    for i in range(list_ptr.shape[0] - 1):
        longest = max(longest, list_ptr[i + 1] - list_ptr[i])
    tmp = np.empty(longest + 1, np.float32)
    for q in range(k):
        r = index[q]
        px, py, pz = np.float64(points[r, 0]), np.float64(points[r, 1]), np.float64(points[r, 2])
        s_t = seed[q]
        seed_d, wa, wb, wc = _point_triangle(px, py, pz, tri, s_t)
        best = min(seed_d, cap2)                               # search only closer than the cap
        best_t = s_t if seed_d < cap2 else -1
        n = leaf_of[s_t]
        lo_x, lo_y = np.float64(node[n, 0]) - reach, np.float64(node[n, 1]) - reach
        lo_z, hi_x = np.float64(node[n, 2]) - reach, np.float64(node[n, 3]) + reach
        hi_y, hi_z = np.float64(node[n, 4]) + reach, np.float64(node[n, 5]) + reach
        listed = lo_x <= px <= hi_x and lo_y <= py <= hi_y and lo_z <= pz <= hi_z
        if listed:                                             # the leaf's candidate list
            p0, p1 = list_ptr[n], list_ptr[n + 1]
            _list_box2(items, p0, p1, np.float32(px), np.float32(py), np.float32(pz), tmp)
            slack = 1e-6 * (1.0 + abs(px) + abs(py) + abs(pz))  # float32 box distances: keep every maybe
            lim = (np.sqrt(best) + slack) ** 2
            for j in range(p1 - p0):
                if tmp[j] < lim:
                    t = list_face[p0 + j]
                    if t != s_t:
                        d, a, b, c = _point_triangle(px, py, pz, tri, t)
                        if d < best:
                            best, best_t, wa, wb, wc = d, t, a, b, c
                            lim = (np.sqrt(best) + slack) ** 2
            rad = np.sqrt(best)
            if (px - rad >= lo_x and py - rad >= lo_y and pz - rad >= lo_z and px + rad <= hi_x and py + rad <= hi_y
                    and pz + rad <= hi_z):
                _finish(q, px, py, pz, best, best_t, s_t, seed_d, wa, wb, wc, tri, face_n, edge_n, vert_n, tol,
                        signed, dist, face, sign)               # every closer face was listed: done
                continue
        else:                                                  # the seed's own leaf
            start = nodei[n, 7]
            for t in range(start, start - 1 - nodei[n, 6]):
                if t != s_t:
                    best, best_t, wa, wb, wc = _test_face(px, py, pz, tri, tri_box, t, best, best_t, wa, wb, wc)
        sp = 0
        n = 0
        while nodei[n, 6] >= 0:                                # down the seed's path, stacking siblings
            left = nodei[n, 6]
            near, far = left, left + 1
            if s_t >= nodei[left + 1, 7]:
                near, far = left + 1, left
            d_far = _box2(px, py, pz, node, far)
            if d_far < best:
                stack[sp] = far
                stack_d[sp] = d_far
                sp += 1
            n = near
        while sp > 0:
            sp -= 1
            if stack_d[sp] >= best:
                continue
            n = stack[sp]
            left = nodei[n, 6]
            while left >= 0:                                   # descend nearer child first, stack the other
                dl = _box2(px, py, pz, node, left)
                dr = _box2(px, py, pz, node, left + 1)
                near, far, dn, df = left, left + 1, dl, dr
                if dr < dl:
                    near, far, dn, df = left + 1, left, dr, dl
                if df < best:
                    stack[sp] = far
                    stack_d[sp] = df
                    sp += 1
                if dn >= best:
                    break
                n = near
                left = nodei[n, 6]
            if left < 0:                                       # leaf: faces first .. first + count
                start = nodei[n, 7]
                for t in range(start, start - 1 - left):
                    best, best_t, wa, wb, wc = _test_face(px, py, pz, tri, tri_box, t, best, best_t, wa, wb, wc)
        _finish(q, px, py, pz, best, best_t, s_t, seed_d, wa, wb, wc, tri, face_n, edge_n, vert_n, tol, signed,
                dist, face, sign)
    return dist, face, sign


@njit(cache=True, error_model="numpy")
def _leaf_lists(node, nodei, tri_box, reach):
    """Per leaf (CSR over node ids: ptr (n_nodes + 1,)), the faces (int64, tree order) whose box
    meets the leaf's box grown by ``reach``."""
    n_nodes = node.shape[0]
    ptr = np.zeros(n_nodes + 1, np.int64)
    faces = np.empty(max(16 * n_nodes, 1024), np.int64)
    n_items = 0
    stack = np.empty(256, np.int64)
    lo = np.empty(3)
    hi = np.empty(3)
    for leaf in range(n_nodes):
        ptr[leaf] = n_items
        if nodei[leaf, 6] >= 0 or leaf == 1:                  # inner node, or the unused slot 1
            continue
        for a in range(3):
            lo[a] = np.float64(node[leaf, a]) - reach
            hi[a] = np.float64(node[leaf, 3 + a]) + reach
        stack[0] = 0
        sp = 1
        while sp > 0:
            sp -= 1
            n = stack[sp]
            if (node[n, 0] > hi[0] or node[n, 1] > hi[1] or node[n, 2] > hi[2]
                    or node[n, 3] < lo[0] or node[n, 4] < lo[1] or node[n, 5] < lo[2]):
                continue
            left = nodei[n, 6]
            if left >= 0:
                stack[sp] = left + 1
                stack[sp + 1] = left
                sp += 2
                continue
            start = nodei[n, 7]
            for t in range(start, start - 1 - left):
                if (tri_box[t, 0] > hi[0] or tri_box[t, 1] > hi[1] or tri_box[t, 2] > hi[2]
                        or tri_box[t, 3] < lo[0] or tri_box[t, 4] < lo[1] or tri_box[t, 5] < lo[2]):
                    continue
                if n_items == faces.shape[0]:
                    grown = np.empty(2 * n_items, np.int64)
                    grown[:n_items] = faces
                    faces = grown
                faces[n_items] = t
                n_items += 1
    ptr[n_nodes] = n_items
    return ptr, faces[:n_items].copy()


@njit(cache=True, error_model="numpy")
def _outward_f32(box):
    """(n, 6) float32 boxes (lo xyz, hi xyz) containing the float64 ones (each side rounded outward)."""
    out = np.empty(box.shape, np.float32)
    for i in range(box.shape[0]):
        for a in range(3):
            lo, hi = np.float32(box[i, a]), np.float32(box[i, 3 + a])
            out[i, a] = np.nextafter(lo, np.float32(-np.inf)) if lo > box[i, a] else lo
            out[i, 3 + a] = np.nextafter(hi, np.float32(np.inf)) if hi < box[i, 3 + a] else hi
    return out


@njit(cache=True, error_model="numpy")
def _face_boxes(v, f):
    """Per face: its box (m, 6) float64 (lo xyz, hi xyz) and its corners' mean (m, 3)."""
    m = f.shape[0]
    box = np.empty((m, 6))
    centre = np.empty((m, 3))
    for i in range(m):
        a, b, c = f[i, 0], f[i, 1], f[i, 2]
        for k in range(3):
            x, y, z = v[a, k], v[b, k], v[c, k]
            box[i, k] = min(x, min(y, z))
            box[i, 3 + k] = max(x, max(y, z))
            centre[i, k] = (x + y + z) / 3.0
    return box, centre


@njit(cache=True, error_model="numpy")
def _gather_t(box, idx):
    """box[idx].T as a C-contiguous (6, k) array, without the (k, 6) copy."""
    out = np.empty((box.shape[1], idx.shape[0]), box.dtype)
    for j in range(idx.shape[0]):
        for a in range(box.shape[1]):
            out[a, j] = box[idx[j], a]
    return out


@njit(cache=True, error_model="numpy")
def _select(idx, key, axis, s, e, nth):
    """Reorder idx[s:e] so that idx[nth] has the nth smallest key[:, axis] (ties by index), the ones
    before it no larger and the ones after no smaller (Hoare's selection, median-of-three pivot)."""
    lo, hi = s, e - 1
    while hi > lo:
        mid = (lo + hi) // 2
        a, b, c = key[idx[lo], axis], key[idx[mid], axis], key[idx[hi], axis]
        pivot = max(min(a, b), min(max(a, b), c))
        i, j = lo, hi
        while i <= j:
            while key[idx[i], axis] < pivot:
                i += 1
            while key[idx[j], axis] > pivot:
                j -= 1
            if i <= j:
                idx[i], idx[j] = idx[j], idx[i]
                i += 1
                j -= 1
        if nth <= j:
            hi = j
        elif nth >= i:
            lo = i
        else:
            return


@njit(cache=True, error_model="numpy")
def _build(centroid, tri_box, leaf_size):
    """Top-down tree over faces: each node's faces split at the median of their centroids along the
    longest side of the centroids' box, down to ``leaf_size`` faces. Returns the face order (tree
    order -> input index), node boxes (n, 6) float64, first child (-1 for a leaf; the second is
    first + 1; children sit at even indices, slot 1 is unused), each node's first face (tree order)
    and each leaf's face count."""
    m = centroid.shape[0]
    idx = np.arange(m)
    cap = 2 * m + 2
    box = np.empty((cap, 6), np.float64)
    child = np.full(cap, -1, np.int64)
    first = np.zeros(cap, np.int64)
    count = np.zeros(cap, np.int64)
    todo = np.empty((128, 3), np.int64)
    todo[0, 0], todo[0, 1], todo[0, 2] = 0, 0, m
    n_todo, n_nodes = 1, 2
    for a in range(3):
        box[1, a] = np.inf
        box[1, 3 + a] = -np.inf
    while n_todo > 0:
        n_todo -= 1
        node, s, e = todo[n_todo, 0], todo[n_todo, 1], todo[n_todo, 2]
        clo = np.full(3, np.inf)
        chi = np.full(3, -np.inf)
        for a in range(3):
            box[node, a] = np.inf
            box[node, 3 + a] = -np.inf
        for i in range(s, e):
            t = idx[i]
            for a in range(3):
                box[node, a] = min(box[node, a], tri_box[t, a])
                box[node, 3 + a] = max(box[node, 3 + a], tri_box[t, 3 + a])
                clo[a] = min(clo[a], centroid[t, a])
                chi[a] = max(chi[a], centroid[t, a])
        first[node] = s
        if e - s <= leaf_size:
            count[node] = e - s
            continue
        axis = 0
        for a in range(1, 3):
            if chi[a] - clo[a] > chi[axis] - clo[axis]:
                axis = a
        mid = (s + e) // 2
        _select(idx, centroid, axis, s, e, mid)
        left = n_nodes
        n_nodes += 2
        child[node] = left
        todo[n_todo, 0], todo[n_todo, 1], todo[n_todo, 2] = left + 1, mid, e
        todo[n_todo + 1, 0], todo[n_todo + 1, 1], todo[n_todo + 1, 2] = left, s, mid
        n_todo += 2
    return idx, box[:n_nodes].copy(), child[:n_nodes].copy(), first[:n_nodes].copy(), count[:n_nodes].copy()


def _ramps(counts: np.ndarray) -> np.ndarray:
    """0, 1, .., c - 1 for each c in counts, concatenated."""
    return np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)


def aligned_f32(rows: int, cols: int) -> np.ndarray:
    """A zeroed (rows, cols) float32 array whose data starts on a 64-byte boundary (cache lines)."""
    raw = np.zeros(rows * cols + 16, np.float32)
    skip = (-raw.ctypes.data % 64) // 4
    return raw[skip:skip + rows * cols].reshape(rows, cols)


class TriangleBVH:
    """Exact closest-face queries against one triangle mesh (build once, query many times).

    vertices: (n, 3) float64, faces: (m, 3) int64 (m >= 1), any frame. pseudo: an optional
    :class:`PseudoNormals` of the same mesh with ``ok`` True, for signed queries. leaf_size: faces
    per leaf; list_reach: the leaf lists' reach, in median leaf-box sides.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, pseudo=None, leaf_size: int = BVH_LEAF_SIZE,
                 list_reach: float = BVH_LIST_REACH):
        vertices = np.asarray(vertices, np.float64)
        faces = np.asarray(faces, np.int64)
        tri_box, centre = _face_boxes(vertices, faces)
        self.order, box, child, first, count = _build(centre, tri_box, int(leaf_size))   # tree order -> original
        self.rank = np.empty(len(faces), np.int64)
        self.rank[self.order] = np.arange(len(faces))                        # original -> tree order
        self.tri = np.ascontiguousarray(vertices[faces[self.order]].reshape(-1, 9), dtype=np.float64)
        self.tri_box = _outward_f32(tri_box[self.order])
        # one 32-byte record per node (box, child or -1 - face count, first face); siblings share a line
        self.node = aligned_f32(len(box), 8)
        self.node[:, :6] = _outward_f32(box)
        nodei = self.node.view(np.int32)
        nodei[:, 6] = np.where(child >= 0, child, -1 - count)
        nodei[:, 7] = first
        is_leaf = child < 0
        is_leaf[1] = False                                                   # the unused slot
        sides = (box[is_leaf, 3:] - box[is_leaf, :3]).max(axis=1)
        self.reach = float(list_reach * np.median(sides))
        leaf = np.flatnonzero(is_leaf)
        self.leaf_of = np.empty(len(faces), np.int64)                       # tree-order face -> its leaf
        self.leaf_of[np.repeat(first[leaf], count[leaf]) + _ramps(count[leaf])] = np.repeat(leaf, count[leaf])
        self.list_ptr, listed = _leaf_lists(self.node, nodei, self.tri_box, self.reach)
        self.items = _gather_t(self.tri_box, listed)                        # (6, n) face boxes, per list
        self.list_face = listed.astype(np.int64)
        self.signed = pseudo is not None and pseudo.ok
        if self.signed:
            f = faces[self.order]
            self.face_n = np.ascontiguousarray(pseudo.face[self.order])
            self.vert_n = np.ascontiguousarray(pseudo.vertex[f])                       # (m, corner, 3)
            self.edge_n = np.ascontiguousarray(pseudo.edge[pseudo.face_edge[self.order]])  # edge opposite corner k
        else:
            self.face_n = np.zeros((1, 3))
            self.vert_n = self.edge_n = np.zeros((1, 3, 3))

    def closest(self, points: np.ndarray, seed_face: np.ndarray | None = None, signed: bool = True):
        """Exact closest face of (k, 3) float points: (distance (k,) float64, face (k,) int64 original
        ids, sign (k,) int8: -1 inside by the pseudo-normal, +1 outside; all +1 when unsigned).

        seed_face: optional (k,) int64 original face ids near each point (-1: none): a start bound.
        """
        points = np.asarray(points)
        return self.closest_at(points, np.arange(len(points)), seed_face, signed)

    def tree_order(self, seed_face: np.ndarray) -> np.ndarray:
        """(k,) int64 stable permutation sorting (k,) face ids by their place in the tree (spatially
        coherent: queries in this order reuse cached nodes); a counting sort."""
        return _counting_order(self.rank[np.maximum(np.asarray(seed_face, np.int64), 0)], len(self.rank))

    def closest_at(self, points: np.ndarray, index: np.ndarray, seed_face: np.ndarray | None = None,
                   signed: bool = True, cap: float = np.inf):
        """:meth:`closest` of points[index] (index (k,) int64), without gathering them first.

        cap: search only for faces closer than this; a point with none gets its seed face's distance
        (an upper bound, and the true distance is >= cap) and sign 0. (The cap prunes the search.)
        """
        points = np.asarray(points)
        if points.dtype not in (np.float32, np.float64) or not points.flags.c_contiguous:
            points = np.ascontiguousarray(points, np.float64)
        index = np.asarray(index, np.int64)
        if seed_face is None:
            seed = np.zeros(len(index), np.int64)
        else:
            seed = self.rank[np.maximum(np.asarray(seed_face, np.int64), 0)]
        if len(index) == 0:
            return np.zeros(0), np.zeros(0, np.int64), np.ones(0, np.int8)
        dist, face, sign = _closest_kernel(points.reshape(-1, 3), index, seed, float(cap) ** 2, self.tri,
                                           self.tri_box, self.node, self.node.view(np.int32), self.leaf_of, self.list_ptr, self.items,
                                           self.list_face, self.reach, self.face_n, self.edge_n,
                                           self.vert_n, PSEUDO_NORMAL_TOL, bool(signed and self.signed))
        return dist, self.order[face], sign


@njit(cache=True, error_model="numpy")
def _counting_order(key, n_keys):
    """Stable permutation sorting key (k,) int64 in [0, n_keys)."""
    start = np.zeros(n_keys + 1, np.int64)
    for i in range(key.shape[0]):
        start[key[i] + 1] += 1
    for j in range(n_keys):
        start[j + 1] += start[j]
    out = np.empty(key.shape[0], np.int64)
    for i in range(key.shape[0]):
        out[start[key[i]]] = i
        start[key[i]] += 1
    return out
