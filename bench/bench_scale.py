"""Scale benchmark: N distinct, cheap, closed objects through the real ``curate run`` on a local Ray.

    python bench/bench_scale.py --n 1000 10000          # one line of figures per N
    python bench/bench_scale.py --n 1000 --in-process   # the same without Ray

The objects are small closed boxes with seeded random extents and a seeded twist, so every file has other
bytes (no dedup) and every one is accepted. The config keeps per-object work tiny (repair off: the inputs are
closed; a few hundred samples; renders, canonicalization and the gates off), so what is measured is the engine:

- ``wall_s``: the run's wall time; ``obj_per_s``: N / wall;
- ``stage_s``: the stages' own seconds per object (ledger ``seconds``, summed over stages, median);
- ``engine_ms``: the engine's own cost per object, ``(wall x workers - sum of all stage seconds) / N``
  (scheduling, pickling, the supervisor's pipe, the sink), in milliseconds;
- ``driver_mb``: the driver's peak RSS; ``worker_mb_start`` / ``worker_mb_end``: the Ray workers' RSS (the
  actor processes and their supervised children, summed): the median over the second and the ninth tenth of
  the samples taken once the first ledger part is committed (set up, not yet exiting); ``driver_mb_mid``: the
  driver's median RSS over the middle tenth of the run;
- ``files``: files under the output folder, ``ledger_files``: of them under ``ledger/``;
- ``resume_s``: a rerun of the same command with nothing to do; ``report_s``: ``curate report``.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

CHEAP = ["repair.enabled=false", "canonicalize.enabled=false", "geometry.enabled=false", "vae.enabled=false",
         "render.enabled=false", "engine.stages=load,normalize,repair,sample", "sample.n_surface_uniform=200",
         "sample.n_surface_curvature=200", "sample.n_near_uniform=200", "sample.n_near_curvature=60",
         "sample.n_space=200", "sample.sdf_grid_resolution=16", "sample.check_sign=false",
         "engine.keep_meshes=false"]


def make_objects(folder: Path, n: int, seed: int = 0) -> Path:
    """Write ``n`` distinct closed boxes as OBJ files (1,000 per sub-folder) and a manifest; returns it."""
    rng = np.random.default_rng(seed)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]) + 1
    face_lines = "".join(f"f {a} {b} {c}\n" for a, b, c in faces)
    manifest = folder / "manifest.jsonl"
    folder.mkdir(parents=True, exist_ok=True)
    with open(manifest, "w") as man:
        for i in range(n):
            sub = folder / f"{i // 1000:04d}"
            sub.mkdir(exist_ok=True)
            ext = rng.uniform(0.2, 1.0, 3)
            twist = rng.uniform(-0.3, 0.3)
            v = corners * ext
            c, s = np.cos(twist * v[:, 1]), np.sin(twist * v[:, 1])
            v = np.column_stack([c * v[:, 0] - s * v[:, 2], v[:, 1], s * v[:, 0] + c * v[:, 2]])
            path = sub / f"box_{i:06d}.obj"
            path.write_text("".join(f"v {x:.9f} {y:.9f} {z:.9f}\n" for x, y, z in v) + face_lines)
            man.write(json.dumps({"uri": str(path.relative_to(folder)), "license": "cc0"}) + "\n")
    return manifest


class _Sampler(threading.Thread):
    """Polls the driver's RSS and the Ray workers' RSS (actor processes named ray::ObjectRunner and their children)."""

    def __init__(self, pid: int, out: Path, every_s: float = 0.5):
        super().__init__(daemon=True)
        self.pid, self.out, self.every_s = pid, out, every_s
        self.driver_peak = 0.0
        self.driver: list[float] = []     # the driver's RSS, every sample
        self.workers: list[float] = []    # from the first committed ledger part on (the workers are set up)
        self.stop = threading.Event()

    def run(self):
        while not self.stop.is_set():
            try:
                rss = psutil.Process(self.pid).memory_info().rss / 2**20
                self.driver_peak = max(self.driver_peak, rss)
                self.driver.append(rss)
            except psutil.Error:
                pass
            total = 0.0
            try:   # the run's own Ray: its raylet is the driver's child, the workers the raylet's
                procs = psutil.Process(self.pid).children(recursive=True)
            except psutil.Error:
                procs = []
            for p in procs:
                try:
                    if any("ObjectRunner" in c for c in p.cmdline()):
                        total += p.memory_info().rss + sum(c.memory_info().rss for c in p.children(recursive=True))
                except psutil.Error:
                    continue
            if total and (self.workers or any((self.out / "ledger").glob("*.parquet"))):
                self.workers.append(total / 2**20)
            self.stop.wait(self.every_s)


def _curate(args: list[str], env: dict, out: Path) -> tuple[float, "_Sampler", str]:
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "curation.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)
    sampler = _Sampler(proc.pid, out)
    sampler.start()
    out, _ = proc.communicate()
    sampler.stop.set()
    sampler.join()
    if proc.returncode != 0:
        raise RuntimeError(f"curate {' '.join(args[:1])} exited {proc.returncode}:\n{out[-3000:]}")
    return time.monotonic() - t0, sampler, out


def _window(series: list[float], lo: float, hi: float):
    """Median of the samples between fractions ``lo`` and ``hi`` of the series (None when empty)."""
    if not series:
        return None
    a, b = int(lo * len(series)), max(int(lo * len(series)) + 1, int(hi * len(series)))
    return round(float(np.median(series[a:b])))


def measure(n: int, workers: int, in_process: bool, root: Path) -> dict:
    from curation.engine.sink import read_ledger

    manifest = make_objects(root / f"in_{n}", n)
    out = root / f"out_{n}{'_ip' if in_process else ''}"
    sets = CHEAP + [f"engine.num_workers={workers}"]
    args = ["run", "--input", str(manifest), "--output", str(out)] + (["--in-process"] if in_process else [])
    for s in sets:
        args += ["--set", s]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    wall, sampler, log = _curate(args, env, out)
    tbl = read_ledger(out).to_pylist()
    stage = np.array([sum(v for _, v in r["seconds"]) for r in tbl])
    used = 1 if in_process else workers
    resume, _, _ = _curate(args, env, out)
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "curation.cli", "report", str(out)], check=True, capture_output=True)
    report = time.monotonic() - t0
    files = [p for p in out.rglob("*") if p.is_file()]
    first_progress = next((line for line in log.splitlines() if line.startswith("progress")), "")
    return {"n": n, "engine": "in-process" if in_process else f"ray x{workers}", "rows": len(tbl),
            "accepted": sum(r["status"] == "accepted" for r in tbl), "wall_s": round(wall, 1),
            "obj_per_s": round(n / wall, 2), "stage_s": round(float(np.median(stage)), 4),
            "engine_ms": round(1000 * (wall * used - stage.sum()) / n, 1),
            "driver_mb": round(sampler.driver_peak), "driver_mb_mid": _window(sampler.driver, 0.45, 0.55),
            "worker_mb_start": _window(sampler.workers, 0.1, 0.2), "worker_mb_end": _window(sampler.workers, 0.8, 0.9),
            "files": len(files), "ledger_files": sum(p.parent.name == "ledger" for p in files),
            "resume_s": round(resume, 1), "report_s": round(report, 2), "first_progress": first_progress[:80]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1000])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--in-process", action="store_true")
    ap.add_argument("--root", help="working folder (default: a temporary one, removed)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.root or tmp)
        for n in args.n:
            print(json.dumps(measure(n, args.workers, args.in_process, root)), flush=True)


if __name__ == "__main__":
    main()
