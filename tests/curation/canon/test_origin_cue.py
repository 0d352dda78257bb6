"""The origin-at-base cue (features.origin_base) and what it does to the canonicalizer's answer."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from curation.canon import canonicalize as cc
from curation.canon import features as cf
from curation.canon.training import origin as origin_fit

UP = ("+x", "-x", "+y", "-y", "+z", "-z")          # features.rotations_24's up order (option index = 4 * up + front)


def _box(lo, hi):
    m = trimesh.creation.box(bounds=[lo, hi])
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


def _marked_ups(v, origin, frames=None):
    cue = cf.origin_base(v, origin, np.eye(3)[None] if frames is None else frames)
    assert (cue.reshape(len(cue), 6, 4) == cue.reshape(len(cue), 6, 4)[..., :1]).all(), "an up's 4 fronts agree"
    return {UP[u] for u in np.flatnonzero(cue[0, ::4])}


def test_the_cue_marks_the_up_whose_base_holds_the_origin():
    v, _ = _box([-1.0, 0.0, -0.5], [1.0, 1.5, 0.5])        # the origin at the middle of the base (y = 0)
    assert _marked_ups(v, np.zeros(3)) == {"+y"}
    assert _marked_ups(v, np.array([0.0, -0.7, 0.1])) == {"+y"}   # below the object, under its middle: still +y
    assert _marked_ups(v, np.array([0.0, 1.5, 0.0])) == {"-y"}    # at the top: upside down is what it says
    assert _marked_ups(v, np.array([0.0, 0.75, 0.0])) == set()    # the bbox centre says nothing
    assert _marked_ups(v, np.array([-1.0, 0.0, -0.5])) == set()   # a corner: on the base, but not under its middle
    assert _marked_ups(v, np.array([0.0, 0.1, 0.0])) == set()     # 7% of the height up: not at the base
    assert _marked_ups(v, np.array([-0.4, 0.0, 0.0])) == {"+y"}   # off-centre within half the half-width...
    assert _marked_ups(v, np.array([-0.9, 0.0, 0.0])) == set()    # ... but not beyond it


def test_the_cue_turns_with_the_object():
    """Turning the mesh, its origin and the frames by one rotation leaves the marks of every option unchanged."""
    rng = np.random.default_rng(3)
    v, _ = _box([-0.4, 0.0, -0.3], [0.6, 2.0, 0.2])
    frames = Rotation.random(4, random_state=5).as_matrix()
    frames[0] = np.eye(3)
    base = cf.origin_base(v, np.zeros(3), frames)
    for q in Rotation.random(3, random_state=int(rng.integers(1000))).as_matrix():
        assert np.array_equal(cf.origin_base(v @ q.T, np.zeros(3) @ q.T, frames @ q.T), base)
    assert base[0].sum() == 4 and base[0, 8:12].all()    # the identity frame's +y options, and no other


def test_the_origin_decides_an_up_the_shape_cannot():
    """A cube has six equally good ups; with the file's origin at the middle of one face, the canonicalizer stands
    the cube on that face, whichever of the six it is. Without the cue it gives one up for all six files."""
    v, f = _box([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0])
    on = cc.make_canonicalizer(cc.CanonicalizeConfig(enabled=True, method="geometric"))
    off = cc.make_canonicalizer(cc.CanonicalizeConfig(enabled=True, method="geometric", origin_base=False))
    without = set()
    for want in np.concatenate([np.eye(3), -np.eye(3)]):
        up = on.analyse(v, f, 0, -want)["rotation"][1]           # origin on the face opposite the up
        assert up @ want > np.cos(np.radians(5)), (up, want)
        without.add(tuple(np.round(off.analyse(v, f, 0, -want)["rotation"][1], 3)))
    assert len(without) == 1, without


def test_the_evidence_and_the_fingerprint_carry_the_cue():
    v, f = _box([-1.0, 0.0, -0.5], [1.0, 1.5, 0.5])
    canon = cc.make_canonicalizer(cc.CanonicalizeConfig(enabled=True, method="geometric"))
    ev = canon.analyse(v, f, 0, np.zeros(3))["evidence"]
    assert (ev["+y"]["origin"], ev["+z"]["origin"]) == (1.0, 0.0)
    zup = canon.analyse(v @ cc.CONVENTION_FRAMES["+z"], f, 0, np.zeros(3))["evidence"]
    assert (zup["+y"]["origin"], zup["+z"]["origin"]) == (0.0, 1.0)   # exported +Z up, the origin turned with it
    assert canon.analyse(v, f, 0)["evidence"]["+y"]["origin"] == 0.0     # no origin given: no cue
    off = cc.make_canonicalizer(cc.CanonicalizeConfig(enabled=True, method="geometric", origin_base=False))
    assert canon.fingerprint() != off.fingerprint()                    # a calibration belongs to one of them


def test_the_weight_is_the_pooled_likelihood_ratio(tmp_path):
    """origin.weight against an independent count: two folders, one with every pivot at the base, one with none."""
    for name, lo in (("based", 0.0), ("centred", -0.75)):
        d = tmp_path / name
        d.mkdir()
        for i in range(10):
            v, f = _box([-1.0, lo, -0.5 - 0.01 * i], [1.0, lo + 1.5, 0.5])
            trimesh.Trimesh(v, f).export(d / f"box{i}.ply")
    pairs = [origin_fit.rates(origin_fit.folder_cues(str(tmp_path / n), "all")) for n in ("based", "centred")]
    assert pairs == [(1.0, 0.0), (0.0, 0.0)]
    pt, pw = 0.5, 1e-3
    assert origin_fit.weight([(pt, pw), (pt, pw)]) == pytest.approx(np.log(pt / pw) - np.log((1 - pt) / (1 - pw)))
