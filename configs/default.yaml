# Every key of the run config with its default (generated: curate config > configs/default.yaml).
load:
  max_bytes: 1073741824
  max_faces: 10000000
  load_textures: true
  max_texture_size: 1024
  drop_degenerate: true
normalize:
  margin: 0.01
repair:
  enabled: true
  resolution: 1024
  max_hole_voxels: 6
  thicken_voxels: 1.0
  max_crossings: 10000000
  max_faces: 0
  require_watertight: true
  quality_metrics: true
  metric_points: 30000
  seed: 0
canonicalize:
  enabled: false
  method: ensemble
  model_path: ''
  min_confidence: 0.5
  on_low_confidence: flag
  snap_up: true
  rest_prior: true
  symmetry_front: true
  ensemble_weights: []
geometry:
  enabled: true
  score_only: false
  up_axis: +y
  min_area: 0.02
  min_middle_extent: 0.01
  thin_max_thickness: 0.02
  voxel_resolution: 128
  min_occupied_voxels: 2048
  primitive_max_vertices: 24
  primitive_min_axis_frac: 0.8
  primitive_max_directions: 16
  primitive_min_hull_fill: 0.9
  primitive_max_sphere_dev: 0.01
  ground_max_thickness: 0.08
  ground_min_cover: 0.5
  ground_min_height: 0.4
  part_min_area_frac: 0.002
  max_parts: 64
  scene_gap: 0.15
  scene_min_cluster_frac: 0.04
  max_scene_objects: 4
  seed: 0
vae:
  enabled: true
  score_only: true
  encoder_path: ''
  decoder_path: ''
  n_points: 0
  sample_latent: false
  grid_resolution: 64
  query_batch: 65536
  coarse_to_fine: true
  n_eval_points: 20000
  component_min_frac: 0.01
  max_extra_components: 2
  max_chamfer: 0.12
  min_iou: 0.3
  threads: 1
  seed: 0
render:
  enabled: true
  n_views: 16
  resolution: 256
  fov_deg: 40.0
  distance: 4.0
  seed: 0
  backend: open3d
  blender_python: ''
  blender_samples: 32
  smooth_normals: true
  textures: true
  threads: 1
vlm:
  base_url: ''
  model: ''
  api_key: ''
  enabled: true
  score_only: false
  concurrency: 8
  timeout_s: 60.0
  max_retries: 3
  backoff_s: 0.5
  prompt_version: v1
  cache_dir: ''
  response_format: json_schema
  max_tokens: 256
  min_quality: 3
  reject_primitive: true
  reject_ground_plane: true
  reject_noisy_scan: true
  reject_fragmented: true
sample:
  n_surface_uniform: 300000
  n_surface_curvature: 300000
  n_near_uniform: 600000
  near_uniform_sigmas:
  - 0.005
  - 0.05
  near_clip: 0.25
  n_near_curvature: 300000
  near_curvature_sigmas:
  - 0.001
  - 0.003
  - 0.006
  - 0.01
  - 0.02
  - 0.04
  n_space: 400000
  space_bound: 1.05
  seed: 0
  curvature_uniform_mix: 0.1
  sdf_band: 0.05
  sdf_grid_resolution: 128
  sdf_rays: 3
  n_threads: 1
  check_sign: true
engine:
  stages:
  - load
  - normalize
  - repair
  - canonicalize
  - geometry
  - vae
  - render
  - vlm
  - sample
  num_workers: 0
  cpus_per_worker: 0.9
  rows_per_shard: 8
  object_timeout_s: 600.0
  object_memory_mb: 8192.0
  max_attempts: 3
  keep_meshes: true
  dedup: true
  ray_address: ''
  in_process: false
