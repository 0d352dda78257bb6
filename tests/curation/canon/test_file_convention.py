"""Do no harm: the file format's own up as evidence, the calibrated confidence, and the evaluation protocol."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from curation.errors import ConfigError
from curation.canon import canonicalize as cc
from curation.canon.training import procedural, protocol

CALIB = {"format": cc.CALIBRATION_FORMAT,
         "fitted_for": {"method": "ensemble", "model_sha256": "", "geometric_sha256": "", "options": {}},
         "file_up": {"features": ["total"], "w": [0.6], "b": 0.3},
         "model_up": {"a": 0.8, "b": 0.5}, "keep_file_min": 0.05}


def _ev(p):
    """Evidence of an up mass p (its logit as the 'total' term)."""
    return {"total": float(np.log(p / (1 - p)))}


def _canon(**kw):
    c = cc.make_canonicalizer(cc.CanonicalizeConfig(enabled=True, **kw))
    c.setup()
    return c


def _up_err(r, r0):
    """Degrees between the canonical up +Y and where r puts the object's true up (r0 turned it away)."""
    up = r @ r0 @ np.array([0.0, 1.0, 0.0])
    return float(np.degrees(np.arccos(np.clip(up[1], -1.0, 1.0))))


def test_the_shipped_calibration_loads_and_fits_in_its_ranges():
    calib = cc.load_calibration(cc.DEFAULT_CALIBRATION)
    assert 0.0 <= calib["keep_file_min"] <= 1.0 and calib["model_up"]["a"] > 0
    assert set(calib["sets"]) <= {n for n, (role, _, _) in protocol.SETS.items() if role == "validation"}


@pytest.mark.parametrize("bad", [{"format": "x"}, {**CALIB, "file_up": {"features": ["total"], "w": ["1"], "b": 0}},
                                 {**CALIB, "file_up": {"features": ["nope"], "w": [1.0], "b": 0}},
                                 {**CALIB, "file_up": {"features": ["total"], "w": [1.0, 2.0], "b": 0}},
                                 {**CALIB, "keep_file_min": 2}, {**CALIB, "fitted_for": {"method": "ensemble"}},
                                 {**CALIB, "fitted_for": {"method": "ensemble", "model_sha256": "", "options": {}}}])
def test_a_bad_calibration_is_a_config_error(tmp_path, bad):
    p = tmp_path / "c.json"
    p.write_text(json.dumps(bad))
    with pytest.raises(ConfigError):
        cc.load_calibration(str(p))


def test_a_calibration_serves_only_the_scores_it_was_fitted_on(tmp_path):
    """The shipped calibration belongs to the ensemble with the shipped model: another method (or model) gets its
    raw up mass as confidence and no file-convention decision, and the funnel refuses trust_file for it up front."""
    from curation.config import load_config
    from curation.engine.stages import build_stages

    shipped, geo = _canon(), _canon(method="geometric")
    assert shipped.calibration() is not None and geo.calibration() is None
    v, f = procedural.make_object("chair", np.random.default_rng(4))
    r, conf, m = geo(v, f, 0, "glb")
    assert not m["calibrated"] and not m["kept_file_pose"] and conf == m["model_confidence"]
    with pytest.raises(ConfigError, match="trust_file"):
        build_stages(load_config(None, ["canonicalize.enabled=true", "canonicalize.method=geometric"]))
    build_stages(load_config(None, ["canonicalize.enabled=true", "canonicalize.method=geometric",
                                    "canonicalize.trust_file=false"]))
    build_stages(load_config(None, ["canonicalize.enabled=true"]))


def test_decision_is_monotone_in_the_evidence_and_the_prior():
    """More mass on the file's up, or a higher prior, never turns a kept file into a rotated one, and the kept
    file's confidence rises with both; without a convention the model decides."""
    masses = np.linspace(1e-6, 1 - 1e-6, 60)
    for prior in (0.1, 0.5, 0.9):
        kept = [cc.file_pose_decision({"+y": _ev(m)}, 0.7, CALIB, prior, 0.05)[0] is not None for m in masses]
        assert kept == sorted(kept)                          # False ... False True ... True
        conf = [cc.file_pose_decision({"+y": _ev(m)}, 0.7, CALIB, prior, 0.0)[1] for m in masses]
        assert np.all(np.diff(conf) > 0)
    for m in masses:
        lo = cc.file_pose_decision({"+y": _ev(m)}, 0.7, CALIB, 0.2, 0.0)[1]      # kept: the file's probability
        hi = cc.file_pose_decision({"+y": _ev(m)}, 0.7, CALIB, 0.8, 0.0)[1]
        assert hi > lo
    keep, conf, p_file = cc.file_pose_decision({}, 0.7, CALIB, 0.5, 0.05)
    assert keep is None and p_file == -1.0 and 0 < conf < 1


def test_two_conventional_ups_keep_the_one_the_evidence_favours():
    assert cc.file_pose_decision({"+y": _ev(0.1), "+z": _ev(0.8)}, 0.8, CALIB, 0.5, 0.05)[0] == "+z"
    assert cc.file_pose_decision({"+y": _ev(0.8), "+z": _ev(0.1)}, 0.8, CALIB, 0.5, 0.05)[0] == "+y"


def test_convention_frames_are_proper_and_send_their_up_to_plus_y():
    for key, r in cc.CONVENTION_FRAMES.items():
        assert np.allclose(r @ r.T, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
        axis = {"+y": [0, 1, 0], "+z": [0, 0, 1]}[key]
        assert np.allclose(r @ axis, [0, 1, 0])


@pytest.mark.parametrize("category", ["chair", "car", "table"])
def test_an_upright_gltf_file_comes_out_unchanged(category):
    """A file whose axes are upright (glTF: +Y) keeps them: the rotation is exactly the identity."""
    v, f = procedural.make_object(category, np.random.default_rng(4))
    r, conf, m = _canon()(v, f, 0, "glb")
    assert m["kept_file_pose"] and m["convention"] == "+y" and np.array_equal(r, np.eye(3))
    assert 0.5 < conf <= 1.0 and m["file_up_probability"] == conf


def test_a_z_up_obj_export_is_turned_by_its_convention():
    """The +Z-up export of an upright object, read as OBJ, gets the +Z convention's rotation (its up on +Y)."""
    v, f = procedural.make_object("chair", np.random.default_rng(4))
    vz = v @ cc.CONVENTION_FRAMES["+z"]                   # rows: the canonical up lands on +Z
    r, _, m = _canon()(vz, f, 0, "obj")
    assert m["convention"] == "+z" and np.array_equal(r, cc.CONVENTION_FRAMES["+z"])
    assert np.allclose(vz @ r.T, v)


def test_randomly_turned_files_are_rotated_and_no_convention_means_the_model():
    """Random turns of a glTF file are not left as they are (their +Y is no rest pose), and the result is the model's
    own answer; a format with no convention (or trust_file off) always gets the model's answer."""
    v, f = procedural.make_object("chair", np.random.default_rng(11))
    c, off = _canon(), _canon(trust_file=False)
    ok = 0
    for k, r0 in enumerate(Rotation.random(4, random_state=3).as_matrix()):
        r, conf, m = c(v @ r0.T, f, k, "glb")
        assert not m["kept_file_pose"] and m["convention"] == "rotated" and 0 <= conf <= 1
        assert np.allclose(r, c.analyse(v @ r0.T, f, k)["rotation"])
        assert np.allclose(off(v @ r0.T, f, k, "glb")[0], r) and np.allclose(c(v @ r0.T, f, k, "fbx")[0], r)
        ok += _up_err(r, r0) < 10.0
    assert ok >= 3


def test_platt_fit_recovers_the_generating_parameters():
    """Labels drawn from a known logistic model: the fit finds its slope and intercept (an independent oracle)."""
    rng = np.random.default_rng(0)
    x = rng.normal(0, 2, 20000)
    off = np.full(len(x), -0.4)
    y = (rng.random(len(x)) < 1 / (1 + np.exp(-(1.7 * x - 0.6 + off)))).astype(float)
    a, b = protocol._platt(x, y, off)
    assert a == pytest.approx(1.7, abs=0.08) and b == pytest.approx(-0.6, abs=0.08)


def test_ece_is_small_for_calibrated_and_large_for_overconfident_forecasts():
    rng = np.random.default_rng(1)
    p = rng.random(20000)
    y = (rng.random(len(p)) < p).astype(float)
    w = np.ones(len(p))
    assert protocol.ece(p, y, w) < 0.02
    assert protocol.ece(np.clip(p + 0.3, 0, 1), y, w) > 0.2
    lo, hi = protocol.wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-3)      # the textbook Wilson bound


def _row(s, y_true, p_y, err=0.0, case="upright", asset="a"):
    ev = {k: float(np.log(p_y / (1 - p_y))) for k in cc.EVIDENCE}
    return {"set": s, "asset": asset, "category": "", "case": case, "y_true": y_true, "z_true": False,
            "ev_y": ev, "ev_z": {k: -20.0 for k in cc.EVIDENCE}, "p_model": 0.9, "model_up_err": err,
            "scores": {"method": "ensemble", "model_sha256": "x", "geometric_sha256": "g", "options": {}}}


def test_fit_refuses_test_sets_and_chooses_its_threshold_on_validation_rows():
    with pytest.raises(SystemExit):
        protocol.fit([_row("corpus", True, 0.9)])
    rng = np.random.default_rng(2)
    rows = [_row("sh3d", True, float(p), asset=f"u{i}") for i, p in enumerate(rng.uniform(0.3, 0.99, 400))]
    rows += [_row("sh3d", False, float(p), case="random", asset=f"r{i}") for i, p in enumerate(rng.uniform(0.01, 0.2, 400))]
    calib = protocol.fit(rows, candidates=[("total",)])
    assert calib["fitted_for"] == {"method": "ensemble", "model_sha256": "x", "geometric_sha256": "g",
                                   "options": {}}
    up = [r for r in rows if r["y_true"]]
    kept = np.mean([protocol.decide(r, ("+y",), calib, 0.5, calib["keep_file_min"])[0] for r in up])
    assert kept >= protocol.KEEP_RULE and calib["file_up"]["w"][0] > 0 and calib["candidates"][0]["rotated_upright"] > 0.9
    m = protocol.rates(rows, ("+y",), calib, 0.5, calib["keep_file_min"])
    assert m["upright_kept"][1] == 400 and m["rotated_upright"][1] == 400
    assert m["rotated_upright"][0] > 300                   # separable evidence: most turned files are turned back


CUBE_PIE = """PIE 3
TYPE 10200
TEXTURE 0 page-1.png 0 0
LEVELS 2
LEVEL 1
POINTS 8
\t-1 0 -1
\t1 0 -1
\t1 0 1
\t-1 0 1
\t-1 2 -1
\t1 2 -1
\t1 2 1
\t-1 2 1
POLYGONS 6
\t200 4 0 1 2 3 0 0 1 0 1 1 0 1
\t200 4 7 6 5 4 0 0 1 0 1 1 0 1
\t200 4 0 4 5 1 0 0 1 0 1 1 0 1
\t200 4 1 5 6 2 0 0 1 0 1 1 0 1
\t200 4 2 6 7 3 0 0 1 0 1 1 0 1
\t200 4 3 7 4 0 0 0 1 0 1 1 0 1
LEVEL 2
POINTS 3
\t0 2 0
\t0.5 3 0
\t0 2 0.5
POLYGONS 1
\t200 3 0 1 2 0 0 1 0 1 1
"""


def test_pie_reader_fans_polygons_and_merges_levels():
    """A box of six quads (level 1) and a triangle (level 2): 13 triangles, the box closed with volume 8."""
    import trimesh

    from curation.canon.training import warzone

    v, f = warzone.read_pie(CUBE_PIE)
    assert v.shape == (11, 3) and f.shape == (13, 3) and f[-1].tolist() == [8, 9, 10]
    box = trimesh.Trimesh(v, f[:12], process=True)
    assert box.is_watertight and abs(box.volume) == pytest.approx(8.0)
    with pytest.raises(warzone.PieError):
        warzone.read_pie(CUBE_PIE.replace("\t200 3 0 1 2", "\t200 3 0 1 5"))     # level 2 has 3 points
    with pytest.raises(warzone.PieError):
        warzone.read_pie("OBJ 1\n")


def test_warzone_extract_writes_upright_frontless_meshes_once(tmp_path):
    """Structures and features are written once each (a duplicate and a vehicle part are not), +Y up as in the
    game, all listed frontless; the protocol reads them with their category."""
    import zipfile

    import trimesh

    from curation.canon.training import warzone

    wz = tmp_path / "base.wz"
    with zipfile.ZipFile(wz, "w") as z:
        z.writestr("structs/box.pie", CUBE_PIE)
        z.writestr("features/box_again.pie", CUBE_PIE)
        z.writestr("components/prop/box.pie", CUBE_PIE)
    counts = warzone.extract(str(wz), str(tmp_path / "out"))
    assert counts["entries"] == 2 and counts["written"] == 1 and counts["duplicate"] == 1
    m = trimesh.load(tmp_path / "out" / "features_box_again.ply")
    assert m.vertices[:, 1].min() == pytest.approx(0.0) and m.vertices[:, 1].max() == pytest.approx(3.0)
    poses = json.loads((tmp_path / "out" / "poses.json").read_text())
    assert poses["no_front"] == ["features_box_again"]
    assert protocol.categories(tmp_path / "out") == {"features_box_again": "features"}


def test_protocol_scores_a_folder_and_reports_both_rates(tmp_path, capsys):
    """score writes one row per case (upright, zup, the turns); report replays the shipped decision on them, also split
    by whether the file keeps its origin at the middle of its base (the table's origin turns with every case)."""
    import trimesh

    data = tmp_path / "set"
    data.mkdir()
    for i, cat in enumerate(("chair", "table")):
        v, f = procedural.make_object(cat, np.random.default_rng(i))
        if cat == "table":                                   # its author's pivot: the middle of its base
            v = v - [0.0, v[:, 1].min(), 0.0]
        trimesh.Trimesh(v, f, process=False).export(data / f"{cat}.ply")
    rows = tmp_path / "rows.jsonl"
    assert protocol.main(["score", "--set", "zeroad", "--data", str(data), "--out", str(rows), "--n-rot", "1"]) == 0
    got = protocol.read_rows(str(rows))
    assert len(got) == 2 * 4 and {r["case"] for r in got} == {"upright", "zup", "axis", "random"}
    assert all(r["y_true"] for r in got if r["case"] == "upright") and all(r["z_true"] for r in got if r["case"] == "zup")
    marks = {(r["asset"], r["case"]): (r["ev_y"]["origin"], r["ev_z"]["origin"]) for r in got if r["case"] != "axis"
             and r["case"] != "random"}
    assert marks == {("table", "upright"): (1.0, 0.0), ("table", "zup"): (0.0, 1.0),     # the origin turned with it
                     ("chair", "upright"): (0.0, 0.0), ("chair", "zup"): (0.0, 0.0)}
    assert protocol.pivot_assets(got) == {("zeroad", "table")}
    capsys.readouterr()
    assert protocol.main(["report", "--rows", str(rows)]) == 0
    table = capsys.readouterr().out
    assert "| zeroad | all | 2 | 8 |" in table
    assert "| zeroad | pivot at the base | 1 | 4 |" in table and "| zeroad | no pivot | 1 | 4 |" in table
    calib = cc.load_calibration(cc.DEFAULT_CALIBRATION)
    m = protocol.rates(got, ("+y",), calib, 0.5, calib["keep_file_min"])
    for i in range(2):             # the turned cases split into quarter and random turns, each counted once
        assert m["rotated_quarter"][i] + m["rotated_random"][i] == m["rotated_upright"][i]
    assert m["rotated_random"][1] == sum(r["case"] == "random" for r in got)
    sel = protocol.selective(got, ("+y",), calib, 0.5, calib["keep_file_min"], (0.0, 0.3, 0.6, 0.9, 1.01))
    cover = [c for _, c, _ in sel]
    assert cover[0] == pytest.approx(1.0) and cover[-1] == 0.0 and cover == sorted(cover, reverse=True)
    ok = m["upright_kept"][0] / max(m["upright_kept"][1], 1), m["rotated_upright"][0] / max(m["rotated_upright"][1], 1)
    assert sel[0][2] == pytest.approx(0.5 * ok[0] + 0.5 * ok[1])    # no threshold: the prior-weighted hit rate
    assert "min_confidence 0.9" in table
    with pytest.raises(SystemExit):
        protocol.main(["fit", "--rows", str(rows)])              # a test set is never fitted on


def test_other_scoring_options_need_their_own_calibration():
    """The ensemble weights or a scoring option change the scores, so the shipped calibration no longer applies."""
    assert _canon(ensemble_weights=(1.0, 1.0)).calibration() is None
    assert _canon(learned_subsets=2).calibration() is None
    assert _canon(min_confidence=0.9, upright_prior=0.2).calibration() is not None    # decision settings only


def _g3d(meshes, textured=True) -> bytes:
    """A version-4 G3D file written field by field from the Glest specification (independent of the reader):
    ``meshes`` is a list of (frames (F, n, 3), triangles (m, 3))."""
    import struct

    out = b"G3D" + bytes([4]) + struct.pack("<HB", len(meshes), 0)
    for frames, tris in meshes:
        frames = np.asarray(frames, np.float32)
        n_frames, n_vert = frames.shape[:2]
        out += b"mesh".ljust(64, b"\0") + struct.pack("<III", n_frames, n_vert, tris.size)
        out += struct.pack("<8f", 1, 1, 1, 0, 0, 0, 1, 1) + struct.pack("<II", 0, 1 if textured else 0)
        if textured:
            out += b"texture.png".ljust(64, b"\0")
        out += frames.tobytes() + np.zeros_like(frames).tobytes()                    # positions, normals
        if textured:
            out += np.zeros((n_vert, 2), np.float32).tobytes()
        out += np.asarray(tris, np.uint32).tobytes()
    return out



def _box_frames():
    import trimesh

    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    v = np.asarray(box.vertices) + [0.0, 1.0, 0.0]                                # standing on y = 0
    return np.stack([v, v * [1.0, 0.5, 1.0]]), np.asarray(box.faces)            # frame 1 squashed


def test_g3d_reader_takes_frame_zero_and_merges_meshes():
    """A two-frame box and a one-frame triangle: frame 0's closed box (volume 8) and the triangle, indexed after
    the box's 8 vertices; another version or a cut file is a G3DError."""
    import trimesh

    from curation.canon.training import megaglest

    frames, faces = _box_frames()
    tri = (np.array([[[0, 2, 0], [0.5, 3, 0], [0, 2, 0.5]]]), np.array([[0, 1, 2]]))
    data = _g3d([(frames, faces), tri])
    v, f = megaglest.read_g3d(data)
    assert v.shape == (11, 3) and f.shape == (13, 3) and f[-1].tolist() == [8, 9, 10]
    box = trimesh.Trimesh(v, f[:12], process=True)
    assert box.is_watertight and abs(box.volume) == pytest.approx(8.0)
    assert megaglest.read_g3d(_g3d([(frames, faces)], textured=False))[0].shape == (8, 3)
    for bad in (data[:-4], data + b"\0\0\0\0", b"G3D" + bytes([3]) + data[4:], b"OBJ1" + data[4:]):
        with pytest.raises(megaglest.G3DError):
            megaglest.read_g3d(bad)


def test_megaglest_extract_writes_each_unit_standing_and_each_map_object_once(tmp_path):
    """A unit's standing model is the one written; a map object shared by two tilesets is written once; all +Y up
    as in the game and listed frontless; the protocol reads the category."""
    import trimesh

    from curation.canon.training import megaglest

    frames, faces = _box_frames()
    box = _g3d([(frames, faces)])
    tall = _g3d([(frames * [1.0, 2.0, 1.0], faces)])
    units = tmp_path / "mg" / "techs" / "megapack" / "factions" / "romans" / "units" / "soldier" / "models"
    units.mkdir(parents=True)
    (units / "soldier_dying.g3d").write_bytes(box)
    (units / "soldier_standing.g3d").write_bytes(tall)
    for tileset in ("forest", "winter"):
        d = tmp_path / "mg" / "tilesets" / tileset / "models"
        d.mkdir(parents=True)
        (d / "rock.g3d").write_bytes(box)
    counts = megaglest.extract(str(tmp_path / "mg"), str(tmp_path / "out"))
    assert counts["entries"] == 3 and counts["written"] == 2 and counts["duplicate"] == 1
    m = trimesh.load(tmp_path / "out" / "romans_soldier.ply")
    assert m.vertices[:, 1].min() == pytest.approx(0.0) and m.vertices[:, 1].max() == pytest.approx(4.0)
    poses = json.loads((tmp_path / "out" / "poses.json").read_text())
    assert poses["no_front"] == ["forest_rock", "romans_soldier"]
    assert protocol.categories(tmp_path / "out") == {"forest_rock": "map_object", "romans_soldier": "unit"}


def test_redeclipse_extract_keeps_map_models_once_and_skips_held_things(tmp_path):
    """A map model is written once (its copy in another folder is a duplicate); a weapon and a ``flip`` mirror
    copy are not read; the file's +Y up is kept; all listed frontless, with the author as category."""
    import trimesh

    from curation.canon.training import redeclipse

    box = trimesh.creation.box(extents=(1.0, 3.0, 1.0))
    box.apply_translation((0.0, 1.5, 0.0))
    data = tmp_path / "data"
    for rel in ("nieb/locker/model.obj", "nieb/locker/flip/model.obj", "weapons/pistol/pistol.obj",
                "jojo/locker_copy/tris.obj"):
        (data / rel).parent.mkdir(parents=True, exist_ok=True)
        box.export(data / rel)
    counts = redeclipse.extract(str(data), str(tmp_path / "out"))
    assert counts["entries"] == 2 and counts["written"] == 1 and counts["duplicate"] == 1
    written = sorted(p.name for p in (tmp_path / "out").glob("*.ply"))
    assert written == ["jojo_locker_copy.ply"]
    m = trimesh.load(tmp_path / "out" / written[0])
    assert m.vertices[:, 1].min() == pytest.approx(0.0) and m.vertices[:, 1].max() == pytest.approx(3.0)
    assert json.loads((tmp_path / "out" / "poses.json").read_text())["no_front"] == ["jojo_locker_copy"]
    assert protocol.categories(tmp_path / "out") == {"jojo_locker_copy": "jojo"}


def test_protocol_compare_pairs_cases_per_asset_and_brackets_the_difference():
    """Identical rows differ by exactly 0; a set where the new rows hit every case the base misses differs by +1;
    a mixed set's interval holds its difference and is wider for fewer assets; unmatched cases are refused."""
    rng = np.random.default_rng(0)

    def rows(name, n_assets, hit):
        return [{"set": name, "asset": f"a{i}", "case": c, "model_up_err": 1.0 if hit(i, k) else 90.0}
                for i in range(n_assets) for k, c in enumerate(("upright", "zup", "axis", "axis", "random"))]

    flips = rng.random((200, 5)) < 0.3
    base = rows("mixed", 200, lambda i, k: k % 2 == 0) + rows("small", 10, lambda i, k: k % 2 == 0)
    new = (rows("mixed", 200, lambda i, k: (k % 2 == 0) != flips[i, k])
           + rows("small", 10, lambda i, k: (k % 2 == 0) != flips[i, k]))
    same = protocol.compare(base, base, resamples=500)
    assert all(m["diff"] == m["low"] == m["high"] == 0.0 for m in same.values())
    allhit = protocol.compare(rows("s", 8, lambda i, k: True), rows("s", 8, lambda i, k: False), resamples=500)["s"]
    assert (allhit["acc"], allhit["base_acc"], allhit["diff"], allhit["low"], allhit["high"]) == (1, 0, 1, 1, 1)
    got = protocol.compare(new, base, resamples=2000)
    for name, m in got.items():
        hits_new = np.mean([r["model_up_err"] <= 10 for r in new if r["set"] == name])
        hits_base = np.mean([r["model_up_err"] <= 10 for r in base if r["set"] == name])
        assert m["diff"] == pytest.approx(hits_new - hits_base) and m["low"] <= m["diff"] <= m["high"]
    assert got["small"]["high"] - got["small"]["low"] > got["mixed"]["high"] - got["mixed"]["low"]
    with pytest.raises(ValueError):
        protocol.compare(new[:-1], base)
