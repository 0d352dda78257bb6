"""Training figures and animals from 0 A.D. (Debian ``0ad-data``): its skinned actor meshes -> canonical PLY.

    python -m curation.canon.training.zero_ad --zip public.zip --out DIR
    python -m curation.canon.training.zero_ad --static --zip public.zip --out DIR    # trees, rocks, buildings (no front)

Where the meshes come from (no download at run time; Debian main ships them, CC-BY-SA 3.0, Wildfire Games):

    apt-get download 0ad-data && dpkg -x 0ad-data_*.deb /tmp/0ad     # 1.4 GB .deb, 3.3 GB zip inside
    # -> /tmp/0ad/usr/share/games/0ad/mods/public/public.zip (art/meshes/skeletal/*.dae.cached.pmd)

Why: the learned canonicalizer saw 40 real figures and animals (Sweet Home 3D's) and turns real standing
figures and four-legged animals over (the held-out CGAL set: elephant, pig, bull). 0 A.D.'s skeletal meshes are 90-odd animals (horses, cattle, elephants, big cats, dogs, deer, birds,
fish, a crocodile, a dragon) and human bodies in their bind pose, all standing on the ground plane. They are
*training* data: neither the CGAL figures nor the evaluation corpus holds any of them.

The frame: the game's models are +Y up and face -Z (checked on renders of a horse, an elephant, a giraffe, a
pig, a chicken and two human bodies: heads at -Z, tails at +Z, feet on y = 0), so each mesh is turned half a
turn about Y (+Y up, +Z front) and written as ``NAME.ply``. The human bodies come in 40-odd clothing variants
of two bodies; ``HUMANS`` keeps a spread of them so that they do not outweigh the animals. Markers and helpers
that are not objects (a target marker, a fish shoal, a bird circle, a whale's fin) are skipped (``SKIP``), and
meshes whose vertices repeat another's are written once.

The PMD format (``read_pmd``): "PSMD", u32 version (3 or 4), u32 data size, u32 vertex count, (v4) u32 UV
sets, per vertex 3 f32 position, 3 f32 normal, 2 f32 per UV set, 4 u8 bone ids + 4 f32 weights; u32 face
count, 3 u16 indices per face; then bones and prop points (not read). Little-endian.
"""

import argparse
import csv
import hashlib
import json
import struct
import sys
import zipfile
from pathlib import Path

import numpy as np
import trimesh

PREFIX = "art/meshes/skeletal/"
SUFFIX = ".dae.cached.pmd"
SKIP = {"animal_fish_shoal", "bird_circle", "flare_target_marker", "target_marker", "whale_fin"}
HUMANS = {"new/f_naked", "new/f_dress", "new/f_tunic_short", "new/f_armor_dress", "new/m_naked", "new/m_robe",
          "new/m_dress", "new/m_tunic_long", "new/m_pants", "new/m_pants_loose_01", "new/m_hero_caros",
          "new/m_armor_pants_tunic_long", "campaigns/alexander", "campaigns/mace_soldier",
          "campaigns/spart_leonidas", "celt_trader", "maur_trader"}
TO_CANONICAL = np.diag([-1.0, 1.0, -1.0])          # half a turn about +Y: the game's -Z front becomes +Z
LICENSE = "CC-BY-SA-3.0 (Wildfire Games, 0 A.D.; Debian 0ad-data)"


class PmdError(ValueError):
    """A PMD file that is not one, or whose counts or indices do not fit its bytes."""


def read_pmd(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) float64 and triangles (m, 3) int64 of a PMD model (version 3 or 4)."""
    if data[:4] != b"PSMD":
        raise PmdError(f"not a PMD file (magic {data[:4]!r})")
    if len(data) < 20:
        raise PmdError("truncated header")
    version, _, nv = struct.unpack_from("<III", data, 4)
    if version not in (3, 4):
        raise PmdError(f"unsupported PMD version {version}")
    off, n_uv = 16, 1
    if version == 4:                               # version 4 added the number of UV sets
        (n_uv,) = struct.unpack_from("<I", data, off)
        off += 4
    stride = 24 + 8 * n_uv + 20
    if off + nv * stride + 4 > len(data):
        raise PmdError(f"{nv} vertices do not fit in {len(data)} bytes")
    raw = np.frombuffer(data, np.uint8, nv * stride, off).reshape(nv, stride)
    v = raw[:, :12].copy().view("<f4").reshape(nv, 3).astype(np.float64)
    off += nv * stride
    (nf,) = struct.unpack_from("<I", data, off)
    off += 4
    if off + 6 * nf > len(data):
        raise PmdError(f"{nf} faces do not fit in {len(data)} bytes")
    f = np.frombuffer(data, "<u2", 3 * nf, off).reshape(nf, 3).astype(np.int64)
    if not nf:
        raise PmdError("no triangles")
    if int(f.max()) >= nv:
        raise PmdError(f"face index {int(f.max())} >= {nv} vertices")
    if not np.isfinite(v).all():
        raise PmdError("non-finite vertex positions")
    return v, f


def selected(name: str) -> bool:
    """Whether a skeletal mesh (``name``: its path under art/meshes/skeletal, no suffix) is written."""
    base = name.rsplit("/", 1)[-1]
    if base in SKIP:
        return False
    human = name.startswith(("new/", "campaigns/")) or base.endswith("_trader")
    return name in HUMANS if human else True


def extract(zip_path: Path, out: Path) -> dict:
    """The skeletal actors chosen by ``selected`` as canonical PLY files (``_extract``); the counts."""
    counts, _ = _extract(zip_path, out, PREFIX, lambda name: True, selected)
    return counts


STATIC = ("gaia", "structural")
# pieces that are not an object standing on the ground by themselves: building foundations and plots (flat),
# construction scaffolding, decals and shadows, the "nature" dressings around a building, wall joints
STATIC_SKIP = ("found_", "foundation", "scaffold", "decal", "shadow", "_nature", "plot", "_joint", "_rubble")
MIN_FACES = 40
MIN_THICKNESS = 0.08                 # shortest over longest bounding-box side: flatter meshes are ground dressings


def _static_entry(name: str) -> bool:
    """Whether a mesh (its path under art/meshes/, no suffix) is in one of the ``STATIC`` folders."""
    return name.split("/", 1)[0] in STATIC


def static_selected(name: str) -> bool:
    """Whether a static mesh (its path under art/meshes/, no suffix) is written by ``extract_static``."""
    return _static_entry(name) and not any(s in name.rsplit("/", 1)[-1] for s in STATIC_SKIP)


def _flat(v: np.ndarray, f: np.ndarray) -> bool:
    ext = v.max(0) - v.min(0)
    return bool(ext.min() < MIN_THICKNESS * ext.max())


def extract_static(zip_path: Path, out: Path) -> dict:
    """The static meshes of ``STATIC`` (trees, bushes, plants, rocks, mushrooms; buildings and their parts, ships,
    walls) as canonical PLY files plus a ``poses.json`` listing every one as having no front (a tree or a rock
    has none; a building's entrance side is not marked in the file). Filtered by ``static_selected``, at least
    MIN_FACES faces and MIN_THICKNESS; meshes repeating another's vertices are written once."""
    counts, rows = _extract(zip_path, out, "art/meshes/", _static_entry, static_selected,
                            (("small", lambda v, f: len(f) < MIN_FACES), ("flat", _flat)))
    (out / "poses.json").write_text(json.dumps({"source": "Debian 0ad-data public.zip, art/meshes/{gaia,structural}",
                                                "frame": "+Y up (the game's)", "no_front": sorted(
                                                    Path(r["file"]).stem for r in rows)}, indent=1) + "\n")
    return counts


def _extract(zip_path: Path, out: Path, prefix: str, entry, chosen, rejects=()) -> tuple[dict, list[dict]]:
    """Every PMD member under ``prefix`` whose name (relative to it, no suffix) is an ``entry`` is counted; those
    ``chosen`` are read, dropped by the first of ``rejects`` ((count key, test(v, f)) pairs) that holds or when
    their vertices repeat another's, else turned to the canonical frame and written as ``NAME.ply`` ("/" -> "__")
    and listed in ``MANIFEST.csv``. Returns the counts and the manifest rows."""
    out.mkdir(parents=True, exist_ok=True)
    counts = {"entries": 0, "written": 0, "skipped": 0, **{key: 0 for key, _ in rejects}, "duplicate": 0, "bad": 0}
    seen: set[str] = set()
    rows = []
    with zipfile.ZipFile(zip_path) as z:
        for member in sorted(z.namelist()):
            if not (member.startswith(prefix) and member.endswith(SUFFIX)):
                continue
            name = member[len(prefix):-len(SUFFIX)]
            if not entry(name):
                continue
            counts["entries"] += 1
            if not chosen(name):
                counts["skipped"] += 1
                continue
            try:
                v, f = read_pmd(z.read(member))
            except PmdError as e:
                print(f"bad {name}: {e}")
                counts["bad"] += 1
                continue
            reject = next((key for key, test in rejects if test(v, f)), None)
            if reject is not None:
                counts[reject] += 1
                continue
            digest = hashlib.sha256(np.round(v, 5).tobytes()).hexdigest()
            if digest in seen:
                counts["duplicate"] += 1
                continue
            seen.add(digest)
            stem = name.replace("/", "__")
            trimesh.Trimesh(v @ TO_CANONICAL.T, f, process=False).export(out / f"{stem}.ply")
            rows.append({"file": f"{stem}.ply", "source": member, "faces": len(f), "license": LICENSE})
            counts["written"] += 1
    with open(out / "MANIFEST.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["file", "source", "faces", "license"])
        w.writeheader()
        w.writerows(rows)
    return counts, rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--zip", required=True, help="usr/share/games/0ad/mods/public/public.zip of 0ad-data")
    ap.add_argument("--out", required=True)
    ap.add_argument("--static", action="store_true", help="the static meshes (gaia, structural: extract_static) "
                    "instead of the skeletal actors")
    a = ap.parse_args(argv)
    counts = (extract_static if a.static else extract)(Path(a.zip), Path(a.out))
    print(" ".join(f"{k}={v}" for k, v in counts.items()) + f" -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
