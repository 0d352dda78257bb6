"""Load any common 3D file into an ``Asset``: glb/gltf scenes, obj(+mtl), ply, stl, off.

(OWNED BY THE LOADER HELPER: being implemented.)
"""

import dataclasses

from curation.mesh.types import Asset


@dataclasses.dataclass(frozen=True)
class LoadConfig:
    max_bytes: int = 1 << 30        # larger files -> load.too_large
    max_faces: int = 10_000_000     # more triangles -> load.too_many_faces


def load_mesh(path: str, cfg: LoadConfig) -> tuple[Asset, dict]:
    raise NotImplementedError
