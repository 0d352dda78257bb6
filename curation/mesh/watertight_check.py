"""Fast topology check of a repaired mesh: closed, consistently wound, vertex-manifold, parts.

``metrics.mesh_stats`` is the reference definition; this is the same test specialised for the
large outputs of the repair (millions of faces): one sort of the directed edges and a pointer-
jumping cycle count of the corners around each vertex, all vectorized.
"""

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


def cross_rows(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (np.cross is several times slower on large inputs)."""
    out = np.empty_like(u)
    out[:, 0] = u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1]
    out[:, 1] = u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2]
    out[:, 2] = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    return out


def check_topology(vertices: np.ndarray, faces: np.ndarray) -> dict:
    """Topology of a triangle mesh.

    vertices: (n, 3) float64; faces: (m, 3) int64. Returns is_watertight (every edge used by
    exactly two faces), is_winding_consistent (those two traverse it in opposite directions),
    is_manifold (both, and the faces around every used vertex form one fan), n_components
    (parts joined through edges, -1 when not closed and consistently wound), volume (signed, units^3), area (units^2).
    """
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    nv, nf = len(vertices), len(faces)
    a, b, c = (np.asarray(vertices, np.float64)[faces[:, k]] for k in range(3))
    cr = cross_rows(b - a, c - a)
    out = {"volume": float(np.einsum("ij,ij->i", a, cr).sum() / 6.0),
           "area": float(0.5 * np.linalg.norm(cr, axis=1).sum()), "n_faces": int(nf)}
    twin = _twins(faces, nv) if nf else None
    if twin is None:
        und = np.sort(np.stack([faces.reshape(-1), faces[:, [1, 2, 0]].reshape(-1)], axis=1), axis=1)
        counts = np.unique(und[:, 0] * nv + und[:, 1], return_counts=True)[1] if nf else np.zeros(0)
        out.update(is_watertight=bool(nf and np.all(counts == 2)), is_winding_consistent=False,
                   is_manifold=False, n_components=-1)
        return out
    out.update(is_watertight=True, is_winding_consistent=True)
    valence = np.bincount(faces.reshape(-1), minlength=nv)
    out["is_manifold"] = _count_fans(twin, int(valence.max())) == int((valence > 0).sum())
    out["n_components"] = int(_face_parts(twin, nf)[0])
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


def _face_parts(twin: np.ndarray, nf: int) -> tuple[int, np.ndarray]:
    adj = coo_matrix((np.ones(3 * nf, np.int8), (np.repeat(np.arange(nf), 3), twin // 3)), shape=(nf, nf))
    return connected_components(adj, directed=False)


def drop_cavities(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, int, dict]:
    """Remove closed parts of negative signed volume (inward-facing cavity walls) from an outward mesh.

    Returns (faces (k, 3) int64, number of parts removed, ``check_topology`` of the result), sharing
    one edge sort between the two. A mesh that is not closed is returned as is.
    """
    twin = _twins(faces, len(vertices)) if len(faces) else None
    if twin is None:
        return faces, 0, check_topology(vertices, faces)
    n, lab = _face_parts(twin, len(faces))
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    vol = np.bincount(lab, np.einsum("ij,ij->i", a, cross_rows(b, c)) / 6.0, minlength=n)
    keep = vol > 0
    if keep.all():
        valence = np.bincount(faces.reshape(-1), minlength=len(vertices))
        cr = cross_rows(b - a, c - a)
        return faces, 0, {"volume": float(vol.sum()), "area": float(0.5 * np.linalg.norm(cr, axis=1).sum()),
                          "n_faces": int(len(faces)), "is_watertight": True, "is_winding_consistent": True,
                          "is_manifold": _count_fans(twin, int(valence.max())) == int((valence > 0).sum()),
                          "n_components": int(n)}
    faces = faces[keep[lab]]
    return faces, int((~keep).sum()), check_topology(vertices, faces)


def _twins(faces: np.ndarray, nv: int) -> np.ndarray | None:
    """Index of the opposite directed edge of every directed edge 3f+k (f[k] -> f[k+1]).

    None unless every undirected edge is used exactly twice, once in each direction.
    """
    src = faces.reshape(-1)
    dst = faces[:, [1, 2, 0]].reshape(-1)
    lo, hi = np.minimum(src, dst), np.maximum(src, dst)
    order = np.argsort(lo * nv + hi)
    if len(order) % 2:
        return None
    a, b = order[0::2], order[1::2]
    ka, kb = lo[a] * nv + hi[a], lo[b] * nv + hi[b]
    if not np.array_equal(ka, kb) or np.any(kb[:-1] == ka[1:]) or np.any(src[a] == src[b]):
        return None                                          # boundary, non-manifold or same-direction edge
    twin = np.empty(len(order), np.int64 if len(order) >= 2**31 else np.int32)
    twin[a], twin[b] = b, a
    return twin


def _count_fans(twin: np.ndarray, max_valence: int) -> int:
    """Number of corner cycles around vertices (one per fan) by pointer jumping on the next-corner map."""
    e = np.arange(len(twin), dtype=twin.dtype)
    step = (3 * (twin // 3) + (twin % 3 + 1) % 3).astype(twin.dtype)   # corner of f[k] across edge 3f+k
    label = e.copy()
    for _ in range(int(np.ceil(np.log2(max(max_valence, 2)))) + 1):
        label = np.minimum(label, label[step])               # min over 2^t corners along the cycle
        step = step[step]
    return int((label == e).sum())
