"""The funnel end to end: local Ray vs in-process, crash isolation, limits, resume, SIGKILL of the driver."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import trimesh

from curation.engine import driver as engine
from curation.config import load_config
from curation.engine.sink import check_complete, read_ledger
from schemas import io as sio
from tests import meshes

SMALL = ["sample.n_surface_uniform=2000", "sample.n_surface_curvature=2000", "sample.n_near_uniform=2000",
         "sample.n_near_curvature=1200", "sample.n_space=2000", "repair.resolution=128", "engine.rows_per_shard=2",
         "engine.num_workers=2", "engine.cpus_per_worker=0.5"]


def _write(path: Path, mesh) -> Path:
    trimesh.Trimesh(*mesh, process=False).export(path)
    return path


def make_inputs(d: Path, extra: dict | None = None) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    _write(d / "sphere.obj", meshes.icosphere(3))
    _write(d / "box.stl", meshes.box((1.0, 0.5, 0.3)))
    _write(d / "torus.ply", meshes.torus())
    _write(d / "flipped.off", meshes.flipped(meshes.icosphere(2)))
    (d / "corrupt.glb").write_bytes(b"glTF\x02\x00\x00\x00garbage")
    (d / "lines.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\nl 2 3\n")
    for name, mesh in (extra or {}).items():
        _write(d / name, mesh)
    return d


def _cfg(*extra, stages=None):
    over = list(SMALL) + list(extra)
    if stages:
        over.append(f"engine.stages={stages}")
    return load_config(None, over)


@pytest.fixture(scope="module")
def ray_local():
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield
    ray.shutdown()


def _ledger(out) -> dict:
    return {Path(r["source_uri"]).name: r for r in read_ledger(out).to_pylist()}


def _samples(out) -> dict:
    rows = {}
    for f in sorted((Path(out) / "samples").glob("*.parquet")):
        tbl = sio.read_table(f)
        for i in range(tbl.num_rows):
            row = sio.table_row(tbl, i)
            rows[Path(row["source_uri"]).name] = row
    return rows


def test_ray_funnel_matches_in_process_and_isolates_a_native_crash(tmp_path, ray_local):
    src = make_inputs(tmp_path / "in", {"crash__abort__.obj": meshes.icosphere(2)})
    stages = "load,normalize,curation.engine.faults:FaultStage,repair,sample"
    ray_out, local_out = tmp_path / "ray", tmp_path / "local"
    check = engine.run(_cfg(stages=stages), str(src), str(ray_out), log=lambda *_: None)
    assert not check["missing"] and not check["duplicated"] and check["shard_duplicates"] == 0
    led = _ledger(ray_out)
    assert len(led) == 7
    assert led["crash__abort__.obj"]["status"] == "failed" and led["crash__abort__.obj"]["reason"] == "error.crashed"
    assert "SIGABRT" in led["crash__abort__.obj"]["message"]
    for name in ("sphere.obj", "box.stl", "torus.ply", "flipped.off"):
        assert led[name]["status"] == "accepted", (name, led[name]["reason"], led[name]["message"])
    assert led["corrupt.glb"]["reason"] == "load.corrupt"
    assert led["lines.obj"]["reason"] == "load.no_triangles"

    engine.run(_cfg("engine.in_process=true", stages=stages), str(src), str(local_out), log=lambda *_: None)
    a, b = _samples(ray_out), _samples(local_out)
    assert set(a) == set(b) == {"sphere.obj", "box.stl", "torus.ply", "flipped.off"}
    for name in a:
        for col in ("surface_points", "surface_normals", "sdf_near_uniform_values", "sdf_space_points"):
            np.testing.assert_array_equal(a[name][col], b[name][col], err_msg=f"{name} {col}")
        assert a[name]["uid"] == b[name]["uid"] == a[name]["sha256"]
    for f in (ray_out / "samples").glob("*.parquet"):
        md = sio.read_metadata(f)
        assert md["config_fingerprint"] == (ray_out / "fingerprint.txt").read_text().strip()


def test_timeout_memory_and_exceptions_become_failed_rows(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    for name in ("ok.obj", "slow__hang__.obj", "big__hog__.obj", "bug__raise__.obj"):
        _write(src / name, meshes.icosphere(1))
    cfg = _cfg("engine.in_process=true", "engine.object_timeout_s=12", "engine.object_memory_mb=700",
               stages="load,curation.engine.faults:FaultStage,normalize,sample")
    check = engine.run(cfg, str(src), str(tmp_path / "out"), log=lambda *_: None)
    assert not check["missing"]
    led = _ledger(tmp_path / "out")
    assert led["ok.obj"]["status"] == "accepted"
    assert led["slow__hang__.obj"]["reason"] == "error.timeout"
    assert led["big__hog__.obj"]["reason"] == "error.memory"
    assert led["bug__raise__.obj"]["reason"] == "error.crashed"
    assert "RuntimeError: injected fault" in led["bug__raise__.obj"]["message"]


def test_resume_skips_final_objects_and_retries_failed_ones(tmp_path):
    src = make_inputs(tmp_path / "in", {"crash__abort__.obj": meshes.icosphere(1)})
    stages = "load,curation.engine.faults:FaultStage,normalize,repair,sample"
    cfg = _cfg("engine.in_process=true", "engine.max_attempts=2", stages=stages)
    out = tmp_path / "out"
    engine.run(cfg, str(src), str(out), log=lambda *_: None)
    first = _ledger(out)
    logs = []
    engine.run(cfg, str(src), str(out), log=logs.append)
    assert "to run: 1" in logs[0]  # only the failed object is retried
    second = _ledger(out)
    assert second["crash__abort__.obj"]["attempts"] == 2
    for name, row in first.items():
        if row["status"] != "failed":
            assert second[name]["finished_at"] == row["finished_at"]
    hist = pq.read_table(next((out / "history").glob("ledger-*.parquet"))).to_pylist()
    assert [Path(r["source_uri"]).name for r in hist] == ["crash__abort__.obj"]
    logs.clear()
    engine.run(cfg, str(src), str(out), log=logs.append)
    assert "to run: 0" in logs[0] and "out of attempts: 1" in logs[0]
    assert len(read_ledger(out)) == 7


def test_changed_config_in_the_same_folder_is_refused(tmp_path):
    from curation.errors import ConfigError

    src = tmp_path / "in"
    src.mkdir()
    _write(src / "a.obj", meshes.icosphere(1))
    engine.run(_cfg("engine.in_process=true", stages="load,normalize,sample"), str(src), str(tmp_path / "o"),
               log=lambda *_: None)
    with pytest.raises(ConfigError, match="another config"):
        engine.run(_cfg("engine.in_process=true", "sample.n_space=999", stages="load,normalize,sample"), str(src),
                   str(tmp_path / "o"), log=lambda *_: None)


def _rows_now(out) -> int:
    """Ledger rows committed so far (0 while there is no ledger, or while a compaction swaps files)."""
    try:
        tbl = read_ledger(out, columns=["source_uri"])
    except Exception:  # noqa: BLE001 - a file replaced under us: ask again
        return 0
    return 0 if tbl is None else tbl.num_rows


def test_driver_killed_with_sigkill_then_rerun_accounts_for_every_object_once(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    for i in range(10):
        _write(src / f"s{i:02d}.obj", meshes.icosphere(2, radius=0.5 + 0.05 * i))
    out = tmp_path / "out"
    args = [sys.executable, "-m", "curation.cli", "run", "--input", str(src), "--output", str(out),
            "--set", "engine.stages=load,normalize,repair,sample", "--set", "engine.rows_per_shard=1"]
    for s in SMALL:
        if "rows_per_shard" not in s:
            args += ["--set", s]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 400
    while time.monotonic() < deadline and _rows_now(out) < 3:
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)  # the driver only; Ray's own processes follow it down
    proc.wait()
    done = _rows_now(out)
    assert 3 <= done < 10, f"the driver should have been killed half way ({done} rows)"
    rerun = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stdout[-2000:] + rerun.stderr[-2000:]
    inputs = engine.discover_inputs(src)
    check = check_complete(out, inputs)
    assert not check["missing"] and not check["duplicated"] and not check["accepted_not_in_shards"]
    assert check["shard_rows"] == 10 and check["shard_duplicates"] == 0
    statuses = [r["status"] for r in read_ledger(out).to_pylist()]
    assert statuses == ["accepted"] * 10


def test_default_stages_run_and_the_ledger_names_the_skipped_ones(tmp_path):
    import json

    src = tmp_path / "in"
    src.mkdir()
    _write(src / "ring.obj", meshes.torus())  # not a primitive (a sphere would be, and rejected as one)
    engine.run(_cfg("engine.in_process=true", "render.resolution=64", "render.n_views=2"), str(src),
               str(tmp_path / "out"), log=lambda *_: None)
    row = read_ledger(tmp_path / "out").to_pylist()[0]
    assert row["status"] == "accepted", (row["reason"], row["message"])
    info = json.loads(row["info"])
    assert "vlm" in info["skipped_stages"]  # no endpoint configured: skipped, and the ledger says so
    metrics = dict(row["metrics"])
    assert "vae.iou" in metrics and "geometry.n_parts" in metrics, sorted(metrics)  # the gates ran and scored
    shard = sio.read_table(next((tmp_path / "out" / "samples").glob("*.parquet")))
    assert len(shard.column("render_png")[0]) == 2


def test_identical_files_keep_one_accepted_row_and_reject_the_copies(tmp_path):
    import shutil

    src = tmp_path / "in"
    src.mkdir()
    _write(src / "a_sphere.obj", meshes.icosphere(3))
    shutil.copy(src / "a_sphere.obj", src / "b_copy.obj")
    _write(src / "torus.ply", meshes.torus())
    cfg = _cfg("engine.in_process=true", stages="load,normalize,repair,sample")
    check = engine.run(cfg, str(src), str(tmp_path / "out"), log=lambda *_: None)
    assert not check["missing"] and not check["duplicated"] and check["shard_duplicates"] == 0
    assert not check["accepted_not_in_shards"]
    led = _ledger(tmp_path / "out")
    assert led["a_sphere.obj"]["status"] == "accepted" and led["torus.ply"]["status"] == "accepted"
    copy = led["b_copy.obj"]
    assert (copy["status"], copy["reason"], copy["shard"]) == ("rejected", "dedup.exact", None)
    assert "a_sphere.obj" in copy["message"]
    assert set(_samples(tmp_path / "out")) == {"a_sphere.obj", "torus.ply"}
    # the superseded accepted row is kept in history, and a rerun changes nothing (rejected is final)
    hist = read_ledger(tmp_path / "out", include_history=True).to_pylist()
    assert any(Path(r["source_uri"]).name == "b_copy.obj" and r["status"] == "accepted" for r in hist)
    engine.run(cfg, str(src), str(tmp_path / "out"), log=lambda *_: None)
    assert {k: (v["status"], v["reason"]) for k, v in _ledger(tmp_path / "out").items()} == \
        {k: (v["status"], v["reason"]) for k, v in led.items()}
    assert len(list((tmp_path / "out" / "meshes").glob("*.glb"))) == 2  # same bytes, same uid: one file, kept


def test_reconcile_with_dedup_and_superseded_rows_but_no_duplicates(tmp_path):
    """A ledger with a row written twice (a driver killed after writing a part, then the rerun) and no identical
    files: dedup finds nothing, the older row goes to history, one current row per input remains."""
    import shutil

    from curation.engine.sink import reconcile

    src = tmp_path / "in"
    src.mkdir()
    _write(src / "sphere.obj", meshes.icosphere(2))
    _write(src / "torus.ply", meshes.torus())
    cfg = _cfg("engine.in_process=true", "engine.dedup=true", stages="load,normalize,repair,sample")
    out = tmp_path / "out"
    engine.run(cfg, str(src), str(out), log=lambda *_: None)
    part = sorted((out / "ledger").glob("*.parquet"))[0]
    shutil.copy(part, part.with_name("part-zz-again.parquet"))          # the same rows once more
    cur = reconcile(out, (out / "fingerprint.txt").read_text().strip(), dedup=True)
    assert sorted(Path(u).name for u in cur.column("source_uri").to_pylist()) == ["sphere.obj", "torus.ply"]
    assert len(read_ledger(out)) == 2 and len(read_ledger(out, include_history=True)) > 2


def test_canonicalize_stage_turns_a_misposed_chair_upright_and_records_it_in_shards_and_ledger(tmp_path):
    """The funnel with canonicalize on (ensemble, the shipped model): a chair lying on its back (a quarter turn)
    comes out +Y up; the shard row holds the proper rotation, the method and the confidence, the ledger the
    stage's metrics; in reject mode an unreachable confidence rejects every object with its reason, none lost."""
    import json

    from curation.canon import features as cf
    from curation.canon.training import procedural

    v, f = procedural.make_object("chair", np.random.default_rng(7))
    turn = cf.rotations_24()[5]                               # +Y up in the file becomes turn @ +Y
    src = tmp_path / "in"
    src.mkdir()
    _write(src / "lying_chair.obj", (v @ turn.T, f))
    _write(src / "upright_chair.obj", (v, f))
    stages = "load,normalize,repair,canonicalize,sample"
    engine.run(_cfg("engine.in_process=true", "canonicalize.enabled=true", stages=stages), str(src),
               str(tmp_path / "out"), log=lambda *_: None)
    led, rows = _ledger(tmp_path / "out"), _samples(tmp_path / "out")
    assert {r["status"] for r in led.values()} == {"accepted"}, led
    for name, up_in_file in (("lying_chair.obj", turn @ [0.0, 1.0, 0.0]), ("upright_chair.obj", [0.0, 1.0, 0.0])):
        r = np.asarray(rows[name]["rotation"], float).reshape(3, 3)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-6) and np.linalg.det(r) == pytest.approx(1.0, abs=1e-6)
        assert np.degrees(np.arccos(np.clip((r @ up_in_file)[1], -1, 1))) < 10.0, (name, r)   # upright again
        assert rows[name]["canonical_method"] == "ensemble" and 0.0 <= rows[name]["canonical_confidence"] <= 1.0
        metrics = dict(led[name]["metrics"])
        assert "canonicalize.confidence" in metrics, sorted(metrics)
        assert metrics["canonicalize.confidence"] == pytest.approx(rows[name]["canonical_confidence"])
    # do no harm: the upright OBJ keeps its axes exactly (the +Y convention), the lying one is turned by the model
    assert np.array_equal(np.asarray(rows["upright_chair.obj"]["rotation"], float).reshape(3, 3), np.eye(3))
    assert json.loads(led["upright_chair.obj"]["info"])["canonicalize.convention"] == "+y"
    assert json.loads(led["lying_chair.obj"]["info"])["canonicalize.convention"] == "rotated"
    engine.run(_cfg("engine.in_process=true", "canonicalize.enabled=true", "canonicalize.min_confidence=1.01",
                    "canonicalize.on_low_confidence=reject", stages=stages), str(src), str(tmp_path / "rej"),
               log=lambda *_: None)
    led = _ledger(tmp_path / "rej")
    assert sorted(led) == ["lying_chair.obj", "upright_chair.obj"]
    assert {(r["status"], r["reason"]) for r in led.values()} == {("rejected", "canonicalize.low_confidence")}
    assert json.loads(led["lying_chair.obj"]["info"])["canonicalize.low_confidence"] is True


def test_canonicalize_keeps_a_z_up_stl_by_its_convention_and_a_gltf_upright(tmp_path):
    """Do no harm through the funnel: an STL exported +Z up (its usual convention) gets exactly the +Z convention's
    rotation, and the same chair as an upright glb keeps the identity; both are recorded as kept."""
    import json

    from curation.canon.canonicalize import CONVENTION_FRAMES
    from curation.canon.training import procedural

    v, f = procedural.make_object("chair", np.random.default_rng(7))
    src = tmp_path / "in"
    src.mkdir()
    _write(src / "chair_zup.stl", (v @ CONVENTION_FRAMES["+z"], f))       # the chair's up is the file's +Z
    _write(src / "chair.glb", (v, f))
    engine.run(_cfg("engine.in_process=true", "canonicalize.enabled=true",
                    stages="load,normalize,repair,canonicalize,sample"), str(src), str(tmp_path / "out"),
               log=lambda *_: None)
    led, rows = _ledger(tmp_path / "out"), _samples(tmp_path / "out")
    assert {r["status"] for r in led.values()} == {"accepted"}, led
    for name, want, conv in (("chair_zup.stl", CONVENTION_FRAMES["+z"], "+z"), ("chair.glb", np.eye(3), "+y")):
        assert np.allclose(np.asarray(rows[name]["rotation"], float).reshape(3, 3), want, atol=1e-6), name
        assert json.loads(led[name]["info"])["canonicalize.convention"] == conv
        assert dict(led[name]["metrics"])["canonicalize.kept_file_pose"] == 1.0


def test_canonicalize_reads_the_file_origin_through_the_normalizer(tmp_path):
    """The stage hands the canonicalizer the file's own origin (moved by the normalizer to -center * scale): a cube,
    which no shape cue can stand up, is stood on the face that holds its file's origin (the pivot), in two files
    whose pivots are on different faces."""
    src = tmp_path / "in"
    src.mkdir()
    want = {"pivot_minus_x.obj": np.array([1.0, 0, 0]), "pivot_plus_z.obj": np.array([0, 0, -1.0])}
    for name, up in want.items():
        _write(src / name, meshes.box((2.0, 2.0, 2.0), center=up))     # the origin: the middle of the face under up
    engine.run(_cfg("engine.in_process=true", "canonicalize.enabled=true", "canonicalize.trust_file=false",
                    stages="load,normalize,repair,canonicalize,sample"), str(src), str(tmp_path / "out"),
               log=lambda *_: None)
    led, rows = _ledger(tmp_path / "out"), _samples(tmp_path / "out")
    assert {r["status"] for r in led.values()} == {"accepted"}, led
    for name, up in want.items():
        r = np.asarray(rows[name]["rotation"], float).reshape(3, 3)
        assert r[1] @ up > np.cos(np.radians(5)), (name, r[1])
        assert dict(led[name]["metrics"])["canonicalize.origin_base"] == 1.0


def test_a_tilted_file_stood_up_is_normalized_again_and_maps_back_to_its_source(tmp_path):
    """A file tilted by no quarter turn, stood up: its turned pose would reach out of the normalized box (a cube
    turned 45 deg about its up reaches sqrt(2) of it; the space samples' box is 1.05), so the stage normalizes the
    turned pose again. Every surface sample lies in [-1, 1]^3, the SDF's sign test passes (the object is accepted),
    and the row's center, scale and rotation take the samples back onto the source file's surface."""
    from scipy.spatial.transform import Rotation

    src = tmp_path / "in"
    src.mkdir()
    tilt = Rotation.from_euler("xyz", [0.5, 0.3, 0.8]).as_matrix()
    v, f = meshes.box((2.0, 1.2, 0.6))
    src_v = np.asarray(v, float) @ tilt.T * 3.0 + np.array([5.0, -2.0, 1.0])
    _write(src / "tilted.obj", (src_v, f))
    engine.run(_cfg("engine.in_process=true", "canonicalize.enabled=true", "canonicalize.trust_file=false",
                    stages="load,normalize,canonicalize,sample"), str(src), str(tmp_path / "out"),   # no remeshing
               log=lambda *_: None)
    led, rows = _ledger(tmp_path / "out"), _samples(tmp_path / "out")
    assert led["tilted.obj"]["status"] == "accepted", led["tilted.obj"]
    row = rows["tilted.obj"]
    r = np.asarray(row["rotation"], float).reshape(3, 3)
    assert np.abs(r).max(axis=1).min() < 0.99, ("the test needs a turn that is no quarter turn", r)
    pts = sio.row_arrays(row)["surface_points"].astype(float)
    assert np.abs(pts).max() <= 1.0 + 1e-5
    back = pts @ r / row["scale"] + np.asarray(row["center"], float)    # x_src = R.T @ x_norm / scale + center
    _, dist, _ = trimesh.proximity.closest_point(trimesh.Trimesh(src_v, f), back)
    assert dist.max() < 1e-4 * 3.0, dist.max()


def test_canonicalize_geometric_path_reaches_the_stage_and_its_calibration_check(tmp_path):
    """canonicalize.geometric_path through the funnel: other geometric weights are refused before any object while
    trust_file needs the shipped calibration (fitted for the shipped weights); with trust_file off the same weights
    run, and the objects are scored with them (a linear file gives other confidences than the shipped scorer)."""
    import json

    from curation.canon import canonicalize as cc
    from curation.canon.training import fit_geometric, procedural
    from curation.errors import ConfigError

    weights = tmp_path / "linear.json"
    weights.write_text(json.dumps(fit_geometric.weights_record(
        np.linspace(-1, 1, 12), cc.geometric_weights()[1], "python -m curation.canon.training.fit_geometric", 0, 0, {})))
    v, f = procedural.make_object("chair", np.random.default_rng(7))
    src = tmp_path / "in"
    src.mkdir()
    _write(src / "lying_chair.obj", (v @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]).T, f))
    stages = "load,normalize,repair,canonicalize,sample"
    with pytest.raises(ConfigError, match="geometric_sha256"):
        engine.run(_cfg("engine.in_process=true", "canonicalize.enabled=true",
                        f"canonicalize.geometric_path={weights}", stages=stages), str(src), str(tmp_path / "bad"),
                   log=lambda *_: None)
    assert not (tmp_path / "bad" / "ledger").exists(), "refused before any object"
    conf = {}
    for tag, extra in (("shipped", []), ("linear", [f"canonicalize.geometric_path={weights}"])):
        out = tmp_path / tag
        engine.run(_cfg("engine.in_process=true", "canonicalize.enabled=true", "canonicalize.trust_file=false",
                        *extra, stages=stages), str(src), str(out), log=lambda *_: None)
        led = _ledger(out)
        assert set(led) == {"lying_chair.obj"} and led["lying_chair.obj"]["status"] == "accepted", led
        conf[tag] = dict(led["lying_chair.obj"]["metrics"])["canonicalize.confidence"]
    assert conf["shipped"] != conf["linear"], conf


@pytest.mark.parametrize("env, key, want", [
    (None, "", "local"),                         # nothing said: a Ray of its own, never one `ray start` left running
    ("127.0.0.1:6379", "", None),                # RAY_ADDRESS (a Ray job's driver): Ray reads it
    (None, "auto", "auto"),                      # asked to join a running cluster
    ("127.0.0.1:6379", "10.0.0.1:6379", "10.0.0.1:6379"),
])
def test_the_ray_address_a_run_connects_to(monkeypatch, env, key, want):
    import ray

    calls = []
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **kw: calls.append(kw))
    monkeypatch.setattr(engine, "_quiet_native_stderr", lambda: None)
    if env is None:
        monkeypatch.delenv("RAY_ADDRESS", raising=False)
    else:
        monkeypatch.setenv("RAY_ADDRESS", env)
    engine._init_ray(load_config(None, [f"engine.ray_address={key}"] if key else []))
    assert len(calls) == 1 and calls[0]["address"] == want
    assert calls[0].get("include_dashboard", True) is (want != "local")


def test_the_face_budget_and_the_surface_bound_through_curate_run(tmp_path):
    """Through the run: the default budget keeps the mesh within its error bound and says so in the ledger, and a
    surface over repair.max_surface_faces is made again at a lower resolution, recorded in the same row."""
    src = tmp_path / "in"
    src.mkdir()
    _write(src / "ring.obj", meshes.torus())
    led = {}

    def run(name, *extra):
        engine.run(_cfg("engine.in_process=true", *extra, stages="load,normalize,repair,sample"), str(src),
                   str(tmp_path / name), log=lambda *_: None)
        row = read_ledger(tmp_path / name).to_pylist()[0]
        assert row["status"] == "accepted", (row["reason"], row["message"])
        led[name] = dict(row["metrics"])
    run("default")
    d = led["default"]
    assert d["repair.budget_budgeted"] == 1.0 and d["repair.budget_error_bounded"] == 1.0
    assert d["repair.faces_out"] < d["repair.budget_faces_before"]
    assert d["repair.budget_feature_vertices"] > 0 and d["repair.budget_feature_deviation_max"] <= 1e-4
    assert d["repair.surface_retry"] == 0.0 and d["repair.resolution"] == 128
    limit = int(d["repair.budget_faces_before"]) // 2                  # half the surface the budget got
    run("bounded", f"repair.max_surface_faces={limit}")
    b = led["bounded"]
    assert b["repair.surface_retry"] == 1.0 and b["repair.faces_first_surface"] == d["repair.budget_faces_before"]
    assert b["repair.resolution"] < 128 and b["repair.budget_faces_before"] <= limit


def test_a_thin_shell_is_rejected_before_the_face_budget_through_curate_run(tmp_path):
    """Through the run: a sheet is rejected as thin_shell with the gate's scores and no budget metrics; with the gate
    in score-only mode the same sheet is budgeted and the gate records the same verdict as would_reject."""
    src = tmp_path / "in"
    src.mkdir()
    _write(src / "sheet.obj", meshes.open_plane(24, size=1.6))
    rows = {}
    for name, extra in (("gate", []), ("score_only", ["geometry.score_only=true"])):
        engine.run(_cfg("engine.in_process=true", "repair.resolution=256", *extra,
                        stages="load,normalize,repair,geometry,sample"), str(src), str(tmp_path / name),
                   log=lambda *_: None)
        rows[name] = read_ledger(tmp_path / name).to_pylist()[0]
    gate, late = rows["gate"], rows["score_only"]
    assert gate["status"] == "rejected" and gate["reason"] == "filter.geometry.thin_shell"
    m = dict(gate["metrics"])
    assert m["geometry.before_budget"] == 1.0 and "repair.budget_faces_before" not in m
    assert late["status"] == "accepted" and "repair.budget_faces_before" in dict(late["metrics"])
    assert '"geometry.would_reject": "filter.geometry.thin_shell"' in late["info"]


def test_parts_and_primitives_are_rejected_before_the_repair_and_the_budget_through_curate_run(tmp_path):
    """Through the run, on files: 100 separate tori are rejected as too_many_parts before any repair (no repair
    metrics beyond the input's), a box as primitive before the face budget, both with the gate's scores; a torus is
    accepted and budgeted. In score-only mode the soup and the box are repaired and budgeted, and the gate records
    the same verdicts as would_reject."""
    src = tmp_path / "in"
    src.mkdir()
    tori = [meshes.torus(0.03, 0.012, 12, 8) for _ in range(100)]
    n = len(tori[0][0])
    soup = (np.concatenate([v + [0.18 * (i % 10) - 0.8, 0.18 * (i // 10) - 0.8, 0.0] for i, (v, _) in enumerate(tori)]),
            np.concatenate([f + i * n for i, (_, f) in enumerate(tori)]))
    _write(src / "soup.ply", soup)
    _write(src / "box.stl", meshes.box((1.6, 1.0, 1.2)))
    _write(src / "torus.ply", meshes.torus(0.6, 0.25, 48, 24))
    rows = {}
    for name, extra in (("gate", []), ("score_only", ["geometry.score_only=true"])):
        engine.run(_cfg("engine.in_process=true", "repair.resolution=256", *extra,
                        stages="load,normalize,repair,geometry,sample"), str(src), str(tmp_path / name),
                   log=lambda *_: None)
        rows[name] = {Path(r["source_uri"]).name: r for r in read_ledger(tmp_path / name).to_pylist()}
    gate, late = rows["gate"], rows["score_only"]
    soup_m, box_m = dict(gate["soup.ply"]["metrics"]), dict(gate["box.stl"]["metrics"])
    assert gate["soup.ply"]["reason"] == "filter.geometry.too_many_parts"
    assert soup_m["geometry.before_repair"] == 1.0 and soup_m["geometry.n_parts"] == 100
    assert not any(k.startswith("repair.") and not k.startswith("repair.in_") for k in soup_m)
    assert gate["box.stl"]["reason"] == "filter.geometry.primitive"
    assert box_m["geometry.before_budget"] == 1.0 and "repair.budget_faces_before" not in box_m
    assert gate["torus.ply"]["status"] == "accepted" and "repair.budget_faces_before" in dict(gate["torus.ply"]["metrics"])
    assert all(r["status"] == "accepted" for r in late.values())
    assert '"geometry.would_reject": "filter.geometry.too_many_parts"' in late["soup.ply"]["info"]
    assert '"geometry.would_reject": "filter.geometry.primitive"' in late["box.stl"]["info"]
    assert "repair.budget_faces_before" in dict(late["box.stl"]["metrics"])
