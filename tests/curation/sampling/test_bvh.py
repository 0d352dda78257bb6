"""Tests of curation.sampling.bvh: exact closest-face distances and signs against Open3D and brute force."""

import numpy as np
import pytest

from curation.geometry.distance import surface_distance
from curation.sampling.bvh import TriangleBVH, _point_triangle
from curation.sampling.pseudo_normals import PseudoNormals
from curation.sampling.sdf import signed_distance_naive
from tests import meshes


def _around(rng, vertices, faces, n=4000):
    """Points around the surface (offsets from 1e-4 to 0.3) and a few far away."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    f = rng.integers(0, len(faces), n)
    r1, r2 = np.sqrt(rng.random(n))[:, None], rng.random(n)[:, None]
    base = (1 - r1) * a[f] + r1 * (1 - r2) * b[f] + r1 * r2 * c[f]
    sigma = rng.choice([1e-4, 1e-3, 0.01, 0.05, 0.3], n)[:, None]
    return np.concatenate([base + rng.standard_normal((n, 3)) * sigma, rng.uniform(-2, 2, (200, 3))]), f


def _open3d_distance(vertices, faces, points):
    return surface_distance(points, vertices, faces, n_threads=0)


def _segments(points, p, q):
    """(k,) distance from points to segment pq (numpy, float64)."""
    e = q - p
    t = np.clip((points - p) @ e / max(e @ e, 1e-300), 0.0, 1.0)
    return np.linalg.norm(points - (p + t[:, None] * e), axis=1)


@pytest.mark.parametrize("mesh", ["sphere", "torus", "box"])
def test_exact_distance_and_sign_match_open3d_whatever_the_seed(mesh):
    rng = np.random.default_rng(1)
    v, f = {"sphere": lambda: meshes.icosphere(4, radius=0.8),
            "torus": lambda: meshes.torus(0.6, 0.25, n_major=64, n_minor=32),
            "box": lambda: meshes.box(extents=(1.6, 1.2, 1.0))}[mesh]()   # box: 12 long faces
    pts, drawn = _around(rng, v, f)
    pts = pts.astype(np.float32)
    bvh = TriangleBVH(v, f, PseudoNormals(v, f))
    ref = _open3d_distance(v, f, pts)
    results = []
    for seed in (None, np.concatenate([drawn, np.full(200, -1)]), rng.integers(0, len(f), len(pts))):
        dist, face, sign = bvh.closest(pts, seed)
        assert np.abs(dist - ref).max() <= 1e-6                 # Open3D works on float32 vertices
        corners = v[f[face]].reshape(-1, 9)                     # the returned face is at that distance
        got = np.sqrt([_point_triangle(*p.astype(np.float64), corners, i)[0] for i, p in enumerate(pts)])
        assert np.abs(got - dist).max() <= 1e-12
        results.append((dist, sign))
    assert all(np.array_equal(results[0][0], d) and np.array_equal(results[0][1], s) for d, s in results)
    truth = signed_distance_naive(v, f, pts)
    clear = np.abs(truth) > 1e-5
    assert np.array_equal(results[0][1][clear] < 0, truth[clear] < 0)


def test_cap_prunes_but_keeps_every_face_under_it():
    rng = np.random.default_rng(2)
    v, f = meshes.torus(0.6, 0.25, n_major=48, n_minor=24)
    pts, drawn = _around(rng, v, f, n=3000)
    bvh = TriangleBVH(v, f, PseudoNormals(v, f))
    full, _, full_sign = bvh.closest(pts)
    cap = 0.05
    dist, _, sign = bvh.closest_at(pts, np.arange(len(pts)), np.concatenate([drawn, np.full(200, -1)]), cap=cap)
    under = full < cap
    assert np.array_equal(sign == 0, ~under)                    # capped exactly the points beyond the cap
    assert np.array_equal(dist[under], full[under]) and np.array_equal(sign[under], full_sign[under])
    assert np.all(dist[~under] >= full[~under])                 # the seed's distance: an upper bound


def test_degenerate_faces_and_soups():
    """A random soup plus zero-area faces (collinear, a point, a repeated corner): against Open3D
    on the proper faces and the distance to the segments of the degenerate ones."""
    rng = np.random.default_rng(3)
    v = np.concatenate([rng.uniform(-1, 1, (60, 3)), [[0, 0, 0], [0.5, 0, 0], [1.0, 0, 0], [0.2, 0.2, 0.2]]])
    proper = rng.integers(0, 60, (80, 3))
    proper = proper[(proper[:, 0] != proper[:, 1]) & (proper[:, 1] != proper[:, 2]) & (proper[:, 0] != proper[:, 2])]
    flat = np.array([[60, 61, 62], [63, 63, 63], [60, 60, 61], [62, 60, 61]])
    f = np.concatenate([proper, flat])
    pts = np.concatenate([rng.uniform(-1.5, 1.5, (400, 3)), [[0.25, 0.1, 0.0], [0.2, 0.2, 0.25], [1.2, 0.0, 0.0],
                                                           [0.75, 1.0, 0.0], [0.5, 0.0, 0.0]]])
    ref = np.minimum(_open3d_distance(v, proper, pts),
                     np.min([_segments(pts, v[a], v[b]) for t in flat for a, b in ((t[0], t[1]), (t[1], t[2]),
                                                                                 (t[2], t[0]))], axis=0))
    for leaf_size, reach in ((1, 0.0), (4, 0.25), (8, 3.0)):
        dist, face, sign = TriangleBVH(v, f, None, leaf_size=leaf_size, list_reach=reach).closest(pts)
        assert np.all(np.isfinite(dist)) and np.abs(dist - ref).max() <= 1e-6
        assert np.all(sign == 1)                                   # unsigned without pseudo-normals
