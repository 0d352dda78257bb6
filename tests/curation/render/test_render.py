"""Renderer: camera conventions, silhouettes, texture orientation, grids, backend errors."""

import io

import numpy as np
import pytest
import trimesh
from PIL import Image

from curation.errors import ConfigError
from curation.render import (RenderConfig, condition_cameras, encode_png, grid_image, look_at, orbit_cameras,
                                  render_views)
from curation.io.asset import Asset, Material


def _is_rotation(r):
    return np.allclose(r @ r.T, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(r), 1.0)


def test_look_at_opencv_axes():
    m = look_at([0.0, 0.0, 4.0])
    assert np.allclose(m[:3, 0], [1, 0, 0])      # x right
    assert np.allclose(m[:3, 1], [0, -1, 0])     # y down
    assert np.allclose(m[:3, 2], [0, 0, -1])     # z forward, towards the origin
    assert _is_rotation(look_at([0.0, 3.0, 0.0])[:3, :3])   # straight down: no NaN


def test_condition_cameras_layout_and_determinism():
    cams = condition_cameras(16, seed=3, distance=4.0)
    assert cams.shape == (16, 4, 4)
    assert np.allclose(cams, condition_cameras(16, seed=3, distance=4.0))
    assert not np.allclose(cams, condition_cameras(16, seed=4, distance=4.0))
    eyes = cams[:, :3, 3]
    assert np.allclose(np.linalg.norm(eyes, axis=1), 4.0)
    assert np.allclose(eyes[0], [0, 0, 4.0])
    for m in cams:
        assert _is_rotation(m[:3, :3])
        assert np.allclose(m[:3, 2], -m[:3, 3] / np.linalg.norm(m[:3, 3]))   # looks at the origin
    front = eyes[:8] / 4.0
    assert (front[:, 2] > np.cos(np.radians(25))).all()                        # near-frontal
    assert (cams[:8, 1, 1] < 0).all()                                         # camera y points down the world Y


def test_sphere_silhouette_and_transparent_background():
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.8)
    img = render_views(m.vertices, m.faces, orbit_cameras(4, distance=4.0), fov_deg=40.0, resolution=128)
    assert img.shape == (4, 128, 128, 4) and img.dtype == np.uint8
    assert set(np.unique(img[..., 3])) == {0, 255}
    assert (img[:, 0, 0] == 0).all()
    # projected disk radius (pixels) of a sphere of radius r at distance d
    f = 64 / np.tan(np.radians(20))
    r_px = f * np.tan(np.arcsin(0.8 / 4.0))
    frac = (img[..., 3] > 0).mean(axis=(1, 2))
    assert np.allclose(frac, np.pi * r_px ** 2 / 128 ** 2, rtol=0.05)
    assert img[0, 64, 64, :3].mean() > 100                                   # centre is lit


def _textured_quad():
    """A quad in the z=0 plane facing +Z; its texture: top half red, bottom half blue, left 8 columns green."""
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv_of = {0: (0, 1), 1: (1, 1), 2: (1, 0), 3: (0, 0)}                        # glTF: v = 0 is the top row
    face_uv = np.array([[uv_of[i] for i in tri] for tri in f], np.float32)
    tex = np.zeros((64, 64, 4), np.uint8)
    tex[..., 3] = 255
    tex[:32, :, 0] = 255
    tex[32:, :, 2] = 255
    tex[:, :8] = (0, 255, 0, 255)
    asset = Asset(v, f, face_uv=face_uv, face_material=np.zeros(2, np.int32),
                  materials=[Material(base_color=np.ones(4, np.float32), texture=tex)])
    return v, f, asset


def test_texture_orientation_front_view():
    v, f, asset = _textured_quad()
    img = render_views(v, f, look_at([0, 0, 4.0])[None], 40.0, 96, asset=asset)[0]
    top, bottom, left = img[30, 48, :3], img[66, 48, :3], img[48, 19, :3]
    assert top[0] > 100 and top[2] < 30          # red on top: not upside down
    assert bottom[2] > 100 and bottom[0] < 30
    assert left[1] > 100 and left[0] < 30        # green on the left: not mirrored


def test_base_color_without_texture_and_no_asset():
    v, f, asset = _textured_quad()
    asset.materials = [Material(base_color=np.array([0.0, 1.0, 0.0, 1.0], np.float32))]
    img = render_views(v, f, look_at([0, 0, 4.0])[None], 40.0, 64, asset=asset)[0]
    px = img[32, 32, :3]
    assert px[1] > 150 and px[0] == 0 and px[2] == 0
    gray = render_views(v, f, look_at([0, 0, 4.0])[None], 40.0, 64)[0, 32, 32, :3]
    assert gray[0] == gray[1] == gray[2] > 100


def test_empty_mesh_renders_transparent():
    img = render_views(np.zeros((0, 3)), np.zeros((0, 3), int), orbit_cameras(2), 40.0, 32)
    assert img.shape == (2, 32, 32, 4) and not img.any()


def test_grid_and_png():
    m = trimesh.creation.box()
    img = render_views(m.vertices, m.faces, orbit_cameras(4), 40.0, 64)
    grid = Image.open(io.BytesIO(grid_image(img, ["front", "right", "back", "left"])))
    assert grid.size == (128, 128) and grid.mode == "RGB"
    one = Image.open(io.BytesIO(encode_png(img[0])))
    assert one.mode == "RGBA" and np.array_equal(np.asarray(one), img[0])


def test_bad_backend_and_missing_blender_python():
    m = trimesh.creation.box()
    with pytest.raises(ConfigError, match="backend"):
        render_views(m.vertices, m.faces, orbit_cameras(1), cfg=RenderConfig(backend="pov"))
    with pytest.raises(ConfigError, match="blender_python"):
        render_views(m.vertices, m.faces, orbit_cameras(1), cfg=RenderConfig(backend="blender"))
