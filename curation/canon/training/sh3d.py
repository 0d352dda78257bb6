"""Real canonical training meshes: Sweet Home 3D furniture catalogs (``.sh3f``) -> a folder of PLY files.

    python -m curation.canon.training.sh3d --catalogs /usr/share/sweethome3d/furniture --out DIR [--max-faces 200000]
    python -m curation.canon.training.sh3d --characters-of DIR --out DIR_CHARACTERS    # the figures and animals, linked

Where the catalogs come from (no download at run time; Debian ships them):

    apt-get download sweethome3d-furniture && dpkg -x sweethome3d-furniture_*.deb /tmp/sh3d
    # -> /tmp/sh3d/usr/share/sweethome3d/furniture/{BlendSwap-CC-0,BlendSwap-CC-BY,KatorLegaz,Reallusion,Scopia}.sh3f

A catalog is a ZIP holding OBJ models and ``PluginFurnitureCatalog.properties`` (one entry per model:
``model#N``, optional ``modelRotation#N`` = 9 numbers, a row-major 3x3 matrix taking the OBJ to the
catalog frame, and the catalog frame's ``width#N`` / ``height#N`` / ``depth#N`` along X / Y / Z). The catalog
frame is Sweet Home 3D's: +Y up, front towards +Z (the model's front faces the viewer of the front view),
which is this project's canonical frame, so every entry is a canonical mesh.

Checks (an entry failing one is skipped and counted, never guessed): the OBJ loads with triangles; after
the rotation its bounding-box proportions match width : height : depth within ``--tol`` (relative, on the two
ratios to the largest side) -- a wrong axis convention would swap them; the face count is at most
``--max-faces``; the OBJ bytes were not seen before (catalogs repeat some models). 820 entries in the Debian
1.8 package; ``MANIFEST.csv`` in OUT lists what was written (catalog, id, name, category, faces, license).

The evaluation corpus (``../shared/corpus``) is not involved: no Sweet Home 3D model is in it.
"""

import argparse
import csv
import hashlib
import io
import re
import sys
import zipfile
from pathlib import Path

import numpy as np
import trimesh

CATALOG = "PluginFurnitureCatalog.properties"


def parse_properties(text: str) -> dict[int, dict[str, str]]:
    """Entries of a Java properties catalog: {N: {key: value}} for every ``key#N=value`` line."""
    out: dict[int, dict[str, str]] = {}
    for line in text.splitlines():
        m = re.match(r"^([A-Za-z]+)#(\d+)\s*=\s*(.*)$", line.strip())
        if m:
            out.setdefault(int(m.group(2)), {})[m.group(1)] = m.group(3).strip()
    return out


def catalog_license(text: str) -> str:
    m = re.search(r"^license\s*=\s*(.*)$", text, re.M)
    return m.group(1).strip() if m else ""


def load_obj(zf: zipfile.ZipFile, model: str) -> tuple[np.ndarray, np.ndarray, bytes]:
    """Vertices (n, 3) float64 and faces (m, 3) int64 of an OBJ inside the catalog ZIP (MTL and textures
    are not needed), and the OBJ's bytes."""
    data = zf.read(model.lstrip("/"))
    m = trimesh.load(io.BytesIO(data), file_type="obj", force="mesh", process=False,
                     skip_materials=True, maintain_order=True)
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64), data


def proportions_ok(v: np.ndarray, w: float, h: float, d: float, tol: float) -> bool:
    """Whether the box of v (n, 3) has the proportions width : height : depth along X : Y : Z."""
    ext = v.max(0) - v.min(0)
    want = np.array([w, h, d], float)
    if ext.max() <= 0 or want.max() <= 0:
        return False
    return bool(np.all(np.abs(ext / ext.max() - want / want.max()) <= tol))


def extract(catalogs: list[Path], out: Path, max_faces: int, tol: float) -> dict[str, int]:
    out.mkdir(parents=True, exist_ok=True)
    counts = {"entries": 0, "written": 0, "duplicate": 0, "no_triangles": 0, "too_many_faces": 0,
              "proportions": 0, "load_error": 0}
    seen: set[str] = set()
    rows = []
    for path in catalogs:
        with zipfile.ZipFile(path) as zf:
            text = zf.read(CATALOG).decode("latin-1")
            lic = catalog_license(text)
            for n, e in sorted(parse_properties(text).items()):
                if "model" not in e:
                    continue
                counts["entries"] += 1
                try:
                    v, f, data = load_obj(zf, e["model"])
                except Exception:  # a broken entry is counted, the rest go on
                    counts["load_error"] += 1
                    continue
                digest = hashlib.sha256(data).hexdigest()
                if digest in seen:
                    counts["duplicate"] += 1
                    continue
                seen.add(digest)
                if len(f) == 0:
                    counts["no_triangles"] += 1
                    continue
                if len(f) > max_faces:
                    counts["too_many_faces"] += 1
                    continue
                if "modelRotation" in e:
                    rot = np.array([float(x) for x in e["modelRotation"].split()], float).reshape(3, 3)
                    v = v @ rot.T
                if not proportions_ok(v, float(e["width"]), float(e["height"]), float(e["depth"]), tol):
                    counts["proportions"] += 1
                    continue
                name = re.sub(r"[^A-Za-z0-9]+", "_", f"{path.stem}_{n}_{e.get('name', '')}").strip("_")
                trimesh.Trimesh(v, f, process=False).export(out / f"{name}.ply")
                counts["written"] += 1
                rows.append({"file": f"{name}.ply", "catalog": path.name, "id": e.get("id", ""),
                             "name": e.get("name", ""), "category": e.get("category", ""), "faces": len(f),
                             "door_or_window": e.get("doorOrWindow", "false"), "license": lic,
                             "creator": e.get("creator", ""), "sha256": digest})
    with open(out / "MANIFEST.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["file"])
        w.writeheader()
        w.writerows(rows)
    return counts


CHARACTER_NAMES = ("Teddy bear", "Snowman", "Rocking horse")   # figures filed outside the Characters category


def link_subset(src: Path, out: Path, categories, names=()) -> int:
    """Symbolic links in ``out`` to the files of an ``extract`` folder ``src`` whose catalog category is in
    ``categories`` or whose name is in ``names`` (same file names, so ``dataset.folder_split`` holds the same
    files out); returns how many. A subset trained with more rotations weighs a rare kind of object up
    (``train.py --extra OUT:ROTATIONS``), e.g. the figures and animals, 40 of 799 meshes."""
    out.mkdir(parents=True, exist_ok=True)
    n = 0
    with open(src / "MANIFEST.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            if row["category"] in categories or row["name"] in names:
                link = out / row["file"]
                if not link.exists():
                    link.symlink_to((src / row["file"]).resolve())
                n += 1
    return n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Sweet Home 3D furniture catalogs -> canonical PLY meshes")
    ap.add_argument("--catalogs", default="", help="a .sh3f file or a folder of them")
    ap.add_argument("--out", required=True)
    ap.add_argument("--max-faces", type=int, default=200_000)
    ap.add_argument("--tol", type=float, default=0.08, help="relative tolerance of the proportion check")
    ap.add_argument("--characters-of", default="", help="instead: link the figures and animals (category "
                    "Characters and CHARACTER_NAMES) of this extract folder into --out")
    a = ap.parse_args(argv)
    if a.characters_of:
        print(f"linked {link_subset(Path(a.characters_of), Path(a.out), {'Characters'}, CHARACTER_NAMES)}")
        return 0
    if not a.catalogs:
        ap.error("--catalogs is required (or --characters-of)")
    src = Path(a.catalogs)
    cats = sorted(src.glob("*.sh3f")) if src.is_dir() else [src]
    counts = extract(cats, Path(a.out), a.max_faces, a.tol)
    print(" ".join(f"{k}={v}" for k, v in counts.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
