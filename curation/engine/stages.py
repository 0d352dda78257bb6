"""Funnel stages: one small class per step, engine-agnostic (no Ray here).

A stage has a ``name``, a ``pool`` (which worker kind runs it), ``__init__(cfg)``
that is cheap and picklable, ``setup()`` once per worker process (an ONNX
session, an HTTP client) and ``run(record) -> record``, the only method an
author writes. The base class owns the bookkeeping: it passes decided records
through untouched, times the step, turns ``Reject`` into a ledger reason and
any other exception into ``error.crashed`` with the type and message. The
per-object time and memory limits are enforced one level up, by the worker
supervisor (``curation/engine/worker.py``), which can kill a process that a native
library has wedged.

A custom stage is named in ``engine.stages`` as ``package.module:Class``.
"""

import dataclasses
import hashlib
import importlib
import json
import time

import numpy as np

from curation.config import RunConfig
from curation.errors import ConfigError, Reject
from schemas.reasons import status_for

PENDING = "pending"


@dataclasses.dataclass
class Record:
    """One input object on its way through the funnel.

    Geometry fields are in the normalized frame once ``normalize`` has run.
    ``vertices``/``faces``: the working mesh, (n, 3) float64 / (m, 3) int64.
    ``asset``: the loaded asset (appearance for renders), vertices in the same
    frame as ``vertices`` until repair replaces the working mesh.
    """

    source_uri: str
    uid: str | None = None
    license: str | None = None
    attempts: int = 1
    sha256: str | None = None
    source: str | None = None            # where the object comes from (Objaverse: sketchfab, github, ...)
    expected_sha256: str | None = None   # the manifest's sha256: load rejects other bytes (load.checksum_mismatch)
    status: str = PENDING
    reason: str | None = None
    message: str = ""
    metrics: dict = dataclasses.field(default_factory=dict)
    seconds: dict = dataclasses.field(default_factory=dict)
    info: dict = dataclasses.field(default_factory=dict)
    asset: object = None
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    center: np.ndarray | None = None
    scale: float | None = None
    rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    out: dict = dataclasses.field(default_factory=dict)   # columns for the samples row
    peak_rss_mb: float | None = None
    worker: str = ""

    @property
    def is_pending(self) -> bool:
        return self.status == PENDING

    def decide(self, code: str, message: str = "") -> None:
        """Mark the record rejected (data problem) or failed (``error.*``) with ``code``."""
        self.status = status_for(code)
        self.reason = code
        self.message = message[:2000]

    def add_metrics(self, stage: str, metrics: dict) -> None:
        """Numeric metrics go to ``metrics`` as '<stage>.<key>'; other values to ``info``."""
        for k, v in (metrics or {}).items():
            if isinstance(v, (bool, np.bool_)):
                self.metrics[f"{stage}.{k}"] = float(v)
            elif isinstance(v, (int, float, np.integer, np.floating)):
                self.metrics[f"{stage}.{k}"] = float(v)
            elif k.startswith("seconds_"):
                continue
            else:
                self.info[f"{stage}.{k}"] = v if isinstance(v, (str, list, dict)) else str(v)

    def strip(self) -> "Record":
        """Drop the heavy working state that the sink does not store."""
        self.asset = None
        if self.status != "accepted":
            self.vertices = self.faces = None
            self.out = {}
        return self


class Stage:
    """Base class: bookkeeping around ``run``. Subclasses set ``name`` and write ``run``."""

    name = "stage"
    pool = "cpu"

    def __init__(self, cfg: RunConfig):
        self.cfg = cfg

    def setup(self) -> None:
        """Once per worker process, before the first record."""

    def is_enabled(self) -> bool:
        return True

    def run(self, record: Record) -> Record:
        raise NotImplementedError

    def __call__(self, record: Record) -> Record:
        if not record.is_pending:
            return record
        t0 = time.perf_counter()
        try:
            record = self.run(record)
        except Reject as r:
            record.add_metrics(self.name, r.metrics)
            record.decide(r.code, r.detail)
        except MemoryError as e:
            record.decide("error.memory", f"{self.name}: MemoryError: {e}")
        except Exception as e:  # noqa: BLE001 - any bug in a stage becomes this object's ledger row
            record.decide("error.crashed", f"{self.name}: {type(e).__name__}: {e}")
        record.seconds[self.name] = record.seconds.get(self.name, 0.0) + time.perf_counter() - t0
        return record


def object_seed(uid: str, fingerprint: str, salt: str = "") -> int:
    """A 63-bit seed from the object id and the config fingerprint: reruns give identical rows."""
    h = hashlib.sha256(f"{uid}|{fingerprint}|{salt}".encode()).digest()
    return int.from_bytes(h[:8], "little") >> 1


def stage_seed(uid: str, stage: str, run_seed: int) -> int:
    """The per-object seed of ``stage`` under a config's ``<section>.seed`` (0 gives ``object_seed(uid, "", stage)``)."""
    return object_seed(uid, str(run_seed) if run_seed else "", stage)


# --------------------------------------------------------------------------
# The funnel steps
# --------------------------------------------------------------------------


class LoadStage(Stage):
    name = "load"

    def run(self, record):
        from curation.constants import MESH_EXTENSIONS
        from curation.io import storage
        from curation.io.ids import local_path
        from curation.io.load import load_mesh, sha256_file
        from curation.io.checks import check_file

        path = local_path(record.source_uri)
        fetched = None
        try:
            if storage.is_remote(path):    # sized with an info call, then downloaded whole (never over max_bytes)
                fetched = storage.read_object(path, self.cfg.load.max_bytes, MESH_EXTENSIONS)
                record.sha256 = hashlib.sha256(fetched.data).hexdigest()
            else:
                check_file(path, self.cfg.load.max_bytes)  # refused by size before a single byte is hashed
                record.sha256 = sha256_file(path)
            record.uid = record.uid or record.sha256
            if record.expected_sha256 and record.sha256 != record.expected_sha256.lower():
                raise Reject("load.checksum_mismatch", f"the file's sha256 is {record.sha256}; "
                             f"the manifest gives {record.expected_sha256[:64]}")
            asset, metrics = load_mesh(path, self.cfg.load, fetched)
        except storage.StorageError as e:   # may pass: failed, retried on the next run
            raise Reject("error.storage", str(e)) from None
        record.add_metrics(self.name, metrics)
        for k, v in (asset.info or {}).items():
            record.info[f"load.{k}"] = v if isinstance(v, (str, int, float, bool, list, dict)) else str(v)
        record.asset = asset
        record.vertices, record.faces = asset.vertices, asset.faces
        record.out["n_vertices_in"] = int(len(asset.vertices))
        record.out["n_faces_in"] = int(len(asset.faces))
        return record


class NormalizeStage(Stage):
    name = "normalize"

    def run(self, record):
        from curation.geometry.normalize import normalize

        v, center, scale, metrics = normalize(record.vertices, self.cfg.normalize)
        record.add_metrics(self.name, metrics)
        record.vertices, record.center, record.scale = v, np.asarray(center, dtype=np.float64), float(scale)
        if record.asset is not None:
            record.asset.vertices = v
        return record


def _loaded_parts(record: Record) -> tuple | None:
    """(vertices, faces) of the loaded asset, where the geometry gate counts parts (repair fuses touching parts into
    one surface); None without an asset."""
    asset = record.asset
    return (asset.vertices, asset.faces) if asset is not None else None


class RepairStage(Stage):
    """Watertight sparse-voxel repair; with repair disabled, only already-closed meshes pass."""

    name = "repair"

    def run(self, record):
        from curation.geometry.metrics import mesh_stats

        stats = mesh_stats(record.vertices, record.faces)
        closed = bool(stats["is_watertight"]) and bool(stats.get("is_manifold", True)) and stats.get("volume", 1) > 0
        record.out["was_watertight"] = closed
        record.add_metrics(self.name, {f"in_{k}": v for k, v in stats.items()})
        if not self.cfg.repair.enabled:
            if not closed:
                raise Reject("repair.not_configured", f"{stats['n_boundary_edges']} boundary edges, "
                             f"{stats['n_nonmanifold_edges']} non-manifold edges")
            return record
        from curation.repair.watertight import make_watertight

        self._gate_before_repair(record)
        v, f, metrics = make_watertight(record.vertices, record.faces, self.cfg.repair, self._gate_before_budget(record))
        if not metrics.get("budget_fallback"):          # info repair.budget_fallback only when the budget was refused
            metrics = {k: val for k, val in metrics.items() if k != "budget_fallback"}
        record.add_metrics(self.name, metrics)
        if not (metrics["is_watertight"] and metrics["is_manifold"]):   # the fast check (same definition as
            raise Reject("repair.not_watertight", "output is not closed and 2-manifold")   # mesh_stats, tested)
        record.vertices, record.faces = v, f
        return record

    def _gate_can_reject(self) -> bool:
        g = self.cfg.geometry
        return g.enabled and not g.score_only and "geometry" in self.cfg.engine.stages

    def _gate_before_repair(self, record) -> None:
        """The geometry gate's ``too_many_parts`` rule on the loaded parts (where the gate counts them), when that gate
        runs later and may reject: a soup of parts costs no repair (soup.stl: 83 CPU-s of repair and budget). Its
        counts go in as the gate's own (``geometry.n_parts``), with ``geometry.before_repair`` 1."""
        if not self._gate_can_reject():
            return
        from curation.filters.geometry import parts_before_repair

        v, f = _loaded_parts(record) or (record.vertices, record.faces)   # before the repair, the same mesh
        verdict = parts_before_repair(v, f, self.cfg.geometry)
        if verdict is not None:
            record.add_metrics("geometry", {**verdict.metrics, "before_repair": True})
            raise Reject(verdict.code, verdict.detail)

    def _gate_before_budget(self, record):
        """The geometry gate's rules on the un-budgeted repair (``filters.geometry.rules_before_budget``), when that gate
        runs later and may reject: what it rejects there pays no face budget (thin shells: moebius, face_scan, beetle;
        primitives and ground planes: sphere, crate, unit_cube, house_scene). The shape rules are asked only when no
        canonicalization runs in between (the ground plane and axis-aligned faces depend on the pose). The scores go
        in as the gate's own (``geometry.*``), with ``geometry.before_budget`` 1."""
        g, stages = self.cfg.geometry, self.cfg.engine.stages
        if not self._gate_can_reject():
            return None
        pose_final = not (self.cfg.canonicalize.enabled and "canonicalize" in stages)
        parts = _loaded_parts(record)            # as the gate measures them

        def gate(v, f, topo, metrics):
            from curation.filters.geometry import rules_before_budget

            verdict = rules_before_budget(v, f, topo["area"], topo["volume"], g, parts, pose_final)
            if verdict is not None:
                record.add_metrics("geometry", {**verdict.metrics, "before_budget": True})
                raise Reject(verdict.code, verdict.detail, metrics=metrics)
        return gate


class CanonicalizeStage(Stage):
    name = "canonicalize"

    def is_enabled(self):
        return self.cfg.canonicalize.enabled

    def setup(self):
        from curation.canon.canonicalize import make_canonicalizer

        self._canon = make_canonicalizer(self.cfg.canonicalize)
        self._canon.setup()

    def check(self):
        """A file-convention decision needs a calibration fitted for the configured method and model."""
        from curation.canon.canonicalize import make_canonicalizer

        canon = make_canonicalizer(self.cfg.canonicalize)
        if self.cfg.canonicalize.trust_file and canon.calibration() is None:
            raise ConfigError("canonicalize.trust_file needs a calibration fitted for this method and model "
                              f"({canon.fingerprint()}): fit one with `python -m curation.canon.training.protocol "
                              "fit` and set canonicalize.calibration_path, or set canonicalize.trust_file=false")

    def run(self, record):
        seed = object_seed(record.uid, "", self.name)
        cfg = self.cfg.canonicalize
        asset = record.asset            # the loaded mesh, in the working mesh's frame (repair keeps the frame)
        loaded = cfg.geometry == "loaded" and asset is not None and len(asset.faces) > 0
        v, f = (asset.vertices, asset.faces) if loaded else (record.vertices, record.faces)
        # the file's own origin in the working frame (the normalizer moved it to -center * scale): where its pivot was
        origin = np.zeros(3) if record.center is None else -np.asarray(record.center, float) * record.scale
        rot, confidence, metrics = self._canon(v, f, seed, str(record.info.get("load.format", "")), origin)
        metrics["geometry"] = "loaded" if loaded else "repaired"
        record.add_metrics(self.name, metrics)
        record.add_metrics(self.name, {"confidence": confidence})
        rot = np.asarray(rot, dtype=np.float64)
        record.rotation = rot
        self._turn(record, rot)
        record.out["canonical_method"] = str(metrics.get("method", self.cfg.canonicalize.method))
        record.out["canonical_confidence"] = float(confidence)
        if confidence < getattr(cfg, "min_confidence", 0.0):
            record.info["canonicalize.low_confidence"] = True
            if getattr(cfg, "on_low_confidence", "flag") == "reject":
                raise Reject("canonicalize.low_confidence", f"confidence {confidence:.3f}")
        return record


    def _turn(self, record, rot: np.ndarray) -> None:
        """Turn the working and loaded meshes by ``rot`` and normalize the turned pose again: a turn that is no quarter
        turn (a tilted file stood up) reaches out of the normalized box (up to sqrt(3) of it), where the samples'
        space box and grid would not cover it. The new box is measured on the mesh the normalizer measured (the
        loaded one), and folded into ``center`` and ``scale`` so that ``x_src = (R.T @ x_norm) / scale + center``
        still holds (schemas/samples.py)."""
        from curation.geometry.normalize import normalize

        turned = record.vertices @ rot.T
        loaded = record.asset.vertices @ rot.T if record.asset is not None and record.asset.vertices is not \
            record.vertices else None
        ref = loaded if loaded is not None and len(loaded) else turned
        _, c2, s2, _ = normalize(ref, self.cfg.normalize)
        record.vertices = (turned - c2) * s2
        if loaded is not None:
            record.asset.vertices = (loaded - c2) * s2
        elif record.asset is not None:
            record.asset.vertices = record.vertices
        if record.center is not None:
            record.center = record.center + (c2 @ rot) / record.scale
            record.scale = record.scale * s2
        record.add_metrics(self.name, {"rescale": float(s2)})


class FilterStage(Stage):
    """A gate: ``score`` measures, ``decide`` thresholds; score-only mode records and keeps all."""

    section = ""

    def is_enabled(self):
        return getattr(self.cfg, self.section).enabled

    def score(self, record) -> dict:
        raise NotImplementedError

    def decide(self, scores: dict):
        raise NotImplementedError

    def run(self, record):
        self.apply_scores(record, self.score(record))
        return record

    def apply_scores(self, record: Record, scores: dict) -> None:
        """Record the scores; reject unless score-only (then note what the gate would have done)."""
        prefix = f"{self.name}_"
        record.add_metrics(self.name, {k[len(prefix):] if k.startswith(prefix) else k: v for k, v in scores.items()})
        verdict = self.decide(scores)
        if verdict is not None and not getattr(self.cfg, self.section).score_only:
            record.add_metrics(self.name, verdict.metrics)
            record.decide(verdict.code, verdict.detail)
        elif verdict is not None:
            record.info[f"{self.name}.would_reject"] = verdict.code


class GeometryFilterStage(FilterStage):
    name = section = "geometry"

    def score(self, record):
        from curation.filters.geometry import score_geometry

        return score_geometry(record.vertices, record.faces, self.cfg.geometry, parts_mesh=_loaded_parts(record))

    def decide(self, scores):
        from curation.filters.geometry import decide_geometry

        return decide_geometry(scores, self.cfg.geometry)


class VaeFilterStage(FilterStage):
    name = section = "vae"

    def setup(self):
        from curation.filters.vae import VaeFilter

        self._vae = VaeFilter(self.cfg.vae)
        self._vae.setup()

    def score(self, record):
        seed = stage_seed(record.uid, self.name, self.cfg.vae.seed)
        return self._vae.score(record.vertices, record.faces, None, seed)

    def decide(self, scores):
        return self._vae.decide(scores)


class RenderStage(Stage):
    """Condition renders of the asset as its author textured it (same frame as the working mesh).

    The loaded asset, not the repaired mesh, is rendered: its textures index the
    loader's triangles, and a generator conditions on what the asset looks like.
    """

    name = "render"

    def is_enabled(self):
        return self.cfg.render.enabled

    def run(self, record):
        from curation import render

        cfg = self.cfg.render
        asset = record.asset
        v, f = (asset.vertices, asset.faces) if asset is not None else (record.vertices, record.faces)
        cams = render.condition_cameras(cfg.n_views, stage_seed(record.uid, self.name, cfg.seed), cfg.distance)
        images = render.render_views(v, f, cams, cfg.fov_deg, cfg.resolution, asset=asset, cfg=cfg)
        if not images.size or int(images[..., 3].max()) == 0:
            raise Reject("render.failed", "no pixel covered")
        record.out["render_png"] = [render.encode_png(im) for im in images]
        record.out["render_cam2world"] = np.asarray(cams, dtype=np.float32)
        record.out["render_fov_deg"] = float(cfg.fov_deg)
        record.out["render_resolution"] = int(cfg.resolution)
        if VlmFilterStage(self.cfg).is_enabled():
            record.out["_vlm_grid"] = vlm_grid(record, self.cfg)
        return record


class VlmFilterStage(FilterStage):
    name = section = "vlm"
    pool = "io"

    def is_enabled(self):
        from curation.filters.vlm import is_configured

        return self.cfg.vlm.enabled and is_configured(self.cfg.vlm)

    def setup(self):
        from curation.filters.vlm import VlmJudge

        self._judge = VlmJudge(self.cfg.vlm)
        self._judge.setup()

    def score(self, record):
        grid = record.out.get("_vlm_grid") or vlm_grid(record, self.cfg)
        return self._judge.score(grid, record.sha256)

    def decide(self, scores):
        return self._judge.decide(scores)

    def run_batch(self, records: list[Record]) -> list[Record]:
        """Judge many objects at once (bounded by ``vlm.concurrency``); same bookkeeping as ``__call__``."""
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=max(1, self.cfg.vlm.concurrency)) as pool:
            return list(pool.map(self, records))


def vlm_grid(record: Record, cfg: RunConfig) -> bytes:
    """A labeled 2x2 grid (front, right, back, left) of the asset for the VLM judge, PNG bytes."""
    from curation import render

    asset = record.asset
    v, f = (asset.vertices, asset.faces) if asset is not None else (record.vertices, record.faces)
    cams = render.orbit_cameras(4, distance=cfg.render.distance)
    images = render.render_views(v, f, cams, cfg.render.fov_deg, cfg.render.resolution, asset=asset, cfg=cfg.render)
    return render.grid_image(images, ["front", "right", "back", "left"])


class SampleStage(Stage):
    name = "sample"

    def run(self, record):
        from curation.geometry.metrics import mesh_stats
        from curation.repair.check import check_topology
        from curation.sampling.sample import sample_object

        seed = object_seed(record.uid, "", self.name)
        arrays, metrics = sample_object(record.vertices, record.faces, self.cfg.sample, seed)
        record.add_metrics(self.name, metrics)
        record.out.update(arrays)
        # the compiled check (0.14 s on 614 K faces against mesh_stats' 1.6 s); its parts need a closed,
        # consistently wound mesh (n_components -1 otherwise: then mesh_stats, which counts any mesh's parts)
        stats = check_topology(record.vertices, record.faces)
        stats.update(n_vertices=len(record.vertices), n_faces=len(record.faces))
        if stats["n_components"] < 0:
            stats = mesh_stats(record.vertices, record.faces)
        record.out.update(n_vertices=int(stats["n_vertices"]), n_faces=int(stats["n_faces"]),
                          n_components=int(stats["n_components"]), area=float(stats["area"]),
                          volume=float(stats["volume"]))
        return record


STAGES = {cls.name: cls for cls in (LoadStage, NormalizeStage, RepairStage, CanonicalizeStage,
                                     GeometryFilterStage, VaeFilterStage, RenderStage, VlmFilterStage, SampleStage)}


def resolve_stage(name: str):
    """A stage class by funnel name or ``package.module:Class`` path."""
    if name in STAGES:
        return STAGES[name]
    if ":" in name:
        mod, _, attr = name.partition(":")
        try:
            cls = getattr(importlib.import_module(mod), attr)
        except (ImportError, AttributeError) as e:
            raise ConfigError(f"engine.stages: cannot import {name!r} ({e})") from None
        if not (isinstance(cls, type) and issubclass(cls, Stage)):
            raise ConfigError(f"engine.stages: {name!r} is not a curation.engine.stages.Stage subclass")
        return cls
    raise ConfigError(f"engine.stages: unknown stage {name!r}; known: {sorted(STAGES)} or 'module:Class'")


def build_stages(cfg: RunConfig, names: tuple[str, ...] | list[str] | None = None) -> tuple[list[Stage], list[str]]:
    """The enabled stages (of ``names``, default the whole config) in order, and the config's disabled names.

    Validates the stage list, so a bad config fails before Ray starts.
    """
    stages = [resolve_stage(n)(cfg) for n in cfg.engine.stages]
    if not stages or stages[0].name != "load":
        raise ConfigError("engine.stages must start with 'load'")
    if not any(isinstance(s, SampleStage) or ":" in n for s, n in zip(stages, cfg.engine.stages)):
        raise ConfigError("engine.stages must include 'sample': an accepted object's samples row comes from it")
    skipped = [s.name for s in stages if not s.is_enabled()]  # reported on every record, whatever the segment
    for s in stages:
        if s.is_enabled() and hasattr(s, "check"):     # a stage's own config checks (files, calibrations)
            s.check()
    if names is not None:
        stages = [s for s, n in zip(stages, cfg.engine.stages) if n in names]
    return [s for s in stages if s.is_enabled()], skipped


def segments(cfg: RunConfig) -> list[tuple[str, list[str]]]:
    """Enabled stages grouped into runs of the same pool: [(pool, [stage spec, ...]), ...].

    Each segment becomes one engine operator: "cpu" segments run in supervised
    worker processes, "io" segments (network-bound gates) run many objects at once.
    """
    out: list[tuple[str, list[str]]] = []
    for spec in cfg.engine.stages:
        stage = resolve_stage(spec)(cfg)
        if not stage.is_enabled():
            continue
        if out and out[-1][0] == stage.pool:
            out[-1][1].append(spec)
        else:
            out.append((stage.pool, [spec]))
    return out


def run_chain(stages: list[Stage], record: Record, final: bool = True) -> Record:
    """Run ``record`` through ``stages``; on the last segment a record still pending is accepted."""
    for stage in stages:
        record = stage(record)
    if final and record.is_pending:
        record.status = "accepted"
    return record.strip() if final else record


def info_json(record: Record) -> str:
    return json.dumps({k: v for k, v in record.info.items() if v is not None}, sort_keys=True, default=str)
