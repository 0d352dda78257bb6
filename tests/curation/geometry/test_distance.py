"""Grid ring-search distances equal the exact BVH distances (Open3D), near and far from the surface."""

import numpy as np

from curation.geometry.distance import _bvh_distance, point_surface_distance
from curation.repair.watertight import RepairConfig, make_watertight
from tests import meshes as M


def test_matches_bvh_on_a_repaired_mesh():
    v, f = M.icosphere(3)
    ov, of, _ = make_watertight(v * 0.8, f, RepairConfig(resolution=128, quality_metrics=False))
    rng = np.random.default_rng(0)
    near = ov[rng.integers(0, len(ov), 3000)] + rng.normal(0, 0.01, (3000, 3))
    far = rng.uniform(-1, 1, (500, 3))                         # inside and outside: many need the fallback
    pts = np.concatenate([near, far])
    got = point_surface_distance(pts, ov, of, cell=2 / 128)
    want = _bvh_distance(pts, ov, of)
    assert np.allclose(got, want, atol=2e-6)                   # the BVH works in float32


def test_large_triangles_use_the_bvh():
    v, f = M.box((1.0, 1.0, 1.0))
    pts = np.random.default_rng(1).uniform(-1, 1, (200, 3))
    assert np.allclose(point_surface_distance(pts, v, f, cell=0.01), _bvh_distance(pts, v, f))


def test_zero_area_faces_are_measured_by_their_edges():
    v, f = M.icosphere(2)
    v = v * 0.5
    # two collapsed faces: a sliver on one edge (three collinear points) and a point (all three equal)
    v = np.concatenate([v, [[0.6, 0.0, 0.0], [0.7, 0.0, 0.0], [0.8, 0.0, 0.0], [0.0, 0.7, 0.0]]])
    n = len(v)
    f = np.concatenate([f, [[n - 4, n - 3, n - 2], [n - 1, n - 1, n - 1]]])
    pts = np.array([[0.7, 0.05, 0.0], [0.0, 0.72, 0.0], [0.0, 0.0, 0.6]])
    got = point_surface_distance(pts, v, f, cell=0.05)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, [0.05, 0.02, 0.1], atol=1e-6)  # the last: to the sphere, whose facets sit inside it
