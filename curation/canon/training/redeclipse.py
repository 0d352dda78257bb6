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
panels: third extent below ``FLAT`` of the largest), models below ``MIN_FACES`` triangles and models whose
vertices repeat another's are skipped.

The frame: the files are +Y up (side views of every written model were checked: floor models stand on their
base, wall and ceiling fittings keep the up they are mounted with). The front is not one convention across the authors, so ``poses.json`` lists every file as
``no_front`` and the set counts for up only.

This set is a *test* set of ``curation.canon.training.protocol`` (up only): nothing is trained or chosen on it.
"""

import argparse
import csv
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import trimesh

LICENSE = "CC-BY-SA-3.0+ unless all-licenses.txt says otherwise (Red Eclipse authors; Debian redeclipse-data)"
MIN_FACES = 12
FLAT = 0.01
SKIP_DIRS = {"projectiles", "weapons", "actors", "vanities", "props", "flip"}


def sources(data: Path) -> list[Path]:
    """The OBJ map models under ``data``, in a stable order, without the ``SKIP_DIRS`` folders."""
    return [p for p in sorted(data.rglob("*.obj")) if not SKIP_DIRS & set(p.relative_to(data).parts[:-1])]


def extract(data: str, out: str) -> dict:
    """Write the selected models as PLY files in ``out`` with MANIFEST.csv and poses.json; returns the counts."""
    root, out_dir = Path(data), Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    counts = dict(entries=0, written=0, small=0, flat=0, duplicate=0, bad=0)
    rows, seen = [], set()
    for path in sources(root):
        counts["entries"] += 1
        try:
            m = trimesh.load(str(path), force="mesh", process=True)
        except Exception:  # noqa: BLE001 - any parse failure of a third-party file is counted, not fatal
            counts["bad"] += 1
            continue
        if len(getattr(m, "faces", ())) < MIN_FACES:
            counts["small"] += 1
            continue
        ext = np.sort(np.ptp(m.vertices, axis=0))
        if ext[0] < FLAT * ext[2]:
            counts["flat"] += 1
            continue
        key = hashlib.sha256(np.round(np.asarray(m.vertices), 4).tobytes()).hexdigest()
        if key in seen:
            counts["duplicate"] += 1
            continue
        seen.add(key)
        rel = path.relative_to(root)
        stem = "_".join(rel.parts[:-1] + ((path.stem,) if path.stem not in ("model", "tris") else ()))
        stem = "".join(c if c.isalnum() or c in "-_" else "_" for c in stem)
        m.export(out_dir / f"{stem}.ply")
        rows.append({"file": f"{stem}.ply", "source": str(rel), "category": rel.parts[0], "faces": len(m.faces),
                     "license": LICENSE})
        counts["written"] += 1
    with open(out_dir / "MANIFEST.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["file", "source", "category", "faces", "license"])
        w.writeheader()
        w.writerows(rows)
    (out_dir / "poses.json").write_text(json.dumps({"no_front": sorted(Path(r["file"]).stem for r in rows)}, indent=0))
    return counts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Red Eclipse OBJ map models -> canonical (+Y up) PLY")
    ap.add_argument("--data", required=True, help="usr/share/games/redeclipse/data of an unpacked redeclipse-data")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    counts = extract(a.data, a.out)
    print(" ".join(f"{k}={v}" for k, v in counts.items()) + f" -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
