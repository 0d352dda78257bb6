"""Hostile inputs through the real ``curate run``: the exact verdict per case, one row per input, nothing outside OUT.

Families (tests/hostile.py): empty / garbage / truncated files per format, count and size bombs, non-finite and
extreme numbers, glTF companion tricks, odd names (invalid UTF-8 among them), symlinks and special files, hidden
entries, fuzzed mutations of valid files; manifests with hostile uids, uris and lines; config values out of range.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import trimesh

from curation.io import ids
from curation.cli import main
from curation.engine.sink import check_complete, read_ledger
from schemas.reasons import REASONS
from tests import hostile, meshes

CHEAP = ["engine.stages=load,normalize,repair,sample", "repair.resolution=64", "sample.n_surface_uniform=500",
         "sample.n_surface_curvature=500", "sample.n_near_uniform=500", "sample.n_near_curvature=600",
         "sample.n_space=500", "repair.quality_metrics=false"]


def _run(inp, out, *extra) -> int:
    args = ["run", "--input", str(inp), "--output", str(out), "--in-process"]
    for s in CHEAP + list(extra):
        args += ["--set", s]
    return main(args)


def _snapshot(base: Path, skip: Path) -> dict:
    """Every path under ``base`` but ``skip``, with its size and mtime (links and special files by lstat)."""
    snap = {}
    for d, dirs, files in os.walk(os.fsencode(base)):
        dirs[:] = [x for x in dirs if os.path.join(d, x) != os.fsencode(skip)]
        for name in files + dirs:
            st = os.lstat(os.path.join(d, name))
            snap[os.path.join(d, name)] = (st.st_size, st.st_mtime_ns)
    return snap


def _rows_by_name(out) -> dict:
    """Current ledger rows keyed by the input's file name as bytes (names are any bytes)."""
    return {os.path.basename(os.fsencode(ids.local_path(r["source_uri"]))): r for r in read_ledger(out).to_pylist()}


@pytest.fixture(scope="module")
def folder_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("hostile")
    inp, out = base / "in", base / "out"
    cases = hostile.file_cases(inp, base / "outside")
    fuzz = {}
    for fmt in ("obj", "ply", "stl", "off", "glb"):
        for k, data in enumerate(hostile.mutations(hostile.mesh_bytes(fmt, meshes.torus()), seed=len(fmt), n=6)):
            name = f"fuzz{k}.{fmt}"
            (inp / name).write_bytes(data)
            fuzz[name] = True
    before = _snapshot(base, out)
    rc = _run(inp, out)
    after = _snapshot(base, out)
    return {"base": base, "inp": inp, "out": out, "cases": cases, "fuzz": fuzz, "rc": rc,
            "before": before, "after": after, "rows": _rows_by_name(out)}


def test_the_suite_is_large_enough(folder_run):
    n = len(folder_run["cases"]) + len(folder_run["fuzz"]) + len(MANIFEST_CASES) + len(BAD_CONFIG)
    assert n >= 100, n


def test_every_file_case_gets_its_exact_verdict(folder_run):
    rows, wrong = folder_run["rows"], []
    for name, want in folder_run["cases"].items():
        row = rows.get(os.fsencode(name))
        got = (row["status"], row["reason"]) if row else None
        if got != want:
            wrong.append(f"{name!r}: want {want}, got {got} ({(row or {}).get('message')})")
    assert not wrong, "\n".join(wrong)
    assert folder_run["rc"] == 0


def test_fuzzed_files_end_final_with_a_known_code_never_as_a_crash(folder_run):
    rows = folder_run["rows"]
    for name in folder_run["fuzz"]:
        row = rows[name.encode()]
        assert row["status"] in ("accepted", "rejected"), (name, row["reason"], row["message"])
        assert row["reason"] is None or (row["reason"] in REASONS and not row["reason"].startswith("error.")), name


def test_one_row_per_input_and_nothing_written_outside_the_output(folder_run):
    out = folder_run["out"]
    from curation.io.inputs import discover_inputs

    check = check_complete(out, discover_inputs(folder_run["inp"], exclude=out))
    assert not (check["missing"] or check["duplicated"] or check["extra"] or check["shard_duplicates"]
                or check["accepted_not_in_shards"]), check
    assert folder_run["before"] == folder_run["after"]
    names = set(folder_run["rows"])
    assert b".hidden.obj" not in names and b"inside.obj" not in names   # hidden entries: skipped, logged


def test_undecodable_names_are_stored_losslessly(folder_run):
    rows = folder_run["rows"]
    for raw in (b"latin1_\xe9\xff.obj", b"bad_utf8_\xc3\x28.obj"):
        row = rows[raw]
        assert row["source_uri"].startswith("file://")
        assert os.fsencode(ids.local_path(row["source_uri"])) == os.path.join(os.fsencode(folder_run["inp"]), raw)
    uni = rows["unicode_形状.obj".encode()]
    assert uni["source_uri"] == str(folder_run["inp"] / "unicode_形状.obj")   # valid UTF-8 stays a plain path


def test_a_rerun_does_nothing_and_an_output_inside_the_input_is_never_ingested(folder_run, capsys):
    inp = folder_run["inp"]
    nested = inp / "results"
    assert _run(inp, nested) == 0
    uris = read_ledger(nested).column("source_uri").to_pylist()
    assert not any(ids.local_path(u).startswith(str(nested)) for u in uris)
    capsys.readouterr()
    assert _run(inp, nested) == 0
    log = capsys.readouterr().out
    assert "to run: 0" in log and "output folder inside the input folder" in log
    assert sorted(read_ledger(nested).column("source_uri").to_pylist()) == sorted(uris)


# --------------------------------------------------------------------------
# Manifests
# --------------------------------------------------------------------------

MANIFEST_CASES = {
    # key: (manifest row or raw line, expected (status, reason) of its ledger row)
    "traversal_uid": ({"uri": "a.obj", "uid": "../../evil"}, ("accepted", None)),
    "absolute_uid": ({"uri": "b.obj", "uid": "/tmp/evil_abs"}, ("accepted", None)),
    "separator_uid": ({"uri": "c.obj", "uid": "sub/dir\\name"}, ("accepted", None)),
    "long_uid": ({"uri": "d.obj", "uid": "x" * 5000}, ("accepted", None)),
    "empty_uid": ({"uri": "e.obj", "uid": ""}, ("accepted", None)),
    "dot_uid": ({"uri": "f.obj", "uid": ".."}, ("accepted", None)),
    "duplicate_uid": ({"uri": "g.obj", "uid": "../../evil"}, ("rejected", "input.duplicate_uid")),
    # s3:// is read (curation/io/storage.py); here no S3 answers, which may pass: failed, retried next run
    "s3": ({"uri": "s3://bucket/key.glb"}, ("failed", "error.storage")),
    "http": ({"uri": "http://127.0.0.1:9/x.obj"}, ("rejected", "load.unsupported_scheme")),
    "missing": ({"uri": "nowhere.obj"}, ("rejected", "load.not_found")),
    "folder_uri": ({"uri": "."}, ("rejected", "input.special_file")),
    "empty_uri": ({"uri": "", "uid": "q"}, ("rejected", "input.bad_manifest_row")),
    "no_uri": ({"uid": "r"}, ("rejected", "input.bad_manifest_row")),
    "bad_json": ('{"uri": "a.obj", ', ("rejected", "input.bad_manifest_row")),
    "json_list": ("[1, 2]", ("rejected", "input.bad_manifest_row")),
    "unsupported_ext": ({"uri": "notes.txt"}, ("rejected", "load.unsupported_format")),
    "dedup_kept": ({"uri": "h.obj", "uid": "../../victim"}, ("accepted", None)),
    "dedup_copy": ({"uri": "i.obj", "uid": "../../victim_copy"}, ("rejected", "dedup.exact")),
}

BAD_CONFIG = [("repair.resolution=8", "repair.resolution must be 32 to 4096"),
              ("normalize.margin=1.5", "normalize.margin must be 0.0 to 0.5"),
              ("sample.sdf_rays=2", "must be odd"),
              ("engine.object_timeout_s=-1", "engine.object_timeout_s must be"),
              ("engine.max_attempts=0", "engine.max_attempts must be 1 to 100"),
              ("render.backend=vulkan", "render.backend must be one of"),
              ("vlm.min_quality=9", "vlm.min_quality must be 1 to 5"),
              ("engine.cpus_per_worker=.inf", "must be a finite number"),
              ("engine.stages=load,normalize", "must include 'sample'")]


@pytest.fixture(scope="module")
def manifest_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("manifest")
    src, out, export = base / "src", base / "out", base / "export"
    src.mkdir()
    for k, name in enumerate("abcdefg"):
        (src / f"{name}.obj").write_bytes(hostile.mesh_bytes("obj", meshes.box((1.0, 0.4 + 0.05 * k, 0.3))))
    (src / "notes.txt").write_text("not a mesh")
    twin = hostile.mesh_bytes("obj", meshes.box((0.9, 0.9, 0.2)))
    (src / "h.obj").write_bytes(twin)
    (src / "i.obj").write_bytes(twin)           # same bytes: dedup rejects i.obj and cleans up its mesh
    (base / "victim_copy.ply").write_text("must survive the dedup clean-up")
    lines, line_of = [], {}
    for key, (row, _) in MANIFEST_CASES.items():
        lines.append(row if isinstance(row, str) else json.dumps(row))
        line_of[key] = len(lines)
    lines.append(json.dumps({"uri": "a.obj", "uid": "../../evil", "license": "other"}))  # a repeated uri
    (src / "manifest.jsonl").write_text("\n".join(lines) + "\n")
    before = _snapshot(base, out)
    rc = _run(src / "manifest.jsonl", out)
    return {"base": base, "src": src, "out": out, "rc": rc, "line_of": line_of, "before": before,
            "after": _snapshot(base, out), "export": export}


def _manifest_row(run, key):
    rows = read_ledger(run["out"]).to_pylist()
    row, _ = MANIFEST_CASES[key]
    if isinstance(row, dict) and row.get("uri"):
        uri = row["uri"] if "://" in row["uri"] else os.path.normpath(str(run["src"] / row["uri"]))
    else:
        uri = f"{(run['src'] / 'manifest.jsonl').resolve()}#L{run['line_of'][key]}"
    match = [r for r in rows if r["source_uri"] == uri]
    assert len(match) == 1, (key, uri, len(match))
    return match[0]


@pytest.mark.parametrize("key", list(MANIFEST_CASES))
def test_manifest_case_gets_its_exact_verdict(manifest_run, key):
    row = _manifest_row(manifest_run, key)
    assert (row["status"], row["reason"]) == MANIFEST_CASES[key][1], row["message"]
    if row["reason"] == "input.bad_manifest_row":
        assert f"line {manifest_run['line_of'][key]}" in row["message"]


def test_hostile_uids_never_name_a_path_and_nothing_leaves_out(manifest_run):
    out, base = manifest_run["out"], manifest_run["base"]
    assert manifest_run["rc"] == 0
    assert manifest_run["before"] == manifest_run["after"]
    meshes_dir = out / "meshes"
    files = sorted(p.name for p in meshes_dir.iterdir())
    for uid in ("../../evil", "/tmp/evil_abs", "sub/dir\\name", "x" * 5000, ".."):
        assert f"{ids.file_stem(uid)}.glb" in files
    assert all(p.resolve().parent == meshes_dir.resolve() for p in meshes_dir.iterdir())
    assert not (base.parent / "evil.glb").exists() and not Path("/tmp/evil_abs.glb").exists()
    for shard in (out / "samples").glob("*.parquet"):   # the stored uid is the manifest's, unchanged
        tbl = pq.read_table(shard, columns=["uid", "mesh_path"]).to_pylist()
        for r in tbl:
            assert r["mesh_path"] == f"meshes/{ids.file_stem(r['uid'])}.glb"


def test_a_repeated_uri_keeps_its_first_line_and_is_reported(manifest_run):
    row = _manifest_row(manifest_run, "traversal_uid")
    assert row["license"] is None and row["uid"] == "../../evil"


def test_csv_manifest_with_a_byte_order_mark_and_a_ragged_line(tmp_path):
    (tmp_path / "m.obj").write_bytes(hostile.mesh_bytes("obj"))
    (tmp_path / "m.csv").write_bytes("\ufeffuri,uid,license\nm.obj,one,cc-by\nm2.obj,two,cc0,extra\n".encode())
    out = tmp_path / "out"
    assert _run(tmp_path / "m.csv", out) == 0
    rows = {r["source_uri"]: r for r in read_ledger(out).to_pylist()}
    assert rows[str(tmp_path / "m.obj")]["status"] == "accepted"
    assert rows[str(tmp_path / "m.obj")]["license"] == "cc-by"
    bad = rows[f"{(tmp_path / 'm.csv').resolve()}#L3"]
    assert bad["reason"] == "input.bad_manifest_row" and "line 3" in bad["message"]


# --------------------------------------------------------------------------
# Config and the CLI
# --------------------------------------------------------------------------


@pytest.mark.parametrize("setting,message", BAD_CONFIG)
def test_out_of_range_config_exits_2_naming_the_key_before_any_work(tmp_path, capsys, setting, message):
    (tmp_path / "in").mkdir()
    assert main(["run", "--input", str(tmp_path / "in"), "--output", str(tmp_path / "out"), "--in-process",
                 "--set", setting]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_curate_one_on_a_symlink_loop_reports_instead_of_a_traceback(tmp_path):
    os.symlink(tmp_path / "b.obj", tmp_path / "a.obj")
    os.symlink(tmp_path / "a.obj", tmp_path / "b.obj")
    res = subprocess.run([sys.executable, "-m", "curation.cli", "one", str(tmp_path / "a.obj"), "--no-isolate"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["reason"] == "load.not_found"
    assert "Traceback" not in res.stderr


# --------------------------------------------------------------------------
# The sink and the loader's byte budget
# --------------------------------------------------------------------------


def _accepted_record(name: str, **out):
    from curation.engine.stages import Record
    from curation.sampling.sample import SampleConfig, sample_object

    v, f = meshes.icosphere(2)
    cfg = SampleConfig(n_surface_uniform=200, n_surface_curvature=200, n_near_uniform=200, n_near_curvature=60,
                       n_space=200, sdf_grid_resolution=32)
    arrays, _ = sample_object(v * 0.9, f, cfg, 0)
    rec = Record(source_uri=f"/data/{name}", uid=name, sha256="0" * 64, status="accepted",
                 center=[0.0, 0.0, 0.0], scale=1.0, vertices=v * 0.9, faces=f)
    rec.out.update(arrays, n_vertices=len(v), n_faces=len(f), n_components=1, area=1.0, volume=1.0,
                   was_watertight=True, n_vertices_in=len(v), n_faces_in=len(f), **out)
    return rec


def test_one_record_the_sink_cannot_store_fails_alone_and_odd_strings_are_escaped(tmp_path):
    import numpy as np

    from curation.engine.sink import write_block
    from curation.engine.stages import Record

    good = _accepted_record("good")
    bad = _accepted_record("bad")
    del bad.out["n_surface_uniform"]                 # a required column left empty
    odd = Record(source_uri=os.fsdecode(b"/data/\xff\xfe.obj"), uid=os.fsdecode(b"u\xff"))
    odd.decide("load.corrupt", os.fsdecode(b"bad bytes \xc3\x28 in the message"))
    odd.info["load.name"] = os.fsdecode(b"\xff")
    odd.metrics["load.bytes"] = float("nan")
    rows = {r["uid"]: r for r in write_block([good, bad, odd], tmp_path, "f" * 16)}
    assert rows["good"]["status"] == "accepted" and rows["good"]["shard"]
    assert (rows["bad"]["status"], rows["bad"]["reason"]) == ("failed", "error.crashed")
    assert "n_surface_uniform" in rows["bad"]["message"]
    stored = {r["uid"]: r for r in read_ledger(tmp_path).to_pylist()}
    assert set(stored) == {"good", "bad", "u\\xff"}
    assert stored["u\\xff"]["reason"] == "load.corrupt" and "\\xc3(" in stored["u\\xff"]["message"]
    shard_uids = pq.read_table(tmp_path / rows["good"]["shard"], columns=["uid"]).column("uid").to_pylist()
    assert shard_uids == ["good"]
    assert np.isfinite(list(dict(stored["good"]["metrics"]).values()) or [0]).all()


def test_companions_count_against_max_bytes_and_dropped_textures_are_recorded(tmp_path):
    from PIL import Image

    from curation.errors import Reject
    from curation.io.load import LoadConfig, load_mesh

    v, f = meshes.box()
    tm = trimesh.Trimesh(v, f, process=False)
    uv = np.random.default_rng(0).random((len(v), 2))
    tm.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.new("RGB", (256, 256), (200, 40, 40)))
    d = tmp_path / "tex"
    d.mkdir()
    tm.export(d / "box.obj")
    tex = [p for p in d.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg")]
    assert tex, sorted(p.name for p in d.iterdir())
    main_size = (d / "box.obj").stat().st_size
    mtl_size = sum(p.stat().st_size for p in d.iterdir() if p.suffix == ".mtl")
    asset, _ = load_mesh(str(d / "box.obj"), LoadConfig(max_bytes=main_size + mtl_size + 10))
    assert any("over load.max_bytes" in x for x in asset.info["dropped"])          # the texture did not fit
    assert all(m.texture is None for m in asset.materials)
    asset, _ = load_mesh(str(d / "box.obj"), LoadConfig())
    assert "dropped" not in asset.info and any(m.texture is not None for m in asset.materials)
    gltf = tmp_path / "data_uri.gltf"
    gltf.write_bytes(hostile.gltf_with_buffer("data:application/octet-stream;base64," + "A" * 4000))
    with pytest.raises(Reject) as err:
        load_mesh(str(gltf), LoadConfig(max_bytes=gltf.stat().st_size + 100))
    assert err.value.code == "load.too_large"


def test_only_the_documented_error_codes_are_retried():
    from schemas.reasons import status_for

    retryable = {"error.crashed", "error.timeout", "error.memory", "error.vlm_endpoint", "error.lost",
                 "error.storage"}   # object storage that kept failing after retries (curation/io/storage.py)
    assert {c for c in REASONS if status_for(c) == "failed"} == retryable
    assert all(status_for(c) == "rejected" for c in REASONS if c.startswith(("load.", "input.", "filter.")))
