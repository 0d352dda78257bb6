"""VAE gate with tiny analytic ONNX pairs (fixtures of the protocol, not the shipped model)."""

import dataclasses

import numpy as np
import pytest

from curation.errors import ConfigError
from curation.filters.vae import VaeFilter, VaeFilterConfig, sample_surface
from tests import meshes as M
from tests.curation.filters.onnx_fixtures import write_pair


def _filter(tmp_path, kind="sphere", posterior=False, **kw):
    enc, dec = write_pair(tmp_path, kind=kind, posterior=posterior)
    kw = {"grid_resolution": 40, "n_points": 2048, "n_eval_points": 4000, "score_only": False, **kw}
    cfg = VaeFilterConfig(enabled=True, encoder_path=enc, decoder_path=dec, **kw)
    f = VaeFilter(cfg)
    f.setup()
    return f


def test_sphere_reconstructs(tmp_path):
    f = _filter(tmp_path)
    v, faces = M.icosphere(3, radius=0.8)
    s = f.score(v, faces, seed=1)
    assert s["vae_components"] == 1 and s["vae_input_components"] == 1
    assert s["vae_iou"] > 0.9 and s["vae_chamfer"] < 0.03
    assert f.decide(s) is None


def test_sessions_give_their_memory_back(tmp_path):
    """No onnxruntime memory arena: it would hold a grid decode's peak (2.9 GB with the shipped VAE) for the worker's
    life, and the sample stage after it in the same worker crossed the 8 GB limit on a plain glb duck."""
    f = _filter(tmp_path)
    assert not f._enc.get_session_options().enable_cpu_mem_arena
    assert not f._dec.get_session_options().enable_cpu_mem_arena


def test_coarse_to_fine_matches_the_dense_grid(tmp_path):
    f = _filter(tmp_path, grid_resolution=48)
    dense = VaeFilter(dataclasses.replace(f.cfg, coarse_to_fine=False))
    dense.setup()
    v, faces = M.icosphere(3, radius=0.8)
    lat = f.encode(sample_surface(v, faces, 3000))
    a, b = f.decode_grid(lat), dense.decode_grid(lat)
    assert f.last_queries < 0.6 * 48 ** 3
    assert ((a < 0) == (b < 0)).mean() > 0.999
    near = np.abs(b) < 0.05
    assert np.allclose(a[near], b[near], atol=1e-5)


def test_coarse_to_fine_saves_queries_on_a_truncated_field(tmp_path):
    f = _filter(tmp_path, kind="sphere_tsdf", grid_resolution=64)
    v, faces = M.icosphere(3, radius=0.8)
    s = f.score(v, faces)
    assert f.last_queries < 0.35 * 64 ** 3
    assert s["vae_iou"] > 0.9 and s["vae_chamfer"] < 0.03 and f.decide(s) is None


def test_given_surface_samples_are_used(tmp_path):
    f = _filter(tmp_path)
    v, faces = M.icosphere(3, radius=0.8)
    surf = sample_surface(v, faces, 3000, seed=2)
    assert surf.shape == (3000, 7) and surf.dtype == np.float32
    assert np.allclose(np.linalg.norm(surf[:, 3:6], axis=1), 1.0, atol=1e-5)
    assert f.score(v, faces, surface=surf, seed=0)["vae_iou"] > 0.9


def test_far_reconstruction(tmp_path):
    f = _filter(tmp_path)
    v, faces = M.two_spheres(separation=3.0, subdiv=2)           # unit spheres at x = +-1.5
    v = v * 0.36
    s = f.score(v, faces)
    r = f.decide(s)
    assert r is not None and r.code == "filter.vae.far"
    assert s["vae_input_components"] == 2


def test_fragmented_reconstruction(tmp_path):
    f = _filter(tmp_path, kind="lattice")
    v, faces = M.icosphere(3, radius=0.8)
    s = f.score(v, faces)
    assert s["vae_components"] > 10
    assert f.decide(s).code == "filter.vae.fragmented"
    assert VaeFilter(dataclasses.replace(f.cfg, score_only=True)).decide(s).code == "filter.vae.fragmented"  # same


def test_sample_latent_needs_posterior_outputs(tmp_path):
    with pytest.raises(ConfigError, match="sample_latent"):
        _filter(tmp_path, sample_latent=True)
    f = _filter(tmp_path, posterior=True, sample_latent=True)
    v, faces = M.icosphere(3, radius=0.8)
    surf = sample_surface(v, faces, 4000)
    a, b = f.encode(surf, seed=0), f.encode(surf, seed=1)
    assert not np.allclose(a, b) and np.allclose(a, b, atol=0.5)    # sampled around the mean
    mean = _filter(tmp_path, posterior=True).encode(surf, seed=0)
    assert np.allclose(mean, _filter(tmp_path, posterior=True).encode(surf, seed=0))


def test_points_from_vae_json_and_uniform_rows_first(tmp_path):
    import json
    enc, dec = write_pair(tmp_path)
    (tmp_path / "vae.json").write_text(json.dumps({"recommended_surface_points": 1234}))
    f = VaeFilter(VaeFilterConfig(encoder_path=enc, decoder_path=dec))
    f.setup()
    assert f._n_points == 1234
    seen = []
    f._enc = type("Spy", (), {"run": lambda self, _, feeds: seen.append(feeds["surface"]) or [np.zeros((1, 1, 4))]})()
    surf = sample_surface(*M.icosphere(2), 3000)
    surf[::2, 6] = 1.0                                               # half curvature rows
    f.encode(surf, seed=0)
    flags = seen[0][0, :, 6]
    assert len(flags) == 1234 and (np.diff(flags) >= 0).all()          # uniform rows first


def test_missing_model_is_a_config_error(tmp_path):
    cfg = VaeFilterConfig(encoder_path=str(tmp_path / "nope.onnx"), decoder_path=str(tmp_path / "nope2.onnx"))
    with pytest.raises(ConfigError, match="does not exist"):
        VaeFilter(cfg).setup()


def test_wrong_signature_is_a_config_error(tmp_path):
    enc, dec = write_pair(tmp_path)
    with pytest.raises(ConfigError, match="encoder"):
        VaeFilter(VaeFilterConfig(encoder_path=dec, decoder_path=dec)).setup()
