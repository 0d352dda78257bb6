"""Tests of curation.sampling.sdf: sign, exact band, certified far-field bound, against analytic shapes."""

import math

import numpy as np
import pytest

from curation.sampling.sdf import MeshDistance, cover_samples, morton_order, signed_distance, signed_distance_naive
from tests import meshes

BAND = 0.05


def _box_sdf(points: np.ndarray, half: np.ndarray) -> np.ndarray:
    q = np.abs(points) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def _queries(rng, vertices, faces, n_near=3000, n_space=3000, bound=1.05):
    """Points around the surface (offsets up to ~0.3) and uniform in the box, like the sampler's."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    f = rng.choice(len(faces), n_near, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n_near))[:, None], rng.random(n_near)[:, None]
    base = (1 - r1) * a[f] + r1 * (1 - r2) * b[f] + r1 * r2 * c[f]
    sigma = rng.choice([0.002, 0.01, 0.05, 0.1], n_near)[:, None]
    return np.concatenate([base + rng.standard_normal((n_near, 3)) * sigma,
                           rng.uniform(-bound, bound, (n_space, 3))])


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(0)


def _assert_sign_and_band(v, f, pts, analytic, clear_tol):
    """Sign agrees with ``analytic`` >= 99.9% beyond ``clear_tol``; exact in the band; far error within the bound."""
    values, info = signed_distance(v, f, pts)
    clear = np.abs(analytic) > clear_tol
    assert np.mean(np.sign(values[clear]) == np.sign(analytic[clear])) >= 0.999
    exact = signed_distance_naive(v, f, pts)
    near = np.abs(exact) <= BAND
    assert np.abs(values[near] - exact[near]).max() <= 1e-4
    over = np.abs(values[~near]) - np.abs(exact[~near])
    assert -1e-5 <= over.min() and over.max() <= info["far_bound_max"] + 1e-5
    return info


def test_box_exact_band_sign_and_far_bound(rng):
    v, f = meshes.box(extents=(1.6, 1.2, 1.0))
    pts = _queries(rng, v, f)
    values, info = signed_distance(v, f, pts, resolution=64)
    truth = _box_sdf(pts, np.array([0.8, 0.6, 0.5]))
    assert np.mean(np.sign(values) == np.sign(truth)) >= 0.999
    near = np.abs(truth) <= BAND
    assert near.sum() > 1000 and info["n_far"] > 1000
    assert np.abs(values[near] - truth[near]).max() <= 1e-4
    over = np.abs(values[~near]) - np.abs(truth[~near])          # far: a bounded overestimate
    assert over.min() >= -1e-5
    assert over.max() <= info["far_bound_max"] + 1e-5
    h = info["grid_step"]
    assert info["far_bound_max"] <= 2 * math.sqrt(3) * h + h / math.sqrt(3) + 1e-6   # documented worst case


def test_sphere_sign_and_band_against_analytic_and_exact(rng):
    radius = 0.8
    v, f = meshes.icosphere(4, radius=radius)
    pts = _queries(rng, v, f)
    analytic = np.linalg.norm(pts, axis=1) - radius
    info = _assert_sign_and_band(v, f, pts, analytic, clear_tol=2e-3)  # beyond the faceting error of subdiv 4
    assert info["n_exact"] + info["n_far"] == len(pts)


def test_torus_sign_and_band(rng):
    major, minor = 0.6, 0.25
    v, f = meshes.torus(major, minor, n_major=64, n_minor=32)
    pts = _queries(rng, v, f)
    analytic = np.hypot(np.hypot(pts[:, 0], pts[:, 1]) - major, pts[:, 2]) - minor
    _assert_sign_and_band(v, f, pts, analytic, clear_tol=5e-3)


def test_upper_bound_hint_and_points_outside_domain(rng):
    v, f = meshes.icosphere(3, radius=0.5)
    field = MeshDistance(v, f, domain=(np.full(3, -0.6), np.full(3, 0.6)), resolution=32)
    pts = rng.uniform(-1.5, 1.5, (2000, 3))                      # most lie outside the grid
    values, info = field.signed_distance(pts)
    exact = signed_distance_naive(v, f, pts)
    assert np.all(np.sign(values) == np.sign(exact))
    over = np.abs(values) - np.abs(exact)
    assert -1e-5 <= over.min() and over.max() <= info["far_bound_max"] + 1e-5
    hinted, info2 = field.signed_distance(pts, upper_bound=np.abs(exact) + 1e-3)
    assert np.abs(np.abs(hinted) - np.abs(exact)).max() <= 1e-3 + 1e-5


def test_inconsistent_winding_falls_back_to_rays(rng):
    v, f = meshes.icosphere(3, radius=0.7)
    f = f.copy()
    f[::7] = f[::7, ::-1]                                        # flip every 7th face
    pts = _queries(rng, v, f, n_near=1000, n_space=1000)
    values, info = signed_distance(v, f, pts)
    assert info["pseudo_normal_sign"] is False
    exact = signed_distance_naive(v, f, pts)
    assert np.mean(np.sign(values) == np.sign(exact)) >= 0.999


def test_inverted_mesh_keeps_negative_inside():
    v, f = meshes.flipped(meshes.icosphere(3, radius=0.7))
    values, _ = signed_distance(v, f, np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.69], [0.0, 0.0, 0.9]]))
    assert values[0] < -0.6 and values[1] < 0 and values[2] > 0


def test_cover_samples_cover_big_faces():
    v, f = meshes.box(extents=(2.0, 2.0, 2.0))
    spacing = 0.1
    s = cover_samples(v, f, spacing)
    rng = np.random.default_rng(1)
    # random points on the +z face are within spacing / sqrt(3) of a sample
    q = np.column_stack([rng.uniform(-1, 1, 500), rng.uniform(-1, 1, 500), np.ones(500)])
    d = np.min(np.linalg.norm(q[:, None] - s[None, np.abs(s[:, 2] - 1) < 1e-9], axis=2), axis=1)
    assert d.max() <= spacing / math.sqrt(3) + 1e-9


def test_morton_order_is_a_permutation_and_deterministic(rng):
    pts = rng.random((1000, 3))
    order = morton_order(pts)
    assert np.array_equal(np.sort(order), np.arange(1000)) and np.array_equal(order, morton_order(pts))


def test_deterministic(rng):
    v, f = meshes.torus(0.6, 0.25)
    pts = _queries(rng, v, f, n_near=500, n_space=500)
    a, _ = signed_distance(v, f, pts)
    b, _ = signed_distance(v, f, pts)
    assert np.array_equal(a, b)


def test_doubly_covered_mesh_falls_back_to_parity(rng):
    v, f = meshes.nested_spheres(0.8, 0.4, subdiv=3)             # both outward: consistent winding, wrong pseudo sign
    pts = _queries(rng, v, f, n_near=2000, n_space=500)
    values, info = signed_distance(v, f, pts)
    assert info["pseudo_normal_sign"] is False
    exact = signed_distance_naive(v, f, pts)
    assert np.mean(np.sign(values) == np.sign(exact)) >= 0.999


def test_far_signs_come_from_surface_free_regions(rng):
    """Far points take their sign from a certified surface-free grid region (one ray test per region):
    the inside of a torus and its outside are separate regions, and every point's sign is right."""
    major, minor = 0.6, 0.25
    v, f = meshes.torus(major, minor, n_major=64, n_minor=32)
    field = MeshDistance(v, f, domain=(np.full(3, -1.1), np.full(3, 1.1)), resolution=48)
    pts = rng.uniform(-1.1, 1.1, (4000, 3))
    analytic = np.hypot(np.hypot(pts[:, 0], pts[:, 1]) - major, pts[:, 2]) - minor
    resolved, inside = field.region_inside(pts)
    assert field.n_regions >= 2 and resolved.mean() > 0.5
    clear = np.abs(analytic) > 5e-3                     # the mesh is within ~1.5e-3 of the analytic torus
    assert np.array_equal(inside[resolved & clear], analytic[resolved & clear] < 0)
    values, info = field.signed_distance(pts)
    assert info["n_region_sign"] > 0
    assert np.array_equal(values[clear] < 0, analytic[clear] < 0)


def test_feature_transform_matches_scipy():
    from scipy import ndimage
    from curation.sampling.sdf import feature_transform
    rng = np.random.default_rng(4)
    for shape, p in (((7, 5, 9), 0.05), ((40, 33, 21), 0.01), ((48, 48, 48), 0.0005), ((12, 12, 12), 1.0)):
        marked = rng.random(shape) < p
        marked.flat[rng.integers(marked.size)] = True
        sq, nearest = feature_transform(marked)
        assert np.array_equal(sq, (ndimage.distance_transform_edt(~marked) ** 2).round().ravel())
        here = np.stack(np.unravel_index(np.arange(marked.size), shape), 1)
        there = np.stack(np.unravel_index(nearest, shape), 1)
        assert marked.ravel()[nearest].all() and np.array_equal(((here - there) ** 2).sum(1), sq)


@pytest.mark.parametrize("resolution", [24, 48, 96])
def test_far_field_bound_holds_and_is_within_the_documented_worst_case(rng, resolution):
    """Property: on random points around several shapes, every far value overestimates |d| by at
    most the reported bound, which is at most 2*sqrt(3)*h + h/sqrt(3); signs and the band are exact."""
    shapes = [meshes.box(extents=(1.6, 1.2, 1.0)), meshes.icosphere(3, radius=0.7),
              meshes.torus(0.6, 0.25, n_major=48, n_minor=24)]
    for v, f in shapes:
        pts = _queries(rng, v, f, n_near=1500, n_space=1500)
        values, info = signed_distance(v, f, pts, resolution=resolution)
        exact = signed_distance_naive(v, f, pts)
        near = np.abs(exact) <= BAND
        assert np.abs(values[near] - exact[near]).max() <= 1e-5
        over = np.abs(values[~near]) - np.abs(exact[~near])
        assert over.min() >= -1e-5 and over.max() <= info["far_bound_max"] + 1e-5
        h = info["grid_step"]
        assert info["far_bound_max"] <= 2 * math.sqrt(3) * h + h / math.sqrt(3) + 1e-6
        clear = np.abs(exact) > 1e-4
        assert np.mean(np.sign(values[clear]) == np.sign(exact[clear])) >= 0.999
