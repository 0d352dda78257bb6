"""Round trips of the samples and ledger tables through Parquet."""

import datetime as dt

import numpy as np
import pyarrow.parquet as pq
import pytest

from schemas import io as sio
from schemas.samples import SCHEMA, SDF_SETS, sdf_columns
from schemas.version import SCHEMA_VERSION


def _sample_row(rng, n=64, m=32):
    row = dict(uid="u1", sha256="ab" * 32, source_uri="/x/a.obj", license="CC0-1.0", config_fingerprint="f" * 16,
               center=[0.1, 0.2, 0.3], scale=2.5, rotation=list(np.eye(3).reshape(-1)), n_surface_uniform=n // 2,
               surface_points=rng.uniform(-1, 1, (n, 3)).astype(np.float32),
               surface_normals=rng.normal(size=(n, 3)).astype(np.float16), n_occupied_voxels_128=17)
    for name in SDF_SETS:
        p, v = sdf_columns(name)
        row[p] = rng.uniform(-1, 1, (m, 3)).astype(np.float32)
        row[v] = rng.normal(size=m).astype(np.float16)
    return row


def test_samples_round_trip_keeps_arrays_exactly(tmp_path):
    rng = np.random.default_rng(0)
    rows = [_sample_row(rng), _sample_row(rng)]
    path = sio.write_table(sio.to_table(rows, "samples"), tmp_path / "s.parquet", "samples", "f" * 16)
    tbl = sio.read_table(path)
    assert tbl.schema.equals(SCHEMA, check_metadata=False)
    for i, row in enumerate(rows):
        back = sio.row_arrays(sio.table_row(tbl, i))
        np.testing.assert_array_equal(back["surface_points"], row["surface_points"])
        np.testing.assert_array_equal(back["surface_normals"], row["surface_normals"].astype(np.float32))
        np.testing.assert_array_equal(back["sdf_space_values"], row["sdf_space_values"].astype(np.float32))
        assert back["surface_points"].shape == (64, 3) and back["rotation"].shape == (3, 3)


def test_every_file_carries_version_fingerprint_and_package(tmp_path):
    rng = np.random.default_rng(1)
    path = sio.write_table(sio.to_table([_sample_row(rng)], "samples"), tmp_path / "s.parquet", "samples", "abc")
    md = sio.read_metadata(path)
    assert md["schema_version"] == SCHEMA_VERSION and md["config_fingerprint"] == "abc"
    assert md["package_version"] and md["table"] == "samples"


def test_float_arrays_use_byte_stream_split_without_dictionary(tmp_path):
    rng = np.random.default_rng(2)
    path = sio.write_table(sio.to_table([_sample_row(rng, n=4096)], "samples"), tmp_path / "s.parquet", "samples", "x")
    meta = pq.ParquetFile(path).metadata.row_group(0)
    for j in range(meta.num_columns):
        col = meta.column(j)
        if col.path_in_schema == "surface_points.list.element":
            assert "BYTE_STREAM_SPLIT" in col.encodings
            assert not any("DICT" in e for e in col.encodings)
            break
    else:
        pytest.fail("surface_points column not found")


def test_ledger_round_trip(tmp_path):
    row = dict(uid="u", sha256="s", source_uri="/a", status="rejected", reason="load.corrupt", message="bad",
               attempts=1, config_fingerprint="f", finished_at=dt.datetime.now(dt.timezone.utc),
               seconds={"load": 0.5}, metrics={"load.bytes": 10.0}, info="{}")
    path = sio.write_table(sio.to_table([row], "ledger"), tmp_path / "l.parquet", "ledger", "f")
    back = sio.read_table(path).to_pylist()[0]
    assert back["reason"] == "load.corrupt" and dict(back["seconds"]) == {"load": 0.5}


def test_incompatible_major_version_is_refused(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    path = sio.write_table(sio.to_table([_sample_row(rng)], "samples"), tmp_path / "s.parquet", "samples", "x")
    monkeypatch.setattr(sio, "SCHEMA_VERSION", "2.0")
    with pytest.raises(ValueError, match="incompatible"):
        sio.read_table(path)
