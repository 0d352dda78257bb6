"""Schema version of the samples and ledger tables.

Bump the minor version when columns are added (readers keep working), the major
version when a column changes meaning, unit, dtype or is removed.
"""

SCHEMA_VERSION = "1.1"  # 1.1: the source column (ledger and samples)
