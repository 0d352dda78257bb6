"""Fast-Quadric-Mesh-Simplification (Sven Forstmann's FQMS, as ``pyfqmr`` 0.3 wraps it), compiled with numba.

The same algorithm, step for step and in the same floating-point order, on flat arrays: the face budget's
collapses come out bit-identical to ``pyfqmr.Simplify`` (``tests/curation/repair/test_fqms.py`` compares
both on real repairs). Kept beside pyfqmr because its wrapper pays per element: ``setMesh`` and ``getMesh``
copy through a ``std::vector`` per vertex and per face (twice, by value) and ``simplify_mesh`` builds the
whole face list once more to count it, 1.4 of 6.4 CPU-s on a 2.5 M-face repair; here the arrays are used as
they are (``bench/bench_funnel.py --fqms`` measures both on the same meshes).

The algorithm, per iteration ``i`` (threshold ``alpha * (i + K) ** aggressiveness``):

- every ``update_rate`` iterations: drop deleted faces and rebuild each vertex's face list; on the first, also
  mark open-border vertices, sum each vertex's quadric (the planes of its faces) and give each face edge its
  error: the quadric error at the point that minimizes it (the edge's midpoint or an end where the summed
  quadric is singular, or both ends are on the border);
- every face not touched in this iteration whose smallest edge error is under the threshold collapses that
  edge (the first under it, in corner order) onto the optimal point, unless that would turn a face by more
  than about 78 deg (its normal's cosine to the face's first normal under 0.2) or make it a sliver (its two
  edges at the moving vertex within 2.6 deg of parallel), or the edge has a border vertex (``preserve_border``:
  either end; otherwise exactly one end). The faces on the edge go; the others around it take the kept vertex
  and get new edge errors.

Frame: any (the quadric error is in squared units of the input). Vertices (n, 3) float64, faces (m, 3) int.
"""

import numba
import numpy as np


def simplify(vertices: np.ndarray, faces: np.ndarray, target_count: int = 0, aggressiveness: float = 0.0,
             alpha: float = 1e-9, K: int = 1, max_iterations: int = 100, preserve_border: bool = False,
             update_rate: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Collapse edges while their quadric error is under ``alpha * (iteration + K) ** aggressiveness``, until
    ``target_count`` faces (0: as far as the threshold allows) or ``max_iterations``.

    vertices: (n, 3) float64; faces: (m, 3) int, indices into vertices. The arguments are pyfqmr's
    ``Simplify.simplify_mesh`` ones. Returns (vertices (k, 3) float64: the used ones, in input order;
    faces (l, 3) int64).
    """
    v = np.array(vertices, np.float64, order="C").reshape(-1, 3)   # a copy: the kernel moves vertices in place
    f = np.array(faces, np.int32, order="C").reshape(-1, 3)
    if len(f) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError("faces index vertices out of range")
    border = np.zeros(len(v), np.uint8)
    n_kept, keep_v = _fqms(v, f, border, int(target_count), float(aggressiveness), float(alpha), int(K),
                           int(max_iterations), bool(preserve_border), int(max(update_rate, 1)))
    remap = np.cumsum(keep_v) - 1
    return v[keep_v], remap[f[:n_kept]].astype(np.int64)


def pyfqmr_simplify(vertices: np.ndarray, faces: np.ndarray, target_count: int = 0, aggressiveness: float = 0.0,
                    alpha: float = 1e-9, K: int = 1, max_iterations: int = 100, preserve_border: bool = False,
                    update_rate: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """:func:`simplify` through ``pyfqmr`` (the reference it must match; the tests and the bench compare them)."""
    import pyfqmr

    s = pyfqmr.Simplify()
    s.setMesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int32))
    s.simplify_mesh(target_count=int(target_count), update_rate=int(update_rate), aggressiveness=float(aggressiveness),
                    alpha=float(alpha), K=int(K), max_iterations=int(max_iterations),
                    preserve_border=bool(preserve_border), verbose=False)
    v, f, _ = s.getMesh()
    return np.asarray(v, np.float64), np.asarray(f, np.int64)


@numba.njit(cache=True, error_model="numpy")
def _mark_border(n, vs, vc, rt, tv, border):
    """FQMS's open border: in each vertex's faces, a vertex that occurs once is on the border (an edge with
    one face). Sets border (n,) uint8."""
    ids = np.empty(64, np.int64)
    cnt = np.empty(64, np.int64)
    for i in range(n):
        if ids.shape[0] < 3 * vc[i]:
            ids, cnt = np.empty(6 * vc[i], np.int64), np.empty(6 * vc[i], np.int64)
        nn = 0
        for j in range(vc[i]):
            t = rt[vs[i] + j]
            for k in range(3):
                w = tv[t, k]
                o = 0
                while o < nn and ids[o] != w:
                    o += 1
                if o == nn:
                    ids[nn], cnt[nn] = w, 1
                    nn += 1
                else:
                    cnt[o] += 1
        for o in range(nn):
            if cnt[o] == 1:
                border[ids[o]] = 1


_NEXT = np.array([1, 2, 0], np.int64)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _min(a, b):                  # std::min(a, b): b < a ? b : a
    return b if b < a else a


@numba.njit(cache=True, inline="always", error_model="numpy")
def _det(a11, a12, a13, a21, a22, a23, a31, a32, a33):
    return (a11 * a22 * a33 + a13 * a21 * a32 + a12 * a23 * a31
            - a13 * a22 * a31 - a11 * a23 * a32 - a12 * a21 * a33)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _vertex_error(q0, q1, q2, q3, q4, q5, q6, q7, q8, q9, x, y, z):
    return (q0 * x * x + 2 * q1 * x * y + 2 * q2 * x * z + 2 * q3 * x + q4 * y * y
            + 2 * q5 * y * z + 2 * q6 * y + q7 * z * z + 2 * q8 * z + q9)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _calculate_error(vq, vp, border, i1, i2):
    """Quadric error of collapsing edge (i1, i2) and the point it collapses to: (error, x, y, z)."""
    q0, q1, q2, q3, q4 = vq[i1, 0] + vq[i2, 0], vq[i1, 1] + vq[i2, 1], vq[i1, 2] + vq[i2, 2], vq[i1, 3] + vq[i2, 3], \
        vq[i1, 4] + vq[i2, 4]
    q5, q6, q7, q8, q9 = vq[i1, 5] + vq[i2, 5], vq[i1, 6] + vq[i2, 6], vq[i1, 7] + vq[i2, 7], vq[i1, 8] + vq[i2, 8], \
        vq[i1, 9] + vq[i2, 9]
    det = _det(q0, q1, q2, q1, q4, q5, q2, q5, q7)
    if det != 0 and not (border[i1] & border[i2]):
        x = -1 / det * _det(q1, q2, q3, q4, q5, q6, q5, q7, q8)
        y = 1 / det * _det(q0, q2, q3, q1, q5, q6, q2, q7, q8)
        z = -1 / det * _det(q0, q1, q3, q1, q4, q6, q2, q5, q8)
        return _vertex_error(q0, q1, q2, q3, q4, q5, q6, q7, q8, q9, x, y, z), x, y, z
    x1, y1, z1 = vp[i1, 0], vp[i1, 1], vp[i1, 2]
    x2, y2, z2 = vp[i2, 0], vp[i2, 1], vp[i2, 2]
    x3, y3, z3 = (x1 + x2) / 2, (y1 + y2) / 2, (z1 + z2) / 2
    e1 = _vertex_error(q0, q1, q2, q3, q4, q5, q6, q7, q8, q9, x1, y1, z1)
    e2 = _vertex_error(q0, q1, q2, q3, q4, q5, q6, q7, q8, q9, x2, y2, z2)
    e3 = _vertex_error(q0, q1, q2, q3, q4, q5, q6, q7, q8, q9, x3, y3, z3)
    error = _min(e1, _min(e2, e3))
    x, y, z = x1, y1, z1
    if e2 == error:
        x, y, z = x2, y2, z2
    if e3 == error:
        x, y, z = x3, y3, z3
    return error, x, y, z


@numba.njit(cache=True, error_model="numpy")
def _flipped(px, py, pz, i1, vs, vc, rt, rv, tv, tdel, tn, vp, deleted):
    """Whether moving the vertex with faces rt[vs:vs + vc] (corners rv) to p turns or slivers one of them; marks
    in deleted[k] the faces on the collapsing edge (they go)."""
    for k in range(vc):
        t = rt[vs + k]
        if tdel[t]:
            continue
        s = rv[vs + k]
        id1, id2 = tv[t, _NEXT[s]], tv[t, _NEXT[_NEXT[s]]]
        if id1 == i1 or id2 == i1:
            deleted[k] = 1
            continue
        ax, ay, az = vp[id1, 0] - px, vp[id1, 1] - py, vp[id1, 2] - pz
        ln = np.sqrt(ax * ax + ay * ay + az * az)
        ax, ay, az = ax / ln, ay / ln, az / ln
        bx, by, bz = vp[id2, 0] - px, vp[id2, 1] - py, vp[id2, 2] - pz
        ln = np.sqrt(bx * bx + by * by + bz * bz)
        bx, by, bz = bx / ln, by / ln, bz / ln
        if abs(ax * bx + ay * by + az * bz) > 0.999:
            return True
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        ln = np.sqrt(nx * nx + ny * ny + nz * nz)
        nx, ny, nz = nx / ln, ny / ln, nz / ln
        deleted[k] = 0
        if nx * tn[t, 0] + ny * tn[t, 1] + nz * tn[t, 2] < 0.2:
            return True
    return False


@numba.njit(cache=True, error_model="numpy")
def _update(i0, w, dl, rt, rv, n_refs, vs, vc, tv, tdel, tdirty, terr, vq, vp, border, stamp, clock):
    """Faces of vertex w after the collapse onto i0: those marked in dl go, the others take i0 and new edge
    errors and are appended to the face list (rt, rv) at n_refs; the vertices of every face touched get
    stamp = clock. Returns (new n_refs, faces deleted)."""
    gone = 0
    for k in range(vc[w]):
        t = rt[vs[w] + k]
        if tdel[t]:
            continue
        stamp[tv[t, 0]], stamp[tv[t, 1]], stamp[tv[t, 2]] = clock, clock, clock
        if dl[k]:
            tdel[t] = 1
            gone += 1
            continue
        s = rv[vs[w] + k]
        tv[t, s] = i0
        tdirty[t] = 1
        # the two edges at corner s (slots s and s + 2) change; the third's ends and their quadrics did not, so its
        # error stands (FQMS recomputes it to the same bits)
        a, b, c = tv[t, s], tv[t, _NEXT[s]], tv[t, _NEXT[_NEXT[s]]]
        terr[t, s] = _calculate_error(vq, vp, border, a, b)[0]
        terr[t, _NEXT[_NEXT[s]]] = _calculate_error(vq, vp, border, c, a)[0]
        terr[t, 3] = _min(terr[t, 0], _min(terr[t, 1], terr[t, 2]))
        rt[n_refs], rv[n_refs] = t, s
        n_refs += 1
    return n_refs, gone


@numba.njit(cache=True, error_model="numpy")
def _grow(a, n_keep, size):
    out = np.zeros(size, a.dtype)
    out[:n_keep] = a[:n_keep]
    return out


@numba.njit(cache=True, error_model="numpy")
def _fqms(vp, tv, border, target_count, aggressiveness, alpha, K, max_iterations, preserve_border, update_rate):
    """The FQMS loop in place on vp (n, 3) float64 and tv (m, 3) int32 (whose live rows it compacts to the front,
    in order, as FQMS compacts its triangle vector). Returns (number of faces kept: the first rows of tv,
    vertices used (n,) bool)."""
    n, m = vp.shape[0], tv.shape[0]
    vq = np.zeros((n, 10))
    vs = np.zeros(n, np.int64)
    vc = np.zeros(n, np.int64)
    terr = np.zeros((m, 4))
    tn = np.zeros((m, 3))
    tdel = np.zeros(m, np.uint8)
    tdirty = np.zeros(m, np.uint8)
    # A collapse refused at constant threshold is refused again, to the same bits, until a vertex of the face
    # changes its face list (a face of it deleted or renumbered) or a vertex in those faces moves, and every such
    # change touches a face of that vertex. So with aggressiveness 0, a refused face (failed: the clock then)
    # is passed over until one of its vertices is stamped (by a later collapse): the same result, without the
    # retries of passes 2-20 (FQMS retries them all).
    failed = np.full(m, -1, np.int64)
    stamp = np.full(n, -1, np.int64)
    clock = 0
    constant = aggressiveness == 0.0
    n_live = m
    rt = np.empty(3 * m + 64, np.int32)     # per vertex, its faces (rt) and its corner in each (rv)
    rv = np.empty(3 * m + 64, np.int8)
    n_refs = 0
    deleted0 = np.zeros(64, np.uint8)
    deleted1 = np.zeros(64, np.uint8)
    deleted_triangles = 0
    triangle_count = m
    for iteration in range(max_iterations):
        if triangle_count - deleted_triangles <= target_count:
            break
        if iteration % update_rate == 0:
            if iteration > 0:
                dst = 0
                for t in range(n_live):
                    if not tdel[t]:
                        if dst != t:
                            for j in range(3):
                                tv[dst, j] = tv[t, j]
                                tn[dst, j] = tn[t, j]
                            for j in range(4):
                                terr[dst, j] = terr[t, j]
                            tdirty[dst] = tdirty[t]
                            failed[dst] = failed[t]
                            tdel[dst] = 0
                        dst += 1
                n_live = dst
            vs[:] = 0
            vc[:] = 0
            for t in range(n_live):
                for j in range(3):
                    vc[tv[t, j]] += 1
            start = 0
            for i in range(n):
                vs[i] = start
                start += vc[i]
                vc[i] = 0
            for t in range(n_live):
                for j in range(3):
                    w = tv[t, j]
                    rt[vs[w] + vc[w]] = t
                    rv[vs[w] + vc[w]] = j
                    vc[w] += 1
            n_refs = 3 * n_live
            if iteration == 0:
                _mark_border(n, vs, vc, rt, tv, border)
                for t in range(n_live):
                    a, b, c = tv[t, 0], tv[t, 1], tv[t, 2]
                    ux, uy, uz = vp[b, 0] - vp[a, 0], vp[b, 1] - vp[a, 1], vp[b, 2] - vp[a, 2]
                    wx, wy, wz = vp[c, 0] - vp[a, 0], vp[c, 1] - vp[a, 1], vp[c, 2] - vp[a, 2]
                    nx, ny, nz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
                    ln = np.sqrt(nx * nx + ny * ny + nz * nz)
                    nx, ny, nz = nx / ln, ny / ln, nz / ln
                    tn[t, 0], tn[t, 1], tn[t, 2] = nx, ny, nz
                    d = -(nx * vp[a, 0] + ny * vp[a, 1] + nz * vp[a, 2])
                    for j in range(3):
                        w = tv[t, j]
                        vq[w, 0] = vq[w, 0] + nx * nx
                        vq[w, 1] = vq[w, 1] + nx * ny
                        vq[w, 2] = vq[w, 2] + nx * nz
                        vq[w, 3] = vq[w, 3] + nx * d
                        vq[w, 4] = vq[w, 4] + ny * ny
                        vq[w, 5] = vq[w, 5] + ny * nz
                        vq[w, 6] = vq[w, 6] + ny * d
                        vq[w, 7] = vq[w, 7] + nz * nz
                        vq[w, 8] = vq[w, 8] + nz * d
                        vq[w, 9] = vq[w, 9] + d * d
                for t in range(n_live):
                    a, b, c = tv[t, 0], tv[t, 1], tv[t, 2]
                    e0 = _calculate_error(vq, vp, border, a, b)[0]
                    e1 = _calculate_error(vq, vp, border, b, c)[0]
                    e2 = _calculate_error(vq, vp, border, c, a)[0]
                    terr[t, 0], terr[t, 1], terr[t, 2] = e0, e1, e2
                    terr[t, 3] = _min(e0, _min(e1, e2))
        tdirty[:n_live] = 0
        threshold = alpha * (float(iteration + K) ** aggressiveness)
        for t in range(n_live):
            if terr[t, 3] > threshold or tdel[t] or tdirty[t]:
                continue
            if constant and failed[t] >= 0 and max(stamp[tv[t, 0]], stamp[tv[t, 1]], stamp[tv[t, 2]]) < failed[t]:
                continue
            done = False
            for j in range(3):
                if not terr[t, j] < threshold:
                    continue
                i0, i1 = tv[t, j], tv[t, _NEXT[j]]
                if preserve_border:
                    if border[i0] or border[i1]:
                        continue
                elif border[i0] != border[i1]:
                    continue
                _, px, py, pz = _calculate_error(vq, vp, border, i0, i1)
                c0, c1 = vc[i0], vc[i1]
                if deleted0.shape[0] < c0:
                    deleted0 = _grow(deleted0, deleted0.shape[0], 2 * c0)
                if deleted1.shape[0] < c1:
                    deleted1 = _grow(deleted1, deleted1.shape[0], 2 * c1)
                if _flipped(px, py, pz, i1, vs[i0], c0, rt, rv, tv, tdel, tn, vp, deleted0):
                    continue
                if _flipped(px, py, pz, i0, vs[i1], c1, rt, rv, tv, tdel, tn, vp, deleted1):
                    continue
                vp[i0, 0], vp[i0, 1], vp[i0, 2] = px, py, pz
                for k in range(10):
                    vq[i0, k] = vq[i1, k] + vq[i0, k]
                if n_refs + c0 + c1 > rt.shape[0]:
                    size = 2 * rt.shape[0] + c0 + c1
                    rt, rv = _grow(rt, n_refs, size), _grow(rv, n_refs, size)
                tstart = n_refs
                n_refs, gone = _update(i0, i0, deleted0, rt, rv, n_refs, vs, vc, tv, tdel, tdirty, terr, vq, vp, border,
                                       stamp, clock)
                deleted_triangles += gone
                n_refs, gone = _update(i0, i1, deleted1, rt, rv, n_refs, vs, vc, tv, tdel, tdirty, terr, vq, vp, border,
                                       stamp, clock)
                deleted_triangles += gone
                clock += 1
                tcount = n_refs - tstart
                if tcount <= vc[i0]:
                    for k in range(tcount):
                        rt[vs[i0] + k] = rt[tstart + k]
                        rv[vs[i0] + k] = rv[tstart + k]
                else:
                    vs[i0] = tstart
                vc[i0] = tcount
                done = True
                break
            if not done:
                failed[t] = clock
            if triangle_count - deleted_triangles <= target_count:
                break
    dst = 0
    keep_v = np.zeros(n, np.bool_)
    for t in range(n_live):
        if not tdel[t]:
            for j in range(3):
                tv[dst, j] = tv[t, j]
                keep_v[tv[t, j]] = True
            dst += 1
    return dst, keep_v
