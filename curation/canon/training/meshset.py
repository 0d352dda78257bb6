"""A folder of frontless canonical meshes (+Y up, up only) written from a game's models: the filters, the
de-duplication, MANIFEST.csv and poses.json that ``warzone.py``, ``megaglest.py`` and ``redeclipse.py`` share.

Skipped, and counted: models below ``MIN_FACES`` triangles (``small``), flat ones (third extent below ``FLAT`` of
the largest: decals, cards, panels; ``flat``), models whose vertices (rounded to 1e-4) repeat an earlier one's
(``duplicate``) and files the reader refuses (``bad``).
"""

import csv
import hashlib
import json
from pathlib import Path

import numpy as np

MIN_FACES = 12
FLAT = 0.01
COUNTS = ("entries", "written", "small", "flat", "duplicate", "bad")


def safe_stem(text: str) -> str:
    """``text`` with every character but letters, digits, ``-`` and ``_`` replaced by ``_`` (a file name that
    stays in its folder whatever the source path was)."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in text)


def write_frontless(items, out: str, license: str, bad: tuple[type[BaseException], ...]) -> dict:
    """Write each model of ``items`` that passes the filters as ``out/STEM.ply``, plus ``MANIFEST.csv`` (file,
    source, category, faces, license) and ``poses.json`` (every file ``no_front``); returns the counts.

    ``items`` yields ``(stem, source, category, load)``: ``load()`` returns the model as a ``trimesh.Trimesh``
    (or anything with ``vertices`` and ``faces``); an exception of a type in ``bad`` counts the entry as bad."""
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    counts = dict.fromkeys(COUNTS, 0)
    rows, seen = [], set()
    for stem, source, category, load in items:
        counts["entries"] += 1
        try:
            m = load()
        except bad:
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
        stem = safe_stem(stem)
        m.export(out_dir / f"{stem}.ply")
        rows.append({"file": f"{stem}.ply", "source": source, "category": category, "faces": len(m.faces),
                     "license": license})
        counts["written"] += 1
    with open(out_dir / "MANIFEST.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["file", "source", "category", "faces", "license"])
        w.writeheader()
        w.writerows(rows)
    (out_dir / "poses.json").write_text(json.dumps({"no_front": sorted(Path(r["file"]).stem for r in rows)}, indent=0))
    return counts


def summary(counts: dict, out: str) -> str:
    """The one line a converter prints: ``entries=... written=... -> OUT``."""
    return " ".join(f"{k}={v}" for k, v in counts.items()) + f" -> {out}"
