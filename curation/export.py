"""Export accepted objects to the per-object ``.npz`` layout the public UltraShape trainer reads.

The stock trainer (Hunyuan3D-2.1 / Step1X-3D lineage) reads
``{npz_dir}/{uid}/samples.npz`` with keys ``surface`` (N, 6: xyz + normal,
area-uniform), ``sharp_surface`` (N, 6: curvature-weighted), ``near_surface_points``
(K, 4: xyz + sdf) and ``volume_rand_points`` (M, 4), uid lists in
``{root_dir}/train.json`` (and ``val.json``), and condition images beside the npz.
Its SDF convention is positive inside, so the exporter negates the shards'
negative-inside values (and clips them to a TSDF band with ``clip`` > 0).
"""

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from schemas import io as sio


def export_object(row: dict, out: Path, clip: float = 0.0) -> None:
    """Write one samples row (as from :func:`schemas.io.table_row`) to ``out/<uid>/``."""
    arr = sio.row_arrays(row)
    n_u = int(row["n_surface_uniform"])
    surf = np.concatenate([arr["surface_points"], arr["surface_normals"]], axis=1).astype(np.float32)

    def with_sdf(*names):
        pts = np.concatenate([arr[f"sdf_{n}_points"] for n in names])
        sdf = -np.concatenate([arr[f"sdf_{n}_values"] for n in names])
        if clip > 0:
            sdf = np.clip(sdf, -clip, clip)
        return np.concatenate([pts, sdf[:, None]], axis=1).astype(np.float32)

    d = out / row["uid"]
    d.mkdir(parents=True, exist_ok=True)
    np.savez(d / "samples.npz", surface=surf[:n_u], sharp_surface=surf[n_u:],
             near_surface_points=with_sdf("near_uniform", "near_curvature"), volume_rand_points=with_sdf("space"),
             bounds=np.float32(1.05))
    pngs = row.get("render_png") or []
    for i, data in enumerate(pngs):
        (d / f"render_{i:03d}.png").write_bytes(data)
    if pngs:
        cams = np.asarray(row["render_cam2world"], dtype=np.float32).reshape(-1, 4, 4)
        (d / "cameras.json").write_text(json.dumps({"cam2world_opencv": cams.tolist(),
                                                    "fov_deg": row.get("render_fov_deg")}))


def export_ultrashape(run_dir: str, to: str, clip: float = 0.0, val_fraction: float = 0.0) -> int:
    """Export every accepted object of a run folder; returns how many."""
    run, out = Path(run_dir), Path(to)
    out.mkdir(parents=True, exist_ok=True)
    uids = []
    for shard in sorted((run / "samples").glob("*.parquet")):
        tbl = pq.read_table(shard)
        for i in range(tbl.num_rows):
            row = sio.table_row(tbl, i)
            export_object(row, out, clip)
            mesh = row.get("mesh_path")
            if mesh and (run / mesh).is_file():
                shutil.copyfile(run / mesh, out / row["uid"] / "watertight_mesh.ply")
            uids.append(row["uid"])
    uids.sort()
    n_val = int(round(len(uids) * val_fraction))
    (out / "train.json").write_text(json.dumps(uids[n_val:]))
    (out / "val.json").write_text(json.dumps(uids[:n_val]))
    return len(uids)
