"""Tests of curation.sampling.sample: schema keys, counts, surface/normal/SDF invariants, determinism."""

import numpy as np
import pytest

from curation.errors import Reject
from curation.sampling.sample import SampleConfig, occupied_voxels, sample_object, sample_surface
from curation.sampling.sdf import signed_distance_naive
from schemas.samples import SDF_SETS, SURFACE, sdf_columns
from tests import meshes

SMALL = SampleConfig(n_surface_uniform=3000, n_surface_curvature=2000, n_near_uniform=4000,
                     n_near_curvature=3000, n_space=4000, sdf_grid_resolution=64)
KEYS = {*SURFACE, "n_surface_uniform", "n_occupied_voxels_128", *(c for s in SDF_SETS for c in sdf_columns(s))}


@pytest.fixture(scope="module")
def sphere():
    return meshes.icosphere(4, radius=0.8)


@pytest.fixture(scope="module")
def sphere_samples(sphere):
    return sample_object(*sphere, SMALL, seed=7)


def test_keys_counts_dtypes(sphere_samples):
    s, metrics = sphere_samples
    assert set(s) == KEYS
    assert s["surface_points"].shape == (5000, 3) and s["surface_points"].dtype == np.float32
    assert s["surface_normals"].shape == (5000, 3) and s["surface_normals"].dtype == np.float32
    assert s["n_surface_uniform"] == 3000
    for name, n in (("near_uniform", 4000), ("near_curvature", 3000), ("space", 4000)):
        p, v = sdf_columns(name)
        assert s[p].shape == (n, 3) and s[p].dtype == np.float32
        assert s[v].shape == (n,) and s[v].dtype == np.float32
    assert metrics["sdf_n_points"] == 11000 and not metrics["inverted_winding"]


def test_surface_points_on_surface_and_normals_outward(sphere, sphere_samples):
    s, _ = sphere_samples
    d = signed_distance_naive(*sphere, s["surface_points"])
    assert np.abs(d).max() <= 1e-5
    n = s["surface_normals"].astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    assert np.all(np.einsum("ij,ij->i", n, s["surface_points"]) > 0)      # sphere: outward = away from 0


def test_inverted_winding_still_gives_outward_normals_and_negative_inside():
    v, f = meshes.flipped(meshes.icosphere(3, radius=0.8))
    s, m = sample_object(v, f, SMALL, seed=1)
    assert m["inverted_winding"]
    assert np.all(np.einsum("ij,ij->i", s["surface_normals"], s["surface_points"]) > 0)
    r = np.linalg.norm(s["sdf_space_points"], axis=1)
    assert np.all(s["sdf_space_values"][r < 0.7] < 0) and np.all(s["sdf_space_values"][r > 0.9] > 0)


def test_sdf_values_sign_and_exact_band(sphere, sphere_samples):
    s, _ = sphere_samples
    for name in SDF_SETS:
        p, v = sdf_columns(name)
        analytic = np.linalg.norm(s[p].astype(np.float64), axis=1) - 0.8
        clear = np.abs(analytic) > 2e-3
        assert np.mean(np.sign(s[v][clear]) == np.sign(analytic[clear])) >= 0.999
        exact = signed_distance_naive(*sphere, s[p])
        near = np.abs(exact) <= 0.05
        assert np.abs(s[v][near] - exact[near]).max() <= 1e-4


def test_near_sets_follow_their_sigmas(sphere_samples):
    s, _ = sphere_samples
    d = np.abs(s["sdf_near_uniform_values"])
    assert np.median(d[:2000]) < 0.01 < np.median(d[2000:])            # sigma 0.005 then 0.05
    assert d.max() <= 0.25 * np.sqrt(3) + 1e-6                          # offsets clipped per axis
    dc = np.abs(s["sdf_near_curvature_values"])
    groups = [np.median(g) for g in np.split(dc, 6)]
    assert groups == sorted(groups)                                     # sigma 0.001 ... 0.04
    assert np.abs(s["sdf_space_points"]).max() <= 1.05


def test_curvature_points_concentrate_at_creases():
    v, f = meshes.box(extents=(1.6, 1.6, 1.6))
    for _ in range(4):
        v, f = meshes._subdivide(v, f)                                # 3072 faces, flat except the 12 edges
    s, _ = sample_object(v, f, SMALL, seed=3)
    pts = s["surface_points"]
    near_edge = (np.sum(np.abs(pts) > 0.8 - 0.06, axis=1) >= 2)
    uniform, curv = near_edge[:3000].mean(), near_edge[3000:].mean()
    assert curv > 3 * uniform


def test_flat_faced_mesh_and_determinism():
    v, f = meshes.box(extents=(1.8, 1.0, 0.6))                         # 12 faces: curvature everywhere equal
    a, _ = sample_object(v, f, SMALL, seed=5)
    b, _ = sample_object(v, f, SMALL, seed=5)
    c, _ = sample_object(v, f, SMALL, seed=6)
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    assert not np.array_equal(a["surface_points"], c["surface_points"])
    assert not np.array_equal(a["sdf_space_values"], c["sdf_space_values"])


def test_occupied_voxels_counts_unique_cells():
    pts = np.array([[-1.0, -1.0, -1.0], [-0.999, -0.999, -0.999], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]], np.float32)
    assert occupied_voxels(pts) == 3
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, (1000, 3))
    cells = {tuple(c) for c in np.floor((q + 1) / 2 * 128).astype(int)}
    assert occupied_voxels(q) == len(cells)


def test_rejects_no_area_and_broken_sign():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    with pytest.raises(Reject) as err:
        sample_object(v, np.array([[0, 1, 2]]), SMALL, seed=0)
    assert err.value.code == "sample.failed"
    v, f = meshes.nested_spheres(0.9, 0.45, subdiv=3)                  # both outward: volume != parity
    with pytest.raises(Reject) as err:
        sample_object(v, f, SampleConfig(n_surface_uniform=100, n_surface_curvature=100, n_near_uniform=100,
                                         n_near_curvature=60, n_space=20000, sdf_grid_resolution=32), seed=0)
    assert "sign" in err.value.detail


def test_sample_surface_is_area_uniform_on_the_faces_and_seeded():
    v, f = meshes.box((2.0, 1.0, 1.0))
    f = np.concatenate([f, [[0, 0, 1]]])                         # a zero-area face: never drawn
    p, n, face = sample_surface(v, f, 20000, 3)
    assert p.dtype == n.dtype == np.float64 and p.shape == n.shape == (20000, 3)
    assert face.max() < len(f) - 1
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    a, b, c = (v[f[face, k]] for k in range(3))
    np.testing.assert_allclose(np.einsum("ij,ij->i", p - a, np.cross(b - a, c - a)), 0.0, atol=1e-9)  # on its face
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    share = np.bincount(face, minlength=len(f)) / len(face)
    np.testing.assert_allclose(share, area / area.sum(), atol=0.01)
    again = sample_surface(v, f, 20000, np.random.default_rng(3))       # an int seed is default_rng(seed)
    assert all(np.array_equal(x, y) for x, y in zip((p, n, face), again))
    with pytest.raises(Reject):
        sample_surface(v, f[-1:], 10, 0)
