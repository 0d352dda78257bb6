"""The ``ledger`` table: exactly one current row per input object, whatever happened.

``status`` is ``accepted`` (a row in a samples shard, named by ``shard``),
``rejected`` (a data problem: ``reason`` is a ``load.*``/``repair.*``/``filter.*``
code; final) or ``failed`` (``error.*``: a crash, timeout, memory or endpoint
failure; retried on the next run up to ``engine.max_attempts``). Earlier
attempts of a retried object are moved to ``history/``.
"""

import pyarrow as pa

STATUSES = ("accepted", "rejected", "failed")
FINAL_STATUSES = ("accepted", "rejected")

_map = pa.map_(pa.string(), pa.float64())

FIELDS: list[tuple[pa.Field, str]] = [
    (pa.field("uid", pa.string()), "object id (manifest uid, else sha256); null if the file could not be read"),
    (pa.field("sha256", pa.string()), "sha256 (hex) of the source bytes; null if unreadable"),
    (pa.field("source_uri", pa.string(), nullable=False), "the input as given: the ledger's key"),
    (pa.field("license", pa.string()), "license from the manifest"),
    (pa.field("source", pa.string()), "where the object comes from (Objaverse: sketchfab, github, thingiverse, "
                                      "smithsonian); null when the input does not say"),
    (pa.field("status", pa.string(), nullable=False), "accepted | rejected | failed"),
    (pa.field("reason", pa.string()), "dotted reason code (null when accepted); see the reason table"),
    (pa.field("message", pa.string()), "human-readable detail for the reason"),
    (pa.field("attempts", pa.int32(), nullable=False), "how many runs have tried this object, this one included"),
    (pa.field("config_fingerprint", pa.string(), nullable=False), "fingerprint of the run config"),
    (pa.field("shard", pa.string()), "samples shard file (relative to the output folder) holding the row, if accepted"),
    (pa.field("finished_at", pa.timestamp("ms", tz="UTC"), nullable=False), "when the object's fate was decided"),
    (pa.field("seconds_total", pa.float64()), "wall seconds spent on the object in its worker"),
    (pa.field("seconds", _map), "wall seconds per stage"),
    (pa.field("metrics", _map), "numeric metrics per stage, keys '<stage>.<metric>'"),
    (pa.field("info", pa.string()), "JSON object of non-numeric facts (VLM answer, formats, flags)"),
    (pa.field("peak_rss_mb", pa.float64()), "peak resident memory of the worker process while on the object"),
    (pa.field("worker", pa.string()), "host:pid of the worker process"),
]

SCHEMA = pa.schema([f for f, _ in FIELDS])
DOCS = {f.name: d for f, d in FIELDS}
