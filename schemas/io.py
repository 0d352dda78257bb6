"""Parquet read/write for the samples and ledger tables.

Every file carries key-value metadata: ``schema_version``, ``config_fingerprint``,
``package_version`` and ``table`` (samples | ledger). Writes are atomic: a
temporary name in the same folder, then ``os.replace``.

Float arrays use BYTE_STREAM_SPLIT with zstd and no dictionary: Parquet's default
dictionary encoding inflates float columns (600K points: 42 MiB vs 23 MiB).
"""

import os
import uuid
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from schemas import ledger as ledger_schema
from schemas import samples as samples_schema
from schemas.version import SCHEMA_VERSION

TABLES = {"samples": samples_schema.SCHEMA, "ledger": ledger_schema.SCHEMA}
PACKAGE_VERSION = "0.1.0"


def file_metadata(table: str, fingerprint: str) -> dict[bytes, bytes]:
    """Key-value metadata stamped on every file."""
    return {b"schema_version": SCHEMA_VERSION.encode(), b"config_fingerprint": fingerprint.encode(),
            b"package_version": PACKAGE_VERSION.encode(), b"table": table.encode()}


def to_table(rows: list[dict], table: str) -> pa.Table:
    """Build an Arrow table of ``table``'s schema from row dicts (missing keys -> null)."""
    schema = TABLES[table]
    cols = {}
    for field in schema:
        vals = [_arrow_value(r.get(field.name), field.type) for r in rows]
        cols[field.name] = pa.array(vals, type=field.type)
    return pa.table(cols, schema=schema)


def _arrow_value(v, typ: pa.DataType):
    if isinstance(v, np.ndarray):
        return v.reshape(-1)
    if isinstance(v, dict) and pa.types.is_map(typ):
        return list(v.items())
    return v


def write_table(tbl: pa.Table, path: str | Path, table: str, fingerprint: str, row_group_size: int = 8,
                extra_metadata: dict[str, str] | None = None) -> Path:
    """Write ``tbl`` atomically to ``path`` with the contract's encodings and metadata (plus ``extra_metadata``).

    ``path`` may instead be a writable binary file object (``curation.io.storage`` serializes a file
    for object storage in memory, then uploads it whole); it is written and left open."""
    target = None if isinstance(path, (str, os.PathLike)) else path
    if target is None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
    md = file_metadata(table, fingerprint)
    md.update({k.encode(): v.encode() for k, v in (extra_metadata or {}).items()})
    tbl = tbl.replace_schema_metadata(md)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp") if target is None else None
    kw = {}
    if table == "samples":
        float_cols = [f"{c}.list.element" for c in samples_schema.FLOAT_ARRAY_COLUMNS]
        kw = dict(use_dictionary=[c for c in tbl.column_names if c not in samples_schema.FLOAT_ARRAY_COLUMNS],
                  column_encoding={c: "BYTE_STREAM_SPLIT" for c in float_cols})
    if target is not None:
        pq.write_table(tbl, target, compression="zstd", row_group_size=row_group_size, **kw)
        return target
    pq.write_table(tbl, tmp, compression="zstd", row_group_size=row_group_size, **kw)
    os.replace(tmp, path)
    return path


def read_metadata(path: str | Path) -> dict[str, str]:
    """The key-value metadata of a Parquet file written by :func:`write_table`."""
    md = pq.read_metadata(path).metadata or {}
    return {k.decode(): v.decode() for k, v in md.items() if not k.startswith(b"ARROW")}


def read_table(path: str | Path, columns: list[str] | None = None) -> pa.Table:
    """Read one file (or a folder of files) checking the schema version's major part."""
    path = Path(path)
    files = sorted(path.glob("*.parquet")) if path.is_dir() else [path]
    tables = []
    for f in files:
        md = read_metadata(f)
        major = md.get("schema_version", "0").split(".")[0]
        if major != SCHEMA_VERSION.split(".")[0]:
            raise ValueError(f"{f}: schema version {md.get('schema_version')} is incompatible with {SCHEMA_VERSION}; "
                             "re-run the funnel or read it with a matching package version")
        tables.append(pq.read_table(f, columns=columns))
    if not tables:
        return None
    return pa.concat_tables(tables, promote_options="default")


def row_arrays(row: dict) -> dict[str, np.ndarray]:
    """Reshape one samples row's flattened arrays: points (n, 3), normals (n, 3), values (n,).

    ``row`` is a dict as from ``Table.to_pylist()`` or a single-row slice converted
    with :func:`table_row`. float16 columns are returned as float32.
    """
    out = {}
    for name in samples_schema.FLOAT_ARRAY_COLUMNS:
        v = row.get(name)
        if v is None:
            continue
        a = np.asarray(v, dtype=np.float32)
        out[name] = a if name.endswith("_values") else a.reshape(-1, 3 if "cam2world" not in name else 16)
    out["rotation"] = np.asarray(row["rotation"], dtype=np.float64).reshape(3, 3)
    out["center"] = np.asarray(row["center"], dtype=np.float64)
    return out


def table_row(tbl: pa.Table, i: int) -> dict:
    """Row ``i`` of a samples table as a dict of numpy arrays and scalars (fast, no Python lists)."""
    out = {}
    for name in tbl.column_names:
        col = tbl.column(name).slice(i, 1).combine_chunks()
        if pa.types.is_list(col.type) and pa.types.is_floating(col.type.value_type):
            out[name] = None if col.null_count else col.values.to_numpy(zero_copy_only=False)
        else:
            out[name] = col.to_pylist()[0]
    return out
