"""Two Ray nodes on this machine, `curate run` submitted as a Ray job, the second node's raylet killed (SIGKILL)
while objects are in flight: the job (or a rerun of it) ends with every input exactly once.

Each node has its own CPUs, temp dir and ports, so the test never touches another Ray on the machine; every
process it starts is stopped at the end (by its temp dir, and by pid for the second node's orphans). The same
commands, for a real cluster, and the figures measured here: docs/cluster.md.
"""

import json
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import psutil
import pyarrow as pa
import pytest
import trimesh

from curation.io.inputs import discover_inputs
from curation.engine.sink import check_complete, read_ledger
from tests import meshes

BIN = Path(sys.executable).parent
# Six 0.3-CPU funnel actors on the two nodes' 2 CPUs; the engine gives each of the 18 objects its own block (task).
SETS = ["engine.stages=load,normalize,repair,sample", "repair.resolution=160", "engine.cpus_per_worker=0.3",
        "engine.num_workers=6", "engine.progress_every_s=2",
        "engine.rows_per_shard=1", "engine.keep_meshes=false", "sample.n_surface_uniform=20000",
        "sample.n_surface_curvature=20000", "sample.n_near_uniform=20000", "sample.n_near_curvature=12000",
        "sample.n_space=20000"]
N_OBJECTS = 18


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _node_ports() -> list[str]:
    """Explicit ports for one node (the defaults would collide with the other node and with other tests' Rays)."""
    base = random.randrange(20000, 29000, 200)  # worker ports: above Ray's default range, below the ephemeral one
    return [f"--node-manager-port={_free_port()}", f"--object-manager-port={_free_port()}",
            f"--min-worker-port={base}", f"--max-worker-port={base + 150}",
            f"--dashboard-agent-listen-port={_free_port()}", f"--dashboard-agent-grpc-port={_free_port()}",
            f"--runtime-env-agent-port={_free_port()}", f"--metrics-export-port={_free_port()}"]


def _procs_of(temps: list[Path]) -> list[psutil.Process]:
    out = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            if any(str(t) in a for t in temps for a in (p.info["cmdline"] or [])):
                out.append(p)
        except psutil.Error:
            continue
    return out


def _kill(procs: list[psutil.Process]) -> None:
    every = []
    for p in procs:
        try:
            every += [*p.children(recursive=True), p]
        except psutil.Error:
            continue
    for p in every:
        try:
            p.kill()
        except psutil.Error:
            pass
    psutil.wait_procs(every, timeout=30)


class TwoNodes:
    """A head and a second node started with `ray start`, each with one CPU and its own temp dir."""

    def __init__(self):
        self.ray = shutil.which("ray", path=str(BIN)) or shutil.which("ray")
        self.port, self.dash = _free_port(), _free_port()
        self.head_temp = Path("/tmp") / f"rmh{self.port}"  # short: Ray's socket paths must stay under 108 bytes
        self.node_temp = Path("/tmp") / f"rmw{self.port}"
        self.address = f"http://127.0.0.1:{self.dash}"
        self.node_pids: set[int] = set()

    def start(self) -> None:
        head = [self.ray, "start", "--head", f"--port={self.port}", "--num-cpus=1", "--include-dashboard=true",
                "--dashboard-host=127.0.0.1", f"--dashboard-port={self.dash}", f"--temp-dir={self.head_temp}",
                f"--ray-client-server-port={_free_port()}", "--disable-usage-stats", *_node_ports()]
        node = [self.ray, "start", f"--address=127.0.0.1:{self.port}", "--num-cpus=1", '--resources={"node2": 1}',
                f"--temp-dir={self.node_temp}", "--disable-usage-stats", *_node_ports()]
        for cmd, temp in ((head, self.head_temp), (node, self.node_temp)):
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
            if r.returncode != 0:  # a loaded machine can time a node's start out: clear it away, try once more
                _kill(_procs_of([temp]))
                shutil.rmtree(temp, ignore_errors=True)
                r = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
            assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]

    def node_raylet(self) -> psutil.Process:
        found = [p for p in _procs_of([self.node_temp]) if p.name() == "raylet"]
        assert len(found) == 1, found
        return found[0]

    def node_supervisors(self) -> list[psutil.Process]:
        """The second node's funnel worker processes (children of its actors)."""
        out = []
        for p in self.node_raylet().children(recursive=True):
            try:
                if "multiprocessing" in " ".join(p.cmdline()):
                    out.append(p)
            except psutil.Error:
                continue
        return out

    def kill_node_raylet(self) -> int:
        raylet = self.node_raylet()
        self.node_pids = {p.pid for p in raylet.children(recursive=True)}
        raylet.send_signal(signal.SIGKILL)
        return raylet.pid

    def stop(self) -> None:
        """`ray stop` would stop every Ray on the machine: stop only this test's processes."""
        procs = _procs_of([self.head_temp, self.node_temp])
        for pid in self.node_pids:
            try:
                procs.append(psutil.Process(pid))
            except psutil.Error:
                pass
        _kill(procs)
        for t in (self.head_temp, self.node_temp):
            shutil.rmtree(t, ignore_errors=True)


def _corpus(root: Path) -> None:
    root.mkdir()
    for i in range(N_OBJECTS):
        kind = i % 3
        if kind == 0:
            mesh = meshes.icosphere(3, radius=0.5 + 0.03 * i)
        elif kind == 1:
            mesh = meshes.torus(1.0, 0.2 + 0.01 * i, 40, 20)
        else:
            mesh = meshes.box((1.0, 0.3 + 0.04 * i, 0.5))
        trimesh.Trimesh(*mesh, process=False).export(root / f"obj{i:02d}.ply")


def _submit(nodes: TwoNodes, cmd: list[str], log: Path, sid: str) -> subprocess.Popen:
    return subprocess.Popen([nodes.ray, "job", "submit", "--address", nodes.address, "--submission-id", sid,
                             "--", *cmd], stdout=log.open("w"), stderr=subprocess.STDOUT, text=True)


def _stop_job(nodes: TwoNodes, proc: subprocess.Popen, sid: str) -> None:
    """Stop a job that did not finish, so that a rerun never writes beside it."""
    subprocess.run([nodes.ray, "job", "stop", "--address", nodes.address, sid], capture_output=True, timeout=120)
    try:
        proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()


def _wait_job(proc: subprocess.Popen, timeout: float) -> int | None:
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        return None


@pytest.fixture
def nodes():
    if shutil.which("ray", path=str(BIN)) is None and shutil.which("ray") is None:
        pytest.skip("the ray CLI is not installed")
    n = TwoNodes()
    try:
        n.start()
        yield n
    finally:
        n.stop()


def _busy(procs: list[psutil.Process], seconds: float = 1.0) -> bool:
    """Whether any of ``procs`` used CPU during the next ``seconds`` (a funnel worker on an object)."""
    def cpu(p):
        try:
            t = p.cpu_times()
            return t.user + t.system
        except psutil.Error:
            return 0.0
    before = [cpu(p) for p in procs]
    time.sleep(seconds)
    return any(cpu(p) - b > 0.02 * seconds for p, b in zip(procs, before))


def _task_record(address: str) -> dict:
    """Ray's record of the funnel's tasks (one object each here): how many ran again after a failed attempt, and
    how many attempts failed on the lost node (the node with the ``node2`` resource)."""
    from ray.util.state import list_nodes, list_tasks

    lost = {n.node_id for n in list_nodes(address=address, detail=True, raise_on_missing_output=False)
            if "node2" in (n.resources_total or {})}
    tasks = list_tasks(address=address, detail=True, limit=10000, raise_on_missing_output=False, timeout=60)
    out = {}
    for kind, suffix in (("ObjectRunner", ".submit"), ("write_sink", "")):
        mine = [t for t in tasks if kind in (t.name or "") and (t.name or "").endswith(suffix)]
        out[kind] = {"tasks": len({t.task_id for t in mine}),
                     "rerun": len({t.task_id for t in mine if t.attempt_number > 0}),
                     "failed_on_lost_node": len({t.task_id for t in mine if t.node_id in lost and t.state == "FAILED"})}
    return out


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_losing_a_node_mid_run_leaves_every_input_exactly_once(nodes, tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    _corpus(src)
    curate = [str(BIN / "curate"), "run", "--input", str(src), "--output", str(out)]
    for s in SETS:
        curate += ["--set", s]
    t0 = time.monotonic()
    job = _submit(nodes, curate, tmp_path / "job1.log", f"mn{nodes.port}-1")
    # Kill the second node's raylet once some objects are done and its funnel workers are busy with others.
    log = (tmp_path / "job1.log").read_text
    deadline, busy = time.monotonic() + 400, False
    while time.monotonic() < deadline and job.poll() is None:
        done = [int(m) for m in re.findall(r"^progress: (\d+)/", log(), flags=re.M)]
        sups = nodes.node_supervisors()
        if done and max(done) >= 2 and sups and _busy(sups):
            busy = True
            break
        time.sleep(0.5)
    assert busy and job.poll() is None, (f"the job ended before the node could be killed (second node: "
                                         f"{len(nodes.node_supervisors())} funnel workers):\n" + log()[-4000:])
    committed_before = {r["source_uri"] for r in (read_ledger(out) or pa.table({"source_uri": []})).to_pylist()}
    node_workers = {f"{socket.gethostname()}:{p.pid}" for p in nodes.node_supervisors()}
    nodes.kill_node_raylet()
    t_kill = time.monotonic() - t0
    rc, runs = _wait_job(job, 600), 1
    if rc != 0:  # the job did not survive the loss: a rerun of the same command must finish the rest
        if rc is None:
            _stop_job(nodes, job, f"mn{nodes.port}-1")
        rc, runs = _wait_job(_submit(nodes, curate, tmp_path / "job2.log", f"mn{nodes.port}-2"), 600), 2
    t_end = time.monotonic() - t0
    assert rc == 0, log()[-4000:]
    tasks = _task_record(nodes.address)

    inputs = discover_inputs(src)
    check = check_complete(out, inputs)
    assert not check["missing"] and not check["duplicated"] and not check["extra"], check
    assert check["shard_duplicates"] == 0 and not check["accepted_not_in_shards"], check
    rows = read_ledger(out).to_pylist()
    assert len(rows) == N_OBJECTS and all(r["status"] == "accepted" for r in rows), [r["reason"] for r in rows]
    rows_per_uri = Counter(r["source_uri"] for r in read_ledger(out, include_history=True).to_pylist())
    written_again = sorted(u for u, n in rows_per_uri.items() if n > 1)  # current row + superseded ones in history
    rerun = [r["source_uri"] for r in rows if r["attempts"] > 1]
    on_lost_node = [r["source_uri"] for r in rows if r["worker"] in node_workers]
    figures = {"objects": N_OBJECTS, "committed_before_kill": len(committed_before), "job_runs": runs,
               "kill_at_s": round(t_kill, 1), "wall_s": round(t_end, 1),
               "objects_written_again_after_reconstruction": len(written_again),
               "objects_rerun_by_a_second_job": len(rerun), "rows_from_the_lost_node": len(on_lost_node),
               "ray_tasks": tasks}
    print("MULTINODE " + json.dumps(figures))
    # The loss cost work that was redone: Ray re-ran the lost node's funnel tasks (its in-flight objects, and
    # the finished ones whose results lived in its object store), or a second run retried them.
    assert tasks["ObjectRunner"]["rerun"] + len(rerun) >= 1, figures
