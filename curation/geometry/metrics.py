"""Mesh and point-set measurements shared by repair, filters and sampling.

``mesh_stats`` measures a triangle mesh (size, area, volume, parts, topology);
``chamfer_fscore`` and ``normal_consistency`` compare two point sets with a
k-d tree. Pure numpy/scipy: no trimesh object is built, inputs are never mutated.
"""

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
from scipy.spatial import cKDTree


def _edges(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges of ``faces`` and, per directed edge, the index of its undirected edge.

    Returns (directed (3m, 2) int64, ordered as face 0's (v0 v1), (v1 v2), (v2 v0), face 1's ...;
    inverse (3m,) int64 index into the sorted unique undirected edges).
    """
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = np.minimum(directed[:, 0], directed[:, 1]) * np.int64(n_vertices) + np.maximum(directed[:, 0], directed[:, 1])
    _, inverse = np.unique(key, return_inverse=True)
    return directed, inverse.ravel()


def _n_components(n_faces: int, inverse: np.ndarray) -> int:
    """Connected parts of the mesh: faces joined through shared edges (trimesh's face adjacency)."""
    if n_faces == 0:
        return 0
    edge_face = np.repeat(np.arange(n_faces), 3)
    order = np.argsort(inverse, kind="stable")
    same = inverse[order[1:]] == inverse[order[:-1]]
    rows, cols = edge_face[order[:-1]][same], edge_face[order[1:]][same]
    graph = scipy.sparse.coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n_faces, n_faces))
    n, _ = scipy.sparse.csgraph.connected_components(graph, directed=False)
    return int(n)


def _is_vertex_manifold(n_faces: int, faces: np.ndarray, directed: np.ndarray, inverse: np.ndarray,
                        counts: np.ndarray) -> bool:
    """Every vertex's incident faces form one fan joined through manifold edges.

    Nodes are face corners (3m); the two faces of each manifold edge join their corners at both
    end vertices. A vertex is manifold when all its corners end in one connected group.
    """
    corner_vertex = faces.ravel()
    edge_face = np.repeat(np.arange(n_faces), 3)
    manifold = counts[inverse] == 2
    idx = np.flatnonzero(manifold)
    order = idx[np.argsort(inverse[idx], kind="stable")]
    first, second = order[0::2], order[1::2]
    rows, cols = [], []
    for end in (0, 1):
        v = directed[first, end]
        f1, f2 = edge_face[first], edge_face[second]
        k1 = np.argmax(faces[f1] == v[:, None], axis=1)
        k2 = np.argmax(faces[f2] == v[:, None], axis=1)
        rows.append(f1 * 3 + k1)
        cols.append(f2 * 3 + k2)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    n = 3 * n_faces
    graph = scipy.sparse.coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n, n))
    _, labels = scipy.sparse.csgraph.connected_components(graph, directed=False)
    pairs = np.unique(corner_vertex * np.int64(n) + labels)
    return bool(len(pairs) == len(np.unique(corner_vertex)))


def _signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Divergence-theorem volume, positive for outward (counter-clockwise from outside) winding."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def mesh_stats(vertices: np.ndarray, faces: np.ndarray) -> dict:
    """Size, area, volume and topology of a triangle mesh.

    vertices: (n, 3) float, any frame; faces: (m, 3) int indices into vertices.
    Returns a dict of plain Python numbers:
      n_vertices, n_faces; area (units^2); volume (units^3, signed: positive when the faces
      wind outward; meaningful only when watertight); n_components (parts joined through shared
      edges, as trimesh's face adjacency); n_boundary_edges (edges used by one face); n_nonmanifold_edges (used by 3+ faces);
      is_watertight (no boundary and no non-manifold edges); is_edge_manifold (every edge used by
      exactly 2 faces, the same as is_watertight); is_vertex_manifold (each vertex's faces form a
      single fan); is_manifold (edge- and vertex-manifold); is_winding_consistent (every manifold
      edge is traversed in opposite directions by its two faces).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n_f = len(faces)
    if n_f == 0:
        return {"n_vertices": len(vertices), "n_faces": 0, "area": 0.0, "volume": 0.0, "n_components": 0,
                "n_boundary_edges": 0, "n_nonmanifold_edges": 0, "is_watertight": False,
                "is_edge_manifold": False, "is_vertex_manifold": True, "is_manifold": False,
                "is_winding_consistent": True}
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    area = float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
    directed, inverse = _edges(faces, len(vertices))
    counts = np.bincount(inverse)
    n_boundary = int((counts == 1).sum())
    n_nonmanifold = int((counts > 2).sum())
    edge_manifold = n_boundary == 0 and n_nonmanifold == 0
    vertex_manifold = _is_vertex_manifold(n_f, faces, directed, inverse, counts)
    return {
        "n_vertices": int(len(vertices)), "n_faces": int(n_f), "area": area,
        "volume": _signed_volume(vertices, faces), "n_components": _n_components(n_f, inverse),
        "n_boundary_edges": n_boundary, "n_nonmanifold_edges": n_nonmanifold,
        "is_watertight": edge_manifold, "is_edge_manifold": edge_manifold,
        "is_vertex_manifold": vertex_manifold, "is_manifold": edge_manifold and vertex_manifold,
        "is_winding_consistent": _is_winding_consistent(directed, inverse, counts),
    }


def _is_winding_consistent(directed: np.ndarray, inverse: np.ndarray, counts: np.ndarray) -> bool:
    """Each edge shared by exactly two faces appears once as (u, v) and once as (v, u)."""
    forward = directed[:, 0] < directed[:, 1]
    manifold = counts[inverse] == 2
    n_forward = np.bincount(inverse[manifold & forward], minlength=len(counts))
    return bool(np.all(n_forward[counts == 2] == 1))


def chamfer_fscore(points_a: np.ndarray, points_b: np.ndarray, taus: tuple[float, ...] = (0.005, 0.01),
                   workers: int = 1) -> dict:
    """Chamfer-L1 distance and F-scores between two point sets.

    points_a: (n, 3) float, e.g. a reconstruction; points_b: (k, 3) float, the reference; same frame
    and units. Returns {"chamfer_l1": 0.5 * (mean_a d(a, B) + mean_b d(b, A)), "chamfer_a_to_b",
    "chamfer_b_to_a", and per tau "fscore@<tau>", "precision@<tau>" (fraction of a within tau of B),
    "recall@<tau>" (fraction of b within tau of A)}. Distances are Euclidean, in the input units.
    """
    a = np.asarray(points_a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(points_b, dtype=np.float64).reshape(-1, 3)
    if len(a) == 0 or len(b) == 0:
        raise ValueError("chamfer_fscore needs two non-empty point sets")
    d_ab, _ = cKDTree(b).query(a, workers=workers)
    d_ba, _ = cKDTree(a).query(b, workers=workers)
    out = {"chamfer_a_to_b": float(d_ab.mean()), "chamfer_b_to_a": float(d_ba.mean())}
    out["chamfer_l1"] = 0.5 * (out["chamfer_a_to_b"] + out["chamfer_b_to_a"])
    for tau in taus:
        precision = float((d_ab <= tau).mean())
        recall = float((d_ba <= tau).mean())
        f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
        out[f"precision@{tau:g}"], out[f"recall@{tau:g}"], out[f"fscore@{tau:g}"] = precision, recall, f
    return out


def normal_consistency(points_a: np.ndarray, normals_a: np.ndarray, points_b: np.ndarray, normals_b: np.ndarray,
                       workers: int = 1) -> dict:
    """Normal agreement between two oriented point sets at nearest neighbours.

    points_*: (n, 3) float, same frame; normals_*: (n, 3) float unit vectors.
    Returns {"normal_consistency": mean over both directions of |cos| (orientation-blind, in [0, 1]),
    "normal_consistency_signed": the same with signed cos (in [-1, 1]; negative = flipped)}.
    """
    pa, na = np.asarray(points_a, np.float64), np.asarray(normals_a, np.float64)
    pb, nb = np.asarray(points_b, np.float64), np.asarray(normals_b, np.float64)
    _, i_ab = cKDTree(pb).query(pa, workers=workers)
    _, i_ba = cKDTree(pa).query(pb, workers=workers)
    cos_ab = np.einsum("ij,ij->i", na, nb[i_ab])
    cos_ba = np.einsum("ij,ij->i", nb, na[i_ba])
    return {"normal_consistency": float(0.5 * (np.abs(cos_ab).mean() + np.abs(cos_ba).mean())),
            "normal_consistency_signed": float(0.5 * (cos_ab.mean() + cos_ba.mean()))}
