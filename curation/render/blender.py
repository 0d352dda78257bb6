"""Optional Blender Cycles render backend, run in a separate Python that has ``bpy``.

The ``bpy`` wheel pins its own numpy (1.26 for Blender 4.x) and Python version, so it
cannot live in the project's environment. Install it in its own venv, for example
``python3.11 -m venv /opt/bpy && /opt/bpy/bin/pip install bpy==4.2.0``, and set
``render.backend=blender render.blender_python=/opt/bpy/bin/python``.

Protocol: the parent writes the scene to ``scene.npz`` in a temporary folder and runs
``<blender_python> blender_backend.py scene.npz OUTDIR``; this file, run as a script,
builds the mesh, materials (base color factor times base-color texture), cameras and
a sun + headlight rig in ``bpy``, renders every view with Cycles (CPU, transparent
film) to ``OUTDIR/view_XXX.png``, and the parent reads them back as RGBA arrays.
Only numpy and bpy are used on the Blender side: nothing from this package.

Not exercised by the test suite (no bpy in CI); the parent side's error paths are.
"""

import os
import subprocess
import sys
import tempfile

import numpy as np

# --- parent side (the project's python) --------------------------------------


def render_blender(vertices, faces, cam2world, fov_deg, resolution, asset, cfg) -> np.ndarray:
    """Same contract as ``render.render_views``: (V, H, W, 4) uint8 RGBA; raises ConfigError without bpy."""
    from PIL import Image

    from curation.errors import ConfigError
    py = cfg.blender_python
    if not py or not os.path.isfile(py):
        raise ConfigError(f"render.backend=blender needs render.blender_python set to a python with bpy installed "
                          f"(got {py!r}); for example: python3.11 -m venv /opt/bpy && /opt/bpy/bin/pip install "
                          f"bpy==4.2.0, then --set render.blender_python=/opt/bpy/bin/python")
    with tempfile.TemporaryDirectory(prefix="curation-blender-") as tmp:
        _write_scene(os.path.join(tmp, "scene.npz"), vertices, faces, cam2world, fov_deg, resolution, asset, cfg)
        proc = subprocess.run([py, os.path.abspath(__file__), os.path.join(tmp, "scene.npz"), tmp],
                              capture_output=True, text=True, timeout=600)
        if proc.returncode != 0:
            raise RuntimeError(f"blender backend failed (rc={proc.returncode}): {proc.stderr[-2000:]}")
        views = [np.asarray(Image.open(os.path.join(tmp, f"view_{i:03d}.png")).convert("RGBA"))
                 for i in range(len(cam2world))]
    return np.stack(views).astype(np.uint8)


def _write_scene(path, vertices, faces, cam2world, fov_deg, resolution, asset, cfg) -> None:
    data = {"vertices": np.asarray(vertices, np.float64), "faces": np.asarray(faces, np.int64),
            "cam2world": np.asarray(cam2world, np.float64), "fov_deg": np.float64(fov_deg),
            "resolution": np.int64(resolution), "samples": np.int64(cfg.blender_samples),
            "smooth": np.bool_(cfg.smooth_normals)}
    if asset is not None and asset.materials:
        data["base_colors"] = np.stack([np.asarray(m.base_color, np.float32).reshape(-1)[:4] for m in asset.materials])
        if asset.face_material is not None:
            data["face_material"] = np.asarray(asset.face_material, np.int64)
        if asset.face_uv is not None and cfg.textures:
            data["face_uv"] = np.asarray(asset.face_uv, np.float32)
            for i, m in enumerate(asset.materials):
                if m.texture is not None:
                    data[f"texture_{i}"] = np.asarray(m.texture, np.uint8)
    np.savez(path, **data)


# --- blender side (runs under the bpy python) -----------------------------------


def _bl_material(bpy, name, color, texture):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = tuple(float(c) for c in color)
    if texture is not None:
        h, w = texture.shape[:2]
        rgba = texture if texture.shape[-1] == 4 else np.concatenate([texture, np.full((h, w, 1), 255, np.uint8)], -1)
        img = bpy.data.images.new(name + "_tex", w, h, alpha=True)
        img.pixels.foreach_set((rgba[::-1].astype(np.float32) / 255.0).ravel())  # blender rows go bottom-up
        node = mat.node_tree.nodes.new("ShaderNodeTexImage")
        node.image = img
        mix = mat.node_tree.nodes.new("ShaderNodeMix")
        mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
        mix.inputs["Factor"].default_value = 1.0
        mix.inputs[6].default_value = tuple(float(c) for c in color)
        mat.node_tree.links.new(node.outputs["Color"], mix.inputs[7])
        mat.node_tree.links.new(mix.outputs[2], bsdf.inputs["Base Color"])
    return mat


def _bl_mesh(bpy, d):
    mesh = bpy.data.meshes.new("object")
    mesh.from_pydata(d["vertices"].tolist(), [], d["faces"].tolist())
    if "face_uv" in d:
        layer = mesh.uv_layers.new(name="uv")
        uv = d["face_uv"].reshape(-1, 2).copy()
        uv[:, 1] = 1.0 - uv[:, 1]                                            # glTF v-down -> blender v-up
        layer.data.foreach_set("uv", uv.ravel())
    colors = d["base_colors"] if "base_colors" in d else np.array([[0.8, 0.8, 0.8, 1.0]])
    for i, c in enumerate(colors):
        mesh.materials.append(_bl_material(bpy, f"mat{i}", c, d.get(f"texture_{i}")))
    if "face_material" in d:
        mesh.polygons.foreach_set("material_index", d["face_material"].astype(np.int32))
    mesh.polygons.foreach_set("use_smooth", np.full(len(d["faces"]), bool(d["smooth"])))
    obj = bpy.data.objects.new("object", mesh)
    bpy.context.scene.collection.objects.link(obj)


def _bl_render(npz_path, out_dir):
    import bpy
    from mathutils import Matrix
    d = dict(np.load(npz_path))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device, scene.cycles.samples = "CPU", int(d["samples"])
    scene.render.film_transparent = True
    scene.render.resolution_x = scene.render.resolution_y = int(d["resolution"])
    scene.render.image_settings.file_format, scene.render.image_settings.color_mode = "PNG", "RGBA"
    scene.world = bpy.data.worlds.new("world")
    scene.world.color = (0.35, 0.35, 0.35)
    _bl_mesh(bpy, d)
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy = 3.0
    scene.collection.objects.link(sun)
    cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    cam.data.angle = float(np.radians(d["fov_deg"]))
    scene.collection.objects.link(cam)
    scene.camera = cam
    flip = np.diag([1.0, -1.0, -1.0, 1.0])                                   # OpenCV -> Blender camera axes
    for i, m in enumerate(d["cam2world"]):
        cam.matrix_world = Matrix([list(r) for r in (m @ flip)])
        sun.matrix_world = cam.matrix_world                                   # headlight-style key light
        scene.render.filepath = os.path.join(out_dir, f"view_{i:03d}.png")
        bpy.ops.render.render(write_still=True)


if __name__ == "__main__":
    _bl_render(sys.argv[1], sys.argv[2])
