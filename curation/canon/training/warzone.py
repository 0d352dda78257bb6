"""Real meshes of known up from Warzone 2100 (Debian ``warzone2100-data``): its structures and map features -> PLY.

    python -m curation.canon.training.warzone --wz base.wz --out DIR

Where they come from (no download at run time; Debian main ships them, GPL-2+, Eidos Interactive 1999-2004 and the
Warzone 2100 Project 2005-2013, per the package's ``copyright`` file):

    apt-get download warzone2100-data && dpkg -x warzone2100-data_*.deb /tmp/wz
    # -> /tmp/wz/usr/share/games/warzone2100/base.wz (a zip: structs/*.pie, features/*.pie)

What: the game's buildings, defences and factories (``structs/``) and its map features (``features/``: ruined and
intact buildings, trees, bushes, boulders, wrecked cars and tanks, oil derricks, bridges, cranes). Vehicle parts,
effects and interface models (``components/``, ``effects/``, ``misc/``) are not whole objects and are skipped.

The frame: the game's models stand on the ground plane y = 0 with +Y up (``POINTS`` y from 0 up). Their front is
not defined (an RTS building is seen from every side), so ``poses.json`` lists every file as ``no_front`` and the
set counts for up only. Flat models (decals, oil slicks: third extent below ``meshset.FLAT`` of the
largest), models below ``meshset.MIN_FACES`` triangles, and models whose vertices repeat another's are skipped.

The PIE format (``read_pie``, versions 2-4, text): ``PIE n``, ``TYPE``, ``TEXTURE ...``, ``LEVELS k``, then per
``LEVEL i``: ``POINTS n`` lines of ``x y z``, ``POLYGONS m`` lines of ``flags count i0 i1 ... [uv ...]`` (a
polygon of more than 3 corners is fanned), optional ``NORMALS`` / ``CONNECTORS`` / ``ANIMOBJECT`` blocks. All
levels of a model are parts of it in one frame and are merged.

This set is a *test* set of ``curation.canon.training.protocol`` (up only): nothing has been trained or chosen on it.
"""

import argparse
import sys
import zipfile

import numpy as np
import trimesh

from curation.canon.training import meshset

FOLDERS = ("structs/", "features/")
LICENSE = "GPL-2+ (Eidos Interactive, Warzone 2100 Project; Debian warzone2100-data)"


class PieError(ValueError):
    """A PIE file that is not one, or whose counts or indices do not fit."""


def read_pie(text: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) float64 and triangles (m, 3) int64 of a PIE model, every level merged."""
    lines = [ln.split() for ln in text.splitlines()]
    if not lines or not lines[0] or lines[0][0] != "PIE":
        raise PieError("not a PIE file")
    verts, faces, i = [], [], 0
    offset, n_level = 0, 0
    while i < len(lines):
        tok = lines[i]
        i += 1
        if not tok:
            continue
        if tok[0] == "LEVEL":
            offset, n_level = sum(len(v) for v in verts), 0
        elif tok[0] == "POINTS":
            n = int(tok[1])
            pts = np.array([[float(x) for x in lines[i + k][:3]] for k in range(n)], float).reshape(-1, 3)
            verts.append(pts)
            n_level = n
            i += n
        elif tok[0] == "POLYGONS":
            m = int(tok[1])
            for k in range(m):
                row = lines[i + k]
                count = int(row[1])
                idx = [int(x) for x in row[2:2 + count]]
                if len(idx) != count or min(idx, default=0) < 0 or max(idx, default=0) >= n_level:
                    raise PieError(f"polygon {k} indexes outside its level's {n_level} points")
                faces += [[offset + idx[0], offset + idx[j], offset + idx[j + 1]] for j in range(1, count - 1)]
            i += m
    if not verts or not faces:
        raise PieError("no points or no polygons")
    return np.concatenate(verts), np.asarray(faces, np.int64)


def extract(wz: str, out: str) -> dict:
    """Write the selected models of a ``.wz`` archive as PLY files in ``out`` with MANIFEST.csv and poses.json;
    returns the counts."""
    with zipfile.ZipFile(wz) as z:
        names = sorted(n for n in z.namelist() if n.endswith(".pie") and n.startswith(FOLDERS))
        items = ((name[:-4].replace("/", "_"), name, name.split("/")[0],
                  lambda name=name: trimesh.Trimesh(*read_pie(z.read(name).decode("latin-1")), process=True))
                 for name in names)
        return meshset.write_frontless(items, out, LICENSE, (PieError, ValueError, IndexError))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Warzone 2100 structures and features -> canonical (+Y up) PLY")
    ap.add_argument("--wz", required=True, help="base.wz of warzone2100-data")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    counts = extract(a.wz, a.out)
    print(meshset.summary(counts, a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
