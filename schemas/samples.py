"""The ``samples`` table: one row per accepted object, the generator's training data.

Frame: the normalized frame. ``x_norm = R @ ((x_src - center) * scale)`` where ``R`` is
the canonical rotation (identity when pose canonicalization is off), ``center`` the source
point at the centre of the object's bounding box in that pose (the source bounding-box
centre when ``R`` is the identity) and ``scale`` maps that box's longest side to
``2 * (1 - margin)``. Inverse: ``x_src = (R.T @ x_norm) / scale + center``.
Units: normalized-frame units (the object fits in [-1, 1]^3).

Point arrays are stored flattened row-major: a column ``surface_points`` holds
``n * 3`` float32 per row; :func:`schemas.io.row_arrays` reshapes them.
SDF sign: negative inside, positive outside, in normalized-frame units.
"""

import pyarrow as pa

# Point sets: (points column, per-point column, dtype of the per-point column, width).
SURFACE = ("surface_points", "surface_normals")
SDF_SETS = ("near_uniform", "near_curvature", "space")


def sdf_columns(name: str) -> tuple[str, str]:
    """Column names (points, values) of one SDF set."""
    return f"sdf_{name}_points", f"sdf_{name}_values"


_f32 = pa.list_(pa.float32())
_f16 = pa.list_(pa.float16())

FIELDS: list[tuple[pa.Field, str]] = [
    (pa.field("uid", pa.string(), nullable=False), "object id: manifest uid, else sha256 of the source bytes"),
    (pa.field("sha256", pa.string(), nullable=False), "sha256 (hex) of the source file's bytes"),
    (pa.field("source_uri", pa.string(), nullable=False), "the input path or URI as given"),
    (pa.field("license", pa.string()), "license string from the manifest (null when unknown)"),
    (pa.field("source", pa.string()), "where the object comes from (Objaverse: sketchfab, github, thingiverse, "
                                      "smithsonian); null when the input does not say"),
    (pa.field("config_fingerprint", pa.string(), nullable=False), "fingerprint of the run config that made the row"),
    (pa.field("center", pa.list_(pa.float64(), 3), nullable=False), "(3,) source-frame point at the canonical pose's bounding-box centre, source units"),
    (pa.field("scale", pa.float64(), nullable=False), "source units -> normalized units factor"),
    (pa.field("rotation", pa.list_(pa.float64(), 9), nullable=False), "(3, 3) row-major proper rotation, normalized frame (+Y up, +Z front)"),
    (pa.field("canonical_method", pa.string()), "how the rotation was found: none, geometric, learned, ensemble"),
    (pa.field("canonical_confidence", pa.float32()), "calibrated probability in [0, 1] that the rotation's up is right (null when none)"),
    (pa.field("n_vertices_in", pa.int64()), "vertices of the loaded mesh after merging by position"),
    (pa.field("n_faces_in", pa.int64()), "triangles of the loaded mesh"),
    (pa.field("n_vertices", pa.int64()), "vertices of the watertight mesh that was sampled"),
    (pa.field("n_faces", pa.int64()), "triangles of the watertight mesh that was sampled"),
    (pa.field("n_components", pa.int32()), "connected parts of the watertight mesh"),
    (pa.field("area", pa.float64()), "surface area of the watertight mesh, normalized units^2"),
    (pa.field("volume", pa.float64()), "enclosed volume of the watertight mesh, normalized units^3"),
    (pa.field("was_watertight", pa.bool_()), "the input was already watertight (no repair needed)"),
    (pa.field("mesh_path", pa.string()), "watertight mesh (PLY, normalized frame) relative to the output folder, or null"),
    (pa.field("n_surface_uniform", pa.int32(), nullable=False), "rows [0, n) of the surface set are area-uniform; the rest curvature-weighted"),
    (pa.field("surface_points", _f32, nullable=False), "(N, 3) float32 points on the surface, normalized frame"),
    (pa.field("surface_normals", _f16, nullable=False), "(N, 3) float16 unit outward face normals at surface_points"),
]
_SDF_DOC = {
    "near_uniform": "around area-uniform surface points, Gaussian offsets sigma 0.005 and 0.05 (half each), clipped to +-0.25",
    "near_curvature": "around curvature-weighted surface points, six equal groups, sigma 0.001..0.04",
    "space": "uniform in [-1.05, 1.05]^3",
}
for _name in SDF_SETS:
    _p, _v = sdf_columns(_name)
    FIELDS.append((pa.field(_p, _f32, nullable=False), f"(M, 3) float32 query points {_SDF_DOC[_name]}"))
    FIELDS.append((pa.field(_v, _f16, nullable=False), "(M,) float16 signed distance, negative inside"))
FIELDS += [
    (pa.field("n_occupied_voxels_128", pa.int32(), nullable=False), "unique occupied 128^3 voxels of surface_points over [-1, 1]^3"),
    (pa.field("render_png", pa.list_(pa.large_binary())), "condition renders: V RGBA PNG images (null when renders are off)"),
    (pa.field("render_cam2world", _f32), "(V, 4, 4) float32 camera-to-world, OpenCV axes (x right, y down, z forward), normalized frame"),
    (pa.field("render_fov_deg", pa.float32()), "vertical field of view of every render, degrees"),
    (pa.field("render_resolution", pa.int32()), "render width = height, pixels"),
]

SCHEMA = pa.schema([f for f, _ in FIELDS])
DOCS = {f.name: d for f, d in FIELDS}

# Columns written with BYTE_STREAM_SPLIT and no dictionary (float arrays).
FLOAT_ARRAY_COLUMNS = [f.name for f in SCHEMA if pa.types.is_list(f.type) and pa.types.is_floating(f.type.value_type)
                       and not pa.types.is_fixed_size_list(f.type)]
