"""The two-table sink and the ledger's bookkeeping (resume, retries, reconciliation).

Per block of finished records the sink writes, each atomically (locally a temporary
name, then rename; on object storage one upload of the whole file, which appears
all at once), in this order: the watertight meshes (``meshes/<uid>.ply``), the
samples shard (``samples/part-*.parquet``, accepted rows) and last the ledger
part (``ledger/part-*.parquet``, every row). The ledger part is the commit
point: an object is done once its ledger row exists. A shard that no ledger row
names (the process died between the two writes) is an orphan and is moved to
``history/orphans/`` by :func:`reconcile`, so no object is ever counted twice.
Every file goes through ``curation.io.storage.Folder``: the output may be a local
folder or an ``s3://``/``gs://``/``hf://`` prefix.
"""

import datetime as dt
import hashlib
import json
import uuid
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.io.ids import file_stem, printable
from curation.io.storage import Folder, folder
from curation.engine.stages import Record, info_json
from schemas import io as sio
from schemas.ledger import FINAL_STATUSES
from schemas.samples import SCHEMA as SAMPLES_SCHEMA

from curation.engine.ledger import COMPACT_PREFIX, HISTORY, LEDGER, current_rows, ledger_files, read_ledger  # noqa: F401

SAMPLES, MESHES = "samples", "meshes"
MESH_FILE_EXTENSIONS = (".glb", ".ply")     # what write_mesh writes, and the binary PLY earlier runs wrote
KEY_COLUMNS = ["source_uri", "finished_at", "status", "sha256", "shard", "uid", "attempts"]  # what resume needs
COMPACT_SMALL_ROWS = 20_000     # ledger files with fewer rows are merged by compaction; larger ones are kept
COMPACT_EVERY_FILES = 32        # during a run, compact once this many small ledger files have piled up


def _now() -> dt.datetime:
    return dt.datetime.now(dt.timezone.utc)


def samples_row(rec: Record, fingerprint: str) -> dict:
    """The samples-table row of an accepted record (float16 normals and SDF values)."""
    row = {k: v for k, v in rec.out.items() if k in SAMPLES_SCHEMA.names}
    for k in list(row):
        if k == "surface_normals" or (k.startswith("sdf_") and k.endswith("_values")):
            row[k] = np.asarray(row[k], dtype=np.float16)
        elif k.endswith("_points"):
            row[k] = np.asarray(row[k], dtype=np.float32)
    row.update(uid=rec.uid, sha256=rec.sha256, source_uri=rec.source_uri, license=rec.license, source=_text(rec.source),
               config_fingerprint=fingerprint, center=[float(x) for x in rec.center], scale=float(rec.scale),
               rotation=[float(x) for x in np.asarray(rec.rotation).reshape(-1)])
    row.setdefault("canonical_method", "none")
    return row


def ledger_row(rec: Record, fingerprint: str, shard: str | None) -> dict:
    seconds = {k: float(v) for k, v in rec.seconds.items() if k != "total"}
    total = rec.seconds.get("total", sum(seconds.values()))
    text = _text
    return dict(uid=text(rec.uid), sha256=rec.sha256, source_uri=text(rec.source_uri), license=text(rec.license),
                source=text(rec.source), status=rec.status, reason=rec.reason, message=text(rec.message) or None,
                attempts=int(rec.attempts),
                config_fingerprint=fingerprint, shard=shard if rec.status == "accepted" else None,
                finished_at=_now(), seconds_total=float(total), seconds=seconds,
                metrics={text(k): float(v) for k, v in rec.metrics.items() if np.isfinite(v)},
                info=text(info_json(rec)), peak_rss_mb=rec.peak_rss_mb, worker=text(rec.worker) or None)


def _text(v):
    """A string Parquet can store (undecodable bytes escaped), or None."""
    return None if v is None else printable(str(v))


def _storable(tbl: pa.Table) -> pa.Table:
    """``tbl`` itself, or ValueError naming the first required column it leaves empty (Parquet would refuse it)."""
    for f in tbl.schema:
        if not f.nullable and tbl.column(f.name).null_count:
            raise ValueError(f"required column {f.name!r} is empty")
    return tbl


def _minimal_row(rec: Record, fingerprint: str, error: Exception) -> dict:
    """The ledger row of a record whose full row cannot be stored: its key, a failed verdict, the reason."""
    return dict(uid=_text(rec.uid), sha256=rec.sha256 if isinstance(rec.sha256, str) else None,
                source_uri=_text(rec.source_uri), license=_text(rec.license),
                source=_text(rec.source), status="failed",
                reason="error.crashed", message=_text(f"sink: the row could not be stored ({type(error).__name__}: "
                                                      f"{error})")[:2000],
                attempts=int(rec.attempts or 1), config_fingerprint=fingerprint, shard=None, finished_at=_now(),
                seconds_total=0.0, seconds={}, metrics={}, info="{}", peak_rss_mb=None, worker=None)


def _ledger_row_table(rec: Record, fingerprint: str, shard: str | None) -> pa.Table:
    """The one-row ledger table of ``rec``, checked storable (ValueError/ArrowInvalid when it is not)."""
    return _storable(sio.to_table([ledger_row(rec, fingerprint, shard)], "ledger"))


def write_block(records: list[Record], out_dir: "str | Path | Folder", fingerprint: str,
                keep_meshes: bool = True) -> list[dict]:
    """Write one block's meshes, samples shard and ledger part; return the ledger rows.

    Every row is converted alone, an accepted one's ledger row before its shard is written, so a row
    that cannot be stored fails alone (``error.crashed``, or its minimal failed row), never the block.
    """
    out = folder(out_dir)
    part = f"part-{_now():%Y%m%dT%H%M%S}-{uuid.uuid4().hex[:12]}.parquet"
    shard = f"{SAMPLES}/{part}"
    samples, ledger = [], {}
    for r in (r for r in records if r.status == "accepted"):
        try:
            ledger[id(r)] = _ledger_row_table(r, fingerprint, shard)
            if keep_meshes and r.vertices is not None:
                r.out["mesh_path"] = write_mesh(out, r.uid, r.vertices, r.faces)
            samples.append(_storable(sio.to_table([samples_row(r, fingerprint)], "samples")))
        except Exception as e:  # noqa: BLE001 - a record the sink cannot store fails alone
            r.decide("error.crashed", f"sink: {type(e).__name__}: {e}")
    if samples:
        out.write_parquet(pa.concat_tables(samples), out / shard, "samples", fingerprint, row_group_size=1)
    rows = []
    for r in records:
        if r.status == "accepted":
            rows.append(ledger[id(r)])
            continue
        try:
            rows.append(_ledger_row_table(r, fingerprint, None))
        except Exception as e:  # noqa: BLE001 - one unstorable row must not cost the block its rows
            rows.append(sio.to_table([_minimal_row(r, fingerprint, e)], "ledger"))
    table = pa.concat_tables(rows)
    out.write_parquet(table, out / LEDGER / part, "ledger", fingerprint, row_group_size=4096)
    return table.to_pylist()


def write_mesh(out: "Path | Folder", uid: str, vertices: np.ndarray, faces: np.ndarray) -> str:
    """The watertight mesh (normalized frame) as a Draco-compressed GLB (``curation.io.meshfile``); returns its
    path relative to ``out``."""
    from curation.io.meshfile import encode_glb

    out = folder(out)
    rel = f"{MESHES}/{file_stem(uid)}.glb"
    out.write_atomic(out / rel, encode_glb(vertices, faces))
    return rel


# --------------------------------------------------------------------------
# Reading, resume and reconciliation
# --------------------------------------------------------------------------


def _live_files(out_dir) -> list[Path]:
    """The live ledger files, after deleting those a compacted file replaces (a compaction cut short)."""
    out = folder(out_dir)
    live, replaced = ledger_files(out)
    for f in replaced:
        out.unlink(f)
    return live


def _files_key(files: list[Path]) -> str:
    """16 hex digits naming a set of files: a rewrite redone after a crash names its output the same."""
    return hashlib.sha256("\n".join(sorted(f.name for f in files)).encode()).hexdigest()[:16]


def compact_ledger(out_dir: str | Path, fingerprint: str, min_files: int = 2) -> int:
    """Merge the small ledger files (under COMPACT_SMALL_ROWS rows) into one when there are ``min_files`` or more.

    Safe beside sink tasks that are writing new parts (only the files listed when it starts are merged) and
    against being killed at any moment (see :func:`ledger_files`). Returns how many files were merged.
    """
    out = folder(out_dir)
    small = [f for f in _live_files(out) if out.parquet_metadata(f).num_rows < COMPACT_SMALL_ROWS]
    if len(small) < max(2, min_files):
        return 0
    tbl = pa.concat_tables([out.read_parquet(f) for f in small])
    _write_compacted(tbl, out, fingerprint, small)
    return len(small)


def _write_compacted(tbl: pa.Table, out: Folder, fingerprint: str, replaces: list[Path]) -> Path:
    """Write ``tbl`` as a compacted ledger file that replaces ``replaces``; then delete them."""
    names = sorted(f.name for f in replaces)
    path = out.write_parquet(tbl, out / LEDGER / f"{COMPACT_PREFIX}{_now():%Y%m%dT%H%M%S}-{_files_key(replaces)}.parquet",
                             "ledger", fingerprint, row_group_size=4096, extra_metadata={"replaces": json.dumps(names)})
    for f in replaces:
        out.unlink(f)
    return path


def reconcile(out_dir: str | Path, fingerprint: str, retry: set[str] | None = None,
              dedup: bool = False) -> pa.Table | None:
    """Make the folder consistent: one current ledger row per input, no orphan shards.

    Superseded ledger rows, and the current rows of ``retry`` inputs (failed
    objects about to run again), move to ``history/``. With ``dedup``, accepted
    inputs whose file bytes are identical (same sha256) keep one accepted row
    (the smallest ``source_uri``); the others become ``rejected`` with
    ``dedup.exact`` and their samples rows are dropped. Samples shards that no
    current accepted row names move to ``history/orphans/``. Returns the
    current ledger rows that remain.
    """
    out = folder(out_dir)
    files = _live_files(out)
    # Decide on the key columns (a 10K-row ledger: 20 MB in full, most of it metrics and messages); read the
    # full rows only when some of them move to history.
    cur, old, superseded = _settle(read_ledger(out, columns=KEY_COLUMNS), retry, dedup)
    rewrite = old is not None and old.num_rows > 0
    if rewrite:
        cur, old, superseded = _settle(read_ledger(out), retry, dedup)
    recheck: set[str] = set()
    if superseded is not None:
        _drop_duplicate_meshes(out, cur, superseded)
        recheck = {s for s in superseded.column("shard").to_pylist() if s}
    if rewrite:
        # Named after the files they come from: a rewrite cut short and redone writes the same history file
        # again (replacing it), never a second copy; the compacted file is the commit point.
        out.write_parquet(old, out / HISTORY / f"ledger-{_files_key(files)}.parquet", "ledger", fingerprint,
                          row_group_size=4096)
        _write_compacted(cur, out, fingerprint, files)
    elif len(files) > 1:
        compact_ledger(out, fingerprint)
    _move_orphan_shards(out, cur, recheck)
    return cur


def _settle(tbl: pa.Table | None, retry: set[str] | None, dedup: bool) -> tuple:
    """(current rows, rows that move to history, accepted rows a dedup supersedes) of ledger rows ``tbl``."""
    cur, old = current_rows(tbl)
    if cur is not None and retry:
        mask = pc.is_in(cur.column("source_uri"), pa.array(sorted(retry)))
        old = _concat(old, cur.filter(mask))
        cur = cur.filter(pc.invert(mask))
    superseded = None
    if cur is not None and dedup:
        cur, superseded = dedup_accepted(cur)
        old = _concat(old, superseded)
    return cur, old, superseded


def dedup_accepted(cur: pa.Table) -> tuple[pa.Table, pa.Table | None]:
    """Exact duplicates among accepted rows (same sha256): keep the smallest source_uri, reject the rest.

    Returns the current rows (duplicates replaced by new ``rejected`` rows with
    reason ``dedup.exact`` and a fresh ``finished_at``) and the superseded
    accepted rows, which go to history. Idempotent: a second call finds nothing.
    """
    status = cur.column("status").to_pylist()
    sha = cur.column("sha256").to_pylist()
    uris = cur.column("source_uri").to_pylist()
    first: dict[str, str] = {}
    for i in sorted(range(len(uris)), key=lambda i: uris[i]):
        if status[i] == "accepted" and sha[i]:
            first.setdefault(sha[i], uris[i])
    dup = [status[i] == "accepted" and bool(sha[i]) and first[sha[i]] != uris[i] for i in range(len(uris))]
    if not any(dup):
        return cur, None
    mask = pa.array(dup)
    superseded = cur.filter(mask)
    rows = superseded.to_pylist()
    now = _now()
    for r in rows:
        r.update(status="rejected", reason="dedup.exact", shard=None, finished_at=now,
                 message=f"same file bytes (sha256) as {first[r['sha256']]}, which is kept")
    replaced = pa.Table.from_pylist(rows, schema=cur.schema)
    return pa.concat_tables([cur.filter(pc.invert(mask)), replaced]), superseded


def _drop_duplicate_meshes(out: Folder, cur: pa.Table, superseded: pa.Table) -> None:
    """Delete the kept mesh file of a rejected duplicate unless an accepted row shares its uid."""
    kept = set(cur.filter(pc.equal(cur.column("status"), "accepted")).column("uid").to_pylist())
    for uid in set(superseded.column("uid").to_pylist()) - kept:
        if uid:
            for ext in MESH_FILE_EXTENSIONS:
                out.unlink(out / MESHES / f"{file_stem(uid)}{ext}")


def _concat(a, b):
    """a and b (either may be None or empty) as one table."""
    if a is None or a.num_rows == 0:
        return b
    if b is None or b.num_rows == 0:
        return a
    return pa.concat_tables([a, b])


def _move_orphan_shards(out: Folder, cur: pa.Table | None, recheck: set[str] | None = None) -> None:
    """Shards no current row names move to history/orphans; the ``recheck`` ones lose their unnamed rows.

    A block's shard is named by the ledger part written after it, for all its rows; only a dedup
    decision (``recheck``) can leave a named shard holding a row no current row names.
    """
    named = set()
    if cur is not None:
        named = {s for s in cur.column("shard").to_pylist() if s}
    for f in out.glob(SAMPLES):
        rel = f"{SAMPLES}/{f.name}"
        if rel in named:
            if recheck is None or rel in recheck:
                _drop_unnamed_rows(out, f, cur)
            continue
        out.replace(f, out / HISTORY / "orphans" / f.name)


def _drop_unnamed_rows(out: Folder, path: Path, cur: pa.Table) -> None:
    """Rewrite a shard keeping only rows whose current ledger row names this shard."""
    rel = f"{SAMPLES}/{path.name}"
    mine = cur.filter(pc.equal(cur.column("shard"), rel))
    keep = set(mine.column("source_uri").to_pylist())
    uris = out.read_parquet(path, columns=["source_uri"]).column("source_uri").to_pylist()
    if all(u in keep for u in uris) and len(set(uris)) == len(uris):
        return
    tbl = out.read_parquet(path)
    seen, mask = set(), []
    for u in uris:
        mask.append(u in keep and u not in seen)
        seen.add(u)
    fp = out.metadata(path).get("config_fingerprint", "")
    out.write_parquet(tbl.filter(pa.array(mask)), path, "samples", fp, row_group_size=1)


def plan(inputs: list[dict], cur: pa.Table | None, max_attempts: int) -> tuple[list[dict], dict]:
    """Which inputs to run now, with their attempt number; and counts of what is skipped."""
    prev = {}
    if cur is not None:
        for uri, status, attempts in zip(cur.column("source_uri").to_pylist(), cur.column("status").to_pylist(),
                                         cur.column("attempts").to_pylist()):
            prev[uri] = (status, attempts)
    todo, skipped = [], {"final": 0, "out_of_attempts": 0}
    for item in inputs:
        status, attempts = prev.get(item["uri"], (None, 0))
        if status in FINAL_STATUSES:
            skipped["final"] += 1
        elif status == "failed" and attempts >= max_attempts:
            skipped["out_of_attempts"] += 1
        else:
            todo.append({**item, "attempts": attempts + 1})
    return todo, skipped


def retry_set(todo: list[dict], cur: pa.Table | None) -> set[str]:
    """Inputs about to run that already have a (failed) current row: it moves to history."""
    if cur is None:
        return set()
    have = set(cur.column("source_uri").to_pylist())
    return {t["uri"] for t in todo if t["uri"] in have}


def check_complete(out_dir: str | Path, inputs: list[dict]) -> dict:
    """Exactly one current ledger row per input, and every accepted row in exactly one shard."""
    out = folder(out_dir)
    tbl = read_ledger(out, columns=["source_uri", "status"])
    uris = tbl.column("source_uri").to_pylist() if tbl is not None else []
    want = {i["uri"] for i in inputs}
    counts = {}
    for u in uris:
        counts[u] = counts.get(u, 0) + 1
    shard_uris = []
    for f in out.glob(SAMPLES):
        # one column of each shard, without pre-buffering the file: 1.5 s and +9 MB for the 1,252 shards of a
        # 10K-object run (pyarrow.dataset's threaded scan: 2.7 s and +430 MB, which the allocator keeps)
        shard_uris += out.read_column(f, "source_uri")
    accepted = []
    if tbl is not None:
        accepted = tbl.filter(pc.equal(tbl.column("status"), "accepted")).column("source_uri").to_pylist()
    return {"missing": sorted(want - set(counts)), "duplicated": sorted(u for u, c in counts.items() if c > 1),
            "extra": sorted(set(counts) - want), "shard_rows": len(shard_uris),
            "shard_duplicates": len(shard_uris) - len(set(shard_uris)),
            "accepted_not_in_shards": sorted(set(accepted) - set(shard_uris))}

