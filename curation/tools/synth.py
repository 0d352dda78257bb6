"""Write a small generated sample corpus: object-like meshes in mixed formats plus broken cases.

``write_sample_corpus`` builds about fifteen meshes in code (table, chair, car, lamp, mug,
capsule, sphere, torus, crate...), each in a canonical pose (+Y up, +Z front, metres,
resting on y = 0 where it stands on the ground), and the cases a curation funnel has to
sort out: holes, an open sheet, inverted normals, a point cloud, a corrupt file, a
multi-node glTF scene with transforms and instancing. Small (<= 20K faces each) so the
whole funnel runs over it in a couple of minutes; deterministic for a seed (the seed
jitters proportions by a few percent). ``curate synth --output DIR`` calls it.
"""

import json
import os

import numpy as np

LICENSE = "CC0-1.0"
_Z_TO_Y = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)  # +Z axis -> +Y


def write_sample_corpus(out_dir: str, seed: int = 0) -> list[dict]:
    """Write the sample meshes and ``manifest.jsonl`` into ``out_dir`` (created if needed).

    Returns one dict per file: ``uri`` (absolute path), ``uid`` (``synth-<name>``, or None for
    two files so ids fall back to the content hash), ``license`` ("CC0-1.0"), ``expect``
    ("loads" or the ``load.*`` reason code the loader must give), ``case`` (what it
    exercises), ``faces`` (triangles the loader must return, 0 when rejected), ``format``.
    ``manifest.jsonl`` holds the columns uri, uid, license.
    """
    import trimesh  # heavy import kept out of module import time

    os.makedirs(out_dir, exist_ok=True)
    rng = np.random.default_rng(seed)
    entries = []
    for name, build in _BUILDERS:
        path = os.path.join(os.path.abspath(out_dir), name)
        case, expect, faces = build(trimesh, path, _Jitter(rng))
        entries.append({"uri": path, "uid": None if name in _NO_UID else "synth-" + name.split(".")[0],
                        "license": LICENSE, "expect": expect, "case": case, "faces": int(faces),
                        "format": name.rsplit(".", 1)[1]})
    with open(os.path.join(out_dir, "manifest.jsonl"), "w") as fh:
        for e in entries:
            fh.write(json.dumps({k: e[k] for k in ("uri", "uid", "license")}) + "\n")
    return entries


class _Jitter:
    """``j()`` is a proportion factor in [0.95, 1.05]; ``j.rng`` the generator it draws from."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def __call__(self) -> float:
        return float(self.rng.uniform(0.95, 1.05))


# --- primitives (trimesh.Trimesh, canonical frame) ----------------------------

def _box(tm, extents, center):
    return tm.creation.box(extents=extents, transform=tm.transformations.translation_matrix(center))


def _cylinder(tm, radius, height, center, axis="y", sections=32):
    """Closed cylinder along ``axis`` ("x", "y" or "z") centred at ``center``."""
    rot = {"z": np.eye(4), "y": _Z_TO_Y, "x": tm.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])}[axis]
    transform = tm.transformations.translation_matrix(center) @ rot
    return tm.creation.cylinder(radius=radius, height=height, sections=sections, transform=transform)


def _revolve(tm, profile, sections=48, center=(0.0, 0.0, 0.0)):
    """Surface of revolution around +Y of a (radius, height) polyline; closed when it starts and ends on the axis."""
    transform = tm.transformations.translation_matrix(center) @ _Z_TO_Y
    return tm.creation.revolve(np.asarray(profile, float), sections=sections, transform=transform)


def _concat(tm, parts):
    return tm.util.concatenate(parts)


# --- the sample objects: each writes its file, returns (case, expect, faces) ---

def _sphere(tm, path, j):
    mesh = tm.creation.icosphere(subdivisions=4, radius=0.5 * j())
    mesh.apply_translation([0, mesh.bounds[1, 1], 0])
    mesh.export(path, encoding="binary")
    return "closed", "loads", len(mesh.faces)


def _crate(tm, path, j):
    """Textured box (checker base-color texture, per-face UVs) in a glb."""
    from PIL import Image

    size = 0.6 * j()
    mesh = _box(tm, [size] * 3, [0, size / 2, 0])
    mesh.unmerge_vertices()                                # corner k of face f is vertex 3 f + k
    axis = np.repeat(np.abs(mesh.face_normals).argmax(axis=1), 3)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]        # project each side on its own plane
    uv = np.take_along_axis((mesh.vertices - mesh.bounds[0]) / size, keep, axis=1)
    square = (np.indices((64, 64)) // 8).sum(axis=0) % 2        # 8 x 8 checkerboard
    image = Image.fromarray(np.where(square[..., None], [200, 140, 60], [90, 60, 30]).astype(np.uint8))
    mesh.visual = tm.visual.TextureVisuals(uv=uv.astype(float), image=image)
    mesh.export(path)
    return "closed_textured", "loads", len(mesh.faces)


def _torus(tm, path, j):
    """A ring lying flat on the ground (axis +Y)."""
    mesh = tm.creation.torus(0.4 * j(), 0.12, major_sections=48, minor_sections=24, transform=_Z_TO_Y)
    mesh.apply_translation([0, 0.12, 0])
    mesh.export(path)
    return "closed_genus1", "loads", len(mesh.faces)


def _capsule(tm, path, j):
    """A pill standing upright."""
    mesh = tm.creation.capsule(height=0.6 * j(), radius=0.2, count=[24, 24], transform=_Z_TO_Y)
    mesh.apply_translation([0, -mesh.bounds[0, 1], 0])
    mesh.export(path)
    return "closed", "loads", len(mesh.faces)


def _mug(tm, path, j):
    """Thick-walled mug, open at the top (a closed solid with a cavity), with a torus handle."""
    r, h, t = 0.4, 0.9 * j(), 0.05
    body = _revolve(tm, [[0, 0], [r, 0], [r, h], [r - t, h], [r - t, t], [0, t], [0, 0]], sections=64)
    handle = tm.creation.torus(0.22, 0.04, major_sections=32, minor_sections=12)
    handle.apply_translation([r + 0.1, h / 2, 0])         # ring in the XY plane, beside the +X wall
    mesh = _concat(tm, [body, handle])
    mesh.export(path)
    return "multi_part_open_mouth", "loads", len(mesh.faces)


def _perforated_box(tm, path, j):
    """A subdivided box with rectangular windows cut through two of its sides (holes)."""
    mesh = _box(tm, [0.8 * j(), 0.5, 0.5], [0, 0.25, 0]).subdivide().subdivide().subdivide()
    c = mesh.triangles_center
    window = ((np.abs(c[:, 2]) > 0.249) & (np.abs(c[:, 0]) < 0.2) & (np.abs(c[:, 1] - 0.25) < 0.12)) \
        | ((c[:, 0] > mesh.bounds[1, 0] - 1e-3) & (np.abs(c[:, 1] - 0.25) < 0.1) & (np.abs(c[:, 2]) < 0.1))
    mesh.update_faces(~window)
    mesh.export(path)
    return "holes", "loads", len(mesh.faces)


def _sheet(tm, path, j):
    """An open, gently waving banner facing +Z (a single-sided sheet with zero thickness)."""
    n = 40
    x, y = np.meshgrid(np.linspace(-0.5, 0.5, n + 1) * j(), np.linspace(0.0, 0.7, n + 1), indexing="xy")
    z = 0.05 * np.sin(2 * np.pi * x / 0.6)
    verts = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    i = np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]
    a, b, c, d = i.ravel(), i.ravel() + 1, i.ravel() + n + 1, i.ravel() + n + 2
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])  # normals +Z
    tm.Trimesh(verts, faces, process=False).export(path)
    return "open_sheet", "loads", len(faces)


def _table_scene(tm, path, j):
    """Table as a glTF scene: a top node and one leg mesh instanced by four translated nodes."""
    w, d, h = 1.2 * j(), 0.8, 0.75
    scene = tm.Scene()
    top = _box(tm, [w, 0.05, d], [0, 0, 0])
    leg = _box(tm, [0.05, h - 0.05, 0.05], [0, 0, 0])
    scene.add_geometry(top, node_name="top", geom_name="top",
                       transform=tm.transformations.translation_matrix([0, h - 0.025, 0]))
    for k, (sx, sz) in enumerate([(-1, -1), (1, -1), (-1, 1), (1, 1)]):
        pos = [sx * (w / 2 - 0.06), (h - 0.05) / 2, sz * (d / 2 - 0.06)]
        scene.add_geometry(leg, node_name=f"leg{k}", geom_name="leg",
                           transform=tm.transformations.translation_matrix(pos))
    scene.export(path)
    return "multi_part_scene", "loads", len(top.faces) + 4 * len(leg.faces)


def _chair_scene(tm, path, j):
    """Chair as a nested glTF hierarchy: a scaled root, a seat, a tilted back (behind, -Z), legs."""
    T = tm.transformations
    s = 0.5 * j()
    scene = tm.Scene()
    scene.add_geometry(_box(tm, [0.9, 0.08, 0.9], [0, 0, 0]), node_name="seat", geom_name="seat",
                       transform=T.scale_matrix(s) @ T.translation_matrix([0, 0.9, 0]))
    back = T.translation_matrix([0, 0.5, -0.42]) @ T.rotation_matrix(-0.15, [1, 0, 0])
    scene.add_geometry(_box(tm, [0.9, 0.9, 0.06], [0, 0, 0]), node_name="back", geom_name="back",
                       parent_node_name="seat", transform=back)
    leg = _cylinder(tm, 0.04, 0.9, [0, 0, 0], sections=16)
    for k, (sx, sz) in enumerate([(-1, -1), (1, -1), (-1, 1), (1, 1)]):
        scene.add_geometry(leg, node_name=f"leg{k}", geom_name="leg", parent_node_name="seat",
                           transform=T.translation_matrix([sx * 0.4, -0.45, sz * 0.4]))
    scene.export(path)
    return "multi_part_scene_nested", "loads", 24 + 4 * len(leg.faces)


def _car(tm, path, j):
    """Car: a body and a cabin (overlapping boxes, cabin toward the rear -Z) and four wheels."""
    length = 1.8 * j()
    parts = [_box(tm, [0.8, 0.35, length], [0, 0.35, 0]),
             _box(tm, [0.7, 0.3, length * 0.45], [0, 0.65, -length * 0.1])]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(_cylinder(tm, 0.18, 0.12, [sx * 0.42, 0.18, sz * length * 0.32], axis="x"))
    mesh = _concat(tm, parts)
    mesh.export(path)
    return "multi_part", "loads", len(mesh.faces)


def _lamp(tm, path, j):
    """Desk lamp: base disc, pole, and an open lampshade (a frustum with both ends open)."""
    h = 0.6 * j()
    base = _cylinder(tm, 0.15, 0.03, [0, 0.015, 0], sections=48)
    pole = _cylinder(tm, 0.015, h, [0, 0.03 + h / 2, 0], sections=16)
    shade = _revolve(tm, [[0.2, 0.0], [0.1, 0.22]], sections=48, center=(0, h - 0.05, 0))
    mesh = _concat(tm, [base, pole, shade])
    mesh.export(path)
    return "multi_part_open", "loads", len(mesh.faces)


def _inverted_vase(tm, path, j):
    """A closed vase whose every face is wound inward (negative volume)."""
    profile = [[0, 0], [0.15, 0], [0.25, 0.2], [0.12, 0.5 * j()], [0.1, 0.6], [0, 0.6], [0, 0]]
    mesh = _revolve(tm, profile, sections=48)
    mesh.invert()
    mesh.export(path, encoding="ascii")
    return "inverted_normals", "loads", len(mesh.faces)


def _bowl_stl(tm, path, j):
    """A thin-walled bowl in ASCII STL (a thin, closed shell)."""
    h = 0.25 * j()
    profile = [[0, 0], [0.3, 0.02], [0.45, h], [0.44, h], [0.29, 0.03], [0, 0.01], [0, 0]]
    mesh = _revolve(tm, profile, sections=64)
    mesh.export(path, file_type="stl_ascii")
    return "thin_shell", "loads", len(mesh.faces)


def _point_cloud(tm, path, j):
    """Points sampled on a capsule surface, no faces: the loader must reject it."""
    points = tm.creation.capsule(height=0.6, radius=0.2, transform=_Z_TO_Y).sample(3000, seed=j.rng)
    tm.PointCloud(points).export(path, encoding="binary")
    return "point_cloud", "load.no_triangles", 0


def _corrupt(tm, path, j):
    """A binary STL whose triangle records stop half way: the loader must say corrupt."""
    data = tm.creation.icosphere(2).export(file_type="stl")
    with open(path, "wb") as fh:
        fh.write(data[: len(data) // 2])
    return "corrupt", "load.corrupt", 0


_BUILDERS = [("sphere.ply", _sphere), ("crate.glb", _crate), ("torus.off", _torus),
             ("capsule.obj", _capsule), ("mug.obj", _mug), ("perforated_box.stl", _perforated_box),
             ("banner.obj", _sheet), ("table.glb", _table_scene), ("chair.glb", _chair_scene),
             ("car.obj", _car), ("lamp.off", _lamp), ("inverted_vase.ply", _inverted_vase),
             ("bowl.stl", _bowl_stl), ("points.ply", _point_cloud), ("truncated.stl", _corrupt)]
_NO_UID = ("torus.off", "bowl.stl")
