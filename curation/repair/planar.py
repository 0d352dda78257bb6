"""Flat regions of the marching-cubes surface, retriangulated from their borders before anything else reads it.

Marching cubes at resolution 1024 puts about two triangles in every crossed cell, also where the
surface is a plane (the walls of furniture, vehicles, CAD parts, the primitives of generated
assets). :func:`merge_flat_regions` walks the sparse grid in boxes of 4^3, then 2^3, then single
8^3 bricks; in a box whose triangles

1. lie within ``tol`` (lattice units) of one plane, with every face normal within 45 degrees of it,
2. form one disc (one part, Euler characteristic 1, one boundary loop, edges used at most twice),
3. have every vertex off the box's faces except those of the boundary loop,
4. have a boundary loop that, projected onto the plane, is wound like the faces and turns exactly once
   around its area centroid with every edge seen counter-clockwise from it (so it is a simple polygon,
   star-shaped from that centroid, which lies strictly inside the box),

the triangles are replaced by a fan from a new vertex at that centroid (on the plane) to the boundary
loop. The boundary edges are kept as they are, so each box still meets its neighbours edge for edge,
and every new edge ends at the box's own new vertex inside it, so no edge can be made twice: the mesh
stays closed, 2-manifold and consistently wound whatever happened next door. Every point of the new
triangles is within ``tol`` of the plane, as was every point of the old ones, and both are graphs over
the same polygon seen along the normal, so the surface moves by at most ``2 tol`` (the default
``repair.flat_tolerance_voxels`` = 0.025 keeps that under 1e-4 at resolution 1024). A box that fails
a test keeps its triangles and is tried again as its smaller boxes. Hand-written (numba): no library
retriangulates a patch of a mesh with its border fixed; ``bench/bench_funnel.py`` measures what it
saves in the budget and in every later stage.

Frame: lattice units in and out (node spacing 1; the surface extraction's vertices).
"""

import numba
import numpy as np

from curation.repair.simplify import drop_unused

FLAT_LEVELS = (4, 2, 1)          # box sides, in bricks, tried in turn
_MIN_FACES = 12                  # a box with fewer triangles is left alone (nothing to gain)
_COS_MIN = 0.7071                # every face normal within 45 degrees of the box's plane


def merge_flat_regions(verts: np.ndarray, faces: np.ndarray, face_start: np.ndarray, brick_coords: np.ndarray,
                       brick: int, tol: float) -> tuple[np.ndarray, np.ndarray, dict]:
    """Retriangulate the flat boxes of a brick-ordered marching-cubes mesh; unused vertices are dropped.

    verts: (n, 3) float64 lattice units; faces: (m, 3) int, closed and 2-manifold, the faces of brick b in
    ``faces[face_start[b]:face_start[b + 1]]``; brick_coords: (nb, 3) int brick coordinates (node origin
    ``brick * coords``); tol: largest distance from the box's plane (lattice units).
    Returns (verts (n', 3) float64, faces (m', 3) int32, metrics: flat_faces_before, flat_faces_after,
    flat_boxes (per level)).
    """
    faces = np.ascontiguousarray(faces, np.int32)
    face_start = np.ascontiguousarray(face_start, np.int64)
    coords = np.ascontiguousarray(brick_coords, np.int64)
    nb = len(coords)
    done = np.zeros(nb, np.bool_)                       # brick already inside a retriangulated box
    new_parts, new_verts, metrics = [], [], {"flat_faces_before": int(len(faces))}
    n_verts = len(verts)
    for level in FLAT_LEVELS:
        live = np.flatnonzero(~done & (face_start[1:] - face_start[:-1] >= 1))
        if len(live) == 0:
            break
        key = coords[live] // level
        order = np.lexsort((key[:, 2], key[:, 1], key[:, 0]))
        live, key = live[order], key[order]
        cut = np.flatnonzero(np.any(key[1:] != key[:-1], axis=1)) + 1
        group_ptr = np.concatenate([[0], cut, [len(live)]]).astype(np.int64)
        lo = (key[group_ptr[:-1]] * (level * brick)).astype(np.float64)
        ok, new_f, n_new, centres, n_c = _merge_level(verts, faces, face_start, live, group_ptr, lo,
                                                      float(level * brick), float(tol), n_verts)
        for g in np.flatnonzero(ok):
            done[live[group_ptr[g]:group_ptr[g + 1]]] = True
        new_parts.append(new_f[:n_new])
        new_verts.append(centres[:n_c])
        n_verts += n_c
        metrics[f"flat_boxes_{level}"] = int(ok.sum())
    keep_faces = _kept_faces(faces, face_start, done)
    out_f = np.concatenate([keep_faces] + new_parts) if new_parts else keep_faces
    verts = np.concatenate([np.asarray(verts, np.float64)] + new_verts) if new_verts else verts
    metrics["flat_faces_after"] = int(len(out_f))
    verts, out_f = drop_unused(verts, out_f)
    return np.ascontiguousarray(verts), np.ascontiguousarray(out_f), metrics


def _kept_faces(faces, face_start, done):
    keep = np.repeat(~done, np.diff(face_start))
    return faces[:face_start[-1]][keep]


@numba.njit(cache=True, nogil=True)
def _merge_level(verts, faces, face_start, live, group_ptr, lo, side, tol, n_verts):
    """Each group of bricks (``live[group_ptr[g]:group_ptr[g + 1]]``, box ``lo[g]`` + [0, side]^3) tried once:
    (ok (ng,) bool, new faces (cap, 3) int32, their count, new centre vertices (capv, 3), their count);
    new vertices are numbered from n_verts on."""
    ng = len(group_ptr) - 1
    ok = np.zeros(ng, np.bool_)
    cap = 1024
    out = np.empty((cap, 3), np.int32)
    n_out = 0
    centres = np.empty((max(ng, 1), 3))
    n_c = 0
    for g in range(ng):
        k = 0
        for t in range(group_ptr[g], group_ptr[g + 1]):
            b = live[t]
            k += face_start[b + 1] - face_start[b]
        if k < _MIN_FACES:
            continue
        fl = np.empty((k, 3), np.int64)
        k = 0
        for t in range(group_ptr[g], group_ptr[g + 1]):
            b = live[t]
            for fi in range(face_start[b], face_start[b + 1]):
                for c in range(3):
                    fl[k, c] = faces[fi, c]
                k += 1
        tri, centre = _retriangulate(verts, fl, lo[g], side, tol)
        if tri.shape[0] == 0 or tri.shape[0] >= k:
            continue
        ok[g] = True
        centres[n_c] = centre
        while n_out + tri.shape[0] > cap:
            cap *= 2
            grown = np.empty((cap, 3), np.int32)
            grown[:n_out] = out[:n_out]
            out = grown
        for i in range(tri.shape[0]):
            out[n_out, 0] = n_verts + n_c
            out[n_out, 1] = tri[i, 1]
            out[n_out, 2] = tri[i, 2]
            n_out += 1
        n_c += 1
    return ok, out, n_out, centres, n_c


@numba.njit(cache=True, nogil=True)
def _find(table, key, mask):
    """Slot of key in the open-addressing table (-1 = empty), or the empty slot where it would go."""
    h = np.int64((np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(40)) & mask
    while table[h] >= 0 and table[h] != key:
        h = (h + 1) & mask
    return h


@numba.njit(cache=True, nogil=True)
def _retriangulate(verts, fl, lo, side, tol):
    """The patch fl (k, 3) as a fan from a new centre vertex to its boundary loop: ((j, 3) int64 faces with
    global ids, -1 for the centre; the centre (3,)); (0, 3) faces when the patch fails one of the module's tests."""
    fail = np.empty((0, 3), np.int64)
    centre = np.zeros(3)
    k = fl.shape[0]
    fnorm = np.empty((k, 3))
    nx = 0.0
    ny = 0.0
    nz = 0.0
    for i in range(k):                                   # face normals (area-weighted) and their sum
        a, b, c = verts[fl[i, 0]], verts[fl[i, 1]], verts[fl[i, 2]]
        ux, uy, uz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
        vx, vy, vz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
        fnorm[i, 0], fnorm[i, 1], fnorm[i, 2] = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        nx += fnorm[i, 0]
        ny += fnorm[i, 1]
        nz += fnorm[i, 2]
    nn = np.sqrt(nx * nx + ny * ny + nz * nz)
    if nn == 0.0:
        return fail, centre
    nx, ny, nz = nx / nn, ny / nn, nz / nn
    cx = 0.0
    cy = 0.0
    cz = 0.0
    for i in range(k):                                   # test 1: flat (corners, before any sort)
        for c in range(3):
            p = verts[fl[i, c]]
            cx += p[0]
            cy += p[1]
            cz += p[2]
    cx, cy, cz = cx / (3 * k), cy / (3 * k), cz / (3 * k)
    for i in range(k):
        for c in range(3):
            p = verts[fl[i, c]]
            if abs((p[0] - cx) * nx + (p[1] - cy) * ny + (p[2] - cz) * nz) > tol:
                return fail, centre
    for i in range(k):
        fx, fy, fz = fnorm[i, 0], fnorm[i, 1], fnorm[i, 2]
        fn = np.sqrt(fx * fx + fy * fy + fz * fz)
        if fn == 0.0 or fx * nx + fy * ny + fz * nz < _COS_MIN * fn:
            return fail, centre
    size = 1                                             # test 2: one disc (hash tables, no sort)
    while size < 6 * k:
        size *= 2
    vkey = np.full(size, -1, np.int64)
    vval = np.empty(size, np.int64)
    uniq = np.empty(3 * k, np.int64)
    loc = np.empty((k, 3), np.int64)
    nv = 0
    for i in range(k):                                   # local vertex numbering
        for c in range(3):
            h = _find(vkey, fl[i, c], size - 1)
            if vkey[h] < 0:
                vkey[h] = fl[i, c]
                vval[h] = nv
                uniq[nv] = fl[i, c]
                nv += 1
            loc[i, c] = vval[h]
    ekey = np.full(size, -1, np.int64)
    for i in range(k):                                   # directed edges, each at most once
        for c in range(3):
            key = loc[i, c] * nv + loc[i, (c + 1) % 3]
            h = _find(ekey, key, size - 1)
            if ekey[h] >= 0:
                return fail, centre                      # a directed edge twice: not consistently wound
            ekey[h] = key
    nxt = np.full(nv, -1, np.int64)
    n_bnd = 0
    for i in range(k):
        for c in range(3):
            a, b = loc[i, c], loc[i, (c + 1) % 3]
            if ekey[_find(ekey, b * nv + a, size - 1)] >= 0:
                continue
            if nxt[a] >= 0:
                return fail, centre                      # two boundary edges leave one vertex
            nxt[a] = b
            n_bnd += 1
    if n_bnd < 3 or (3 * k + n_bnd) % 2:
        return fail, centre
    if nv - (3 * k + n_bnd) // 2 + k != 1:
        return fail, centre                              # Euler characteristic of a disc
    start = -1
    for i in range(nv):
        if nxt[i] >= 0:
            start = i
            break
    loop = np.empty(n_bnd, np.int64)
    on_loop = np.zeros(nv, np.bool_)
    v = start
    for s in range(n_bnd):
        if v < 0 or on_loop[v]:
            return fail, centre
        loop[s] = v
        on_loop[v] = True
        v = nxt[v]
    if v != start:
        return fail, centre                                      # more than one boundary loop
    eps = 1e-9 * side
    for i in range(nv):                                  # test 3: interior vertices off the box's faces
        if on_loop[i]:
            continue
        p = verts[uniq[i]]
        for a in range(3):
            if p[a] <= lo[a] + eps or p[a] >= lo[a] + side - eps:
                return fail, centre
    if abs(nx) < 0.9:                                    # plane basis (u, w), u x w = n
        ux, uy, uz = 0.0, nz, -ny
    else:
        ux, uy, uz = -nz, 0.0, nx
    un = np.sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux / un, uy / un, uz / un
    wx, wy, wz = ny * uz - nz * uy, nz * ux - nx * uz, nx * uy - ny * ux
    m = n_bnd
    px = np.empty(m)
    py = np.empty(m)
    for s in range(m):
        p = verts[uniq[loop[s]]]
        dx, dy, dz = p[0] - cx, p[1] - cy, p[2] - cz
        px[s] = dx * ux + dy * uy + dz * uz
        py[s] = dx * wx + dy * wy + dz * wz
    area = 0.0                                           # test 4: a star around the area centroid
    gx = 0.0
    gy = 0.0
    for s in range(m):
        t = (s + 1) % m
        cr = px[s] * py[t] - px[t] * py[s]
        area += cr
        gx += (px[s] + px[t]) * cr
        gy += (py[s] + py[t]) * cr
    if area <= 0.0:
        return fail, centre                              # wound against the faces
    gx /= 3.0 * area
    gy /= 3.0 * area
    turn = 0.0
    for s in range(m):
        t = (s + 1) % m
        ax, ay, bx, by = px[s] - gx, py[s] - gy, px[t] - gx, py[t] - gy
        cr = ax * by - ay * bx
        if cr <= 1e-12 * area:
            return fail, centre
        turn += np.arctan2(cr, ax * bx + ay * by)
    if abs(turn - 2.0 * np.pi) > 1e-6:
        return fail, centre                              # winds more than once: not simple
    centre[0] = cx + gx * ux + gy * wx
    centre[1] = cy + gx * uy + gy * wy
    centre[2] = cz + gx * uz + gy * wz
    for a in range(3):
        if centre[a] <= lo[a] + eps or centre[a] >= lo[a] + side - eps:
            return fail, centre
    out = np.empty((m, 3), np.int64)
    for s in range(m):
        out[s, 0], out[s, 1], out[s, 2] = -1, uniq[loop[s]], uniq[loop[(s + 1) % m]]
    return out, centre
