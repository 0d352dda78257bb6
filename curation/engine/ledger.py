"""Reading the ledger of an output folder: its live files, its rows, the current row per input.

Kept apart from the sink (which writes) so that ``curate report`` and other readers import only
pyarrow: the sink pulls in the whole funnel.
"""

import json
from pathlib import Path  # noqa: F401 - type hints

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.io.storage import folder

LEDGER, HISTORY = "ledger", "history"
COMPACT_PREFIX = "compact-"     # a compacted ledger file; its metadata names the files it replaces


def ledger_files(out_dir) -> tuple[list[Path], list[Path]]:
    """(live ledger files, files a compacted file replaces).

    A compacted file (``compact-*.parquet``) names in its metadata (``replaces``) the files it was made
    from; those are deleted after it is in place, and skipped until they are, so that a compaction cut
    short at any moment (SIGKILL included) never counts a row twice or loses one.
    """
    out = folder(out_dir)
    files = out.glob(LEDGER)
    replaced: set[str] = set()
    for f in files:
        if f.name.startswith(COMPACT_PREFIX):
            replaced.update(json.loads(out.metadata(f).get("replaces", "[]")))
    return [f for f in files if f.name not in replaced], [f for f in files if f.name in replaced]


def read_ledger(out_dir, include_history: bool = False, columns: list[str] | None = None) -> pa.Table | None:
    """All ledger rows of an output folder (current files; plus history if asked); ``columns`` to read fewer.
    ``out_dir``: a local folder, an ``s3://``/``gs://``/``hf://`` URL or a ``curation.io.storage.Folder``."""
    out = folder(out_dir)
    files, _ = ledger_files(out)
    if include_history:
        files += out.glob(HISTORY, "ledger-*.parquet")
    tables = [out.read_parquet(f, columns=columns) for f in files]
    return pa.concat_tables(tables) if tables else None


def current_rows(tbl: pa.Table) -> tuple[pa.Table, pa.Table]:
    """Split ledger rows into the current one per source_uri (the latest) and the superseded rest."""
    if tbl is None or tbl.num_rows == 0:
        return tbl, None
    order = pc.sort_indices(tbl, [("source_uri", "ascending"), ("finished_at", "descending")])
    tbl = tbl.take(order)
    uris = tbl.column("source_uri").to_pylist()
    keep = np.ones(len(uris), dtype=bool)
    keep[1:] = np.array([a != b for a, b in zip(uris[1:], uris[:-1])], dtype=bool)
    return tbl.filter(pa.array(keep)), tbl.filter(pa.array(~keep))
