"""Angle-weighted pseudo-normals of a closed triangle mesh: the exact inside/outside sign of a point
from its closest surface point (used by :mod:`curation.sampling.sdf` for its exact band)."""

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
        a, b, c = (vertices[faces[:, k]] for k in range(3))
        cross = np.cross(b - a, c - a)
        volume = float(np.einsum("ij,ij->i", a, cross).sum())
        n = cross / np.maximum(np.linalg.norm(cross, axis=1), 1e-300)[:, None] * (1.0 if volume >= 0 else -1.0)
        self.face = n
        corner = np.zeros((len(faces), 3))
        for k, (p, q, r) in enumerate(((a, b, c), (b, c, a), (c, a, b))):
            e1, e2 = q - p, r - p
            corner[:, k] = np.arctan2(np.linalg.norm(np.cross(e1, e2), axis=1), np.einsum("ij,ij->i", e1, e2))
        weighted = corner[:, :, None] * n[:, None, :]                     # (m, 3 corners, 3)
        self.vertex = np.stack([np.bincount(faces.ravel(), weighted[:, :, i].ravel(), minlength=len(vertices))
                                for i in range(3)], axis=1)
        directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        self.n_vertices = np.int64(len(vertices))
        key = directed.min(1) * self.n_vertices + directed.max(1)
        order = edge_order(key)
        self.edge_key = key[order]
        forward = (directed[:, 0] < directed[:, 1])[order]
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
