"""Tolerances and fixed numbers of the geometry core, in one place.

Each section belongs to one module; values are in normalized-frame units unless
the name says otherwise. Tunable choices belong in the step's config dataclass,
not here: these are numerical tolerances and contract constants.
"""

# --- load -------------------------------------------------------------------
MERGE_DIGITS = 6            # vertices merged by position after rounding to this many decimals (relative to extent):
                            # float32 sources (glTF) keep ~7 digits and node transforms add error; 1e-6 of the
                            # extent is far below any voxel of the repair grid
MESH_EXTENSIONS = (".glb", ".gltf", ".obj", ".ply", ".stl", ".off")
COMPANION_EXTENSIONS = (".bin", ".mtl", ".png", ".jpg", ".jpeg", ".ktx2", ".webp", ".tga", ".bmp")
ZERO_AREA_REL = 1e-12       # a face is zero-area when |cross| <= this * (largest bbox side)^2 (counted, kept)
DEFAULT_BASE_COLOR = (0.8, 0.8, 0.8, 1.0)  # RGBA of geometry with no material
MAX_TEXTURE_PIXELS = 8192 * 8192  # larger base-color textures are skipped (decoding them costs GBs)
MAX_ABS_COORD = 1e15        # source units: a larger |coordinate| is a broken file (extents and areas overflow)

# --- normalize --------------------------------------------------------------
MIN_EXTENT = 1e-12          # source units: a bounding box smaller than this on every axis is zero

# --- sample -----------------------------------------------------------------
VOXEL_GRID_TOKENS = 128     # resolution of the occupied-voxel count (the generator's token grid)
GRID_BOUND = 1.0            # the token grid spans [-GRID_BOUND, GRID_BOUND]^3
SDF_BAND = 0.05             # |d| up to this is exact (Embree closest point); beyond it bounded (curation.sampling.sdf)
SDF_GRID_RESOLUTION = 128   # far-field distance-transform grid: cells along the domain's longest side
SDF_COVER_FRACTION = 1.0    # covering-sample spacing as a fraction of the grid step
SDF_RAYS = 3                # parity rays per far point for the sign (odd: majority vote)
PSEUDO_NORMAL_TOL = 1e-4    # barycentric weight below which a closest point is on an edge / vertex
BVH_LEAF_SIZE = 6           # faces per leaf at most (median splits: 3-6) of the exact closest-point tree (curation.sampling.bvh)
SDF_TREE_MAX_FACES = 1_000_000  # above this the exact band uses Embree's closest point (less memory, faster on
                                  # multi-million-face repaired meshes: see curation.sampling.sdf)
BVH_LIST_REACH = 0.35      # per-leaf candidate lists reach this many (median) leaf sides around the leaf
SIGN_CHECK_POINTS = 1000    # near points whose pseudo-normal sign is cross-checked by ray parity
SIGN_CHECK_CLEARANCE = 1e-3 # ... only points at least this far from the surface
SIGN_CHECK_MAX_DISAGREE = 0.01  # past this disagreement rate every sign comes from rays
SDF_MAX_COVER_SAMPLES = 8_000_000   # past this the cover spacing grows (the reported bound with it)
SIGN_CHECK_SIGMAS = 6.0     # space points' inside fraction vs mesh volume: reject past this many std devs
SIGN_CHECK_SLACK = 0.01     # ... plus this absolute slack on the fraction (thin parts, float noise)

# --- repair -----------------------------------------------------------------
REPAIR_BRICK = 8                 # fine voxels per brick side (sparse storage unit)
REPAIR_PAD_BRICKS = 2            # empty bricks around [-1, 1]^3 so the grid border is always exterior
REPAIR_INSIDE_TOL = 1e-9         # relative tolerance of the inclusive point-in-triangle test
REPAIR_FIELD_EPS = 0.02          # voxels: smallest |field| at a node (no node exactly on the surface)
REPAIR_PROPAGATE_STEPS = 2       # side-label propagation steps through uncrossed shell edges
REPAIR_MAX_HOLE = 8              # voxels: largest repair.max_hole_voxels (wall radius 4 = REPAIR_BRICK / 2)
REPAIR_RETRY_SHIFT = 0.37        # voxels: lattice offset of the one retry when the output fails the topology check

# --- canonicalize -------------------------------------------------------------
CANON_EPS = 1e-9                # normalized units: extents below this count as zero
CANON_SAMPLE_POINTS = 4096      # surface samples for the geometric features
CANON_NET_POINTS = 1024         # points fed to the learned model (its ONNX input accepts any count)
CANON_FRAME_NORMALS = 1024     # normals used to fit the frame (a regular subsample)
CANON_MANHATTAN_ITERS = 8       # Procrustes iterations of the Manhattan frame fit
CANON_MANHATTAN_CONE_DEG = 25.0  # normals this close to a frame axis pull it
CANON_MANHATTAN_MIN = 0.80      # mean sum (n.e_i)^4 below this: use principal axes (random frame = 0.6)
CANON_SYM_SCALE = 0.03          # reflection residual (frame units, max |x| = 1) -> exp(-r / scale) symmetry score
CANON_FLAT_COS = 0.95           # |n . axis| above this: a surface perpendicular to the axis
CANON_SUPPORT_BAND = 0.03       # fraction of the height: the lowest band is the support
CANON_MARGIN_CLIP = 0.5         # centre-of-mass margin in the support polygon, clipped to +-this
CANON_SNAP_MAX_DEG = 20.0       # snap up to a convex-hull support plane within this angle of it
CANON_SNAP_MIN_AREA = 0.04      # ... whose coplanar facets cover at least this fraction of the hull area
CANON_SNAP_MIN_BASE = 0.005     # ... failing that, to a flat base: the lowest band's samples facing down, this fraction of all
CANON_SNAP_BASE_DEG = 30.0      # ... those whose normal is within this angle of down
CANON_SNAP_BASE_SPREAD_DEG = 10.0  # ... flat: the mean of their unit normals at least cos(this) long (a rounded bottom is no base)
CANON_SNAP_ITERS = 3            # snaps at most, each from the last one's up (a base seen tilted is only partly in the band) ...
CANON_SNAP_DONE_DEG = 0.5       # ... until one moves less than this
CANON_SNAP_PLANE_DEG = 3.0      # hull facets within this angle are one plane
CANON_SAME_UP_DEG = 10.0        # options whose up is this close to the chosen one add to its confidence
CANON_HULL_PLANES = 5           # candidate frames from the largest convex-hull planes (resting ups)
CANON_HULL_POINTS = 1024        # ... of the hull of this many of the samples
CANON_SAME_FRAME_COS = 0.996    # two frames whose axes agree up to order and sign this closely are one
CANON_REST_DIRS = 3000          # Fibonacci down directions of the quasi-static rolling test (about 3.7 deg apart)
CANON_REST_NEIGHBOURS = 8       # grid neighbours each direction may roll to
CANON_REST_SNAP_DEG = 6.0       # a grid minimum snaps to the lowest hull facet normal this close
CANON_REST_MATCH_DEG = 10.0     # a candidate up counts as a rest pose's up within this angle
CANON_REST_FLOOR = 0.01         # prior of an up no rest pose supports (1 for a supported one)
CANON_REST_MIN_PROB = 1e-3      # basin probabilities are floored at this before the log (rest_cues)
CANON_FLAT_SPAN = 1e-3         # a flat point set's second extent (singular value) must be this fraction of its first
CANON_SHEET_THICKNESS = 1e-4    # a planar point set whose third singular value is below this fraction of its first: a sheet
CANON_SHEET_WOUND = 0.9         # |mean face normal . sheet normal| above this: consistently wound (visible side up)
CANON_SHEET_FLOOR = 1e-6        # prior of an up that is not a sheet's rest pose (its edge: zero support width)
CANON_HOLE_MERGE = 1e-6         # open_holes: vertices merged by position on this fraction of the extent
CANON_HOLE_DOMINANT = 0.9       # ... read only when the largest connected piece has this fraction of the area (one surface)
CANON_HOLE_MIN_RIM = 12         # ... a hole's rim has at least this many vertices
CANON_HOLE_RAGGED = 0.02        # ... and is not planar: third singular value at least this fraction of the first
CANON_HOLE_INWARD = 0.3         # ... and is no sheet's rim: mean cosine of the faces along it toward its centre at most this
CANON_HOLE_LOOPS = 64           # ... the longest loops looked at
CANON_SOLID_MIN_VOLUME = 1e-6   # solid_centroid: a closed mesh bounding less than this fraction of its box volume has none
CANON_HOLE_BAND = 0.05          # open_base: a hole lying in this lowest fraction of the height is under the object
CANON_OPEN_BASE_FULL = 0.05     # ... covering this fraction of the footprint is a full open base
CANON_OPEN_BASE_WEIGHT = 6.907755  # ... which adds ln(1000) to that up's log-score (scaled down below full)
CANON_ORIGIN_BASE_H = 0.02      # origin_base: the file's origin at most this fraction of the height above the lowest vertex
CANON_ORIGIN_BASE_LAT = 0.5     # ... and within this fraction of the half-width of the middle along both side axes
CANON_ORIGIN_WEIGHT = 4.85      # ... adds this to the options' log-score: the log-likelihood ratio of the cue under the
                                # true up against a wrong axis up on the training files of SH3D, 0 A.D. static and
                                # MegaGlest (python -m curation.canon.training.origin, sources weighted equally)
CANON_ORIGIN_CHUNK = 65536     # ... vertices projected at a time (memory: chunk x 3 frames x 8 bytes)
CANON_REST_FRAMES = 5           # candidate frames added from the most probable rest poses
CANON_SYM_FRONT_POINTS = 1024   # samples of the bilateral mirror-plane scan (front axis)
CANON_SYM_FRONT_STEPS = 60      # yaw steps of that scan over 180 deg (3 deg)
CANON_FRONT_SIGN_COS = 0.7      # options whose front is this close to +-axis vote for that front sign
# (the geometric method's fitted linear weights are data, not constants: curation/models/canon_geometric.json,
# written by `python -m curation.canon.training.fit_geometric --write`, read by canonicalize.geometric_weights)

# --- filters ------------------------------------------------------------------
# render (curation/render/__init__.py)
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
GEOM_MAX_CLUSTER_PARTS = 2000       # scene clustering looks at this many largest parts
GEOM_MAX_HULL_POINTS = 50_000       # convex hull of at most this many vertices (seeded subsample)
GEOM_SCREEN_FACES = 200_000         # faces sampled by the screen before the face budget (filters.geometry)
# vae test (curation/filters/vae.py)
VAE_GRID_BOUND = 1.0                # the decoded SDF grid spans [-VAE_GRID_BOUND, VAE_GRID_BOUND]^3
# vlm judge (curation/filters/vlm.py)
VLM_BACKOFF_BASE_S = 0.5            # retry k waits VLM_BACKOFF_BASE_S * 2**k seconds (capped)
VLM_BACKOFF_MAX_S = 8.0
