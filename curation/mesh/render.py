"""Headless CPU renders of a mesh.

(OWNED BY THE FILTERS HELPER: being implemented.)
"""

import dataclasses


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    enabled: bool = False
