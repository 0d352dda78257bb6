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
# render (curation/mesh/render.py)
RENDER_UP_PARALLEL_EPS = 1e-6       # a view direction this close to +-Y uses Z as its up vector
RENDER_FRONT_JITTER_DEG = 15.0      # near-frontal condition views: azimuth/elevation jitter, degrees
RENDER_NORMAL_EPS = 1e-20           # normal lengths below this count as zero
RENDER_CREASE_COS = 0.5             # shade flat where the smooth normal is > 60 deg from the face normal
RENDER_AMBIENT = 0.22               # light: ambient + headlight * cos + key light * cos
RENDER_HEADLIGHT = 0.55
RENDER_KEY_LIGHT = 0.35
RENDER_KEY_LIGHT_CAM = (-0.5, -0.8, -0.4)   # towards the key light in camera axes (up-left, slightly behind)
RENDER_DEFAULT_GRAY = 0.8           # base color of untextured meshes without materials
RENDER_GRID_BACKGROUND = (255, 255, 255)    # grid images: opaque background behind transparent pixels
# geometry rules (curation/filters/geometry.py)
GEOM_AXIS_COS = 0.996               # a face is axis-aligned when |n . axis| >= this (about 5 degrees)
GEOM_HORIZONTAL_COS = 0.97          # ground-plane faces: |n . up| >= this
GEOM_VOXEL_SAMPLES_PER_VOXEL = 6.0  # surface samples per voxel face area for the occupied-voxel count
GEOM_MAX_VOXEL_SAMPLES = 2_000_000  # cap on those samples
# vae test (curation/filters/vae.py)
VAE_GRID_BOUND = 1.0                # the decoded SDF grid spans [-VAE_GRID_BOUND, VAE_GRID_BOUND]^3
# vlm judge (curation/filters/vlm.py)
VLM_BACKOFF_BASE_S = 0.5            # retry k waits VLM_BACKOFF_BASE_S * 2**k seconds (capped)
VLM_BACKOFF_MAX_S = 8.0
