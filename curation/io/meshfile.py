"""The stored watertight mesh (``meshes/<name>.glb``): glTF 2.0 binary, geometry Draco-compressed.

One triangle primitive whose POSITION and indices live in a ``KHR_draco_mesh_compression`` buffer
(DracoPy: positions quantized to ``DRACO_BITS`` bits over the mesh's bounding cube of side L, so every
vertex moves by at most sqrt(3) * L / 2^(bits+1): 1.7e-6 at 20 bits for the normalized frame's L <= 2
(2.9e-6 for a canonicalized mesh, L <= 2 sqrt(3)), a 60th of the samples' 1e-4 SDF bound; connectivity
lossless). Any glTF viewer with Draco (Blender, three.js, the project's own
loader) opens it. Vertex and face order are Draco's, not the input's: the surface is the same.

Size, resolution-1024 repairs after the face budget (fox.glb, 192 K faces): 0.50 MB against 3.65 MB as
binary PLY (float32 / int32), encode 0.08 CPU-s, decode 0.02 CPU-s. ``curate export`` writes PLY for
the trainers that read it (:func:`ply_bytes`).
"""

import json
import struct

import numpy as np

DRACO_BITS = 20          # position quantization over the bounding cube: step L / 2^20 (1.9e-6 for L = 2)
DRACO_LEVEL = 7          # Draco's compression level (0-10; 7: 0.08 CPU-s on 192 K faces)
_EXT = "KHR_draco_mesh_compression"


def encode_glb(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """GLB bytes of a triangle mesh (vertices (n, 3) float, faces (m, 3) int)."""
    import DracoPy

    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    if not np.all(np.isfinite(v)):
        raise ValueError("encode_glb: vertices must be finite")
    blob = DracoPy.encode(v, f.astype(np.uint32), quantization_bits=DRACO_BITS, compression_level=DRACO_LEVEL)
    dec = DracoPy.decode(blob)                                   # the counts the accessors must state
    pts = np.asarray(dec.points, np.float64).reshape(-1, 3)
    n_idx = int(np.asarray(dec.faces).size)
    pos_id = 0
    for a in getattr(dec, "attributes", None) or []:
        if a.get("attribute_type") == 0:                         # draco::GeometryAttribute::POSITION
            pos_id = int(a.get("unique_id", 0))
    gltf = {
        "asset": {"version": "2.0", "generator": "ultrashape-curation"},
        "extensionsUsed": [_EXT], "extensionsRequired": [_EXT],
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1, "mode": 4,
                                    "extensions": {_EXT: {"bufferView": 0, "attributes": {"POSITION": pos_id}}}}]}],
        "accessors": [
            {"componentType": 5126, "count": int(len(pts)), "type": "VEC3",
             "min": pts.min(0).tolist() if len(pts) else [0, 0, 0], "max": pts.max(0).tolist() if len(pts) else [0, 0, 0]},
            {"componentType": 5125, "count": n_idx, "type": "SCALAR"},
        ],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": len(blob)}],
        "buffers": [{"byteLength": len(blob)}],
    }
    js = json.dumps(gltf, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    bin_ = blob + b"\0" * (-len(blob) % 4)
    total = 12 + 8 + len(js) + 8 + len(bin_)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(js), b"JSON") + js
            + struct.pack("<I4s", len(bin_), b"BIN\0") + bin_)


def decode_glb(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3) float64, faces (m, 3) int64) of a GLB written by :func:`encode_glb`."""
    import DracoPy

    magic, version, total = struct.unpack_from("<4sII", data, 0)
    if magic != b"glTF" or version != 2 or total > len(data):
        raise ValueError("not a glTF 2.0 binary")
    n_js, kind = struct.unpack_from("<I4s", data, 12)
    if kind != b"JSON":
        raise ValueError("the first GLB chunk is not JSON")
    gltf = json.loads(data[20:20 + n_js])
    off = 20 + n_js
    n_bin, kind = struct.unpack_from("<I4s", data, off)
    if kind != b"BIN\0":
        raise ValueError("no BIN chunk")
    prim = gltf["meshes"][0]["primitives"][0]
    view = gltf["bufferViews"][prim["extensions"][_EXT]["bufferView"]]
    start = off + 8 + view.get("byteOffset", 0)
    dec = DracoPy.decode(data[start:start + view["byteLength"]])
    return (np.asarray(dec.points, np.float64).reshape(-1, 3), np.asarray(dec.faces, np.int64).reshape(-1, 3))


def ply_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """Binary PLY (float32 vertices, int32 faces) of a mesh, as trainers read it."""
    import trimesh

    return trimesh.Trimesh(vertices, faces, process=False).export(file_type="ply")
