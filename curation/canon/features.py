"""Geometry shared by the canonicalizers: surface samples, the principal/Manhattan frame, the 24
axis-aligned rotations, reflection-symmetry residuals and the per-axis up/front features.

Frames: a *frame* ``F`` (3, 3) float64 is a proper rotation whose rows are three orthogonal axes
of the object found without knowing its pose; ``points @ F.T`` expresses points in it. The pose
is then one of the 24 axis-aligned rotations ``G`` of that frame: ``canonical = frame_pts @ G.T``,
so the whole canonicalizing rotation is ``R = G @ F`` and ``v_canonical = v @ R.T``. In the frame,
``G[0]``, ``G[1]``, ``G[2]`` are the object's right (+X), up (+Y) and front (+Z) directions.
"""

import itertools

import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from curation import constants as K
from curation.canon import stability as canon_stability

UP_FEATURES = 12                # columns of up_features
UP_CONTEXT_FEATURES = 3 * UP_FEATURES   # columns of up_context
OPPOSITE_UP = np.array([1, 0, 3, 2, 5, 4])   # the up opposite each of +x, -x, +y, -y, +z, -z
FRONT_FEATURES = 8              # columns of front_features


def rotations_24() -> np.ndarray:
    """The 24 proper axis-aligned rotations (signed permutation matrices, det +1): (24, 3, 3) float64.

    Ordered by (up axis, front axis) of ``G[1]``, ``G[2]``: index = 4 * up_index + front_index.
    """
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            m = np.zeros((3, 3))
            m[range(3), perm] = signs
            if np.linalg.det(m) > 0:
                out.append(m)
    out.sort(key=lambda m: (_axis_id(m[1]), _axis_id(m[2])))
    return np.array(out)


def _axis_id(v) -> int:
    i = int(np.argmax(np.abs(v)))
    return 2 * i + (0 if v[i] > 0 else 1)


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted surface samples: points (n, 3) float64 and their unit face normals (n, 3) float64.

    vertices (v, 3) float64, faces (m, 3) int64, any frame; seeded (numpy default_rng(seed)): the funnel's
    sampler (:func:`curation.sampling.sample.sample_surface`). A mesh without finite positive area (a loaded
    mesh may be all degenerate; canonicalization still has to answer) returns n of its vertices, zero normals.
    """
    from curation.repair.check import face_areas
    from curation.sampling.sample import sample_surface as draw

    area = face_areas(vertices, faces)
    rng = np.random.default_rng(seed)
    if not np.isfinite(area).all() or area.sum() <= 0:
        idx = rng.integers(0, len(vertices), n)
        return vertices[idx].astype(float), np.zeros((n, 3))
    pts, nrm, _ = draw(vertices, faces, n, rng, area=area)     # the areas computed once
    return pts, nrm


def _proper(m: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def principal_frame(points: np.ndarray) -> np.ndarray:
    """Rows = principal axes of points (n, 3), largest variance first; a proper rotation (3, 3)."""
    c = points - points.mean(0)
    _, vecs = np.linalg.eigh(c.T @ c)
    f = vecs[:, ::-1].T.copy()
    if np.linalg.det(f) < 0:
        f[2] *= -1
    return f


def manhattan_score(normals: np.ndarray, frame: np.ndarray) -> float:
    """Mean of sum_i (n . e_i)^4 over unit normals (n, 3): 1 when every normal lies on a frame axis, 0.6 random."""
    c = normals @ frame.T
    return float(np.mean(np.sum(c ** 4, axis=1)))


def manhattan_frame(normals: np.ndarray, start: np.ndarray, iters: int = K.CANON_MANHATTAN_ITERS) -> np.ndarray:
    """Refine frame ``start`` (3, 3) so that the unit normals (n, 3) align with its axes (Procrustes on the sphere).

    Each normal within CANON_MANHATTAN_CONE_DEG of a frame axis pulls that axis toward itself.
    """
    frame = start.copy()
    cos_cone = np.cos(np.radians(K.CANON_MANHATTAN_CONE_DEG))
    for _ in range(iters):
        c = normals @ frame.T                                   # (n, 3)
        k = np.argmax(np.abs(c), axis=1)
        ck = c[np.arange(len(c)), k]
        keep = np.abs(ck) > cos_cone
        if keep.sum() < 3:
            break
        target = np.zeros((keep.sum(), 3))
        target[np.arange(keep.sum()), k[keep]] = np.sign(ck[keep])
        frame = _proper(target.T @ normals[keep])               # rows: axes in the input frame
    return frame


def find_frame(points: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, dict]:
    """The object's frame (3, 3) proper rotation: Manhattan-refined where the normals allow, else principal axes.

    points (n, 3), normals (n, 3) unit (zero rows ignored). Starts: principal axes and axes built from the
    dominant normal; keeps the start whose refined frame scores best on ``manhattan_score``.
    """
    good = np.linalg.norm(normals, axis=1) > 0.5
    nrm = normals[good][:: max(1, int(good.sum()) // K.CANON_FRAME_NORMALS)]
    pca = principal_frame(points)
    if len(nrm) < 10:
        return pca, {"manhattan": 0.0, "frame": "pca"}
    starts = [pca, _frame_from_normal(nrm)]
    refined = [manhattan_frame(nrm, s) for s in starts]
    scores = [manhattan_score(nrm, f) for f in refined]
    best = int(np.argmax(scores))
    if scores[best] < K.CANON_MANHATTAN_MIN:
        return pca, {"manhattan": float(scores[best]), "frame": "pca"}
    return refined[best], {"manhattan": float(scores[best]), "frame": "manhattan"}


def candidate_frames(points: np.ndarray, normals: np.ndarray, file_axes: bool = False) -> tuple[np.ndarray, dict]:
    """Candidate frames (M, 3, 3), M <= 3 + CANON_HULL_PLANES + CANON_REST_FRAMES: with ``file_axes`` first the
    input's own axes (the identity: most misposed files are off by a quarter turn, e.g. a Z-up export, so their
    axes hold the true up even where no shape cue does; a shape frame within the duplicate tolerance of them is
    dropped for them), the object frame, the principal frame, one frame per large convex-hull plane (axis 1 = the plane's inward normal, the resting
    up if the object stands on it; axes 0 and 2 = principal axes of the points projected on the plane) and
    one per most probable gravity rest pose (``stability.rest_poses``, axis 1 = its up). Duplicates (the same
    axes up to order and sign) are dropped. points, normals (n, 3) in the input frame.
    """
    frame, info = find_frame(points, normals)
    cands = ([np.eye(3)] if file_axes else []) + [frame, principal_frame(points)]   # exact file axes win ties
    sub = points[:: max(1, len(points) // K.CANON_HULL_POINTS)]
    for n in hull_planes(sub, K.CANON_HULL_PLANES):
        cands.append(_frame_with_axis(points, -n))
    for d in canon_stability.rest_poses(sub, points.mean(0))[0][: K.CANON_REST_FRAMES]:
        cands.append(_frame_with_axis(points, -d))
    out = []
    for c in cands:
        if all(np.abs(c @ o.T).max(axis=1).min() < K.CANON_SAME_FRAME_COS for o in out):
            out.append(c)
    return np.stack(out), info


def hull_planes(points: np.ndarray, k: int) -> list[np.ndarray]:
    """Outward unit normals of the k largest planes of the convex hull (facets within CANON_SNAP_PLANE_DEG merged)."""
    try:
        hull = ConvexHull(points)
    except Exception:  # flat or degenerate point set
        return []
    normals = hull.equations[:, :3]
    tri = points[hull.simplices]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    same = normals @ normals.T > np.cos(np.radians(K.CANON_SNAP_PLANE_DEG))
    left, out = np.ones(len(area), bool), []
    while left.any() and len(out) < k:
        grouped = (same & left[None]) @ area * left
        best = int(np.argmax(grouped))
        members = same[best] & left
        n = (area[members, None] * normals[members]).sum(0)
        out.append(n / np.linalg.norm(n))
        left &= ~(normals @ out[-1] > np.cos(np.radians(2 * K.CANON_SNAP_MAX_DEG)))
    return out


def _frame_with_axis(points: np.ndarray, up: np.ndarray) -> np.ndarray:
    """A proper frame whose axis 1 is ``up`` (3,) and axes 0, 2 the principal axes of points projected along it."""
    q = points - points.mean(0)
    q = q - np.outer(q @ up, up)
    _, vecs = np.linalg.eigh(q.T @ q)
    a = vecs[:, -1] - (vecs[:, -1] @ up) * up
    a /= np.linalg.norm(a)
    return np.stack([a, up, np.cross(a, up)])


def _frame_from_normal(nrm: np.ndarray) -> np.ndarray:
    """A frame whose first axis is the densest unsigned normal direction (of a subsample)."""
    sub = nrm[:: max(1, len(nrm) // 256)]
    dens = (np.abs(sub @ sub.T) > np.cos(np.radians(10))).sum(1)
    a = sub[int(np.argmax(dens))]
    b = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
    b /= np.linalg.norm(b)
    return np.stack([a, b, np.cross(a, b)])


def to_frame(points: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """points (n, 3) expressed in ``frame``, bbox-centred and scaled so max |coordinate| = 1."""
    p = points @ frame.T
    lo, hi = p.min(0), p.max(0)
    p = p - (lo + hi) / 2
    return p / max(np.abs(p).max(), K.CANON_EPS)


def origin_base(vertices: np.ndarray, origin: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(M, 24) bool: under option k of frame m (``R = G_k @ F_m``), the file's origin sits where authoring tools and
    game engines put an object's pivot, at the middle of its base: at most CANON_ORIGIN_BASE_H of the object's
    height above its lowest vertex along ``R[1]`` (any distance below it), and within CANON_ORIGIN_BASE_LAT of the
    half-width from the middle along both side axes ``R[0]``, ``R[2]``.

    vertices (n, 3) and origin (3,) in the same frame (the funnel's normalized frame: the origin is
    ``-center * scale``); frames (M, 3, 3). An origin at the bbox centre, a corner or far away marks no option."""
    g = rotations_24()
    axis = np.abs(g).argmax(2)                                   # (24, 3): the frame axis that becomes R[r]
    sign = np.take_along_axis(g, axis[..., None], 2)[..., 0]     # (24, 3): with this sign
    v, d = np.asarray(vertices, float), frames.reshape(-1, 3)
    ext = np.array([[(q := v[i:i + K.CANON_ORIGIN_CHUNK] @ d.T).min(0), q.max(0)]   # a chunk at a time (memory)
                    for i in range(0, len(v), K.CANON_ORIGIN_CHUNK)])
    lo = ext[:, 0].min(0).reshape(-1, 3)[:, axis]           # (M, 24, 3): extremes along the options' axes, before the sign
    hi = ext[:, 1].max(0).reshape(-1, 3)[:, axis]
    o = (frames @ np.asarray(origin, float))[:, axis]
    lo, hi, o = np.where(sign > 0, lo, -hi), np.where(sign > 0, hi, -lo), o * sign
    half = np.maximum((hi - lo) / 2, K.CANON_EPS)
    height = (o[..., 1] - lo[..., 1]) / (2 * half[..., 1])
    lateral = np.abs(o - (lo + hi) / 2) / half
    return (height <= K.CANON_ORIGIN_BASE_H) & (np.maximum(lateral[..., 0], lateral[..., 2]) <= K.CANON_ORIGIN_BASE_LAT)


def symmetry_residuals(p: np.ndarray, tree: cKDTree) -> np.ndarray:
    """Reflection residual per frame axis: (3,) mean distance of p reflected through the plane x_i = 0 to p.

    p (n, 3) in frame coordinates (bbox-centred, from ``to_frame``); 0 = perfect mirror symmetry.
    """
    out = np.empty(3)
    for i in range(3):
        q = p.copy()
        q[:, i] *= -1
        out[i] = tree.query(q, k=1)[0].mean()
    return out


def up_features(p: np.ndarray, nrm: np.ndarray, sym: np.ndarray) -> np.ndarray:
    """Features of the 6 candidate up directions (+x, -x, +y, -y, +z, -z): (6, UP_FEATURES) float64.

    p (n, 3) frame points from ``to_frame``, nrm (n, 3) unit normals in the frame, sym (3,) residuals.
    Columns: support-polygon area fraction, centre-of-mass margin inside the support polygon, centre-of-mass
    height, flat area at the bottom, flat area at the top, relative height, own-axis symmetry, best symmetry of
    the two other axes, horizontal-surface fraction, support fraction of the opposite side, area fraction of
    the bottom band, area fraction of the top band.
    """
    feats = []
    com = p.mean(0)
    ext = p.max(0) - p.min(0)
    s = np.exp(-sym / K.CANON_SYM_SCALE)
    for axis in range(3):
        for sign in (1.0, -1.0):
            h = sign * p[:, axis]
            others = [j for j in range(3) if j != axis]
            bot, top = _support(p, h, others, com), _support(p, -h, others, com)
            hmin, hmax = h.min(), h.max()
            com_h = (sign * com[axis] - hmin) / max(hmax - hmin, K.CANON_EPS)
            flat = np.abs(nrm[:, axis]) > K.CANON_FLAT_COS
            band_b = h <= hmin + K.CANON_SUPPORT_BAND * (hmax - hmin)
            band_t = h >= hmax - K.CANON_SUPPORT_BAND * (hmax - hmin)
            feats.append([bot[0], bot[1], com_h, np.mean(flat & band_b), np.mean(flat & band_t),
                          ext[axis] / ext.max(), s[axis], s[others].max(), np.mean(flat), top[0],
                          np.mean(band_b), np.mean(band_t)])
    return np.asarray(feats, float)


def up_context(feats: np.ndarray) -> np.ndarray:
    """Each up's features with their context: (..., 6, UP_FEATURES) -> (..., 6, UP_CONTEXT_FEATURES), the up's own
    columns, those of the opposite up (what would be on top) and their mean over the frame's 6 ups."""
    feats = np.asarray(feats, float)
    mean = np.broadcast_to(feats.mean(-2, keepdims=True), feats.shape)
    return np.concatenate([feats, feats[..., OPPOSITE_UP, :], mean], axis=-1)


def _support(p, h, others, com) -> tuple[float, float]:
    """(area fraction, clipped COM margin) of the support polygon of the lowest band along h."""
    band = h <= h.min() + K.CANON_SUPPORT_BAND * (h.max() - h.min())
    q = p[band][:, others]
    box = np.ptp(p[:, others], axis=0)
    ref = max(box[0] * box[1], K.CANON_EPS)
    if len(q) < 3 or np.ptp(q, axis=0).min() < K.CANON_EPS:
        return 0.0, -K.CANON_MARGIN_CLIP
    try:
        hull = ConvexHull(q)
    except Exception:  # qhull: collinear / coplanar band
        return 0.0, -K.CANON_MARGIN_CLIP
    margin = -np.max(hull.equations[:, :2] @ com[others] + hull.equations[:, 2]) / np.sqrt(ref)
    return float(hull.volume / ref), float(np.clip(margin, -K.CANON_MARGIN_CLIP, K.CANON_MARGIN_CLIP))


def front_features(p: np.ndarray, up: np.ndarray, sym: np.ndarray) -> np.ndarray:
    """Features of the 4 candidate fronts perpendicular to ``up`` (3,) axis vector: (4, FRONT_FEATURES).

    Candidates in ``rotations_24`` order for that up. Columns: side-axis symmetry, own-axis symmetry, offset of
    the upper half's centroid along the front, third moment along the front, front/side extent ratio, mean
    front coordinate of the top band, of the bottom band, of the whole surface.
    """
    ui = int(np.argmax(np.abs(up)))
    h = p @ up
    hn = (h - h.min()) / max(np.ptp(h), K.CANON_EPS)
    s = np.exp(-sym / K.CANON_SYM_SCALE)
    ext = np.ptp(p, axis=0)
    feats = []
    for g in rotations_24():
        if not np.allclose(g[1], up):
            continue
        fi, si = int(np.argmax(np.abs(g[2]))), int(np.argmax(np.abs(g[0])))
        x = p @ g[2]
        upper, lower = hn > 0.5, hn <= 0.5
        d = (x[upper].mean() if upper.any() else 0.0) - (x[lower].mean() if lower.any() else 0.0)
        feats.append([s[si], s[fi], d, np.mean(x ** 3) / max(np.mean(x ** 2) ** 1.5, K.CANON_EPS),
                      ext[fi] / max(ext[si], K.CANON_EPS), x[hn > 0.8].mean() if (hn > 0.8).any() else 0.0,
                      x[hn < 0.2].mean() if (hn < 0.2).any() else 0.0, x.mean()])
    assert ui >= 0 and len(feats) == 4
    return np.asarray(feats, float)
