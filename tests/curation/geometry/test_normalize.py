"""Tests of curation.geometry.normalize: frame, round trip, zero extent."""

import numpy as np
import pytest

from curation.errors import Reject
from curation.geometry.normalize import NormalizeConfig, denormalize, normalize
from tests import meshes


def test_bbox_centred_and_longest_side_scaled():
    v, _ = meshes.box(extents=(4.0, 2.0, 1.0), center=(10.0, -3.0, 7.0))
    cfg = NormalizeConfig(margin=0.05)
    x, center, scale, metrics = normalize(v, cfg)
    assert x.dtype == np.float64 and x.shape == v.shape
    np.testing.assert_allclose((x.min(0) + x.max(0)) / 2, 0.0, atol=1e-12)
    assert (x.max(0) - x.min(0)).max() == pytest.approx(2 * (1 - 0.05))
    np.testing.assert_allclose(center, [10.0, -3.0, 7.0])
    assert scale == pytest.approx(1.9 / 4.0) and metrics["extent"] == pytest.approx(4.0)
    assert metrics["aspect"] == pytest.approx(0.25)


def test_round_trip_recovers_source():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(500, 3)) * [3.0, 0.1, 50.0] + [1e3, -2e3, 5.0]
    before = v.copy()
    x, center, scale, _ = normalize(v, NormalizeConfig())
    np.testing.assert_array_equal(v, before)                      # input untouched
    np.testing.assert_allclose(denormalize(x, center, scale), v, rtol=0, atol=1e-9 * np.abs(v).max())
    assert np.abs(x).max() <= 1 - 0.01 + 1e-12


def test_flat_mesh_is_fine_but_a_point_is_rejected():
    v, _ = meshes.open_plane()
    x, _, _, m = normalize(v, NormalizeConfig())
    assert m["aspect"] == 0.0 and np.abs(x).max() == pytest.approx(0.99)
    with pytest.raises(Reject) as err:
        normalize(np.ones((5, 3)), NormalizeConfig())
    assert err.value.code == "normalize.zero_extent"
    with pytest.raises(Reject):
        normalize(np.zeros((0, 3)), NormalizeConfig())


def test_bad_margin_is_a_config_error():
    with pytest.raises(ValueError, match="margin"):
        normalize(np.eye(3), NormalizeConfig(margin=1.0))
