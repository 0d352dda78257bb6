"""Pose canonicalization: proper rotations, recovery of up under the 24 axis-aligned turns, the ONNX model."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from curation.errors import ConfigError, Reject
from curation.canon import features as cf
from curation.canon.canonicalize import DEFAULT_MODEL, CanonicalizeConfig, make_canonicalizer, model_files
from curation.canon.training import procedural
from tests import meshes

G24 = cf.rotations_24()


def _canon(method="geometric", **kw):
    c = make_canonicalizer(CanonicalizeConfig(enabled=True, method=method, **kw))
    c.setup()
    return c


def _angle(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def _assert_proper(r):
    assert r.shape == (3, 3) and r.dtype == np.float64
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-9)


def test_rotations_24_are_the_proper_signed_permutations():
    assert G24.shape == (24, 3, 3)
    assert len({g.tobytes() for g in G24}) == 24
    for g in G24:
        _assert_proper(g)
        assert set(np.abs(g).sum(0)) == {1.0}
    # index = 4 * up + front: the up (row 1) is shared by blocks of 4
    assert all(np.array_equal(G24[4 * (k // 4)][1], G24[k][1]) for k in range(24))


@pytest.mark.parametrize("method", ["geometric", "learned", "ensemble"])
def test_always_a_proper_rotation(method):
    c = _canon(method)
    rng = np.random.default_rng(0)
    cases = [meshes.box((1.0, 0.4, 0.7)), meshes.icosphere(2), procedural.make_object("chair", rng),
             (rng.normal(size=(30, 3)), rng.integers(0, 30, (20, 3)).astype(np.int64))]   # a random soup
    for i, (v, f) in enumerate(cases):
        r, conf, metrics = c(v, f, seed=i)
        _assert_proper(r)
        assert 0.0 <= conf <= 1.0
        assert metrics["method"] == method
        assert all(isinstance(x, (int, float, str)) for x in metrics.values())


def test_geometric_recovers_up_of_a_chair_under_all_24_turns():
    v, f = procedural.make_object("chair", np.random.default_rng(3))
    c = _canon("geometric")
    ok = 0
    for k, g in enumerate(G24):
        r, _, _ = c(v @ g.T, f, seed=k)
        ok += _angle(r[1], g @ [0.0, 1.0, 0.0]) < 10.0     # true up of the turned chair
    assert ok >= 22


def test_learned_recovers_pose_of_a_car_under_random_turns():
    from scipy.spatial.transform import Rotation

    v, f = procedural.make_object("car", np.random.default_rng(5))
    c = _canon("learned")
    ok = 0
    for k, rt in enumerate(Rotation.random(8, random_state=1).as_matrix()):
        r, _, _ = c(v @ rt.T, f, seed=k)
        r_true = rt.T
        ok += _angle(r[1], r_true[1]) < 10.0 and _angle(r[2], r_true[2]) < 15.0
    assert ok >= 6


def test_v_canonical_convention():
    """v_canonical = v @ R.T maps the predicted up to +Y: R[1] is that direction in the input frame."""
    v, f = procedural.make_object("table", np.random.default_rng(1))
    g = G24[13]
    r, _, _ = _canon("geometric")(v @ g.T, f, seed=0)
    up_in = g @ np.array([0.0, 1.0, 0.0])
    assert np.allclose(r @ up_in, [0.0, 1.0, 0.0], atol=0.05)


def test_shipped_model_is_small_documented_and_runs_in_onnxruntime():
    import onnxruntime as ort

    assert DEFAULT_MODEL.is_file() and DEFAULT_MODEL.stat().st_size < 8 * 2**20     # 5.0 MB: 4000 x 256 weights
    meta = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())
    assert np.array_equal(np.array(meta["rotations"]), G24)
    assert meta["command"] and "seed" in meta and meta["sha256"]     # how it was made
    sess = ort.InferenceSession(str(DEFAULT_MODEL), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["points"]
    p = np.random.default_rng(0).uniform(-1, 1, (2, 300, _channels())).astype(np.float32)
    logits = sess.run(None, {"points": p})[0]
    assert logits.shape == (2, 24) and np.isfinite(logits).all()


def _channels() -> int:
    """Input channels of the shipped model: 3 (points) or 6 (points and normals, per its JSON)."""
    return 6 if model_files(DEFAULT_MODEL)[1].get("normals") else 3


def _model_set(tmp_path) -> list:
    """A two-member set in tmp_path: the shipped model and a copy with its initializers scaled (other logits);
    the set's own ensemble weights and the first member's JSON."""
    import shutil

    import onnx
    from onnx import numpy_helper

    shutil.copy(DEFAULT_MODEL, tmp_path / "a.onnx")
    shutil.copy(DEFAULT_MODEL.with_suffix(".json"), tmp_path / "a.json")
    m = onnx.load(str(DEFAULT_MODEL))
    for init in m.graph.initializer:
        w = numpy_helper.to_array(init)
        if w.dtype == np.float32 and w.ndim == 2:
            init.CopyFrom(numpy_helper.from_array((w * np.float32(0.7)).astype(np.float32), init.name))
    onnx.save(m, str(tmp_path / "b.onnx"))
    shutil.copy(DEFAULT_MODEL.with_suffix(".json"), tmp_path / "b.json")
    (tmp_path / "set.json").write_text(json.dumps({"format": "canon-model-set-v1", "members": ["a.onnx", "b.onnx"],
                                                   "ensemble_weights": [0.5, 2.0]}))
    return [tmp_path / "a.onnx", tmp_path / "b.onnx"]


def test_a_model_set_averages_its_members_logits(tmp_path):
    """A model set's learned term is the log-softmax of the mean of its members' logits; its metadata is the
    first member's JSON under the set's own keys."""
    from curation.canon.canonicalize import _log_softmax, learned_scores

    members = _model_set(tmp_path)
    files, meta = model_files(tmp_path / "set.json")
    assert files == members and meta["ensemble_weights"] == [0.5, 2.0]
    assert meta["cue_weights"] == json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())["cue_weights"]
    v, f = procedural.make_object("chair", np.random.default_rng(3))
    vr = v @ G24[9].T
    both = _canon("ensemble", learned_subsets=1, learned_mirror=False, model_path=str(tmp_path / "set.json"))
    assert both.ensemble_weights() == (0.5, 2.0)
    t = both.score_terms(vr, f, 5)
    singles = [_canon("learned", learned_subsets=1, learned_mirror=False, model_path=str(p)).score_terms(vr, f, 5)
               for p in members]
    assert all(np.allclose(x["frames"], t["frames"]) for x in singles)
    assert not np.allclose(singles[0]["learned"], singles[1]["learned"])      # two different models
    n = 1024
    x = np.stack([cf.to_frame(t["pts"], fr)[:n] for fr in t["frames"]])
    x = np.concatenate([x, np.stack([t["nrm"][:n] @ fr.T for fr in t["frames"]])], -1)
    assert len(both._sessions) == 2
    mean = np.mean([learned_scores(s, x) for s in both._sessions], 0)
    assert np.allclose(t["learned"], _log_softmax(mean), atol=1e-5)
    assert not np.allclose(t["learned"], singles[0]["learned"])
    r, _, _ = both(vr, f, 5)
    _assert_proper(r)


def test_a_bad_model_set_is_a_config_error_and_a_missing_member_a_reject(tmp_path):
    _model_set(tmp_path)
    (tmp_path / "b.json").write_text(json.dumps({"normals": False}))      # members reading different inputs
    with pytest.raises(ConfigError):
        _canon("learned", model_path=str(tmp_path / "set.json"))
    (tmp_path / "bad.json").write_text(json.dumps({"members": ["a.onnx"]}))
    with pytest.raises(ConfigError):
        _canon("learned", model_path=str(tmp_path / "bad.json"))
    (tmp_path / "set.json").write_text(json.dumps({"format": "canon-model-set-v1", "members": ["gone.onnx"]}))
    c = _canon("learned", model_path=str(tmp_path / "set.json"))
    v, f = meshes.box()
    with pytest.raises(Reject) as e:
        c(v, f, seed=0)
    assert e.value.code == "canonicalize.model_missing"


def test_model_logits_are_equivariant_under_the_24_turns():
    """Turning the frame points by G_h permutes the logits: pose k of the turned input is pose G_k G_h^-1."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(DEFAULT_MODEL), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(1)
    p = rng.uniform(-1, 1, (1, 256, 3))
    n = rng.normal(size=(1, 256, 3))
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    h = G24[7]
    x, xt = (p, p @ h.T) if _channels() == 3 else (np.concatenate([p, n], 2), np.concatenate([p @ h.T, n @ h.T], 2))
    base = sess.run(None, {"points": x.astype(np.float32)})[0][0]
    turned = sess.run(None, {"points": xt.astype(np.float32)})[0][0]
    for k in range(24):
        j = int(np.argmax(np.einsum("kij,ij->k", G24, G24[k] @ h)))   # G_k (turned) == G_j (original)
        assert turned[k] == pytest.approx(base[j], abs=1e-4)


def test_missing_model_is_a_reject(tmp_path):
    c = _canon("learned", model_path=str(tmp_path / "none.onnx"))
    v, f = meshes.box()
    with pytest.raises(Reject) as e:
        c(v, f, seed=0)
    assert e.value.code == "canonicalize.model_missing"


def test_bad_config_is_a_config_error():
    with pytest.raises(ConfigError):
        make_canonicalizer(CanonicalizeConfig(method="magic"))
    with pytest.raises(ConfigError):
        make_canonicalizer(CanonicalizeConfig(on_low_confidence="drop"))
    with pytest.raises(ConfigError):
        make_canonicalizer(CanonicalizeConfig(rest_com="mean"))


def test_procedural_objects_are_normalized_meshes():
    rng = np.random.default_rng(0)
    for cat in procedural.CATEGORIES:
        v, f = procedural.make_object(cat, rng)
        assert v.dtype == np.float64 and f.dtype == np.int64 and f.max() < len(v)
        assert np.abs(v).max() == pytest.approx(1.0)
        assert np.allclose((v.min(0) + v.max(0)) / 2, 0.0, atol=1e-9)


def test_eval_command_on_a_tiny_subset(corpus_dir, tmp_path, capsys):
    from curation.canon.training import evaluate as canon_eval

    out = tmp_path / "eval.json"
    rc = canon_eval.main(["--corpus", str(corpus_dir), "--files", "duck.glb,kenney_alien.glb", "--n-rot", "1",
                          "--methods", "geometric,learned", "--json", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert {s["method"] for s in res["summary"]} == {"geometric", "learned"}
    assert len(res["rows"]) == 2 * 2 * 2          # assets x (1 axis + 1 random) x methods
    assert all(abs(r["det"] - 1.0) < 1e-9 for r in res["rows"])
    assert "| method |" in capsys.readouterr().out


def test_rest_poses_of_a_flat_box_favour_its_large_faces():
    from curation.canon import stability as cs

    v, f = meshes.box((2.0, 0.3, 1.0))
    pts, _ = cf.sample_surface(v, f, 2048, 0)
    down, prob, height = cs.rest_poses(pts, pts.mean(0))
    assert prob.sum() == pytest.approx(1.0) and (np.diff(prob) <= 1e-12).all()
    assert len(down) >= 6              # the 6 faces, and small spurious minima of the grid descent on hull edges
    assert abs(down[0][1]) > 0.99 and abs(down[1][1]) > 0.99          # the two 2 x 1 faces first
    assert prob[:2].sum() > 0.5 and height[0] == pytest.approx(0.15, abs=0.01)
    prior = cs.stable_prior(np.array([[0.0, 1.0, 0.0], [0.6, 0.8, 0.0]]), down)
    assert prior[0] == 0.0 and prior[1] < 0


def test_bilateral_side_finds_the_mirror_plane_about_up():
    from curation.canon import stability as cs

    v, f = procedural.make_object("car", np.random.default_rng(2))      # +Y up, +Z front, mirror x -> -x
    yaw = np.array([[np.cos(0.5), 0, np.sin(0.5)], [0, 1, 0], [-np.sin(0.5), 0, np.cos(0.5)]])
    pts, _ = cf.sample_surface(v @ yaw.T, f, 2048, 0)
    side, res = cs.bilateral_side(pts, np.array([0.0, 1.0, 0.0]))
    assert abs(side @ (yaw @ [1.0, 0.0, 0.0])) > np.cos(np.radians(4)) and res >= 0


@pytest.mark.parametrize("flag", [True, False])
def test_rest_prior_and_symmetry_front_switches_keep_a_proper_rotation(flag):
    c = _canon("geometric", rest_prior=flag, symmetry_front=flag, rest_com="solid" if flag else "surface")
    v, f = procedural.make_object("quadruped", np.random.default_rng(4))
    r, conf, metrics = c(v @ G24[5].T, f, seed=0)
    _assert_proper(r)
    assert ("rest_poses" in metrics) == flag and 0.0 <= conf <= 1.0


def test_rest_cues_of_a_flat_box():
    from curation.canon import stability as cs

    v, f = meshes.box((2.0, 0.3, 1.0))
    pts, _ = cf.sample_surface(v, f, 2048, 0)
    down, prob, height = cs.rest_poses(pts, pts.mean(0))
    ups = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.6, 0.8]])
    c = cs.rest_cues(ups, down, prob, height)
    assert c.shape == (3, len(cs.REST_CUES))
    assert c[0, 0] == 1.0 and c[1, 0] == 1.0 and (c[2] == 0).all()           # a tilted up is no rest pose
    assert c[0, 1] > c[1, 1] and c[0, 1] <= 0.0                                # lying flat is the likelier pose
    assert 0.0 < c[0, 2] < c[1, 2] <= 1.0                                      # ... with the lower centre of mass
    assert (cs.rest_cues(ups, np.zeros((0, 3)), np.zeros(0), np.zeros(0)) == 0).all()


@pytest.mark.parametrize("mirror", [False, True])
def test_learned_turns_a_rotated_upright_chair_back_upright(mirror):
    """An upright procedural chair under a known random rotation R0 comes back with up = R0^T's up (det +1)."""
    from scipy.spatial.transform import Rotation

    v, f = procedural.make_object("chair", np.random.default_rng(11))
    c = _canon("learned", learned_mirror=mirror)
    ok = 0
    for k, r0 in enumerate(Rotation.random(6, random_state=3).as_matrix()):
        r, _, _ = c(v @ r0.T, f, seed=k)
        _assert_proper(r)
        ok += _angle(r @ r0 @ [0.0, 1.0, 0.0], np.array([0.0, 1.0, 0.0])) < 10.0   # true up lands on +Y
    assert ok >= 5


def test_ensemble_front_from_the_learned_model_keeps_the_up():
    v, f = procedural.make_object("chair", np.random.default_rng(5))
    vr = v @ G24[9].T
    a, b = _canon("ensemble", ensemble_front="combined"), _canon("ensemble", ensemble_front="learned")
    ra, _, _ = a(vr, f, seed=1)
    rb, _, _ = b(vr, f, seed=1)
    assert ra[1] @ rb[1] > np.cos(np.radians(1.0))                    # same up; only the front may differ
    assert abs(np.linalg.det(rb) - 1.0) < 1e-9 and np.allclose(rb @ rb.T, np.eye(3), atol=1e-9)


def test_eval_on_repaired_copies_gives_proper_rotations(tmp_path):
    """--repair canonicalizes each rotated copy after the funnel's repair: one row per copy, each a proper rotation."""
    from curation.canon.training import evaluate as canon_eval

    v, f = procedural.make_object("chair", np.random.default_rng(3))
    canons = {"ensemble": _canon("ensemble", ensemble_weights=(0.5, 1.0))}
    rows = canon_eval.evaluate_asset("chair", v, f, (0, 0, 1), canons, n_rot=1, seed=0, repair=256)
    assert len(rows) == 2 and all(abs(r["det"] - 1.0) < 1e-9 for r in rows)


@pytest.mark.parametrize("category, k", [("bench", 0), ("bench", 9), ("helmet", 5)])
def test_an_ensemble_that_silences_an_expert_decides_as_the_other_method(category, k):
    """The ensemble weights reach the decision: weight 0 on the learned expert gives the geometric method's pose,
    weight 0 on the geometric one the learned method's (the confidences may differ: the methods' rest terms do)."""
    v, f = procedural.make_object(category, np.random.default_rng(3))
    vr = v @ G24[k].T
    poses = {m: _canon(m)(vr, f, seed=2)[0] for m in ("geometric", "learned")}
    assert not np.allclose(poses["geometric"], poses["learned"], atol=1e-6)    # cases where the experts disagree
    for weights, alone in (((1.0, 0.0), "geometric"), ((0.0, 1.0), "learned")):
        r_ens, _, _ = _canon("ensemble", ensemble_weights=weights, ensemble_front="combined")(vr, f, seed=2)
        assert np.allclose(r_ens, poses[alone], atol=1e-9), (weights, alone)


def test_fit_ensemble_grid_prefers_the_expert_that_is_right():
    from curation.canon.training.fit_ensemble import score_grid

    right, wrong = np.zeros((1, 24)), np.zeros((1, 24))
    right[0, 3], wrong[0, 7] = 2.0, 1.0
    ok = np.zeros((1, 24), bool)
    ok[0, 3] = True
    rows = [({"geometric": wrong, "learned": right, "rest": 0.0}, ok, ok)] * 3
    grid = {(g["w_geometric"], g["w_learned"]): g for g in score_grid(rows, grid=(0.0, 1.0, 3.0), front="combined")}
    assert grid[(0.0, 1.0)]["up"] == 1.0 and grid[(1.0, 0.0)]["up"] == 0.0 and grid[(3.0, 1.0)]["pose"] == 0.0
    # the same up in options 3 and 7 (4 fronts of one up each; here 3 and 7 both count as that up): with the
    # front from the learned term, the pose follows the learned model even where the geometric term wins the up
    t = {"geometric": wrong, "learned": right, "rest": 0.0, "ups": np.tile([0.0, 1.0, 0.0], (24, 1))}
    up_all = np.ones((1, 24), bool)
    g = {(r["w_geometric"], r["w_learned"]): r for r in score_grid([(t, up_all, ok)], grid=(1.0, 3.0))}
    assert g[(3.0, 1.0)]["up"] == 1.0 and g[(3.0, 1.0)]["pose"] == 1.0
    # a case with no front counts for up only: pose is over the fronted cases
    g = {(r["w_geometric"], r["w_learned"]): r for r in score_grid([(t, up_all, ok), (t, up_all, None)],
                                                                   grid=(1.0, 3.0))}
    assert g[(3.0, 1.0)]["up"] == 1.0 and g[(3.0, 1.0)]["pose"] == 1.0


def test_a_flat_sheet_rests_on_either_face():
    from curation.canon import stability as cs

    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-1, 1, 500), np.zeros(500), rng.uniform(-1, 1, 500)]     # zero thickness: no hull
    tilt = np.array([[1, 0, 0], [0, np.cos(0.4), -np.sin(0.4)], [0, np.sin(0.4), np.cos(0.4)]])
    down, prob, height = cs.rest_poses(pts @ tilt.T, pts.mean(0))
    normal = tilt @ [0.0, 1.0, 0.0]
    assert len(down) == 2 and np.allclose(np.abs(down @ normal), 1.0) and down[0] @ down[1] == pytest.approx(-1.0)
    assert prob == pytest.approx([0.5, 0.5]) and (height == 0).all()
    # with face normals that agree (a consistently wound sheet) it rests on its back: the faces face up
    wound = np.tile(normal, (500, 1))
    down, prob, _ = cs.rest_poses(pts @ tilt.T, pts.mean(0), wound)
    assert len(down) == 1 and down[0] @ normal == pytest.approx(-1.0) and prob == pytest.approx([1.0])
    mixed = wound * np.where(np.arange(500) % 2, 1.0, -1.0)[:, None]              # no winding to go by
    assert len(cs.rest_poses(pts @ tilt.T, pts.mean(0), mixed)[0]) == 2
    line = np.c_[np.linspace(-1, 1, 50), np.zeros(50), np.zeros(50)]
    assert len(cs.rest_poses(line, line.mean(0))[0]) == 0                       # a line rests on nothing


@pytest.mark.parametrize("k", [0, 7, 19])
def test_file_axes_are_a_candidate_frame(k):
    """A shape with no axis-aligned cue (a tilted blob) under a quarter turn: only the file axes hold its up."""
    rng = np.random.default_rng(k)
    v, f = procedural.make_object("sdf_vase", rng)
    pts, nrm = cf.sample_surface(v @ G24[k].T, f, 2048, 0)
    with_axes, _ = cf.candidate_frames(pts, nrm, file_axes=True)
    without, _ = cf.candidate_frames(pts, nrm)
    eye_in = [np.allclose(np.abs(fr), np.abs(fr).round()) and np.abs(fr).round().sum() == 3 for fr in with_axes]
    assert any(eye_in) and len(with_axes) <= len(without) + 1
    for fr in with_axes:
        _assert_proper(fr)


@pytest.mark.parametrize("mirror", [False, True])
def test_learned_term_is_a_distribution_that_more_subsets_steady(mirror):
    """The learned term is a log-distribution over all options (frames x 24 turns); averaging more disjoint point
    subsets (learned_subsets) makes it vary less from one surface sample to the next, and the chair comes back
    upright either way."""
    v, f = procedural.make_object("chair", np.random.default_rng(3))
    vr = v @ G24[9].T
    one, four = (_canon("learned", learned_subsets=k, learned_mirror=mirror) for k in (1, 4))
    terms = {1: [one.score_terms(vr, f, s) for s in range(6)], 4: [four.score_terms(vr, f, s) for s in range(6)]}
    for t in terms[1] + terms[4]:
        assert t["learned"].shape == (len(t["frames"]), 24)
        assert np.log(np.exp(t["learned"]).sum()) == pytest.approx(0.0, abs=1e-6)     # over all M x 24 options
    # the same frames come from every seed here (the chair's axes); compare the terms across seeds frame by frame
    if all(len(t["frames"]) == len(terms[1][0]["frames"]) for t in terms[1] + terms[4]):
        spread = {k: np.std([np.exp(t["learned"]) for t in terms[k]], axis=0).mean() for k in (1, 4)}
        assert spread[4] < spread[1], spread
    r, conf, _ = four(vr, f, 5)
    _assert_proper(r)
    assert 0.0 <= conf <= 1.0
    assert _angle(r[1], G24[9] @ [0.0, 1.0, 0.0]) < 10.0        # the chair comes back upright


def test_more_subsets_than_samples_draw_more_points_for_the_learned_term_only():
    """learned_subsets x CANON_NET_POINTS > CANON_SAMPLE_POINTS: the frames, the geometric and the rest terms
    read the first CANON_SAMPLE_POINTS of the larger draw, the learned term all of it."""
    from curation import constants as K

    v, f = procedural.make_object("chair", np.random.default_rng(3))
    s = 2 * K.CANON_SAMPLE_POINTS // K.CANON_NET_POINTS
    t = _canon("ensemble", learned_subsets=s).score_terms(v, f, 5)
    pts, _ = cf.sample_surface(v, f, s * K.CANON_NET_POINTS, 5)
    assert len(t["pts"]) == K.CANON_SAMPLE_POINTS and np.allclose(t["pts"], pts[:K.CANON_SAMPLE_POINTS])
    assert t["learned"].shape == t["geometric"].shape == (len(t["frames"]), 24)


def test_eval_sample_seed_keeps_the_rotations_and_draws_other_samples():
    from curation.canon.training import evaluate as canon_eval

    v, f = procedural.make_object("chair", np.random.default_rng(3))
    seen = []

    def spy(vr, ff, seed, origin=None):
        seen.append((vr.copy(), seed))
        return np.eye(3), 1.0, {}

    for k in (0, 1):
        canon_eval.evaluate_asset("chair", v, f, (0, 0, 1), {"spy": spy}, n_rot=1, seed=4, sample_seed=k)
    (a0, s0), (b0, t0), (a1, s1), (b1, t1) = seen
    assert np.allclose(a0, a1) and np.allclose(b0, b1)                # the same rotated copies
    assert len({s0, t0, s1, t1}) == 4                                   # other canonicalizer seeds


def test_eval_hands_the_canonicalizer_the_origin_turned_with_the_file():
    """evaluate_asset (validate, evaluate) turns the file's origin with every case, as the protocol and the funnel
    do: the origin it hands over is where the one similarity taking the asset's vertices to the case's puts it."""
    from curation.canon.training import evaluate as canon_eval
    from curation.canon.training.procedural import normalized_origin

    v, f = procedural.make_object("chair", np.random.default_rng(3))
    v, o = normalized_origin(v - [0.0, v[:, 1].min(), 0.0], np.zeros(3))     # the pivot at the base
    seen = []

    def spy(vr, ff, seed, origin=None):
        seen.append((vr.copy(), origin))
        return np.eye(3), 1.0, {}

    canon_eval.evaluate_asset("chair", v, f, (0, 0, 1), {"spy": spy}, n_rot=2, seed=4, origin=o)
    assert len(seen) == 4
    for vr, got in seen:
        x, y = v - v.mean(0), vr - vr.mean(0)                  # vr = s v R^T + t: recover s, R, t (Procrustes)
        u, sv, wt = np.linalg.svd(x.T @ y)
        rot = (u @ wt).T
        scale = sv.sum() / (x ** 2).sum()
        want = scale * (o - v.mean(0)) @ rot.T + vr.mean(0)
        assert np.allclose(scale * x @ rot.T, y, atol=1e-9) and np.allclose(got, want, atol=1e-9), (got, want)
    seen.clear()
    canon_eval.evaluate_asset("chair", v, f, (0, 0, 1), {"spy": spy}, n_rot=1, seed=4)
    assert [g for _, g in seen] == [None, None]                 # no origin given: none handed over


@pytest.mark.parametrize("method", ["geometric", "learned", "ensemble"])
@pytest.mark.parametrize("flip", [False, True])
def test_a_wound_sheet_lies_with_its_faces_up_under_random_turns(method, flip):
    """A zero-thickness sheet (a ground plane) never stands on an edge, and its faces' side is up."""
    v, f = meshes.open_plane()                            # in y = 0, faces wound towards +y
    f = f[:, ::-1] if flip else f
    c = _canon(method)
    for i, r in enumerate(Rotation.random(4, random_state=1).as_matrix()):
        rot, _, metrics = c(v @ r.T, f, seed=i)
        _assert_proper(rot)
        assert metrics["sheet"]
        assert _angle(rot[1], r @ [0.0, -1.0 if flip else 1.0, 0.0]) < 1.0


def test_snap_up_onto_a_small_modelled_base():
    """A tree-like shape (a wide canopy on a thin trunk with a shallow fan at its foot): a hull plane under the
    canopy is too small to count, the trunk's base still sets the up once the choice is within the snap cone."""
    from curation.canon.canonicalize import snap_up

    sv, sf = meshes.icosphere(3, radius=0.6, center=(0.3, 1.1, 0.0))
    n = 12
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.c_[0.15 * np.cos(ang), np.zeros(n), 0.15 * np.sin(ang)]
    trunk_v = np.vstack([ring, ring + [0.0, 0.6, 0.0], [[0.0, -0.01, 0.0]]])   # foot: a shallow fan (tip below)
    side = [[i, (i + 1) % n, n + i] for i in range(n)] + [[(i + 1) % n, n + (i + 1) % n, n + i] for i in range(n)]
    foot = [[2 * n, (i + 1) % n, i] for i in range(n)]
    v = np.vstack([sv, trunk_v])
    f = np.vstack([sf, np.asarray(side + foot) + len(sv)])
    pts, nrm = cf.sample_surface(v, f, 8192, 0)
    up = np.array([0.0, 1.0, 0.0])
    for tilt in (0.0, 8.0, 15.0):
        t = np.radians(tilt)
        rot = np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])
        snapped, moved = snap_up(rot, pts, nrm)
        _assert_proper(snapped)
        assert _angle(snapped[1], up) < 1.0 and moved == pytest.approx(tilt, abs=1.0)
        assert snap_up(rot, pts)[1] == 0.0                 # without normals: no base to go by, unchanged
    pts, nrm = cf.sample_surface(*meshes.icosphere(3), 4096, 0)   # a round bottom: its cap is centred on down
    for r in Rotation.random(3, random_state=0).as_matrix():
        assert snap_up(r, pts, nrm)[1] < 3.0             # (facets: the cap is not quite centred)



@pytest.mark.parametrize("geometry", ["loaded", "repaired"])
def test_canonicalize_stage_scores_the_configured_mesh_and_turns_both(geometry):
    """The stage scores the loaded mesh (default) or the repaired one, and turns the working mesh and the asset, then
    normalizes both again by one box: the turned asset's (the mesh the normalizer measures)."""
    import dataclasses
    from types import SimpleNamespace

    from curation.config import RunConfig
    from curation.engine.stages import CanonicalizeStage, Record, object_seed

    r = Rotation.random(random_state=2).as_matrix()
    sv, sf = meshes.open_plane()                            # loaded: a wound sheet, faces towards +y
    bv, bf = meshes.box((2.0, 0.05, 2.0))                  # "repaired": the same square as a thin closed slab
    cfg = dataclasses.replace(RunConfig(), canonicalize=CanonicalizeConfig(enabled=True, method="geometric",
                                                                           geometry=geometry))
    stage = CanonicalizeStage(cfg)
    stage.setup()
    rec = Record(source_uri="mem://sheet", uid="sheet")
    rec.asset = SimpleNamespace(vertices=sv @ r.T, faces=sf)
    rec.vertices, rec.faces = bv @ r.T, bf
    out = stage(rec)
    assert out.is_pending and out.info["canonicalize.geometry"] == geometry
    _assert_proper(out.rotation)
    turned = sv @ r.T @ out.rotation.T
    lo, hi = turned.min(0), turned.max(0)
    c2, s2 = (lo + hi) / 2, 2 * (1 - cfg.normalize.margin) / (hi - lo).max()
    assert np.allclose(out.asset.vertices, (turned - c2) * s2)
    assert np.allclose(out.vertices, (bv @ r.T @ out.rotation.T - c2) * s2)
    assert np.abs(out.asset.vertices).max() == pytest.approx(1 - cfg.normalize.margin)
    expected = stage._canon(*((sv @ r.T, sf) if geometry == "loaded" else (bv @ r.T, bf)),
                            seed=object_seed("sheet", "", stage.name))[0]
    assert np.allclose(out.rotation, expected)
    if geometry == "loaded":                                # the sheet's cue: its faces' side is up
        assert _angle(out.rotation[1], r @ [0.0, 1.0, 0.0]) < 1.0


def test_mirror_option_map_pairs_each_turn_with_its_mirror_conjugate():
    """MIRROR_PERM[j] is the option k with G_k = S G_j S (S: x -> -x); an involution. With it the mirror-averaged
    learned logits of a point set and of its mirror image are the same, option for option (S x scored by
    G_k is the mirror image of x scored by G_j: same up, same front)."""
    import onnxruntime as ort

    from curation.canon.canonicalize import MIRROR_PERM

    s = np.diag([-1.0, 1.0, 1.0])
    assert all(np.allclose(G24[MIRROR_PERM[j]], s @ G24[j] @ s) for j in range(24))
    assert np.array_equal(MIRROR_PERM[MIRROR_PERM], np.arange(24))
    # the mirror conjugate keeps the up axis up to the sign of x: options with up +-Y stay among themselves
    assert set(MIRROR_PERM[8:12]) == set(range(8, 12))
    sess = ort.InferenceSession(str(DEFAULT_MODEL), providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).uniform(-1, 1, (3, 512, 6)).astype(np.float32)
    x[..., 3:] /= np.linalg.norm(x[..., 3:], axis=-1, keepdims=True)
    xm = x * np.array([-1, 1, 1, -1, 1, 1], np.float32)

    def f(p):
        return sess.run(None, {"points": p[..., :_channels()]})[0]

    avg, avg_m = 0.5 * (f(x) + f(xm)[:, MIRROR_PERM]), 0.5 * (f(xm) + f(x)[:, MIRROR_PERM])
    assert np.allclose(avg_m[:, MIRROR_PERM], avg, atol=1e-5)
    assert not np.allclose(f(xm)[:, MIRROR_PERM], f(x), atol=1e-3)      # the model alone is not mirror-blind


def _open_based_scan():
    """A tall ellipsoid with the faces of its lowest few percent removed: a scan of an object on a turntable."""
    v, f = meshes.icosphere(3)
    v = v * [0.45, 1.0, 0.35]
    return v, f[~(v[f][:, :, 1] < -0.93).all(axis=1)]


def test_open_holes_finds_a_scans_blind_side_and_nothing_else():
    from curation.canon import stability as cs

    v, f = _open_based_scan()
    holes = cs.open_holes(v, f)
    assert len(holes) == 1
    normal, area, rim = holes[0]
    assert abs(normal[1]) == pytest.approx(1.0, abs=1e-3) and 0.02 < area < 0.1 and (rim[:, 1] < -0.85).all()
    cover = cs.open_base(np.array([[0, 1.0, 0], [0, -1.0, 0], [1.0, 0, 0], [0, 0, 1.0]]), holes, v)
    assert cover[0] > 0.05 and (cover[1:] == 0).all()          # under +Y up only: the hole is its bottom
    # seams are not holes (vertices merged by position); modelled openings and a sheet's rim are no blind side
    assert cs.open_holes(*meshes.soup(meshes.icosphere(2))) == []
    assert cs.open_holes(*meshes.cube_missing_face()) == []     # a clean planar square
    assert cs.open_holes(*meshes.open_plane()) == []            # the faces along the rim lie inside it
    assert cs.open_holes(*meshes.with_holes()) == []            # small polygonal openings
    two = meshes.two_spheres()                                  # no piece dominates: an assembly, not a scan
    assert cs.open_holes(np.concatenate([v, two[0] * 0.9 + [3, 0, 0]]),
                         np.concatenate([f, two[1] + len(v)])) == []


# linear up weights fitted on procedural shapes alone (the shipped geometric scorer before its MLP): they lay a tall
# ellipsoid down, so they show what the open-base cue overrides
PROCEDURAL_UP_WEIGHTS = [4.325, 3.869, 5.396, -3.615, -1.199, 0.345, -0.804, 8.428, 3.023, -0.292, -3.765, -1.35]


def test_open_base_stands_a_scan_on_its_blind_side_under_random_turns(tmp_path):
    import json

    from curation.canon import canonicalize as cc
    from curation.canon.training import fit_geometric

    lying = tmp_path / "procedural.json"
    lying.write_text(json.dumps(fit_geometric.weights_record(
        np.array(PROCEDURAL_UP_WEIGHTS), cc.geometric_weights()[1], "python -m curation.canon.training.fit_geometric "
        "--per-category 15 --rotations 1 --seed 1", 0, 0, {})))
    v, f = _open_based_scan()
    right = {}
    for weights, flag in (("", True), (str(lying), True), (str(lying), False)):
        canon = make_canonicalizer(CanonicalizeConfig(enabled=True, method="geometric", open_base=flag,
                                                      geometric_path=weights))
        hits = []
        for s in range(6):
            g = Rotation.random(random_state=s).as_matrix()
            r, _, metrics = canon(v @ g.T, f, s)
            assert np.linalg.det(r) == pytest.approx(1.0)
            hits.append(r[1] @ (g @ [0.0, 1.0, 0.0]) > np.cos(np.radians(10)))
            assert metrics.get("open_holes") == (1 if flag else None)
        right[weights, flag] = sum(hits)
    assert right["", True] == 6                                   # the shipped scorer with the cue
    assert right[str(lying), True] == 6 and right[str(lying), False] <= 2   # the cue stands what a scorer lays down


def test_solid_centroid_is_the_volume_centroid_of_a_closed_consistent_mesh():
    from curation.canon import stability as cs

    # a square pyramid, base y = 0, apex y = 1: the solid's centroid is a quarter of the way up, the surface's higher
    v = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1], [0, 1, 0]], float) + [0.3, -0.2, 0.1]
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 4, 1], [1, 4, 2], [2, 4, 3], [3, 4, 0]])
    assert cs.solid_centroid(v, f) == pytest.approx([0.3, 0.05, 0.1])
    assert cs.solid_centroid(v, f[:, ::-1]) == pytest.approx([0.3, 0.05, 0.1])
    assert cs.solid_centroid(*meshes.box((1, 2, 3), (0.5, 0.2, -1))) == pytest.approx([0.5, 0.2, -1])
    assert cs.solid_centroid(*meshes.soup(meshes.box(center=(1, 2, 3)))) == pytest.approx([1, 2, 3])  # merged
    mixed = f.copy()
    mixed[0] = mixed[0, ::-1]
    assert cs.solid_centroid(v, mixed) is None                     # inconsistent winding: no volume to trust
    assert cs.solid_centroid(*meshes.cube_missing_face()) is None  # open
    assert cs.solid_centroid(*meshes.open_plane()) is None
