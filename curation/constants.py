"""Tolerances and fixed numbers of the geometry core, in one place.

Each section belongs to one module; values are in normalized-frame units unless
the name says otherwise. Tunable choices belong in the step's config dataclass,
not here: these are numerical tolerances and contract constants.
"""

# --- load -------------------------------------------------------------------
MERGE_DIGITS = 8            # vertices merged by position after rounding to this many decimals (relative to extent)
MESH_EXTENSIONS = (".glb", ".gltf", ".obj", ".ply", ".stl", ".off")
COMPANION_EXTENSIONS = (".bin", ".mtl", ".png", ".jpg", ".jpeg", ".ktx2", ".webp", ".tga", ".bmp")

# --- normalize --------------------------------------------------------------
MIN_EXTENT = 1e-12          # source units: a bounding box smaller than this on every axis is zero

# --- sample -----------------------------------------------------------------
VOXEL_GRID_TOKENS = 128     # resolution of the occupied-voxel count (the generator's token grid)
GRID_BOUND = 1.0            # the token grid spans [-GRID_BOUND, GRID_BOUND]^3

# --- repair -----------------------------------------------------------------

# --- canonicalize -------------------------------------------------------------

# --- filters ------------------------------------------------------------------
