"""Export a run's accepted objects to the layouts that public trainers read unmodified.

Two formats (``curate export RUN --to DIR --format ...``):

``ultrashape`` -- what the UltraShape-1.0 data modules (``ultrashape/data/objaverse_vae.py`` and
``objaverse_dit.py``, as driven by ``configs/train_vae_refine.yaml`` / ``train_dit_refine.yaml``)
read, with ``training_data_list: DIR`` and ``sample_pcd_dir: DIR/sample``:

- ``DIR/sample/{stem}.npz`` with ``clean_surface_points`` / ``clean_surface_normals``
  (600,000 x 3 float32: rows [0, 300,000) area-uniform, the rest curvature-weighted; the
  loaders assert the count and split there), ``uniform_near_points`` / ``uniform_near_sdf``,
  ``curvature_near_points`` / ``curvature_near_sdf``, ``space_points`` / ``space_sdf``
  (at least 100,000 rows each: the loaders draw that many without replacement);
- coordinates mapped from the normalized frame to the loaders' unit cube,
  ``p01 = p / 2 + 0.5`` (the loaders undo it with ``(p01 - 0.5) * 2``; the space samples,
  drawn in [-1.05, 1.05]^3, land in [-0.025, 1.025]); SDF values in that cube's units and
  positive inside, ``sdf01 = -sdf / 2`` (the loaders multiply by 2 and clip to
  +-``tsdf_threshold``, so nothing is clipped here);
- ``DIR/train.json`` / ``DIR/val.json``: lists of stems (the loaders open ``{stem}.npz``);
- ``DIR/render.json``: stem -> absolute folder ``F`` with the 16 condition views as RGBA PNGs
  in ``F/basename(F)/rgba/000.png .. 015.png`` (transparent background), here
  ``F = DIR/renders/{stem}``;
- ``DIR/export.json``: the stem -> uid map, the run's fingerprint, the command line, and
  any resampling done.

``hunyuan21`` -- the Hunyuan3D-2.1 data script's layout: ``DIR/{stem}/samples.npz`` with
``surface`` (N, 6: xyz + normal, area-uniform), ``sharp_surface`` (curvature-weighted),
``near_surface_points`` (K, 4: xyz + sdf), ``volume_rand_points`` (M, 4), normalized-frame
coordinates, SDF negated (positive inside) and clipped to +-``clip`` when ``clip`` > 0;
renders and cameras beside it; ``DIR/train.json`` / ``val.json``.

Every file named after an object uses :func:`curation.io.ids.file_stem` (an id is data, never a
path). A shard with fewer samples than the UltraShape loaders need is refused with the config
keys to raise, unless ``resample=True``: then each short set is drawn with replacement (a
larger surface set without) up to the loaders' counts, seeded per object, and every such
object is listed in ``export.json`` under ``resampled``.
"""

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from curation.errors import ConfigError
from curation.io.ids import file_stem
from curation.io.storage import Folder, folder
from schemas import io as sio

FORMATS = ("ultrashape", "hunyuan21")

# What the UltraShape-1.0 loaders need (objaverse_vae.py / objaverse_dit.py with their default configs).
US_SURFACE_UNIFORM = 300_000      # clean_surface_points[:300000] area-uniform ...
US_SURFACE_CURVATURE = 300_000    # ... [300000:] curvature-weighted; the loaders assert 600,000 rows
US_MIN_SDF_ROWS = 100_000         # each SDF set: rows drawn without replacement per item
US_N_VIEWS = 16                   # rgba/000.png .. 015.png: the DiT loader picks one at random

# UltraShape name -> (shard column prefix, config key whose count fills it)
_US_SDF_SETS = {"uniform_near": ("sdf_near_uniform", "sample.n_near_uniform"),
                "curvature_near": ("sdf_near_curvature", "sample.n_near_curvature"),
                "space": ("sdf_space", "sample.n_space")}


class ExportError(ConfigError):
    """The run cannot be exported as asked; the message says which config key or flag to change."""


def _rows(run: Folder):
    """Every samples row of a run folder, one at a time (as from :func:`schemas.io.table_row`)."""
    for shard in run.glob("samples"):
        tbl = run.read_parquet(shard)
        for i in range(tbl.num_rows):
            yield sio.table_row(tbl, i)


def _split(stems: list[str], val_fraction: float) -> tuple[list[str], list[str]]:
    """(train, val): a deterministic split, the val set chosen by a hash of the stem."""
    if not 0.0 <= val_fraction < 1.0:
        raise ExportError(f"--val-fraction must be in [0, 1), got {val_fraction}")
    order = sorted(stems, key=lambda s: hashlib.sha256(s.encode()).hexdigest())
    n_val = int(round(len(order) * val_fraction))
    val = set(order[:n_val])
    return sorted(s for s in stems if s not in val), sorted(val)


def _to_unit_cube(points: np.ndarray) -> np.ndarray:
    """(n, 3) normalized-frame points -> the UltraShape loaders' [0, 1] cube, float32."""
    return (points.astype(np.float32) * np.float32(0.5) + np.float32(0.5)).astype(np.float32)


def _draw(n_have: int, n_want: int, rng: np.random.Generator) -> np.ndarray:
    """Row indices making ``n_want`` rows out of ``n_have``: without replacement when enough, else with."""
    if n_have >= n_want:
        return np.sort(rng.choice(n_have, n_want, replace=False))
    return np.sort(rng.choice(n_have, n_want, replace=True))


def _object_rng(stem: str, seed: int) -> np.random.Generator:
    return np.random.default_rng([seed, int(hashlib.sha256(stem.encode()).hexdigest()[:15], 16)])


def ultrashape_arrays(row: dict, resample: bool = False, seed: int = 0) -> tuple[dict, dict]:
    """The UltraShape npz arrays of one samples row, and what was resampled ({} when nothing).

    Raises :class:`ExportError` naming the ``sample.*`` keys to raise when the row is short of
    the loaders' counts and ``resample`` is False.
    """
    arr = sio.row_arrays(row)
    stem = file_stem(row["uid"])
    rng = _object_rng(stem, seed)
    n_u = int(row["n_surface_uniform"])
    pts, nrm = arr["surface_points"], arr["surface_normals"]
    parts = {"uniform": (slice(0, n_u), US_SURFACE_UNIFORM, "sample.n_surface_uniform"),
             "curvature": (slice(n_u, len(pts)), US_SURFACE_CURVATURE, "sample.n_surface_curvature")}
    problems, resampled, surf_p, surf_n = [], {}, [], []
    for name, (sl, want, key) in parts.items():
        p, n = pts[sl], nrm[sl]
        if len(p) != want:
            if not resample and len(p) < want:
                problems.append(f"{key} is {len(p)}, the loaders need exactly {want}")
            idx = _draw(len(p), want, rng)
            p, n = p[idx], n[idx]
            resampled[f"surface_{name}"] = [int(len(pts[sl])), want]
        surf_p.append(p)
        surf_n.append(n)
    out = {"clean_surface_points": _to_unit_cube(np.concatenate(surf_p)),
           "clean_surface_normals": np.concatenate(surf_n).astype(np.float32)}
    for us_name, (col, key) in _US_SDF_SETS.items():
        p, v = arr[f"{col}_points"], arr[f"{col}_values"]
        if len(p) < US_MIN_SDF_ROWS:
            if not resample:
                problems.append(f"{key} is {len(p)}, the loaders need at least {US_MIN_SDF_ROWS}")
            idx = _draw(len(p), US_MIN_SDF_ROWS, rng)
            p, v = p[idx], v[idx]
            resampled[us_name] = [int(len(arr[f"{col}_points"])), US_MIN_SDF_ROWS]
        out[f"{us_name}_points"] = _to_unit_cube(p)
        out[f"{us_name}_sdf"] = (-(v.astype(np.float32)) * np.float32(0.5)).astype(np.float32)
    if problems and not resample:
        raise ExportError(f"object {row['uid']!r}: " + "; ".join(problems) + ". Re-run the funnel with larger "
                          "counts (e.g. --set sample.n_surface_uniform=300000) or pass --resample-with-replacement "
                          "to draw the short sets with replacement (recorded in export.json)")
    return out, resampled


def check_ultrashape(run_dir: str, resample: bool = False, renders: bool = True) -> None:
    """Refuse, before anything is written, a run the UltraShape loaders cannot read (see :func:`ultrashape_arrays`).

    Reads only the count columns and the list lengths of the shards.
    """
    import pyarrow.compute as pc

    cols = ["uid", "n_surface_uniform", "surface_points", *(f"{c}_points" for c, _ in _US_SDF_SETS.values())]
    run = folder(run_dir)
    for shard in run.glob("samples"):
        tbl = run.read_parquet(shard, columns=cols + (["render_png"] if renders else []))
        n = {c: pc.divide(pc.list_value_length(tbl.column(c)), 3).to_pylist() for c in cols[2:]}
        views = pc.fill_null(pc.list_value_length(tbl.column("render_png")), 0).to_pylist() if renders else None
        for i, uid in enumerate(tbl.column("uid").to_pylist()):
            if renders and views[i] != US_N_VIEWS:
                raise ExportError(f"object {uid!r} has {views[i]} stored views; the UltraShape DiT loader reads "
                                  f"{US_N_VIEWS} (run with render.enabled=true and render.n_views={US_N_VIEWS}), "
                                  "or pass --no-renders for a VAE-only export")
            if resample:
                continue
            n_u = tbl.column("n_surface_uniform")[i].as_py()
            counts = {"sample.n_surface_uniform": (n_u, US_SURFACE_UNIFORM),
                      "sample.n_surface_curvature": (n["surface_points"][i] - n_u, US_SURFACE_CURVATURE)}
            counts.update({key: (n[f"{col}_points"][i], US_MIN_SDF_ROWS) for col, key in _US_SDF_SETS.values()})
            short = [f"{k} is {have}, the loaders need {'exactly' if 'surface' in k else 'at least'} {want}"
                     for k, (have, want) in counts.items() if have < want]
            if short:
                raise ExportError(f"object {uid!r}: " + "; ".join(short) + ". Re-run the funnel with larger counts "
                                  "(e.g. --set sample.n_surface_uniform=300000) or pass --resample-with-replacement "
                                  "to draw the short sets with replacement (recorded in export.json)")


def _views(row: dict) -> list[bytes]:
    pngs = row.get("render_png") or []
    return list(pngs)


def export_ultrashape(run_dir: str, to: str, val_fraction: float = 0.0, resample: bool = False, seed: int = 0,
                      renders: bool = True, command: list[str] | None = None) -> int:
    """Write the UltraShape-1.0 layout (module docstring) of every accepted object; returns how many.

    ``renders=False`` leaves out ``render.json`` and the views (the VAE needs none; the DiT does).
    With renders on, every object must have 16 stored views (``render.enabled``, ``render.n_views``).
    """
    check_ultrashape(run_dir, resample=resample, renders=renders)
    run, out = Folder(run_dir), Path(to).resolve()
    sample_root, render_root = out / "sample", out / "renders"
    sample_root.mkdir(parents=True, exist_ok=True)
    uid_of, render_map, resampled = {}, {}, {}
    for row in _rows(run):
        stem = file_stem(row["uid"])
        if stem in uid_of:
            raise ExportError(f"uids {uid_of[stem]!r} and {row['uid']!r} map to the same file stem {stem!r}")
        views = _views(row) if renders else []
        arrays, res = ultrashape_arrays(row, resample=resample, seed=seed)
        np.savez(sample_root / f"{stem}.npz", **arrays)
        if res:
            resampled[stem] = res
        if views:
            folder = render_root / stem
            rgba = folder / stem / "rgba"
            rgba.mkdir(parents=True, exist_ok=True)
            for i, data in enumerate(views):
                (rgba / f"{i:03d}.png").write_bytes(data)
            render_map[stem] = str(folder)
        uid_of[stem] = row["uid"]
    train, val = _split(list(uid_of), val_fraction)
    (out / "train.json").write_text(json.dumps(train))
    (out / "val.json").write_text(json.dumps(val))
    if renders:
        (out / "render.json").write_text(json.dumps(render_map, indent=1, sort_keys=True))
    _write_manifest(out, run, "ultrashape", uid_of, resampled, command,
                    {"resample_with_replacement": resample, "seed": seed, "renders": renders})
    return len(uid_of)


def export_hunyuan21(run_dir: str, to: str, clip: float = 0.0, val_fraction: float = 0.0,
                     command: list[str] | None = None) -> int:
    """Write the Hunyuan3D-2.1 per-object layout (module docstring); returns how many objects."""
    run, out = Folder(run_dir), Path(to).resolve()
    out.mkdir(parents=True, exist_ok=True)
    uid_of = {}
    for row in _rows(run):
        stem = file_stem(row["uid"])
        if stem in uid_of:
            raise ExportError(f"uids {uid_of[stem]!r} and {row['uid']!r} map to the same file stem {stem!r}")
        d = out / stem
        _hunyuan_object(row, d, clip)
        mesh = row.get("mesh_path")
        if mesh and (_inside(run.root, run / mesh) if run.local else _inside_posix(mesh)) and run.is_file(run / mesh):
            _write_ply(run.read_bytes(run / mesh), mesh, d / "watertight_mesh.ply")
        uid_of[stem] = row["uid"]
    train, val = _split(list(uid_of), val_fraction)
    (out / "train.json").write_text(json.dumps(train))
    (out / "val.json").write_text(json.dumps(val))
    _write_manifest(out, run, "hunyuan21", uid_of, {}, command, {"clip": clip})
    return len(uid_of)


def _write_ply(data: bytes, name: str, to: Path) -> None:
    """The stored mesh as binary PLY: a GLB (``curation.io.meshfile``) decoded, a PLY of an earlier run copied."""
    from curation.io.meshfile import decode_glb, ply_bytes

    to.write_bytes(ply_bytes(*decode_glb(data)) if name.endswith(".glb") else data)


def _inside(root: Path, path: Path) -> bool:
    return os.path.commonpath([root.resolve(), path.resolve()]) == str(root.resolve())


def _inside_posix(rel: str) -> bool:
    """A relative path that stays inside its folder (object storage: no links, so a lexical check)."""
    import posixpath

    norm = posixpath.normpath(rel)
    return not (norm.startswith(("/", "../")) or norm == ".." or "://" in rel)


def _hunyuan_object(row: dict, d: Path, clip: float) -> None:
    arr = sio.row_arrays(row)
    n_u = int(row["n_surface_uniform"])
    surf = np.concatenate([arr["surface_points"], arr["surface_normals"]], axis=1).astype(np.float32)

    def with_sdf(*names):
        pts = np.concatenate([arr[f"sdf_{n}_points"] for n in names])
        sdf = -np.concatenate([arr[f"sdf_{n}_values"] for n in names])
        if clip > 0:
            sdf = np.clip(sdf, -clip, clip)
        return np.concatenate([pts, sdf[:, None]], axis=1).astype(np.float32)

    d.mkdir(parents=True, exist_ok=True)
    np.savez(d / "samples.npz", surface=surf[:n_u], sharp_surface=surf[n_u:],
             near_surface_points=with_sdf("near_uniform", "near_curvature"), volume_rand_points=with_sdf("space"),
             bounds=np.float32(1.05))
    pngs = _views(row)
    for i, data in enumerate(pngs):
        (d / f"render_{i:03d}.png").write_bytes(data)
    if pngs:
        cams = np.asarray(row["render_cam2world"], dtype=np.float32).reshape(-1, 4, 4)
        (d / "cameras.json").write_text(json.dumps({"cam2world_opencv": cams.tolist(),
                                                    "fov_deg": row.get("render_fov_deg")}))


def _write_manifest(out: Path, run: Folder, fmt: str, uid_of: dict, resampled: dict, command, options: dict) -> None:
    fp = run.read_text(run / "fingerprint.txt").strip() if run.is_file(run / "fingerprint.txt") else None
    (out / "export.json").write_text(json.dumps({
        "format": fmt, "run": run.resolved().uri, "config_fingerprint": fp, "objects": len(uid_of),
        "command": command, "options": options,
        "uids": dict(sorted(uid_of.items())), "resampled": resampled}, indent=1))
