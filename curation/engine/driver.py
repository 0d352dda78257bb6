"""The engine: inputs -> a Ray Data plan (actor pool of supervised workers -> sink) -> ledger.

This is the only module that imports ``ray`` (Ray Data's ``map_batches``
keywords have changed often; they live here and nowhere else).

Plan: ``from_items(todo)`` -> ``map_batches(ObjectRunner, ActorPoolStrategy)``
(each actor owns a supervised child process that runs the fused stage chain
with per-object time and memory limits) -> ``map_batches(write_sink)`` (tasks
that write one samples shard + one ledger part per batch) -> the driver
collects the ledger rows for the funnel table. The CPU stages are fused into
one operator on purpose: the working mesh and 1.9M sample points never cross
the object store between stages, and a worker sets its stages up once.
"""

import datetime as dt
import logging
import os
import pickle
import time

import numpy as np

from curation import config as cfgmod
from curation.io import ids, storage
from curation.errors import ConfigError
from curation.io.inputs import discover_inputs
from curation.engine.progress import Progress
from curation.engine.sink import (COMPACT_EVERY_FILES, check_complete, compact_ledger, plan, read_ledger, reconcile,
                           retry_set, write_block)
from curation.engine.stages import Record, build_stages, segments
from curation.engine.worker import Supervisor

RESERVED_CPUS = 0.2  # left free for read and sink tasks: a plan whose actors claim every CPU hangs
BLOCK_ITEMS = 32     # most objects in one input block (see _run_ray)
SINK_TASKS_PER_WORKER = 0.25   # concurrent sink tasks per CPU worker (at least 2)
DECIDED_PER_PART = 512         # rows per ledger part for inputs decided without running (refused, lost)


# --------------------------------------------------------------------------
# Output folder
# --------------------------------------------------------------------------


def prepare_output(out, cfg) -> str:
    """Create the folder, check it was made with the same config, write config.yaml; return the fingerprint.
    ``out``: a local folder or an object-storage URL (``curation.io.storage.Folder``)."""
    out = storage.folder(out)
    fp = cfgmod.fingerprint(cfg)
    out.mkdir()
    stamp = out / "fingerprint.txt"
    if out.is_file(stamp) and out.read_text(stamp).strip() != fp:
        raise ConfigError(f"{out} holds results of another config (fingerprint {out.read_text(stamp).strip()}, "
                          f"now {fp}); use a new --output folder, or the same config to resume")
    out.write_text(out / "config.yaml", cfgmod.dump_yaml(cfg))
    out.write_text(stamp, fp + "\n")
    return fp


# --------------------------------------------------------------------------
# Workers
# --------------------------------------------------------------------------


def _record(item: dict) -> Record:
    return Record(source_uri=item["uri"], uid=item.get("uid"), license=item.get("license"),
                  attempts=int(item.get("attempts", 1)), source=item.get("source"),
                  expected_sha256=item.get("sha256"))


class ObjectRunner:
    """Ray Data callable class for a "cpu" segment: one supervised worker process per actor.

    Input rows are either new items (``uri``, ``uid``, ``license``, ``attempts``) or
    records pickled by the previous segment (``payload``).
    """

    def __init__(self, cfg, names, final: bool, counter=None):
        self._sup = Supervisor(cfg, names, final)
        self._final = final
        self._counter = counter if final else None

    def __call__(self, batch: dict) -> dict:
        out = []
        for rec in _records(batch):
            rec = _pass_on(self._sup.process(rec), self._final)
            _count(self._counter, [rec])
            out.append(rec)
        return _rows(out)

    def __del__(self):
        try:
            self._sup.stop()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


class IoRunner:
    """Ray Data callable class for an "io" segment (network-bound gates): many objects at once, in-process."""

    def __init__(self, cfg, names, final: bool, counter=None):
        self._stages, self._skipped = build_stages(cfg, names)
        for s in self._stages:
            s.setup()
        self._final = final
        self._counter = counter if final else None

    def __call__(self, batch: dict) -> dict:
        records = self.process_records(_records(batch))
        _count(self._counter, records)
        return _rows(records)

    def process_records(self, records: list[Record]) -> list[Record]:
        for stage in self._stages:
            records = stage.run_batch(records) if hasattr(stage, "run_batch") else [stage(r) for r in records]
        if self._final:
            for r in records:
                if r.is_pending:
                    r.status = "accepted"
                r.strip()
        return [_pass_on(r, self._final) for r in records]


def _count(counter, records: list[Record]) -> None:
    """Tell the run's progress counter (a Ray actor) about finished records; fire and forget."""
    if counter is not None and records:
        counter.add.remote([r.status for r in records])


class _Counter:
    """The run's progress counter: final-segment workers add statuses, the driver polls the counts."""

    def __init__(self):
        self.counts: dict[str, int] = {}

    def add(self, statuses: list[str]) -> None:
        for s in statuses:
            self.counts[s] = self.counts.get(s, 0) + 1

    def snapshot(self) -> dict:
        return dict(self.counts)


def _records(batch: dict) -> list[Record]:
    if "payload" in batch:
        return [pickle.loads(p) for p in batch["payload"]]
    n = len(batch["uri"])
    return [_record({k: _scalar(batch[k][i]) for k in batch}) for i in range(n)]


def _pass_on(rec: Record, final: bool) -> Record:
    if not final:
        rec.asset = None  # textures stay in the segment that rendered them
    return rec


def _rows(records: list[Record]) -> dict:
    return {"uri": np.array([r.source_uri for r in records], dtype=object),
            "payload": np.array([pickle.dumps(r, protocol=5) for r in records], dtype=object)}


def _scalar(v):
    if isinstance(v, np.generic):
        return v.item()
    return None if v is None or v == "" else v


def write_sink(batch: dict, out_dir: str, fingerprint: str, keep_meshes: bool) -> dict:
    """Ray Data task: write one block's shard and ledger part; return small summary columns."""
    records = [pickle.loads(p) for p in batch["payload"]]
    rows = write_block(records, out_dir, fingerprint, keep_meshes)
    return {"source_uri": np.array([r["source_uri"] for r in rows], dtype=object),
            "status": np.array([r["status"] for r in rows], dtype=object)}


# --------------------------------------------------------------------------
# Running
# --------------------------------------------------------------------------


def run(cfg, input_path: str, output: str, log=print, uids: list[str] | None = None, limit: int | None = None,
        command: str | None = None) -> dict:
    """Run the funnel over ``input_path`` into ``output``; returns the completeness check and timings.
    ``uids``/``limit``: run only the inputs with these uids (or uris), and at most the first ``limit``."""
    build_stages(cfg)  # validate before anything starts
    out = storage.Folder(output).resolved()     # a local folder, or s3:// gs:// hf:// (curation/io/storage.py)
    fp = prepare_output(out, cfg)
    if command:   # every invocation that wrote here, for the dataset card and for whoever resumes it
        out.append_text(out / "commands.log",
                        f"{dt.datetime.now(dt.timezone.utc):%Y-%m-%dT%H:%M:%SZ}\t{ids.printable(command)}\n")
    notes: list[str] = []
    inputs = discover_inputs(input_path, exclude=out.root if out.local else out.uri, notes=notes, uids=uids,
                             limit=limit)
    for note in notes:
        log(note)
    cur = reconcile(out, fp, dedup=cfg.engine.dedup)
    todo, skipped = plan(inputs, cur, cfg.engine.max_attempts)
    reconcile(out, fp, retry=retry_set(todo, cur))
    refused = [t for t in todo if t.get("reject")]
    todo = [t for t in todo if not t.get("reject")]
    log(f"inputs: {len(inputs)}  to run: {len(todo)}  refused before running: {len(refused)}  "
        f"already final: {skipped['final']}  out of attempts: {skipped['out_of_attempts']}  fingerprint: {fp}")
    _record_refused(refused, out, fp)
    t0 = time.monotonic()
    error = None
    try:
        if todo:
            if cfg.engine.in_process:
                _run_in_process(cfg, todo, out, fp, log)
            else:
                _run_ray(cfg, todo, out, fp, log)
    except Exception as e:  # noqa: BLE001 - the cluster died under us: account for every object, then say so
        error = f"{type(e).__name__}: {str(e)[:500]}"
        log(f"engine error, unfinished objects are recorded as error.lost (rerun to retry them): {error}")
    try:
        _record_lost(todo, out, fp, f"no result reached the sink ({error})" if error else "no result reached the sink")
    except Exception as e:  # noqa: BLE001 - the output storage itself failed: say so; a rerun retries what is missing
        error = (error + "; " if error else "") + f"recording lost objects failed: {type(e).__name__}: {str(e)[:300]}"
        log(f"engine error: {error}")
    reconcile(out, fp, dedup=cfg.engine.dedup)
    check = check_complete(out, inputs)
    check["engine_error"] = error
    check["seconds"] = time.monotonic() - t0
    check["inputs"] = len(inputs)
    return check


def _run_in_process(cfg, todo: list[dict], out: "storage.Folder", fp: str, log=print) -> None:
    segs = segments(cfg)
    runners = []
    for k, (pool, names) in enumerate(segs):
        final = k == len(segs) - 1
        runners.append(Supervisor(cfg, names, final) if pool == "cpu" else IoRunner(cfg, names, final))
    progress = Progress(len(todo), log, every_s=cfg.engine.progress_every_s).start()
    try:
        block, blocks = [], 0
        for item in todo:
            rec = _record(item)
            for k, r in enumerate(runners):
                final = k == len(runners) - 1
                rec = _pass_on(r.process(rec), final) if isinstance(r, Supervisor) else r.process_records([rec])[0]
            block.append(rec)
            progress.add([rec.status])
            if len(block) >= cfg.engine.rows_per_shard:
                write_block(block, out, fp, cfg.engine.keep_meshes)
                block = []
                blocks += 1
                if blocks % COMPACT_EVERY_FILES == 0:
                    compact_ledger(out, fp, min_files=COMPACT_EVERY_FILES)
        if block:
            write_block(block, out, fp, cfg.engine.keep_meshes)
    finally:
        progress.finish()
        for r in runners:
            if isinstance(r, Supervisor):
                r.stop()


def _init_ray(cfg) -> None:
    import ray

    if ray.is_initialized():
        return
    address = cfg.engine.ray_address or None
    if address is None and not os.environ.get("RAY_ADDRESS"):
        address = "local"   # never join a cluster some `ray start` left running on this machine (RAY_ADDRESS=auto does)
    kw = {}
    if address == "local":
        kw["include_dashboard"] = False  # a local Ray for this run only
    _quiet_native_stderr()
    ray.init(address=address, log_to_driver=False, logging_level="ERROR", **kw)


# Lines Ray's C++ core worker prints to the driver's stderr that a user cannot act on: Ray Data always puts an
# actor pool's constructor in the object store (ray-project/ray#53727), and the core worker says so at start.
_NOISE = (b"has constructor arguments in the object store",)
_quieted = False


def _quiet_native_stderr() -> None:
    """Route file descriptor 2 through a thread that drops the ``_NOISE`` lines (the C++ side writes to the fd
    directly, so Python's logging cannot filter it). Everything else passes through unchanged, as it comes."""
    global _quieted
    if _quieted or os.environ.get("CURATE_RAW_STDERR"):
        return
    import threading

    read_fd, write_fd = os.pipe()
    real = os.dup(2)
    os.dup2(write_fd, 2)
    os.close(write_fd)

    def pump():
        while True:
            try:
                chunk = os.read(read_fd, 65536)
            except OSError:
                return
            if not chunk:
                return
            if any(n in chunk for n in _NOISE):
                chunk = b"".join(line for line in chunk.splitlines(keepends=True) if not any(n in line for n in _NOISE))
            os.write(real, chunk)

    threading.Thread(target=pump, daemon=True, name="curate-stderr").start()
    _quieted = True


def _run_ray(cfg, todo: list[dict], out: "storage.Folder", fp: str, log=print) -> None:
    import ray
    import ray.data

    _init_ray(cfg)
    logging.getLogger("ray.data").setLevel(logging.WARNING)
    logging.getLogger("ray.data._internal.progress").setLevel(logging.ERROR)  # "progress bars disabled": ours are on
    ctx = ray.data.DataContext.get_current()
    ctx.enable_progress_bars = False
    ctx.print_on_execution_start = False
    n = cfg.engine.num_workers or _default_workers(ray.cluster_resources().get("CPU", 1), cfg.engine.cpus_per_worker)
    items = [{"uri": t["uri"], "uid": t.get("uid") or "", "license": t.get("license") or "",
              "source": t.get("source") or "", "sha256": t.get("sha256") or "",
              "attempts": int(t["attempts"])} for t in todo]
    # Small input blocks: a worker's results reach the sink when its block is done, and a lost worker costs
    # only its block; 8 blocks per worker at least, at most BLOCK_ITEMS objects each.
    per_block = max(1, min(BLOCK_ITEMS, len(items) // (8 * n)))
    ds = ray.data.from_items(items, override_num_blocks=max(1, -(-len(items) // per_block)))
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    here = NodeAffinitySchedulingStrategy(node_id=ray.get_runtime_context().get_node_id(), soft=False)
    counter = ray.remote(num_cpus=0)(_Counter).options(scheduling_strategy=here).remote()  # lives and dies with us
    segs = segments(cfg)
    for k, (pool, names) in enumerate(segs):
        kw = {"cfg": cfg, "names": names, "final": k == len(segs) - 1, "counter": counter}
        if pool == "cpu":
            ds = ds.map_batches(ObjectRunner, fn_constructor_kwargs=kw, batch_size=1, batch_format="numpy",
                                compute=ray.data.ActorPoolStrategy(size=n), num_cpus=cfg.engine.cpus_per_worker)
        else:
            ds = ds.map_batches(IoRunner, fn_constructor_kwargs=kw, batch_size=max(1, cfg.vlm.concurrency),
                                batch_format="numpy", compute=ray.data.ActorPoolStrategy(size=1), num_cpus=0.05)
    # A bounded pool of sink tasks: left unbounded, Ray starts a worker process (~230 MB) per concurrent
    # 0.05-CPU task, dozens on a small node.
    sinks = ray.data.TaskPoolStrategy(size=max(2, int(n * SINK_TASKS_PER_WORKER)))
    ds = ds.map_batches(write_sink, batch_size=cfg.engine.rows_per_shard, batch_format="numpy", num_cpus=0.05,
                        memory=int(cfg.engine.sink_memory_mb * 2**20), compute=sinks,
                        fn_kwargs={"out_dir": out.uri, "fingerprint": fp, "keep_meshes": cfg.engine.keep_meshes})
    progress = Progress(len(items), log, every_s=cfg.engine.progress_every_s,
                        source=lambda: ray.get(counter.snapshot.remote(), timeout=10)).start()
    compactor = _Compactor(out, fp).start()
    committed: dict[str, int] = {}
    try:
        for batch in ds.iter_batches(batch_size=None, batch_format="numpy"):
            for status in batch["status"]:
                committed[str(status)] = committed.get(str(status), 0) + 1
    finally:
        compactor.stop()
        progress.finish(committed)


class _Compactor:
    """Merges the ledger's small parts while a Ray run writes them (every ``every_s`` seconds, when
    ``sink.COMPACT_EVERY_FILES`` have piled up), so a long run's ledger stays a handful of files."""

    def __init__(self, out: "storage.Folder", fp: str, every_s: float = 15.0):
        import threading

        self.out, self.fp, self.every_s = out, fp, every_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="curate-compactor")

    def _loop(self) -> None:
        while not self._stop.wait(self.every_s):
            try:
                if len(self.out.glob("ledger")) >= COMPACT_EVERY_FILES:
                    compact_ledger(self.out, self.fp, min_files=COMPACT_EVERY_FILES)
            except Exception:  # noqa: BLE001 - compaction is an optimisation; the end-of-run reconcile compacts too
                pass

    def start(self) -> "_Compactor":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def _default_workers(cpus: float, per_worker: float) -> int:
    return max(1, int((cpus - RESERVED_CPUS) // per_worker))


def _write_decided(items: list[dict], out: "storage.Folder", fp: str, verdict) -> None:
    """Ledger rows for inputs decided without a result: ``verdict(item)`` gives (code, message)."""
    recs = []
    for item in items:
        rec = _record(item)
        rec.decide(*verdict(item))
        recs.append(rec)
    for k in range(0, len(recs), DECIDED_PER_PART):
        write_block(recs[k:k + DECIDED_PER_PART], out, fp, keep_meshes=False)


def _record_refused(items: list[dict], out: "storage.Folder", fp: str) -> None:
    """Inputs refused before running (``item["reject"]``) get their rejected rows."""
    _write_decided(items, out, fp, lambda item: item["reject"])


def _record_lost(todo: list[dict], out: "storage.Folder", fp: str, message: str) -> None:
    """An input that was run but has no ledger row (a node, the sink or the cluster died) gets an error.lost row."""
    tbl = read_ledger(out, columns=["source_uri"])
    have = set(tbl.column("source_uri").to_pylist()) if tbl is not None else set()
    _write_decided([t for t in todo if t["uri"] not in have], out, fp, lambda _: ("error.lost", message))


def run_one(cfg, path: str, isolate: bool = True) -> Record:
    """One object through the chain (no Ray); isolated in a worker process unless ``isolate`` is False."""
    rec = Record(source_uri=path if storage.is_remote(path) else ids.source_uri(os.path.abspath(path)))
    if isolate:
        sup = Supervisor(cfg)
        try:
            return sup.process(rec)
        finally:
            sup.stop()
    from curation.engine.stages import run_chain

    stages, skipped = build_stages(cfg)
    for s in stages:
        s.setup()
    if skipped:
        rec.info["skipped_stages"] = skipped
    return run_chain(stages, rec)
