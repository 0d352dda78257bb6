"""Face budget of a repaired mesh: error-bounded quadric edge collapse that keeps it closed, 2-manifold and outward.

The repair's marching-cubes surface has edges of about one voxel (2e-3 at resolution 1024) and
millions of nearly coplanar triangles; every later stage (sampling, the gates, storage) pays per
face. :func:`budget_faces` collapses edges with Fast-Quadric-Mesh-Simplification (:mod:`curation.repair.fqms`,
a numba port that gives pyfqmr's meshes bit for bit at 0.7-0.8x its CPU and under half its memory) in two phases:

1. **Bounded** (``max_error``): an edge is collapsed only while its quadric error, the sum of squared
   distances of the new vertex to the planes of every input face merged into it, is under
   ``max_error ** 2``, so no merged plane is farther than ``max_error`` from its vertex. Measured two-sided
   (100 K samples each way, resolution-1024 repairs of fox, spot, duck, cow, armadillo): at 1e-4 every
   sample of either surface lies within 5-9e-5 of the other, for 2.9-7.6x fewer faces.
2. **Cap** (``max_faces``), only when the bounded mesh still has more faces (noisy scans: bunny_scan keeps
   8.3 M of its 14 M faces at 1e-4): the collapse goes on from the bounded mesh with a threshold that
   grows from ``max_error ** 2`` by (pass + 1) ** 3, until ``max_faces``. Its mesh is no longer within the
   bound (``error_bounded`` false in the metrics).

After each collapse:

a. the fins that collapse can leave are removed: pairs of faces on the same three vertices with
   opposite winding (a zero-volume flap hanging off one edge; removing both restores the edge's
   two-face use and changes neither volume nor area);
b. where collapse pressed two sheets of a thin part together (an edge with four faces, a vertex with two
   fans), :func:`cut_pinches` cuts the mesh apart, and :func:`keep_largest_parts` drops what that cut off
   when it is under 1e-3 of the area;
c. the project's own topology check (closed, consistently wound, vertex-manifold, positive volume) and the
   same number of parts and Euler characteristic (so the same genus) as the input decide. A bounded
   collapse refused here is tried again at half the error (office_chair at 1024: pinched at 1e-4, clean at
   5e-5), a cap collapse at a slower threshold growth.

**Protected features.** The quadric bounds the distance to the merged faces' planes, not to their triangles.
Along a sub-voxel fin (a tip over two nearly parallel sides a few 1e-5 apart, which marching cubes makes where
the field barely crosses the level) the planes hardly constrain a collapse, and it shaves the tip by up to half
a voxel over a few 1e-6 of area: too small for surface samples to find. So the bounded collapse does not move
a vertex with a face normal over 60 deg off its own (``PROTECT_COS``; 0.01-1.6 % of a repair's vertices: tips,
fins, sharp corners): :func:`_collapse` cuts one face of each out, runs the collapse on the rest with the cut's
border held, and puts the faces back. If the attempts with the cut are refused, a last one runs without it.
Measured from every input vertex to the kept mesh (Open3D; ``bench/bench_funnel.py --vertex-check``) on 30
resolution-1024 repairs: the 20 the rule and its threshold were chosen on (13 of the shared corpus, 7 SH3D
files) and 10 held-out SH3D files. Without protection 13 of the 30 had vertices over 1e-4 (10 of 20, 3 of 10;
2-37 vertices each, up to 9.6e-4); with it 1 (held out: one vertex at 1.2e-4), for 1.008x the faces (median;
0.86-1.07x, under 1 where the protected collapse spared a refused attempt) and 1.03x the CPU (median, noisy).

Last, ``n_check`` samples of the input surface are measured to the kept mesh (exact point-to-triangle
distances); over ``max_deviation`` (a guard against a cap collapse that cut off a feature) the cap's mesh is
given up for the bounded one. Then every input vertex whose faces bend away from its normal
(:func:`feature_vertices`, cosine under ``FEATURE_COS``: 0.5-6 % of the vertices) is measured to the kept mesh
(``feature_deviation_max``): it finds what protection left (a shaved tip), not a dent in a flat face.
What is kept comes back with the reason it is not the aim (``fallback``):
"" (bounded, or capped as asked), ``cap_<why>`` (the bounded mesh, over the cap), or ``<why>`` (nothing
could be used: the input unchanged); why is topology, parts, genus or deviation.

Choice, measured on the resolution-1024 repairs (CPU-s on the shared 2-core machine; noisy, 10-40%):
FQMS (pyfqmr) at a constant threshold (20 passes) against fast-simplification, whose threshold schedule can only be
held under the bound for all of its 100 passes: the same faces within 1-3% for 1.3-1.7x less CPU (spot
10.6 / 13.7 s, duck 12.2 / 19.0 s, cow 4.4 / 7.4 s). meshoptimizer 0.2.30a0 at an absolute error of 1e-4:
15-23 s for 2.5x fewer faces and 36-38 non-manifold edges; VTK's vtkDecimatePro (topology preserved,
absolute error 1e-4): 12.5 s on fox, non-manifold, 1e-2 off; pymeshlab's topology-preserving quadric
collapse: over 210 s on spot (stopped). ``bench/bench_funnel.py --candidates`` reruns the two phases.

Frame: the normalized frame in and out; vertices (n, 3) float64, faces (m, 3) int64.
"""

import time

import numba
import numpy as np

from curation.geometry.distance import mesh_scene, surface_distance
from curation.repair import fqms
from curation.repair.check import check_topology

BOUNDED_PASSES = 20          # FQMS passes at the constant threshold (spot: 559 K faces after 20, 554 K after 100)
BOUND_RETRY = (1.0, 0.5)     # fractions of max_error tried in turn while the bounded result is refused
CAP_GROWTH = (3.0, 2.0)      # the cap's threshold max_error^2 (pass + 1)^g, slower in turn while refused
CAP_FLOOR = 1e-5             # the cap's starting error when max_error is 0 (no bounded phase)
FEATURE_COS = 0.8            # a vertex is a feature vertex when one of its faces' normals is over 37 deg off its own
PROTECT_COS = 0.5            # the bounded collapse leaves the faces of vertices with a face over 60 deg off alone


def _collapse(vertices, faces, target: int, alpha: float, growth: float, passes: int, protect=None,
              simplify=fqms.simplify):
    """FQMS (``simplify``: :func:`curation.repair.fqms.simplify`, or its pyfqmr reference): collapse while the quadric
    error is under alpha (pass + 1) ** growth, to ``target`` faces at most (0: as far as the threshold allows).
    protect: (k,) vertex indices that must not move: one face of each is cut out, FQMS runs on the rest with its
    border held (``preserve_border``: no edge with a border vertex collapses,
    so the cut's vertices stay where they are) and the cut-out faces go back in on the same vertices. (Cutting a
    protected vertex's whole fan holds its neighbours too: FlightHelmet's 20 K protected vertices then cost 23 %
    more faces, against 1.5 % with one face each.) Returns (vertices (n, 3) float64, faces (m, 3) int)."""
    faces = np.asarray(faces)
    ring = np.zeros(len(faces), bool)
    if protect is not None and len(protect):
        marked = np.zeros(len(vertices), bool)
        marked[protect] = True
        at = np.flatnonzero(marked[faces.reshape(-1)])            # corners on protected vertices
        _, first = np.unique(faces.reshape(-1)[at], return_index=True)
        ring[at[first] // 3] = True                               # each protected vertex's first face
    v, f = simplify(vertices, faces[~ring], target_count=int(target), aggressiveness=float(growth), alpha=float(alpha),
                    K=1, max_iterations=int(passes), preserve_border=bool(ring.any()))
    if not ring.any():
        return v, f
    rim = np.zeros(len(vertices), bool)
    rim[faces[~ring].reshape(-1)] = True
    return _put_back(vertices, faces[ring], v, f, rim)


def _put_back(vertices, cut, v, f, rim):
    """The cut-out faces (indices into vertices) back into the collapsed mesh (v, f). rim: (n,) bool, the vertices
    that the collapsed part also used: never moved (preserve_border), each is found in v by its exact coordinates;
    where coordinates repeat (the repair's pinch cuts duplicate vertices), by FQMS's order (its output keeps the
    surviving vertices in input order). The other vertices of the cut are added. A rim vertex left unresolved is
    added too, which leaves the cut open: the topology check then refuses the attempt."""
    used = np.unique(cut)
    on_rim = rim[used]
    key = np.dtype((np.void, 24))
    kv = np.ascontiguousarray(v).view(key).ravel()
    ku = np.ascontiguousarray(np.asarray(vertices, np.float64)[used]).view(key).ravel()
    order = np.argsort(kv, kind="stable")
    sk = kv[order]
    lo, hi = np.searchsorted(sk, ku, "left"), np.searchsorted(sk, ku, "right")
    at = np.full(len(used), -1, np.int64)
    single = on_rim & (hi - lo == 1)
    at[single] = order[lo[single]]
    for k in np.flatnonzero(on_rim & (hi - lo > 1)):           # repeated coordinates: the order decides
        before = at[:k][at[:k] >= 0]
        after = at[k + 1:][at[k + 1:] >= 0]
        low, high = (before.max() if len(before) else -1), (after.min() if len(after) else len(v))
        cand = [c for c in order[lo[k]:hi[k]] if low < c < high]
        if len(cand) == 1:
            at[k] = cand[0]
    new = at < 0
    at[new] = len(v) + np.arange(int(new.sum()))
    remap = np.full(len(vertices), -1, np.int64)
    remap[used] = at
    return np.concatenate([v, np.asarray(vertices, np.float64)[used[new]]]), np.concatenate([f, remap[cut]])


def _attempt(vertices, faces, target, alpha, growth, passes, ref, metrics, protect=None):
    """One collapse, its fins and pinches, its topology check against ``ref`` = (topology, n_vertices, n_faces) of
    the input. Returns (vertices, faces, topology, why): why "" when the result stands in for the input."""
    t0 = time.process_time()
    bv, bf = _collapse(vertices, faces, target, alpha, growth, passes, protect)
    bf, fins = remove_fins(bf.astype(np.int64))
    bv, bf = drop_unused(bv, bf)
    t1 = time.process_time()
    topo_in, nv, nf = ref
    topo = check_topology(bv, bf)
    why = _topology_change(topo_in, topo, nv, nf, len(bv), len(bf))
    metrics["fins_removed"] += fins
    metrics["attempts"] += 1
    if why == "topology":
        for turn in (1, -1):                                  # a few pinched edges / vertices: cut them apart
            cut = cut_pinches(bv, bf, turn)
            if cut is None:
                break
            cv, cf, n_cut = cut
            cv, cf = keep_largest_parts(cv, cf, topo_in["n_components"])   # what a pinched neck cut off
            ctopo = check_topology(cv, cf)
            if not _topology_change(topo_in, ctopo, nv, nf, len(cv), len(cf)):
                bv, bf, topo, why = cv, cf, ctopo, ""
                metrics["pinches_cut"] += n_cut
                break
    metrics["seconds_simplify"] += t1 - t0
    metrics["seconds_check"] += time.process_time() - t1
    return bv, bf, topo, why


def budget_faces(vertices: np.ndarray, faces: np.ndarray, max_faces: int, max_error: float, max_deviation: float,
                 n_check: int = 30000, seed: int = 0, topology: dict | None = None,
                 protect_cos: float = PROTECT_COS) -> tuple[np.ndarray, np.ndarray, dict]:
    """Fewer faces within ``max_error`` of the input, at most about ``max_faces`` (past the bound if need be),
    closed and 2-manifold with the input's parts and genus.

    vertices: (n, 3) float64, normalized frame; faces: (m, 3) int, a closed, 2-manifold, outward mesh.
    max_faces: the cap (0 = none); max_error: the bounded phase's error (normalized units; 0 = no bounded
    phase); max_deviation: largest allowed distance (normalized units) from ``n_check`` samples of the input
    surface to the kept mesh. topology: ``check_topology`` of the input when the caller has it. protect_cos: the
    bounded collapse holds every vertex with a face normal whose cosine to its own is under this (-2: none).
    Returns (vertices (k, 3) float64, faces (l, 3) int64, metrics): budgeted (bool: fewer faces kept),
    error_bounded (bool: the kept mesh is the bounded phase's), faces_before, faces_bounded, faces_after,
    fins_removed, pinches_cut, attempts (collapses run), deviation_max / deviation_p99 (of the input's
    samples to the kept mesh), feature_vertices / feature_deviation_max (how many input vertices
    :func:`feature_vertices` picked, their largest distance to the kept mesh), seconds_simplify, seconds_check (CPU), fallback ("", cap_<why> or <why>, see
    the module docstring), topology (of the kept mesh).
    """
    faces = np.asarray(faces, np.int64)
    n = int(len(faces))
    metrics = {"budgeted": False, "error_bounded": False, "faces_before": n, "faces_bounded": n, "faces_after": n,
               "fallback": ""}
    if max_error <= 0 and (max_faces <= 0 or n <= max_faces):
        return vertices, faces, metrics
    topo_in = topology if topology is not None else check_topology(vertices, faces)
    ref = (topo_in, len(vertices), n)
    metrics.update(seconds_simplify=0.0, seconds_check=0.0, fins_removed=0, pinches_cut=0, attempts=0)
    bounded = None                                            # (vertices, faces, topology) of the bounded phase
    why = ""
    t1 = time.process_time()
    normal_cos = _min_normal_cos(np.asarray(vertices, np.float64), faces)
    protect = np.flatnonzero(normal_cos < protect_cos)
    metrics["protected_vertices"] = int(len(protect))
    metrics["seconds_check"] += time.process_time() - t1
    if max_error > 0:
        tries = [(frac, protect) for frac in BOUND_RETRY] + ([(BOUND_RETRY[-1], None)] if len(protect) else [])
        for frac, keep in tries:                              # last, if the protected cut was refused: without it
            bv, bf, topo, why = _attempt(vertices, faces, 0, (frac * max_error) ** 2, 0.0,
                                         BOUNDED_PASSES, ref, metrics, keep)
            if not why:
                bounded = (bv, bf, topo)
                metrics["protected"] = keep is not None and len(keep) > 0
                break
    base = bounded if bounded is not None else (vertices, faces, topo_in)
    metrics["faces_bounded"] = int(len(base[1]))
    capped = None
    if max_faces > 0 and len(base[1]) > max_faces:
        for growth in CAP_GROWTH:
            cv, cf, ctopo, why = _attempt(base[0], base[1], max_faces, max(max_error, CAP_FLOOR) ** 2, growth, 100,
                                          ref, metrics)
            if not why:
                capped = (cv, cf, ctopo)
                break
    t1 = time.process_time()
    kept = None
    for cand, label in ((capped, "cap"), (bounded, "bound")):
        if cand is None:
            continue
        scene = mesh_scene(cand[0], cand[1])
        dev = surface_deviation(vertices, faces, cand[0], cand[1], n_check, seed, scene)
        metrics.update(deviation_max=float(dev.max()), deviation_p99=float(np.quantile(dev, 0.99)))
        if dev.max() <= max_deviation:
            kept = (cand, label, scene)
            break
        why = why or "deviation"
    if kept is not None:
        feat = np.flatnonzero(normal_cos < FEATURE_COS)
        fdev = surface_distance(vertices[feat], scene=kept[2]).astype(np.float64) if len(feat) else np.zeros(0)
        metrics.update(feature_vertices=int(len(feat)), feature_deviation_max=float(fdev.max()) if len(fdev) else 0.0)
    metrics["seconds_check"] += time.process_time() - t1
    if kept is None:
        metrics["fallback"] = why or "topology"
        return vertices, faces, metrics
    (bv, bf, topo), label, _ = kept
    over_cap = max_faces > 0 and len(bf) > max_faces
    metrics.update(budgeted=True, error_bounded=label == "bound", faces_after=int(len(bf)), topology=topo,
                   fallback=f"cap_{why or 'topology'}" if over_cap else "")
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
                      seed: int = 0, scene=None) -> np.ndarray:
    """(n,) float64 exact distances of n area-uniform samples of mesh a (the fine one) to mesh b's triangles.

    One-sided on purpose: b is small (an Open3D BVH over it costs little), while a search over a's
    millions of triangles would cost as much as the budget itself.
    """
    from curation.sampling.sample import sample_surface

    pa, _, _ = sample_surface(va, fa, n, np.random.default_rng(seed))
    return surface_distance(pa, vb, fb, scene=scene).astype(np.float64)


def feature_vertices(vertices: np.ndarray, faces: np.ndarray, cos_max: float = FEATURE_COS) -> np.ndarray:
    """(k,) int64 indices of the vertices where a face's unit normal is more than acos(cos_max) off the vertex's
    normal (the normalized sum of its faces' unit normals): creases, corners, tips, fins; flat and gently curved
    surface is left out (a voxel-sized ring on a radius-r sphere bends by about 2e-3 / r rad)."""
    return np.flatnonzero(_min_normal_cos(np.asarray(vertices, np.float64), np.asarray(faces, np.int64)) < cos_max)


@numba.njit(cache=True, nogil=True)
def _min_normal_cos(v, f):      # numba: 0.17-0.22 s on 2.0 M faces; numpy's np.add.at normal sums alone take 1.3 s
    n, m = v.shape[0], f.shape[0]
    fn = np.zeros((m, 3))
    vn = np.zeros((n, 3))
    for t in range(m):
        a, b, c = f[t, 0], f[t, 1], f[t, 2]
        ux, uy, uz = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
        wx, wy, wz = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
        nx, ny, nz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
        ln = np.sqrt(nx * nx + ny * ny + nz * nz)
        if ln > 0.0:
            fn[t, 0], fn[t, 1], fn[t, 2] = nx / ln, ny / ln, nz / ln
        for k in range(3):
            vn[f[t, k], 0] += fn[t, 0]
            vn[f[t, k], 1] += fn[t, 1]
            vn[f[t, k], 2] += fn[t, 2]
    for i in range(n):
        ln = np.sqrt(vn[i, 0] ** 2 + vn[i, 1] ** 2 + vn[i, 2] ** 2)
        if ln > 0.0:
            vn[i, 0], vn[i, 1], vn[i, 2] = vn[i, 0] / ln, vn[i, 1] / ln, vn[i, 2] / ln
    out = np.ones(n)
    for t in range(m):
        for k in range(3):
            i = f[t, k]
            d = fn[t, 0] * vn[i, 0] + fn[t, 1] * vn[i, 1] + fn[t, 2] * vn[i, 2]
            if d < out[i]:
                out[i] = d
    return out

