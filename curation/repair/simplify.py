"""Face budget of a repaired mesh: quadric edge collapse that keeps it closed, 2-manifold and outward.

The repair's marching-cubes surface has edges of about one voxel (2e-3 at resolution 1024) and
millions of nearly coplanar triangles; every later stage (sampling, the gates, storage) pays per
face. :func:`budget_faces` reduces it to ``max_faces`` with Fast-Quadric-Mesh-Simplification
(``fast-simplification``), then

1. removes the fins that collapse can leave: pairs of faces on the same three vertices with
   opposite winding (a zero-volume flap hanging off one edge; removing both restores the edge's
   two-face use and changes neither volume nor area),
2. checks the result with the project's own topology check (closed, consistently wound,
   vertex-manifold, positive volume) and that collapse changed no topology: the same number of
   parts and the same Euler characteristic (so the same genus) as the input,
3. measures the distance from ``n_check`` samples of the input surface to the budgeted surface
   (exact point-to-triangle distances) and keeps the budgeted mesh only when the largest is at
   most ``max_deviation`` (a guard against collapses that cut off a feature, not an error bound
   between samples).

Step 2 failing because collapse pressed two sheets of a thin part together (an edge with four faces, a
vertex with two fans), :func:`cut_pinches` cuts the mesh apart there, :func:`keep_largest_parts` drops
what that cut off when it is under 1e-3 of the area, and step 2 is repeated; on spot.obj and mug.obj at
1024 this saves the second collapse (~10 CPU-s each). Step 2 still failing, the collapse is tried once
more at a lower aggression (``SIMPLIFY_AGGRESSION``).
A mesh that fails 2 or 3 comes back un-budgeted, with the reason in the metrics (``fallback``).

Choice, measured on the resolution-1024 repairs of spot.obj (5.68 M faces) and duck.glb (7.59 M), CPU-s
on the shared 2-core machine: fast-simplification to 0.28-0.40 M faces in 12-18 s, 7-45 fins, none
left after step 1; meshoptimizer 0.2.30a0 at an absolute error of 1e-4: 15-23 s for only 2.5x fewer
faces, 36-38 non-manifold edges; pymeshlab's topology-preserving quadric collapse: over 210 s on spot
(stopped). None keeps the error near 1e-4 at a useful budget: at 14x fewer faces fast-simplification
leaves the un-budgeted surface's samples at p99 6e-4 and at most 3-4e-3 (spot) from the budgeted one,
hence the guard in voxels. ``bench/bench_funnel.py --candidates`` reruns the fast-simplification part.

Frame: the normalized frame in and out; vertices (n, 3) float64, faces (m, 3) int64.
"""

import time

import numpy as np

from curation.repair.check import check_topology

# fast-simplification's threshold growth per pass (7 its default; higher is faster and coarser), tried in turn
# while the result is not closed and manifold (fox.glb at 1024: 2 non-manifold edges left at 7, none at 5)
SIMPLIFY_AGGRESSION = (7.0, 5.0)


def _attempt(vertices, faces, max_faces, agg, topo_in, metrics):
    """One simplification and its topology check; sets metrics fallback ("" or why it is refused)."""
    import fast_simplification

    t0 = time.process_time()
    bv, bf = fast_simplification.simplify(np.asarray(vertices, np.float64), faces.astype(np.int32),
                                          target_count=int(max_faces), agg=agg)
    bf, fins = remove_fins(bf.astype(np.int64))
    bv, bf = drop_unused(np.asarray(bv, np.float64), bf)
    t1 = time.process_time()
    topo = check_topology(bv, bf)
    metrics["fallback"] = _topology_change(topo_in, topo, len(vertices), len(faces), len(bv), len(bf))
    metrics["fins_removed"] = fins
    if metrics["fallback"] == "topology":
        for turn in (1, -1):                                  # a few pinched edges / vertices: cut them apart
            cut = cut_pinches(bv, bf, turn)
            if cut is None:
                break
            cv, cf, n_cut = cut
            cv, cf = keep_largest_parts(cv, cf, topo_in["n_components"])   # what a pinched neck cut off
            ctopo = check_topology(cv, cf)
            if not _topology_change(topo_in, ctopo, len(vertices), len(faces), len(cv), len(cf)):
                bv, bf, topo, metrics["fallback"], metrics["pinches_cut"] = cv, cf, ctopo, "", n_cut
                break
    metrics["seconds_simplify"] += t1 - t0
    metrics["seconds_check"] += time.process_time() - t1
    return bv, bf, topo


def budget_faces(vertices: np.ndarray, faces: np.ndarray, max_faces: int, max_deviation: float,
                 n_check: int = 30000, seed: int = 0, topology: dict | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """At most about ``max_faces`` faces, closed and 2-manifold, within ``max_deviation`` of the input.

    vertices: (n, 3) float64, normalized frame; faces: (m, 3) int, a closed, 2-manifold, outward mesh.
    max_deviation: largest allowed distance (normalized units) from a sample of the input surface to the
    budgeted surface (``n_check`` samples).
    topology: ``check_topology`` of the input when the caller has it.
    Returns (vertices (k, 3) float64, faces (l, 3) int64, metrics): budgeted (bool), faces_before,
    faces_after, fins_removed, attempts (aggressions tried), deviation_max / deviation_p99 (of the input's
    samples), seconds_simplify, seconds_check (CPU), fallback ("" or why the input came back: topology, parts, genus, deviation).
    """
    faces = np.asarray(faces, np.int64)
    metrics = {"budgeted": False, "faces_before": int(len(faces)), "faces_after": int(len(faces)), "fallback": ""}
    if max_faces <= 0 or len(faces) <= max_faces:
        return vertices, faces, metrics
    topo_in = topology if topology is not None else check_topology(vertices, faces)
    metrics.update(seconds_simplify=0.0, seconds_check=0.0)
    for attempt, agg in enumerate(SIMPLIFY_AGGRESSION, 1):   # the next aggression when the topology changed
        metrics["attempts"] = attempt
        bv, bf, topo = _attempt(vertices, faces, max_faces, agg, topo_in, metrics)
        if not metrics["fallback"]:
            break
    if not metrics["fallback"]:
        t1 = time.process_time()
        dev = surface_deviation(vertices, faces, bv, bf, n_check, seed)
        metrics.update(deviation_max=float(dev.max()), deviation_p99=float(np.quantile(dev, 0.99)))
        if not dev.max() <= max_deviation:
            metrics["fallback"] = "deviation"
        metrics["seconds_check"] += time.process_time() - t1
    if metrics["fallback"]:
        return vertices, faces, metrics
    metrics.update(budgeted=True, faces_after=int(len(bf)), topology=topo)
    return bv, bf, metrics


def _topology_change(a: dict, b: dict, nv_a: int, nf_a: int, nv_b: int, nf_b: int) -> str:
    """Why mesh b is not an acceptable stand-in for the closed mesh a ("" when it is)."""
    if not (b["is_watertight"] and b["is_manifold"] and b["volume"] > 0):
        return "topology"
    if b["n_components"] != a["n_components"]:
        return "parts"
    if nv_a - nf_a // 2 != nv_b - nf_b // 2:                  # Euler characteristic V - E + F, E = 3F / 2 when closed
        return "genus"
    return ""


def cut_pinches(vertices: np.ndarray, faces: np.ndarray, turn: int = 1, max_edges: int = 256):
    """Cut a closed, consistently wound mesh apart where it is pinched; None when it cannot be done here.

    Collapse can press two sheets of a thin part together: an edge then has 4 (6, ...) faces, or a vertex
    two fans. Around each such edge (a, b), a < b, the faces are ordered by angle about a -> b and each
    face traversing it a -> b is paired with the next face counter-clockwise (``turn`` 1: the wedges on
    one side of the surface stay whole) or clockwise (-1: those on the other side); every other edge pairs
    its two half-edges. Corners joined through paired edges form
    the fans, and each fan gets its own copy of its vertex. A mesh without pinches comes back with the
    same faces. Returns (vertices (n', 3), faces (m, 3) int64, number of pinched edges and vertices cut),
    None when more than ``max_edges`` edges are pinched or some edge's faces do not alternate in direction.
    The caller checks the result's topology (the cut may change the genus or the parts; then it is refused).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, np.int64)
    nv, m = len(vertices), len(f)
    start, end = f.reshape(-1), np.roll(f, -1, axis=1).reshape(-1)      # half-edge h = 3 face + corner
    key = np.minimum(start, end) * nv + np.maximum(start, end)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    cut = np.flatnonzero(np.diff(ks)) + 1
    first, count = np.concatenate([[0], cut]), np.diff(np.concatenate([[0], cut, [len(ks)]]))
    if np.any(count % 2) or np.sum(count > 2) > max_edges:
        return None
    twin = np.empty(3 * m, np.int64)
    two = first[count == 2]
    a, b = order[two], order[two + 1]
    if np.any(start[a] == start[b]):
        return None                                                      # same direction: mis-wound
    twin[a], twin[b] = b, a
    n_edges = 0
    pinched = count > 2
    for g, n in zip(first[pinched], count[pinched]):
        hs = order[g:g + n]
        p, q = vertices[start[hs[0]]], vertices[end[hs[0]]]
        axis = (q - p) / (np.linalg.norm(q - p) or 1.0)
        third = vertices[f[hs // 3, (hs % 3 + 2) % 3]] - p
        u = third[0] - axis * (third[0] @ axis)
        u /= np.linalg.norm(u) or 1.0
        w = np.cross(axis, u)
        rel = third - np.outer(third @ axis, axis)
        ang = np.arctan2(rel @ w, rel @ u)
        hs = hs[np.argsort(ang)]
        fwd = start[hs] < end[hs]
        hs = np.roll(hs, -int(np.argmax(fwd)) - (0 if turn == 1 else 1))
        fwd = start[hs] < end[hs]
        if np.any(fwd[0::2] == fwd[1::2]):
            return None
        twin[hs[0::2]], twin[hs[1::2]] = hs[1::2], hs[0::2]
        n_edges += 1
    h = np.arange(3 * m)
    nxt = (h // 3) * 3 + (h % 3 + 1) % 3                                 # the corner at the half-edge's end
    rows = np.concatenate([h, nxt])                                      # corner at start(h) ~ corner at end(twin)
    cols = np.concatenate([(twin // 3) * 3 + (twin % 3 + 1) % 3, twin])
    _, label = connected_components(coo_matrix((np.ones(len(rows), np.int8), (rows, cols)),
                                               shape=(3 * m, 3 * m)), directed=False)
    owner = np.empty(label.max() + 1, np.int64)
    owner[label] = start
    n_split = len(owner) - len(np.unique(start))
    return np.asarray(vertices)[owner], label.reshape(-1, 3).astype(np.int64), n_edges + n_split


def keep_largest_parts(vertices: np.ndarray, faces: np.ndarray, n_parts: int, max_dropped: float = 1e-3):
    """The n_parts largest parts (by area; parts = vertex-connected faces) when the others hold at most
    ``max_dropped`` of the area; otherwise the mesh unchanged. Unused vertices are dropped."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from curation.repair.check import face_areas

    nv = len(vertices)
    _, label = connected_components(coo_matrix((np.ones(2 * len(faces), np.int8),
                                                (faces[:, [0, 0]].reshape(-1), faces[:, [1, 2]].reshape(-1))),
                                               shape=(nv, nv)), directed=False)
    part = label[faces[:, 0]]
    if len(np.unique(part)) <= n_parts:
        return vertices, faces
    area = np.bincount(part, weights=face_areas(vertices, faces), minlength=label.max() + 1)
    keep = np.argsort(area)[::-1][:n_parts]
    if area.sum() - area[keep].sum() > max_dropped * area.sum():
        return vertices, faces
    return drop_unused(vertices, faces[np.isin(part, keep)])


def remove_fins(faces: np.ndarray) -> tuple[np.ndarray, int]:
    """Drop every pair of faces on the same three vertices with opposite winding.

    faces: (m, 3) int64. Returns (faces (k, 3) int64, pairs removed). Faces repeated with the same
    winding, or more than twice, are kept (the topology check then rejects the mesh).
    """
    key = np.sort(faces, axis=1)
    nv = int(faces.max()) + 1 if len(faces) else 1
    if nv ** 3 < 2 ** 62:                                     # one int64 per vertex triple: a 1-D unique, ~10x faster
        key = (key[:, 0] * nv + key[:, 1]) * nv + key[:, 2]
        _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    else:
        _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    twice = counts[inverse.reshape(-1)] == 2
    if not twice.any():
        return faces, 0
    idx = np.flatnonzero(twice)
    order = idx[np.argsort(inverse.reshape(-1)[idx], kind="stable")]
    a, b = faces[order[0::2]], faces[order[1::2]]
    opposite = _parity(a) != _parity(b)                       # same vertex set: same or opposite cyclic order
    drop = np.zeros(len(faces), bool)
    drop[order[0::2][opposite]] = drop[order[1::2][opposite]] = True
    return faces[~drop], int(opposite.sum())


def _parity(f: np.ndarray) -> np.ndarray:
    """(k,) bool: whether the rows' cyclic order is the sorted order's (an even permutation of it)."""
    return ((f[:, 0] < f[:, 1]).astype(int) + (f[:, 1] < f[:, 2]) + (f[:, 2] < f[:, 0])) == 2


def drop_unused(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices that some face uses, in their order, and the faces renumbered to them (same integer dtype)."""
    used = np.zeros(len(vertices), bool)
    used[faces.reshape(-1)] = True
    if used.all():
        return vertices, faces
    remap = (np.cumsum(used) - 1).astype(faces.dtype)
    return vertices[used], remap[faces]


def surface_deviation(va: np.ndarray, fa: np.ndarray, vb: np.ndarray, fb: np.ndarray, n: int,
                      seed: int = 0) -> np.ndarray:
    """(n,) float64 exact distances of n area-uniform samples of mesh a (the fine one) to mesh b's triangles.

    One-sided on purpose: b is small (an Open3D BVH over it costs little), while a search over a's
    millions of triangles would cost as much as the budget itself.
    """
    from curation.geometry.distance import surface_distance
    from curation.sampling.sample import sample_surface

    pa, _, _ = sample_surface(va, fa, n, np.random.default_rng(seed))
    return surface_distance(pa, vb, fb).astype(np.float64)
