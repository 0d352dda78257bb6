"""Tests of curation.repair.simplify (the face budget after repair) and of sampling the budgeted mesh.

Properties: a budgeted repair is closed, 2-manifold and outward by the reference ``mesh_stats``,
keeps its parts and genus, stays within ``max_error`` of the un-budgeted repair by an independent
distance (Open3D, from every vertex of each mesh to the other's triangles); a capped mesh has at most
``max_faces``; a collapse that is refused is tried again, and what cannot be used comes back with the
reason (the bounded mesh when only the cap failed, the input when nothing held); the SDF sampled from the
budgeted mesh is within the data contract's 1e-4 of the un-budgeted repair's.
"""

import numpy as np
import pytest

from curation.geometry.metrics import mesh_stats
from curation.sampling.sample import SampleConfig, sample_object
from curation.geometry.distance import surface_distance
from curation.sampling.sdf import signed_distance_naive
from curation.repair.check import check_topology
from curation.repair.simplify import (PROTECT_COS, budget_faces, cut_pinches, feature_vertices, keep_largest_parts,
                                     remove_fins)
from curation.repair.watertight import RepairConfig, make_watertight
from schemas.samples import SDF_SETS, sdf_columns
from tests import meshes as M

from scipy.spatial import Delaunay

RES = 192
BOUND = RepairConfig().max_deviation_voxels * 2.0 / RES     # the default deviation guard at RES
ERR = 1e-3       # the error bound here: 0.1 voxel at RES (the default 1e-4 is 0.05 voxel at 1024; at RES a 1e-4
                 # bound leaves the marching-cubes surface almost whole: its corners are cut by ~5e-5 on this torus)


def _unsigned_distance(points, v, f):
    return surface_distance(points, v, f, n_threads=0)


@pytest.fixture(scope="module")
def torus_pair():
    """(un-budgeted repair, budgeted repair, budgeted metrics) of a torus at RES."""
    v, f = M.torus(0.6, 0.25, 48, 24)
    full = make_watertight(v, f, RepairConfig(resolution=RES, max_faces=0, max_error=0.0, quality_metrics=False))
    budget = make_watertight(v, f, RepairConfig(resolution=RES, max_error=ERR, quality_metrics=False))
    return full, budget


def test_budgeted_repair_is_closed_and_keeps_topology(torus_pair):
    (fv, ff, fm), (bv, bf, bm) = torus_pair
    assert bm["budget_budgeted"] and bm["budget_error_bounded"] and bm["budget_fallback"] == ""
    assert len(bf) < len(ff) / 2 and len(ff) == bm["budget_faces_before"]
    st, full = mesh_stats(bv, bf), mesh_stats(fv, ff)
    assert st["is_watertight"] and st["is_manifold"] and st["is_winding_consistent"] and st["volume"] > 0
    assert st["n_components"] == full["n_components"] == 1
    assert st["n_vertices"] - st["n_faces"] // 2 == full["n_vertices"] - full["n_faces"] // 2 == 0   # genus 1
    assert st["volume"] == pytest.approx(full["volume"], rel=1e-3)
    assert bm["faces_out"] == len(bf) and bm["is_watertight"] and bm["is_manifold"]


def test_budgeted_repair_within_its_error_bound(torus_pair):
    (fv, ff, _), (bv, bf, bm) = torus_pair
    d_full = _unsigned_distance(fv, bv, bf)           # every vertex of the un-budgeted mesh
    d_back = _unsigned_distance(bv, fv, ff)           # every vertex of the budgeted one
    assert max(d_full.max(), d_back.max()) <= ERR
    assert bm["budget_deviation_max"] <= ERR


def test_a_tighter_bound_keeps_more_faces_and_stays_within_it(torus_pair):
    (fv, ff, _), (bv, bf, _) = torus_pair
    tv, tf, m = budget_faces(fv, ff, 0, ERR / 10, BOUND)
    assert m["error_bounded"] and len(bf) < len(tf) < len(ff)
    assert max(_unsigned_distance(fv, tv, tf).max(), _unsigned_distance(tv, fv, ff).max()) <= ERR / 10


def test_no_budget_when_off():
    v, f = M.icosphere(3, radius=0.8)
    for max_faces in (0, 10**9):
        ov, of, m = budget_faces(v, f, max_faces, 0.0, BOUND)
        assert ov is v and np.array_equal(of, f) and not m["budgeted"] and m["fallback"] == ""


def test_the_cap_goes_past_the_bound(torus_pair):
    (fv, ff, _), (_, bf, _) = torus_pair
    cap = len(bf) // 4
    cv, cf, m = budget_faces(fv, ff, cap, ERR, BOUND)
    assert m["budgeted"] and not m["error_bounded"] and m["fallback"] == ""
    assert len(cf) <= cap < len(bf) == m["faces_bounded"]
    st = mesh_stats(cv, cf)
    assert st["is_watertight"] and st["is_manifold"] and st["n_vertices"] - st["n_faces"] // 2 == 0
    assert m["deviation_max"] <= BOUND and _unsigned_distance(fv, cv, cf).max() > ERR   # the bound is given up


def test_deviation_over_the_guard_falls_back_to_the_input(torus_pair):
    (fv, ff, _), _ = torus_pair
    ov, of, m = budget_faces(fv, ff, 2000, ERR, 1e-9)
    assert ov is fv and np.array_equal(of, ff)
    assert not m["budgeted"] and m["fallback"] == "deviation" and m["deviation_max"] > 1e-9


def _patched(monkeypatch, change):
    """simplify._collapse with its result passed through change(call index, alpha, vertices, faces)."""
    from curation.repair import simplify

    real, calls = simplify._collapse, []

    def collapse(v, f, target, alpha, growth, passes, protect=None):
        calls.append((target, alpha, growth))
        p, t = real(v, f, target, alpha, growth, passes, protect)
        return change(len(calls) - 1, np.asarray(p, np.float64), np.asarray(t, np.int64))
    monkeypatch.setattr(simplify, "_collapse", collapse)
    return calls


def test_broken_simplification_falls_back(torus_pair, monkeypatch):
    """A simplifier result that is not closed (a face lost) is not used: the input comes back."""
    (fv, ff, _), _ = torus_pair
    calls = _patched(monkeypatch, lambda i, p, t: (p, t[1:]))
    ov, of, m = budget_faces(fv, ff, 5000, ERR, BOUND)
    assert ov is fv and np.array_equal(of, ff) and m["fallback"] == "topology"
    assert m["protected_vertices"] > 0 and m["attempts"] == len(calls) == 3 + 2   # bounded: 2 cut, 1 whole; 2 capped
    v, f, rm = make_watertight(*M.torus(0.6, 0.25, 48, 24), RepairConfig(resolution=RES, max_error=ERR,
                                                                         quality_metrics=False))
    assert not rm["budget_budgeted"] and rm["budget_fallback"] == "topology" and len(f) == len(ff)
    assert mesh_stats(v, f)["is_watertight"]


def test_a_refused_bounded_collapse_is_tried_again_at_half_the_error(torus_pair, monkeypatch):
    (fv, ff, _), _ = torus_pair
    calls = _patched(monkeypatch, lambda i, p, t: (p, t[1:]) if i == 0 else (p, t))
    ov, of, m = budget_faces(fv, ff, 0, ERR, BOUND)
    assert m["budgeted"] and m["error_bounded"] and m["attempts"] == 2
    assert calls[1][1] == pytest.approx(calls[0][1] / 4)              # alpha = error ** 2
    assert mesh_stats(ov, of)["is_manifold"] and _unsigned_distance(fv, ov, of).max() <= ERR / 2


def test_a_refused_cap_keeps_the_bounded_mesh(torus_pair, monkeypatch):
    (fv, ff, _), (bv, bf, _) = torus_pair
    cap = len(bf) // 4
    _patched(monkeypatch, lambda i, p, t: (p, t) if i == 0 else (p, t[1:]))   # every cap collapse broken
    ov, of, m = budget_faces(fv, ff, cap, ERR, BOUND)
    assert m["budgeted"] and m["error_bounded"] and m["fallback"] == "cap_topology" and m["attempts"] == 3
    assert len(of) == m["faces_bounded"] > cap and mesh_stats(ov, of)["is_manifold"]


def test_remove_fins_drops_opposite_pairs_only():
    v, f = M.icosphere(1)
    a, b = f[0, 0], f[0, 1]
    c = len(v)                                        # a new vertex on a fin hanging off edge (a, b)
    fin = np.array([[a, b, c], [b, a, c]])
    out, n = remove_fins(np.concatenate([f, fin]))
    assert n == 1 and np.array_equal(out, f)
    same = np.array([[a, b, c], [b, c, a]])           # the same winding twice: not a fin, kept
    out, n = remove_fins(np.concatenate([f, same]))
    assert n == 0 and len(out) == len(f) + 2


def test_sdf_of_budgeted_mesh_matches_the_unbudgeted_repair(torus_pair):
    """Sampled from the budgeted mesh, the SDF is exact for it (the contract), within the bound of the full
    repair's, and of the same sign wherever the point is farther from the full repair than the bound."""
    (fv, ff, _), (bv, bf, bm) = torus_pair
    cfg = SampleConfig(n_surface_uniform=2000, n_surface_curvature=2000, n_near_uniform=6000,
                       n_near_curvature=6000, n_space=4000, sdf_grid_resolution=64)
    s, _ = sample_object(bv, bf, cfg, seed=3)
    for name in SDF_SETS:
        p, val = sdf_columns(name)
        own = signed_distance_naive(bv, bf, s[p])
        full = signed_distance_naive(fv, ff, s[p])
        assert np.abs(s[val] - own)[np.abs(own) <= 0.05].max() <= 1e-4  # the contract, for the stored mesh
        near = (np.abs(full) <= 0.05) & (np.abs(own) <= 0.05)
        assert np.abs(s[val][near] - full[near]).max() <= ERR           # and within the bound of the full repair's
        clear = np.abs(full) > ERR                                      # farther than the surfaces can be apart
        assert np.array_equal(np.sign(s[val][clear]), np.sign(full[clear]))


def _merged(*meshes):
    """One mesh of several, vertices at the same position merged (so the parts touch where they meet)."""
    v = np.concatenate([m[0] for m in meshes])
    off = np.cumsum([0] + [len(m[0]) for m in meshes[:-1]])
    f = np.concatenate([np.asarray(m[1]) + o for m, o in zip(meshes, off)])
    uv, inv = np.unique(np.round(v, 9), axis=0, return_inverse=True)
    return uv, inv.reshape(-1)[f]


@pytest.mark.parametrize("touch", ["edge", "vertex"])
def test_cut_pinches_separates_two_boxes_that_touch(touch):
    other = (1.0, 1.0, 0.0) if touch == "edge" else (1.0, 1.0, 1.0)
    v, f = _merged(M.box(center=(0, 0, 0)), M.box(center=other))
    st = mesh_stats(v, f)
    assert not st["is_manifold"] and st["n_boundary_edges"] == 0
    results = [cut_pinches(v, f, turn) for turn in (1, -1)]
    split = [r for r in results if r is not None and mesh_stats(r[0], r[1])["is_manifold"]]
    assert split, "one of the two pairings cuts the boxes apart"
    cv, cf, n = split[0]
    cs = mesh_stats(cv, cf)
    assert cs["is_watertight"] and cs["is_winding_consistent"] and cs["n_components"] == 2 and n >= 1
    assert len(cf) == len(f) and cs["volume"] == pytest.approx(st["volume"])
    assert np.allclose(cv[cf], v[f])                 # every face where it was


def test_cut_pinches_leaves_a_manifold_mesh_alone():
    v, f = M.torus(0.6, 0.25, 24, 12)
    cv, cf, n = cut_pinches(v, f)
    assert n == 0 and len(cv) == len(v) and np.allclose(cv[cf], np.asarray(v)[f])


def test_keep_largest_parts_drops_only_a_negligible_piece():
    big, small = M.icosphere(2, 0.8), M.icosphere(1, 0.001, center=(0.9, 0, 0))
    v, f = _merged(big, small)
    kv, kf = keep_largest_parts(v, f, 1)
    assert len(kf) == len(big[1]) and mesh_stats(kv, kf)["n_components"] == 1
    v2, f2 = _merged(big, M.icosphere(1, 0.3, center=(0.9, 0, 0)))
    kv, kf = keep_largest_parts(v2, f2, 1)             # 14% of the area: not dropped
    assert len(kf) == len(f2)


def test_a_pinch_left_by_the_collapse_is_cut_off_in_the_same_attempt(torus_pair, monkeypatch):
    """The simplifier's result gets a tiny tetrahedron glued on along one of its edges (an edge with four faces,
    as collapse leaves when it presses a thin part flat): it is cut off and the budget holds at the first try."""
    (fv, ff, _), _ = torus_pair

    def pinched(call, p, t):
        i, j = t[0, 0], t[0, 1]
        e = p[j] - p[i]
        n = np.cross(p[t[0, 1]] - p[t[0, 0]], p[t[0, 2]] - p[t[0, 0]])
        n /= np.linalg.norm(n)
        s = np.cross(e, n) / np.linalg.norm(e)
        m, h = 0.5 * (p[i] + p[j]), 0.05 * np.linalg.norm(e)
        c, d = len(p), len(p) + 1
        p = np.concatenate([p, [m + h * n + h * s, m + h * n - h * s]])
        tet = np.array([[i, j, c], [j, i, d], [i, c, d], [j, d, c]])
        centre = p[[i, j, c, d]].mean(0)
        for r in tet:                                  # outward
            if np.dot(np.cross(p[r[1]] - p[r[0]], p[r[2]] - p[r[0]]), p[r].mean(0) - centre) < 0:
                r[[1, 2]] = r[[2, 1]]
        return p, np.concatenate([t, tet])
    _patched(monkeypatch, pinched)
    ov, of, m = budget_faces(fv, ff, 0, ERR, BOUND)
    assert m["budgeted"] and m["error_bounded"] and m["attempts"] == 1 and m["pinches_cut"] >= 1
    st = mesh_stats(ov, of)
    assert st["is_manifold"] and st["n_components"] == 1


def _fin_slab(w: float, height: float = 2e-3, length: float = 4e-3, h: float = 0.01, half: float = 0.3):
    """A closed slab (top at z=0, bottom at z=-0.2) whose top carries one fin: a tip ``height`` over a thin diamond
    2w wide and 2 length long. Returns (vertices, faces, index of the tip)."""
    g = np.arange(-half, half + 1e-9, h)
    pts = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    pts = np.r_[pts[np.max(np.abs(pts), 1) > 1.5 * h], [[0, 0], [0, w], [0, -w], [length, 0], [-length, 0]]]
    tri = Delaunay(pts).simplices
    n, tip = len(pts), len(pts) - 5
    top = np.c_[pts, np.zeros(n)]
    top[tip, 2] = height
    a, b, c = top[tri[:, 0]], top[tri[:, 1]], top[tri[:, 2]]
    down = np.cross(b - a, c - a)[:, 2] < 0
    tri[down] = tri[down][:, [0, 2, 1]]
    rim = np.flatnonzero(np.isclose(np.max(np.abs(pts), 1), half))
    rim = rim[np.argsort(np.arctan2(pts[rim, 1], pts[rim, 0]))]
    nxt = np.roll(rim, -1)
    side = np.r_[np.c_[rim, rim + n, nxt], np.c_[nxt, rim + n, nxt + n]]
    v = np.r_[top, np.c_[pts, np.full(n, -0.2)]]
    return v, np.r_[tri, tri[:, [0, 2, 1]] + n, side].astype(np.int64), tip


def test_feature_vertices_are_a_boxs_edges_and_corners_and_no_point_of_a_sphere():
    v, f = M.subdivide(*M.subdivide(*M.box((1.0, 0.6, 0.4))))
    on_edge = (np.isclose(np.abs(v), np.array([0.5, 0.3, 0.2])).sum(1) >= 2)     # the oracle: the box's coordinates
    got = np.zeros(len(v), bool)
    got[feature_vertices(v, f)] = True
    assert on_edge.any() and (~on_edge).any() and np.array_equal(got, on_edge)
    assert len(feature_vertices(*M.icosphere(5, radius=0.8))) == 0


def test_a_thin_fin_keeps_its_tip_and_without_protection_its_shaved_tip_is_measured():
    """Quadrics bound the distance to the merged faces' planes; a fin 8e-5 thick has two nearly parallel sides,
    so a collapse can remove it whole. The tip is held (one face of it cut out of the collapse and put back):
    measured from every input vertex (Open3D) the kept mesh is within the bound. Without that (protect_cos below
    any cosine) the tip is shaved, and it is the recorded worst case; the vertices left out of that check stay within
    the bound."""
    v, f, tip = _fin_slab(4e-5)
    assert check_topology(v, f)["is_watertight"]
    feat = feature_vertices(v, f)
    for protect, shaved in ((True, False), (False, True)):
        bv, bf, m = budget_faces(v, f, 0, 1e-4, 1.0, protect_cos=PROTECT_COS if protect else -2.0)
        d = _unsigned_distance(v, bv, bf)
        st = mesh_stats(bv, bf)
        assert st["is_watertight"] and st["is_manifold"] and st["is_winding_consistent"]
        assert m["error_bounded"] and m["protected"] == protect and len(bf) < len(f) / 10
        assert tip in feat and np.delete(d, feat).max() <= 1e-4
        assert m["feature_deviation_max"] == pytest.approx(float(d[feat].max()), abs=1e-6)
        assert (d[tip] > 1e-3) == shaved and (d.max() > 1e-4) == shaved
