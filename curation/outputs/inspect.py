"""``curate inspect``: what a shard or an output folder holds, and a picture of one object.

The picture has three panels: surface points seen from the front (+Z) and from
the side (+X), shaded by normal, and the SDF samples within a thin slab around
z = 0, coloured by sign (red inside, blue outside, darker = farther).
"""

import posixpath
from pathlib import Path

import numpy as np

from curation.io.storage import Folder, is_remote
from schemas import io as sio

_STAT_COLS = ["uid", "n_faces_in", "n_faces", "n_components", "area", "volume", "n_occupied_voxels_128",
              "canonical_method", "was_watertight"]


def inspect_path(path: str, png: str | None = None, uid: str | None = None) -> str:
    """``path``: an output folder or one shard, local or on object storage (``s3://``, ``gs://``, ``hf://``)."""
    remote = is_remote(path)
    one = path.rstrip("/").endswith(".parquet") if remote else not Path(path).is_dir()
    if one:
        parent, name = posixpath.split(path.rstrip("/")) if remote else (Path(path).parent, Path(path).name)
        run = Folder(parent)
        shards = [run / name]
    else:
        run = Folder(path)
        shards = run.glob("samples")
    lines = []
    if shards:
        md = run.metadata(shards[0])
        lines.append(f"schema version: {md.get('schema_version')}   config fingerprint: "
                     f"{md.get('config_fingerprint')}   package: {md.get('package_version')}")
    rows = sum(run.parquet_metadata(s).num_rows for s in shards)
    lines.append(f"samples shards: {len(shards)}   rows: {rows}")
    lines += _object_table(run, shards)
    if not one and run.is_dir("ledger"):
        from curation.outputs.report import format_funnel, funnel
        from curation.engine.sink import read_ledger

        lines += ["", "ledger:", format_funnel(funnel(read_ledger(run)))]
    if png:
        lines.append(draw_object(shards, png, uid, run=run))
    return "\n".join(lines)


def _object_table(run: Folder, shards: list) -> list[str]:
    out = [f"{'uid':<18} {'faces in':>9} {'faces':>8} {'parts':>5} {'area':>7} {'volume':>7} {'vox128':>7} "
           f"{'canon':>9} {'closed':>6}"]
    for s in shards:
        cols = [c for c in _STAT_COLS if c in run.parquet_metadata(s).schema.to_arrow_schema().names]
        for r in run.read_parquet(s, columns=cols).to_pylist():
            out.append(f"{str(r['uid'])[:18]:<18} {r['n_faces_in'] or 0:>9} {r['n_faces'] or 0:>8} "
                       f"{r['n_components'] or 0:>5} {r['area'] or 0:>7.3f} {r['volume'] or 0:>7.3f} "
                       f"{r['n_occupied_voxels_128']:>7} {str(r.get('canonical_method')):>9} "
                       f"{str(r.get('was_watertight')):>6}")
    return out


def _find_row(shards: list, uid: str | None, run: Folder | None = None) -> dict:
    for s in shards:
        tbl = (run or Folder(Path(s).parent)).read_parquet(s)
        uids = tbl.column("uid").to_pylist()
        for i, u in enumerate(uids):
            if uid is None or u == uid or u.startswith(uid):
                return sio.row_arrays(sio.table_row(tbl, i)) | {"uid": u}
    raise SystemExit(f"curate inspect: no object {uid!r} in {len(shards)} shard(s)")


def draw_object(shards: list, png: str, uid: str | None = None, size: int = 384, run: Folder | None = None) -> str:
    """Write the three-panel picture of one object; returns a line saying where."""
    from PIL import Image, ImageDraw

    row = _find_row(shards, uid, run)
    pts, nrm = row["surface_points"], row["surface_normals"]
    f, s = nrm[:, 2] > 0, nrm[:, 0] > 0  # back-face culling: only samples facing the viewer
    front = _splat(pts[f][:, [0, 1]], pts[f, 2], _shade(nrm[f]), size)  # from +Z: x right, nearest = largest z
    side = _splat(np.stack([-pts[s, 2], pts[s, 1]], 1), pts[s, 0], _shade(nrm[s]), size)  # from +X: -z right
    panels = [front, side, _sdf_slice(row, size)]
    img = Image.new("RGB", (3 * size, size + 24), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    for k, (panel, title) in enumerate(zip(panels, ("surface, front (+Z)", "surface, side (+X)",
                                                    "SDF |z|<0.02: red in, blue out"))):
        img.paste(Image.fromarray(panel), (k * size, 24))
        draw.text((k * size + 6, 6), title, fill=(0, 0, 0))
    draw.text((3 * size - 200, 6), f"uid {row['uid'][:16]}", fill=(80, 80, 80))
    img.save(png)
    return f"picture of {row['uid']} written to {png}"


def _shade(normals: np.ndarray) -> np.ndarray:
    light = np.array([0.3, 0.5, 0.8])
    lam = np.clip(normals @ (light / np.linalg.norm(light)), 0, 1)
    g = (60 + 190 * lam).astype(np.uint8)
    return np.stack([g, g, g], axis=1)


def _splat(xy: np.ndarray, depth: np.ndarray, colors: np.ndarray, size: int) -> np.ndarray:
    """Draw points (x right, y up in [-1, 1]) into an image, nearest (largest ``depth``) on top."""
    img = np.full((size, size, 3), 255, np.uint8)
    px = np.clip(((xy[:, 0] + 1) * 0.5 * (size - 1)).astype(int), 0, size - 1)
    py = np.clip(((1 - xy[:, 1]) * 0.5 * (size - 1)).astype(int), 0, size - 1)
    order = np.argsort(depth)  # far first, so the nearest point of a pixel is drawn last
    for dy, dx in ((0, 0), (0, 1), (1, 0), (1, 1)):  # 2x2 splats close the gaps between samples
        img[np.minimum(py[order] + dy, size - 1), np.minimum(px[order] + dx, size - 1)] = colors[order]
    return img


def _sdf_slice(row: dict, size: int) -> np.ndarray:
    pts, vals = [], []
    for name in ("near_uniform", "near_curvature", "space"):
        p, v = row.get(f"sdf_{name}_points"), row.get(f"sdf_{name}_values")
        if p is not None:
            pts.append(p)
            vals.append(v)
    pts, vals = np.concatenate(pts), np.concatenate(vals)
    keep = np.abs(pts[:, 2]) < 0.02
    pts, vals = pts[keep], vals[keep]
    t = np.clip(np.abs(vals) / 0.3, 0, 1)
    red = np.stack([220 - 120 * t, 40 * (1 - t), 40 * (1 - t)], 1)
    blue = np.stack([40 * (1 - t), 90 * (1 - t) + 40, 230 - 120 * t], 1)
    colors = np.where((vals < 0)[:, None], red, blue).astype(np.uint8)
    return _splat(pts[:, [0, 1]], -np.abs(vals), colors, size)
