"""Copy chosen rows (by uid) of samples shards into one new shard, through ``schemas.io``.

Used to split a ``curate run`` output into a training set and a held-out set:

    python -m pipelines.subset --data runs/funnel/run --uids corpus-spot,synth-mug --out runs/funnel/train

The rows keep every column; the new file carries the source files' config fingerprint.
Unknown uids are an error (naming them), so a split cannot silently shrink.
"""

import argparse
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc

from schemas import io as schemas_io

from pipelines.data import check_version, list_shards


def select_rows(data: str | Path, uids: list[str]) -> tuple[pa.Table, str]:
    """Rows of ``data``'s shards whose uid is in ``uids``, in the order of ``uids`` -> (table, fingerprint)."""
    parts, fingerprint = [], "subset"
    for f in list_shards(data):
        check_version(f)
        tbl = schemas_io.read_table(f)
        fingerprint = schemas_io.read_metadata(f).get("config_fingerprint", fingerprint)
        parts.append(tbl.filter(pc.is_in(tbl["uid"], value_set=pa.array(uids))))
    tbl = pa.concat_tables(parts)
    found = tbl["uid"].to_pylist()
    missing = [u for u in uids if u not in found]
    if missing:
        raise ValueError(f"uids not in {data}: {missing}; present: {sorted(found)}")
    order = [found.index(u) for u in uids]
    return tbl.take(pa.array(order)), fingerprint


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="a shard folder or a `curate run` output folder")
    ap.add_argument("--uids", required=True, help="comma-separated uids")
    ap.add_argument("--out", required=True, help="output folder (writes part-0.parquet)")
    a = ap.parse_args(argv)
    uids = [u for u in a.uids.split(",") if u]
    tbl, fp = select_rows(a.data, uids)
    path = schemas_io.write_table(tbl, Path(a.out) / "part-0.parquet", "samples", fp, row_group_size=1)
    print(f"wrote {tbl.num_rows} rows to {path}")


if __name__ == "__main__":
    main()
