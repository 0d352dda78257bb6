"""The curate command: config, run (in-process), inspect with a picture, report, export to the Hunyuan3D-2.1 layout."""

import json

import numpy as np
import pytest
import trimesh
from PIL import Image

from curation.cli import main
from tests import meshes

SMALL = ["sample.n_surface_uniform=3000", "sample.n_surface_curvature=3000", "sample.n_near_uniform=4000",
         "sample.n_near_curvature=1200", "sample.n_space=4000", "repair.resolution=128",
         "engine.stages=load,normalize,repair,sample"]


def _sets(extra=()):
    out = []
    for s in [*SMALL, *extra]:
        out += ["--set", s]
    return out


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    src = d / "in"
    src.mkdir()
    trimesh.Trimesh(*meshes.icosphere(3, radius=0.7), process=False).export(src / "sphere.obj")
    trimesh.Trimesh(*meshes.box((1.0, 0.6, 0.4)), process=False).export(src / "box.stl")
    (src / "junk.off").write_text("OFF\n3 1 0\n0 0 0\n")
    (src / "manifest.csv").write_text("uri,uid,license\nsphere.obj,sphere-1,CC0-1.0\nbox.stl,,CC-BY-4.0\n"
                                      "junk.off,junk-1,\n")
    out = d / "out"
    assert main(["run", "--input", str(src / "manifest.csv"), "--output", str(out), "--in-process", *_sets()]) == 0
    return out


def test_config_prints_the_resolved_config_and_refuses_unknown_keys(capsys):
    assert main(["config", "--set", "repair.resolution=512"]) == 0
    text = capsys.readouterr().out
    assert "resolution: 512" in text and text.startswith("# fingerprint: ")
    assert main(["config", "--set", "repair.nope=1"]) == 2
    assert "unknown config key" in capsys.readouterr().err


def test_run_from_a_manifest_keeps_uid_and_license(run_dir, capsys):
    from curation.engine.sink import read_ledger

    rows = {r["source_uri"].rsplit("/", 1)[-1]: r for r in read_ledger(run_dir).to_pylist()}
    assert rows["sphere.obj"]["uid"] == "sphere-1" and rows["sphere.obj"]["license"] == "CC0-1.0"
    assert rows["box.stl"]["uid"] == rows["box.stl"]["sha256"]  # no manifest uid: the content hash
    assert rows["junk.off"]["status"] == "rejected" and rows["junk.off"]["uid"] == "junk-1"
    assert (run_dir / "config.yaml").is_file() and (run_dir / "meshes" / "sphere-1.glb").is_file()


def test_inspect_describes_the_folder_and_draws_one_object(run_dir, tmp_path, capsys):
    png = tmp_path / "obj.png"
    assert main(["inspect", str(run_dir), "--png", str(png), "--uid", "sphere-1"]) == 0
    text = capsys.readouterr().out
    assert "schema version: 1." in text and "rows: 2" in text and "sphere-1" in text
    assert "rejected:load." in text
    img = np.asarray(Image.open(png).convert("RGB"))
    assert img.shape == (384 + 24, 3 * 384, 3)  # three square panels under a title strip
    sdf_panel = img[24:, 2 * (img.shape[1] // 3):]
    reds = ((sdf_panel[..., 0] > 150) & (sdf_panel[..., 2] < 100)).sum()
    blues = ((sdf_panel[..., 2] > 150) & (sdf_panel[..., 0] < 100)).sum()
    assert reds > 50 and blues > 50, "the SDF slice shows both inside and outside samples"


def test_report_json_counts_every_object(run_dir, capsys):
    assert main(["report", str(run_dir), "--json"]) == 0
    f = json.loads(capsys.readouterr().out)
    assert f["rows"] == 3 and f["by_status"] == {"accepted": 2, "rejected": 1}
    assert {"load", "normalize", "repair", "sample"} <= set(f["seconds"])


def test_export_writes_the_hunyuan21_layout_with_positive_inside(run_dir, tmp_path):
    to = tmp_path / "hy"
    assert main(["export", str(run_dir), "--to", str(to), "--format", "hunyuan21", "--clip", "0.01"]) == 0
    uids = json.loads((to / "train.json").read_text())
    assert len(uids) == 2 and "sphere-1" in uids
    data = np.load(to / "sphere-1" / "samples.npz")
    assert data["surface"].shape == (3000, 6) and data["sharp_surface"].shape == (3000, 6)
    vol = data["volume_rand_points"]
    assert vol.shape == (4000, 4) and np.abs(vol[:, 3]).max() <= 0.01 + 1e-6
    r = np.linalg.norm(vol[:, :3], axis=1)
    deep_inside = r < 0.5 * 0.99  # the sphere (radius 0.7 source units) is normalized to radius ~0.99
    assert (vol[deep_inside, 3] > 0).all(), "exported SDF is positive inside"
    assert (vol[r > 1.05, 3] < 0).all()
    assert (to / "sphere-1" / "watertight_mesh.ply").is_file()
