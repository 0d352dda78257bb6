"""The large-mesh path of MeshDistance (Embree closest point instead of the compiled tree) gives the same SDF."""

import numpy as np

from curation.sampling.sdf import MeshDistance
from tests import meshes


def test_embree_path_matches_the_tree_path_and_the_analytic_sphere():
    v, f = meshes.icosphere(4, radius=0.8)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(20000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pts = dirs * rng.uniform(0.5, 1.1, (20000, 1))
    tree = MeshDistance(v, f, domain=(np.full(3, -1.2), np.full(3, 1.2)))
    embree = MeshDistance(v, f, domain=(np.full(3, -1.2), np.full(3, 1.2)), tree_max_faces=0)
    assert tree.bvh is not None and embree.bvh is None
    a, info_a = tree.signed_distance(pts)
    b, info_b = embree.signed_distance(pts)
    assert np.mean(np.sign(a) == np.sign(b)) >= 0.999
    band = np.abs(b) <= 0.05
    assert band.sum() > 1000
    np.testing.assert_allclose(a[band], b[band], atol=1e-5)
    analytic = np.linalg.norm(pts, axis=1) - 0.8  # the icosphere is inscribed: chord error ~ 1e-3
    assert np.mean(np.sign(b[np.abs(analytic) > 0.01]) == np.sign(analytic[np.abs(analytic) > 0.01])) >= 0.999
    # beyond the band both use the same grid estimate, or the large-mesh path's exact distance (never larger)
    assert np.all(np.abs(b[~band]) <= np.abs(a[~band]) + 1e-6) and np.all(np.sign(a[~band]) == np.sign(b[~band]))
