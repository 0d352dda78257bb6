"""Angle-weighted pseudo-normals of a closed triangle mesh: the exact inside/outside sign of a point
from its closest surface point (used by :mod:`curation.sampling.sdf` for its exact band)."""

import numba
import numpy as np

from curation.constants import PSEUDO_NORMAL_TOL


def edge_order(key: np.ndarray) -> np.ndarray:
    """``np.argsort(key, kind="stable")`` for (k,) int64 keys: an unstable (faster) sort, with the
    members of each pair of equal keys put in index order; a key seen 3+ times: the stable sort."""
    order = np.argsort(key)
    ks = key[order]
    if len(ks) > 2 and np.any(ks[2:] == ks[:-2]):
        return np.argsort(key, kind="stable")
    eq = np.flatnonzero(ks[1:] == ks[:-1])
    first, second = order[eq], order[eq + 1]
    order[eq], order[eq + 1] = np.minimum(first, second), np.maximum(first, second)
    return order


class PseudoNormals:
    """Angle-weighted pseudo-normals (Baerentzen & Aanaes 2005) of a closed, consistently wound mesh.

    The sign of ``(x - c) . N`` with c the closest surface point of x and N the pseudo-normal of the
    face, edge or vertex that c lies on is the inside/outside sign, exactly, for a watertight
    edge-manifold mesh. ``ok`` is False when the winding is inconsistent (then rays are used).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        faces = np.ascontiguousarray(faces, np.int64)
        self.face, self.vertex, key, fwd = _normals(np.ascontiguousarray(vertices, np.float64), faces)
        n = self.face
        self.n_vertices = np.int64(len(vertices))
        order = edge_order(key)
        self.edge_key = key[order]
        forward = fwd[order]
        self.ok = bool(len(key) % 2 == 0 and np.all(self.edge_key[0::2] == self.edge_key[1::2])
                       and np.all(forward[0::2] != forward[1::2]))
        if self.ok:
            self.edge_key = self.edge_key[0::2]
            self.edge = n[order[0::2] // 3] + n[order[1::2] // 3]     # (e, 3) per unique edge
            directed_edge = np.empty(len(key), np.int64)
            directed_edge[order] = np.arange(len(key)) // 2
            self.face_edge = directed_edge.reshape(-1, 3)[:, [1, 2, 0]]  # (m, 3) edge opposite corner k
        self.faces = faces

    def normal(self, face: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """(k, 3) pseudo-normal at closest points given by face id (k,) and Embree barycentrics uv (k, 2)."""
        w = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)    # weights of corners 0, 1, 2
        small = w < PSEUDO_NORMAL_TOL
        n_small = small.sum(1)
        out = self.face[face].copy()
        at_vertex = n_small >= 2
        out[at_vertex] = self.vertex[self.faces[face[at_vertex], np.argmax(w[at_vertex], axis=1)]]
        at_edge = np.flatnonzero(n_small == 1)
        if len(at_edge):
            zero = np.argmax(small[at_edge], axis=1)                       # the corner opposite the edge
            f = self.faces[face[at_edge]]
            p, q = f[np.arange(len(at_edge)), (zero + 1) % 3], f[np.arange(len(at_edge)), (zero + 2) % 3]
            key = np.minimum(p, q) * self.n_vertices + np.maximum(p, q)
            out[at_edge] = self.edge[np.searchsorted(self.edge_key, key)]
        return out


@numba.njit(cache=True, nogil=True)
def _normals(v, f):
    """One pass over the faces (a compiled loop: 0.1 s against numpy's 0.6 s on 614 K faces): unit face normals
    (m, 3), outward (flipped when the signed volume is negative), the angle-weighted sums of them per vertex (n, 3),
    and per directed edge (corner k -> k + 1 of each face, 3m) its undirected key min * n + max and whether it runs
    from the smaller vertex."""
    m, nv = f.shape[0], v.shape[0]
    face = np.empty((m, 3))
    angle = np.empty((m, 3))
    key = np.empty(3 * m, np.int64)
    fwd = np.empty(3 * m, np.bool_)
    volume = 0.0
    for i in range(m):
        for k in range(3):
            p, q, r = f[i, k], f[i, (k + 1) % 3], f[i, (k + 2) % 3]
            e1x, e1y, e1z = v[q, 0] - v[p, 0], v[q, 1] - v[p, 1], v[q, 2] - v[p, 2]
            e2x, e2y, e2z = v[r, 0] - v[p, 0], v[r, 1] - v[p, 1], v[r, 2] - v[p, 2]
            cx, cy, cz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
            angle[i, k] = np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), e1x * e2x + e1y * e2y + e1z * e2z)
            if k == 0:
                nn = max(np.sqrt(cx * cx + cy * cy + cz * cz), 1e-300)
                face[i, 0], face[i, 1], face[i, 2] = cx / nn, cy / nn, cz / nn
                volume += v[p, 0] * cx + v[p, 1] * cy + v[p, 2] * cz
            key[3 * i + k] = min(p, q) * nv + max(p, q)
            fwd[3 * i + k] = p < q
    sign = 1.0 if volume >= 0 else -1.0
    vert = np.zeros((nv, 3))
    for i in range(m):
        for c in range(3):
            face[i, c] *= sign
        for k in range(3):
            p = f[i, k]
            for c in range(3):
                vert[p, c] += angle[i, k] * face[i, c]
    return face, vert, key, fwd
