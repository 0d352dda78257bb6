"""Surface and SDF sampling of a watertight mesh in the normalized frame.

(OWNED BY THE SAMPLING HELPER: being implemented.)
"""

import dataclasses


@dataclasses.dataclass(frozen=True)
class SampleConfig:
    n_surface_uniform: int = 300_000
    n_surface_curvature: int = 300_000
    n_near_uniform: int = 600_000
    near_uniform_sigmas: tuple[float, ...] = (0.005, 0.05)
    near_clip: float = 0.25
    n_near_curvature: int = 300_000
    near_curvature_sigmas: tuple[float, ...] = (0.001, 0.003, 0.006, 0.01, 0.02, 0.04)
    n_space: int = 400_000
    space_bound: float = 1.05
    seed: int = 0
