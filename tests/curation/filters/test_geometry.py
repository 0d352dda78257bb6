"""Geometric rules: each rule on a built mesh, score-only mode, and the corpus' normal objects."""

import dataclasses

import numpy as np
import pytest

from curation.errors import Reject
from curation.filters.geometry import GeometryFilterConfig, decide_geometry, score_geometry
from tests import meshes as M

CFG = GeometryFilterConfig(enabled=True)


def _normalized(v, f):
    c = (v.max(0) + v.min(0)) / 2
    return (v - c) / ((v.max(0) - v.min(0)).max() / 2 / 0.99), f


def _merge(*meshes):
    vs, fs, n = [], [], 0
    for v, f in meshes:
        vs.append(v)
        fs.append(f + n)
        n += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def _code(v, f, cfg=CFG):
    v, f = _normalized(v, f)
    r = decide_geometry(score_geometry(v, f, cfg), cfg)
    assert r is None or isinstance(r, Reject)
    return r.code if r else None


def _subdivided_box(n=6):
    v, f = M.box()
    for _ in range(n // 3):
        v, f = M._subdivide(v, f)
    return v, f


def test_normal_shapes_pass():
    assert _code(*M.torus()) is None
    assert _code(*M.two_spheres(separation=3.0)) is None


def test_primitives():
    assert _code(*M.box()) == "filter.geometry.primitive"
    v, f = _subdivided_box()
    assert len(v) > 50                                   # tessellated, as a repaired cube is
    assert _code(v, f) == "filter.geometry.primitive"
    assert _code(*M.icosphere(3)) == "filter.geometry.primitive"


def test_thin_shells():
    assert _code(*M.open_plane()) == "filter.geometry.thin_shell"         # raw sheet, no volume
    assert _code(*M.thin_plate(thickness=0.002)) == "filter.geometry.thin_shell"   # a sheet closed into a skin


def test_degenerate():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 1e-5, 0]], float)
    assert _code(v, np.array([[0, 1, 2]])) == "filter.geometry.degenerate"
    s = score_geometry(np.zeros((0, 3)), np.zeros((0, 3), int), CFG)
    assert decide_geometry(s, CFG).code == "filter.geometry.degenerate"


def test_ground_plane():
    torus = M.torus(major=0.5, minor=0.2)
    tv = torus[0][:, [0, 2, 1]] + [0, 0.75, 0]                        # standing up, above the slab
    slab = M.box(extents=(3.0, 0.05, 3.0), center=(0, 0, 0))
    assert _code(*_merge((tv, torus[1][:, [0, 2, 1]]), slab)) == "filter.geometry.ground_plane"
    assert _code(tv, torus[1][:, [0, 2, 1]]) is None


def test_scene_like_and_too_many_parts():
    spheres = [M.icosphere(2, radius=0.3, center=(3.0 * i, 0, 3.0 * j)) for i in range(3) for j in range(2)]
    assert _code(*_merge(*spheres)) == "filter.geometry.scene_like"
    tori = [M.torus(0.1, 0.04, 12, 8) for _ in range(100)]
    moved = [(v + [0.25 * (i % 10), 0.25 * (i // 10), 0], f) for i, (v, f) in enumerate(tori)]
    assert _code(*_merge(*moved)) == "filter.geometry.too_many_parts"


def test_parts_measured_on_the_mesh_before_repair():
    spheres = [M.icosphere(2, radius=0.3, center=(3.0 * i, 0, 3.0 * j)) for i in range(3) for j in range(2)]
    v, f = _normalized(*_merge(*spheres))
    fused = _normalized(*M.torus())                                    # stands in for the repaired surface
    s = score_geometry(*fused, CFG, parts_mesh=(v, f))
    assert s["n_parts"] == 6 and s["n_scene_objects"] == 6
    assert decide_geometry(s, CFG).code == "filter.geometry.scene_like"


def test_too_few_voxels_and_thresholds_are_config():
    cfg = dataclasses.replace(CFG, min_occupied_voxels=10 ** 7)
    assert _code(*M.torus(), cfg=cfg) == "filter.geometry.too_few_voxels"
    v, f = _normalized(*M.torus())
    pts = np.zeros((10, 3))                                             # given surface points are used
    assert score_geometry(v, f, CFG, surface_points=pts)["occupied_voxels"] == 1


def test_score_only_gives_the_same_verdict():
    cfg = dataclasses.replace(CFG, score_only=True)
    v, f = _normalized(*M.box())
    s = score_geometry(v, f, cfg)
    assert s["n_vertices"] == 8 and s["axis_aligned_frac"] == 1.0
    assert decide_geometry(s, cfg).code == decide_geometry(s, CFG).code == "filter.geometry.primitive"


@pytest.mark.parametrize("name,expected", [
    ("armadillo.obj", None), ("duck.glb", None), ("spot.obj", None), ("fox.glb", None),
    ("office_chair.obj", None), ("horse_quad.obj", None),
    ("unit_cube.stl", "filter.geometry.primitive"), ("two_sided_plane.glb", "filter.geometry.thin_shell"),
])
def test_corpus_decisions(corpus_dir, name, expected):
    from curation.io.load import LoadConfig, load_mesh
    asset, _ = load_mesh(str(corpus_dir / name), LoadConfig())
    assert _code(asset.vertices, asset.faces) == expected


def test_the_early_thin_shell_rule_agrees_with_the_full_rules_on_closed_meshes():
    """``thin_shell_early`` (area and volume known) gives thin_shell exactly where the full rules' first failing
    rule is thin_shell, and nothing where they give degenerate or pass."""
    from curation.filters.geometry import thin_shell_early
    from curation.repair.check import check_topology

    cases = {"plate": M.thin_plate(0.01, 1.8), "slab": M.thin_plate(0.2, 1.8), "sphere": M.icosphere(3, 0.9),
             "torus": M.torus(0.6, 0.05, 48, 12), "needle": M.box((1.8, 0.005, 0.005))}
    seen = set()
    for name, (v, f) in cases.items():
        v, f = _normalized(v, f)
        full = decide_geometry(score_geometry(v, f, CFG), CFG)
        st = check_topology(v, f)
        early = thin_shell_early(v, st["area"], st["volume"], CFG)
        full_code = full.code if full is not None else None
        assert (early is not None) == (full_code == "filter.geometry.thin_shell"), name
        if early is not None:
            assert early.code == full_code and early.metrics["thickness"] < CFG.thin_max_thickness
        seen.add(full_code)
    assert {"filter.geometry.thin_shell", "filter.geometry.degenerate"} <= seen


def test_the_rules_before_the_budget_give_the_full_rules_verdict_or_leave_it_to_the_gate():
    """``rules_before_budget`` on closed meshes: a verdict only where the full rules reject, and then theirs (code and
    scores); the primitives and the slab are caught (a sphere dense enough that the screen samples its faces too), a
    torus, a capsule-like blob and two spheres are left to the gate; with the pose not final only thin_shell is asked."""
    from curation.filters.geometry import rules_before_budget
    from curation.repair.check import check_topology

    slab, tower = M.box((1.8, 0.06, 1.8), (0.0, -0.87, 0.0)), M.box((0.5, 1.2, 0.5), (0.0, -0.3, 0.0))
    cases = {"sphere": M.icosphere(3, 0.9), "dense_sphere": M.icosphere(7, 0.9), "box": M.box((1.6, 1.0, 1.2)),
             "ground": _merge(slab, tower), "plate": M.thin_plate(0.01, 1.8),
             "torus": M.torus(0.6, 0.25, 48, 24), "blob": M.uv_sphere(24, 48, 0.9),
             "two": M.two_spheres(2.5, 3)}
    cases["blob"] = (cases["blob"][0] * [1.0, 1.8, 0.7] + np.sin(4 * cases["blob"][0]) * 0.1, cases["blob"][1])
    caught = set()
    for name, (v, f) in cases.items():
        v, f = _normalized(v, f)
        full = decide_geometry(score_geometry(v, f, CFG), CFG)
        st = check_topology(v, f)
        early = rules_before_budget(v, f, st["area"], st["volume"], CFG)
        if early is not None:
            assert full is not None and early.code == full.code, name
            assert early.metrics == full.metrics or early.code == "filter.geometry.thin_shell"
            caught.add(name)
        posed = rules_before_budget(v, f, st["area"], st["volume"], CFG, pose_final=False)
        assert (posed is not None) == (early is not None and early.code == "filter.geometry.thin_shell"), name
    assert {"sphere", "dense_sphere", "box", "ground", "plate"} <= caught
    assert not caught & {"torus", "blob", "two"}


def test_the_parts_rule_before_the_repair_agrees_with_the_full_rules():
    """``parts_before_repair`` rejects exactly where the full rules' verdict is too_many_parts: 100 tori (yes), 30
    (no), one sphere with 100 specks each under the significant-area fraction (no: they are not counted)."""
    from curation.filters.geometry import parts_before_repair

    def tori(k):
        return _merge(*[(v + [0.25 * (i % 10), 0.25 * (i // 10), 0], f)
                        for i, (v, f) in enumerate(M.torus(0.1, 0.04, 12, 8) for _ in range(k))])
    specks = [M.icosphere(1, 0.002, center=(0.02 * i - 1.0, 1.2, 0.0)) for i in range(100)]
    cases = {"100": tori(100), "30": tori(30), "specks": _merge(M.icosphere(3, 1.0), *specks)}
    got = {}
    for name, (v, f) in cases.items():
        v, f = _normalized(v, f)
        full = decide_geometry(score_geometry(v, f, CFG), CFG)
        early = parts_before_repair(v, f, CFG)
        assert (early is not None) == (full is not None and full.code == "filter.geometry.too_many_parts"), name
        got[name] = early
    assert got["100"].metrics["n_parts"] == 100 and got["30"] is None and got["specks"] is None
