"""Move a mesh into the normalized frame: bbox centre at the origin, longest side 2 * (1 - margin).

``x_norm = (x_src - center) * scale`` with ``center`` the source bounding-box centre and
``scale = 2 * (1 - margin) / longest side``; the inverse is ``x_src = x_norm / scale + center``
(see :func:`denormalize`). Pose canonicalization, if any, rotates afterwards and normalizes the turned pose
again, folding that into ``center`` and ``scale`` (schemas/samples.py).
"""

import dataclasses

import numpy as np

from curation.constants import MIN_EXTENT
from curation.errors import Reject


@dataclasses.dataclass(frozen=True)
class NormalizeConfig:
    margin: float = 0.01   # the longest side spans [-(1 - margin), 1 - margin]


def normalize(vertices: np.ndarray, cfg: NormalizeConfig) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """Centre the bounding box at the origin and scale its longest side to ``2 * (1 - cfg.margin)``.

    vertices: (n, 3) float, source frame and units (not mutated).
    Returns (x_norm (n, 3) float64 normalized frame, center (3,) float64 source units,
    scale float (source units -> normalized units), metrics {"extent": longest side in source
    units, "extent_xyz": [3 floats] source units, "aspect": shortest / longest side}).
    Raises Reject("normalize.zero_extent") when every side is <= MIN_EXTENT (a point, or nothing),
    and ValueError for a margin outside [0, 1).
    """
    if not 0.0 <= cfg.margin < 1.0:
        raise ValueError(f"normalize.margin must be in [0, 1), got {cfg.margin}: set e.g. --set normalize.margin=0.01")
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if len(v) == 0:
        raise Reject("normalize.zero_extent", "no vertices")
    lo, hi = v.min(axis=0), v.max(axis=0)
    extent_xyz = hi - lo
    extent = float(extent_xyz.max())
    if not extent > MIN_EXTENT:
        raise Reject("normalize.zero_extent", f"longest bounding-box side {extent:.3g}")
    center = (lo + hi) / 2.0
    scale = 2.0 * (1.0 - cfg.margin) / extent
    metrics = {"extent": extent, "extent_xyz": [float(x) for x in extent_xyz],
               "aspect": float(extent_xyz.min() / extent)}
    return (v - center) * scale, center, float(scale), metrics


def denormalize(points: np.ndarray, center: np.ndarray, scale: float) -> np.ndarray:
    """Inverse of :func:`normalize`: (k, 3) normalized-frame points -> (k, 3) float64 source frame."""
    return np.asarray(points, dtype=np.float64) / scale + np.asarray(center, dtype=np.float64)
