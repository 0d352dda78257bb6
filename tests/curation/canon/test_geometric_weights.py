"""The geometric method's fitted weights: data shipped beside the model, read once on first use."""

import json
import subprocess
import sys

import numpy as np
import pytest

from curation.canon import canonicalize as cc
from curation.canon import features as cf
from curation.canon.training import fit_geometric


def _linear(tmp_path, w_up=None, name="lin.json", **edit):
    """A canon-geometric-linear-v1 file (the shipped front weights; up weights w_up or a fixed ramp)."""
    w_up = np.linspace(-1, 1, cf.UP_FEATURES) if w_up is None else w_up
    meta = {**fit_geometric.weights_record(np.asarray(w_up), cc.geometric_weights()[1], "python -m "
                                           "curation.canon.training.fit_geometric --seed 1", 10, 4, {}), **edit}
    path = tmp_path / name
    path.write_text(json.dumps(meta))
    return path


def test_shipped_weights_load_once_read_only():
    w_up, w_front = cc.geometric_weights()
    arrays = w_up.arrays() if isinstance(w_up, cc.UpMLP) else [w_up]
    assert w_front.shape == (cf.FRONT_FEATURES,) and all(a.dtype == np.float64 for a in arrays + [w_front])
    assert not any(a.flags.writeable for a in arrays + [w_front])
    assert np.isfinite(cc.geometric_scores(np.random.default_rng(0).normal(size=(200, 3)),
                                           np.tile([0.0, 1.0, 0.0], (200, 1)))).all()
    assert cc.geometric_weights()[0] is w_up                     # cached: one read per process
    meta = json.loads(cc.GEOMETRIC_WEIGHTS.read_text())
    assert meta["format"] in (cc.GEOMETRIC_FORMAT, cc.GEOMETRIC_MLP_FORMAT)
    assert meta["fit"]["command"].startswith("python -m curation.canon.training.fit_geometric")


def test_importing_the_canonicalizer_reads_no_weights():
    code = ("import curation, curation.config, curation.canon.canonicalize as cc; "
            "assert cc.geometric_weights.cache_info().currsize == 0; "
            "cc.make_canonicalizer(cc.CanonicalizeConfig(enabled=True, method='geometric')).setup(); "
            "assert cc.geometric_weights.cache_info().currsize == 1")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_the_fitting_script_writes_what_the_canonicalizer_reads(tmp_path):
    w_up, w_fr = np.linspace(-1, 1, cf.UP_FEATURES) + 1e-4, np.linspace(2, -2, cf.FRONT_FEATURES)
    meta = fit_geometric.weights_record(w_up, w_fr, "python -m curation.canon.training.fit_geometric --seed 1",
                                        10, 4, {"up_val": 0.5})
    path = tmp_path / "w.json"
    path.write_text(json.dumps(meta))
    got_up, got_fr = cc.geometric_weights(path)
    assert np.array_equal(got_up, np.round(w_up, 3)) and np.array_equal(got_fr, np.round(w_fr, 3))


@pytest.mark.parametrize("edit, match", [
    ({"format": "other"}, "is not a canon-geometric-linear-v1"),
    ({"up_weights": [1.0, 2.0]}, "up_weights must be 12 finite numbers"),
    ({"front_weights": [float("nan")] * 8}, "front_weights must be 8 finite numbers"),
])
def test_a_broken_weights_file_is_an_error(tmp_path, edit, match):
    path = _linear(tmp_path, **edit)
    with pytest.raises(ValueError, match=match):
        cc.geometric_weights(path)
    with pytest.raises(ValueError, match="cannot read"):
        cc.geometric_weights(tmp_path / "missing.json")


def test_geometric_path_changes_the_scores_and_the_fingerprint(tmp_path):
    """Another weights file gives other geometric scores and another fingerprint, so the shipped calibration (fitted
    for the shipped weights) is not used for it; the same values in another file are the same scores."""
    box = np.array([[x, y, z] for x in (-1, 1) for y in (-0.3, 0.3) for z in (-0.5, 0.5)], float)
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    shipped = cc.make_canonicalizer(cc.CanonicalizeConfig(enabled=True, method="geometric"))
    copy = tmp_path / "copy.json"
    copy.write_text(cc.GEOMETRIC_WEIGHTS.read_text().replace('"about": "', '"about": "a copy of '))
    same = cc.make_canonicalizer(cc.CanonicalizeConfig(enabled=True, method="geometric", geometric_path=str(copy)))
    other = cc.make_canonicalizer(cc.CanonicalizeConfig(enabled=True, method="geometric",
                                                        geometric_path=str(_linear(tmp_path))))
    terms = [c.score_terms(box, faces, 0)["geometric"] for c in (shipped, same, other)]
    assert np.array_equal(terms[0], terms[1]) and not np.allclose(terms[0], terms[2])
    assert shipped.fingerprint() == same.fingerprint() != other.fingerprint()
    ens = cc.make_canonicalizer(cc.CanonicalizeConfig(enabled=True))
    assert ens.fingerprint() == cc.load_calibration(cc.DEFAULT_CALIBRATION)["fitted_for"], "shipped pair"
    ens_other = cc.make_canonicalizer(cc.CanonicalizeConfig(enabled=True, geometric_path=other.cfg.geometric_path))
    assert ens_other.calibration() is None


def test_weighted_fit_equals_repeating_the_examples():
    """An example of weight 2 counts as that example twice (an independent oracle: the unweighted fit of the
    repeated data)."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=(40, 6, 3))
    y = rng.integers(0, 6, size=40)
    w = rng.integers(1, 3, size=40).astype(float)
    rep = np.repeat(np.arange(40), w.astype(int))
    a = fit_geometric.fit_logit(x, y, weight=w)
    b = fit_geometric.fit_logit(x[rep], y[rep])
    assert np.allclose(a, b, atol=1e-4)
    assert not np.allclose(a, fit_geometric.fit_logit(x, y), atol=1e-3)


def test_source_features_cache_round_trip(tmp_path):
    """The examples written to the cache are the ones read back, and the up target of each is a valid option."""
    from curation.canon.training import procedural

    rng = np.random.default_rng(3)
    meshes = [(c, *procedural.make_object(c, rng)) for c in list(procedural.CATEGORIES)[:3]]
    cache = tmp_path / "c.npz"
    built = fit_geometric.source_features(meshes, 1, 1, 7, cache)
    again = fit_geometric.source_features([], 1, 1, 7, cache)
    assert cache.is_file() and set(built) == set(fit_geometric.KEYS)
    assert all(np.array_equal(built[k], again[k]) for k in fit_geometric.KEYS)
    assert 0 < len(built["uy"]) <= 6 and built["ux"].shape[1:] == (built["um"].shape[1], cf.UP_FEATURES)
    assert built["um"][np.arange(len(built["uy"])), built["uy"]].all()
    empty = fit_geometric.source_features([], 1, 1, 7)
    assert len(empty["uy"]) == 0 and empty["ux"].shape[1:] == built["ux"].shape[1:]


def _mlp_file(tmp_path, mlp, name="mlp.json"):
    meta = fit_geometric.weights_record(mlp, cc.geometric_weights()[1],
                                        "python -m curation.canon.training.fit_geometric --mlp 8", 10, 4,
                                        {"up_train": 0.5}, "synthetic")
    path = tmp_path / name
    fit_geometric.write_weights(path, meta)
    assert json.loads(path.read_text()) == json.loads(json.dumps(meta)), "the compact layout is the same JSON"
    return path


def test_the_up_mlp_file_computes_what_torch_computes(tmp_path):
    """The numpy forward of a written MLP file equals torch's nn.Linear / nn.SiLU forward built from the same arrays
    (an independent implementation), on the context features of random up features."""
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(0)
    d, h = cf.UP_CONTEXT_FEATURES, 8
    layers = [(rng.normal(size=(h, d)), rng.normal(size=h)), (rng.normal(size=(h, h)), rng.normal(size=h)),
              (rng.normal(size=(1, h)), rng.normal(size=1))]
    mlp = cc.UpMLP(rng.normal(size=d), rng.uniform(0.5, 2, size=d), layers)
    up, front = cc.geometric_weights(_mlp_file(tmp_path, mlp))
    assert isinstance(up, cc.UpMLP) and np.array_equal(front, cc.geometric_weights()[1])
    net = torch.nn.Sequential(torch.nn.Linear(d, h), torch.nn.SiLU(), torch.nn.Linear(h, h), torch.nn.SiLU(),
                              torch.nn.Linear(h, 1)).double()
    with torch.no_grad():
        for m, (w, b) in zip([m for m in net if isinstance(m, torch.nn.Linear)], layers):
            m.weight.copy_(torch.tensor(w))
            m.bias.copy_(torch.tensor(b))
        for _ in range(5):
            feats = rng.normal(size=(6, cf.UP_FEATURES))
            ctx = (cf.up_context(feats) - mlp.mean) / mlp.std
            want = net(torch.tensor(ctx)).numpy()[:, 0]
            assert np.allclose(up(feats), want, atol=1e-9)
    shipped = cc.geometric_digest(*cc.geometric_weights())
    assert cc.geometric_digest(up, front) == cc.geometric_digest(mlp, front) != shipped


def test_the_up_mlp_follows_a_relabelling_of_the_axes():
    """Swapping the frame's x and y axes swaps the scores of their ups: each up is read with its own context."""
    rng = np.random.default_rng(1)
    d = cf.UP_CONTEXT_FEATURES
    mlp = cc.UpMLP(np.zeros(d), np.ones(d), [(rng.normal(size=(4, d)), rng.normal(size=4)),
                                             (rng.normal(size=(1, 4)), rng.normal(size=1))])
    feats = rng.normal(size=(6, cf.UP_FEATURES))
    swap = np.array([2, 3, 0, 1, 4, 5])
    assert np.allclose(mlp(feats[swap]), mlp(feats)[swap])
    assert not np.allclose(mlp(feats[[1, 0, 2, 3, 4, 5]]), mlp(feats)), "the opposite up is part of the input"


def test_fit_mlp_learns_what_a_linear_score_cannot():
    """The option to pick is the one whose first feature is nearest 0 (not monotone in any feature): the MLP finds it
    on new examples far more often than the conditional logit does."""
    pytest.importorskip("torch")
    rng = np.random.default_rng(2)

    def data(n):
        x = rng.normal(size=(n, 12, cf.UP_FEATURES))
        return x, np.argmin(np.abs(x[:, :, 0]), axis=1), np.ones((n, 12), bool)
    x, y, m = data(1500)
    xv, yv, mv = data(300)
    mlp = fit_geometric.fit_mlp(x, y, m, hidden=16, epochs=40, seed=0)
    lin = fit_geometric.fit_logit(x, y, m)
    acc_mlp, acc_lin = fit_geometric.accuracy(xv, yv, mlp, mv), fit_geometric.accuracy(xv, yv, lin, mv)
    assert acc_mlp > 0.6 and acc_mlp > acc_lin + 0.3, (acc_mlp, acc_lin)


@pytest.mark.parametrize("edit, match", [
    ({"up_mlp": {"mean": [0.0], "std": [1.0], "layers": [[[[1.0]], [0.0]]]}}, "must map 36 inputs to 1 output"),
    ({"up_mlp": {"mean": [0.0] * 36}}, "up_mlp needs mean, std and layers"),
])
def test_a_broken_mlp_file_is_an_error(tmp_path, edit, match):
    rng = np.random.default_rng(3)
    d = cf.UP_CONTEXT_FEATURES
    path = _mlp_file(tmp_path, cc.UpMLP(np.zeros(d), np.ones(d), [(rng.normal(size=(1, d)), np.zeros(1))]))
    path.write_text(json.dumps({**json.loads(path.read_text()), **edit}))
    with pytest.raises(ValueError, match=match):
        cc.geometric_weights(path)
