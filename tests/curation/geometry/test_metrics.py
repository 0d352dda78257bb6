"""Tests of curation.geometry.metrics: topology counts, area/volume, Chamfer/F-score."""

import numpy as np
import pytest
import trimesh

from curation.geometry.metrics import chamfer_fscore, mesh_stats, normal_consistency


def test_closed_shapes_match_trimesh():
    for mesh in (trimesh.creation.icosphere(3), trimesh.creation.box(), trimesh.creation.torus(1.0, 0.3)):
        s = mesh_stats(mesh.vertices, mesh.faces)
        assert s["is_watertight"] and s["is_manifold"] and s["is_winding_consistent"]
        assert s["n_components"] == 1 and s["n_boundary_edges"] == 0 and s["n_nonmanifold_edges"] == 0
        assert s["area"] == pytest.approx(mesh.area) and s["volume"] == pytest.approx(mesh.volume)


def test_open_and_inverted():
    mesh = trimesh.creation.icosphere(2)
    s = mesh_stats(mesh.vertices, mesh.faces[:-1])
    assert not s["is_watertight"] and s["n_boundary_edges"] == 3
    s = mesh_stats(mesh.vertices, mesh.faces[:, ::-1])
    assert s["volume"] == pytest.approx(-mesh.volume)
    flipped = mesh.faces.copy()
    flipped[:5] = flipped[:5, ::-1]
    assert not mesh_stats(mesh.vertices, flipped)["is_winding_consistent"]


def test_nonmanifold_edge_and_vertex():
    # three triangles on one edge
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float)
    s = mesh_stats(v, np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]]))
    assert s["n_nonmanifold_edges"] == 1 and not s["is_manifold"]
    # two boxes touching at one corner: watertight by edges, but not vertex-manifold
    b2 = trimesh.creation.box()
    b2.apply_translation([1, 1, 1])
    both = trimesh.util.concatenate([trimesh.creation.box(), b2])
    both.merge_vertices()
    s = mesh_stats(both.vertices, both.faces)
    assert s["is_edge_manifold"] and not s["is_vertex_manifold"] and s["n_components"] == 2


def test_chamfer_fscore():
    rng = np.random.default_rng(0)
    a = rng.random((500, 3))
    same = chamfer_fscore(a, a)
    assert same["chamfer_l1"] == 0.0 and same["fscore@0.005"] == 1.0
    shifted = chamfer_fscore(a, a + [0.02, 0, 0])
    assert shifted["chamfer_l1"] <= 0.02 + 1e-12 and shifted["fscore@0.005"] < 1.0
    nc = normal_consistency(a, np.tile([0, 0, 1.0], (500, 1)), a, np.tile([0, 0, -1.0], (500, 1)))
    assert nc["normal_consistency"] == pytest.approx(1.0) and nc["normal_consistency_signed"] == pytest.approx(-1.0)
