"""Procedural canonical objects for training the learned canonicalizer: +Y up, +Z front.

Each generator builds one object from trimesh primitives (boxes, cylinders, ellipsoids) with
random proportions, in the target frame of ``curation.canon.canonicalize``: the object rests on
the plane below it (+Y up) and faces +Z (a chair's seat opens to +Z and its back is at -Z, a
car's hood and an animal's head point to +Z, a shelf's open side and a screen face +Z).
Nothing is downloaded: the whole training set is made here from a seed.

``make_object(category, rng) -> (vertices (n, 3) float64, faces (m, 3) int64)``, normalized:
bounding-box centre at the origin, longest side 2 (fits [-1, 1]).
"""

import numpy as np
import trimesh

from curation.canon.training import organic


def _box(size, centre):
    m = trimesh.creation.box(extents=np.asarray(size, float))
    m.apply_translation(centre)
    return m


def _cyl(radius, height, centre, axis="y", sections=16):
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)  # along z
    if axis == "y":
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    elif axis == "x":
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    m.apply_translation(centre)
    return m


def _ell(radii, centre):
    m = trimesh.creation.icosphere(subdivisions=2)
    m.apply_scale(1.0)
    m.vertices = m.vertices * np.asarray(radii, float)
    m.apply_translation(centre)
    return m


def _legs(rng, w, d, h, t, y0=0.0, inset=0.0, round_legs=False):
    parts = []
    for sx in (-1, 1):
        for sz in (-1, 1):
            c = (sx * (w / 2 - t / 2 - inset), y0 + h / 2, sz * (d / 2 - t / 2 - inset))
            parts.append(_cyl(t / 2, h, c) if round_legs else _box((t, h, t), c))
    return parts


def chair(rng):
    w, d = rng.uniform(0.4, 0.6, 2)
    h, t = rng.uniform(0.35, 0.5), rng.uniform(0.03, 0.06)
    seat_t, back_h = rng.uniform(0.04, 0.08), rng.uniform(0.3, 0.6)
    parts = _legs(rng, w, d, h, t, round_legs=rng.random() < 0.3)
    parts.append(_box((w, seat_t, d), (0, h + seat_t / 2, 0)))
    parts.append(_box((w, back_h, seat_t), (0, h + seat_t + back_h / 2, -d / 2 + seat_t / 2)))
    if rng.random() < 0.4:  # armrests
        for sx in (-1, 1):
            parts.append(_box((t, t, d * 0.8), (sx * (w / 2 - t / 2), h + 0.22, 0)))
    return parts


def sofa(rng):
    w, d = rng.uniform(1.0, 1.8), rng.uniform(0.5, 0.8)
    sh, bh, at = rng.uniform(0.2, 0.35), rng.uniform(0.25, 0.45), rng.uniform(0.08, 0.18)
    parts = [_box((w, sh, d), (0, sh / 2 + 0.05, 0)), _box((w, bh, at), (0, sh + bh / 2, -d / 2 + at / 2))]
    for sx in (-1, 1):
        parts.append(_box((at, sh * 0.6, d), (sx * (w / 2 - at / 2), sh + sh * 0.3, 0)))
    parts += _legs(rng, w, d, 0.05, 0.05)
    return parts


def table(rng):
    w, d = rng.uniform(0.6, 1.6), rng.uniform(0.5, 1.0)
    h, t, top = rng.uniform(0.4, 0.8), rng.uniform(0.04, 0.08), rng.uniform(0.03, 0.07)
    parts = _legs(rng, w, d, h, t, inset=rng.uniform(0, 0.08), round_legs=rng.random() < 0.4)
    parts.append(_box((w, top, d), (0, h + top / 2, 0)))
    return parts


def desk(rng):
    parts = table(rng)
    w = parts[-1].extents[0]
    d = parts[-1].extents[2]
    h = parts[0].extents[1]
    parts.append(_box((w * 0.35, h * 0.7, d * 0.9), (w * 0.3, h * 0.55, 0)))           # drawer block
    parts.append(_box((w, h * 0.5, 0.03), (0, h * 0.6, -d / 2 + 0.02)))               # modesty panel at back
    return parts


def shelf(rng):
    w, h, d = rng.uniform(0.5, 1.2), rng.uniform(0.8, 2.0), rng.uniform(0.25, 0.45)
    t, n = rng.uniform(0.02, 0.04), int(rng.integers(2, 6))
    parts = [_box((t, h, d), (s * (w / 2 - t / 2), h / 2, 0)) for s in (-1, 1)]
    parts.append(_box((w, h, t), (0, h / 2, -d / 2 + t / 2)))                           # back panel
    for i in range(n + 1):
        parts.append(_box((w, t, d), (0, t / 2 + i * (h - t) / n, 0)))
    return parts


def cabinet(rng):
    w, h, d = rng.uniform(0.4, 1.2), rng.uniform(0.5, 1.5), rng.uniform(0.3, 0.6)
    parts = [_box((w, h, d), (0, h / 2 + 0.05, 0))]
    parts += _legs(rng, w, d, 0.05, 0.04)
    for i in range(int(rng.integers(1, 4))):                                           # handles on the front
        parts.append(_box((w * 0.3, 0.02, 0.03), (0, 0.05 + h * (i + 0.7) / 3.2, d / 2 + 0.015)))
    return parts


def bed(rng):
    w, ln, h = rng.uniform(0.9, 1.8), rng.uniform(1.8, 2.2), rng.uniform(0.3, 0.5)
    parts = [_box((w, h * 0.6, ln), (0, h * 0.5, 0)), _box((w, h * 2.2, 0.08), (0, h * 1.1, -ln / 2))]
    parts.append(_box((w * 0.8, 0.1, 0.35), (0, h * 0.85, -ln / 2 + 0.3)))               # pillow at the head
    parts += _legs(rng, w, ln, 0.2, 0.06)
    return parts


def lamp(rng):
    r, ph, sh = rng.uniform(0.1, 0.25), rng.uniform(0.5, 1.5), rng.uniform(0.15, 0.35)
    parts = [_cyl(r, 0.04, (0, 0.02, 0)), _cyl(0.015, ph, (0, ph / 2, 0))]
    cone = trimesh.creation.cone(radius=rng.uniform(0.15, 0.3), height=sh, sections=16)
    cone.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # apex up (+Y)
    cone.apply_translation((0, ph - sh * 0.3, 0))
    return parts + [cone]


def bottle(rng):
    r, h, nr, nh = rng.uniform(0.1, 0.3), rng.uniform(0.5, 1.2), rng.uniform(0.03, 0.08), rng.uniform(0.1, 0.3)
    return [_cyl(r, h, (0, h / 2, 0), sections=20), _ell((r, r * 0.5, r), (0, h, 0)),
            _cyl(nr, nh, (0, h + nh / 2, 0))]


def mug(rng):
    r, h = rng.uniform(0.2, 0.35), rng.uniform(0.3, 0.6)
    handle = trimesh.creation.annulus(r_min=h * 0.18, r_max=h * 0.28, height=0.05, sections=16)
    handle.apply_translation((r + h * 0.1, h / 2, 0))                                  # handle on the right (+X)
    return [_cyl(r, h, (0, h / 2, 0), sections=20), handle]


def car(rng, truck=False):
    ln, w = rng.uniform(1.6, 2.4), rng.uniform(0.7, 1.0)
    bh, wr = rng.uniform(0.3, 0.5), rng.uniform(0.12, 0.2)
    parts = [_box((w, bh, ln), (0, wr + bh / 2, 0))]
    if truck:   # cargo box at the back, taller than the cab at the front
        cl = ln * rng.uniform(0.55, 0.7)
        parts.append(_box((w, bh * rng.uniform(1.5, 2.5), cl), (0, wr + bh * 1.5, -ln / 2 + cl / 2)))
        parts.append(_box((w * 0.95, bh * 0.9, ln * 0.2), (0, wr + bh * 1.4, ln / 2 - ln * 0.3)))
    else:       # cabin set back from the hood: the hood (front) is long, the trunk short
        cl = ln * rng.uniform(0.4, 0.55)
        parts.append(_box((w * 0.9, bh * 0.8, cl), (0, wr + bh * 1.4, -ln * rng.uniform(0.02, 0.15))))
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(_cyl(wr, 0.1, (sx * w / 2, wr, sz * ln * 0.32), axis="x"))
    return parts


def airplane(rng):
    ln, r, span = rng.uniform(1.5, 2.5), rng.uniform(0.1, 0.2), rng.uniform(1.2, 2.5)
    parts = [_ell((r, r, ln / 2), (0, 0, 0)), _box((span, 0.04, ln * 0.2), (0, 0, ln * 0.05))]
    parts.append(_box((span * 0.35, 0.03, ln * 0.1), (0, 0, -ln * 0.42)))
    parts.append(_box((0.03, ln * 0.18, ln * 0.12), (0, ln * 0.09, -ln * 0.42)))          # tail fin up at the back
    parts += [_cyl(0.02, r * 1.5, (sx * 0.3, -r * 1.2, ln * 0.1)) for sx in (-1, 1)]     # landing gear
    return parts


def quadruped(rng):
    ln, w, bh = rng.uniform(0.8, 1.6), rng.uniform(0.3, 0.5), rng.uniform(0.3, 0.5)
    lh, hr = rng.uniform(0.3, 0.8), rng.uniform(0.12, 0.22)
    y = lh + bh / 2
    parts = [_ell((w / 2, bh / 2, ln / 2), (0, y, 0))]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(_cyl(0.05, lh + 0.05, (sx * w * 0.3, (lh + 0.05) / 2, sz * ln * 0.35)))
    hy, hz = y + bh * rng.uniform(0.4, 1.0), ln / 2 + hr * 0.6
    parts.append(_ell((hr * 0.8, hr, hr * 1.3), (0, hy, hz)))                           # head at the front
    parts.append(_ell((hr * 0.4, hr * 0.4, hr * 0.6), (0, hy - hr * 0.2, hz + hr * 1.2)))  # snout
    parts += [_ell((0.03, hr * 0.4, 0.05), (sx * hr * 0.5, hy + hr, hz - hr * 0.3)) for sx in (-1, 1)]  # ears
    parts.append(_ell((0.06, 0.06, ln * rng.uniform(0.2, 0.4)), (0, y + bh * 0.2, -ln * 0.6)))  # tail
    return parts


def bird(rng):
    bw, bh, bl = rng.uniform(0.4, 0.7), rng.uniform(0.35, 0.6), rng.uniform(0.6, 1.0)
    hr = rng.uniform(0.18, 0.3)
    parts = [_ell((bw / 2, bh / 2, bl / 2), (0, bh / 2, 0))]
    hy, hz = bh + hr * 0.6, bl * 0.3
    parts.append(_ell((hr, hr, hr), (0, hy, hz)))                                       # head above the front
    parts.append(_ell((hr * 0.5, hr * 0.2, hr * 0.7), (0, hy - hr * 0.2, hz + hr)))     # beak
    parts.append(_ell((bw * 0.2, bh * 0.15, bl * 0.2), (0, bh * 0.7, -bl * 0.5)))       # tail up at the back
    return parts


def humanoid(rng):
    sh, hip, leg = rng.uniform(0.35, 0.6), rng.uniform(0.25, 0.4), rng.uniform(0.6, 1.0)
    torso, hr, d = rng.uniform(0.5, 0.8), rng.uniform(0.1, 0.2), rng.uniform(0.15, 0.3)
    parts = [_box((sh, torso, d), (0, leg + torso / 2, 0))]
    parts += [_box((0.1, leg, 0.12), (sx * hip / 3, leg / 2, 0)) for sx in (-1, 1)]
    parts += [_box((0.12, 0.06, 0.25), (sx * hip / 3, 0.03, 0.07)) for sx in (-1, 1)]    # feet point forward
    parts += [_box((0.08, torso * 0.9, 0.08), (sx * (sh / 2 + 0.05), leg + torso * 0.5, 0)) for sx in (-1, 1)]
    parts.append(_ell((hr, hr * 1.2, hr), (0, leg + torso + hr * 1.2, 0)))
    parts.append(_ell((hr * 0.2, hr * 0.3, hr * 0.3), (0, leg + torso + hr * 1.1, hr)))  # nose
    return parts


def glasses(rng):
    lw, lh, gap = rng.uniform(0.4, 0.6), rng.uniform(0.25, 0.4), rng.uniform(0.1, 0.2)
    tl = rng.uniform(1.0, 1.5)
    parts = [_ell((lw / 2, lh / 2, 0.02), (sx * (lw + gap) / 2, 0, 0)) for sx in (-1, 1)]  # lenses in front
    parts.append(_box((gap, 0.03, 0.03), (0, lh * 0.3, 0)))
    parts += [_box((0.03, 0.04, tl), (sx * (lw + gap / 2), lh * 0.3, -tl / 2)) for sx in (-1, 1)]  # temples to -Z
    return parts


def house(rng):
    w, d, h = rng.uniform(0.8, 1.5), rng.uniform(0.8, 1.5), rng.uniform(0.6, 1.0)
    roof = trimesh.creation.extrude_triangulation(
        np.array([[-w / 2 - 0.05, 0], [w / 2 + 0.05, 0], [0, rng.uniform(0.3, 0.7)]]), np.array([[0, 1, 2]]), d + 0.1)
    roof.apply_transform(trimesh.transformations.rotation_matrix(0, [1, 0, 0]))
    roof.apply_translation((0, h, -(d + 0.1) / 2))
    door = _box((w * 0.2, h * 0.5, 0.05), (rng.uniform(-w / 4, w / 4), h * 0.25, d / 2 + 0.02))
    step = _box((w * 0.3, 0.04, 0.15), (door.centroid[0], 0.02, d / 2 + 0.08))
    return [_box((w, h, d), (0, h / 2, 0)), roof, door, step]


def monitor(rng):
    w, h = rng.uniform(0.8, 1.4), rng.uniform(0.5, 0.8)
    sh = rng.uniform(0.15, 0.35)
    return [_box((w, h, 0.05), (0, sh + h / 2, 0)), _box((w * 0.4, h * 0.5, 0.1), (0, sh + h / 2, -0.07)),
            _box((0.06, sh, 0.06), (0, sh / 2, -0.1)), _box((w * 0.4, 0.03, 0.35), (0, 0.015, -0.05))]


def bust(rng):
    bw, bh = rng.uniform(0.3, 0.5), rng.uniform(0.08, 0.2)
    nh, hr = rng.uniform(0.2, 0.5), rng.uniform(0.15, 0.25)
    parts = [_box((bw, bh, bw), (0, bh / 2, 0)), _cyl(0.03, nh, (0, bh + nh / 2, -0.02))]
    parts.append(_ell((hr, hr * 1.25, hr * 1.1), (0, bh + nh + hr, 0)))
    parts.append(_ell((hr * 0.8, hr * 0.35, hr * 0.4), (0, bh + nh + hr * 1.1, hr * 0.9)))  # face/visor at +Z
    return parts


def rabbit(rng):
    br, hr = rng.uniform(0.3, 0.45), rng.uniform(0.15, 0.25)
    parts = [_ell((br * 0.8, br, br * 1.1), (0, br, 0))]                               # sitting body
    hy, hz = br * 1.7, br * 0.6
    parts.append(_ell((hr * 0.8, hr, hr * 1.1), (0, hy, hz)))                           # head at the front
    parts += [_ell((hr * 0.2, hr * rng.uniform(1.0, 2.0), hr * 0.3), (sx * hr * 0.4, hy + hr * 1.5, hz - hr * 0.5))
              for sx in (-1, 1)]                                                        # ears up
    parts += [_ell((0.06, 0.05, 0.15), (sx * br * 0.4, 0.05, br * 0.8)) for sx in (-1, 1)]  # front paws
    return parts


def tree(rng):
    th, tr, fr = rng.uniform(0.5, 1.2), rng.uniform(0.04, 0.1), rng.uniform(0.3, 0.6)
    return [_cyl(tr, th, (0, th / 2, 0)), _ell((fr, fr * rng.uniform(0.8, 1.4), fr), (0, th + fr * 0.6, 0))]


def office_chair(rng):
    """A swivel chair: star base with casters, a column, seat, a back at -Z, optional armrests."""
    r, h = rng.uniform(0.25, 0.35), rng.uniform(0.35, 0.5)
    w, d = rng.uniform(0.4, 0.55), rng.uniform(0.4, 0.5)
    parts = [_cyl(0.03, h, (0, h / 2 + 0.05, 0))]
    n = int(rng.integers(4, 6))
    for i in range(n):
        a = 2 * np.pi * i / n + rng.uniform(0, 0.3)
        arm = _box((0.04, 0.04, r), (0, 0.07, r / 2))
        arm.apply_transform(trimesh.transformations.rotation_matrix(a, [0, 1, 0]))
        parts += [arm, _ell((0.03, 0.03, 0.03), (r * np.sin(a), 0.03, r * np.cos(a)))]
    parts.append(_box((w, 0.07, d), (0, h + 0.08, 0)))
    bh = rng.uniform(0.3, 0.6)
    back = _box((w * 0.9, bh, 0.06), (0, h + 0.12 + bh / 2, 0))
    back.apply_transform(trimesh.transformations.rotation_matrix(-rng.uniform(0, 0.25), [1, 0, 0], (0, h + 0.12, 0)))
    back.apply_translation((0, 0, -d / 2))
    parts.append(back)
    if rng.random() < 0.6:
        for sx in (-1, 1):
            parts.append(_box((0.04, 0.04, d * 0.7), (sx * w / 2, h + 0.3, 0)))
            parts.append(_box((0.03, 0.2, 0.03), (sx * w / 2, h + 0.2, 0)))
    return parts


def round_table(rng):
    """A pedestal table: a round or square top on one column and a foot plate (no front)."""
    r, h = rng.uniform(0.3, 0.8), rng.uniform(0.4, 0.8)
    top = _cyl(r, 0.04, (0, h, 0), sections=24) if rng.random() < 0.7 else _box((2 * r, 0.04, 2 * r), (0, h, 0))
    return [top, _cyl(rng.uniform(0.02, 0.06), h, (0, h / 2, 0)), _cyl(r * rng.uniform(0.3, 0.6), 0.03, (0, 0.015, 0))]


def bench(rng):
    """A bench: a long seat on two slab legs, with a backrest at -Z half of the time."""
    w, d, h = rng.uniform(1.0, 2.0), rng.uniform(0.3, 0.5), rng.uniform(0.35, 0.5)
    parts = [_box((w, 0.05, d), (0, h, 0))] + [_box((0.05, h, d * 0.9), (sx * w * 0.4, h / 2, 0)) for sx in (-1, 1)]
    if rng.random() < 0.5:
        parts.append(_box((w, rng.uniform(0.2, 0.4), 0.04), (0, h + 0.2, -d / 2)))
    return parts


def helmet(rng):
    """A helmet: a dome shell, open at the bottom, with a visor or face opening at the front (+Z)."""
    r = rng.uniform(0.3, 0.45)
    dome = trimesh.creation.icosphere(subdivisions=3)
    dome.vertices *= (r, r * rng.uniform(0.9, 1.2), r * rng.uniform(1.0, 1.2))
    c = dome.triangles_center
    keep = (c[:, 1] > -0.3 * r) & ~((c[:, 2] > 0.5 * r) & (c[:, 1] < 0.3 * r) & (np.abs(c[:, 0]) < 0.6 * r))
    dome.update_faces(keep)
    dome.remove_unreferenced_vertices()
    dome.apply_translation((0, r * 0.3, 0))
    parts = [dome, _box((r * 1.2, r * 0.08, r * 0.4), (0, r * 0.3, r * 1.0))]     # visor / brim at the front
    if rng.random() < 0.5:                                                       # on a stand
        parts += [_cyl(0.03, r, (0, -r * 0.3 - r / 2, 0)), _cyl(r * 0.5, 0.04, (0, -r * 1.3, 0))]
    return parts


def diorama(rng):
    """A scene on a ground plate (a game board, a tray, a diorama): a thin slab with objects standing on it."""
    w, d = rng.uniform(0.8, 2.0, 2)
    t = rng.uniform(0.02, 0.15)
    parts = [_box((w, t, d), (0, t / 2, 0)) if rng.random() < 0.7 else _cyl(min(w, d) / 2, t, (0, t / 2, 0), sections=24)]
    for _ in range(int(rng.integers(1, 12))):
        x, z = rng.uniform(-0.4, 0.4) * w, rng.uniform(-0.4, 0.4) * d
        h, r = rng.uniform(0.05, 0.6), rng.uniform(0.03, 0.2)
        kind = rng.integers(0, 4)
        if kind == 0:
            parts.append(_box((2 * r, h, 2 * r * rng.uniform(0.5, 2)), (x, t + h / 2, z)))
        elif kind == 1:
            parts.append(_cyl(r, h, (x, t + h / 2, z)))
        elif kind == 2:                                                          # a small tree / figure
            parts += [_cyl(r * 0.3, h, (x, t + h / 2, z)), _ell((r, r, r), (x, t + h + r * 0.7, z))]
        else:
            cone = trimesh.creation.cone(radius=r, height=h, sections=12)
            cone.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # apex up
            cone.apply_translation((x, t, z))
            parts.append(cone)
    return parts


def building(rng):
    """A flat-roofed building: stacked storeys with setbacks, a door at the front (+Z), optional roof box."""
    w, d = rng.uniform(0.5, 1.5, 2)
    parts, y = [], 0.0
    for _ in range(int(rng.integers(1, 5))):
        h = rng.uniform(0.2, 0.8)
        parts.append(_box((w, h, d), (0, y + h / 2, 0)))
        parts.append(_box((w * 1.04, 0.03, d * 1.04), (0, y + h, 0)))            # floor slab / cornice
        y += h
        w, d = w * rng.uniform(0.7, 1.0), d * rng.uniform(0.7, 1.0)
    if rng.random() < 0.5:
        parts.append(_box((w * 0.3, 0.15, d * 0.3), (0, y + 0.075, 0)))          # roof machinery
    parts.append(_box((0.2, 0.3, 0.04), (0, 0.15, parts[0].extents[2] / 2 + 0.02)))
    return parts


CATEGORIES = {
    "chair": chair, "sofa": sofa, "table": table, "desk": desk, "shelf": shelf, "cabinet": cabinet,
    "bed": bed, "lamp": lamp, "bottle": bottle, "mug": mug, "car": car,
    "truck": lambda rng: car(rng, truck=True), "airplane": airplane, "quadruped": quadruped,
    "bird": bird, "humanoid": humanoid, "glasses": glasses, "house": house, "monitor": monitor,
    "bust": bust, "tree": tree, "rabbit": rabbit, "office_chair": office_chair, "round_table": round_table,
    "bench": bench, "helmet": helmet, "diorama": diorama, "building": building,
}


CATEGORIES.update(organic.GENERATORS)     # smooth SDF shapes (``organic.py``; make_object meshes them)


def make_object(category: str, rng: np.random.Generator, warp: float = 0.0,
                augment: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """One random object of ``category`` in the canonical frame, normalized to fit [-1, 1].

    ``warp`` > 0 bends it by a random smooth displacement of up to about that amplitude (normalized units),
    subdividing first so that boxes bend too: less primitive-looking shapes with the same up and front.
    ``augment`` applies scan-like nuisances that keep up and front (``augment_mesh``).
    Returns vertices (n, 3) float64 and faces (m, 3) int64 (a concatenation of closed primitives, or one
    marching-cubes surface for the ``organic`` categories).
    """
    if category in organic.GENERATORS:
        v, f = organic.mesh_sdf(*organic.GENERATORS[category](rng))
        mesh = trimesh.Trimesh(v, f, process=False)
    else:
        mesh = trimesh.util.concatenate(CATEGORIES[category](rng))
    if warp > 0:
        mesh = mesh.subdivide_to_size(mesh.extents.max() / 10, max_iter=8)
    v = np.asarray(mesh.vertices, float)
    if warp > 0:
        v = smooth_warp(v, rng, warp)
    f = np.asarray(mesh.faces, np.int64)
    if augment:
        v, f = augment_mesh(v, f, rng)
    return normalized(v), f


def normalized_origin(v: np.ndarray, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(normalized(v), point (3,) moved with it): where a point of v's frame (its file origin) lands."""
    from curation.geometry.normalize import NormalizeConfig, normalize

    vn, center, scale, _ = normalize(v, NormalizeConfig(margin=0.0))
    return vn, (np.asarray(point, float) - center) * scale


def normalized(v: np.ndarray) -> np.ndarray:
    """v (n, 3) float64 with its bbox centre at the origin and its longest half-side 1: the funnel's normalizer
    (``curation.geometry.normalize``) without a margin. Raises Reject("normalize.zero_extent") for a point."""
    from curation.geometry.normalize import NormalizeConfig, normalize

    return normalize(v, NormalizeConfig(margin=0.0))[0]


def smooth_warp(v: np.ndarray, rng: np.random.Generator, warp: float) -> np.ndarray:
    """v (n, 3) bent by a random smooth displacement (a sine of the normalized coordinates per axis) of up to
    ``warp`` times the half-size; up and front are kept."""
    lo, hi = v.min(0), v.max(0)
    u = (v - (lo + hi) / 2) / ((hi - lo).max() / 2)
    w, ph = rng.uniform(1.0, 3.0, (3, 3)), rng.uniform(0, 2 * np.pi, (3, 3))
    amp = rng.uniform(0, warp, 3) * (hi - lo).max() / 2
    return v + amp * np.sin(np.einsum("ij,nj->ni", w, u) + ph[:, 0]).reshape(-1, 3)


def augment_mesh(v: np.ndarray, f: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Nuisances of real assets that keep the pose: a mild per-axis stretch (0.8-1.25), and each with
    probability 0.3, surface noise (a random displacement of 0.3-1.5% of the size per vertex) and an open
    bottom (the faces lying entirely in the lowest 1-4% of the height removed, like a scan of an object on a
    turntable). v (n, 3) canonical vertices, f (m, 3); returns new arrays."""
    v = v * rng.uniform(0.8, 1.25, 3)
    size = np.ptp(v, axis=0).max()
    if rng.random() < 0.3:
        v = v + rng.normal(size=v.shape) * size * rng.uniform(0.003, 0.015)
    if rng.random() < 0.3:
        f = open_bottom(v, f, rng.uniform(0.01, 0.04))
    return v, f


def open_bottom(v: np.ndarray, f: np.ndarray, fraction: float) -> np.ndarray:
    """The faces (k, 3) of a canonical (+Y up) mesh left when those lying entirely in the lowest ``fraction`` of its
    height are removed, as a turntable scan leaves its base open; all of them when that would not leave more than
    half."""
    y = v[:, 1]
    keep = ~(y[f] < y.min() + np.ptp(y) * fraction).all(axis=1)
    return f[keep] if keep.sum() > 0.5 * len(f) else f
