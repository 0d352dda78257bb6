"""Gate and seed behaviour of the stages: score-only gates record their verdict, run seeds take effect.

The VAE gate runs the fixture ONNX pairs (tests/curation/filters/onnx_fixtures.py); renders are tiny.
"""

import dataclasses
import types

import numpy as np
import pytest

from curation.config import RunConfig
from curation.filters.vae import VaeFilterConfig
from curation.render import RenderConfig
from curation.engine.stages import Record, RenderStage, VaeFilterStage
from tests import meshes as M
from tests.curation.filters.onnx_fixtures import write_pair


def _record(uid="obj-1"):
    v, f = M.icosphere(3, radius=0.8)
    return Record(source_uri=f"{uid}.ply", uid=uid, vertices=v, faces=f)


def _vae(cfg: RunConfig) -> VaeFilterStage:
    stage = VaeFilterStage(cfg)
    stage.setup()
    return stage


def _vae_cfg(tmp_path, kind="lattice", **kw):
    enc, dec = write_pair(tmp_path, kind=kind)
    return RunConfig(vae=VaeFilterConfig(enabled=True, encoder_path=enc, decoder_path=dec, grid_resolution=24,
                                         n_points=1024, n_eval_points=2000, **kw))


def test_score_only_vae_keeps_the_object_and_records_the_verdict(tmp_path):
    kept = _vae(_vae_cfg(tmp_path, score_only=True))(_record())
    assert kept.is_pending and kept.info["vae.would_reject"] == "filter.vae.fragmented"
    assert kept.metrics["vae.components"] > 10
    rejected = _vae(_vae_cfg(tmp_path, score_only=False))(_record())
    assert rejected.status == "rejected" and rejected.reason == "filter.vae.fragmented"
    passed = _vae(_vae_cfg(tmp_path, kind="sphere", score_only=True))(_record())
    assert passed.is_pending and "vae.would_reject" not in passed.info


def test_vae_seed_changes_the_surface_subset_and_is_deterministic(tmp_path):
    runs = {}
    for seed in (0, 0, 5):
        rec = _vae(_vae_cfg(tmp_path, kind="sphere", seed=seed))(_record())
        runs.setdefault(seed, []).append(rec.metrics["vae.chamfer"])
    assert runs[0][0] == runs[0][1] and runs[5][0] != runs[0][0]


def test_render_seed_changes_the_cameras_and_is_deterministic():
    cams = {}
    for seed in (0, 0, 3):
        cfg = RunConfig(render=dataclasses.replace(RenderConfig(), n_views=2, resolution=32, seed=seed))
        rec = RenderStage(cfg)(_record())
        assert rec.is_pending, rec.message
        cams.setdefault(seed, []).append(np.asarray(rec.out["render_cam2world"]))
    assert np.array_equal(*cams[0]) and not np.allclose(cams[3][0], cams[0][0])


def test_the_sample_stage_records_the_meshs_parts_area_and_volume_as_trimesh_measures_them():
    import trimesh

    from curation.engine.stages import SampleStage
    from curation.sampling.sample import SampleConfig

    small = SampleConfig(n_surface_uniform=500, n_surface_curvature=500, n_near_uniform=500, n_near_curvature=500,
                         n_space=500)
    a, fa = M.icosphere(3, radius=0.4)
    b, fb = M.icosphere(2, radius=0.3)
    parts = (np.concatenate([a - [0.45, 0, 0], b + [0.5, 0, 0]]), np.concatenate([fa, fb + len(a)]))
    for v, f in (parts, (a, fa)):
        rec = SampleStage(RunConfig(sample=small))(Record(source_uri="x.ply", uid="x", vertices=v, faces=f))
        ref = trimesh.Trimesh(v, f, process=False)
        assert rec.is_pending, rec.message
        assert rec.out["n_components"] == len(ref.split(only_watertight=False))
        assert rec.out["n_vertices"] == len(v) and rec.out["n_faces"] == len(f)
        assert rec.out["area"] == pytest.approx(ref.area) and rec.out["volume"] == pytest.approx(ref.volume)
    # an open mesh (a hemisphere: the compiled check counts no parts of it) still gets its figures
    keep = a[:, 2] > 0
    open_f = fa[keep[fa].all(axis=1)]
    rec = SampleStage(RunConfig(sample=dataclasses.replace(small, check_sign=False)))(
        Record(source_uri="y.ply", uid="y", vertices=a, faces=open_f))
    assert rec.is_pending, rec.message
    assert rec.out["n_components"] == 1 and rec.out["n_vertices"] == len(a)
    assert rec.out["area"] == pytest.approx(trimesh.Trimesh(a, open_f, process=False).area)


def test_a_thin_shell_is_rejected_before_the_face_budget_with_the_verdict_the_gate_gives_after_it():
    """An open sheet repairs into a closed skin about a voxel thick: the geometry gate rejects it as thin_shell. With
    the gate able to reject, the repair stage asks that rule of the un-budgeted repair, so the budget never runs; with
    the gate in score-only mode, the budget runs and the gate, after it, would give the same verdict on about the
    same thickness. A solid passes the early rule and is budgeted."""
    from curation.engine.stages import GeometryFilterStage, RepairStage
    from curation.filters.geometry import GeometryFilterConfig
    from curation.repair.watertight import RepairConfig

    repair = RepairConfig(resolution=256, quality_metrics=False)       # the rule holds from 256 (a voxel 0.008)
    v, f = M.open_plane(24, size=1.6)
    early = RepairStage(RunConfig(repair=repair))(Record(source_uri="s.ply", uid="s", vertices=v, faces=f))
    assert early.status == "rejected" and early.reason == "filter.geometry.thin_shell"
    assert early.metrics["geometry.before_budget"] == 1.0 and "repair.budget_faces_before" not in early.metrics
    assert early.metrics["repair.faces_marching_cubes"] > 0
    late_cfg = RunConfig(repair=repair, geometry=dataclasses.replace(GeometryFilterConfig(), score_only=True))
    late = RepairStage(late_cfg)(Record(source_uri="s.ply", uid="s", vertices=v, faces=f))
    assert late.is_pending and "repair.budget_faces_before" in late.metrics
    late = GeometryFilterStage(late_cfg)(late)
    assert late.info["geometry.would_reject"] == "filter.geometry.thin_shell"
    assert late.metrics["geometry.thickness"] == pytest.approx(early.metrics["geometry.thickness"], rel=0.02)
    tv, tf = M.torus(0.6, 0.25, 48, 24)
    solid = RepairStage(RunConfig(repair=repair))(Record(source_uri="b.ply", uid="b", vertices=tv, faces=tf))
    assert solid.is_pending and "geometry.before_budget" not in solid.metrics


def _slab_and_tower():
    slab_v, slab_f = M.box((1.8, 0.06, 1.8), center=(0.0, -0.87, 0.0))
    tower_v, tower_f = M.box((0.5, 1.2, 0.5), center=(0.0, -0.3, 0.0))
    return np.concatenate([slab_v, tower_v]), np.concatenate([slab_f, tower_f + len(slab_v)])


@pytest.mark.parametrize("shape, code", [("sphere", "filter.geometry.primitive"), ("box", "filter.geometry.primitive"),
                                         ("ground", "filter.geometry.ground_plane")])
def test_primitives_and_ground_planes_are_rejected_before_the_face_budget_as_the_gate_rejects_them_after_it(shape, code):
    """A sphere, a box and an object standing on a slab: with the gate able to reject, the repair stage rejects each
    before the face budget with the code the gate gives after the budget (score-only there) and the gate's own
    scores. With canonicalization between repair and gate, the pose-dependent rules wait for the gate: the box is
    budgeted."""
    from curation.canon.canonicalize import CanonicalizeConfig
    from curation.engine.stages import GeometryFilterStage, RepairStage
    from curation.filters.geometry import GeometryFilterConfig
    from curation.repair.watertight import RepairConfig

    v, f = {"sphere": M.icosphere(3, 0.8), "box": M.box((1.6, 1.0, 1.2)), "ground": _slab_and_tower()}[shape]
    repair = RepairConfig(resolution=256, quality_metrics=False)
    early = RepairStage(RunConfig(repair=repair))(Record(source_uri="s.ply", uid="s", vertices=v, faces=f))
    assert early.status == "rejected" and early.reason == code, early.message
    assert early.metrics["geometry.before_budget"] == 1.0 and "repair.budget_faces_before" not in early.metrics
    late_cfg = RunConfig(repair=repair, geometry=dataclasses.replace(GeometryFilterConfig(), score_only=True))
    late = RepairStage(late_cfg)(Record(source_uri="s.ply", uid="s", vertices=v, faces=f))
    assert late.is_pending and "repair.budget_faces_before" in late.metrics
    assert late.metrics["repair.budget_faces_after"] < early.metrics["geometry.n_faces"]   # scored un-budgeted
    assert GeometryFilterStage(late_cfg)(late).info["geometry.would_reject"] == code
    if shape == "box":
        posed = RunConfig(repair=repair, canonicalize=dataclasses.replace(CanonicalizeConfig(), enabled=True))
        kept = RepairStage(posed)(Record(source_uri="s.ply", uid="s", vertices=v, faces=f))
        assert kept.is_pending and "repair.budget_faces_before" in kept.metrics


def test_a_soup_of_parts_is_rejected_before_the_repair_with_the_verdict_the_gate_gives_after_it():
    """100 separate tori: with the gate able to reject, the repair stage rejects the loaded parts as too_many_parts
    before any repair runs (no repair metrics), with the gate's part counts; in score-only mode the repair runs and
    the gate, after it, would give the same verdict on the same counts. 30 tori pass the early rule and are repaired."""
    from curation.engine.stages import GeometryFilterStage, RepairStage
    from curation.filters.geometry import GeometryFilterConfig
    from curation.repair.watertight import RepairConfig

    def tori(k):
        parts = [M.torus(0.03, 0.012, 12, 8) for _ in range(k)]
        v = np.concatenate([pv + [0.18 * (i % 10) - 0.8, 0.18 * (i // 10) - 0.8, 0.0] for i, (pv, _) in enumerate(parts)])
        f = np.concatenate([pf + i * len(parts[0][0]) for i, (_, pf) in enumerate(parts)])
        return v, f

    repair = RepairConfig(resolution=128, quality_metrics=False, max_error=0.0)
    v, f = tori(100)
    early = RepairStage(RunConfig(repair=repair))(Record(source_uri="s.ply", uid="s", vertices=v, faces=f))
    assert early.status == "rejected" and early.reason == "filter.geometry.too_many_parts", early.message
    assert early.metrics["geometry.before_repair"] == 1.0 and early.metrics["geometry.n_parts"] == 100
    assert not any(k.startswith("repair.") and not k.startswith("repair.in_") for k in early.metrics)
    late_cfg = RunConfig(repair=repair, geometry=dataclasses.replace(GeometryFilterConfig(), score_only=True))
    loaded = types.SimpleNamespace(vertices=v, faces=f)        # the loaded parts, which the gate counts
    late = RepairStage(late_cfg)(Record(source_uri="s.ply", uid="s", vertices=v, faces=f, asset=loaded))
    assert late.is_pending and late.metrics["repair.faces_marching_cubes"] > 0
    late = GeometryFilterStage(late_cfg)(late)
    assert late.info["geometry.would_reject"] == "filter.geometry.too_many_parts"
    assert late.metrics["geometry.n_parts"] == early.metrics["geometry.n_parts"]
    v, f = tori(30)
    kept = RepairStage(RunConfig(repair=repair))(Record(source_uri="k.ply", uid="k", vertices=v, faces=f))
    assert kept.reason != "filter.geometry.too_many_parts" and "geometry.before_repair" not in kept.metrics
    assert kept.metrics["repair.faces_marching_cubes"] > 0
