"""Sample corpus: it writes, every file loads with its face count or is rejected as expected,
shapes stand in the canonical pose, and the bytes are a function of the seed."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from curation.errors import Reject
from curation.io.load import LoadConfig, load_mesh
from curation.tools.synth import write_sample_corpus
from tests.meshes import signed_volume


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    return out, write_sample_corpus(str(out), seed=0)


def _loaded(entries, name):
    entry = next(e for e in entries if Path(e["uri"]).name == name)
    return load_mesh(entry["uri"], LoadConfig())


def test_manifest_and_coverage(corpus):
    out, entries = corpus
    assert 12 <= len(entries) <= 16
    rows = [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]
    assert [r["uri"] for r in rows] == [e["uri"] for e in entries]
    assert all(set(r) == {"uri", "uid", "license"} and r["license"] == "CC0-1.0" for r in rows)
    assert sum(r["uid"] is None for r in rows) >= 1 and len({r["uid"] for r in rows if r["uid"]}) > 10
    assert {e["format"] for e in entries} == {"glb", "obj", "ply", "stl", "off"}
    cases = {e["case"] for e in entries}
    for needed in ("closed", "holes", "open_sheet", "multi_part", "multi_part_scene", "inverted_normals",
                   "point_cloud", "corrupt"):
        assert needed in cases
    assert all(Path(e["uri"]).is_file() and e["faces"] <= 20_000 for e in entries)


def test_every_file_loads_or_is_rejected_as_expected(corpus):
    _, entries = corpus
    for e in entries:
        if e["expect"] != "loads":
            with pytest.raises(Reject) as err:
                load_mesh(e["uri"], LoadConfig())
            assert err.value.code == e["expect"], e["uri"]
            continue
        asset, m = load_mesh(e["uri"], LoadConfig())
        assert m["n_faces"] == e["faces"] and m["n_degenerate_faces"] == 0, e["uri"]
        assert asset.vertices[:, 1].min() == pytest.approx(0.0, abs=1e-6), e["uri"]   # on the ground
        assert np.ptp(asset.vertices, axis=0).max() < 2.5, e["uri"]                    # metres, object-sized


def test_shapes_in_canonical_pose(corpus):
    _, entries = corpus
    chair, m = _loaded(entries, "chair.glb")
    assert m["n_nodes"] >= 6 and chair.vertices[:, 2].min() < -chair.vertices[:, 2].max()  # back at -Z
    table, m = _loaded(entries, "table.glb")
    top = table.vertices[:, 1] > 0.7
    assert m["n_nodes"] == 5 and np.ptp(table.vertices[top, 0]) > np.ptp(table.vertices[top, 2])
    car, _ = _loaded(entries, "car.obj")
    extent = np.ptp(car.vertices, axis=0)
    assert extent[2] > extent[0] and extent[2] > extent[1]                          # long along Z
    crate, _ = _loaded(entries, "crate.glb")
    assert crate.info["has_texture"] and crate.face_uv.min() >= 0 and crate.face_uv.max() <= 1


def test_closed_open_and_inverted(corpus):
    _, entries = corpus
    for name in ("sphere.ply", "torus.off", "capsule.obj", "mug.obj", "inverted_vase.ply"):
        asset, _ = _loaded(entries, name)
        assert trimesh.Trimesh(asset.vertices, asset.faces, process=False).is_watertight, name
    vase, _ = _loaded(entries, "inverted_vase.ply")
    assert signed_volume(vase.vertices, vase.faces) < 0
    for name in ("banner.obj", "perforated_box.stl", "lamp.off"):
        asset, _ = _loaded(entries, name)
        assert not trimesh.Trimesh(asset.vertices, asset.faces, process=False).is_watertight, name


def _digests(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())
            if p.name != "manifest.jsonl"}


def test_deterministic_for_a_seed(corpus, tmp_path):
    out, _ = corpus
    write_sample_corpus(str(tmp_path / "again"), seed=0)
    write_sample_corpus(str(tmp_path / "other"), seed=1)
    same, other = _digests(tmp_path / "again"), _digests(tmp_path / "other")
    assert same == _digests(out)
    assert sum(same[k] != other[k] for k in same) >= len(same) - 2
