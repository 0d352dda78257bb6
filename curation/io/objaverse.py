"""Objaverse inputs: a mirror in the Objaverse 1.0 layout, or an Objaverse-XL style Parquet manifest.

Both give the same input items as ``curation/io/inputs.py`` (``uri``, ``uid``,
``license``, optional ``reject``) plus ``source`` (written to every ledger and
samples row) and, from an XL manifest, ``sha256`` (the load stage rejects a
file whose bytes hash to anything else: ``load.checksum_mismatch``).

Objaverse 1.0 (the layout the ``objaverse`` package downloads, and the
``allenai/objaverse`` dataset repository holds)::

    <root>/object-paths.json.gz      gzip JSON {uid: "glbs/<shard>/<uid>.glb"}, shard e.g. "000-023"
    <root>/metadata/<shard>.json.gz  gzip JSON {uid: {"name", "license", "uri", "tags", ...}} (Sketchfab's fields)
    <root>/glbs/<shard>/<uid>.glb    the objects

The metadata shard of an object is the second component of its object path
(as ``objaverse.load_annotations`` finds it). ``license`` is kept as
Objaverse gives it (Sketchfab's slugs: ``by``, ``by-sa``, ``by-nc``, ``cc0``,
...); ``source`` is ``sketchfab`` (where every Objaverse 1.0 object comes
from, and what Objaverse-XL calls them). ``object-paths.json.gz`` lists all
~800K objects while a mirror usually holds a subset: the inputs are the listed
(and selected) objects whose file is in the mirror, found by listing each
shard folder once; the others are counted in the run's notes, never given a
final verdict (download them and rerun). A listed path that is absolute or
leaves the root gets ``input.bad_manifest_row``; a symlink ``input.symlink``,
anything but a regular file ``input.special_file`` (the folder policy).
A missing metadata shard leaves its objects' license null (noted).

Objaverse-XL (``objaverse.xl.get_annotations()`` written as Parquet): columns
``fileIdentifier`` (read as the object's path or URI: a path is relative to
the manifest's folder; remote URIs get ``load.unsupported_scheme`` until the
file-system layer reads them), ``sha256``, ``license``, ``source`` and an
optional ``uid`` (else the uid is the sha256 of the bytes, as for any
input). A sha256 that is not 64 hex digits gets ``input.bad_manifest_row``;
a repeated ``fileIdentifier`` is noted and its first row used.

Selection (:func:`select`, for every kind of input): ``uids`` keeps the items
whose uid, uri or manifest sha256 is listed; ``limit`` then keeps the first N
(Objaverse 1.0: in uid order; a manifest: in its row order; a folder: in path
order). The readers take a path or an open binary file object.
"""

import gzip
import json
import os
import re
import stat
import urllib.parse
from pathlib import Path

from curation.io import ids
from curation.errors import ConfigError

OBJECT_PATHS = "object-paths.json.gz"
V1, XL = "objaverse-1.0", "objaverse-xl"
V1_SOURCE = "sketchfab"
XL_COLUMNS = ("fileIdentifier", "sha256", "license", "source", "uid")
_SHA256 = re.compile(r"[0-9a-fA-F]{64}")
_LOCAL = ("", "file")


def layout(p: Path) -> str | None:
    """``V1`` for a folder holding ``object-paths.json.gz`` (or that file), ``XL`` for a Parquet file with a
    ``fileIdentifier`` column, else None (an ordinary folder or manifest)."""
    if p.is_dir():
        return V1 if (p / OBJECT_PATHS).is_file() else None
    if p.name == OBJECT_PATHS and p.is_file():
        return V1
    if p.suffix.lower() == ".parquet" and p.is_file():
        import pyarrow.parquet as pq

        try:
            names = pq.read_schema(p).names
        except Exception:  # noqa: BLE001 - not readable: discover_manifest says so
            return None
        return XL if "fileIdentifier" in names else None
    return None


def discover(p: Path, kind: str, notes: list, uids: list[str] | None = None, limit: int | None = None) -> list[dict]:
    """The input items of an Objaverse 1.0 mirror (``p``: its root or its object-paths file) or an XL manifest."""
    if kind == V1:
        root = p if p.is_dir() else p.parent
        return discover_v1(root.resolve(), notes, uids, limit)
    return select(discover_xl(p.resolve(), notes), uids, limit, notes)


def select(items: list[dict], uids: list[str] | None, limit: int | None, notes: list) -> list[dict]:
    """Items whose uid, uri or sha256 is in ``uids`` (all when None), then the first ``limit`` (all when None)."""
    if uids is not None:
        want = set(uids)
        kept, matched = [], set()
        for item in items:
            keys = {item.get("uid"), item["uri"], item.get("sha256")} & want
            if keys:
                kept.append(item)
                matched |= keys
        notes.append(f"--uids: {len(kept)} input(s) selected; {len(want - matched)} of the {len(want)} listed "
                     "id(s) match no input")
        items = kept
    if limit is not None and len(items) > limit:
        notes.append(f"--limit: the first {limit} of {len(items)} inputs")
        items = items[:limit]
    return items


# --------------------------------------------------------------------------
# Objaverse 1.0
# --------------------------------------------------------------------------


def read_json_gz(src) -> dict:
    """A gzip-compressed JSON object from a path or an open binary file; ConfigError when it is not one."""
    try:
        with gzip.open(src, "rb") as fh:
            data = json.load(fh)
    except (OSError, EOFError, ValueError, RecursionError) as e:
        raise ConfigError(f"{_name(src)}: not a gzip-compressed JSON file ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{_name(src)}: a JSON {type(data).__name__}, not an object keyed by uid")
    return data


def read_object_paths(src) -> dict[str, str]:
    """``object-paths.json.gz``: {uid: path relative to the mirror's root}; entries that are not strings dropped."""
    return {k: v for k, v in read_json_gz(src).items() if isinstance(k, str) and isinstance(v, str)}


def shard_of(rel: str) -> str | None:
    """The metadata shard of an object path (``glbs/000-023/x.glb`` -> ``000-023``), None when it has none."""
    parts = rel.split("/")
    return parts[1] if len(parts) >= 3 else None


def discover_v1(root: Path, notes: list, uids: list[str] | None, limit: int | None) -> list[dict]:
    """Items of the selected objects of a 1.0 mirror that are in it (uid order), licenses from the metadata."""
    op = root / OBJECT_PATHS
    paths = read_object_paths(op)
    chosen = sorted(paths) if uids is None else sorted(set(uids) & set(paths))
    if uids is not None:
        notes.append(f"--uids: {len(chosen)} of the {len(set(uids))} listed uid(s) are in {OBJECT_PATHS}")
    items, absent = [], 0
    listings: dict[str, dict] = {}
    for uid in chosen:
        if limit is not None and len(items) >= limit:
            break
        item = _v1_item(root, op, uid, paths[uid], listings)
        if item is None:
            absent += 1
        else:
            items.append(item)
    if absent:
        notes.append(f"{absent} selected object(s) of {OBJECT_PATHS} are not in the mirror (not downloaded): "
                     "not inputs of this run")
    _add_licenses(root, items, paths, notes)
    return items


def _v1_item(root: Path, op: Path, uid: str, rel: str, listings: dict) -> dict | None:
    """One object's item; None when its file is not in the mirror."""
    parts = rel.split("/")
    if rel.startswith("/") or not rel or any(s in ("", ".", "..") for s in parts) or "\\" in rel or "\0" in rel:
        return {"uri": f"{op}#{ids.printable(uid)}", "uid": uid, "license": None, "source": V1_SOURCE,
                "reject": ("input.bad_manifest_row", f"{OBJECT_PATHS}: the path {rel[:200]!r} of uid "
                           f"{uid[:200]!r} is not a relative path inside the mirror")}
    folder = os.path.join(root, *parts[:-1])
    if folder not in listings:
        listings[folder] = _listing(folder)
    mode = listings[folder].get(parts[-1])
    if mode is None:
        return None
    full = os.path.join(folder, parts[-1])
    item = {"uri": ids.source_uri(full), "uid": uid, "license": None, "source": V1_SOURCE}
    if stat.S_ISLNK(mode):
        item["reject"] = ("input.symlink", "a symlink in the mirror is not followed")
    elif not stat.S_ISREG(mode):
        item["reject"] = ("input.special_file", "not a regular file; only regular files are read")
    return item


def _listing(folder: str) -> dict[str, int]:
    """{name: st_mode (not following symlinks)} of one folder; empty when it does not exist."""
    try:
        with os.scandir(folder) as it:
            return {e.name: e.stat(follow_symlinks=False).st_mode for e in it}
    except (FileNotFoundError, NotADirectoryError):
        return {}


def _add_licenses(root: Path, items: list[dict], paths: dict, notes: list) -> None:
    """Fill each item's license from ``metadata/<shard>.json.gz`` (each needed shard read once)."""
    by_shard: dict[str, list[dict]] = {}
    for item in items:
        shard = shard_of(paths[item["uid"]])
        if shard is not None:
            by_shard.setdefault(shard, []).append(item)
    missing = []
    for shard, group in sorted(by_shard.items()):
        f = root / "metadata" / f"{shard}.json.gz"
        if not f.is_file():
            missing.append(shard)
            continue
        meta = read_json_gz(f)
        for item in group:
            entry = meta.get(item["uid"])
            if isinstance(entry, dict) and isinstance(entry.get("license"), str) and entry["license"].strip():
                item["license"] = entry["license"]
    if missing:
        notes.append(f"no metadata/<shard>.json.gz for {len(missing)} shard(s) ({', '.join(missing[:5])}"
                     f"{' ...' if len(missing) > 5 else ''}): their objects' license is null")


# --------------------------------------------------------------------------
# Objaverse-XL style manifest
# --------------------------------------------------------------------------


def read_xl_manifest(src) -> list[dict]:
    """Rows (dicts of the XL columns present) of a Parquet manifest, from a path or an open binary file."""
    import pyarrow.parquet as pq

    try:
        names = pq.read_schema(src).names
        if hasattr(src, "seek"):
            src.seek(0)
        return pq.read_table(src, columns=[c for c in XL_COLUMNS if c in names]).to_pylist()
    except Exception as e:  # noqa: BLE001 - pyarrow raises several types for a broken file
        raise ConfigError(f"{_name(src)}: not a readable Parquet manifest ({type(e).__name__}: {e})") from None


def discover_xl(p: Path, notes: list) -> list[dict]:
    """Items of an XL manifest, one per distinct ``fileIdentifier``, in row order."""
    out, seen, by_uid, repeats = [], set(), {}, 0
    for line, row in enumerate(read_xl_manifest(p), start=1):
        item = _xl_item(p, line, row)
        if item["uri"] in seen:
            repeats += 1
            continue
        seen.add(item["uri"])
        uid = item["uid"]
        if uid is not None and "reject" not in item:
            if uid in by_uid:
                item["reject"] = ("input.duplicate_uid", f"uid {uid[:200]!r} is also row {by_uid[uid]}'s")
            else:
                by_uid[uid] = line
        out.append(item)
    if repeats:
        notes.append(f"manifest {p.name}: {repeats} repeated fileIdentifier(s), the first row of each is used")
    return out


def _xl_item(p: Path, line: int, row: dict) -> dict:
    ident = _text(row.get("fileIdentifier"))
    sha = _text(row.get("sha256"))
    item = {"uri": f"{p}#L{line}", "uid": _text(row.get("uid")), "license": _text(row.get("license")),
            "source": _text(row.get("source"))}
    if ident is None:
        item["reject"] = ("input.bad_manifest_row", f"{p.name} row {line}: empty or missing fileIdentifier")
        return item
    if sha is not None and not _SHA256.fullmatch(sha):
        item["reject"] = ("input.bad_manifest_row", f"{p.name} row {line}: sha256 {sha[:80]!r} is not 64 hex digits")
        return item
    if sha is not None:
        item["sha256"] = sha.lower()
    scheme = urllib.parse.urlsplit(ident).scheme if "://" in ident else ""
    item["uri"] = ident if scheme or os.path.isabs(ident) else os.path.normpath(os.path.join(p.parent, ident))
    if scheme not in _LOCAL:
        item["reject"] = ("load.unsupported_scheme", f"{scheme}:// URIs are not read by this version "
                          "(only local paths and file://)")
    return item


def _text(v) -> str | None:
    if v is None or (isinstance(v, float) and v != v):
        return None
    s = str(v)
    return s if s.strip() else None


def _name(src) -> str:
    return str(getattr(src, "name", src))
