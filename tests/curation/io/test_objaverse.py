"""Objaverse inputs through `curate run --in-process`: a small mirror in the Objaverse 1.0 layout and an
Objaverse-XL style Parquet manifest, both written by the test (real GLBs made with trimesh)."""

import gzip
import hashlib
import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import trimesh

from curation.io import objaverse
from curation.cli import main
from curation.io.inputs import discover_inputs
from curation.engine.sink import check_complete, read_ledger
from tests import meshes

SMALL = ["sample.n_surface_uniform=2000", "sample.n_surface_curvature=2000", "sample.n_near_uniform=2000",
         "sample.n_near_curvature=1200", "sample.n_space=2000", "repair.resolution=96",
         "engine.stages=load,normalize,repair,sample", "engine.keep_meshes=false"]
SETS = [a for s in SMALL for a in ("--set", s)]


def _uid(name: str) -> str:
    return hashlib.md5(name.encode()).hexdigest()  # Objaverse uids are 32 hex digits


A, B, C, D, E, F = (_uid(n) for n in "abcdef")


def _glb(mesh) -> bytes:
    return trimesh.Trimesh(*mesh, process=False).export(file_type="glb")


def _gz_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with gzip.open(path, "wt", encoding="utf-8") as fh:
        json.dump(data, fh)


@pytest.fixture(scope="module")
def mirror(tmp_path_factory) -> Path:
    """An Objaverse 1.0 mirror: two shards, one object listed but not downloaded, one hostile path."""
    root = tmp_path_factory.mktemp("objaverse") / "hf-objaverse-v1"
    files = {A: ("000-000", _glb(meshes.icosphere(2, radius=0.8))), B: ("000-000", _glb(meshes.box((1.0, 0.5, 0.3)))),
             C: ("000-001", _glb(meshes.torus(1.0, 0.35, 24, 12))), D: ("000-001", b"glTF\x02\x00\x00\x00broken")}
    paths = {uid: f"glbs/{shard}/{uid}.glb" for uid, (shard, _) in files.items()}
    paths[E] = f"glbs/000-001/{E}.glb"            # listed, never downloaded
    paths[F] = "glbs/000-001/../../../outside.glb"  # a path that leaves the mirror
    for uid, (shard, data) in files.items():
        (root / "glbs" / shard).mkdir(parents=True, exist_ok=True)
        (root / "glbs" / shard / f"{uid}.glb").write_bytes(data)
    _gz_json(root / objaverse.OBJECT_PATHS, paths)
    _gz_json(root / "metadata" / "000-000.json.gz", {A: {"uid": A, "name": "Ball", "license": "by"},
                                                     B: {"uid": B, "name": "Crate", "license": "cc0"}})
    _gz_json(root / "metadata" / "000-001.json.gz", {C: {"uid": C, "name": "Ring", "license": "by-sa"},
                                                     D: {"uid": D, "name": "Broken", "license": "by-nc"}})
    return root


def _rows(out: Path) -> dict:
    return {r["uid"]: r for r in read_ledger(out).to_pylist()}


def test_discover_v1_selects_by_uid_and_limit_and_reads_licenses(mirror):
    notes = []
    items = discover_inputs(mirror, notes=notes)
    by_uid = {i["uid"]: i for i in items}
    assert set(by_uid) == {A, B, C, D, F}  # E is listed but not in the mirror: not an input
    assert by_uid[F]["reject"][0] == "input.bad_manifest_row"
    assert by_uid[A]["uri"] == str(mirror / "glbs" / "000-000" / f"{A}.glb")
    assert [by_uid[u]["license"] for u in (A, B, C, D)] == ["by", "cc0", "by-sa", "by-nc"]
    assert {i["source"] for i in items} == {"sketchfab"}
    assert any("not in the mirror" in n for n in notes)
    picked = discover_inputs(mirror / objaverse.OBJECT_PATHS, uids=[D, E, C, "nope"], limit=1, notes=[])
    assert [i["uid"] for i in picked] == [min(C, D)]  # uid order, only objects in the mirror
    with open(mirror / objaverse.OBJECT_PATHS, "rb") as fh:  # the readers take open binary files too
        assert objaverse.read_object_paths(fh)[A] == f"glbs/000-000/{A}.glb"


def test_curate_run_on_the_v1_mirror_with_uids_and_limit_then_resume(mirror, tmp_path, capsys):
    uids = tmp_path / "uids.txt"
    uids.write_text(f"# the objects to run\n{A}\n{C}\n{D}\n{E}\n\n")
    out = tmp_path / "out"
    base = ["run", "--input", str(mirror), "--output", str(out), "--in-process", "--uids", str(uids), *SETS]
    assert main([*base, "--limit", "2"]) == 0
    first = _rows(out)
    assert set(first) == set(sorted([A, C, D])[:2])
    assert main(base) == 0  # a larger selection into the same folder: the first two are not run again
    rows = _rows(out)
    assert set(rows) == {A, C, D}
    assert all(rows[u]["finished_at"] == first[u]["finished_at"] for u in first)
    assert rows[A]["status"] == rows[C]["status"] == "accepted"
    assert rows[D]["status"] == "rejected" and rows[D]["reason"] == "load.corrupt"
    assert {u: (r["license"], r["source"]) for u, r in rows.items()} == {
        A: ("by", "sketchfab"), C: ("by-sa", "sketchfab"), D: ("by-nc", "sketchfab")}
    samples = pq.read_table(out / "samples").to_pylist()
    assert {(s["uid"], s["license"], s["source"]) for s in samples} == {(A, "by", "sketchfab"),
                                                                        (C, "by-sa", "sketchfab")}
    check = check_complete(out, discover_inputs(mirror, uids=[A, C, D], notes=[]))
    assert not check["missing"] and not check["duplicated"] and not check["shard_duplicates"]


def _xl_manifest(tmp_path: Path, mirror: Path) -> tuple[Path, dict]:
    """An XL-style manifest: two good rows, one whose sha256 does not match, one remote, one malformed, a repeat."""
    objs = tmp_path / "xl"
    objs.mkdir()
    (objs / "sphere.glb").write_bytes(_glb(meshes.icosphere(2, radius=0.6)))
    (objs / "crate.glb").write_bytes(_glb(meshes.box((0.4, 1.0, 0.7))))
    (objs / "swapped.glb").write_bytes(_glb(meshes.box((0.9, 0.9, 0.2))))
    sha = {n: hashlib.sha256((objs / n).read_bytes()).hexdigest() for n in ("sphere.glb", "crate.glb")}
    rows = [("xl/sphere.glb", sha["sphere.glb"].upper(), "cc-by-4.0", "github"),
            (str(objs / "crate.glb"), sha["crate.glb"], "cc0-1.0", "thingiverse"),
            ("xl/swapped.glb", sha["sphere.glb"], "cc-by-4.0", "smithsonian"),
            ("https://github.com/o/r/blob/0/m.glb", "0" * 64, "mit", "github"),
            ("xl/crate.glb", "not-a-hash", "cc0-1.0", "thingiverse"),
            ("xl/sphere.glb", sha["sphere.glb"], "other", "github")]
    tbl = pa.table({"fileIdentifier": [r[0] for r in rows], "sha256": [r[1] for r in rows],
                    "license": [r[2] for r in rows], "source": [r[3] for r in rows],
                    "fileType": ["glb"] * len(rows), "metadata": ["{}"] * len(rows)})
    path = tmp_path / "xl-annotations.parquet"
    pq.write_table(tbl, path)
    return path, sha


def test_curate_run_on_an_xl_manifest_checks_sha256_and_keeps_license_and_source(mirror, tmp_path, capsys):
    manifest, sha = _xl_manifest(tmp_path, mirror)
    assert objaverse.layout(manifest) == objaverse.XL
    out = tmp_path / "out"
    assert main(["run", "--input", str(manifest), "--output", str(out), "--in-process", *SETS]) == 0
    rows = {Path(r["source_uri"]).name if "#L" not in r["source_uri"] else r["source_uri"].rsplit("#", 1)[1]: r
            for r in read_ledger(out).to_pylist()}
    assert set(rows) == {"sphere.glb", "crate.glb", "swapped.glb", "m.glb", "L5"}  # the repeat (row 6) is one input
    assert rows["sphere.glb"]["status"] == rows["crate.glb"]["status"] == "accepted"
    assert rows["sphere.glb"]["uid"] == rows["sphere.glb"]["sha256"] == sha["sphere.glb"]
    assert (rows["sphere.glb"]["license"], rows["sphere.glb"]["source"]) == ("cc-by-4.0", "github")
    assert rows["swapped.glb"]["reason"] == "load.checksum_mismatch" and rows["swapped.glb"]["status"] == "rejected"
    assert sha["sphere.glb"] in rows["swapped.glb"]["message"]
    assert rows["m.glb"]["reason"] == "load.unsupported_scheme" and rows["m.glb"]["source"] == "github"
    assert rows["L5"]["reason"] == "input.bad_manifest_row"
    samples = {s["source_uri"]: s for s in pq.read_table(out / "samples").to_pylist()}
    assert {(s["license"], s["source"]) for s in samples.values()} == {("cc-by-4.0", "github"),
                                                                       ("cc0-1.0", "thingiverse")}
    picked = discover_inputs(manifest, uids=[sha["crate.glb"]], notes=[])  # XL rows are selected by sha256 too
    assert [Path(i["uri"]).name for i in picked] == ["crate.glb"]


def test_curate_run_refuses_a_bad_limit_or_an_empty_uid_list(mirror, tmp_path, capsys):
    empty = tmp_path / "uids.txt"
    empty.write_text("# nothing\n\n")
    out = str(tmp_path / "out")
    assert main(["run", "--input", str(mirror), "--output", out, "--in-process", "--limit", "0"]) == 2
    assert main(["run", "--input", str(mirror), "--output", out, "--in-process", "--uids", str(empty)]) == 2
    assert "lists no id" in capsys.readouterr().err
