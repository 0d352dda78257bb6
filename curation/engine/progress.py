"""Run progress a person can read: done / total, accepted / rejected / failed, objects per second, ETA.

``Progress`` counts finished objects (``add``), or polls a ``source`` that returns
the counts so far (the engine's counter actor). On a terminal it draws a tqdm
bar; elsewhere (CI, a Ray job's log, a file) it logs one plain line every
``every_s`` seconds, and the first one as soon as the first object finishes.
A background thread does the drawing, so a driver blocked on the engine still
reports.
"""

import sys
import threading
import time


def eta_text(seconds: float) -> str:
    """'1h 05m', '4m 10s', '12s' (or '?' while unknown)."""
    if not seconds or seconds != seconds or seconds == float("inf"):
        return "?"
    s = int(round(seconds))
    if s >= 3600:
        return f"{s // 3600}h {s % 3600 // 60:02d}m"
    return f"{s // 60}m {s % 60:02d}s" if s >= 60 else f"{s}s"


class Progress:
    """Counts per status of finished objects; a bar on a terminal, else a line every ``every_s`` seconds."""

    def __init__(self, total: int, log=print, every_s: float = 10.0, source=None, bar: bool | None = None,
                 poll_s: float = 1.0):
        self.total, self.log, self.every_s, self.source, self.poll_s = total, log, every_s, source, poll_s
        self.counts: dict[str, int] = {}
        self.t0 = time.monotonic()
        self._last_line = None
        self._last_done = -1
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        use_bar = sys.stderr.isatty() if bar is None else bar
        self._bar = None
        if use_bar:
            from tqdm import tqdm

            self._bar = tqdm(total=total, unit="obj", dynamic_ncols=True, file=sys.stderr)

    # -- counting ----------------------------------------------------------
    def add(self, statuses) -> None:
        with self._lock:
            for s in statuses:
                self.counts[str(s)] = self.counts.get(str(s), 0) + 1
        self._tick()

    @property
    def done(self) -> int:
        return sum(self.counts.values())

    def line(self, final: bool = False) -> str:
        done, elapsed = self.done, max(time.monotonic() - self.t0, 1e-9)
        rate = done / elapsed
        parts = "  ".join(f"{k} {self.counts.get(k, 0)}" for k in ("accepted", "rejected", "failed"))
        pct = 100.0 * done / self.total if self.total else 100.0
        eta = "" if final else f"  ETA {eta_text((self.total - done) / rate if rate > 0 else float('inf'))}"
        return (f"{'finished' if final else 'progress'}: {done}/{self.total} ({pct:.1f}%)  {parts}  "
                f"{rate:.2f} objects/s{eta}")

    # -- drawing -------------------------------------------------------------
    def _tick(self) -> None:
        now = time.monotonic()
        if self._bar is not None:
            self._bar.n = self.done
            self._bar.set_postfix_str("  ".join(f"{k[0]}={self.counts.get(k, 0)}"
                                                for k in ("accepted", "rejected", "failed")), refresh=True)
        elif self.done and (self._last_line is None or now - self._last_line >= self.every_s):
            if self.done == self._last_done and now - self._last_line < 6 * self.every_s:
                return   # nothing new: stay quiet for a while (the sink may still be committing)
            self._last_line, self._last_done = now, self.done
            self.log(self.line())

    def _poll(self) -> None:
        while not self._stop.wait(self.poll_s):
            if self.source is not None:
                try:
                    counts = self.source()
                except Exception:  # noqa: BLE001 - a counter that does not answer in time: try again next tick
                    continue
                with self._lock:
                    self.counts = dict(counts)
            self._tick()

    def start(self) -> "Progress":
        self._thread = threading.Thread(target=self._poll, daemon=True, name="curate-progress")
        self._thread.start()
        return self

    def finish(self, counts: dict | None = None) -> None:
        """Stop the thread; log the final line (from ``counts`` when given: what reached the ledger)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        if counts is not None:
            self.counts = dict(counts)
        if self._bar is not None:
            self._bar.n = self.done
            self._bar.close()
        self.log(self.line(final=True))
