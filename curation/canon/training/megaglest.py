"""Real meshes of known up from MegaGlest (Debian ``megaglest-data``): its units, buildings and map objects -> PLY.

    python -m curation.canon.training.megaglest --data /tmp/mg/usr/share/games/megaglest --out DIR

Where they come from (no download at run time; Debian main ships them, CC-BY-SA 3.0, per the package's
``copyright`` file: the Glest Team, the MegaGlest Team, Titus and Philipp Tscharntke, Raphael Schroeder, Jacob
Vejvoda and the tileset authors it names):

    apt-get download megaglest-data && dpkg -x megaglest-data_*.deb /tmp/mg     # 242 MB

What: one model per unit of the seven factions (``techs/*/factions/*/units/*/models``: soldiers, mages, priests,
horses, elephants, camels, dragons, golems, catapults, ships, and every building), preferring the unit's standing
model (frame 0), and every map object of the tilesets (``tilesets/*/models``: trees, bushes, stumps, rocks,
statues, ruins). Models whose vertices repeat another's (the tilesets share many), models below
``meshset.MIN_FACES`` triangles and flat ones (grass cards, decals: third extent below ``meshset.FLAT`` of the
largest) are skipped.

The frame: the game's models stand on the ground plane y = 0 with +Y up (checked on side views of 24 of them, picked
at random). The front is not one convention across the units and is undefined for map
objects, so ``poses.json`` lists every file as ``no_front`` and the set counts for up only.

The G3D format (``read_g3d``, version 4, little-endian binary; the Glest G3D specification): ``"G3D"``, a version
byte, then ``uint16`` mesh count and ``uint8`` model type; per mesh a 64-byte name, ``uint32`` frame, vertex and
index counts, 8 ``float32`` of colour and opacity, ``uint32`` properties and texture flags, a 64-byte path per
texture flag set, then ``frames x vertices x 3`` positions, as many normals, ``vertices x 2`` texture
coordinates when any texture is set, and the ``uint32`` triangle indices. All meshes of a model share one frame
and are merged; frame 0 is the one used.

Roles in ``curation.canon.training.protocol``: nine tenths of the files (``dataset.folder_split``) are training
data, the held-out tenth is the validation set ``megaglest_val``. Nothing here is a test set.
"""

import argparse
import struct
import sys
from pathlib import Path

import numpy as np
import trimesh

from curation.canon.training import meshset

LICENSE = "CC-BY-SA-3.0 (the Glest and MegaGlest teams and the authors in Debian megaglest-data's copyright)"
SKIP_WORDS = ("dying", "dead", "death", "destroyed", "construction", "attacking", "walking", "morph", "build")


class G3DError(ValueError):
    """A G3D file that is not one, of another version, or whose counts do not fit its length."""


def read_g3d(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) float64 of frame 0 and triangles (m, 3) int64 of a version-4 G3D model, meshes merged."""
    if data[:3] != b"G3D":
        raise G3DError("not a G3D file")
    if len(data) < 7 or data[3] != 4:
        raise G3DError(f"G3D version {data[3] if len(data) > 3 else '?'} (only 4 is read)")
    n_mesh = struct.unpack_from("<H", data, 4)[0]
    off, verts, faces, base = 7, [], [], 0
    try:
        for _ in range(n_mesh):
            off += 64                                            # name
            frames, n_vert, n_index = struct.unpack_from("<III", data, off)
            off += 12 + 32                                       # counts, colours, specular power, opacity
            _props, textures = struct.unpack_from("<II", data, off)
            off += 8 + 64 * bin(textures & 0x1F).count("1")
            if frames < 1 or n_index % 3:
                raise G3DError(f"mesh with {frames} frames and {n_index} indices")
            pos = np.frombuffer(data, "<f4", frames * n_vert * 3, off).reshape(frames, n_vert, 3)
            off += 2 * frames * n_vert * 12 + (n_vert * 8 if textures else 0)
            idx = np.frombuffer(data, "<u4", n_index, off).astype(np.int64).reshape(-1, 3)
            off += n_index * 4
            if len(idx) and idx.max() >= n_vert:
                raise G3DError(f"an index past the mesh's {n_vert} vertices")
            verts.append(pos[0].astype(np.float64))
            faces.append(idx + base)
            base += n_vert
    except (struct.error, ValueError) as e:                      # a count that runs past the end of the data
        if isinstance(e, G3DError):
            raise
        raise G3DError(f"truncated: {e}") from None
    if off != len(data):
        raise G3DError(f"{len(data) - off} bytes after the last mesh")
    if not verts or base == 0:
        raise G3DError("no vertices")
    return np.concatenate(verts), np.concatenate(faces)


def _unit_model(models: Path) -> Path | None:
    """The model that shows a unit as it stands: ``*standing*``, else ``<unit>.g3d``, else the first by name
    without an animation or state word (``SKIP_WORDS``), else the first."""
    files = sorted(models.glob("*.g3d"))
    if not files:
        return None
    unit = models.parent.name
    for pick in (lambda p: "standing" in p.stem, lambda p: p.stem == unit,
                 lambda p: not any(w in p.stem for w in SKIP_WORDS)):
        hit = [p for p in files if pick(p)]
        if hit:
            return hit[0]
    return files[0]


def sources(data: Path) -> list[tuple[Path, str]]:
    """(model file, category) of every unit's chosen model and every tileset object, in a stable order."""
    out = []
    for models in sorted(data.glob("techs/*/factions/*/units/*/models")):
        pick = _unit_model(models)
        if pick is not None:
            out.append((pick, "unit"))
    out += [(p, "map_object") for p in sorted(data.glob("tilesets/*/models/*.g3d"))]
    return out


def _stem(rel: Path, category: str) -> str:
    """``FACTION_UNIT`` for a unit's model, ``TILESET_OBJECT`` for a map object."""
    return f"{rel.parts[3]}_{rel.parts[5]}" if category == "unit" else f"{rel.parts[1]}_{rel.stem}"


def extract(data: str, out: str) -> dict:
    """Write the selected models as PLY files in ``out`` with MANIFEST.csv and poses.json; returns the counts."""
    root = Path(data)
    items = ((_stem(path.relative_to(root), category), str(path.relative_to(root)), category,
              lambda path=path: trimesh.Trimesh(*read_g3d(path.read_bytes()), process=True))
             for path, category in sources(root))
    return meshset.write_frontless(items, out, LICENSE, (G3DError,))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="MegaGlest units and map objects -> canonical (+Y up) PLY")
    ap.add_argument("--data", required=True, help="usr/share/games/megaglest of an unpacked megaglest-data")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    counts = extract(a.data, a.out)
    print(meshset.summary(counts, a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
