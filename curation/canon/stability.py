"""Gravity rest poses of an object from a quasi-static rolling test on its convex hull.

An object dropped in a random orientation onto a floor and left to roll quasi-statically ends on a
*stable* hull facet: one whose plane contains the centre of mass's vertical projection. Let
``h(u) = max_v (v - c) . u`` be the height of the centre of mass ``c`` above a floor touched along the
down direction ``u`` (the support function of the hull about ``c``). Quasi-static rolling is a descent
of ``h`` on the sphere of down directions; the stable facets are its local minima, and the probability
of resting on one is the solid angle of its basin of attraction (Fu et al. 2008, "Upright orientation
of man-made objects", use the same static-stability cue). Here the sphere is a fixed Fibonacci grid,
the descent follows the lowest of each grid point's neighbours, and each minimum is snapped to the
hull facet normal nearest to it.

Frame: whatever frame the points are in; directions are unit vectors in that frame, ``down`` points
from the object to the floor (the object's up is ``-down``).
"""

import functools

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, cKDTree

from curation import constants as K


@functools.lru_cache(maxsize=4)
def sphere_grid(n: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Fibonacci directions (n, 3) float64 unit and the indices (n, k + 1) of each one's k nearest (self first)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + 5 ** 0.5) * i
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    _, nb = cKDTree(d).query(d, k=k + 1)
    return d, nb


def rest_poses(points: np.ndarray, com: np.ndarray,
               normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stable rest poses of the hull of points (n, 3) with centre of mass com (3,).

    Returns (down (p, 3) unit directions, probability (p,) summing to 1, com height (p,) in the points'
    units), most probable first. A sheet (``sheet_normal``: a planar point set, zero thickness) rests on a face:
    with normals (n, 3) (the points' face normals) that wind consistently, on its back (its visible side up: one
    pose), else on either face (probability 1/2 each), height 0. Fewer than 4 points or a line: empty arrays.
    """
    flat = sheet_normal(points, normals)
    if flat is not None:
        n, wound = flat
        return (-n[None], np.ones(1), np.zeros(1)) if wound else (np.stack([n, -n]), np.full(2, 0.5), np.zeros(2))
    try:
        hull = ConvexHull(points)
    except Exception:  # degenerate point set (a line, too few points)
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0)
    verts = points[hull.vertices] - com
    dirs, nb = sphere_grid(K.CANON_REST_DIRS, K.CANON_REST_NEIGHBOURS)
    h = (dirs @ verts.T).max(axis=1)
    nxt = nb[np.arange(len(dirs)), np.argmin(h[nb], axis=1)]
    for _ in range(64):
        step = nxt[nxt]
        if np.array_equal(step, nxt):
            break
        nxt = step
    roots, count = np.unique(nxt, return_counts=True)
    down = _snap_to_facets(dirs[roots], hull.equations[:, :3], verts)
    down, prob = _merge(down, count / count.sum())
    height = (down @ verts.T).max(axis=1) if len(down) else np.zeros(0)
    order = np.argsort(-prob)
    return down[order], prob[order], height[order]


def sheet_normal(points: np.ndarray, normals: np.ndarray | None = None) -> tuple[np.ndarray, bool] | None:
    """(unit normal (3,), wound) of a sheet, else None.

    A sheet: points (n, 3) spanning a plane (second singular value above CANON_FLAT_SPAN of the first) with no
    thickness (third below CANON_SHEET_THICKNESS of the first). With face normals (n, 3) whose mean lies within
    CANON_SHEET_WOUND (cosine) of the plane normal, the winding is consistent: ``wound`` and the normal points
    to the side the faces face (the visible side; a ground plane, a floor, a rug or a decal lies with it up).
    """
    if len(points) < 3:
        return None
    q = points - points.mean(0)
    _, s, vt = np.linalg.svd(q, full_matrices=False)
    if s[0] <= K.CANON_EPS or s[1] <= K.CANON_FLAT_SPAN * s[0] or s[-1] > K.CANON_SHEET_THICKNESS * s[0]:
        return None
    n = vt[2] / np.linalg.norm(vt[2])
    if normals is None or len(normals) != len(points):
        return n, False
    c = float(normals.mean(0) @ n)
    return (n if c >= 0 else -n), abs(c) >= K.CANON_SHEET_WOUND


def _snap_to_facets(d: np.ndarray, normals: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Each grid minimum d (r, 3) moved to the lowest-h hull facet normal within CANON_REST_SNAP_DEG of it."""
    hn = (normals @ verts.T).max(axis=1)
    close = d @ normals.T > np.cos(np.radians(K.CANON_REST_SNAP_DEG))          # (r, facets)
    out = d.copy()
    for i in range(len(d)):
        if close[i].any():
            j = np.flatnonzero(close[i])
            out[i] = normals[j[np.argmin(hn[j])]]
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _merge(down: np.ndarray, prob: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses whose down directions agree within CANON_SNAP_PLANE_DEG are one (probabilities summed)."""
    keep_d, keep_p = [], []
    for i in np.argsort(-prob):
        for j, e in enumerate(keep_d):
            if down[i] @ e > np.cos(np.radians(K.CANON_SNAP_PLANE_DEG)):
                keep_p[j] += prob[i]
                break
        else:
            keep_d.append(down[i])
            keep_p.append(float(prob[i]))
    return np.asarray(keep_d).reshape(-1, 3), np.asarray(keep_p)


def bilateral_side(points: np.ndarray, up: np.ndarray, steps: int = 60) -> tuple[np.ndarray, float]:
    """The left-right axis (3,) unit, orthogonal to up (3,) unit, whose mirror plane (through the centroid)
    best maps points (n, 3) onto themselves, and its mean nearest-neighbour residual (points' units).

    A yaw scan in ``steps`` steps over [0, 180) degrees; the front of a bilaterally symmetric object is
    perpendicular to the returned axis (its sign is not decided here).
    """
    a, b = _plane_axes(up)
    q = points - points.mean(0)
    tree = cKDTree(q)
    best, best_r = a, np.inf
    for t in np.linspace(0.0, np.pi, steps, endpoint=False):
        n = np.cos(t) * a + np.sin(t) * b
        r = tree.query(q - 2.0 * np.outer(q @ n, n), k=1)[0].mean()
        if r < best_r:
            best, best_r = n, float(r)
    return best, best_r


def _plane_axes(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit axes a, b (3,) spanning the plane normal to up (3,) unit, b = up x a."""
    a = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    return a, np.cross(up, a)


def stable_prior(ups: np.ndarray, down: np.ndarray, floor: float = K.CANON_REST_FLOOR) -> np.ndarray:
    """log-prior (...,) of candidate ups (..., 3) unit: 0 where some rest pose's up (``-down``, (p, 3)) is within
    CANON_REST_MATCH_DEG, log ``floor`` (default CANON_REST_FLOOR) elsewhere (an object should be able to stand in its upright
    pose; the floor keeps objects on a stand, hanging ones and scenes possible). No rest poses: all 0."""
    if len(down) == 0:
        return np.zeros(ups.shape[:-1])
    match = (ups @ (-down).T > np.cos(np.radians(K.CANON_REST_MATCH_DEG))).any(axis=-1)
    return np.where(match, 0.0, np.log(floor))


REST_CUES = ("stable", "log_basin", "rel_height")    # columns of rest_cues


def rest_cues(ups: np.ndarray, down: np.ndarray, prob: np.ndarray, height: np.ndarray) -> np.ndarray:
    """Physical cues (..., 3) of candidate ups (..., 3) unit from the rest poses (``rest_poses``' outputs).

    Columns (``REST_CUES``): 1 where some rest pose's up (``-down``) is within CANON_REST_MATCH_DEG, else 0;
    for a matched up, the log of its rest pose's basin probability (floored at CANON_REST_MIN_PROB), else 0;
    for a matched up, its centre-of-mass height over the highest rest pose's (low = hard to tip), else 0.
    The learned method weighs them (weights trained with the model, in its JSON); no rest poses: all 0.
    """
    out = np.zeros(ups.shape[:-1] + (len(REST_CUES),))
    if len(down) == 0:
        return out
    cos = ups @ (-down).T                                                     # (..., p)
    match = cos > np.cos(np.radians(K.CANON_REST_MATCH_DEG))
    best = np.argmax(np.where(match, prob, -1.0), axis=-1)                    # most probable matching pose
    any_match = match.any(axis=-1)
    out[..., 0] = any_match
    out[..., 1] = np.where(any_match, np.log(np.maximum(prob[best], K.CANON_REST_MIN_PROB)), 0.0)
    out[..., 2] = np.where(any_match, height[best] / max(float(height.max()), K.CANON_EPS), 0.0)
    return out


def open_holes(vertices: np.ndarray, faces: np.ndarray) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """The acquisition holes of a scanned surface: ``(unit normal (3,), area, rim vertices (k, 3))`` per hole.

    A scan is one surface, open where the scanner could not see: the side it stood on. Vertices are merged by
    position first (UV and normal seams are not holes). Only a mesh whose largest connected piece carries at
    least CANON_HOLE_DOMINANT of the area is read (an assembly of modelled parts is not a scan), and only that
    piece's boundary loops count, each one that is

    - ragged: at least CANON_HOLE_MIN_RIM vertices, its third singular value at least CANON_HOLE_RAGGED of its
      first (a modelled opening is a clean planar polygon);
    - a hole, not the rim of a sheet: the faces along it do not lie inside it (length-weighted mean of the
      in-plane cosine between each boundary edge's opposite vertex and the loop's centre at most
      CANON_HOLE_INWARD).

    Area: the 2-D convex hull of the rim in its best-fit plane. At most CANON_HOLE_LOOPS loops (the longest)
    are looked at. Empty for a closed mesh.
    """
    merged = _merged_edges(vertices, faces)
    if merged is None:
        return []
    pos, ff, edges, at, count = merged
    n, m = len(pos), len(ff)
    rim = at[count == 1]                       # edges of one face only (index into edges: face = index mod m)
    if len(rim) == 0:
        return []
    link = edges[: 2 * m]                      # two sides of each face connect all of it
    _, piece = connected_components(coo_matrix((np.ones(len(link)), (link[:, 0], link[:, 1])), shape=(n, n)),
                                    directed=False)
    area = 0.5 * np.linalg.norm(np.cross(pos[ff[:, 1]] - pos[ff[:, 0]], pos[ff[:, 2]] - pos[ff[:, 0]]), axis=1)
    piece_area = np.bincount(piece[ff[:, 0]], area)
    if piece_area.max() < K.CANON_HOLE_DOMINANT * piece_area.sum():
        return []
    rim = rim[piece[ff[rim % m, 0]] == np.argmax(piece_area)]
    opposite = ff[:, [2, 0, 1]].T.ravel()
    b, opp = edges[rim], opposite[rim]
    _, loop = connected_components(coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(n, n)), directed=False)
    loop = loop[b[:, 0]]
    length = np.linalg.norm(pos[b[:, 0]] - pos[b[:, 1]], axis=1)
    total = np.bincount(loop, length)
    out = []
    for k in np.argsort(-total)[:K.CANON_HOLE_LOOPS]:
        on = loop == k
        p = pos[np.unique(b[on])]
        if len(p) < K.CANON_HOLE_MIN_RIM:
            continue
        centre = p.mean(0)
        _, s, vt = np.linalg.svd(p - centre, full_matrices=False)
        if s[2] < K.CANON_HOLE_RAGGED * s[0]:
            continue
        normal = vt[2]
        mid = 0.5 * (pos[b[on, 0]] + pos[b[on, 1]])
        away = pos[opp[on]] - mid
        inward = centre - mid
        inward -= np.outer(inward @ normal, normal)
        cos = np.sum(away * inward, 1) / np.maximum(np.linalg.norm(away, axis=1) * np.linalg.norm(inward, axis=1),
                                                     K.CANON_EPS)
        if cos @ length[on] / length[on].sum() > K.CANON_HOLE_INWARD:
            continue
        try:
            hole_area = float(ConvexHull((p - centre) @ vt[:2].T).volume)
        except Exception:      # scipy's QhullError: a degenerate rim
            continue
        out.append((normal, hole_area, p))
    return out


def _merged_edges(vertices: np.ndarray, faces: np.ndarray):
    """Vertices merged by position (CANON_HOLE_MERGE of the extent) and the faces' edges:
    ``(positions (n, 3), faces (m, 3) without degenerate ones, edges (3 m, 2) sorted pairs (edge i is side
    i // m of face i mod m: v0v1, v1v2, v2v0), first index of each distinct edge, its face count)``; None
    when nothing is left."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    if len(f) == 0 or len(v) < 3:
        return None
    scale = float(np.abs(v).max()) or 1.0
    q = np.round(v / (scale * K.CANON_HOLE_MERGE)).astype(np.int64) + (1 << 20)     # 0 .. 2^21 (merge >= 1e-6)
    _, first, inv = np.unique((q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2], return_index=True, return_inverse=True)
    pos, ff = v[first], inv.ravel()[f]
    ff = ff[(ff[:, 0] != ff[:, 1]) & (ff[:, 1] != ff[:, 2]) & (ff[:, 0] != ff[:, 2])]
    if len(ff) == 0:
        return None
    e0, e1 = ff.T.ravel(), ff[:, [1, 2, 0]].T.ravel()
    edges = np.stack([np.minimum(e0, e1), np.maximum(e0, e1)], axis=1)
    _, at, count = np.unique(edges[:, 0] * len(pos) + edges[:, 1], return_index=True, return_counts=True)
    return pos, ff, edges, at, count


def solid_centroid(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """Centre of mass (3,) of the solid a mesh bounds (uniform density: its volume centroid), or None unless the
    mesh, vertices merged by position, is closed and consistently wound (every edge in exactly two faces, once
    in each direction) and bounds a volume above CANON_SOLID_MIN_VOLUME of its bounding box's."""
    merged = _merged_edges(vertices, faces)
    if merged is None:
        return None
    pos, ff, _, _, count = merged
    if (count != 2).any():
        return None
    m = len(ff)
    directed = ff.T.ravel() * len(pos) + ff[:, [1, 2, 0]].T.ravel()
    if len(np.unique(directed)) < 3 * m:       # the two faces of an edge run it the same way
        return None
    a, b, c = pos[ff[:, 0]], pos[ff[:, 1]], pos[ff[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0       # signed volumes of the tetrahedra (origin, face)
    total = float(vol.sum())
    box = float(np.prod(np.ptp(pos, axis=0)))
    if abs(total) <= K.CANON_SOLID_MIN_VOLUME * max(box, K.CANON_EPS) or m < 4:
        return None
    return (vol[:, None] * (a + b + c)).sum(0) / (4.0 * total)


def open_base(ups: np.ndarray, holes: list, points: np.ndarray) -> np.ndarray:
    """Open-base cue (...,) of candidate ups (..., 3) unit: the fraction of the footprint (the area of the
    points' (n, 3) convex hull projected along the up) covered by the ``open_holes`` lying entirely in the
    lowest CANON_HOLE_BAND of the height under that up (projected areas). 0 where none does."""
    flat = ups.reshape(-1, 3)
    out = np.zeros(len(flat))
    if not holes:
        return out.reshape(ups.shape[:-1])
    hull = points[ConvexHull(points).vertices]
    cache: dict = {}
    for i, up in enumerate(flat):
        key = tuple(np.round(up, 6))
        if key not in cache:
            h = hull @ up
            top = h.min() + K.CANON_HOLE_BAND * (h.max() - h.min())
            covered = sum(a * abs(nrm @ up) for nrm, a, rim in holes if (rim @ up).max() <= top)
            cache[key] = covered / _footprint(hull, up) if covered > 0 else 0.0
        out[i] = cache[key]
    return out.reshape(ups.shape[:-1])


def _footprint(points: np.ndarray, up: np.ndarray) -> float:
    """Area of the convex hull of points (n, 3) projected onto the plane normal to up (3,) unit."""
    a, b = _plane_axes(up)
    try:
        return max(float(ConvexHull(np.stack([points @ a, points @ b], 1)).volume), K.CANON_EPS)
    except Exception:      # a degenerate projection (a line)
        return K.CANON_EPS
