"""The ledger stays a handful of files, exactly once under SIGKILL at any moment (compaction included)."""

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from curation.engine import sink
from curation.io.inputs import discover_inputs
from curation.engine.sink import check_complete, compact_ledger, ledger_files, read_ledger, reconcile, write_block
from curation.engine.stages import Record

FP = "0123456789abcdef"


def _rejected_block(out: Path, start: int, n: int) -> None:
    recs = []
    for i in range(start, start + n):
        r = Record(source_uri=f"/in/obj{i:05d}.obj", uid=f"u{i}")
        r.decide("load.corrupt", "made up")
        recs.append(r)
    write_block(recs, out, FP, keep_meshes=False)


def _uris(out) -> list[str]:
    tbl = read_ledger(out, columns=["source_uri"])
    return sorted(tbl.column("source_uri").to_pylist()) if tbl is not None else []


class _Killed(Exception):
    pass


@pytest.mark.parametrize("deletions_before_death", [0, 1, 5, 39])
def test_a_compaction_cut_short_after_any_deletion_counts_every_row_once(tmp_path, monkeypatch,
                                                                         deletions_before_death):
    for k in range(40):
        _rejected_block(tmp_path, 3 * k, 3)
    want = _uris(tmp_path)
    assert len(want) == 120 and len(list((tmp_path / "ledger").glob("*.parquet"))) == 40
    real_unlink, calls = Path.unlink, []

    def dying_unlink(self, missing_ok=False):
        if self.parent.name == "ledger" and len(calls) >= deletions_before_death:
            raise _Killed()
        calls.append(self)
        return real_unlink(self, missing_ok=missing_ok)

    monkeypatch.setattr(Path, "unlink", dying_unlink)
    with pytest.raises(_Killed):
        compact_ledger(tmp_path, FP)
    monkeypatch.setattr(Path, "unlink", real_unlink)
    assert _uris(tmp_path) == want                              # the cut-short state reads exactly once
    live, replaced = ledger_files(tmp_path)
    assert len(live) == 1 and len(replaced) == 40 - deletions_before_death
    reconcile(tmp_path, FP)                                    # the next run's start finishes the job
    assert _uris(tmp_path) == want
    assert sorted(p.name for p in (tmp_path / "ledger").iterdir()) == [live[0].name]


def test_a_compaction_killed_before_its_file_is_in_place_leaves_the_parts_as_they_were(tmp_path, monkeypatch):
    for k in range(10):
        _rejected_block(tmp_path, 2 * k, 2)
    want = _uris(tmp_path)

    def dying_replace(src, dst):
        raise _Killed()

    monkeypatch.setattr(sink.sio.os, "replace", dying_replace)
    with pytest.raises(_Killed):
        compact_ledger(tmp_path, FP)
    monkeypatch.undo()
    assert _uris(tmp_path) == want
    assert compact_ledger(tmp_path, FP) == 10 and _uris(tmp_path) == want


def test_a_reconcile_rewrite_redone_after_a_crash_writes_no_second_history_copy(tmp_path, monkeypatch):
    for k in range(6):
        _rejected_block(tmp_path, 0, 4)         # the same four inputs six times: 20 superseded rows
    real = sink._write_compacted

    def dying(*a, **k):
        raise _Killed()

    monkeypatch.setattr(sink, "_write_compacted", dying)
    with pytest.raises(_Killed):
        reconcile(tmp_path, FP)                  # history written, the compacted ledger not
    monkeypatch.setattr(sink, "_write_compacted", real)
    reconcile(tmp_path, FP)
    assert len(_uris(tmp_path)) == 4
    history = [pq.read_table(f) for f in (tmp_path / "history").glob("ledger-*.parquet")]
    assert sum(t.num_rows for t in history) == 20


def test_compaction_keeps_big_files_and_merges_the_small_ones(tmp_path, monkeypatch):
    monkeypatch.setattr(sink, "COMPACT_SMALL_ROWS", 50)
    for k in range(30):
        _rejected_block(tmp_path, 4 * k, 4)
    assert compact_ledger(tmp_path, FP) == 30            # 120 rows in one file, now "big"
    for k in range(30, 35):
        _rejected_block(tmp_path, 4 * k, 4)
    assert compact_ledger(tmp_path, FP) == 5             # only the five new parts merge
    live, _ = ledger_files(tmp_path)
    assert sorted(pq.read_metadata(f).num_rows for f in live) == [20, 120]
    assert len(_uris(tmp_path)) == 140


def _boxes(folder: Path, n: int) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "bench"))
    from bench_scale import make_objects

    make_objects(folder, n, seed=1)


CHEAP = ["repair.enabled=false", "engine.stages=load,normalize,repair,sample", "sample.n_surface_uniform=100",
         "sample.n_surface_curvature=100", "sample.n_near_uniform=100", "sample.n_near_curvature=60",
         "sample.n_space=100", "sample.sdf_grid_resolution=16", "sample.check_sign=false",
         "engine.keep_meshes=false", "engine.rows_per_shard=1"]


def _parts(out: Path) -> int:
    """Rows committed so far, roughly: one ledger part per object (rows_per_shard=1) until a compaction."""
    try:
        return len(_uris(out))
    except Exception:  # noqa: BLE001 - a file vanishing under a compaction while we read: ask again
        return 0


def _sigkill_until_done(tmp_path: Path, n: int, kills: int, seed: int) -> None:
    src, out = tmp_path / "in", tmp_path / "out"
    _boxes(src, n)
    args = [sys.executable, "-m", "curation.cli", "run", "--input", str(src / "manifest.jsonl"), "--output",
            str(out), "--in-process"]
    for s in CHEAP:
        args += ["--set", s]
    rng = random.Random(seed)
    for _ in range(kills):
        before = len(_uris(out)) if (out / "ledger").is_dir() else 0
        # Each run dies after a random number of new rows, not after a random time: a kill then lands
        # mid-run on any machine, however fast, and the kills together never reach the end of the input.
        target = before + rng.randint(1, n // (kills + 1))
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None and _parts(out) < target:
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 0.05))       # a random moment among parts, shards and compactions
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert 0 < len(_uris(out)) < n, "the kills should land while objects are being written"
    res = subprocess.run(args, capture_output=True, text=True, timeout=1800)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    check = check_complete(out, discover_inputs(src / "manifest.jsonl"))
    assert not (check["missing"] or check["duplicated"] or check["extra"] or check["shard_duplicates"]
                or check["accepted_not_in_shards"]), check
    assert check["shard_rows"] == n
    assert len(ledger_files(out)[0]) <= 3


def test_driver_sigkilled_at_random_moments_then_rerun_has_every_input_exactly_once(tmp_path):
    _sigkill_until_done(tmp_path, 250, kills=3, seed=0)


@pytest.mark.slow
def test_driver_sigkilled_at_random_moments_of_a_10k_run(tmp_path):
    _sigkill_until_done(tmp_path, 10_000, kills=6, seed=1)
