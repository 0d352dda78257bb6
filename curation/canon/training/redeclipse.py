"""Real meshes of known up from Red Eclipse (Debian ``redeclipse-data``): its OBJ map models -> PLY.

    python -m curation.canon.training.redeclipse --data /tmp/re/usr/share/games/redeclipse/data --out DIR

Where they come from (no download at run time; Debian main ships them): ``apt-get download redeclipse-data`` (862
MB) and ``dpkg-deb --fsys-tarfile redeclipse-data_*.deb | tar -x -C /tmp/re --wildcards '*.obj'`` (only the OBJ
files are needed). Licenses: per the package's ``copyright`` file, content without its own license is CC-BY-SA
3.0 or later; the authors are the folders (nieb, dziq, mikeplus64, snipergoth, nobiax, ...), each model's terms
in the game's ``all-licenses.txt``.

What: the map models written as OBJ (office furniture, crates, barrels, lamps, signs, columns, a forklift, a palm
tree, rocks, hanging plants). Weapons, projectiles, gibs and player actors are skipped (held things and debris
have no resting up), and so are the ``flip`` folders (mirror copies of a model beside them). Flat models (decals,
panels: third extent below ``meshset.FLAT`` of the largest), models below ``meshset.MIN_FACES`` triangles and
models whose vertices repeat another's are skipped.

The frame: the files are +Y up (side views of every written model were checked: floor models stand on their
base, wall and ceiling fittings keep the up they are mounted with). The front is not one convention across the
authors, so ``poses.json`` lists every file as ``no_front`` and the set counts for up only.

This set is a *test* set of ``curation.canon.training.protocol`` (up only): nothing is trained or chosen on it.
"""

import argparse
import sys
from pathlib import Path

import trimesh

from curation.canon.training import meshset

LICENSE = "CC-BY-SA-3.0+ unless all-licenses.txt says otherwise (Red Eclipse authors; Debian redeclipse-data)"
SKIP_DIRS = {"projectiles", "weapons", "actors", "vanities", "props", "flip"}


def sources(data: Path) -> list[Path]:
    """The OBJ map models under ``data``, in a stable order, without the ``SKIP_DIRS`` folders."""
    return [p for p in sorted(data.rglob("*.obj")) if not SKIP_DIRS & set(p.relative_to(data).parts[:-1])]


def _stem(rel: Path) -> str:
    """The folders joined by ``_``, then the file's stem unless it is a generic ``model`` or ``tris``."""
    return "_".join(rel.parts[:-1] + ((rel.stem,) if rel.stem not in ("model", "tris") else ()))


def extract(data: str, out: str) -> dict:
    """Write the selected models as PLY files in ``out`` with MANIFEST.csv and poses.json; returns the counts."""
    root = Path(data)
    items = ((_stem(path.relative_to(root)), str(path.relative_to(root)), path.relative_to(root).parts[0],
              lambda path=path: trimesh.load(str(path), force="mesh", process=True))
             for path in sources(root))
    # any parse failure of a third-party file is counted as bad, not fatal
    return meshset.write_frontless(items, out, LICENSE, (Exception,))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Red Eclipse OBJ map models -> canonical (+Y up) PLY")
    ap.add_argument("--data", required=True, help="usr/share/games/redeclipse/data of an unpacked redeclipse-data")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    counts = extract(a.data, a.out)
    print(meshset.summary(counts, a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
