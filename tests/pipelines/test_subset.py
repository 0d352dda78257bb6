"""pipelines.subset: a train / held-out split of shards by uid, written through ``schemas/``."""

import numpy as np
import pytest

from schemas import io as schemas_io

from pipelines.data import iter_rows
from pipelines.subset import main, select_rows


def test_subset_keeps_chosen_rows_in_order_and_whole(sphere_shards, tmp_path):
    main(["--data", str(sphere_shards), "--uids", "sphere-6,sphere-1", "--out", str(tmp_path)])
    rows = list(iter_rows(tmp_path))
    assert [r["uid"] for r in rows] == ["sphere-6", "sphere-1"]
    src = {r["uid"]: r for r in iter_rows(sphere_shards)}
    for r in rows:
        for col in ("surface_points", "sdf_space_values", "sdf_near_uniform_points"):
            np.testing.assert_array_equal(r[col], src[r["uid"]][col])
    assert schemas_io.read_metadata(tmp_path / "part-0.parquet")["config_fingerprint"] == "test"


def test_subset_names_unknown_uids(sphere_shards):
    with pytest.raises(ValueError, match="nope"):
        select_rows(sphere_shards, ["sphere-0", "nope"])
