"""Geometric quality rules. (OWNED BY THE FILTERS HELPER: being implemented.)"""

import dataclasses


@dataclasses.dataclass(frozen=True)
class GeometryFilterConfig:
    enabled: bool = False
