"""Tests of curation.repair.planar (flat boxes of the marching-cubes surface retriangulated from their borders).

Properties, each against the same repair with the pass off (``repair.flat_tolerance_voxels=0``):
the result is closed, 2-manifold and outward by the reference ``mesh_stats``, keeps its parts and
Euler characteristic, and lies within ``2 tol`` of the marching-cubes surface both ways (exact
point-to-triangle distances from Open3D, an independent oracle); flat shapes lose most of their
faces, a shape with no flat box keeps them all; a plate thinner than a voxel (two sheets in most
boxes) stays closed and within the bound.
"""

import numpy as np
import pytest

from curation.geometry.distance import surface_distance
from curation.geometry.metrics import mesh_stats
from curation.repair.watertight import RepairConfig, make_watertight
from curation.sampling.sample import sample_surface
from tests import meshes as M

RES = 160
TOL = RepairConfig().flat_tolerance_voxels


def _tilted(v, angles=(0.3, 0.5, 0.2)):
    """Rotate so no face is axis-aligned (a plane then crosses the lattice at every slope)."""
    a, b, c = angles
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return v @ (rz @ ry @ rx).T


def _shapes():
    box = M.box((1.1, 0.8, 0.6))
    tbox = (_tilted(box[0]), box[1])
    torus = M.torus(0.6, 0.25, 64, 32)
    sphere = M.icosphere(4, 0.8)
    plate = M.thin_plate(0.004, 1.2)                        # under a voxel (2 / RES = 0.0125) thick
    return {"box": box, "tilted_box": tbox, "torus": torus, "sphere": sphere,
            "tilted_plate": (_tilted(plate[0], (0.2, 0.4, 0.1)), plate[1])}


@pytest.fixture(scope="module")
def pairs():
    out = {}
    for name, (v, f) in _shapes().items():
        v = np.asarray(v, np.float64)
        v = v / np.abs(v).max() * 0.9
        cfg = dict(resolution=RES, max_faces=0, max_error=0.0, quality_metrics=False)
        off = make_watertight(v, f, RepairConfig(flat_tolerance_voxels=0.0, **cfg))
        on = make_watertight(v, f, RepairConfig(**cfg))
        out[name] = (off, on)
    return out


@pytest.mark.parametrize("name", ["box", "tilted_box", "torus", "sphere", "tilted_plate"])
def test_closed_manifold_outward_same_topology(pairs, name):
    (fv, ff, _), (bv, bf, bm) = pairs[name]
    a, b = mesh_stats(fv, ff), mesh_stats(bv, bf)
    assert b["is_watertight"] and b["is_manifold"] and b["is_winding_consistent"] and b["volume"] > 0
    assert b["n_components"] == a["n_components"]
    assert b["n_vertices"] - b["n_faces"] // 2 == a["n_vertices"] - a["n_faces"] // 2   # Euler characteristic
    assert bm["faces_out"] == len(bf) and bm["faces_marching_cubes"] == len(ff)


@pytest.mark.parametrize("name", ["box", "tilted_box", "torus", "sphere", "tilted_plate"])
def test_within_twice_the_tolerance_both_ways(pairs, name):
    (fv, ff, _), (bv, bf, _) = pairs[name]
    bound = 2 * TOL * 2.0 / RES * (1 + 1e-6)
    rng = np.random.default_rng(0)
    pa, _, _ = sample_surface(fv, ff, 20000, rng)
    pb, _, _ = sample_surface(bv, bf, 20000, rng)
    assert surface_distance(pa, bv, bf).max() <= bound
    assert surface_distance(pb, fv, ff).max() <= bound
    assert surface_distance(bv, fv, ff).max() <= bound       # the new centre vertices too
    assert abs(mesh_stats(bv, bf)["volume"] / mesh_stats(fv, ff)["volume"] - 1) < 1e-3


def test_flat_shapes_lose_most_faces_and_curved_ones_keep_theirs(pairs):
    ratio = {n: len(pairs[n][1][1]) / len(pairs[n][0][1]) for n in pairs}
    # at RES 160 a third of a box's faces lie in the bricks along its edges (two planes: left alone)
    assert ratio["box"] < 0.35 and ratio["tilted_box"] < 0.4
    assert ratio["sphere"] > 0.99 and ratio["torus"] > 0.99  # no 8^3 box of them is within TOL of a plane


def test_off_keeps_every_marching_cubes_triangle(pairs):
    (fv, ff, fm), _ = pairs["box"]
    assert fm["faces_marching_cubes"] == len(ff) and "flat_faces_after" not in fm


def test_config_range():
    with pytest.raises(ValueError, match="flat_tolerance_voxels"):
        make_watertight(*M.box(), RepairConfig(resolution=64, flat_tolerance_voxels=0.6))
