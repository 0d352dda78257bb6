"""Measure the canonicalizers on real meshes of known pose under seeded random rotations.

    python -m curation.canon.training.evaluate --corpus ../shared/corpus [--n-rot 6] [--seed 0]
        [--methods geometric,learned,ensemble] [--set gltf|all] [--files a.glb,b.obj] [--json OUT]

Ground truth. glTF assets are +Y up by the glTF spec; ``KNOWN_POSES`` names, for the corpus files whose
pose was checked on orthographic renders (front, side, top views of surface samples), the file-frame
direction of their front (glTF says +Z, but the Duck and the Cesium Milk Truck face +X) and adds
non-glTF meshes seen to be +Y up. Files without a front (a tree, a scene, a CAD engine) count for up only.

Per asset: the mesh is normalized (bbox centre at the origin, longest side 2), then turned by K of the 24
axis-aligned rotations (drawn without replacement; all 24 when K >= 24) and K uniformly random rotations,
re-normalized, and canonicalized. Reported per method:

- ``up``: the predicted up is within UP_TOL_DEG (10 deg) of the true up;
- ``pose``: up within 10 deg and front within FRONT_TOL_DEG (15 deg), over assets that have a front;
- ``*_sym``: the same, but a prediction also counts when it is *symmetry-equivalent*: the canonical point
  set it produces is indistinguishable from the true one (for ``up_sym``, from the true one turned about
  the true up to the predicted heading) (symmetric Chamfer distance below 1.5 times that
  of two independent samplings of the true canonical surface). For the funnel's output such a pose is the
  same training sample, so counting it is justified; the strict columns are reported beside it;
- ``s/obj``: seconds per canonicalizer call (mesh load, rotation and repair excluded).

``--repair RES`` canonicalizes what the funnel's canonicalize stage scores with ``canonicalize.geometry:
repaired``: each rotated copy repaired first (watertight, outward normals, open bottoms closed) at resolution RES
(the default, ``loaded``, scores the mesh as loaded, as without ``--repair``).

The evaluation meshes are never used for training or fitting: the learned model and the geometric
weights are fitted on procedural shapes and converted real sets (``curation/canon/training``).
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from curation.errors import Reject
from curation.canon import features as cf
from curation.canon.canonicalize import CanonicalizeConfig, make_canonicalizer

UP_TOL_DEG = 10.0
FRONT_TOL_DEG = 15.0
SYM_POINTS = 2048
SYM_FACTOR = 1.5

# file -> front direction in the file frame (None: no defined front, up only). All are +Y up.
KNOWN_POSES: dict[str, tuple | None] = {
    "cesium_milk_truck.glb": (1, 0, 0), "duck.glb": (1, 0, 0), "fox.glb": (0, 0, 1),
    "sunglasses_khronos.glb": (0, 0, 1), "flight_helmet/FlightHelmet.gltf": (0, 0, 1),
    "kenney_alien.glb": (0, 0, 1), "glass_table.glb": None, "low_poly_tree.glb": None,
    "house_scene.glb": None, "chess_board_draco.glb": None, "cave_scan_draco.glb": None,
    "two_cylinder_engine.glb": None, "no_indices_building.glb": None, "two_sided_plane.glb": None,
    # not glTF; +Y up on the renders
    "spot.obj": (0, 0, -1), "armadillo.obj": (0, 0, 1), "bunny_scan.ply": (-1, 0, 0),
    "horse_quad.obj": (-1, 0, 0), "ogre.obj": (0, 0, 1), "office_chair.obj": (0, 0, 1),
    "laurana_scan.ply": (0, 0, 1),
}


def load_normalized(path: Path, origin: bool = False):
    """Triangles of a corpus file, bbox-centred and scaled to longest side 2: (n, 3) float64, (m, 3) int64; with
    ``origin``, and the file's origin (3,) in that frame."""
    try:
        from curation.io.load import LoadConfig, load_mesh

        asset, _ = load_mesh(str(path), LoadConfig())
        v, f = asset.vertices, asset.faces
    except NotImplementedError:
        import trimesh

        m = trimesh.load(str(path), force="mesh")
        v, f = np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
    if len(f) == 0:
        raise Reject("load.no_triangles", str(path))
    from curation.canon.training.procedural import normalized_origin

    vn, o = normalized_origin(np.asarray(v, float), np.zeros(3))
    return (vn, np.asarray(f, np.int64)) + ((o,) if origin else ())


def normalize(v: np.ndarray) -> np.ndarray:
    """v (n, 3) with its bbox centre at the origin and its longest half-side 1 (the funnel's normalizer, no margin)."""
    from curation.canon.training.procedural import normalized

    return normalized(v)


def turned_case(v: np.ndarray, rt: np.ndarray, origin=None) -> tuple[np.ndarray, np.ndarray | None]:
    """The normalized asset v turned by rt as a whole file and normalized again, and its file origin (3,) turned and
    moved with it (an exporter's turn keeps the author's pivot with the object); None without an origin."""
    from curation.canon.training.procedural import normalized_origin

    vr, o = normalized_origin(v @ rt.T, np.zeros(3) if origin is None else np.asarray(origin, float) @ rt.T)
    return vr, None if origin is None else o


def true_rotation(front) -> np.ndarray:
    """The canonicalizing rotation (3, 3) of the file pose: +Y stays up, ``front`` (or +Z) becomes +Z."""
    up = np.array([0.0, 1.0, 0.0])
    fr = np.asarray(front if front is not None else (0, 0, 1), float)
    return np.stack([np.cross(up, fr), up, fr])


def test_rotations(n_rot: int, rng) -> list[tuple[str, np.ndarray]]:
    """n_rot axis-aligned rotations (all 24 when n_rot >= 24) and n_rot uniformly random ones."""
    g = cf.rotations_24()
    axis = g if n_rot >= 24 else g[rng.choice(24, n_rot, replace=False)]
    rand = Rotation.random(n_rot, random_state=int(rng.integers(2**31))).as_matrix().reshape(-1, 3, 3)
    return [("axis", r) for r in axis] + [("random", r) for r in rand]


def angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0))))


def yaw_aligned(r_true: np.ndarray, r_pred: np.ndarray) -> np.ndarray:
    """r_true turned about its up so that its front follows r_pred's (for judging up alone)."""
    up = r_true[1]
    fr = r_pred[2] - (r_pred[2] @ up) * up
    if np.linalg.norm(fr) < 1e-6:
        return r_true
    fr /= np.linalg.norm(fr)
    return np.stack([np.cross(up, fr), up, fr])


def is_equivalent(v, f, r_pred, r_true, seed: int) -> bool:
    """True when the canonical point sets under r_pred and r_true coincide up to sampling (see module doc)."""
    p, _ = cf.sample_surface(v, f, SYM_POINTS, seed)
    q, _ = cf.sample_surface(v, f, SYM_POINTS, seed + 1)
    a, b, b2 = p @ r_pred.T, p @ r_true.T, q @ r_true.T
    base = _chamfer(b, b2)
    return _chamfer(a, b) <= SYM_FACTOR * max(base, 1e-9)


def _chamfer(a, b) -> float:
    return 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def repaired(v: np.ndarray, f: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """The funnel's watertight repair of a normalized mesh at ``resolution`` (no quality metrics), normalized."""
    from curation.repair.watertight import RepairConfig, make_watertight

    rv, rf, _ = make_watertight(v, f, RepairConfig(resolution=resolution, quality_metrics=False))
    return normalize(rv), np.asarray(rf, np.int64)


def evaluate_asset(name, v, f, front, canons: dict, n_rot: int, seed: int, repair: int = 0,
                   sample_seed: int = 0, origin=None) -> list[dict]:
    """Rows (one per rotation and method) for one normalized asset in its file pose. ``origin`` (3,): the file's own
    origin in that frame, turned with each rotation and handed to the canonicalizer as the funnel does (None: none).

    sample_seed > 0 draws other surface samples inside the canonicalizer for the same rotations (the spread of
    the figures over it is their sampling noise).

    repair > 0: each rotated copy is first repaired at that resolution, as the funnel's canonicalize stage
    sees it with ``geometry: repaired`` (after the rotation, so the voxel grid carries no trace of the true axes)."""
    rng = np.random.default_rng(seed)
    a = true_rotation(front)
    rows = []
    f_in = f
    for i, (kind, rt) in enumerate(test_rotations(n_rot, rng)):
        vr, o = turned_case(v, rt, origin)
        f = f_in
        if repair:
            try:
                vr, f = repaired(vr, f_in, repair)
            except Reject:        # no surface: the funnel would not canonicalize it either
                continue
        r_true = a @ rt.T
        cseed = seed * 1000 + i + 10_000_019 * sample_seed
        for method, canon in canons.items():
            t = time.perf_counter()
            r, conf, _ = canon(vr, f, cseed, origin=o)
            dt = time.perf_counter() - t
            up_err, fr_err = angle(r[1], r_true[1]), angle(r[2], r_true[2])
            up_ok, pose_ok = up_err <= UP_TOL_DEG, up_err <= UP_TOL_DEG and fr_err <= FRONT_TOL_DEG
            sym = pose_ok or is_equivalent(vr, f, r, r_true, seed * 1000 + i)
            up_sym = up_ok or sym or is_equivalent(vr, f, r, yaw_aligned(r_true, r), seed * 1000 + i)
            rows.append({"asset": name, "method": method, "rotation": kind, "has_front": front is not None,
                         "up_err": up_err, "front_err": fr_err, "up_ok": bool(up_ok), "pose_ok": bool(pose_ok),
                         "up_sym": bool(up_sym), "pose_sym": bool(sym), "confidence": conf, "seconds": dt,
                         "det": float(np.linalg.det(r))})
    return rows


def summarize(rows: list[dict], methods) -> list[dict]:
    """One line per method and rotation kind (axis, random, all)."""
    out = []
    for m in methods:
        for kind in ("axis", "random", "all"):
            rs = [r for r in rows if r["method"] == m and (kind == "all" or r["rotation"] == kind)]
            fr = [r for r in rs if r["has_front"]]
            if not rs:
                continue
            out.append({"method": m, "rotations": kind, "n": len(rs), "n_front": len(fr),
                        "up": _mean(rs, "up_ok"), "up_sym": _mean(rs, "up_sym"), "pose": _mean(fr, "pose_ok"),
                        "pose_sym": _mean(fr, "pose_sym"), "s_per_obj": _mean(rs, "seconds")})
    return out


def _mean(rows, key) -> float:
    return float(np.mean([r[key] for r in rows])) if rows else float("nan")


def format_table(summary: list[dict]) -> str:
    lines = ["| method | rotations | n | up@10 | up@10 sym | n front | pose | pose sym | s/obj |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for s in summary:
        lines.append(f"| {s['method']} | {s['rotations']} | {s['n']} | {s['up']:.3f} | {s['up_sym']:.3f} | "
                     f"{s['n_front']} | {s['pose']:.3f} | {s['pose_sym']:.3f} | {s['s_per_obj']:.3f} |")
    return "\n".join(lines)


def per_asset_table(rows: list[dict], methods) -> str:
    names = sorted({r["asset"] for r in rows})
    lines = ["| asset | " + " | ".join(f"{m} up / pose" for m in methods) + " |",
             "| --- |" + " --- |" * len(methods)]
    for n in names:
        cells = []
        for m in methods:
            rs = [r for r in rows if r["asset"] == n and r["method"] == m]
            pose = f"{_mean(rs, 'pose_ok'):.2f}" if rs and rs[0]["has_front"] else "-"
            cells.append(f"{_mean(rs, 'up_ok'):.2f} / {pose}")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def select_files(corpus: Path, which: str, files: str) -> list[str]:
    if files:
        return [s for s in files.split(",") if s]
    names = [n for n in KNOWN_POSES if (corpus / n).is_file()]
    if which == "gltf":
        names = [n for n in names if n.endswith((".glb", ".gltf"))]
        extra = sorted(str(p.relative_to(corpus)) for p in corpus.rglob("*") if p.suffix in (".glb", ".gltf"))
        names += [n for n in extra if n not in KNOWN_POSES]
    return names


def add_canonicalizer_args(ap: argparse.ArgumentParser) -> None:
    """The options that configure the canonicalizers under test (read by ``canonicalizers``)."""
    ap.add_argument("--model-path", default="", help="the learned method's model: an ONNX file or a model-set JSON ('' = shipped)")
    ap.add_argument("--geometric-path", default="",
                    help="the geometric scores' weights (canon-geometric-linear-v1 or -mlp-v1 JSON; '' = shipped)")
    ap.add_argument("--ensemble-front", default=CanonicalizeConfig.ensemble_front, choices=("combined", "learned"))
    ap.add_argument("--ensemble-weights", default="", help="w_geometric,w_learned of the ensemble ('' = the model JSON's)")
    ap.add_argument("--no-file-axes", action="store_true", help="the input's own axes are not a candidate frame")
    ap.add_argument("--sample-seed", type=int, default=0,
                    help="> 0: other surface samples inside the canonicalizers, same rotations (sampling noise)")
    ap.add_argument("--learned-subsets", type=int, default=CanonicalizeConfig.learned_subsets,
                    help="learned: mean logits over this many disjoint point subsets")
    ap.add_argument("--learned-mirror", action=argparse.BooleanOptionalAction,
                    default=CanonicalizeConfig.learned_mirror,
                    help="learned: average the logits of each frame's mirror image too (canonicalize.MIRROR_PERM)")
    ap.add_argument("--rest-com", default=CanonicalizeConfig.rest_com, choices=("surface", "solid"),
                    help="the rest poses' centre of mass: the samples' centroid or a closed mesh's volume centroid")
    ap.add_argument("--open-base", action=argparse.BooleanOptionalAction, default=CanonicalizeConfig.open_base,
                    help="a scan's ragged hole under an up favours that up (canon_stability.open_base)")


def canonicalizers(methods, a: argparse.Namespace) -> dict:
    """{method: set-up canonicalizer} for the parsed ``add_canonicalizer_args`` options ``a``."""
    extra = {"ensemble_weights": tuple(float(x) for x in a.ensemble_weights.split(","))} if a.ensemble_weights else {}
    canons = {m: make_canonicalizer(CanonicalizeConfig(enabled=True, method=m, model_path=a.model_path,
                                                       geometric_path=a.geometric_path,
                                                       ensemble_front=a.ensemble_front,
                                                       file_axes=not a.no_file_axes,
                                                       learned_subsets=a.learned_subsets,
                                                       learned_mirror=a.learned_mirror,
                                                       open_base=a.open_base, rest_com=a.rest_com, **extra))
              for m in methods}
    for c in canons.values():
        c.setup()
    return canons


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="evaluate pose canonicalization on rotated meshes of known pose")
    ap.add_argument("--corpus", required=True)
    ap.add_argument("--n-rot", type=int, default=6, help="axis-aligned and as many random rotations per asset")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", default="geometric,learned,ensemble")
    ap.add_argument("--set", dest="which", default="all", choices=("gltf", "all"),
                    help="gltf: the glTF entries; all: plus the non-glTF meshes of KNOWN_POSES")
    ap.add_argument("--files", default="", help="comma-separated corpus paths (overrides --set)")
    add_canonicalizer_args(ap)
    ap.add_argument("--repair", type=int, default=0,
                    help="repair each rotated copy at this resolution first, as the funnel does (0 = raw mesh)")
    ap.add_argument("--json", default="", help="write per-rotation rows and the summary here")
    a = ap.parse_args(argv)
    corpus, methods = Path(a.corpus), [m for m in a.methods.split(",") if m]
    canons = canonicalizers(methods, a)
    rows, skipped = [], []
    for j, name in enumerate(select_files(corpus, a.which, a.files)):
        try:
            v, f, o = load_normalized(corpus / name, origin=True)
        except Reject as e:
            skipped.append(f"{name} ({e.code})")
            continue
        rows += evaluate_asset(name, v, f, KNOWN_POSES.get(name), canons, a.n_rot, a.seed + j, a.repair, a.sample_seed,
                               o)
    summary = summarize(rows, methods)
    print(format_table(summary))
    print()
    print(per_asset_table(rows, methods))
    if skipped:
        print("\nskipped: " + ", ".join(skipped))
    if a.json:
        Path(a.json).write_text(json.dumps({"summary": summary, "rows": rows, "skipped": skipped}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
