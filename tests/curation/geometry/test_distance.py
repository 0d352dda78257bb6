"""The Open3D wrapper (curation.geometry.distance): exact distances, inside tests, one shared scene."""

import numpy as np

from curation.geometry.distance import inside, mesh_scene, surface_distance, tensor
from tests import meshes as M


def _box_distance(p, h):
    """Exact unsigned distance from points (k, 3) to the surface of the cube [-h, h]^3."""
    q = np.abs(p) - h
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return np.where((q <= 0).all(axis=1), -q.max(axis=1), outside)


def test_distance_matches_the_cube_inside_and_out():
    v, f = M.box((1.0, 1.0, 1.0))
    h = np.abs(v).max()
    pts = np.random.default_rng(1).uniform(-1.5, 1.5, (2000, 3))
    got = surface_distance(pts, v, f)
    assert got.dtype == np.float32 and got.shape == (2000,)
    np.testing.assert_allclose(got, _box_distance(pts, h), atol=2e-6)    # Embree works in float32
    assert np.array_equal(surface_distance(pts, scene=mesh_scene(v, f)), got)


def test_inside_by_ray_parity():
    v, f = M.box((1.0, 1.0, 1.0))
    h = np.abs(v).max()
    pts = np.random.default_rng(2).uniform(-1.5, 1.5, (2000, 3))
    pts = pts[np.abs(np.abs(pts).max(axis=1) - h) > 1e-3]             # clear of the faces
    want = (np.abs(pts) < h).all(axis=1)
    assert np.array_equal(inside(pts, v, f), want)
    assert np.array_equal(inside(pts, scene=mesh_scene(v, f, 1), n_rays=3), want)


def test_zero_area_faces_are_measured_by_their_edges():
    v, f = M.icosphere(2)
    v = v * 0.5
    # two collapsed faces: a sliver on one edge (three collinear points) and a point (all three equal)
    v = np.concatenate([v, [[0.6, 0.0, 0.0], [0.7, 0.0, 0.0], [0.8, 0.0, 0.0], [0.0, 0.7, 0.0]]])
    n = len(v)
    f = np.concatenate([f, [[n - 4, n - 3, n - 2], [n - 1, n - 1, n - 1]]])
    pts = np.array([[0.7, 0.05, 0.0], [0.0, 0.72, 0.0], [0.0, 0.0, 0.6]])
    got = surface_distance(pts, v, f)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, [0.05, 0.02, 0.1], atol=1e-6)  # the last: to the sphere, whose facets sit inside it


def test_rays_hit_the_cube():
    v, f = M.box((1.0, 1.0, 1.0))
    h = np.abs(v).max()
    rays = np.array([[0, 0, 5, 0, 0, -1], [5, 0, 0, -1, 0, 0], [5, 5, 5, 1, 0, 0]], np.float64)
    t = mesh_scene(v, f, 1).cast_rays(tensor(rays), nthreads=1)["t_hit"].numpy()
    np.testing.assert_allclose(t[:2], 5 - h, atol=1e-6)
    assert np.isinf(t[2])
