"""Tests of curation.repair.fqms, the compiled port of Fast-Quadric-Mesh-Simplification.

The oracle is the library it ports: ``pyfqmr`` (the same algorithm in C++) must give bit-identical vertices and
faces for the same arguments, on closed repairs (the face budget's bounded phase, with and without the protected
cut's open border, and its cap), on open real meshes of the shared corpus, and on a noisy, non-manifold soup.
"""

from pathlib import Path

import numpy as np
import pytest

from curation.repair import fqms, simplify
from curation.repair.watertight import RepairConfig, make_watertight
from tests import meshes as M

CORPUS = Path(__file__).resolve().parents[3].parent / "shared" / "corpus"


def _same(args, kwargs):
    ref = fqms.pyfqmr_simplify(*args, **kwargs)
    got = fqms.simplify(*args, **kwargs)
    assert got[0].shape == ref[0].shape and got[1].shape == ref[1].shape
    assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
    return got


@pytest.fixture(scope="module")
def repaired_torus():
    v, f = M.torus(0.6, 0.25, 48, 24)
    rv, rf, _ = make_watertight(v, f, RepairConfig(resolution=160, max_faces=0, max_error=0.0, quality_metrics=False))
    return rv, rf


@pytest.mark.parametrize("kwargs", [
    dict(target_count=0, aggressiveness=0.0, alpha=1e-6, K=1, max_iterations=20),        # the bounded phase
    dict(target_count=2000, aggressiveness=3.0, alpha=1e-8, K=1, max_iterations=100),    # the cap
    dict(target_count=0, aggressiveness=7.0, alpha=1e-9, K=3, max_iterations=40, update_rate=3),
])
def test_identical_to_pyfqmr_on_a_closed_repair(repaired_torus, kwargs):
    v, f = repaired_torus
    nv, nf = _same((v, f), kwargs)
    assert 0 < len(nf) < len(f)
    if kwargs["target_count"]:
        assert len(nf) <= kwargs["target_count"]


def test_identical_to_pyfqmr_through_the_protected_cut(repaired_torus):
    """The budget's protected collapse: one face per protected vertex cut out, the open rim held (preserve_border)."""
    v, f = repaired_torus
    protect = np.arange(0, len(v), 37)
    for alpha in (1e-6, 1e-5):
        ref = simplify._collapse(v, f, 0, alpha, 0.0, 20, protect, simplify=fqms.pyfqmr_simplify)
        got = simplify._collapse(v, f, 0, alpha, 0.0, 20, protect, simplify=fqms.simplify)
        assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
        assert np.all(np.isin(v[protect].view([("", v.dtype)] * 3), got[0].view([("", v.dtype)] * 3)))  # never moved


@pytest.mark.parametrize("name", ["kenney_alien.glb", "moebius.obj", "many_small_holes.ply", "glass_table.glb"])
@pytest.mark.parametrize("border", [False, True])
def test_identical_to_pyfqmr_on_open_corpus_meshes(name, border):
    if not (CORPUS / name).exists():
        pytest.skip(f"shared corpus file {CORPUS / name} is absent")
    import trimesh

    mesh = trimesh.load(CORPUS / name, force="mesh", process=False)
    v, f = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    v = (v - v.min(0)) / (v.max(0) - v.min(0)).max()
    _same((v, f), dict(target_count=len(f) // 4, aggressiveness=5.0, alpha=1e-9, K=3, max_iterations=60,
                       preserve_border=border))


def test_identical_to_pyfqmr_on_a_noisy_non_manifold_soup():
    rng = np.random.default_rng(3)
    v, f = M.torus(0.6, 0.25, 40, 20)
    v = v + rng.normal(0, 2e-3, v.shape)
    f = np.concatenate([f, f[rng.choice(len(f), 50)][:, ::-1], rng.integers(0, len(v), (30, 3))])   # folds, strays
    _same((v, f), dict(target_count=len(f) // 5, aggressiveness=4.0, alpha=1e-7, K=2, max_iterations=50))


def test_degenerate_inputs():
    assert fqms.simplify(np.eye(3), np.zeros((0, 3), np.int64))[1].shape == (0, 3)
    with pytest.raises(ValueError):
        fqms.simplify(np.eye(3), np.array([[0, 1, 3]]))
    v, f = M.torus(0.6, 0.25, 12, 8)
    nv, nf = fqms.simplify(v, f, alpha=-1.0, max_iterations=5)       # nothing under a negative threshold
    assert np.array_equal(nv, v) and np.array_equal(nf, f)
