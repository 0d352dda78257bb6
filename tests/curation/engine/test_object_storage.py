"""Runs from a bucket to a bucket on a real S3 server on loopback (moto, started and stopped here).

A Ray run reads the ``curate synth`` corpus from ``s3://`` and writes shards, meshes and ledger to ``s3://``
through a counting reverse proxy, is killed with SIGKILL mid-run, and is resumed: every input ends exactly
once in the ledger and every accepted one in exactly one shard. A bucket that answers some GETs with
500/503 leaves those objects ``failed`` (``error.storage``, retried), and a rerun without the faults
completes them. Each test prints a line (``S3RUN {...}``, ``S3FLAKY {...}``) with its figures.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from curation.engine.sink import check_complete, read_ledger
from curation.io import storage
from curation.io.inputs import discover_inputs
from tests.s3server import FaultProxy, S3Server, upload_synth_corpus

pytest.importorskip("moto")
REPO = Path(__file__).resolve().parents[3]
BUCKET = "curation"
SMALL = ["sample.n_surface_uniform=2000", "sample.n_surface_curvature=2000", "sample.n_near_uniform=2000",
         "sample.n_near_curvature=1200", "sample.n_space=2000", "repair.resolution=128",
         "engine.stages=load,normalize,repair,sample", "engine.rows_per_shard=1"]


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    """moto on loopback, a fault proxy in front of it, the synth corpus in ``s3://curation/corpus/``; this
    process talks to moto directly (its reads are not counted), the runs it starts through the proxy."""
    from curation.tools.synth import write_sample_corpus

    srv = S3Server().start()
    proxy = FaultProxy(srv.endpoint).start()
    mp = pytest.MonkeyPatch()
    for k, v in srv.env().items():
        mp.setenv(k, v)
    storage._filesystem.cache_clear()
    client = srv.client()
    client.create_bucket(Bucket=BUCKET)
    corpus = tmp_path_factory.mktemp("synth")
    write_sample_corpus(str(corpus))
    urls = upload_synth_corpus(client, BUCKET, "corpus", str(corpus))
    yield srv, proxy, client, urls
    mp.undo()
    storage._filesystem.cache_clear()
    proxy.stop()
    srv.stop()


def _args(manifest: str, out: str, *extra: str) -> list[str]:
    args = [sys.executable, "-m", "curation.cli", "run", "--input", manifest, "--output", out]
    for s in SMALL + list(extra):
        args += ["--set", s]
    return args


def _env(srv, proxy) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("AWS_")}
    return {**env, **srv.env(proxy.endpoint), "PYTHONPATH": str(REPO), "CURATE_STORAGE_BACKOFF_S": "0.05"}


def _rows_now(out: str) -> int:
    try:
        tbl = read_ledger(out, columns=["source_uri"])
    except Exception:  # noqa: BLE001 - a file replaced by a compaction while we list: ask again
        return 0
    return 0 if tbl is None else tbl.num_rows


def _prefix_bytes(client, prefix: str) -> tuple[int, int]:
    n = size = 0
    for page in client.get_paginator("list_objects_v2").paginate(Bucket=BUCKET, Prefix=prefix):
        for o in page.get("Contents", []):
            n, size = n + 1, size + o["Size"]
    return n, size


def _outputs_read_the_bucket(out: str, accepted: int, tmp_path: Path) -> None:
    """report, card, inspect and export read the run where it lies."""
    from curation.outputs.card import dataset_card
    from curation.outputs.export import export_hunyuan21
    from curation.outputs.inspect import inspect_path

    card = dataset_card(out)
    assert f"**{accepted} accepted**" in card and "curate run --input s3://" in card
    assert f"rows: {accepted}" in inspect_path(out)
    assert export_hunyuan21(out, str(tmp_path / "hy")) == accepted
    assert len(list((tmp_path / "hy").glob("*/watertight_mesh.ply"))) == accepted     # meshes/ read from the bucket


def test_a_bucket_to_bucket_ray_run_killed_with_sigkill_then_rerun_has_every_input_exactly_once(s3, tmp_path):
    srv, proxy, client, urls = s3
    manifest, out = f"s3://{BUCKET}/corpus/manifest.jsonl", f"s3://{BUCKET}/runs/sigkill"
    args = _args(manifest, out, "engine.num_workers=2", "engine.cpus_per_worker=0.5")
    proxy.reset_counts()
    t0 = time.monotonic()
    proc = subprocess.Popen(args, env=_env(srv, proxy), cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and proc.poll() is None and _rows_now(out) < 4:
        time.sleep(0.5)
    assert proc.poll() is None, f"the run ended before it was killed ({_rows_now(out)} rows)"
    os.killpg(proc.pid, signal.SIGKILL)   # the driver and everything it started (Ray's processes included)
    proc.wait()
    killed_at, done = time.monotonic() - t0, _rows_now(out)
    assert 4 <= done < len(urls), f"the run should have been killed half way ({done} rows)"
    first = {k: list(v) for k, v in proxy.by_method.items()}
    rerun = subprocess.run(args, env=_env(srv, proxy), cwd=REPO, capture_output=True, text=True, timeout=900)
    assert rerun.returncode == 0, rerun.stdout[-3000:] + rerun.stderr[-3000:]
    check = check_complete(out, discover_inputs(manifest))
    assert not (check["missing"] or check["duplicated"] or check["extra"] or check["shard_duplicates"]
                or check["accepted_not_in_shards"]), check
    rows = read_ledger(out).to_pylist()
    assert sorted(r["source_uri"] for r in rows) == sorted(urls)
    accepted = [r for r in rows if r["status"] == "accepted"]
    assert check["shard_rows"] == len(accepted) >= 10
    assert {r["reason"] for r in rows if r["status"] != "accepted"} <= {"load.no_triangles", "load.corrupt"}
    _outputs_read_the_bucket(out, len(accepted), tmp_path)
    n_out, out_bytes = _prefix_bytes(client, "runs/sigkill/")
    m = proxy.by_method
    figures = {"inputs": len(urls), "rows_at_kill": done, "killed_at_s": round(killed_at, 1),
               "accepted": len(accepted), "wall_s": round(time.monotonic() - t0, 1),
               "objects_under_output": n_out, "bytes_under_output": out_bytes,
               "bytes_read_get": m.get("GET", [0, 0, 0])[2], "bytes_written_put": m.get("PUT", [0, 0, 0])[1],
               "bytes_written_post": m.get("POST", [0, 0, 0])[1], "requests": {k: v[0] for k, v in m.items()},
               "first_run_requests": {k: v[0] for k, v in first.items()},
               "input_bytes": _prefix_bytes(client, "corpus/")[1]}
    print("S3RUN " + json.dumps(figures))


def test_a_bucket_failing_part_of_the_time_leaves_those_objects_failed_and_a_rerun_completes_them(s3):
    srv, proxy, client, urls = s3
    names = ["crate.glb", "table.glb", "chair.glb", "lamp.off", "truncated.stl", "points.ply"]
    lines = [json.dumps({"uri": n, "uid": "flaky-" + n.split(".")[0]}) for n in names]
    client.put_object(Bucket=BUCKET, Key="corpus/flaky.jsonl", Body="\n".join(lines).encode())
    manifest, out = f"s3://{BUCKET}/corpus/flaky.jsonl", f"s3://{BUCKET}/runs/flaky"
    broken = {f"s3://{BUCKET}/corpus/table.glb", f"s3://{BUCKET}/corpus/lamp.off"}
    proxy.reset_counts()
    proxy.fail_keys = {u.split("://", 1)[1] for u in broken}
    args = _args(manifest, out, "engine.in_process=true")
    try:
        res = subprocess.run(args, env=_env(srv, proxy), cwd=REPO, capture_output=True, text=True, timeout=600)
    finally:
        proxy.fail_keys = set()
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    faults = proxy.faults
    print("S3FLAKY faults by key " + json.dumps(sorted({k: sum(1 for p, _ in proxy.fault_log if p == k)
                                                        for k, _ in proxy.fault_log}.items())))
    first = {r["source_uri"]: r for r in read_ledger(out).to_pylist()}
    assert {u for u, r in first.items() if r["status"] == "failed"} == broken
    assert all(first[u]["reason"] == "error.storage" and "after" in first[u]["message"] for u in broken)
    assert first[f"s3://{BUCKET}/corpus/truncated.stl"]["reason"] == "load.corrupt"      # final, not retried
    res = subprocess.run(args, env=_env(srv, proxy), cwd=REPO, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    rows = {r["source_uri"]: r for r in read_ledger(out).to_pylist()}
    assert all(rows[u]["status"] == "accepted" and rows[u]["attempts"] == 2 for u in broken), rows
    assert all(rows[u]["finished_at"] == first[u]["finished_at"] for u in first if u not in broken)  # not rerun
    check = check_complete(out, discover_inputs(manifest))
    assert not (check["missing"] or check["duplicated"] or check["accepted_not_in_shards"]), check
    history = read_ledger(out, include_history=True).num_rows - len(rows)
    assert history == len(broken)                      # the failed attempts, kept in history/
    print("S3FLAKY " + json.dumps({"inputs": len(names), "failed_first_run": len(broken), "faults_served": faults,
                                   "recovered": len(broken), "history_rows": history}))
