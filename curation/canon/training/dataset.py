"""Training examples for the canonicalizers: canonical shapes under random rotations, seen in their frame.

Each example is exactly what ``curation.canon.canonicalize`` sees at inference: a canonical mesh is
rotated by a uniformly random rotation ``Rr``, sampled (``sample_surface``), its candidate frames ``F_m``
are found (``candidate_frames``) and the points are expressed in each (``to_frame``). The label is the
option (frame m, axis-aligned pose k) whose rotation ``G_k F_m`` is nearest to the truth ``Rr^T``;
examples with no option within ``max_error_deg`` are dropped.

Sources: ``procedural`` (``curation.canon.training.procedural``) or a folder of canonical meshes (+Y up, +Z front)
loaded with trimesh (the funnel's accepted meshes, for instance).
"""

import hashlib
import json
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from curation import constants as K
from curation.errors import Reject
from curation.canon import features as cf
from curation.canon import stability as cs
from curation.canon.training import procedural

G24 = cf.rotations_24()
M_MAX = 3 + K.CANON_HULL_PLANES + K.CANON_REST_FRAMES    # candidate frames per example, at most (file axes included)


def nearest_rotation(g: np.ndarray) -> tuple[int, float]:
    """Index of the axis-aligned rotation nearest to g (3, 3), and the angle between them in degrees."""
    tr = np.einsum("kij,ij->k", G24, g)
    k = int(np.argmax(tr))
    return k, float(np.degrees(np.arccos(np.clip((tr[k] - 1) / 2, -1, 1))))


def example(vertices, faces, rng, keep_points: int, with_normals: bool = False, max_error_deg: float = 20.0,
            axis: bool = False):
    """One rotated example, as ``canonicalize`` sees it, or None when no candidate pose is within max_error_deg.

    ``axis``: the rotation is one of the 24 axis-aligned ones (a quarter-turn mispose, as most misposed files
    are) and the candidate frames include the input's own axes (``candidate_frames(file_axes=True)``, as the
    canonicalizer's default ``file_axes`` has them); else a uniformly random rotation and the shape's frames.

    Returns a dict: framed (M, keep_points, 3) float32 points in each candidate frame, normals (same, only
    with_normals), target (int: m * 24 + k of the option nearest the truth), up_err (M, 6) and front_err
    (M, 24) degrees of each option's up / front from the true ones, cues (M, 6, len(REST_CUES)) the rest-pose
    cues of each frame's 6 ups (``stability.rest_cues``, computed as ``canonicalize`` does).
    """
    if axis:
        rr = G24[int(rng.integers(24))]
    else:
        rr = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    pts, nrm = cf.sample_surface(vertices @ rr.T, faces, K.CANON_SAMPLE_POINTS, int(rng.integers(2**31)))
    frames, _ = cf.candidate_frames(pts, nrm, file_axes=axis)
    opts = np.einsum("kij,mjl->mkil", G24, frames)                     # (M, 24, 3, 3)
    r_true = rr.T
    tr = np.einsum("mkij,ij->mk", opts, r_true)
    err = np.degrees(np.arccos(np.clip((tr - 1) / 2, -1, 1)))
    if err.min() > max_error_deg:
        return None
    up_err = np.degrees(np.arccos(np.clip(opts[:, ::4, 1] @ r_true[1], -1, 1)))   # (M, 6)
    front_err = np.degrees(np.arccos(np.clip(opts[:, :, 2] @ r_true[2], -1, 1)))  # (M, 24)
    down, prob, height = cs.rest_poses(pts[:: max(1, len(pts) // K.CANON_HULL_POINTS)], pts.mean(0))
    out = {"framed": np.stack([cf.to_frame(pts, f)[:keep_points] for f in frames]).astype(np.float32),
           "target": int(np.argmin(err)), "up_err": up_err, "front_err": front_err,
           "cues": cs.rest_cues(opts[:, ::4, 1], down, prob, height).astype(np.float32)}
    if with_normals:
        out["normals"] = np.stack([(nrm @ f.T)[:keep_points] for f in frames]).astype(np.float32)
    return out


def procedural_meshes(n_per_category: int, seed: int, warp: float = 0.0, augment: bool = False):
    """Yield (category, vertices, faces) for n_per_category random objects of every procedural category
    (every other one bent by ``procedural.make_object``'s warp when warp > 0; ``augment``: its scan-like
    nuisances)."""
    rng = np.random.default_rng(seed)
    for i in range(n_per_category):
        for cat in procedural.CATEGORIES:
            v, f = procedural.make_object(cat, rng, warp=warp if i % 2 else 0.0, augment=augment)
            yield cat, v, f


def folder_split(name: str, val_every: int = 10) -> str:
    """``"val"`` for about one file name in val_every (by a hash of the name, so stable), else ``"train"``."""
    return "val" if int(hashlib.sha1(name.encode()).hexdigest(), 16) % val_every == 0 else "train"


def folder_meshes(folder: str, split: str = "all", origins: bool = False):
    """Yield (name, vertices, faces) for every mesh file in a folder of canonical meshes (normalized here);
    split ``train`` / ``val`` keeps only the files ``folder_split`` puts there (``all``: every file). With
    ``origins``, (name, vertices, faces, origin): the file's own origin (3,) in the normalized frame."""
    for path in sorted(Path(folder).rglob("*")):
        if path.suffix.lower() not in K.MESH_EXTENSIONS:
            continue
        if split != "all" and folder_split(path.name) != split:
            continue
        m = trimesh.load(str(path), force="mesh", process=False)
        if not len(getattr(m, "faces", [])):
            continue
        try:
            v, origin = procedural.normalized_origin(np.asarray(m.vertices, float), np.zeros(3))
        except Reject:                                  # all its vertices at one point: nothing to learn from
            continue
        yield (path.stem, v, np.asarray(m.faces, np.int64)) + ((origin,) if origins else ())


def folder_no_front(folder: str) -> set[str]:
    """The mesh names (stems) of a folder of canonical meshes that have no defined front: the ``"no_front"`` list
    of its ``poses.json`` (``curation.canon.training.cgal`` writes one), none without that file."""
    poses = Path(folder) / "poses.json"
    return set(json.loads(poses.read_text()).get("no_front", ())) if poses.is_file() else set()


def augmented(meshes, copies: int, seed: int, warp: float = 0.0):
    """Yield (name, vertices, faces): ``copies`` differently augmented copies of each mesh (``procedural.augment_mesh``:
    per-axis stretch, surface noise, open bottom; every other copy also bent by ``procedural.smooth_warp`` of up to
    ``warp`` of its half-size, applied to the vertices as they are), re-normalized; for real canonical meshes, so that
    the scorer sees new shapes instead of memorising the few hundred it has (``train.py --extra-augment``)."""
    rng = np.random.default_rng(seed)
    for name, v, f in meshes:
        for c in range(copies):
            w = procedural.smooth_warp(v, rng, warp) if warp > 0 and c % 2 else v
            w, g = procedural.augment_mesh(w, f, rng)
            yield name, normalized(w), g


def normalized(v: np.ndarray) -> np.ndarray:
    """v (n, 3) with its bbox centre at the origin and its longest half-side 1 (the funnel's normalizer, no margin)."""
    return procedural.normalized(v)


def build(meshes, rotations_per_mesh: int, seed: int, keep_points: int = K.CANON_NET_POINTS,
          with_normals: bool = False, axis: bool = False) -> dict:
    """Padded arrays of examples (M_MAX candidate frames each; ``mask`` marks the real ones); ``axis``: see
    ``example``."""
    rng = np.random.default_rng(seed)
    rows, groups = [], []
    for name, v, f in meshes:
        for _ in range(rotations_per_mesh):
            ex = example(v, f, rng, keep_points, with_normals, axis=axis)
            if ex is not None:
                rows.append(ex)
                groups.append(name)
    e = len(rows)
    out = {"framed": np.zeros((e, M_MAX, keep_points, 3), np.float32), "mask": np.zeros((e, M_MAX), bool),
           "target": np.array([r["target"] for r in rows], np.int64), "group": np.asarray(groups),
           "up_err": np.full((e, M_MAX, 6), 180.0), "front_err": np.full((e, M_MAX, 24), 180.0),
           "cues": np.zeros((e, M_MAX, 6, len(cs.REST_CUES)), np.float32)}
    if with_normals:
        out["normals"] = np.zeros_like(out["framed"])
    for i, r in enumerate(rows):
        m = len(r["framed"])
        out["mask"][i, :m] = True
        for key in ("framed", "normals", "up_err", "front_err", "cues"):
            if key in r:
                out[key][i, :m] = r[key]
    return out
