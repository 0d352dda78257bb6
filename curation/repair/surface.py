"""Marching cubes on the sparse brick field: one closed, 2-manifold, outward mesh, in compiled loops.

No case table: in each cell with a sign change, every cube face contributes the segments
between the crossing points on its edges (a face with four crossings is resolved by the sign
of its bilinear saddle, which depends on that face's four values only, so the two cells sharing
a face always agree); the segments are oriented (the positive side, the exterior, is on the
left seen from outside the cell) and chained into loops, and each loop is fanned into
triangles from a corner whose diagonals cross no ambiguous face (else from a new vertex at the
loop's centre), so no edge is ever used by more than two triangles. One vertex per crossed
lattice edge, numbered by rank in per-brick crossing bitmasks, so bricks stitch without any
sort or merge. Normals point to increasing field values (outward).
"""

import numba
import numpy as np

from curation.repair.bricks import Bricks

_B = 8                                                       # fine nodes per brick side (bit layout below)
_WORDS = _B ** 3 * 3 // 64                                   # uint64 words of crossing bits per brick


def _tables():
    """Cell corner / edge / face tables; corner c = 4 dx + 2 dy + dz."""
    corners = np.array([[c >> 2 & 1, c >> 1 & 1, c & 1] for c in range(8)])
    edges = []                                               # (lower corner, upper corner, axis)
    for a in range(3):
        for c in range(8):
            if corners[c, a] == 0:
                edges.append((c, c + (4, 2, 1)[a], a))
    edges = np.array(edges)
    faces_c, faces_e = [], []
    for a in range(3):
        for side in (0, 1):
            n = np.zeros(3)
            n[a] = 1 if side else -1
            cs = [c for c in range(8) if corners[c, a] == side]
            ctr = corners[cs].mean(0)
            u = np.eye(3)[(a + 1) % 3]
            w = np.cross(n, u)                               # (u, w, n) right-handed: angle order is CCW seen from outside
            ang = [np.arctan2((corners[c] - ctr) @ w, (corners[c] - ctr) @ u) for c in cs]
            cs = [cs[i] for i in np.argsort(ang)]
            faces_c.append(cs)
            row = []
            for i in range(4):
                p, q = sorted((cs[i], cs[(i + 1) % 4]))
                row.append(int(np.flatnonzero((edges[:, 0] == p) & (edges[:, 1] == q))[0]))
            faces_e.append(row)
    edge_faces = np.zeros((12, 2), np.int64)
    fill = np.zeros(12, np.int64)
    for f, row in enumerate(faces_e):
        for e in row:
            edge_faces[e, fill[e]] = f
            fill[e] += 1
    return (corners.astype(np.int64), edges.astype(np.int64), np.array(faces_c, np.int64),
            np.array(faces_e, np.int64), edge_faces)


CORNERS, EDGES, FACE_CORNERS, FACE_EDGES, EDGE_FACES = _tables()


def extract_surface(field: np.ndarray, bricks: Bricks, coarse_ext: np.ndarray, n_nodes: int, face_start: bool = False):
    """Triangles of the zero level set: (lattice vertices (v, 3) float64, faces (f, 3) int32), outward;
    with ``face_start`` also (nb + 1,) int64: the faces of band brick b are ``faces[face_start[b]:face_start[b + 1]]``.

    field: (nb, B, B, B) float32 band values, nonzero (+ outside); coarse_ext: (G, G, G) bool, the sign
    of the bricks outside the band (exterior +1, else -1). Cells are taken from band bricks (their lower
    corner in the band); a crossed edge whose owner brick is not in the band is reported by leaving the
    cell out (the topology check then fails), which cannot happen when the band border is consistent.
    """
    if bricks.size != _B:
        raise ValueError("the surface extraction needs 8-node bricks")
    fill = np.where(coarse_ext, np.float32(1.0), np.float32(-1.0))
    field = np.ascontiguousarray(field, np.float32)
    index = np.ascontiguousarray(bricks.index, np.int32)
    coords = np.ascontiguousarray(bricks.coords, np.int64)
    nbr = _neighbour_slots(index, coords)
    masks, counts = _crossing_masks(field, fill, index, coords, nbr)
    base = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=base[1:])
    if base[-1] >= 2**31 - 2**20:
        raise ValueError("more surface vertices than int32 face indices can number")
    prefix = _word_prefix(masks)
    verts, faces, nv, starts = _mesh(field, fill, index, coords, nbr, masks, prefix, base,
                                     CORNERS, EDGES, FACE_CORNERS, FACE_EDGES, EDGE_FACES)
    return (verts[:nv], faces, starts) if face_start else (verts[:nv], faces)


def _neighbour_slots(index: np.ndarray, coords: np.ndarray) -> np.ndarray:
    """(nb, 8) slot of the brick at +corner offset (4 dx + 2 dy + dz) of each band brick, -1 outside the band."""
    out = np.empty((len(coords), 8), np.int32)
    for c in range(8):
        t = coords + CORNERS[c]
        out[:, c] = index[t[:, 0], t[:, 1], t[:, 2]]
    return out


@numba.njit(cache=True, nogil=True)
def _block(field, fill, coords, nbr, b, out):
    """The brick's (B+1)^3 node values (the brick and one node layer of its + neighbours) into out."""
    s = _B
    for i in range(s + 1):
        bi, li = (1, 0) if i == s else (0, i)
        for j in range(s + 1):
            bj, lj = (1, 0) if j == s else (0, j)
            for k in range(s + 1):
                bk, lk = (1, 0) if k == s else (0, k)
                slot = nbr[b, 4 * bi + 2 * bj + bk]
                if slot >= 0:
                    out[i, j, k] = field[slot, li, lj, lk]
                else:
                    out[i, j, k] = fill[coords[b, 0] + bi, coords[b, 1] + bj, coords[b, 2] + bk]


@numba.njit(cache=True, nogil=True)
def _crossing_masks(field, fill, index, coords, nbr):
    """Per band brick: bitmask (nb, WORDS) uint64 of its crossed edges (bit 3 * local node + axis, the
    edge from the node to its + axis neighbour), and their count (nb,)."""
    nb = coords.shape[0]
    masks = np.zeros((nb, _WORDS), np.uint64)
    counts = np.zeros(nb, np.int64)
    blk = np.empty((_B + 1, _B + 1, _B + 1), np.float32)
    for b in range(nb):
        _block(field, fill, coords, nbr, b, blk)
        n = 0
        for i in range(_B):
            for j in range(_B):
                for k in range(_B):
                    v = blk[i, j, k] > 0
                    node = (i * _B + j) * _B + k
                    for a in range(3):
                        w = blk[i + 1, j, k] if a == 0 else (blk[i, j + 1, k] if a == 1 else blk[i, j, k + 1])
                        if (w > 0) != v:
                            bit = 3 * node + a
                            masks[b, bit >> 6] |= np.uint64(1) << np.uint64(bit & 63)
                            n += 1
        counts[b] = n
    return masks, counts


@numba.njit(cache=True, nogil=True)
def _popcount(x):
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return int((x * np.uint64(0x0101010101010101)) >> np.uint64(56))


@numba.njit(cache=True, nogil=True)
def _word_prefix(masks):
    """(nb, WORDS) int32: crossed edges of the brick in the words before each word."""
    out = np.zeros(masks.shape, np.int32)
    for b in range(masks.shape[0]):
        acc = 0
        for w in range(_WORDS):
            out[b, w] = acc
            acc += _popcount(masks[b, w])
    return out


@numba.njit(cache=True, nogil=True)
def _vertex_id(index, masks, prefix, base, x, y, z, a):
    """Vertex number of the crossed lattice edge from node (x, y, z) along axis a; -1 if not a band edge."""
    slot = index[x // _B, y // _B, z // _B]
    if slot < 0:
        return -1
    bit = 3 * (((x % _B) * _B + (y % _B)) * _B + (z % _B)) + a
    w = bit >> 6
    m = masks[slot, w]
    below = m & ((np.uint64(1) << np.uint64(bit & 63)) - np.uint64(1))
    return base[slot] + prefix[slot, w] + _popcount(below)


@numba.njit(cache=True, nogil=True)
def _mesh(field, fill, index, coords, nbr, masks, prefix, base, corners, edges, face_c, face_e, edge_f):
    nb = coords.shape[0]
    n_edge_verts = base[nb]
    cap_v = n_edge_verts + 1024
    verts = np.empty((cap_v, 3), np.float64)
    cap_f = 2 * n_edge_verts + 1024
    faces = np.empty((cap_f, 3), np.int32)
    nv, nf = n_edge_verts, 0
    blk = np.empty((_B + 1, _B + 1, _B + 1), np.float32)
    loc_id = np.empty((_B, _B, _B, 3), np.int64)
    val = np.empty(8, np.float32)
    vid = np.empty(12, np.int64)
    nxt = np.empty(12, np.int64)
    loop = np.empty(12, np.int64)
    xs = np.empty(4, np.int64)
    ys = np.empty(4, np.int64)
    starts = np.empty(nb + 1, np.int64)
    for b in range(nb):
        starts[b] = nf
        _block(field, fill, coords, nbr, b, blk)
        ox, oy, oz = coords[b, 0] * _B, coords[b, 1] * _B, coords[b, 2] * _B
        vb = base[b]
        for i in range(_B):                                  # vertex positions of the brick's own edges
            for j in range(_B):
                for k in range(_B):
                    v0 = blk[i, j, k]
                    for a in range(3):
                        w = blk[i + 1, j, k] if a == 0 else (blk[i, j + 1, k] if a == 1 else blk[i, j, k + 1])
                        if (w > 0) != (v0 > 0):
                            t = np.float64(v0) / (np.float64(v0) - np.float64(w))
                            verts[vb, 0] = ox + i + (t if a == 0 else 0.0)
                            verts[vb, 1] = oy + j + (t if a == 1 else 0.0)
                            verts[vb, 2] = oz + k + (t if a == 2 else 0.0)
                            loc_id[i, j, k, a] = vb
                            vb += 1
        lo, hi = blk.min(), blk.max()
        if not (lo < 0 < hi):
            continue
        for i in range(_B):
            for j in range(_B):
                for k in range(_B):
                    code = 0
                    for c in range(8):
                        val[c] = blk[i + corners[c, 0], j + corners[c, 1], k + corners[c, 2]]
                        if val[c] > 0:
                            code |= 1 << c
                    if code == 0 or code == 255:
                        continue
                    ok = True
                    for e in range(12):                      # vertex of each crossed cell edge
                        p, q, a = edges[e, 0], edges[e, 1], edges[e, 2]
                        vid[e] = -1
                        nxt[e] = -1
                        if (val[p] > 0) != (val[q] > 0):
                            ii, jj, kk = i + corners[p, 0], j + corners[p, 1], k + corners[p, 2]
                            if ii < _B and jj < _B and kk < _B:      # the brick's own edge
                                vid[e] = loc_id[ii, jj, kk, a]
                            else:
                                vid[e] = _vertex_id(index, masks, prefix, base, ox + ii, oy + jj, oz + kk, a)
                            if vid[e] < 0:
                                ok = False
                    if not ok:
                        continue
                    amb = 0
                    for f in range(6):                       # oriented segments on each cube face
                        nx = 0
                        ny = 0
                        for s in range(4):
                            c0, c1 = face_c[f, s], face_c[f, (s + 1) % 4]
                            if (val[c0] > 0) != (val[c1] > 0):
                                if val[c0] > 0:
                                    xs[nx] = s
                                    nx += 1
                                else:
                                    ys[ny] = s
                                    ny += 1
                        if nx == 1:
                            nxt[face_e[f, xs[0]]] = face_e[f, ys[0]]
                        elif nx == 2:
                            amb |= 1 << f
                            c0, c1, c2, c3 = face_c[f, 0], face_c[f, 1], face_c[f, 2], face_c[f, 3]
                            saddle = np.float64(val[c0]) * val[c2] - np.float64(val[c1]) * val[c3]
                            pos_first = val[c0] > 0              # corners 0 and 2 are the positive pair
                            join_pos = saddle == 0 or (saddle > 0) == pos_first   # sign of the bilinear saddle
                            for r in range(2):
                                s = xs[r]                         # a +- crossing on side s: the negative corner is s+1
                                if join_pos:                      # positives joined: cut off the negative corner s+1
                                    tgt = (s + 1) % 4
                                else:                             # negatives joined: cut off the positive corner s
                                    tgt = (s + 3) % 4
                                nxt[face_e[f, s]] = face_e[f, tgt]
                    done = 0
                    for e0 in range(12):                     # chain segments into loops, fan each loop
                        if vid[e0] < 0 or (done >> e0) & 1:
                            continue
                        n = 0
                        e = e0
                        while e >= 0 and not (done >> e) & 1:
                            done |= 1 << e
                            loop[n] = e
                            n += 1
                            e = nxt[e]
                        apex = -1
                        for s in range(n):
                            good = True
                            for d in range(2, n - 1):
                                p, q = loop[s], loop[(s + d) % n]
                                for u in range(2):
                                    fu = edge_f[p, u]
                                    if (amb >> fu) & 1 and (edge_f[q, 0] == fu or edge_f[q, 1] == fu):
                                        good = False
                            if good:
                                apex = s
                                break
                        if nf + n + 2 > cap_f:
                            cap_f = 2 * cap_f
                            grown = np.empty((cap_f, 3), np.int32)
                            grown[:nf] = faces[:nf]
                            faces = grown
                        if apex >= 0:
                            for d in range(1, n - 1):
                                faces[nf, 0] = vid[loop[apex]]
                                faces[nf, 1] = vid[loop[(apex + d) % n]]
                                faces[nf, 2] = vid[loop[(apex + d + 1) % n]]
                                nf += 1
                        else:                                # a new vertex at the loop's centre
                            if nv + 1 > cap_v:
                                cap_v = 2 * cap_v
                                grown_v = np.empty((cap_v, 3), np.float64)
                                grown_v[:nv] = verts[:nv]
                                verts = grown_v
                            cx = 0.0
                            cy = 0.0
                            cz = 0.0
                            for s in range(n):
                                ee = loop[s]
                                p, q, a = edges[ee, 0], edges[ee, 1], edges[ee, 2]
                                t = np.float64(val[p]) / (np.float64(val[p]) - np.float64(val[q]))
                                cx += ox + i + corners[p, 0] + (t if a == 0 else 0.0)
                                cy += oy + j + corners[p, 1] + (t if a == 1 else 0.0)
                                cz += oz + k + corners[p, 2] + (t if a == 2 else 0.0)
                            verts[nv, 0], verts[nv, 1], verts[nv, 2] = cx / n, cy / n, cz / n
                            for s in range(n):
                                faces[nf, 0] = nv
                                faces[nf, 1] = vid[loop[s]]
                                faces[nf, 2] = vid[loop[(s + 1) % n]]
                                nf += 1
                            nv += 1
    starts[nb] = nf
    return verts, faces[:nf].copy(), nv, starts
