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


def _rows_from_mesh(path: str | None) -> tuple[pa.Table, pa.Table]:
    """One object sampled at the default counts: (contract table, same rows with true float32 arrays)."""
    from curation.config import load_config
    from curation.engine.driver import run_one
    from curation.engine.sink import samples_row

    if path is None:
        import trimesh

        path = str(Path(tempfile.mkdtemp()) / "sphere.obj")
        trimesh.creation.icosphere(5).export(path)
    cfg = load_config(None, ["repair.resolution=512", "engine.stages=load,normalize,repair,render,sample"])
    rec = run_one(cfg, path, isolate=False)
    if rec.status != "accepted":
        raise SystemExit(f"{path}: {rec.status} {rec.reason} {rec.message}")
    raw = {k: v for k, v in rec.out.items()}
    contract = sio.to_table([samples_row(rec, "bench")], "samples")
    rec.out = raw
    row32 = samples_row(rec, "bench")
    for k in FLOAT_ARRAY_COLUMNS:
        if k in raw and raw[k] is not None:
            row32[k] = np.asarray(raw[k], dtype=np.float32)
    schema32 = pa.schema([pa.field(f.name, pa.list_(pa.float32())) if f.name in FLOAT_ARRAY_COLUMNS else f
                          for f in contract.schema])
    cols = {f.name: pa.array([sio._arrow_value(row32.get(f.name), f.type)], type=f.type) for f in schema32}
    return contract, pa.table(cols, schema=schema32)


def _per_column(path: Path) -> dict[str, int]:
    md = pq.read_metadata(path)
    out: dict[str, int] = {}
    for g in range(md.num_row_groups):
        rg = md.row_group(g)
        for j in range(rg.num_columns):
            c = rg.column(j)
            top = c.path_in_schema.split(".")[0]
            out[top] = out.get(top, 0) + c.total_compressed_size
    return out


def _size(tbl: pa.Table, **kw) -> int:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "x.parquet"
        pq.write_table(tbl, p, **kw)
        return p.stat().st_size


def _contract(tbl: pa.Table) -> int:
    with tempfile.TemporaryDirectory() as d:
        return sio.write_table(tbl, Path(d) / "x.parquet", "samples", "bench", row_group_size=1).stat().st_size


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shards", help="a samples folder: per-column MiB per object of real shards")
    ap.add_argument("--mesh", help="a mesh to sample for the encoding comparison (default: an icosphere)")
    args = ap.parse_args()
    if args.shards:
        files = sorted(Path(args.shards).glob("*.parquet"))
        n = sum(pq.read_metadata(f).num_rows for f in files)
        cols: dict[str, int] = {}
        for f in files:
            for k, v in _per_column(f).items():
                cols[k] = cols.get(k, 0) + v
        total = sum(f.stat().st_size for f in files)
        print(f"{len(files)} shards, {n} objects, {total / n / 2**20:.2f} MiB per object on disk")
        for k, v in sorted(cols.items(), key=lambda kv: -kv[1])[:12]:
            print(f"  {k:<28} {v / n / 2**20:>8.2f} MiB/object")
        return
    tbl, f32 = _rows_from_mesh(args.mesh)
    variants = {
        "contract (f16 normals+values, BYTE_STREAM_SPLIT, zstd)": _contract(tbl),
        "contract encoding, all arrays float32": _contract(f32),
        "pyarrow defaults (dictionary, snappy), all float32": _size(f32),
        "no dictionary, zstd, plain, all float32": _size(f32, use_dictionary=False, compression="zstd"),
    }
    base = variants["contract (f16 normals+values, BYTE_STREAM_SPLIT, zstd)"]
    print(f"one object, {sum(len(tbl.column(c)[0]) for c in FLOAT_ARRAY_COLUMNS if c.endswith('_points')) // 3:,} points")
    print(f"{'variant':<58} {'MiB/object':>11} {'ratio':>7}")
    for name, size in variants.items():
        print(f"{name:<58} {size / 2**20:>11.2f} {size / base:>7.2f}")
    print(f"float16 step near 1.0: {float(np.spacing(np.float16(1.0))):.1e} (so coordinates stay float32); "
          f"near 0.01: {float(np.spacing(np.float16(0.01))):.1e}; near 0.05: {float(np.spacing(np.float16(0.05))):.1e}")


if __name__ == "__main__":
    main()
