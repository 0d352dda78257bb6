"""The run config: one frozen dataclass per step, composed into ``RunConfig``.

Loaded from YAML (``configs/default.yaml`` is the default), with dotted CLI
overrides (``--set repair.resolution=512``). Unknown keys are an error that names
the valid ones. The fingerprint hashes the resolved config (without the keys
that only change *how* work is scheduled, not *what* is produced), the schema
version and the package version; it keys resume and is stamped on every file.
"""

import dataclasses
import hashlib
import json
from pathlib import Path

from curation import __version__
from curation import constants as C
from curation.errors import ConfigError
from curation.filters.geometry import GeometryFilterConfig
from curation.filters.vae import VaeFilterConfig
from curation.filters.vlm import VlmConfig
from curation.canon.canonicalize import CanonicalizeConfig
from curation.io.load import LoadConfig
from curation.geometry.normalize import NormalizeConfig
from curation.render import RenderConfig
from curation.sampling.sample import SampleConfig
from curation.repair.watertight import RepairConfig
from schemas import config as shared
from schemas.version import SCHEMA_VERSION

DEFAULT_STAGES = ("load", "normalize", "repair", "canonicalize", "geometry", "vae", "render", "vlm", "sample")


@dataclasses.dataclass(frozen=True)
class EngineConfig:
    """How the run is scheduled and guarded. Only stages, max_attempts, keep_meshes and dedup are in the fingerprint."""

    stages: tuple[str, ...] = DEFAULT_STAGES  # names, or "package.module:Class" for a custom stage
    num_workers: int = 0              # CPU worker actors; 0 = one per CPU of the cluster (at least 1)
    cpus_per_worker: float = 0.9      # fractional, so read/sink tasks always find a CPU slot
    rows_per_shard: int = 8           # objects per sink call: one samples shard + one ledger part
    object_timeout_s: float = 600.0   # wall limit per object across its stages
    object_memory_mb: float = 8192.0  # RSS limit of the worker process while on one object
    max_attempts: int = 3             # failed objects are retried on later runs up to this many attempts
    keep_meshes: bool = True          # write the watertight mesh to OUT/meshes/<uid>.ply
    dedup: bool = True                # identical file bytes (sha256): one accepted, the rest rejected dedup.exact
    ray_address: str = ""             # "" = RAY_ADDRESS, else a new local Ray (never a running one: "auto" joins it)
    in_process: bool = False          # run without Ray (debugging, tests)
    sink_memory_mb: float = 1536.0    # memory Ray reserves for each sink task (a block of rows_per_shard samples rows)
    progress_every_s: float = 10.0    # a progress line this often when the output is not a terminal


@dataclasses.dataclass(frozen=True)
class RunConfig:
    load: LoadConfig = LoadConfig()
    normalize: NormalizeConfig = NormalizeConfig()
    repair: RepairConfig = RepairConfig()
    canonicalize: CanonicalizeConfig = CanonicalizeConfig()
    geometry: GeometryFilterConfig = GeometryFilterConfig()
    vae: VaeFilterConfig = VaeFilterConfig()
    render: RenderConfig = RenderConfig()
    vlm: VlmConfig = VlmConfig()
    sample: SampleConfig = SampleConfig()
    engine: EngineConfig = EngineConfig()


# Keys that change scheduling only; they are left out of the fingerprint.
_SCHEDULING_KEYS = {"engine.num_workers", "engine.cpus_per_worker", "engine.rows_per_shard", "engine.object_timeout_s",
                    "engine.object_memory_mb", "engine.ray_address", "engine.in_process", "vlm.concurrency",
                    "vlm.timeout_s", "vlm.api_key", "vlm.max_retries", "vlm.backoff_s", "vlm.cache_dir",
                    "render.threads", "sample.n_threads", "engine.sink_memory_mb", "engine.progress_every_s"}


# Allowed values, checked when a config is loaded (``curate`` exits 2 naming the key and its range):
# (lo, hi) inclusive for numbers (None = unbounded), a tuple of strings for choices. Every number must be finite.
LIMITS: dict[str, tuple] = {
    "load.max_bytes": (1, None), "load.max_faces": (1, None), "load.max_texture_size": (1, 16384),
    "normalize.margin": (0.0, 0.5),
    "repair.resolution": (32, 4096), "repair.max_hole_voxels": (0, C.REPAIR_MAX_HOLE),
    "repair.thicken_voxels": (0.0, 4.0), "repair.max_crossings": (0, None), "repair.max_faces": (0, None),
    "repair.max_error": (0.0, 1e-2), "repair.max_surface_faces": (0, None), "repair.max_deviation_voxels": (0.0, 64.0),
    "repair.metric_points": (1, 10_000_000),
    "repair.flat_tolerance_voxels": (0.0, 0.5),
    "canonicalize.method": ("geometric", "learned", "ensemble"), "canonicalize.geometry": ("loaded", "repaired"),
    "canonicalize.min_confidence": (0.0, 1.01), "canonicalize.on_low_confidence": ("flag", "reject"),
    "canonicalize.learned_subsets": (1, 64), "canonicalize.rest_com": ("surface", "solid"),
    "canonicalize.ensemble_front": ("learned", "combined"), "canonicalize.upright_prior": (0.001, 0.999),
    "canonicalize.keep_file_min": (-1.0, 1.0),
    "geometry.up_axis": ("+x", "-x", "+y", "-y", "+z", "-z"), "geometry.voxel_resolution": (8, 1024),
    "geometry.min_area": (0.0, None), "geometry.max_parts": (1, None), "geometry.max_scene_objects": (1, None),
    "vae.n_points": (0, 10_000_000), "vae.grid_resolution": (8, 512), "vae.query_batch": (1, None),
    "vae.n_eval_points": (1, 10_000_000), "vae.threads": (0, 256),
    "render.n_views": (1, 256), "render.resolution": (8, 4096), "render.fov_deg": (1.0, 179.0),
    "render.distance": (1.0, 1000.0), "render.backend": ("open3d", "blender"), "render.threads": (0, 256),
    "vlm.concurrency": (1, 1024), "vlm.timeout_s": (0.001, None), "vlm.max_retries": (0, 100),
    "vlm.backoff_s": (0.0, None), "vlm.response_format": ("json_schema", "json_object", "none"),
    "vlm.max_tokens": (1, None), "vlm.min_quality": (1, 5),
    "sample.n_surface_uniform": (1, 50_000_000), "sample.n_surface_curvature": (0, 50_000_000),
    "sample.n_near_uniform": (0, 50_000_000), "sample.n_near_curvature": (0, 50_000_000),
    "sample.n_space": (0, 50_000_000), "sample.near_clip": (0.0, 2.0), "sample.space_bound": (1.0, 2.0),
    "sample.curvature_uniform_mix": (0.0, 1.0), "sample.sdf_band": (1e-4, 1.0),
    "sample.sdf_grid_resolution": (8, 1024), "sample.sdf_rays": (1, 99), "sample.n_threads": (0, 256),
    "engine.num_workers": (0, None), "engine.cpus_per_worker": (0.01, None), "engine.rows_per_shard": (1, 100_000),
    "engine.object_timeout_s": (0.1, None), "engine.object_memory_mb": (64.0, None), "engine.max_attempts": (1, 100),
    "engine.sink_memory_mb": (0.0, None), "engine.progress_every_s": (0.1, None),
}


def validate(cfg) -> None:
    """ConfigError for the first value outside ``LIMITS`` (or a non-finite number anywhere)."""
    shared.check_limits(cfg, LIMITS)
    if cfg.sample.sdf_rays % 2 == 0:
        raise ConfigError(f"sample.sdf_rays must be odd (a majority vote), got {cfg.sample.sdf_rays}")


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> RunConfig:
    """Resolve a run config from an optional YAML file and ``key=value`` overrides (``schemas.config``)."""
    data = shared.read_yaml(path) if path else {}
    shared.apply_overrides(data, list(overrides), example="repair.resolution=512")
    cfg = shared.build(RunConfig, data)
    validate(cfg)
    return cfg


to_dict = shared.to_dict      # the resolved config as plain data (tuples as lists), for YAML and hashing
dump_yaml = shared.dump_yaml


def fingerprint(cfg: RunConfig) -> str:
    """16-hex fingerprint of what the config produces, the schema version and the package version."""
    flat = {}

    def walk(d, prefix):
        for k, v in d.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            elif f"{prefix}{k}" not in _SCHEDULING_KEYS:
                flat[f"{prefix}{k}"] = v
    walk(to_dict(cfg), "")
    blob = json.dumps({"config": flat, "schema": SCHEMA_VERSION, "package": __version__}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
