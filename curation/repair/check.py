"""Fast topology check of a repaired mesh: closed, consistently wound, vertex-manifold, parts.

``metrics.mesh_stats`` is the reference definition; this is the same test specialised for the
large outputs of the repair (millions of faces), as linear-time compiled loops (numba): the
directed edges are bucketed by their smaller vertex (a counting sort) and matched inside each
bucket, the corners around each vertex are walked once (one cycle per fan), and parts are a
union-find over the matched edges.
"""

import numba
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

_OK, _OPEN, _FLIPPED = 0, 1, 2          # every edge twice in opposite directions / not closed / closed, mis-wound


def cross_rows(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (np.cross is several times slower on large inputs)."""
    out = np.empty_like(u)
    out[:, 0] = u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1]
    out[:, 1] = u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2]
    out[:, 2] = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    return out


def check_topology(vertices: np.ndarray, faces: np.ndarray) -> dict:
    """Topology of a triangle mesh.

    vertices: (n, 3) float; faces: (m, 3) int. Returns is_watertight (every edge used by
    exactly two faces), is_winding_consistent (those two traverse it in opposite directions),
    is_manifold (both, and the faces around every used vertex form one fan), n_components
    (parts joined through edges, -1 when not closed and consistently wound), volume (signed, units^3), area (units^2).
    """
    faces = np.ascontiguousarray(np.asarray(faces).reshape(-1, 3), dtype=_index_dtype(len(vertices)))
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    return _analyse(vertices, faces, drop_negative=False)[1]


def drop_cavities(vertices: np.ndarray, faces: np.ndarray, orient: bool = False) -> tuple[np.ndarray, int, dict]:
    """Remove closed parts of negative signed volume (inward-facing cavity walls) from an outward mesh.

    With ``orient``, a mesh of negative total volume is first turned outward (every face reversed).
    Returns (faces (k, 3) of the input's integer dtype, number of parts removed, ``check_topology`` of the
    result), from one pass over the edges. A mesh that is not closed is returned as is (only reversed).
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    fc = np.ascontiguousarray(np.asarray(faces).reshape(-1, 3), dtype=_index_dtype(len(vertices)))
    keep, out = _analyse(vertices, fc, drop_negative=True, orient=orient)
    flip = out.pop("flipped", False)
    faces = np.asarray(faces)
    if keep is not None:
        faces = faces[keep] if out["n_removed"] else faces
        n_removed = out.pop("n_removed")
    else:
        n_removed = 0
    return (np.ascontiguousarray(faces[:, ::-1]) if flip else faces), n_removed, out


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Divergence-theorem volume of a closed mesh (units^3), positive when the faces wind outward."""
    fc = np.ascontiguousarray(np.asarray(faces).reshape(-1, 3), dtype=_index_dtype(len(vertices)))
    return float(_face_volume_area(np.ascontiguousarray(vertices, dtype=np.float64), fc)[0].sum())


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) float64 triangle areas (units^2)."""
    fc = np.ascontiguousarray(np.asarray(faces).reshape(-1, 3), dtype=_index_dtype(len(vertices)))
    return _areas(np.ascontiguousarray(vertices, dtype=np.float64), fc)


@numba.njit(cache=True, nogil=True)
def _areas(v, f):
    out = np.empty(f.shape[0], np.float64)
    for i in range(f.shape[0]):
        a, b, c = f[i, 0], f[i, 1], f[i, 2]
        u0, u1, u2 = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
        w0, w1, w2 = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
        x, y, z = u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0
        out[i] = 0.5 * np.sqrt(x * x + y * y + z * z)
    return out


def count_parts(faces: np.ndarray, n_vertices: int) -> int:
    """Connected parts of any triangle mesh: faces joined through shared vertices."""
    nf = len(faces)
    if nf == 0:
        return 0
    g = coo_matrix((np.ones(3 * nf, np.int8), (np.repeat(np.arange(nf), 3), faces.reshape(-1) + nf)),
                   shape=(nf + n_vertices,) * 2)
    lab = connected_components(g, directed=False)[1]
    return int(len(np.unique(lab[:nf])))


def _index_dtype(nv: int):
    return np.int32 if nv < 2**31 - 1 else np.int64


_MAX_FACES = (2**31 - 1) // 3                               # directed edges are numbered in int32


def _analyse(vertices: np.ndarray, faces: np.ndarray, drop_negative: bool, orient: bool = False):
    """(keep (m,) bool or None, topology dict); keep drops the negative-volume parts when asked. With
    orient and a negative total volume, the figures are those of the reversed mesh (out["flipped"]): a
    global reversal keeps every edge pairing, fan and part, and negates each volume."""
    nf = len(faces)
    vol_f, area = _face_volume_area(vertices, faces)
    if orient and vol_f.sum() < 0:
        np.negative(vol_f, out=vol_f)
        out = {"flipped": True}
    else:
        out = {}
    out.update(volume=float(vol_f.sum()), area=float(area), n_faces=int(nf))
    if nf == 0:
        out.update(is_watertight=False, is_winding_consistent=False, is_manifold=False, n_components=-1)
        return None, out
    if nf > _MAX_FACES:
        raise ValueError(f"check_topology handles at most {_MAX_FACES} faces")
    twin, status = _twins(faces, len(vertices))
    if status != _OK:
        out.update(is_watertight=status == _FLIPPED, is_winding_consistent=False, is_manifold=False,
                   n_components=-1)
        return None, out
    comp, n = _face_parts(twin, nf)
    part_vol = np.bincount(comp, vol_f, minlength=n)
    keep_part = part_vol > 0 if drop_negative else np.ones(n, bool)
    fans, used = _fans_and_vertices(faces, twin, comp, keep_part, len(vertices))
    out.update(is_watertight=True, is_winding_consistent=True, is_manifold=bool(fans == used),
               n_components=int(keep_part.sum()))
    if not drop_negative:
        return None, out
    keep = keep_part[comp]
    n_removed = int(n - keep_part.sum())
    if n_removed:
        out["volume"] = float(part_vol[keep_part].sum())
        out["area"] = float(_face_volume_area(vertices, faces[keep])[1])
        out["n_faces"] = int(keep.sum())
    out["n_removed"] = n_removed
    return keep, out


@numba.njit(cache=True, nogil=True)
def _face_volume_area(v, f):
    """Per-face signed volume contribution (m,) float64 (a . (b x c) / 6) and the total area."""
    m = f.shape[0]
    vol = np.empty(m, np.float64)
    area = 0.0
    for i in range(m):
        a0, a1, a2 = v[f[i, 0], 0], v[f[i, 0], 1], v[f[i, 0], 2]
        b0, b1, b2 = v[f[i, 1], 0], v[f[i, 1], 1], v[f[i, 1], 2]
        c0, c1, c2 = v[f[i, 2], 0], v[f[i, 2], 1], v[f[i, 2], 2]
        vol[i] = (a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2) + a2 * (b0 * c1 - b1 * c0)) / 6.0
        u0, u1, u2 = b0 - a0, b1 - a1, b2 - a2
        w0, w1, w2 = c0 - a0, c1 - a1, c2 - a2
        x, y, z = u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0
        area += 0.5 * np.sqrt(x * x + y * y + z * z)
    return vol, area


@numba.njit(cache=True, nogil=True)
def _twins(f, nv):
    """Opposite directed edge of every directed edge 3i+k (f[i,k] -> f[i,k+1]), and a status.

    Status _OK when every undirected edge is used exactly twice, once in each direction; _FLIPPED
    when exactly twice but once in the same direction; _OPEN otherwise (boundary or non-manifold edge).
    """
    ne = 3 * f.shape[0]
    start = np.zeros(nv + 1, np.int64)
    for e in range(ne):
        a, b = f[e // 3, e % 3], f[e // 3, (e % 3 + 1) % 3]
        start[min(a, b) + 1] += 1
    for i in range(nv):
        start[i + 1] += start[i]
    fill = start[:-1].copy()
    bucket = np.empty(ne, np.int32)
    for e in range(ne):
        a, b = f[e // 3, e % 3], f[e // 3, (e % 3 + 1) % 3]
        lo = min(a, b)
        bucket[fill[lo]] = np.int32(e)
        fill[lo] += 1
    twin = np.full(ne, -1, np.int32)
    status = _OK
    for lo in range(nv):
        for p in range(start[lo], start[lo + 1]):
            e = bucket[p]
            if twin[e] >= 0:
                continue
            a, b = f[e // 3, e % 3], f[e // 3, (e % 3 + 1) % 3]
            hi = max(a, b)
            match = -1
            for q in range(p + 1, start[lo + 1]):
                g = bucket[q]
                c, d = f[g // 3, g % 3], f[g // 3, (g % 3 + 1) % 3]
                if max(c, d) == hi:
                    if match >= 0 or twin[g] >= 0:
                        return twin, _OPEN                   # a third use of the edge
                    match = g
            if match < 0:
                return twin, _OPEN                           # a boundary edge
            if f[match // 3, match % 3] == a:
                status = _FLIPPED
            twin[e], twin[match] = np.int32(match), np.int32(e)
    return twin, status


@numba.njit(cache=True, nogil=True)
def _find(parent, x):
    root = x
    while parent[root] != root:
        root = parent[root]
    while parent[x] != root:
        parent[x], x = root, parent[x]
    return root


@numba.njit(cache=True, nogil=True)
def _face_parts(twin, nf):
    """Part label (m,) int32 in [0, n) per face (faces joined through matched edges), and n."""
    parent = np.arange(nf, dtype=np.int32)
    for e in range(twin.shape[0]):
        a, b = _find(parent, e // 3), _find(parent, twin[e] // 3)
        if a != b:
            parent[max(a, b)] = np.int32(min(a, b))
    label = np.empty(nf, np.int32)
    n = 0
    for i in range(nf):
        r = _find(parent, i)
        if r == i:
            label[i] = n
            n += 1
        else:
            label[i] = label[r]                              # r < i: already labelled
    return label, n


@numba.njit(cache=True, nogil=True)
def _fans_and_vertices(f, twin, comp, keep_part, nv):
    """(corner cycles around vertices, distinct vertices) over the faces of kept parts.

    The corner of f[i,k] steps to the corner of the same vertex across edge 3i+k; each cycle is
    one fan, so a closed mesh is vertex-manifold when there is one cycle per used vertex. A cycle
    never leaves its part, so dropping whole parts keeps the count exact.
    """
    ne = twin.shape[0]
    seen = np.zeros(ne, np.bool_)
    used = np.zeros(nv, np.bool_)
    fans = 0
    n_used = 0
    for e0 in range(ne):
        if seen[e0] or not keep_part[comp[e0 // 3]]:
            continue
        fans += 1
        v = f[e0 // 3, e0 % 3]
        if not used[v]:
            used[v] = True
            n_used += 1
        e = e0
        while not seen[e]:
            seen[e] = True
            t = twin[e]
            e = 3 * (t // 3) + (t % 3 + 1) % 3
    return fans, n_used
