"""Pose canonicalization to +Y up, +Z front.

(OWNED BY THE CANONICALIZATION HELPER: being implemented.)
"""

import dataclasses


@dataclasses.dataclass(frozen=True)
class CanonicalizeConfig:
    enabled: bool = False
    method: str = "geometric"
