"""`ray job submit -- curate run ...` against a local head started (and stopped) by the test."""

import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import trimesh

from curation.engine.sink import read_ledger
from tests import meshes

BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def ray_head(tmp_path):
    ray = shutil.which("ray", path=str(BIN)) or shutil.which("ray")
    if ray is None:
        pytest.skip("the ray CLI is not installed")
    port, dash = _free_port(), _free_port()
    temp = Path("/tmp") / f"rayjob{port}"  # short: Ray's socket paths must stay under 108 bytes
    start = subprocess.run([ray, "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=true",
                            "--dashboard-host=127.0.0.1", f"--dashboard-port={dash}", f"--temp-dir={temp}",
                            "--disable-usage-stats"], capture_output=True, text=True, timeout=180)
    assert start.returncode == 0, start.stdout[-3000:] + start.stderr[-3000:]
    try:
        yield ray, f"http://127.0.0.1:{dash}"
    finally:
        _stop_head(temp)
        shutil.rmtree(temp, ignore_errors=True)


def _stop_head(temp: Path) -> None:
    """Stop only this test's head (``ray stop`` would stop every Ray on the machine)."""
    import psutil

    procs = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            if any(str(temp) in a for a in (p.info["cmdline"] or [])):
                procs.append(p)
        except psutil.Error:
            continue
    for p in procs:
        for c in [*p.children(recursive=True), p]:
            try:
                c.kill()
            except psutil.Error:
                pass
    psutil.wait_procs(procs, timeout=30)


def _submit(ray: str, address: str, cmd: list[str]) -> subprocess.CompletedProcess:
    """Submit, retrying while the head's job agent is still starting (slow on a loaded machine)."""
    deadline = time.monotonic() + 120
    while True:
        job = subprocess.run([ray, "job", "submit", "--address", address, "--", *cmd],
                             capture_output=True, text=True, timeout=600)
        starting = "No available agent" in job.stderr + job.stdout or "Connection refused" in job.stderr
        if job.returncode == 0 or not starting or time.monotonic() > deadline:
            return job
        time.sleep(3)


def test_job_submit_runs_the_funnel_on_the_cluster(tmp_path, ray_head):
    ray, address = ray_head
    src = tmp_path / "in"
    src.mkdir()
    trimesh.Trimesh(*meshes.icosphere(2), process=False).export(src / "sphere.obj")
    trimesh.Trimesh(*meshes.box(), process=False).export(src / "box.stl")
    (src / "broken.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    out = tmp_path / "out"
    curate = [str(BIN / "curate"), "run", "--input", str(src), "--output", str(out),
              "--set", "engine.stages=load,normalize,repair,sample", "--set", "repair.resolution=128",
              "--set", "sample.n_surface_uniform=1000", "--set", "sample.n_surface_curvature=1000",
              "--set", "sample.n_near_uniform=1000", "--set", "sample.n_near_curvature=600",
              "--set", "sample.n_space=1000", "--set", "engine.cpus_per_worker=0.5"]
    job = _submit(ray, address, curate)
    assert job.returncode == 0, job.stdout[-4000:] + job.stderr[-4000:]
    assert "ledger complete: yes" in job.stdout
    rows = {Path(r["source_uri"]).name: r for r in read_ledger(out).to_pylist()}
    assert rows["sphere.obj"]["status"] == rows["box.stl"]["status"] == "accepted"
    assert rows["broken.ply"]["status"] == "rejected" and rows["broken.ply"]["reason"].startswith("load.")
