"""Smooth, organic procedural objects (+Y up, +Z front) from signed distance fields and marching cubes.

The primitive-built shapes of ``procedural.py`` are boxy; real assets are often smooth single surfaces
(scans of animals, statues, busts; sculpted characters). These generators blend capsules and ellipsoids
with a smooth union (``smin``), optionally cut by a floor plane (a flat, scan-like base), and mesh the
zero level set with ``skimage.measure.marching_cubes`` on a grid of ``RES`` cells along the longest side.
Front conventions are those of ``procedural.py``: an animal's head and a face point to +Z, the back of a
character to -Z; every object stands on the plane below it.

Each generator ``f(rng) -> (sdf, lo, hi)`` returns a vectorized SDF ``sdf(p (n, 3)) -> (n,)`` and the
bounding box it lives in; ``mesh_sdf`` turns it into (vertices, faces).
"""

import numpy as np
from skimage.measure import marching_cubes

RES = 48              # grid cells along the longest side of the bounding box


def smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum of two distance arrays; blend radius k (same units)."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def capsule(p: np.ndarray, a, b, ra: float, rb: float | None = None) -> np.ndarray:
    """Distance to a (tapered) capsule from a (3,) to b (3,) with radii ra at a and rb at b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    rb = ra if rb is None else rb
    ab = b - a
    t = np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - a - t[:, None] * ab, axis=1) - (ra + (rb - ra) * t)


def ellipsoid(p: np.ndarray, c, r) -> np.ndarray:
    """Approximate distance to an axis-aligned ellipsoid with centre c (3,) and radii r (3,)."""
    r = np.asarray(r, float)
    q = (p - np.asarray(c, float)) / r
    return (np.linalg.norm(q, axis=1) - 1.0) * r.min()


def _blend(p, parts, k):
    d = parts[0](p)
    for f in parts[1:]:
        d = smin(d, f(p), k)
    return d


def _floor_cut(sdf, y0: float):
    """The SDF intersected with the half-space y >= y0 (a flat base)."""
    return lambda p: np.maximum(sdf(p), y0 - p[:, 1])


def quadruped(rng):
    """A standing four-legged animal: body, legs, neck and head forward, tail at the back."""
    L = rng.uniform(0.8, 1.6)
    br = rng.uniform(0.16, 0.3)
    leg = rng.uniform(0.25, 0.9)
    lr = rng.uniform(0.04, 0.09)
    y = leg + br * 0.6
    neck_len = rng.uniform(0.1, 0.6)
    neck_ang = rng.uniform(-0.3, 1.2)                         # radians above the horizontal
    hr = rng.uniform(0.1, 0.2)
    neck_base = np.array([0.0, y + br * 0.3, L / 2])
    head = neck_base + neck_len * np.array([0.0, np.sin(neck_ang), np.cos(neck_ang)])
    snout = head + np.array([0.0, -hr * rng.uniform(0.0, 0.8), hr * rng.uniform(1.0, 2.2)])
    tail_ang = rng.uniform(-1.3, 0.8)
    tail_len = rng.uniform(0.05, 0.6)
    tail_end = np.array([0.0, y + br * 0.5, -L / 2]) + tail_len * np.array([0, np.sin(tail_ang), -np.cos(tail_ang)])
    stride = rng.uniform(-0.15, 0.15, 4)
    rise, taper, tail_r = rng.uniform(-0.05, 0.1), rng.uniform(0.8, 1.2), rng.uniform(0.6, 2.5)
    parts = [lambda p: capsule(p, (0, y, -L / 2 + br), (0, y + rise, L / 2 - br), br, br * taper)]
    for i, (sx, sz) in enumerate(((-1, -1), (-1, 1), (1, -1), (1, 1))):
        top = (sx * br * 0.55, y, sz * (L / 2 - br * 0.8))
        foot = (sx * br * 0.6, lr, sz * (L / 2 - br * 0.8) + stride[i])
        parts.append(lambda p, top=top, foot=foot: capsule(p, top, foot, lr * 1.3, lr))
    parts.append(lambda p: capsule(p, neck_base, head, br * 0.55, hr * 0.8))
    parts.append(lambda p: ellipsoid(p, head, (hr * 0.85, hr, hr * 1.1)))
    parts.append(lambda p: capsule(p, head, snout, hr * 0.7, hr * 0.45))
    if rng.random() < 0.7:                                   # ears or horns
        er = hr * rng.uniform(0.15, 0.3)
        eh = hr * rng.uniform(0.5, 1.6)
        for sx in (-1, 1):
            parts.append(lambda p, sx=sx: capsule(p, head + (sx * hr * 0.5, hr * 0.5, -hr * 0.2),
                                                  head + (sx * hr * 0.9, hr * 0.5 + eh, -hr * 0.5), er, er * 0.4))
    parts.append(lambda p: capsule(p, (0, y + br * 0.5, -L / 2 + br * 0.3), tail_end, lr * tail_r, lr * 0.5))
    sdf = lambda p: _blend(p, parts, 0.05)                                    # noqa: E731
    return sdf, (-0.8, -0.05, -L - 0.7), (0.8, 2.2, L + 0.8)


def sitting(rng):
    """A sitting animal (rabbit, cat, dog): a pear-shaped body, head up at the front, paws, ears."""
    br = rng.uniform(0.25, 0.45)
    hr = rng.uniform(0.13, 0.25)
    tilt = rng.uniform(0.2, 0.8)
    base = np.array([0.0, br * 0.8, -br * 0.2])
    chest = base + br * np.array([0.0, np.cos(tilt), np.sin(tilt)]) * rng.uniform(0.6, 1.1)
    head = chest + np.array([0.0, hr * rng.uniform(0.6, 1.5), hr * rng.uniform(0.3, 1.2)])
    snout = head + (0, -hr * 0.3, hr * rng.uniform(0.8, 1.6))
    parts = [lambda p: ellipsoid(p, base, (br * 0.9, br * 0.8, br)),
             lambda p: capsule(p, base, chest, br * 0.75, br * 0.5),
             lambda p: ellipsoid(p, head, (hr * 0.9, hr, hr * 1.1)),
             lambda p: capsule(p, head, snout, hr * 0.6, hr * 0.35)]
    eh = hr * rng.uniform(0.4, 2.5)
    for sx in (-1, 1):
        parts.append(lambda p, sx=sx: capsule(p, head + (sx * hr * 0.4, hr * 0.6, -hr * 0.1),
                                              head + (sx * hr * 0.6, hr * 0.6 + eh, -hr * 0.4), hr * 0.22, hr * 0.12))
        parts.append(lambda p, sx=sx: capsule(p, chest + (sx * br * 0.35, -br * 0.2, br * 0.3),
                                              (sx * br * 0.35, 0.05, chest[2] + br * 0.45), br * 0.14, br * 0.12))
        parts.append(lambda p, sx=sx: ellipsoid(p, (sx * br * 0.55, br * 0.3, -br * 0.1), (br * 0.3, br * 0.3, br * 0.55)))
    if rng.random() < 0.6:
        parts.append(lambda p: capsule(p, base + (0, -br * 0.4, -br * 0.8), base + (0, -br * 0.6, -br * 1.6),
                                       br * 0.12, br * 0.08))
    sdf = _floor_cut(lambda p: _blend(p, parts, 0.04), 0.0)
    return sdf, (-1.0, -0.05, -1.5), (1.0, 2.0, 1.5)


def duck(rng):
    """A swimming or sitting bird: a flat-bottomed body, head on a short neck at the front, beak, tail up."""
    bl, bw, bh = rng.uniform(0.4, 0.7), rng.uniform(0.25, 0.4), rng.uniform(0.2, 0.35)
    hr = rng.uniform(0.12, 0.22)
    head = np.array([0.0, bh * 2 + hr * rng.uniform(0.2, 1.5), bl * rng.uniform(0.3, 0.7)])
    beak = head + (0, -hr * 0.2, hr * rng.uniform(1.0, 2.0))
    parts = [lambda p: ellipsoid(p, (0, bh, 0), (bw, bh, bl)),
             lambda p: capsule(p, (0, bh * 1.3, bl * 0.4), head, bw * 0.45, hr * 0.7),
             lambda p: ellipsoid(p, head, (hr * 0.9, hr, hr * 1.05)),
             lambda p: capsule(p, head + (0, -hr * 0.2, hr * 0.5), beak, hr * 0.35, hr * 0.15),
             lambda p: capsule(p, (0, bh * 1.1, -bl * 0.6), (0, bh * 1.6, -bl * 1.1), bw * 0.3, bw * 0.08)]
    sdf = _floor_cut(lambda p: _blend(p, parts, 0.05), rng.uniform(0.0, bh * 0.5))
    return sdf, (-0.8, -0.05, -1.2), (0.8, 1.8, 1.4)


def biped(rng):
    """A standing two-legged character (person, monster, robot): legs, torso, arms, head; face to +Z."""
    leg = rng.uniform(0.5, 1.0)
    torso = rng.uniform(0.4, 0.8)
    sw = rng.uniform(0.2, 0.4)
    hr = rng.uniform(0.1, 0.35)                              # big heads for cartoon characters
    lean = rng.uniform(-0.1, 0.25)
    hip = np.array([0.0, leg, 0.0])
    neck = hip + torso * np.array([0.0, np.cos(lean), np.sin(lean)])
    head = neck + (0, hr * 1.1, hr * rng.uniform(0.0, 0.5))
    lr = rng.uniform(0.05, 0.12)
    arm_up = rng.uniform(-0.6, 1.5)
    chest = rng.uniform(0.6, 1.1)
    parts = [lambda p: capsule(p, hip, neck, sw * 0.6, sw * chest)]
    parts.append(lambda p: ellipsoid(p, head, (hr * 0.9, hr, hr * 0.95)))
    parts.append(lambda p: ellipsoid(p, head + (0, -hr * 0.1, hr * 0.85), (hr * 0.2, hr * 0.25, hr * 0.25)))
    for sx in (-1, 1):
        knee = (sx * sw * 0.5, leg * 0.5, rng.uniform(-0.05, 0.12))
        ankle = np.array((sx * sw * 0.55, lr, rng.uniform(-0.1, 0.1)))
        toe = ankle + (0, -lr * 0.3, lr * rng.uniform(1.5, 4.0))
        parts.append(lambda p, sx=sx, knee=knee: capsule(p, hip + (sx * sw * 0.4, 0, 0), knee, lr * 1.4, lr * 1.1))
        parts.append(lambda p, knee=knee, ankle=ankle: capsule(p, knee, ankle, lr * 1.1, lr))
        parts.append(lambda p, ankle=ankle, toe=toe: capsule(p, ankle, toe, lr, lr * 0.8))
        sh = neck + (sx * sw * 0.9, -0.05, 0)
        hand = sh + rng.uniform(0.3, 0.6) * np.array([sx * np.cos(arm_up) * 0.6, -np.cos(arm_up), np.sin(arm_up) * 0.5 + 0.1])
        parts.append(lambda p, sh=sh, hand=hand: capsule(p, sh, hand, lr, lr * 0.8))
    if rng.random() < 0.3:                                   # a tail (armadillo, dinosaur)
        parts.append(lambda p: capsule(p, hip + (0, 0, -sw * 0.5), hip + (0, -leg * 0.6, -leg * 0.8), lr * 1.2, lr * 0.4))
    sdf = lambda p: _blend(p, parts, 0.04)                                    # noqa: E731
    return sdf, (-1.5, -0.05, -1.3), (1.5, 3.2, 1.3)


def head_bust(rng):
    """A head (and shoulders) cut flat at the bottom, like a statue scan or a sculpted bust; face to +Z."""
    hr = rng.uniform(0.3, 0.45)
    neck = rng.uniform(0.1, 0.35)
    sh = rng.uniform(0.0, 1.0)                               # 0: head only, 1: broad shoulders
    hc = np.array([0.0, neck + hr * 1.2 + sh * 0.25, 0.0])
    parts = [lambda p: ellipsoid(p, hc, (hr * 0.85, hr * 1.1, hr)),
             lambda p: capsule(p, hc + (0, -hr * 0.1, hr * 0.85), hc + (0, -hr * 0.45, hr * 1.05), hr * 0.12, hr * 0.18),
             lambda p: ellipsoid(p, hc + (0, -hr * 0.7, hr * 0.35), (hr * 0.45, hr * 0.3, hr * 0.5)),
             lambda p: capsule(p, (0, 0, -hr * 0.1), hc + (0, -hr * 0.5, -hr * 0.2), hr * 0.45, hr * 0.4)]
    for sx in (-1, 1):
        parts.append(lambda p, sx=sx: ellipsoid(p, hc + (sx * hr * 0.85, 0, -hr * 0.1), (hr * 0.12, hr * 0.3, hr * 0.2)))
    if sh > 0.3:
        parts.append(lambda p: ellipsoid(p, (0, 0.05, -hr * 0.1), (hr * (1.0 + 1.5 * sh), 0.1 + 0.25 * sh, hr * 0.7)))
    if rng.random() < 0.4:                                   # hair or a helmet crest at the back
        parts.append(lambda p: ellipsoid(p, hc + (0, hr * 0.3, -hr * 0.3), (hr * 0.95, hr * 0.9, hr * 0.95)))
    sdf = _floor_cut(lambda p: _blend(p, parts, 0.06), 0.0)
    return sdf, (-1.6, -0.05, -1.0), (1.6, 2.0, 1.0)


def vase(rng):
    """A lathe-like container (vase, jar, bottle, pot) with a random smooth radius profile and a flat foot."""
    h = rng.uniform(0.5, 1.5)
    k = rng.uniform(0.2, 0.5, 4)
    ph = rng.uniform(0.0, np.pi)
    freq = rng.uniform(0.5, 2.0)

    def sdf(p):
        t = np.clip(p[:, 1] / h, 0.0, 1.0)
        r = k[0] + k[1] * np.sin(np.pi * t * freq + ph) * 0.5 + (k[2] - k[0]) * t ** 2
        r = np.maximum(r * (1 - 0.6 * t ** 6), 0.03)
        d = np.hypot(p[:, 0], p[:, 2]) - r
        return np.maximum(np.maximum(d * 0.7, -p[:, 1]), p[:, 1] - h)
    return sdf, (-1.2, -0.05, -1.2), (1.2, h + 0.05, 1.2)


GENERATORS = {"sdf_quadruped": quadruped, "sdf_sitting": sitting, "sdf_duck": duck, "sdf_biped": biped,
              "sdf_bust": head_bust, "sdf_vase": vase}


def mesh_sdf(sdf, lo, hi, res: int = RES) -> tuple[np.ndarray, np.ndarray]:
    """Marching-cubes mesh of the zero level set of sdf in the box [lo, hi]: vertices (n, 3), faces (m, 3) int64.

    The box is first shrunk to the cells of a coarse pass within 1.5 cells of the surface, so ``res`` cells span
    the object and the surface stays inside the grid (closed)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    for r in (24, res):
        step = (hi - lo).max() / r
        axes = [np.arange(lo[i] - 1.31 * step, hi[i] + 2 * step, step) for i in range(3)]   # off the cut planes
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        d = sdf(grid).reshape(len(axes[0]), len(axes[1]), len(axes[2]))
        inside = np.argwhere(d < (0.0 if r == res else 1.5 * step))     # coarse pass: thin parts too
        if len(inside) == 0:
            raise ValueError("empty SDF")
        if r == res:
            break
        lo = np.array([axes[i][inside[:, i].min()] for i in range(3)]) - step
        hi = np.array([axes[i][inside[:, i].max()] for i in range(3)]) + step
    d[np.abs(d) < 1e-6 * step] = 1e-6 * step                  # no level-set vertex exactly on a grid point
    v, f, _, _ = marching_cubes(d, 0.0, spacing=(step, step, step))
    return v + np.array([a[0] for a in axes]), np.asarray(f, np.int64)
