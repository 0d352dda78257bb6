"""Tests of curation.repair.watertight on generated broken meshes, at small resolutions (128-256).

Every output must be watertight, 2-manifold, consistently wound and outward (positive volume);
each case then asserts its own property (sealed, not hollowed, thickened, parts kept, inner
shell removed, orientation-blind, thin plate kept).
"""

import numpy as np
import pytest

from curation.config import load_config
from curation.errors import Reject
from curation.geometry.metrics import mesh_stats
from curation.repair.watertight import RepairConfig, make_watertight
from tests import meshes as M


def _fit(v: np.ndarray, half: float = 0.9, center=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Scale so the longest half-extent is ``half`` and move the box centre to ``center``."""
    c = (v.max(0) + v.min(0)) / 2
    s = (v.max(0) - v.min(0)).max() / 2
    return (v - c) / s * half + np.asarray(center)


def _repair(v, f, res=128, **kw):
    ov, of, m = make_watertight(v, f, RepairConfig(resolution=res, quality_metrics=False, **kw))
    st = mesh_stats(ov, of)
    assert st["is_watertight"] and st["is_manifold"] and st["is_winding_consistent"], st
    assert st["volume"] > 0, "output must be oriented outward"
    assert m["is_watertight"] and m["faces_out"] == len(of)
    return ov, of, m, st


def test_closed_sphere_not_bloated():
    v, f = M.icosphere(4)
    v = v * 0.8
    ov, of, m, st = _repair(v, f, res=128)
    voxel = 2 / 128
    r = np.linalg.norm(ov, axis=1)
    assert np.abs(r - 0.8).max() < 0.5 * voxel          # within half a voxel of the input surface
    assert st["n_components"] == 1
    assert st["volume"] == pytest.approx(M.signed_volume(v, f), rel=0.01)


def test_small_hole_sealed_wide_opening_stays_open():
    res = 128
    voxel = 2 / res
    v, f = M.cube_missing_face()
    small = _fit(v, half=4 * voxel)                        # 8-voxel cube: its missing face is an 8-voxel hole
    _, _, _, st = _repair(small, f, res=res, max_hole_voxels=8)
    assert st["volume"] == pytest.approx((8 * voxel) ** 3, rel=0.25)   # sealed: the cube's volume
    _, _, _, st_open = _repair(small, f, res=res, max_hole_voxels=2)
    assert st_open["volume"] < 0.6 * (8 * voxel) ** 3        # hole wider than the limit: not filled
    big = _fit(v, half=0.8)                                  # a cup: 100-voxel mouth stays open
    _, _, _, st_cup = _repair(big, f, res=res)
    assert st_cup["volume"] < 0.1 * 1.6 ** 3


def test_crack_three_voxels_sealed_not_hollowed():
    res = 128
    width = 3 * 2 / res / 0.9                                # 3 voxels once scaled to radius 0.9
    v, f = M.sphere_with_crack(width=width)
    v = v * 0.9
    closed_v, closed_f = M.uv_sphere(24, 48)
    _, _, _, st = _repair(v, f, res=res)
    assert st["n_components"] == 1
    assert st["volume"] == pytest.approx(M.signed_volume(closed_v * 0.9, closed_f), rel=0.03)


def test_open_plane_thickened_to_thin_solid():
    res = 128
    voxel = 2 / res
    v, f = M.open_plane(n=8, size=2.0)
    v = v * 0.9 + np.array([0.0, 0.3 * voxel, 0.0])          # off the lattice planes
    _, _, _, st = _repair(v, f, res=res)
    thickness = st["volume"] / 1.8 ** 2
    assert st["n_components"] == 1
    assert 0.3 * voxel < thickness < 2.0 * voxel


def test_two_disjoint_spheres_both_kept():
    v, f = M.two_spheres(separation=3.0)
    v = _fit(v, 0.9)
    _, _, _, st = _repair(v, f, res=128)
    assert st["n_components"] == 2
    assert st["volume"] == pytest.approx(M.signed_volume(v, f), rel=0.02)


def test_inner_sphere_removed():
    v, f = M.nested_spheres(1.0, 0.5)
    v = v * 0.9
    _, _, _, st = _repair(v, f, res=128)
    outer_v, outer_f = M.icosphere(2, 0.9)
    assert st["n_components"] == 1
    assert st["volume"] == pytest.approx(M.signed_volume(outer_v, outer_f), rel=0.02)


def test_inverted_normals_give_the_same_output():
    v, f = M.icosphere(3)
    v = v * 0.85
    a_v, a_f, _, _ = _repair(v, f, res=128)
    b_v, b_f, _, _ = _repair(*M.flipped((v, f)), res=128)
    assert np.array_equal(a_v, b_v) and np.array_equal(a_f, b_f)
    soup_v, soup_f = M.soup((v, f))                            # unshared vertices: same surface too
    c_v, c_f, _, _ = _repair(soup_v, soup_f, res=128)
    assert np.allclose(c_v, a_v) and np.array_equal(c_f, a_f)


def test_plate_thinner_than_a_voxel_kept_as_solid():
    res = 128
    voxel = 2 / res
    v, f = M.thin_plate(thickness=0.3 * voxel / 1.6, size=1.0)
    v = v * 1.6 + np.array([0.0, 0.4 * voxel, 0.0])
    _, _, _, st = _repair(v, f, res=res)
    assert st["n_components"] == 1
    assert st["area"] == pytest.approx(2 * 1.6 ** 2, rel=0.1)
    assert 0 < st["volume"] < 2.5 * voxel * 1.6 ** 2


def test_resolution_256_and_config_override():
    cfg = load_config(None, ["repair.resolution=512", "repair.max_hole_voxels=4"])
    assert cfg.repair.resolution == 512 and cfg.repair.max_hole_voxels == 4
    v, f = M.torus(0.6, 0.2)
    _, _, m, st = _repair(v, f, res=256)
    assert st["n_components"] == 1 and m["n_band_bricks"] > 0
    assert st["volume"] == pytest.approx(M.signed_volume(v, f), rel=0.02)


def test_metrics_and_rejects():
    v, f = M.icosphere(2)
    v = v * 0.9
    _, _, m = make_watertight(v, f, RepairConfig(resolution=64, metric_points=5000))
    for key in ("chamfer_l1", "fscore@0.005", "fscore@0.01", "normal_consistency", "components_in",
                "components_out", "faces_in", "faces_out", "volume", "seconds_voxelize", "seconds_surface",
                "peak_rss_mb", "is_manifold"):
        assert key in m, key
    assert m["fscore@0.01"] > 0.99 and m["components_in"] == 1
    with pytest.raises(Reject) as exc:
        make_watertight(np.zeros((3, 3)), np.zeros((0, 3), np.int64), RepairConfig(resolution=64))
    assert exc.value.code == "repair.failed"
    with pytest.raises(ValueError):
        make_watertight(v * 3, f, RepairConfig(resolution=64))
    with pytest.raises(ValueError):
        make_watertight(v, f, RepairConfig(resolution=64, max_hole_voxels=20))


def test_fast_check_agrees_with_mesh_stats():
    from curation.repair.check import check_topology

    v, f = M.icosphere(2)
    holed = M.with_holes((v, f), n_holes=1)
    for mesh in ((v, f), M.two_spheres(), holed, M.flipped((v, f))):
        a, b = check_topology(*mesh), mesh_stats(*mesh)
        assert a["is_watertight"] == b["is_watertight"]
        assert a["is_manifold"] == (b["is_manifold"] and b["is_winding_consistent"])
        if a["is_watertight"]:
            assert a["n_components"] == b["n_components"] and a["volume"] == pytest.approx(b["volume"])


def test_crossing_budget_lowers_the_resolution():
    v, f = M.icosphere(3)
    v = v * 0.9
    _, _, full, _ = _repair(v, f, res=256)
    ov, of, m, st = _repair(v, f, res=256, max_crossings=full["n_crossings"] // 3)
    assert m["resolution_requested"] == 256 and m["resolution"] < 256 * 0.6
    assert m["n_crossings"] <= full["n_crossings"] // 3
    assert st["volume"] == pytest.approx(M.signed_volume(v, f), rel=0.03)


def test_a_surface_over_its_face_bound_is_made_again_at_a_lower_resolution():
    v, f = M.torus(0.6, 0.25, 48, 24)
    _, _, full, _ = _repair(v, f, res=256, max_faces=0, max_error=0.0)
    limit = full["faces_marching_cubes"] // 3
    ov, of, m, st = _repair(v, f, res=256, max_surface_faces=limit, max_faces=0, max_error=0.0)
    assert m["surface_retry"] and m["faces_first_surface"] > limit and m["resolution"] < 256 * 0.6
    assert m["faces_marching_cubes"] <= limit and len(of) <= limit
    assert st["is_watertight"] and st["is_manifold"] and st["n_vertices"] - st["n_faces"] // 2 == 0   # genus 1
    assert st["volume"] == pytest.approx(M.signed_volume(v, f), rel=0.03)
    _, _, m0, _ = _repair(v, f, res=256, max_surface_faces=0, max_faces=0, max_error=0.0)
    assert not m0["surface_retry"] and m0["resolution"] == 256
