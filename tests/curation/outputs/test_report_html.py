"""``curate report OUT --html FILE`` opened in a real headless Chromium (Debian's chromium + chromedriver).

The page must load without console errors, draw every plot, show thumbnails, and its threshold
explorer must report the count that the ledger's stored scores give (computed here from the
ledger with pyarrow, not by the page's code) and change it when the threshold moves.
"""

import json
import re
import shutil
import subprocess
import time

import pytest

from curation.cli import main
from curation.config import load_config
from curation.tools.synth import write_sample_corpus
from curation.engine.sink import read_ledger

SETS = ["sample.n_surface_uniform=2000", "sample.n_surface_curvature=2000", "sample.n_near_uniform=2000",
        "sample.n_near_curvature=1200", "sample.n_space=2000", "repair.resolution=128", "render.resolution=64",
        "vae.grid_resolution=32", "vae.n_eval_points=4000",
        "engine.stages=load,normalize,repair,geometry,vae,render,sample"]
PICK = ("mug", "chair", "capsule", "banner", "crate", "truncated", "points")
LICENSES = ["CC0-1.0", "CC-BY-4.0", None]
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run", "--window-size=1200,900"]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    entries = [e for e in write_sample_corpus(str(d / "corpus")) if any(p in e["uri"] for p in PICK)]
    with open(d / "manifest.jsonl", "w") as fh:
        for i, e in enumerate(entries):
            fh.write(json.dumps({"uri": e["uri"], "uid": e["uid"], "license": LICENSES[i % 3]}) + "\n")
    out = d / "out"
    args = ["run", "--input", str(d / "manifest.jsonl"), "--output", str(out), "--in-process"]
    for s in SETS:
        args += ["--set", s]
    assert main(args) == 0
    page = d / "report.html"
    assert main(["report", str(out), "--html", str(page)]) == 0
    return out, page


def _chromium():
    for name in ("chromium", "chromium-browser"):
        if shutil.which(name):
            return shutil.which(name)
    return None


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    from selenium import webdriver  # pinned in the test extra: a missing client is an error, not a skip
    from selenium.common.exceptions import WebDriverException
    from selenium.webdriver.chrome.service import Service

    binary, driver_bin = _chromium(), shutil.which("chromedriver")
    if not binary or not driver_bin:
        pytest.skip(f"Chromium cannot be started: chromium={binary}, chromedriver={driver_bin} "
                    "(apt-get install chromium chromium-driver; scripts/setup.sh does it)")
    opts = webdriver.ChromeOptions()
    for flag in CHROMIUM_FLAGS:
        opts.add_argument(flag)
    opts.add_argument(f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}")
    opts.binary_location = binary
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    try:
        drv = webdriver.Chrome(options=opts, service=Service(executable_path=driver_bin))
    except WebDriverException as exc:
        version = subprocess.run([binary, "--version"], capture_output=True, text=True).stdout.strip()
        pytest.skip(f"Chromium ({version or binary}) cannot be started by chromedriver: {exc.msg}")
    yield drv
    drv.quit()


def _open(drv, page):
    drv.get(page.as_uri())
    for _ in range(100):
        if drv.execute_script("return document.readyState === 'complete' && !!window.Plotly"):
            return
        time.sleep(0.1)
    raise AssertionError("the page did not finish loading or Plotly is missing")


def _scores(out, metric):
    rows = read_ledger(out).to_pylist()
    return [dict(r["metrics"])[metric] for r in rows if r["metrics"] and metric in dict(r["metrics"])]


def test_the_page_is_self_contained(report):
    text = report[1].read_text()
    assert not re.findall(r"""<script[^>]*\ssrc\s*=|<link\b|<img[^>]*\ssrc\s*=\s*(?!["']?data:)""", text)
    assert text.count("<img ") >= 3


def test_the_page_loads_without_console_errors_and_draws_every_section(report, browser):
    out, page = report
    _open(browser, page)
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert errors == [], errors
    plots = browser.execute_script(
        "return Array.from(document.querySelectorAll('.plotly-graph-div')).map(d => "
        "[d.id, d.classList.contains('js-plotly-plot'), d.querySelectorAll('svg.main-svg').length])")
    ids = {p[0] for p in plots}
    assert {"plot-funnel", "plot-reasons", "plot-times", "plot-licenses", "plot-gate-0"} <= ids
    assert all(drawn and svgs > 0 for _, drawn, svgs in plots), plots
    funnel = browser.execute_script("return document.getElementById('plot-funnel')._fullData[0].x")
    rows = read_ledger(out).to_pylist()
    assert funnel[0] == len(rows) and funnel[-1] == sum(r["status"] == "accepted" for r in rows)
    assert all(a >= b for a, b in zip(funnel, funnel[1:])), "a funnel only narrows"
    imgs = browser.execute_script("return Array.from(document.querySelectorAll('#thumbs img')).map(i => "
                                  "[i.naturalWidth, i.src.slice(0, 22)])")
    accepted = sum(r["status"] == "accepted" for r in rows)
    assert len(imgs) >= accepted and all(w > 0 and s == "data:image/png;base64," for w, s in imgs)
    headings = browser.execute_script("return Array.from(document.querySelectorAll('#thumbs h3')).map(h => "
                                      "h.textContent)")
    assert set(headings) == {"accepted"} | {r["reason"] for r in rows if r["reason"]}
    lic = browser.execute_script("return document.getElementById('plot-licenses')._fullData.map(t => t.y)")
    assert sum(lic[0]) == len(rows) and sum(lic[1]) == accepted


def test_the_threshold_explorer_counts_from_the_ledger_and_moves(report, browser):
    out, page = report
    _open(browser, page)
    metrics = browser.execute_script(
        "return Array.from(document.querySelectorAll('#explorer-gate option')).map(o => o.textContent.split(' ')[0])")
    i = metrics.index("geometry.thickness")
    values = sorted(_scores(out, "geometry.thickness"))
    run_threshold = load_config(out / "config.yaml").geometry.thin_max_thickness
    assert len(values) >= 4
    counts = []
    for t in (values[1] - 1e-9, values[-1] + 1e-9):
        keep, flips = browser.execute_script(
            "const sel = document.getElementById('explorer-gate'); sel.value = arguments[0];"
            "sel.dispatchEvent(new Event('change'));"
            "const box = document.getElementById('explorer-threshold'); box.value = arguments[1];"
            "box.dispatchEvent(new Event('input'));"
            "return [document.getElementById('explorer-keep').textContent,"
            "        document.querySelectorAll('#explorer-flips li').length]", str(i), repr(t))
        assert int(keep) == sum(v >= t for v in values)  # the gate passes thickness >= thin_max_thickness
        assert flips == sum((v >= t) != (v >= run_threshold) for v in values)
        counts.append(int(keep))
        moved = browser.execute_script(f"return document.getElementById('plot-gate-{i}').layout.shapes[1].x0")
        assert moved == pytest.approx(t)
    assert counts[0] != counts[1]
    assert not [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]


def test_the_funnel_accounts_for_every_object_without_a_browser(report):
    from curation.outputs.html import funnel_steps

    out, _ = report
    rows = read_ledger(out).to_pylist()
    steps = funnel_steps(rows, list(load_config(None).engine.stages))  # the default list, with stages not run here
    counts = [n for _, n in steps]
    assert steps[0] == ("inputs", len(rows)) and steps[-1] == ("accepted", sum(r["status"] == "accepted" for r in rows))
    assert all(a >= b for a, b in zip(counts, counts[1:]))
    assert counts[-2] == counts[-1], "after the last step only the accepted objects are left"
    assert "vae" in dict(steps) and "canonicalize" not in dict(steps) and "vlm" not in dict(steps), \
        "a stage no object ran is left out"


def test_a_run_without_renders_or_gates_still_gets_a_complete_page(tmp_path, browser):
    import trimesh

    from tests import meshes

    src = tmp_path / "in"
    src.mkdir()
    trimesh.Trimesh(*meshes.icosphere(2), process=False).export(src / "sphere.obj")
    (src / "lines.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\nl 2 3\n")
    out, page = tmp_path / "out", tmp_path / "r.html"
    args = ["run", "--input", str(src), "--output", str(out), "--in-process"]
    for s in ("sample.n_surface_uniform=500", "sample.n_surface_curvature=500", "sample.n_near_uniform=500",
              "sample.n_near_curvature=600", "sample.n_space=500", "repair.resolution=64",
              "engine.stages=load,normalize,repair,sample"):
        args += ["--set", s]
    assert main(args) == 0
    assert main(["report", str(out), "--html", str(page)]) == 0
    text = page.read_text()
    assert "no stored renders" in text and "no gate scores stored" in text and "load.no_triangles" in text
    _open(browser, page)
    assert not [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
