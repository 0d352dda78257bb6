"""Headless CPU renders of a mesh: shaded, base-color textured, transparent background.

The default backend casts one ray per pixel with Open3D's Embree ``RaycastingScene``
and shades the hits in numpy: Lambert from a headlight plus a fixed key light and a
little ambient, times the base color (the material's factor, times its texture where
the asset has UVs). Blender Cycles is an optional higher-quality backend that runs in
a separate Python (see ``curation/render/blender.py`` and ``render.blender_python``).

Cameras follow the OpenCV convention: ``cam2world`` (4, 4) maps camera coordinates
(x right, y down, z forward, the camera looking along +z) to the world (the
normalized object frame: +Y up, +Z front). Square images, pinhole, ``fov_deg``
the full field of view.
"""

import dataclasses
import io

import numpy as np

from curation import constants as C
from curation.errors import ConfigError
from curation.geometry.distance import mesh_scene, tensor
from curation.io.asset import Asset


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    enabled: bool = True
    n_views: int = 16                 # condition views per object (8 near-frontal + 8 random)
    resolution: int = 256             # square image side, pixels
    fov_deg: float = 40.0             # full field of view
    distance: float = 4.0             # camera distance to the origin, normalized-frame units
    seed: int = 0                     # camera jitter / random views (mixed with the object id by the stage)
    backend: str = "open3d"           # "open3d" (CPU raycaster) | "blender" (Cycles, separate python)
    blender_python: str = ""          # a python with `bpy` installed (backend="blender" only)
    blender_samples: int = 32         # Cycles samples per pixel
    smooth_normals: bool = True       # interpolate vertex normals (kept flat across creases)
    textures: bool = True             # use base-color textures where the asset has them
    threads: int = 1                  # raycasting threads (0 = all cores)


# --- cameras ---------------------------------------------------------------

def look_at(eye: np.ndarray, target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """cam2world (4, 4) float64 for a camera at ``eye`` looking at ``target``, OpenCV axes."""
    eye, target, up = (np.asarray(a, np.float64) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    if abs(np.dot(z, up)) > 1.0 - C.RENDER_UP_PARALLEL_EPS:  # looking straight up or down
        up = np.array([0.0, 0.0, -1.0]) if z[1] < 0 else np.array([0.0, 0.0, 1.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def _spherical(azimuth_deg, elevation_deg, distance) -> np.ndarray:
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    return distance * np.stack([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)], -1)


def condition_cameras(n_views: int = 16, seed: int = 0, distance: float = 4.0) -> np.ndarray:
    """cam2world (n_views, 4, 4) float64 looking at the origin, OpenCV axes.

    The first half are near-frontal: around the +Z front with +Y up, the first one
    exactly frontal, the others jittered by up to ``RENDER_FRONT_JITTER_DEG`` in
    azimuth and elevation. The second half are uniformly random on the sphere of
    radius ``distance``. Deterministic for a given ``seed``.
    """
    rng = np.random.default_rng(seed)
    n_front = (n_views + 1) // 2
    jitter = rng.uniform(-C.RENDER_FRONT_JITTER_DEG, C.RENDER_FRONT_JITTER_DEG, size=(n_front, 2))
    jitter[0] = 0.0
    eyes = [_spherical(a, e, distance) for a, e in jitter]
    dirs = rng.normal(size=(n_views - n_front, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    eyes += [distance * d for d in dirs]
    return np.stack([look_at(e) for e in eyes]) if eyes else np.zeros((0, 4, 4))


def orbit_cameras(n_views: int = 4, elevation_deg: float = 20.0, distance: float = 4.0) -> np.ndarray:
    """cam2world (n_views, 4, 4): an even turn around +Y starting at the front (+Z), for grids."""
    az = np.arange(n_views) * 360.0 / max(n_views, 1)
    return np.stack([look_at(_spherical(a, elevation_deg, distance)) for a in az])


def camera_rays(cam2world: np.ndarray, fov_deg: float, resolution: int) -> np.ndarray:
    """Rays (V, H, W, 6) float32 [origin, unit direction] through pixel centres, world frame."""
    half = np.tan(np.radians(fov_deg) / 2.0)
    px = (np.arange(resolution, dtype=np.float64) + 0.5) / resolution * 2.0 - 1.0
    gx, gy = np.meshgrid(px * half, px * half)                # x right, y down (row index)
    d_cam = np.stack([gx, gy, np.ones_like(gx)], -1)
    d_cam /= np.linalg.norm(d_cam, axis=-1, keepdims=True)
    rot = cam2world[:, :3, :3].astype(np.float32)
    n_views = len(cam2world)
    rays = np.empty((n_views, resolution * resolution, 6), np.float32)
    rays[:, :, :3] = cam2world[:, None, :3, 3]
    rays[:, :, 3:] = d_cam.reshape(1, -1, 3).astype(np.float32) @ rot.transpose(0, 2, 1)
    return rays.reshape(n_views, resolution, resolution, 6)


# --- shading ---------------------------------------------------------------

def _vertex_normals(vertices: np.ndarray, faces: np.ndarray, face_n: np.ndarray, area2: np.ndarray) -> np.ndarray:
    acc = np.zeros((len(vertices), 3))
    weighted = face_n * area2[:, None]
    for k in range(3):
        for a in range(3):
            acc[:, a] += np.bincount(faces[:, k], weighted[:, a], minlength=len(vertices))
    return acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), C.RENDER_NORMAL_EPS)


def _face_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    return n / np.maximum(area2, C.RENDER_NORMAL_EPS)[:, None], area2


def _hit_normals(prim, bary, faces, face_n, vert_n) -> np.ndarray:
    """Unit normals (k, 3) at the hits: interpolated vertex normals, the face normal across creases."""
    fn = face_n[prim]
    if vert_n is None:
        return fn
    w = np.concatenate([1.0 - bary.sum(1, keepdims=True), bary], 1)
    vn = vert_n[faces[prim]]
    n = w[:, 0:1] * vn[:, 0] + w[:, 1:2] * vn[:, 1] + w[:, 2:3] * vn[:, 2]
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), C.RENDER_NORMAL_EPS)
    crease = (n * fn).sum(1) < C.RENDER_CREASE_COS
    n[crease] = fn[crease]
    return n


def key_light_dirs(cam2world: np.ndarray) -> np.ndarray:
    """Unit directions (V, 3) towards each camera's key light (fixed in camera axes), world frame."""
    key_cam = np.array(C.RENDER_KEY_LIGHT_CAM) / np.linalg.norm(C.RENDER_KEY_LIGHT_CAM)
    return cam2world[:, :3, :3] @ key_cam


def _lighting(normals: np.ndarray, view_dirs: np.ndarray, key_dir: np.ndarray) -> np.ndarray:
    """Intensity (k,) float: ambient + headlight + a key light fixed above-left of each camera."""
    facing = (normals * view_dirs).sum(1)
    n = normals * np.where(facing > 0, -1.0, 1.0)[:, None]                # two-sided
    head = np.abs(facing)
    key = np.clip((n * key_dir).sum(1), 0.0, 1.0)
    return C.RENDER_AMBIENT + C.RENDER_HEADLIGHT * head + C.RENDER_KEY_LIGHT * key


def _sample_texture(tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear, repeat-wrapped lookup: tex (H, W, C) uint8, uv (k, 2) glTF convention (v down) -> (k, 3) [0, 1]."""
    h, w = tex.shape[:2]
    x = uv[:, 0] * w - 0.5
    y = uv[:, 1] * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(np.int64) % w, y0.astype(np.int64) % h
    x1, y1 = (x0 + 1) % w, (y0 + 1) % h
    t = tex[..., :3].astype(np.float32) / 255.0 if tex.ndim == 3 else np.repeat(tex[..., None], 3, -1) / 255.0
    top = t[y0, x0] * (1 - fx) + t[y0, x1] * fx
    bottom = t[y1, x0] * (1 - fx) + t[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def _albedo(prim: np.ndarray, bary: np.ndarray, asset: Asset | None, use_textures: bool) -> np.ndarray:
    """Base color (k, 3) float in [0, 1] at the hits."""
    col = np.full((len(prim), 3), C.RENDER_DEFAULT_GRAY, np.float32)
    if asset is None or not asset.materials:
        return col
    mat_of = asset.face_material[prim] if asset.face_material is not None else np.zeros(len(prim), np.int64)
    for mi, mat in enumerate(asset.materials):
        sel = np.nonzero(mat_of == mi)[0]
        if len(sel) == 0:
            continue
        base = np.asarray(mat.base_color, np.float32).reshape(-1)[:3]
        if use_textures and mat.texture is not None and asset.face_uv is not None:
            w = np.concatenate([1.0 - bary[sel].sum(1, keepdims=True), bary[sel]], 1)
            fuv = asset.face_uv[prim[sel]].astype(np.float64)
            uv = w[:, 0:1] * fuv[:, 0] + w[:, 1:2] * fuv[:, 1] + w[:, 2:3] * fuv[:, 2]
            col[sel] = _sample_texture(mat.texture, uv) * base
        else:
            col[sel] = base
    return col


# --- render ----------------------------------------------------------------

def render_views(vertices: np.ndarray, faces: np.ndarray, cam2world: np.ndarray, fov_deg: float = 40.0,
                 resolution: int = 256, asset: Asset | None = None, cfg: RenderConfig = RenderConfig()) -> np.ndarray:
    """Render V views of a mesh: (V, H, W, 4) uint8 RGBA, alpha 0 where no surface is hit.

    vertices: (n, 3) float, the frame the cameras live in (normally the normalized frame);
    faces: (m, 3) int; cam2world: (V, 4, 4) OpenCV camera-to-world; fov_deg: full field of
    view; resolution: H = W in pixels. ``asset`` gives appearance: its ``face_uv``,
    ``face_material`` and ``materials`` must index the same ``faces`` (the loader's
    triangles, before repair; the repaired mesh renders untextured with asset=None).
    ``cfg`` picks the backend and shading options.
    """
    cam2world = np.asarray(cam2world, np.float64).reshape(-1, 4, 4)
    if cfg.backend == "blender":
        from curation.render.blender import render_blender
        return render_blender(vertices, faces, cam2world, fov_deg, resolution, asset, cfg)
    if cfg.backend != "open3d":
        raise ConfigError(f"render.backend must be 'open3d' or 'blender', got {cfg.backend!r}")
    return _render_open3d(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), cam2world,
                          fov_deg, resolution, asset, cfg)


def _cast(vertices: np.ndarray, faces: np.ndarray, rays: np.ndarray, threads: int) -> dict:
    scene = mesh_scene(vertices, faces, threads)
    out = scene.cast_rays(tensor(rays), nthreads=threads)
    return {"t": out["t_hit"].numpy(), "prim": out["primitive_ids"].numpy(), "bary": out["primitive_uvs"].numpy()}


def _render_open3d(vertices, faces, cam2world, fov_deg, resolution, asset, cfg) -> np.ndarray:
    n_views = len(cam2world)
    image = np.zeros((n_views, resolution, resolution, 4), np.uint8)
    if len(faces) == 0 or n_views == 0:
        return image
    rays = camera_rays(cam2world, fov_deg, resolution).reshape(-1, 6)
    hit = _cast(vertices, faces, rays, cfg.threads)
    idx = np.nonzero(np.isfinite(hit["t"]))[0]
    if len(idx) == 0:
        return image
    prim = hit["prim"][idx].astype(np.int64)
    bary = hit["bary"][idx].astype(np.float64)
    face_n, area2 = _face_normals(vertices, faces)
    vert_n = _vertex_normals(vertices, faces, face_n, area2) if cfg.smooth_normals else None
    normals = _hit_normals(prim, bary, faces, face_n, vert_n)
    view = idx // (resolution * resolution)
    light = _lighting(normals, rays[idx, 3:].astype(np.float64), key_light_dirs(cam2world)[view])
    rgb = np.clip(_albedo(prim, bary, asset, cfg.textures) * light[:, None], 0.0, 1.0)
    flat = image.reshape(-1, 4)
    flat[idx, :3] = np.round(rgb * 255.0).astype(np.uint8)
    flat[idx, 3] = 255
    return image


# --- images ----------------------------------------------------------------

def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of one image (H, W, 3|4) uint8 (RGBA keeps its transparency)."""
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="PNG")
    return buf.getvalue()


def grid_image(images: np.ndarray, labels: list[str] | None = None, cols: int = 0,
               background=C.RENDER_GRID_BACKGROUND) -> bytes:
    """PNG bytes of a labeled multi-view grid: images (V, H, W, 4) uint8 on an opaque background.

    ``cols`` = 0 picks ceil(sqrt(V)). Each tile carries its label (for example
    ``"front"`` or ``"view 3"``) in its top-left corner; the default labels are
    ``"1".."V"``. Transparent pixels show ``background`` (RGB 0-255).
    """
    from PIL import Image, ImageDraw, ImageFont
    images = np.asarray(images)
    n, h, w = images.shape[:3]
    cols = cols or int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    labels = labels if labels is not None else [str(i + 1) for i in range(n)]
    canvas = Image.new("RGB", (cols * w, rows * h), tuple(background))
    draw = ImageDraw.Draw(canvas)
    font = ImageFont.load_default(size=max(10, h // 16))
    for i in range(n):
        tile = Image.fromarray(images[i]).convert("RGBA")
        x, y = (i % cols) * w, (i // cols) * h
        canvas.paste(tile, (x, y), tile)
        draw.rectangle([x, y, x + w - 1, y + h - 1], outline=(160, 160, 160))
        draw.text((x + 4, y + 3), labels[i], fill=(20, 20, 20), font=font)
    buf = io.BytesIO()
    canvas.save(buf, format="PNG")
    return buf.getvalue()
