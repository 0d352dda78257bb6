"""Plain containers passed between core functions.

``Asset`` is what the loader returns: triangles merged by position (for topology)
plus the appearance needed to render the asset as its author textured it.
"""

import dataclasses

import numpy as np


@dataclasses.dataclass
class Material:
    """Base color factor (4,) float32 RGBA in [0, 1] and an optional base-color texture (H, W, 4) uint8."""

    base_color: np.ndarray
    texture: np.ndarray | None = None
    name: str = ""


@dataclasses.dataclass
class Asset:
    """A loaded mesh in its source frame and units.

    vertices: (n, 3) float64, source frame (scene nodes already applied), merged by position
    faces: (m, 3) int64 indices into vertices, counter-clockwise = front as stored in the file
    face_uv: (m, 3, 2) float32 texture coordinates per face corner (glTF convention: v down), or None
    face_material: (m,) int32 index into materials, or None
    materials: list of Material (may be empty)
    info: non-numeric facts about the file (format, nodes, skinned, draco, ...)
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_uv: np.ndarray | None = None
    face_material: np.ndarray | None = None
    materials: list = dataclasses.field(default_factory=list)
    info: dict = dataclasses.field(default_factory=dict)
