"""Every stage and gate of ``engine.stages`` through the real ``curate run``: Ray and ``--in-process``.

Each test runs a few generated objects through the whole chain with one stage or gate set to produce a known
verdict (accept, a specific reject code, a score-only note, a retryable failure) and checks the ledger. The VLM
gate talks to the loopback OpenAI-compatible server (tests/vlm_server.py) over a real socket.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from curation.cli import main
from curation.engine.sink import read_ledger
from tests import meshes
from tests.vlm_server import FakeVlmServer

BASE = ["repair.resolution=96", "sample.n_surface_uniform=1000", "sample.n_surface_curvature=1000",
        "sample.n_near_uniform=1000", "sample.n_near_curvature=600", "sample.n_space=1000",
        "sample.sdf_grid_resolution=32", "render.n_views=2", "render.resolution=64", "vae.grid_resolution=24", "vae.n_eval_points=2000",
        "repair.quality_metrics=false", "engine.rows_per_shard=2", "engine.num_workers=1",
        "engine.cpus_per_worker=0.5", "vlm.max_retries=0", "vlm.backoff_s=0"]
GOOD = {"quality": 4, "primitive": False, "ground_plane": False, "noisy_scan": False, "fragmented": False,
        "object_class": "thing"}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("gates_in")
    v, f = meshes.icosphere(3)
    blob = (v * (1.0 + 0.2 * np.sin(4 * v[:, :1]) * np.cos(3 * v[:, 1:2])), f)   # not a primitive sphere
    for name, mesh in (("sphere.obj", blob), ("torus.ply", meshes.torus()),
                       ("pair.stl", meshes.two_spheres(3.0, 2))):
        trimesh.Trimesh(*mesh, process=False).export(d / name)
    return d


@pytest.fixture(scope="module")
def vlm():
    with FakeVlmServer() as srv:
        yield srv


@pytest.fixture(autouse=True)
def _reset(vlm):
    vlm.mode, vlm.fail_first, vlm.answer = "ok", 0, dict(GOOD)


@pytest.fixture(scope="module")
def ray_local():
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield
    ray.shutdown()


def _run(inp, out, *sets, ray=False) -> dict:
    args = ["run", "--input", str(inp), "--output", str(out)] + ([] if ray else ["--in-process"])
    for s in BASE + list(sets):
        args += ["--set", s]
    assert main(args) == 0
    return {Path(r["source_uri"]).name: r for r in read_ledger(out).to_pylist()}


def _verdicts(rows: dict) -> dict:
    return {k: (r["status"], r["reason"]) for k, r in rows.items()}


def _all_on(vlm):
    return ["canonicalize.enabled=true", f"vlm.base_url={vlm.url}", "geometry.max_parts=1"]


@pytest.mark.parametrize("ray", [False, True], ids=["in_process", "ray"])
def test_all_nine_stages_run_and_each_object_gets_its_verdict(tmp_path, inputs, vlm, ray, request):
    if ray:
        request.getfixturevalue("ray_local")
    rows = _run(inputs, tmp_path / "out", *_all_on(vlm), ray=ray)
    assert _verdicts(rows) == {"sphere.obj": ("accepted", None), "torus.ply": ("accepted", None),
                               "pair.stl": ("rejected", "filter.geometry.too_many_parts")}
    for name in ("sphere.obj", "torus.ply"):
        row = rows[name]
        ran = {k for k, _ in row["seconds"]}
        assert ran >= {"load", "normalize", "repair", "canonicalize", "geometry", "vae", "render", "vlm", "sample"}
        metrics = dict(row["metrics"])
        assert metrics["vlm.quality"] == 4 and "vae.chamfer" in metrics and "canonicalize.confidence" in metrics
        assert metrics["canonicalize.calibrated"] == 1.0 and "canonicalize.kept_file_pose" in metrics  # the file decision ran
        assert json.loads(row["info"])["canonicalize.convention"] in ("+y", "+z", "rotated")
    assert "vlm" not in {k for k, _ in rows["pair.stl"]["seconds"]}          # a rejected object skips later gates


@pytest.mark.parametrize("answer,code", [({"quality": 1}, "filter.vlm.low_quality"),
                                         ({"primitive": True}, "filter.vlm.primitive"),
                                         ({"ground_plane": True}, "filter.vlm.ground_plane"),
                                         ({"noisy_scan": True}, "filter.vlm.noisy_scan"),
                                         ({"fragmented": True}, "filter.vlm.fragmented")])
def test_vlm_gate_rejects_with_the_code_of_the_answer(tmp_path, inputs, vlm, answer, code):
    vlm.answer = {**GOOD, **answer}
    rows = _run(inputs, tmp_path / "out", f"vlm.base_url={vlm.url}", "engine.stages=load,normalize,repair,"
                "render,vlm,sample")
    assert {k: v for k, v in _verdicts(rows).items()} == {n: ("rejected", code) for n in rows}
    assert len(rows) == 3


def test_vlm_gate_through_ray_rejects_and_records_the_answer(tmp_path, inputs, vlm, ray_local):
    vlm.answer = {**GOOD, "quality": 2}
    rows = _run(inputs, tmp_path / "out", f"vlm.base_url={vlm.url}", "engine.stages=load,normalize,repair,"
                "render,vlm,sample", ray=True)
    assert set(_verdicts(rows).values()) == {("rejected", "filter.vlm.low_quality")}
    assert all(dict(r["metrics"])["vlm.quality"] == 2 for r in rows.values())


def test_vlm_endpoint_failure_is_failed_and_a_rerun_completes_it(tmp_path, inputs, vlm):
    vlm.mode = "500"
    sets = [f"vlm.base_url={vlm.url}", "engine.stages=load,normalize,repair,render,vlm,sample"]
    rows = _run(inputs, tmp_path / "out", *sets)
    assert set(_verdicts(rows).values()) == {("failed", "error.vlm_endpoint")}
    vlm.mode = "ok"
    rows = _run(inputs, tmp_path / "out", *sets)
    assert set(_verdicts(rows).values()) == {("accepted", None)}
    assert all(r["attempts"] == 2 for r in rows.values())


def test_score_only_gates_keep_the_object_and_record_what_they_would_have_decided(tmp_path, inputs, vlm):
    vlm.answer = {**GOOD, "quality": 1}
    rows = _run(inputs, tmp_path / "out", f"vlm.base_url={vlm.url}", "vlm.score_only=true",
                "geometry.score_only=true", "geometry.max_parts=1",
                "engine.stages=load,normalize,repair,geometry,render,vlm,sample")
    assert set(_verdicts(rows).values()) == {("accepted", None)}
    info = {k: json.loads(r["info"]) for k, r in rows.items()}
    assert all(i["vlm.would_reject"] == "filter.vlm.low_quality" for i in info.values())
    assert info["pair.stl"]["geometry.would_reject"] == "filter.geometry.too_many_parts"
    assert "geometry.would_reject" not in info["sphere.obj"]


@pytest.mark.parametrize("sets,verdicts", [
    (["repair.enabled=false", "engine.stages=load,normalize,repair,sample"],
     {"sphere.obj": ("accepted", None), "torus.ply": ("accepted", None), "pair.stl": ("accepted", None)}),
    (["canonicalize.enabled=true", "canonicalize.min_confidence=1.01", "canonicalize.on_low_confidence=reject",
      "engine.stages=load,normalize,repair,canonicalize,sample"],
     {n: ("rejected", "canonicalize.low_confidence") for n in ("sphere.obj", "torus.ply", "pair.stl")}),
    (["vae.score_only=false", "vae.max_chamfer=0.0", "engine.stages=load,normalize,repair,vae,sample"],
     {n: ("rejected", "filter.vae.far") for n in ("sphere.obj", "torus.ply", "pair.stl")}),
    (["render.resolution=16", "engine.stages=load,normalize,repair,render,sample"],
     {n: ("accepted", None) for n in ("sphere.obj", "torus.ply", "pair.stl")}),
], ids=["repair_off_closed_inputs_pass", "canonicalize_reject_mode", "vae_reject_mode", "render_small"])
def test_each_gate_in_its_reject_mode(tmp_path, inputs, sets, verdicts):
    assert _verdicts(_run(inputs, tmp_path / "out", *sets)) == verdicts


def test_repair_disabled_rejects_an_open_mesh_as_not_configured(tmp_path):
    d = tmp_path / "in"
    d.mkdir()
    trimesh.Trimesh(*meshes.open_plane(), process=False).export(d / "plane.obj")
    trimesh.Trimesh(*meshes.cube_missing_face(), process=False).export(d / "open_box.obj")
    rows = _run(d, tmp_path / "out", "repair.enabled=false", "engine.stages=load,normalize,repair,sample")
    assert set(_verdicts(rows).values()) == {("rejected", "repair.not_configured")}
