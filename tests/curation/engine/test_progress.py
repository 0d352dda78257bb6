"""Progress lines: the first one at the first finished object, then one per interval, ETA, final counts."""

import time

from curation.engine.progress import Progress, eta_text


def test_plain_lines_start_at_the_first_object_and_then_wait_for_the_interval():
    lines = []
    p = Progress(10, lines.append, every_s=3600, bar=False)
    p.add(["accepted"])
    assert len(lines) == 1 and lines[0].startswith("progress: 1/10 (10.0%)  accepted 1  rejected 0  failed 0")
    assert "ETA" in lines[0]
    p.add(["rejected", "failed"])
    assert len(lines) == 1                      # within the interval: quiet
    p.finish()
    assert lines[-1].startswith("finished: 3/10 (30.0%)  accepted 1  rejected 1  failed 1")


def test_a_polled_source_is_reported_by_the_background_thread():
    lines, counts = [], {"accepted": 0}

    def source():
        counts["accepted"] += 1
        return dict(counts)

    p = Progress(100, lines.append, every_s=0.05, source=source, bar=False, poll_s=0.02).start()
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and len(lines) < 3:
        time.sleep(0.01)
    p.finish({"accepted": 90, "failed": 10})
    assert len(lines) >= 3 and lines[-1].startswith("finished: 100/100 (100.0%)  accepted 90  rejected 0  failed 10")
    done = [int(line.split()[1].split("/")[0]) for line in lines[:-1]]
    assert done == sorted(done) and done[0] >= 1


def test_a_terminal_gets_a_bar_and_still_a_final_line(capsys):
    lines = []
    p = Progress(4, lines.append, bar=True)
    p.add(["accepted"] * 4)
    p.finish()
    assert "4/4" in capsys.readouterr().err and lines == [lines[-1]] and lines[-1].startswith("finished: 4/4")


def test_eta_text():
    assert [eta_text(x) for x in (12.4, 250, 3900, float("inf"), 0)] == ["12s", "4m 10s", "1h 05m", "?", "?"]
