"""curation.canon.training: organic SDF shapes, augmentation, training targets and the procedural validation command."""

import json

import numpy as np
import pytest
import trimesh

from curation.canon.training import organic, procedural


@pytest.mark.parametrize("name", sorted(organic.GENERATORS))
def test_organic_shapes_are_closed_normalized_and_stand_on_the_floor(name):
    v, f = procedural.make_object(name, np.random.default_rng(3))
    assert v.dtype == np.float64 and f.dtype == np.int64
    assert np.abs(v).max() == pytest.approx(1.0) and np.allclose((v.min(0) + v.max(0)) / 2, 0.0, atol=1e-9)
    m = trimesh.Trimesh(v, f, process=True)
    assert m.is_watertight and m.volume > 0                       # one closed, outward surface
    # upright: it can stand, its centre of mass lies over the x/z box of its lowest 5%
    low = v[v[:, 1] < v[:, 1].min() + 0.1]
    com = m.center_mass
    assert low[:, 0].min() - 0.05 <= com[0] <= low[:, 0].max() + 0.05
    assert low[:, 2].min() - 0.05 <= com[2] <= low[:, 2].max() + 0.05


def test_quadruped_head_is_at_the_front():
    """The snout is the +Z extreme: the vertices in the front 5% of the length are above the body's middle."""
    for seed in range(5):
        v, _ = procedural.make_object("sdf_quadruped", np.random.default_rng(seed))
        front = v[v[:, 2] > v[:, 2].max() - 0.1]
        assert front[:, 1].mean() > v[:, 1].min() + 0.3 * np.ptp(v[:, 1])   # a head, not a foot


def test_smooth_min_is_below_both_and_exact_far_apart():
    a, b = np.array([0.0, 1.0, 5.0]), np.array([0.0, 0.0, 0.0])
    s = organic.smin(a, b, 0.5)
    assert (s <= np.minimum(a, b) + 1e-12).all() and s[2] == 0.0 and s[0] < 0.0


def test_augment_keeps_the_pose():
    v, f = procedural.make_object("chair", np.random.default_rng(0))
    rng = np.random.default_rng(1)
    for _ in range(10):
        va, fa = procedural.augment_mesh(v, f, rng)
        assert len(fa) > 0.5 * len(f) and fa.max() < len(va)
        # a stretch of 0.8-1.25 per axis plus noise: the back (high points) stays at -Z
        top = va[va[:, 1] > va[:, 1].max() - 0.2 * np.ptp(va[:, 1])]
        assert top[:, 2].mean() < va[:, 2].mean()


def test_positives_mark_every_correct_option_and_never_padding():
    import torch

    from curation.canon.training import dataset
    from curation.canon.training.train import positives, set_nll

    d = dataset.build(dataset.procedural_meshes(1, 7), 1, 7)
    pose, up = positives(d)
    e = np.arange(len(d["target"]))
    assert pose[e, d["target"]].all() and (up | ~pose).all()          # pose-correct implies up-correct
    pad = ~np.repeat(d["mask"], 24, axis=1)
    assert not up.numpy()[pad].any()
    assert d["cues"].shape == d["up_err"].shape + (3,)
    logits = torch.zeros(pose.shape)
    assert set_nll(logits, torch.ones_like(pose)).item() == pytest.approx(0.0, abs=1e-6)
    assert set_nll(logits, up).item() > 0.0


def test_validate_command_on_two_categories(tmp_path, capsys):
    from curation.canon.training import validate

    out = tmp_path / "val.json"
    assert validate.main(["--per-category", "1", "--n-rot", "1", "--categories", "chair,sdf_vase",
                          "--methods", "learned", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert len(res["rows"]) == 2 * 2 and all(abs(r["det"] - 1.0) < 1e-9 for r in res["rows"])
    assert [r["has_front"] for r in res["rows"]] == [True, True, False, False]
    assert "| learned | all |" in capsys.readouterr().out


def _box_obj(w: float, h: float, d: float) -> bytes:
    """A box OBJ of extents w, h, d along X, Y, Z, its lowest face at y = 0."""
    m = trimesh.creation.box((w, h, d))
    m.apply_translation((0, h / 2, 0))
    lines = [f"v {x} {y} {z}" for x, y, z in m.vertices] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in m.faces]
    return ("\n".join(lines) + "\n").encode()


def test_sh3d_catalog_is_read_rotated_checked_and_deduplicated(tmp_path):
    """A catalog ZIP like Sweet Home 3D's: an entry without rotation, one whose OBJ is Z-up (modelRotation takes
    it to Y-up), one whose declared size contradicts the model (skipped) and a repeated model (skipped)."""
    import csv
    import zipfile

    from curation.canon.training import sh3d

    props = ["id=test", "license=CC0",
             "id#1=t#1", "name#1=Tall box", "category#1=Misc", "model#1=/a/a.obj",
             "width#1=10", "height#1=40", "depth#1=20",
             "id#2=t#2", "name#2=Z-up box", "category#2=Misc", "model#2=/b/b.obj",
             "modelRotation#2=1 0 0 0 0 1 0 -1 0", "width#2=10", "height#2=40", "depth#2=20",
             "id#3=t#3", "name#3=Wrong size", "category#3=Misc", "model#3=/c/c.obj",
             "width#3=40", "height#3=10", "depth#3=20",
             "id#4=t#4", "name#4=Repeat", "category#4=Misc", "model#4=/d/d.obj",
             "width#4=10", "height#4=40", "depth#4=20"]
    cat = tmp_path / "T.sh3f"
    with zipfile.ZipFile(cat, "w") as z:
        z.writestr(sh3d.CATALOG, "\n".join(props) + "\n")
        z.writestr("a/a.obj", _box_obj(10, 40, 20))
        z.writestr("b/b.obj", _box_obj(10, 20, 40))           # Z-up file: its height lies along Z
        z.writestr("c/c.obj", _box_obj(10, 40.5, 20))
        z.writestr("d/d.obj", _box_obj(10, 40, 20))           # same bytes as a.obj
    out = tmp_path / "out"
    counts = sh3d.extract([cat], out, max_faces=1000, tol=0.05)
    assert counts == {"entries": 4, "written": 2, "duplicate": 1, "no_triangles": 0, "too_many_faces": 0,
                      "proportions": 1, "load_error": 0}
    rows = list(csv.DictReader(open(out / "MANIFEST.csv")))
    assert [r["name"] for r in rows] == ["Tall box", "Z-up box"] and rows[0]["license"] == "CC0"
    for r in rows:
        m = trimesh.load(out / r["file"], process=False)
        assert np.allclose(np.ptp(m.vertices, axis=0), (10, 40, 20), atol=1e-6)     # Y is up, as declared
        assert m.is_watertight
    sub = tmp_path / "sub"
    assert sh3d.link_subset(out, sub, {"Nothing"}, ("Z-up box",)) == 1
    assert [p.name for p in sub.iterdir()] == [rows[1]["file"]] and (sub / rows[1]["file"]).is_symlink()


def test_extra_spec_reads_an_optional_rotation_count():
    from curation.canon.training.train import extra_spec

    assert extra_spec("/data/sh3d", 8) == ("/data/sh3d", 8)
    assert extra_spec("/data/sh3d_characters:24", 8) == ("/data/sh3d_characters", 24)


def test_folder_split_is_stable_and_holds_out_about_a_tenth():
    from curation.canon.training.dataset import folder_split

    names = [f"mesh_{i}.ply" for i in range(2000)]
    val = [n for n in names if folder_split(n) == "val"]
    assert 150 < len(val) < 250 and val == [n for n in names if folder_split(n) == "val"]


def test_axis_examples_use_quarter_turns_and_the_file_axes_and_pad_with_older_sets():
    import torch

    from curation.canon.training import dataset
    from curation.canon.training.train import concat, pad_fields, pad_frames

    d = dataset.build(dataset.procedural_meshes(1, 3), 1, 3, keep_points=64, axis=True)
    e = np.arange(len(d["target"]))
    best = d["front_err"][e, d["target"] // 24, d["target"] % 24]
    assert np.allclose(best, 0.0, atol=1e-4)          # a quarter turn is undone exactly through the file axes
    old = pad_frames({k: v[:, : dataset.M_MAX - 1] if v.ndim > 1 and k != "group" else v for k, v in d.items()},
                     dataset.M_MAX - 1)
    both = concat(old, d)
    assert both["mask"].shape == (2 * len(e), dataset.M_MAX) and not both["mask"][: len(e), -1].any()
    assert (both["up_err"][: len(e), -1] == 180.0).all()
    assert pad_fields(torch.ones(2, 3, 4), 5).shape == (2, 5, 4)


def test_augmented_copies_differ_keep_the_pose_and_stay_normalized():
    from curation.canon.training import dataset

    v, f = procedural.make_object("chair", np.random.default_rng(0))
    copies = list(dataset.augmented([("chair", v, f)], 6, seed=3, warp=0.08))
    assert [c[0] for c in copies] == ["chair"] * 6
    for _, va, fa in copies:
        assert np.allclose(np.abs(va).max(), 1.0) and np.allclose((va.max(0) + va.min(0)) / 2, 0.0, atol=1e-9)
        assert len(fa) > 0.5 * len(f) and fa.max() < len(va)
        top = va[va[:, 1] > va[:, 1].max() - 0.2 * np.ptp(va[:, 1])]
        assert top[:, 2].mean() < va[:, 2].mean()              # the backrest stays at -Z, up stays +Y
    assert len({tuple(np.round(np.ptp(c[1], axis=0), 6)) for c in copies}) == 6  # each copy: its own stretch
    again = list(dataset.augmented([("chair", v, f)], 6, seed=3, warp=0.08))
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(copies, again))  # seeded


@pytest.mark.parametrize("preset", ["small", "medium-normals"])
def test_separable_encoding_equals_the_exported_one(preset):
    import torch

    from curation.canon.training.model import PRESETS, CanonNet

    model = CanonNet(PRESETS[preset])
    x = torch.rand(3, 200, 6) * 2 - 1
    x[..., 3:] /= x[..., 3:].norm(dim=-1, keepdim=True)
    x = x if model.cfg.normals else x[..., :3]
    with torch.no_grad():
        assert torch.allclose(model.encode_separable(x), model.encode(x), atol=1e-5)


@pytest.mark.parametrize("preset", ["small", "medium-normals"])
def test_mirror_augmentation_scores_the_mirror_image_under_the_original_labels(preset):
    """The field of the mirrored points (x -> -x) is the field with its lattice mirrored (``lattice_mirror``), and
    ``option_logits(..., mirrored)`` of that field, mapped through MIRROR_PERM, equals the mirrored points' logits
    mapped the same way: training on it is training on the mirror image with the original's labels."""
    import torch

    from curation.canon.canonicalize import MIRROR_PERM
    from curation.canon.training import train
    from curation.canon.training.model import PRESETS, CanonNet, lattice_mirror

    torch.manual_seed(0)
    model = CanonNet(PRESETS[preset]).eval()
    x = torch.rand(4, 300, 6) * 2 - 1
    x[..., 3:] /= x[..., 3:].norm(dim=-1, keepdim=True)
    x = x if model.cfg.normals else x[..., :3]
    xm = x * torch.tensor([-1.0, 1.0, 1.0, -1.0, 1.0, 1.0])[: x.shape[-1]]
    mirror = torch.from_numpy(lattice_mirror(model.cfg.lattice, model.cfg.normals))
    with torch.no_grad():
        field, field_m = model.encode_separable(x), model.encode_separable(xm)
        assert torch.allclose(field_m, field[:, mirror], atol=1e-5)
        assert not torch.allclose(field_m, field, atol=1e-3)
        flags = torch.tensor([True, False])
        fields = field_m.reshape(2, 2, -1)                     # 2 examples of 2 frames, both of the mirror images
        got = train.option_logits(model, fields, torch.ones(2, 2, dtype=torch.bool), mirrored=flags).reshape(2, 2, 24)
        direct = model(xm).reshape(2, 2, 24)
    assert torch.allclose(got[0], direct[0][:, torch.from_numpy(MIRROR_PERM)], atol=1e-5)
    assert torch.allclose(got[1], direct[1], atol=1e-5)


def test_cgal_figures_are_turned_to_y_up_z_front_and_validated_with_their_fronts(tmp_path, monkeypatch, capsys):
    """A data tar like libcgal-demo's: a lying box (its up along +Z, its front along -Y in the file) comes out
    +Y up and +Z front; a front-less one is listed in poses.json, and ``validate --split all`` scores it for
    up only."""
    import io
    import tarfile

    from curation.canon.training import cgal, validate

    X, Y, Z = np.eye(3)
    for up, front in list(cgal.POSES.values()) + [(Z, -Y)]:
        r = cgal.canonical_rotation(up, front)
        assert np.allclose(r @ r.T, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
        assert np.allclose(r @ up, Y) and (front is None or np.allclose(r @ front, Z))
    monkeypatch.setattr(cgal, "POSES", {"lying": (Z, -Y), "round": (Y, None)})
    tar = tmp_path / "data.tar.gz"
    with tarfile.open(tar, "w:gz") as tf:
        for name, ext in (("lying", (10.0, 30.0, 40.0)), ("round", (10.0, 40.0, 20.0))):
            m = trimesh.creation.box(ext)
            buf = io.BytesIO()
            m.export(buf, file_type="off")
            info = tarfile.TarInfo(f"data/meshes/{name}.off")
            info.size = len(buf.getvalue())
            tf.addfile(info, io.BytesIO(buf.getvalue()))
    out = tmp_path / "figs"
    assert cgal.extract(tar, out) == 2
    lying = trimesh.load(out / "lying.ply", process=False)
    assert np.allclose(np.ptp(lying.vertices, axis=0), (10, 40, 30), atol=1e-6)     # file Z -> Y, file -Y -> Z
    assert json.loads((out / "poses.json").read_text())["no_front"] == ["round"]
    # --open-bottom: the faces lying in the lowest 3% go (the box's two bottom triangles), the rest stays
    assert cgal.extract(tar, tmp_path / "open", 0.03) == 2
    opened = trimesh.load(tmp_path / "open" / "lying.ply", process=False)
    assert len(opened.faces) == 10 and np.allclose(opened.vertices, lying.vertices)
    assert (opened.vertices[opened.faces][:, :, 1] > lying.vertices[:, 1].min() + 1e-9).any(axis=1).all()
    res = tmp_path / "val.json"
    assert validate.main(["--folder", str(out), "--split", "all", "--n-rot", "1", "--methods", "geometric",
                          "--json", str(res)]) == 0
    rows = json.loads(res.read_text())["rows"]
    assert {(r["asset"], r["has_front"]) for r in rows} == {("lying", True), ("round", False)} and len(rows) == 4


def test_fit_ensemble_pools_folders_with_equal_weight_and_writes_the_fit(tmp_path, capsys):
    """Two folders (here the same two canonical boxes, one with no front): the objective is their mean, printed
    per folder, and ``--write`` stores the weights and the per-folder figures in the model's JSON."""
    import shutil

    from curation.canon.canonicalize import DEFAULT_MODEL
    from curation.canon.training import fit_ensemble

    figs = tmp_path / "figs"
    figs.mkdir()
    for name, ext in (("tall", (10.0, 40.0, 20.0)), ("flat", (40.0, 10.0, 30.0))):
        trimesh.creation.box(ext).export(figs / f"{name}.ply")
    (figs / "poses.json").write_text(json.dumps({"no_front": ["flat"]}))
    shutil.copy(DEFAULT_MODEL, tmp_path / "m.onnx")
    shutil.copy(DEFAULT_MODEL.with_suffix(".json"), tmp_path / "m.json")
    assert fit_ensemble.main(["--folder", f"{figs}:all", "--folder", f"{figs}:all", "--n-rot", "1",
                              "--model-path", str(tmp_path / "m.onnx"), "--write"]) == 0
    out = capsys.readouterr().out
    assert "per folder up / pose" in out and "; 8 cases" in out
    meta = json.loads((tmp_path / "m.json").read_text())
    fit = meta["ensemble_fit"]
    assert len(meta["ensemble_weights"]) == 2 and fit["cases"] == 8
    (a_up, a_pose), = set(map(tuple, fit["per_folder"].values()))          # the same folder twice: one figure
    assert fit["up"] == pytest.approx(a_up, abs=1e-4) and fit["pose"] == pytest.approx(a_pose, abs=1e-4)


def _pmd(v: np.ndarray, f: np.ndarray, version: int = 4, n_uv: int = 1) -> bytes:
    """A PMD file as 0 A.D. writes it (positions, normals, UVs, bone weights; faces; no bones, no props)."""
    import struct

    body = struct.pack("<I", len(v)) + (struct.pack("<I", n_uv) if version >= 4 else b"")
    for p in v:
        body += struct.pack("<6f", *p, 0.0, 1.0, 0.0) + struct.pack(f"<{2 * n_uv}f", *([0.5] * 2 * n_uv))
        body += bytes([0, 255, 255, 255]) + struct.pack("<4f", 1.0, 0.0, 0.0, 0.0)
    body += struct.pack("<I", len(f)) + np.asarray(f, "<u2").tobytes() + struct.pack("<II", 0, 0)
    return b"PSMD" + struct.pack("<II", version, len(body)) + body


@pytest.mark.parametrize("version,n_uv", [(3, 1), (4, 1), (4, 2)])
def test_pmd_reader_round_trips_and_refuses_what_is_not_a_model(version, n_uv):
    from curation.canon.training.zero_ad import PmdError, read_pmd

    m = trimesh.creation.icosphere(1)
    data = _pmd(m.vertices, m.faces, version, n_uv)
    v, f = read_pmd(data)
    assert np.allclose(v, m.vertices, atol=1e-6) and np.array_equal(f, m.faces)
    bad_index = _pmd(m.vertices[:10], m.faces, version, n_uv)
    for bad in (b"XXXX" + data[4:], data[:40], bad_index, data[:4] + b"\x07" + data[5:]):
        with pytest.raises(PmdError):
            read_pmd(bad)


def test_zero_ad_actors_are_turned_to_face_z_and_chosen(tmp_path):
    """A zip like 0ad-data's: an animal facing -Z (its head, the tall end, at -Z) comes out facing +Z; a human
    clothing variant not in HUMANS, a marker and a repeated mesh are not written."""
    import zipfile

    from curation.canon.training import zero_ad

    body = trimesh.creation.box((0.5, 0.5, 2.0))
    head = trimesh.creation.box((0.3, 0.6, 0.4))
    head.apply_translation((0.0, 0.5, -1.0))
    animal = trimesh.util.concatenate([body, head])
    pre, suf = zero_ad.PREFIX, zero_ad.SUFFIX
    zpath = tmp_path / "public.zip"
    with zipfile.ZipFile(zpath, "w") as z:
        z.writestr(f"{pre}goat{suf}", _pmd(animal.vertices, animal.faces))
        z.writestr(f"{pre}goat_copy{suf}", _pmd(animal.vertices, animal.faces))
        z.writestr(f"{pre}new/m_naked{suf}", _pmd(body.vertices + 1, body.faces))
        z.writestr(f"{pre}new/m_armor_tunic_short_sleeves{suf}", _pmd(body.vertices + 2, body.faces))
        z.writestr(f"{pre}target_marker{suf}", _pmd(body.vertices + 3, body.faces))
        z.writestr("art/meshes/props/cart.pmd", _pmd(body.vertices, body.faces))
    counts = zero_ad.extract(zpath, tmp_path / "out")
    assert counts == {"entries": 5, "written": 2, "skipped": 2, "duplicate": 1, "bad": 0}
    assert sorted(p.name for p in (tmp_path / "out").glob("*.ply")) == ["goat.ply", "new__m_naked.ply"]
    v = np.asarray(trimesh.load(tmp_path / "out" / "goat.ply", process=False).vertices)
    top = v[v[:, 1] > v[:, 1].max() - 0.05]
    assert top[:, 2].mean() > 0.9 and np.isclose(v[:, 1].max(), 0.8)      # head at +Z, up kept
    assert "CC-BY-SA-3.0" in (tmp_path / "out" / "MANIFEST.csv").read_text()


def test_zero_ad_static_meshes_keep_up_and_have_no_front(tmp_path):
    """--static: trees and buildings (gaia, structural) are written upright, listed in poses.json as having no
    front; foundations, flat ground dressings, tiny meshes, repeats and the other folders are not written."""
    import json
    import zipfile

    from curation.canon.training import zero_ad

    trunk = trimesh.creation.cylinder(0.1, 2.0)
    trunk.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)))   # along +Y
    crown = trimesh.creation.icosphere(2, 0.6)
    crown.apply_translation((0.0, 1.2, 0.0))
    tree = trimesh.util.concatenate([trunk, crown])
    house = trimesh.creation.box((2.0, 1.5, 3.0))
    flat = trimesh.creation.box((2.0, 0.02, 2.0))
    tiny = trimesh.creation.box((1.0, 1.0, 1.0))                         # 12 faces
    suf = zero_ad.SUFFIX
    zpath = tmp_path / "public.zip"
    with zipfile.ZipFile(zpath, "w") as z:
        z.writestr(f"art/meshes/gaia/tree_a{suf}", _pmd(tree.vertices, tree.faces))
        z.writestr(f"art/meshes/gaia/tree_a_copy{suf}", _pmd(tree.vertices, tree.faces))
        z.writestr(f"art/meshes/gaia/rock{suf}", _pmd(tiny.vertices, tiny.faces))
        z.writestr(f"art/meshes/structural/house{suf}", _pmd(*_subdivided(house, 2)))
        z.writestr(f"art/meshes/structural/found_4x4{suf}", _pmd(*_subdivided(house, 2)))
        z.writestr(f"art/meshes/structural/grass_patch{suf}", _pmd(*_subdivided(flat)))
        z.writestr(f"art/meshes/props/shield{suf}", _pmd(tree.vertices + 9, tree.faces))
        z.writestr(f"art/meshes/skeletal/goat{suf}", _pmd(tree.vertices + 7, tree.faces))
    counts = zero_ad.extract_static(zpath, tmp_path / "out")
    assert counts == {"entries": 6, "written": 2, "skipped": 1, "small": 1, "flat": 1, "duplicate": 1, "bad": 0}
    assert sorted(p.name for p in (tmp_path / "out").glob("*.ply")) == ["gaia__tree_a.ply", "structural__house.ply"]
    v = np.asarray(trimesh.load(tmp_path / "out" / "gaia__tree_a.ply", process=False).vertices)
    assert np.isclose(v[:, 1].max(), 1.8) and np.isclose(v[:, 1].min(), -1.0)          # crown still on top
    poses = json.loads((tmp_path / "out" / "poses.json").read_text())
    assert poses["no_front"] == ["gaia__tree_a", "structural__house"]
    from curation.canon.training import dataset

    assert dataset.folder_no_front(str(tmp_path / "out")) == {"gaia__tree_a", "structural__house"}


def _subdivided(m, times: int = 3):
    for _ in range(times):
        m = m.subdivide()
    return m.vertices, m.faces


def test_no_front_examples_train_on_their_up_alone():
    """mark_no_front: a no-front mesh's every option counts as the right front, so its pose accuracy is its up
    accuracy; the training loss of such an example is -log of the total probability of the options with its up,
    which does not change when the probability moves between those options."""
    import torch

    from curation.canon.training import train

    rng = np.random.default_rng(0)
    d = {"group": np.array(["tree", "chair", "tree"]), "target": np.array([5, 7, 30]),
         "front_err": rng.uniform(0, 180, (3, 2, 24)), "up_err": np.full((3, 2, 6), 90.0),
         "mask": np.ones((3, 2), bool)}
    d["up_err"][:, 0, 1] = 0.0                       # options 4-7 of frame 0 have the right up
    out = train.mark_no_front(d, {"tree"})
    assert out["no_front"].tolist() == [True, False, True]
    assert (out["front_err"][[0, 2]] == 0).all() and np.array_equal(out["front_err"][1], d["front_err"][1])
    assert not train.mark_no_front(d, set())["no_front"].any()
    _, up = train.positives(out)
    assert up[0].nonzero().ravel().tolist() == [4, 5, 6, 7]
    a, b = torch.zeros(1, 48), torch.zeros(1, 48)
    a[0, 4], b[0, 7] = 3.0, 3.0                      # the same up, different fronts
    assert torch.isclose(train.set_nll(a, up[:1]), train.set_nll(b, up[:1]))


def test_fine_tuning_starts_from_the_exported_model(tmp_path):
    """--init: model_from_onnx carries the shipped model's logits exactly, and a fine-tune of 0 steps writes a
    model with the same logits and the same cue weights, its JSON naming what it started from."""
    import onnxruntime as ort
    import torch

    from curation.canon.canonicalize import DEFAULT_MODEL
    from curation.canon.training import train

    meta = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())
    x = np.random.default_rng(0).uniform(-1, 1, (4, 256, 6)).astype(np.float32)
    x[..., 3:] /= np.linalg.norm(x[..., 3:], axis=-1, keepdims=True)
    want = ort.InferenceSession(str(DEFAULT_MODEL), providers=["CPUExecutionProvider"]).run(None, {"points": x})[0]
    with torch.no_grad():
        got = train.model_from_onnx(DEFAULT_MODEL, meta["preset"])(torch.from_numpy(x)).numpy()
    assert np.allclose(got, want, atol=1e-4)
    data = tmp_path / "data"
    data.mkdir()
    rng = np.random.default_rng(0)
    for name in ("chair", "table", "bottle"):
        v, f = procedural.make_object(name, rng)
        trimesh.Trimesh(v, f, process=False).export(data / f"{name}.ply")
    out = tmp_path / "H.onnx"
    train.main(["--data", str(data), "--per-category", "1", "--rotations", "1", "--val-per-category", "1",
                "--preset", meta["preset"], "--steps", "0", "--threads", "1", "--init", str(DEFAULT_MODEL),
                "--out", str(out)])
    new = json.loads(out.with_suffix(".json").read_text())
    assert new["init_sha256"] == meta["sha256"] and new["cue_weights"] == meta["cue_weights"]
    again = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"]).run(None, {"points": x})[0]
    assert np.allclose(again, want, atol=1e-4)
    # a few fine-tuning steps with the mirror images run, move the model and say so in its JSON
    train.main(["--data", str(data), "--per-category", "1", "--rotations", "1", "--val-per-category", "1",
                "--preset", meta["preset"], "--steps", "3", "--batch", "4", "--threads", "1", "--init",
                str(DEFAULT_MODEL), "--mirror-augment", "--out", str(tmp_path / "M.onnx")])
    assert json.loads((tmp_path / "M.json").read_text())["mirror_augment"] is True
    moved = ort.InferenceSession(str(tmp_path / "M.onnx"), providers=["CPUExecutionProvider"]).run(None, {"points": x})[0]
    assert not np.allclose(moved, want, atol=1e-4)
