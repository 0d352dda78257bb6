"""Watertight sparse-voxel repair.

(OWNED BY THE REPAIR HELPER: being implemented.)
"""

import dataclasses


@dataclasses.dataclass(frozen=True)
class RepairConfig:
    enabled: bool = True
    resolution: int = 1024
