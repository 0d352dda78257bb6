"""Errors of the three kinds (see STYLE): data problems carry a stable reason code.

``Reject(code, detail)`` is raised by core functions for an expected data problem;
the stage base class turns it into a ledger reason. Any other exception becomes
``error.crashed``. Configuration mistakes raise ``ConfigError`` before Ray starts.
"""

from schemas.config import ConfigError  # noqa: F401  (the one class of both config systems: schemas.config)
from schemas.reasons import REASONS


class Reject(Exception):
    """An expected data problem: the object is rejected (or failed, for ``error.*``) with ``code``."""

    def __init__(self, code: str, detail: str = "", metrics: dict | None = None):
        if code not in REASONS:
            raise ValueError(f"unknown reason code {code!r}: add it to schemas/reasons.py")
        super().__init__(f"{code}: {detail}" if detail else code)
        self.code = code
        self.detail = detail
        self.metrics = metrics or {}
