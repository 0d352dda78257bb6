"""MB per object in the samples shards: the contract's encoding against Parquet's defaults.

    python bench/bench_shard_size.py [--shards OUT/samples] [--mesh PATH]

With ``--shards`` it measures the rows of an existing run; otherwise it samples one
mesh (default: an icosphere; ``--mesh`` for a corpus file) at the default counts
(1.9M points). Each variant writes the same rows; the table prints MiB per object
and the ratio to the contract's encoding, plus the float16 precision it relies on.
"""

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from schemas import io as sio  # noqa: E402
from schemas.samples import FLOAT_ARRAY_COLUMNS  # noqa: E402


def _rows_from_mesh(path: str | None) -> pa.Table:
    from curation.config import RunConfig
    from curation.engine import run_one

    if path is None:
        import trimesh

        path = str(Path(tempfile.mkdtemp()) / "sphere.obj")
        trimesh.creation.icosphere(5).export(path)
    rec = run_one(RunConfig(), path, isolate=False)
    if rec.status != "accepted":
        raise SystemExit(f"{path}: {rec.status} {rec.reason} {rec.message}")
    from curation.sink import samples_row

    return sio.to_table([samples_row(rec, "bench")], "samples")


def _size(tbl: pa.Table, **kw) -> int:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "x.parquet"
        pq.write_table(tbl, p, **kw)
        return p.stat().st_size


def _contract(tbl: pa.Table) -> int:
    with tempfile.TemporaryDirectory() as d:
        return sio.write_table(tbl, Path(d) / "x.parquet", "samples", "bench", row_group_size=1).stat().st_size


def _all_float32(tbl: pa.Table) -> pa.Table:
    cols = {}
    for name in tbl.column_names:
        col = tbl.column(name)
        if name in FLOAT_ARRAY_COLUMNS:
            col = col.cast(pa.list_(pa.float32()))
        cols[name] = col
    return pa.table(cols)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shards")
    ap.add_argument("--mesh")
    args = ap.parse_args()
    tbl = sio.read_table(args.shards) if args.shards else _rows_from_mesh(args.mesh)
    n = tbl.num_rows
    f32 = _all_float32(tbl)
    variants = {
        "contract (f16 normals+values, BYTE_STREAM_SPLIT, zstd)": _contract(tbl),
        "same, all float32": _contract(f32),
        "pyarrow defaults (dictionary, snappy), all float32": _size(f32),
        "pyarrow defaults, contract dtypes": _size(tbl),
        "no dictionary, zstd, all float32 (plain)": _size(f32, use_dictionary=False, compression="zstd"),
    }
    base = variants["contract (f16 normals+values, BYTE_STREAM_SPLIT, zstd)"]
    points = sum(len(tbl.column(c)[0]) for c in FLOAT_ARRAY_COLUMNS if c.endswith("_points") and c in tbl.column_names) // 3
    print(f"rows: {n}   points per object: {points:,}")
    print(f"{'variant':<58} {'MiB/object':>11} {'ratio':>7}")
    for name, size in variants.items():
        print(f"{name:<58} {size / n / 2**20:>11.2f} {size / base:>7.2f}")
    step16 = float(np.spacing(np.float16(1.0)))
    print(f"float16 step near 1.0: {step16:.1e} (coordinates stay float32); near 0.01: "
          f"{float(np.spacing(np.float16(0.01))):.1e}; near 0.05: {float(np.spacing(np.float16(0.05))):.1e}")


if __name__ == "__main__":
    main()
