"""The data contract shared by the curation funnel and the generator.

Arrow schemas for the two tables the funnel writes (``samples``: one row per
accepted object; ``ledger``: one row per input object), the stable reason codes,
and the Parquet read/write helpers that stamp every file with the schema
version, the config fingerprint and the package version.

Both sides import only this package to agree on columns, units, frames and sign
conventions; see ``docs/data-format.md`` (generated from these definitions).
"""

from schemas.version import SCHEMA_VERSION

__all__ = ["SCHEMA_VERSION"]
