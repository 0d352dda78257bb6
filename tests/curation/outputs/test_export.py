"""``curate export``: the UltraShape-1.0 layout read back by a loader written from its description.

The public UltraShape-1.0 trainer code is not installed here, so ``_ultrashape_vae_item`` and
``_ultrashape_dit_image`` below are written from the issue's description of
``ultrashape/data/objaverse_vae.py`` / ``objaverse_dit.py`` with their default configs: open
``{sample_root}/{uid}.npz`` for each uid of ``{data_list}/train.json``; map points with
``(p - 0.5) * 2`` and SDF with ``* 2``; draw ``sup_*_size`` rows of each SDF set without
replacement and clip to +-``tsdf_threshold``; assert 600,000 surface rows and split them at
300,000; for the DiT, read ``F/basename(F)/rgba/{i:03d}.png`` (i in 0..15) with
``F = render.json[uid]``, require 4 channels, composite on white and crop to the alpha mask.
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial import cKDTree

from curation.cli import main
from schemas import io as sio
from tests import meshes

# The smallest run the UltraShape loaders accept unmodified (600,000 surface rows, 100,000 per SDF set).
FULL = ["sample.n_surface_uniform=300000", "sample.n_surface_curvature=300000", "sample.n_near_uniform=100000",
        "sample.n_near_curvature=100002", "sample.n_space=100000", "repair.resolution=128",
        "render.resolution=64", "render.n_views=16", "engine.stages=load,normalize,repair,render,sample"]
SMALL = ["sample.n_surface_uniform=2000", "sample.n_surface_curvature=1000", "sample.n_near_uniform=2000",
         "sample.n_near_curvature=1200", "sample.n_space=2000", "repair.resolution=64",
         "engine.stages=load,normalize,repair,sample"]
EVIL = "../../evil"
SPHERE_RADIUS = 0.99  # icosphere of radius 0.7 normalized to a longest side of 2 * (1 - margin 0.01)


def _run(d: Path, sets: list[str], objects: dict) -> Path:
    src = d / "in"
    src.mkdir(parents=True)
    lines = ["uri,uid,license"]
    for name, (uid, mesh) in objects.items():
        trimesh.Trimesh(*mesh, process=False).export(src / name)
        lines.append(f"{name},{uid},CC0-1.0")
    (src / "manifest.csv").write_text("\n".join(lines) + "\n")
    out = d / "out"
    args = ["run", "--input", str(src / "manifest.csv"), "--output", str(out), "--in-process"]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 0
    return out


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("full"), FULL, {"sphere.obj": ("sphere-1", meshes.icosphere(3, radius=0.7)),
                                                        "box.stl": (EVIL, meshes.box((1.0, 0.6, 0.4)))})


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("small"), SMALL, {"sphere.obj": ("sphere-s", meshes.icosphere(2))})


@pytest.fixture(scope="module")
def exported(full_run, tmp_path_factory):
    to = tmp_path_factory.mktemp("us") / "deep" / "data" / "dataset"
    assert main(["export", str(full_run), "--to", str(to), "--format", "ultrashape", "--val-fraction", "0.5"]) == 0
    return to


def _shard_rows(run: Path) -> dict:
    rows = {}
    for f in sorted((run / "samples").glob("*.parquet")):
        tbl = sio.read_table(f)
        for i in range(tbl.num_rows):
            row = sio.table_row(tbl, i)
            rows[row["uid"]] = row
    return rows


def _ultrashape_vae_item(data_list: Path, sample_root: Path, uid: str, rng, sup=100_000, tsdf=0.05) -> dict:
    """One item as the UltraShape VAE loader builds it (see the module docstring); full sets kept too."""
    data = np.load(f"{sample_root}/{uid}.npz")
    item = {}
    for name in ("uniform_near", "curvature_near", "space"):
        pts = (np.asarray(data[f"{name}_points"]) - 0.5) * 2
        sdf = np.asarray(data[f"{name}_sdf"]) * 2
        item[f"{name}_all"] = (pts, sdf)
        idx = rng.choice(pts.shape[0], sup, replace=False)
        item[name] = (pts[idx], np.clip(sdf[idx].astype(np.float32), -tsdf, tsdf) / tsdf)
    surface = (np.asarray(data["clean_surface_points"]) - 0.5) * 2
    normal = np.asarray(data["clean_surface_normals"])
    surface_n = np.concatenate([surface, normal], axis=1)
    assert surface_n.shape[0] == 600_000, "assume that surface points = 300k uniform + 300k curvature"
    item["coarse_surface"], item["sharp_surface"] = surface_n[:300_000], surface_n[300_000:]
    return item


def _ultrashape_dit_image(render_json: Path, uid: str, idx: int) -> tuple[np.ndarray, np.ndarray]:
    """One condition view as the UltraShape DiT loader reads it: composited on white, cropped to alpha."""
    folder = json.loads(render_json.read_text())[uid]
    img = np.asarray(Image.open(f"{folder}/{os.path.basename(folder)}/rgba/{idx:03d}.png"))
    assert img.ndim == 3 and img.shape[2] == 4, "the DiT loader asserts 4 channels"
    alpha = img[..., 3:4].astype(np.float32) / 255
    rgb = (img[..., :3] * alpha + 255 * (1 - alpha)).astype(np.uint8)
    mask = alpha[..., 0] > 0.3
    ys, xs = np.nonzero(mask)
    return rgb[ys.min():ys.max() + 1, xs.min():xs.max() + 1], img


def test_the_ultrashape_loaders_read_every_listed_object(exported):
    train = json.loads((exported / "train.json").read_text())
    val = json.loads((exported / "val.json").read_text())
    manifest = json.loads((exported / "export.json").read_text())
    assert sorted(train + val) == sorted(manifest["uids"]) and len(train) == len(val) == 1
    assert set(manifest["uids"].values()) == {"sphere-1", EVIL} and manifest["resampled"] == {}
    rng = np.random.default_rng(0)
    for stem in train + val:
        item = _ultrashape_vae_item(exported, exported / "sample", stem, rng)
        for name in ("uniform_near", "curvature_near", "space"):
            pts, sdf = item[name]
            assert pts.shape == (100_000, 3) and np.abs(sdf).max() <= 1.0
        assert np.allclose(np.linalg.norm(item["coarse_surface"][:, 3:], axis=1), 1.0, atol=2e-3)
        for i in range(16):
            crop, rgba = _ultrashape_dit_image(exported / "render.json", stem, i)
            assert crop.size and (rgba[0, 0, 3] == 0), "transparent background, something drawn"


def test_points_and_sdf_round_trip_to_the_shard_values(full_run, exported):
    manifest = json.loads((exported / "export.json").read_text())
    shard = _shard_rows(full_run)
    for stem, uid in manifest["uids"].items():
        arr = sio.row_arrays(shard[uid])
        item = _ultrashape_vae_item(exported, exported / "sample", stem, np.random.default_rng(1))
        surf = np.concatenate([item["coarse_surface"], item["sharp_surface"]])
        n_u = int(shard[uid]["n_surface_uniform"])
        assert n_u == 300_000  # the shard's uniform rows are exactly the loader's coarse half
        np.testing.assert_allclose(surf[:, :3], arr["surface_points"], rtol=0, atol=3e-7)
        np.testing.assert_array_equal(surf[:, 3:], arr["surface_normals"])
        for name, col in (("uniform_near", "sdf_near_uniform"), ("curvature_near", "sdf_near_curvature"),
                          ("space", "sdf_space")):
            pts, sdf = item[f"{name}_all"]
            np.testing.assert_allclose(pts, arr[f"{col}_points"], rtol=0, atol=3e-7)
            np.testing.assert_array_equal(sdf, -arr[f"{col}_values"])  # positive inside, normalized units


def test_the_sphere_sdf_is_positive_inside_in_normalized_units(exported):
    stem = "sphere-1"
    item = _ultrashape_vae_item(exported, exported / "sample", stem, np.random.default_rng(2))
    pts, sdf = item["space_all"]
    analytic = SPHERE_RADIUS - np.linalg.norm(pts, axis=1)  # positive inside
    band = np.abs(analytic) < 0.04  # the shards' SDF is exact within sample.sdf_band (0.05), bounded beyond
    assert band.sum() > 1000 and np.abs(sdf[band] - analytic[band]).max() < 0.01
    assert (sdf[analytic > 0.05] > 0).all() and (sdf[analytic < -0.05] < 0).all()
    surf = item["coarse_surface"][:, :3]
    assert np.abs(np.linalg.norm(surf, axis=1) - SPHERE_RADIUS).max() < 0.02


def test_a_hostile_uid_writes_nothing_outside_the_export_folder(exported):
    root = exported.parents[2]  # the temporary folder the export lies in, three levels up
    outside = [p for p in root.rglob("*") if exported not in p.parents and p != exported and p.is_file()]
    assert outside == []
    files = [p.name for p in (exported / "sample").iterdir()]
    assert "sphere-1.npz" in files and all(".." not in n and n.endswith(".npz") for n in files)
    stems = json.loads((exported / "export.json").read_text())["uids"]
    evil_stem = next(s for s, u in stems.items() if u == EVIL)
    assert evil_stem.startswith("id-") and (exported / "renders" / evil_stem / evil_stem / "rgba" / "015.png").is_file()


def test_a_short_run_is_refused_naming_the_keys_and_nothing_is_written(small_run, tmp_path, capsys):
    to = tmp_path / "us"
    assert main(["export", str(small_run), "--to", str(to), "--no-renders"]) == 2
    err = capsys.readouterr().err
    for key in ("sample.n_surface_uniform", "sample.n_surface_curvature", "sample.n_near_uniform",
                "sample.n_near_curvature", "sample.n_space", "--resample-with-replacement"):
        assert key in err
    assert not to.exists()
    assert main(["export", str(small_run), "--to", str(to)]) == 2  # no renders in the run: the DiT needs 16
    assert "render.n_views=16" in capsys.readouterr().err


def test_resampling_is_explicit_recorded_and_draws_only_shard_samples(small_run, tmp_path):
    to = tmp_path / "us"
    assert main(["export", str(small_run), "--to", str(to), "--no-renders", "--resample-with-replacement"]) == 0
    manifest = json.loads((to / "export.json").read_text())
    assert manifest["options"]["resample_with_replacement"] is True and "--resample-with-replacement" in \
        manifest["command"]
    assert manifest["resampled"]["sphere-s"] == {"surface_uniform": [2000, 300000],
                                                  "surface_curvature": [1000, 300000], "uniform_near": [2000, 100000],
                                                  "curvature_near": [1200, 100000], "space": [2000, 100000]}
    assert not (to / "render.json").exists()
    arr = sio.row_arrays(_shard_rows(small_run)["sphere-s"])
    item = _ultrashape_vae_item(to, to / "sample", "sphere-s", np.random.default_rng(3))
    halves = {"coarse_surface": arr["surface_points"][:2000], "sharp_surface": arr["surface_points"][2000:]}
    for half, src in halves.items():
        d, _ = cKDTree(src).query(item[half][:, :3])
        assert d.max() < 1e-6, f"every {half} row is one of the shard's rows of that half"
    for name, col in (("uniform_near", "sdf_near_uniform"), ("space", "sdf_space")):
        pts, sdf = item[f"{name}_all"]
        d, j = cKDTree(arr[f"{col}_points"]).query(pts)
        assert d.max() < 1e-6 and np.array_equal(sdf, -arr[f"{col}_values"][j])


def test_hunyuan21_layout_names_files_by_stem(full_run, tmp_path):
    to = tmp_path / "hy"
    assert main(["export", str(full_run), "--to", str(to), "--format", "hunyuan21", "--clip", "0.01"]) == 0
    stems = json.loads((to / "export.json").read_text())["uids"]
    assert sorted(json.loads((to / "train.json").read_text())) == sorted(stems)
    for stem in stems:
        data = np.load(to / stem / "samples.npz")
        assert data["surface"].shape == (300_000, 6) and np.abs(data["volume_rand_points"][:, 3]).max() <= 0.01
    assert not any(p.name == "evil" for p in tmp_path.rglob("*"))
