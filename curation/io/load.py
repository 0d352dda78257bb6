"""Load any common 3D file into an ``Asset``: glb/gltf scenes, obj(+mtl), ply, stl, off.

The file is checked before it is parsed (existence, extension, byte size, declared face
count) and a glTF's buffer and image URIs are checked against its own folder: remote URIs
and paths that leave the folder are refused (``load.external_uri``) and never opened.
Parsing is trimesh's (with Draco decoded through DracoPy) except PLY triangle strips,
decoded here. Scenes are flattened in world space; triangles are merged by position for
topology while UVs and materials stay per face corner so the asset can still be textured.
"""

import dataclasses
import hashlib
import io
import os
import re

import numpy as np

from curation import constants as C
from curation.errors import Reject
from curation.io.checks import FolderResolver, check_file, check_header, stl_binary_count
from curation.io.asset import Asset, Material


_OFF_HEADER = re.compile(rb"OFF\s*(\d+)\s+(\d+)\s+\d+\s")


@dataclasses.dataclass(frozen=True)
class LoadConfig:
    max_bytes: int = 1 << 30        # larger files -> load.too_large
    max_faces: int = 10_000_000     # more triangles -> load.too_many_faces
    load_textures: bool = True      # decode base-color textures into Material.texture
    max_texture_size: int = 1024    # pixels: larger textures are downscaled (longest side)
    drop_degenerate: bool = True    # drop faces whose corners merge onto one vertex (counted)


def sha256_file(path: str) -> str:
    """Hex sha256 of the file's bytes, read in 1 MiB chunks; Reject load.not_found when absent."""
    if not os.path.isfile(path):
        raise Reject("load.not_found", path)
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def load_mesh(path: str, cfg: LoadConfig, fetched=None) -> tuple[Asset, dict]:
    """Read a mesh file into an ``Asset`` (source frame and units, scene nodes applied).

    Returns the asset and numeric metrics (bytes, n_vertices_raw, n_faces_raw, n_faces,
    n_vertices, n_nodes, n_degenerate_faces, n_zero_area_faces, n_duplicate_faces, ...).
    Raises ``Reject`` with a ``load.*`` code for every expected problem with the file.
    ``fetched``: a remote input already size-checked and downloaded (``curation.io.storage.read_object``);
    its companions come from its ``RemoteDir`` under the same byte budget, and a storage failure while
    getting one is ``Reject("error.storage")`` (retried on the next run), never ``load.*``.
    """
    if fetched is None:
        fmt, n_bytes = check_file(path, cfg.max_bytes)
        with open(path, "rb") as fh:
            data = fh.read()
        folder = os.path.dirname(os.path.abspath(path))
    else:
        fmt, n_bytes, data, folder = fetched.fmt, fetched.size, fetched.data, fetched.folder
    info = {"format": fmt, "format_detail": fmt, "draco": False, "skinned": False}
    budget = cfg.max_bytes - n_bytes     # what companions (buffers, images, .mtl, textures) may add
    header = check_header(data, fmt, folder, info, cfg.max_faces, budget)
    errors = getattr(folder, "errors", None)    # storage failures seen by a remote folder's resolver
    try:
        parts = _parse_parts(data, fmt, folder, info, cfg.max_faces, header, budget)
    except Reject:
        if errors:
            raise Reject("error.storage", f"a companion could not be read: {errors[0]}") from None
        raise
    if errors:
        raise Reject("error.storage", f"a companion could not be read: {errors[0]}")
    asset, metrics = _assemble(parts, cfg, info)
    metrics.update(bytes=n_bytes, n_nodes=len(header.get("nodes", [])) if header else 1,
                   n_skipped_primitives=_count_fans(header))
    return asset, metrics


def _count_fans(header: dict | None) -> int:
    """glTF TRIANGLE_FAN primitives (mode 6): trimesh skips them, so they are counted as skipped."""
    return sum(p.get("mode", 4) == 6 for m in (header or {}).get("meshes", []) for p in m.get("primitives", []))


# --- parsing ------------------------------------------------------------------

@dataclasses.dataclass
class _Part:
    """One geometry instance in world space: vertices (n,3) float64, faces (m,3) int64,
    uv (n,2) float32 glTF convention or None, material (trimesh material or None)."""

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    material: object = None


def _parse_parts(data: bytes, fmt: str, folder: str, info: dict, max_faces: int, header: dict | None = None,
                 budget: int | None = None) -> list:
    """Parse bytes into world-space parts, or Reject load.corrupt / load.no_triangles / load.empty."""
    try:
        fast = _parse_off_triangles(data) if fmt == "off" else None
        parts, n_other = (([fast], 0) if fast is not None else _parse_ply(data, info) if fmt == "ply"
                          else _parse_trimesh(data, fmt, folder, info, max_faces, header, budget))
    except (Reject, MemoryError):
        raise   # MemoryError: memory pressure may pass on a retry (error.memory), it is not the file's defect
    except Exception as exc:  # any parser failure is the file's fault (RecursionError, OverflowError included)
        raise Reject("load.corrupt", f"{type(exc).__name__}: {str(exc)[:200]}") from None
    if not any(len(p.faces) for p in parts):
        if n_other or any(len(p.vertices) for p in parts):
            raise Reject("load.no_triangles", "points or lines only")
        raise Reject("load.empty", "no geometry")
    return parts


def _parse_off_triangles(data: bytes) -> "_Part | None":
    """Fast path for the common OFF: plain header (also ModelNet's glued "OFF<nv> <nf> 0"),
    xyz vertices and triangles only. Anything else (colors, polygons, comments) returns None
    and goes through trimesh's slower reader."""
    head = _OFF_HEADER.match(data)
    if head is None or b"#" in data:
        return None
    nv, nf = int(head.group(1)), int(head.group(2))
    values = np.fromstring(data[head.end():].decode("ascii", "replace"), dtype=np.float64, sep=" ")
    if len(values) != 3 * nv + 4 * nf:
        return None
    faces = values[3 * nv:].reshape(nf, 4).astype(np.int64)
    if not (faces[:, 0] == 3).all():
        return None
    return _Part(values[: 3 * nv].reshape(nv, 3), faces[:, 1:])


def _parse_trimesh(data: bytes, fmt: str, folder: str, info: dict, max_faces: int,
                   header: dict | None = None, budget: int | None = None) -> tuple[list, int]:
    """Parse with trimesh through a folder-confined resolver; flatten the scene graph.

    Instanced faces are counted before any instance is transformed, so a scene that
    instances a mesh thousands of times is refused (load.too_many_faces) cheaply.
    A skinned glTF mesh is taken at its bind pose: the glTF spec says the skinned
    mesh node's own world transform is ignored (only joints move a skinned mesh,
    and at bind pose joint world x inverse bind matrix is the identity), so its
    vertices are used as stored."""
    import trimesh

    resolver = FolderResolver(folder, info, budget)
    scene = trimesh.load(io.BytesIO(data), file_type=fmt, resolver=resolver,
                         force="scene", process=False)
    if fmt == "stl":
        info["format_detail"] = "stl-ascii" if stl_binary_count(data) is None else "stl-binary"
    nodes = scene.graph.nodes_geometry
    n_faces = sum(len(getattr(scene.geometry[scene.graph[n][1]], "faces", ())) for n in nodes)
    if n_faces > max_faces:
        raise Reject("load.too_many_faces", f"{n_faces} instanced faces > max_faces {max_faces}")
    parts, n_other = [], 0
    skinned = _skinned_frames(header) if header else set()
    parents = scene.graph.transforms.parents if skinned else {}
    for node in nodes:
        transform, name = scene.graph[node]
        geom = scene.geometry[name]
        if not hasattr(geom, "faces") or len(geom.faces) == 0:
            n_other += 1
            continue
        if node in skinned or parents.get(node) in skinned:  # a multi-primitive mesh hangs under its node
            transform = np.eye(4)
        parts.append(_part_from_trimesh(geom, transform))
    if fmt == "obj" and b"usemtl" not in data:  # trimesh's placeholder material for UVs, not the file's
        for part in parts:
            part.material = None
    return parts, n_other


def _skinned_frames(header: dict) -> set[str]:
    """Scene-graph frame names of glTF nodes that carry a skin, named as trimesh's glTF loader names nodes."""
    from trimesh.util import unique_name

    nodes = header.get("nodes", [])
    if not header.get("skins") or not isinstance(nodes, list):
        return set()
    name_index, counts = {}, {}
    for i, n in enumerate(nodes):
        name_index[unique_name(n.get("name", str(i)), name_index, counts=counts)] = i
    return {name for name, i in name_index.items() if "skin" in nodes[i] and "mesh" in nodes[i]}


def _part_from_trimesh(geom, transform: np.ndarray) -> _Part:
    """World-space part; a mirroring node transform (det < 0) reverses winding (glTF spec)."""
    vertices = np.asarray(geom.vertices, dtype=np.float64) @ transform[:3, :3].T + transform[:3, 3]
    faces = np.asarray(geom.faces, dtype=np.int64)
    if np.linalg.det(transform[:3, :3]) < 0:
        faces = faces[:, ::-1]
    visual = getattr(geom, "visual", None)
    uv = getattr(visual, "uv", None) if getattr(visual, "kind", None) == "texture" else None
    if uv is not None and len(uv) == len(vertices):
        uv = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]]).astype(np.float32)  # trimesh is v-up
    else:
        uv = None
    material = getattr(visual, "material", None)
    if material is None and visual is not None and getattr(visual, "kind", None) == "face":
        material = np.asarray(visual.face_colors).mean(axis=0)  # uniform-ish face colors
    return _Part(vertices, faces, uv, material)


def _parse_ply(data: bytes, info: dict) -> tuple[list, int]:
    """PLY through trimesh's parser, plus the ``tristrips`` element trimesh ignores."""
    from trimesh.exchange.ply import load_ply

    kw = load_ply(io.BytesIO(data))
    head = data[:512].split(b"\n", 2)[1] if b"\n" in data[:512] else b""
    info["format_detail"] = ("ply-ascii" if b"ascii" in head else
                             "ply-binary-be" if b"big" in head else "ply-binary-le")
    vertices = np.asarray(kw.get("vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = fan_triangulate(np.asarray(kw.get("faces", np.zeros((0, 3))), dtype=np.int64))
    raw = kw.get("metadata", {}).get("_ply_raw", {})
    if len(faces) == 0 and "tristrips" in raw:
        faces = strips_to_faces(_ply_list(raw["tristrips"]["data"]["vertex_indices"]))
        info["tristrips"] = True
    colors = kw.get("face_colors")
    material = np.asarray(colors).mean(axis=0) if colors is not None and len(colors) else None
    return [_Part(vertices, faces, None, material)], 0


def fan_triangulate(polygons: np.ndarray) -> np.ndarray:
    """(m, k) int polygons (k >= 3, all the same size) -> (m * (k - 2), 3) triangle fans, polygon order kept.

    trimesh's PLY reader returns uniform n-gons as an (m, k) array; its triangulation covers
    only quads, so pentagons and up are fanned here (convex-polygon assumption, like OBJ/OFF).
    """
    if polygons.ndim != 2 or polygons.shape[1] <= 3:
        return polygons.reshape(-1, 3)
    k = polygons.shape[1]
    fans = [polygons[:, [0, i, i + 1]] for i in range(1, k - 1)]
    return np.stack(fans, axis=1).reshape(-1, 3)


def _ply_list(column) -> np.ndarray:
    """Flatten a PLY list property (structured count+values, or object rows) into one int array."""
    if column.dtype.names:  # trimesh's fixed-length list: fields f0 (count) and f1 (values)
        return np.concatenate([row[column.dtype.names[1]][: row[column.dtype.names[0]]]
                               for row in column]).astype(np.int64)
    return np.concatenate([np.asarray(r, dtype=np.int64).ravel() for r in column])


def strips_to_faces(indices: np.ndarray) -> np.ndarray:
    """Triangles of triangle strips: flat (k,) int indices, -1 restarts a strip.

    Triangle i of a strip is (s[i], s[i+1], s[i+2]) for even i and (s[i+1], s[i], s[i+2])
    for odd i (alternating winding keeps one orientation). Triangles with a repeated
    index (the joiners of stitched strips) are dropped. Returns (m, 3) int64.
    """
    a = np.asarray(indices, dtype=np.int64).ravel()
    if len(a) < 3:
        return np.zeros((0, 3), np.int64)
    tri = np.stack([a[:-2], a[1:-1], a[2:]], axis=1)
    restart = np.where(a < 0, np.arange(len(a)), -1)
    last_restart = np.maximum.accumulate(restart)[:-2]
    odd = (np.arange(len(a) - 2) - last_restart - 1) % 2 == 1
    tri[odd] = tri[odd][:, [1, 0, 2]]
    ok = (tri >= 0).all(axis=1) & (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) \
        & (tri[:, 0] != tri[:, 2])
    return tri[ok]


# --- assembly -----------------------------------------------------------------

def _assemble(parts: list, cfg: LoadConfig, info: dict) -> tuple[Asset, dict]:
    """Concatenate parts, guard the numbers, merge by position, keep appearance per corner."""
    n_faces_raw = sum(len(p.faces) for p in parts)
    if n_faces_raw > cfg.max_faces:
        raise Reject("load.too_many_faces", f"{n_faces_raw} faces > max_faces {cfg.max_faces}")
    vertices = np.concatenate([p.vertices for p in parts])
    if not np.isfinite(vertices).all():
        raise Reject("load.non_finite", f"{int((~np.isfinite(vertices)).sum())} non-finite coordinates")
    if len(vertices) and np.abs(vertices).max() > C.MAX_ABS_COORD:
        raise Reject("load.extreme_coordinates", f"|coordinate| up to {np.abs(vertices).max():.3g} "
                     f"> {C.MAX_ABS_COORD:g}: the extent and areas would overflow")
    if any(len(p.faces) and (p.faces.min() < 0 or p.faces.max() >= len(p.vertices)) for p in parts):
        raise Reject("load.corrupt", "face index out of range")
    n_collapsed = _guard_collapsed(parts, info)
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts])[:-1]
    faces = np.concatenate([p.faces + o for p, o in zip(parts, offsets)])
    face_uv, face_material, materials = _appearance(parts, cfg, info)
    merged, faces = merge_by_position(vertices, faces)
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    if not keep.any():
        raise Reject("load.degenerate", "every triangle collapses after merging by position")
    if cfg.drop_degenerate:
        faces, face_material = faces[keep], face_material[keep]
        face_uv = face_uv[keep] if face_uv is not None else None
    merged, faces, n_unused = _drop_unreferenced(merged, faces)
    metrics = _metrics(merged, faces, len(vertices), n_faces_raw, int((~keep).sum()))
    metrics["n_unreferenced_vertices"] = n_unused
    metrics.update(n_parts_raw=len(parts), n_collapsed_parts=n_collapsed, n_materials=len(materials),
                   n_textures=sum(m.texture is not None for m in materials))
    return Asset(merged, faces, face_uv, face_material, materials, info), metrics


def _guard_collapsed(parts: list, info: dict) -> int:
    """Count parts whose vertices are all one point (their faces then merge away as degenerate).

    In a Draco file that is a failed decoder's all-zero placeholder: Reject load.draco_unsupported.
    """
    n = 0
    for p in parts:
        if len(p.faces) and len(p.vertices) > 2 and np.ptp(p.vertices, axis=0).max() == 0.0:
            if info.get("draco"):
                raise Reject("load.draco_unsupported", "decoded Draco geometry is all one point")
            n += 1
    return n


def _drop_unreferenced(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Remove vertices no face uses (isolated points carry no surface); returns the count removed."""
    used = np.zeros(len(vertices), bool)
    used[faces] = True
    if used.all():
        return vertices, faces, 0
    return vertices[used], (np.cumsum(used) - 1)[faces], int((~used).sum())


def merge_by_position(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices equal after rounding to MERGE_DIGITS decimals of the bounding-box extent.

    vertices: (n, 3) float64; faces: (m, 3) int64. Returns (k, 3) float64 unique vertices
    in first-appearance order (positions of the first occurrence) and remapped faces.
    """
    if len(vertices) == 0:
        return vertices, faces
    lo = vertices.min(axis=0)
    extent = float(np.ptp(vertices, axis=0).max()) or 1.0
    q = np.round((vertices - lo) * (10.0 ** C.MERGE_DIGITS / extent)).astype(np.int64)
    key = (q[:, 0] * np.int64(0x9E3779B1)) ^ (q[:, 1] * np.int64(0x85EBCA77)) ^ (q[:, 2] << np.int64(21))
    first, inverse = _group(key)
    if not (q[first[inverse]] == q).all():  # a hash collision: fall back to exact row unique
        rows = np.ascontiguousarray(q).view(np.dtype((np.void, 24))).ravel()
        _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return vertices[first[order]], rank[inverse.ravel()][faces]


def _group(key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Equal-key groups of (n,) int64 keys: (first index of each group, group of each key).

    np.unique's return_index needs a stable sort; one quicksort plus reduceat is ~3x faster.
    """
    order = np.argsort(key)
    sorted_key = key[order]
    start = np.empty(len(key), bool)
    start[0] = True
    np.not_equal(sorted_key[1:], sorted_key[:-1], out=start[1:])
    inverse = np.empty(len(key), np.int64)
    inverse[order] = np.cumsum(start) - 1
    return np.minimum.reduceat(order, np.flatnonzero(start)), inverse


def _count_duplicate_faces(faces: np.ndarray, n_vertices: int) -> int:
    """Faces using the same three vertices as an earlier face (any order or winding)."""
    if len(faces) == 0:
        return 0
    s = np.sort(faces, axis=1)
    if n_vertices < 1 << 21:   # three 21-bit indices fit one int64 key
        key = np.sort((s[:, 0] << 42) | (s[:, 1] << 21) | s[:, 2])   # sort: np.unique hashes, slower
        return int((key[1:] == key[:-1]).sum())
    return len(faces) - len(np.unique(s, axis=0))


def _metrics(vertices: np.ndarray, faces: np.ndarray, n_vertices_raw: int, n_faces_raw: int,
             n_degenerate: int) -> dict:
    """Numeric facts of the merged mesh (areas in source units squared)."""
    tri = vertices[faces]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    extent = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 0.0
    return dict(n_vertices_raw=n_vertices_raw, n_faces_raw=n_faces_raw, n_faces=len(faces),
                n_vertices=len(vertices), n_degenerate_faces=n_degenerate,
                n_zero_area_faces=int((area2 <= C.ZERO_AREA_REL * extent ** 2).sum()),
                n_duplicate_faces=_count_duplicate_faces(faces, len(vertices)), extent=extent)


def _appearance(parts: list, cfg: LoadConfig, info: dict) -> tuple:
    """face_uv (m,3,2) float32 or None, face_material (m,) int32, materials (list of Material)."""
    materials, index, per_face = [], {}, []
    for p in parts:
        key = id(p.material) if p.material is not None else None
        if key not in index:
            index[key] = len(materials)
            materials.append(_material(p.material, cfg, info))
        per_face.append(np.full(len(p.faces), index[key], np.int32))
    has_uv = any(p.uv is not None for p in parts)
    face_uv = np.concatenate([p.uv[p.faces] if p.uv is not None else
                              np.zeros((len(p.faces), 3, 2), np.float32) for p in parts]) if has_uv else None
    info.update(has_uv=has_uv, has_texture=any(m.texture is not None for m in materials))
    return face_uv, np.concatenate(per_face), materials


def _material(source, cfg: LoadConfig, info: dict | None = None) -> Material:
    """A Material from a trimesh material, an RGBA color (uint8 or float), or None (grey)."""
    if source is None:
        return Material(np.array(C.DEFAULT_BASE_COLOR, np.float32))
    if isinstance(source, np.ndarray):
        return Material(_rgba(source))
    name = getattr(source, "name", "") or ""
    if hasattr(source, "to_pbr") and not hasattr(source, "baseColorFactor"):  # OBJ/MTL
        color, image = _rgba(source.diffuse), getattr(source, "image", None)
        if image is not None:   # map_Kd replaces Kd (as Blender and most viewers show OBJ)
            color[:3] = 1.0
    else:
        factor = getattr(source, "baseColorFactor", None)
        color = _rgba(factor) if factor is not None else np.ones(4, np.float32)
        image = getattr(source, "baseColorTexture", None)
    texture = _texture(image, cfg.max_texture_size) if cfg.load_textures else None
    if image is not None and texture is None and cfg.load_textures and info is not None:
        size = f"{getattr(image, 'width', '?')}x{getattr(image, 'height', '?')}"
        info.setdefault("dropped", []).append(f"texture of material {name[:60]!r} ({size}: too many pixels "
                                              "or undecodable)")
    return Material(color, texture, name)


def _rgba(color) -> np.ndarray:
    """(4,) float32 RGBA in [0, 1] from uint8 0-255 or float 0-1 RGB(A)."""
    c = np.asarray(color, dtype=np.float64).ravel()
    c = c / 255.0 if np.asarray(color).dtype.kind in "ui" or c.max() > 1.0 else c
    return np.append(c, 1.0)[:4].astype(np.float32) if len(c) == 3 else c[:4].astype(np.float32)


def _texture(image, max_size: int) -> np.ndarray | None:
    """(H, W, 4) uint8 RGBA from a PIL image, downscaled so its longest side is <= max_size."""
    if image is None or image.width * image.height > C.MAX_TEXTURE_PIXELS:
        return None
    try:
        image.draft("RGB", (max_size, max_size))  # JPEG decodes at a reduced scale; no-op otherwise
        image = image.convert("RGBA")
        if max(image.size) > max_size:
            s = max_size / max(image.size)
            image = image.resize((max(1, round(image.width * s)), max(1, round(image.height * s))))
        return np.asarray(image, dtype=np.uint8)
    except Exception:  # noqa: BLE001 -- a truncated/undecodable texture (PIL raises many types): untextured
        return None
