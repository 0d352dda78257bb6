"""A supervised worker process: each object runs under a time and a memory limit.

The supervisor (in a Ray actor, or in the driver for in-process runs) owns one
child process that holds the set-up stages (ONNX sessions, HTTP clients) and
runs one object at a time. A native crash (segfault, ``abort()``), a timeout or
an out-of-memory object kills only the child: the object becomes a ``failed``
record with ``error.crashed`` / ``error.timeout`` / ``error.memory`` and the
next object gets a fresh child. The child dies with its parent (PDEATHSIG), so
killing a driver or an actor leaves no orphans.
"""

import ctypes
import multiprocessing as mp
import os
import signal
import socket
import time

import psutil

from curation.engine.stages import Record, build_stages, run_chain

_POLL_S = 0.02
_SETUP_TIMEOUT_S = 600.0


def _die_with_parent() -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _child_main(conn, cfg, names, final) -> None:
    _die_with_parent()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        stages, skipped = build_stages(cfg, names)
        for s in stages:
            s.setup()
    except BaseException as e:  # noqa: BLE001 - report set-up failures to the supervisor
        conn.send(("setup_error", f"{type(e).__name__}: {e}"))
        return
    conn.send(("ready", None))
    while True:
        try:
            record = conn.recv()
        except EOFError:
            return
        if record is None:
            return
        if skipped:
            record.info["skipped_stages"] = sorted(set(record.info.get("skipped_stages", [])) | set(skipped))
        conn.send(("done", run_chain(stages, record, final)))


class SetupError(RuntimeError):
    """Stage set-up failed in the worker: a configuration problem, not an object's."""


class Supervisor:
    """Runs records through the stage chain in a child process with per-object limits."""

    def __init__(self, cfg, names=None, final: bool = True, timeout_s: float | None = None,
                 memory_mb: float | None = None):
        self.cfg, self.names, self.final = cfg, names, final
        self.timeout_s = timeout_s if timeout_s is not None else cfg.engine.object_timeout_s
        self.memory_mb = memory_mb if memory_mb is not None else cfg.engine.object_memory_mb
        self._proc = None
        self._conn = None

    # -- lifecycle ---------------------------------------------------------
    def start(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child_main, args=(child, self.cfg, self.names, self.final),
                                 daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent
        deadline = time.monotonic() + _SETUP_TIMEOUT_S
        while not parent.poll(_POLL_S * 5):
            if not self._proc.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise SetupError("the worker process died or hung while setting up its stages")
        kind, detail = parent.recv()
        if kind != "ready":
            self.stop()
            raise SetupError(f"stage set-up failed: {detail}")

    def stop(self) -> None:
        if self._proc is not None and self._proc.is_alive():
            try:
                self._conn.send(None)
                self._proc.join(2)
            except (OSError, BrokenPipeError):
                pass
            if self._proc.is_alive():
                self._proc.kill()
        if self._proc is not None:
            self._proc.join(5)
        self._proc = self._conn = None

    # -- work ----------------------------------------------------------------
    def process(self, record: Record) -> Record:
        """Run one record; never raises for anything the object does to the worker."""
        if self._proc is None or not self._proc.is_alive():
            self.start()
        worker = f"{socket.gethostname()}:{self._proc.pid}"
        t0 = time.monotonic()
        try:
            self._conn.send(record)
        except (BrokenPipeError, OSError) as e:
            return self._failed(record, "error.crashed", f"worker pipe broken: {e}", t0, 0.0, worker)
        proc = psutil.Process(self._proc.pid)
        peak = 0.0
        while True:
            if self._conn.poll(_POLL_S):
                try:
                    kind, result = self._conn.recv()
                except (EOFError, OSError):
                    return self._failed(record, *self._death_reason(peak), t0, peak, worker)
                result.peak_rss_mb = max(peak, _rss_mb(proc), record.peak_rss_mb or 0.0)
                result.worker = worker
                return result
            rss = _rss_mb(proc)
            peak = max(peak, rss)
            if rss > self.memory_mb:
                self._kill()
                return self._failed(record, "error.memory", f"worker RSS {rss:.0f} MB > limit "
                                    f"{self.memory_mb:.0f} MB", t0, peak, worker)
            if time.monotonic() - t0 > self.timeout_s:
                self._kill()
                return self._failed(record, "error.timeout", f"over {self.timeout_s:g} s", t0, peak, worker)
            if not self._proc.is_alive():
                return self._failed(record, *self._death_reason(peak), t0, peak, worker)

    def _death_reason(self, peak: float) -> tuple[str, str]:
        self._proc.join(1)
        code = self._proc.exitcode
        self._proc = None
        if code is not None and code < 0:
            name = signal.Signals(-code).name
            if -code == signal.SIGKILL and peak > 0.8 * self.memory_mb:
                return "error.memory", f"worker killed ({name}) at {peak:.0f} MB RSS"
            return "error.crashed", f"worker died with {name}"
        return "error.crashed", f"worker exited with code {code}"

    def _kill(self) -> None:
        try:
            for c in psutil.Process(self._proc.pid).children(recursive=True):
                c.kill()
        except psutil.Error:
            pass
        self._proc.kill()
        self._proc.join(5)
        self._proc = None

    @staticmethod
    def _failed(record, code, message, t0, peak, worker) -> Record:
        record.decide(code, message)
        record.seconds["total"] = time.monotonic() - t0
        record.peak_rss_mb = peak
        record.worker = worker
        return record.strip()


def _rss_mb(proc: psutil.Process) -> float:
    try:
        return proc.memory_info().rss / 2**20
    except psutil.Error:
        return 0.0
