"""What a run is asked to curate: the input objects of a folder or a manifest, each with its key.

Every input ends with exactly one ledger row, keyed by ``source_uri``. Inputs
that cannot even be run (a symlink in a folder, a manifest line that does not
parse, a repeated uid) are still inputs: they come back with a ``reject``
verdict (code, message) that the engine writes as a ``rejected`` row without
running anything, so the ledger and the report count them.

Folder policy (``discover_folder``): only regular files with a mesh extension,
found without following symlinks, are run. A symlink (to a file, a folder, or
a loop) gets ``input.symlink``; a FIFO, socket or device gets
``input.special_file``; neither is opened. Hidden entries (a name starting
with ``.``) and files of other extensions are skipped and counted in the
notes. The output folder is never an input, even when it lies inside the
input folder. Names that are not valid UTF-8 are kept losslessly as
percent-encoded ``file://`` URIs (``curation.io.ids.source_uri``).

Manifest policy (``discover_manifest``): Parquet, CSV (a UTF-8 byte-order mark
is accepted) or JSONL, with a ``uri`` column and optional ``uid`` and
``license``. Relative paths resolve against the manifest's folder. A line that
does not parse or has no ``uri`` becomes an ``input.bad_manifest_row`` row
keyed ``<manifest>#L<line>``; a ``uri`` repeated with other metadata is
reported (the first line wins); a uid repeated for another uri gets
``input.duplicate_uid``; a URI scheme the loader cannot read gets
``load.unsupported_scheme``.

Object storage (``curation/io/storage.py``): ``--input`` may be an ``s3://``, ``gs://`` or ``hf://``
URL of a manifest or of a folder (a prefix: every object under it with a mesh extension, hidden names
skipped, the output prefix excluded), and a manifest's ``uri`` may be such a URL (a relative ``uri``
in a remote manifest resolves against the manifest's folder URL). Local paths and ``file://`` as before.
"""

import csv
import io
import json
import os
import posixpath
import stat
import urllib.parse
from pathlib import Path

import numpy as np

from curation.io import ids, storage
from curation.constants import MESH_EXTENSIONS
from curation.errors import ConfigError

LOCAL_SCHEMES = ("", "file")


def discover_inputs(path: str | Path, exclude: str | Path | None = None, notes: list | None = None,
                    uids: list[str] | None = None, limit: int | None = None) -> list[dict]:
    """Input items of a folder or a manifest: ``uri``, ``uid``, ``license`` and, for inputs refused
    before running, ``reject`` = (code, message); Objaverse inputs add ``source`` and ``sha256``
    (``curation/io/objaverse.py``). ``exclude``: a folder never read (the output). ``uids``/``limit``:
    keep the items whose uid (or uri) is listed, then the first ``limit`` of them.
    Human-readable remarks (skipped entries, repeated uris) are appended to ``notes``."""
    from curation.io import objaverse

    notes = notes if notes is not None else []
    if storage.is_remote(os.fspath(path)):
        return objaverse.select(discover_remote(os.fspath(path), exclude, notes), uids, limit, notes)
    p = Path(path)
    layout = objaverse.layout(p)
    if layout is not None:
        return objaverse.discover(p, layout, notes, uids=uids, limit=limit)
    if p.is_dir():
        return objaverse.select(discover_folder(p, exclude, notes), uids, limit, notes)
    if not p.is_file():
        raise ConfigError(f"--input {str(p)!r}: no such file or folder")
    return objaverse.select(discover_manifest(p, notes), uids, limit, notes)


# --------------------------------------------------------------------------
# Object storage
# --------------------------------------------------------------------------


def discover_remote(url: str, exclude: str | None, notes: list) -> list[dict]:
    """Inputs of a remote manifest (an object) or a remote folder (a prefix holding objects)."""
    reason = storage.unavailable(storage.scheme_of(url))
    if reason:
        raise ConfigError(f"--input {url}: {reason}")
    try:
        kind = storage.url_kind(url)
        if kind == "file":
            return discover_manifest(url, notes)
        if kind == "none":
            raise ConfigError(f"--input {url!r}: no such object or prefix")
        return _remote_folder(url.rstrip("/"), exclude, notes)
    except storage.StorageError as e:
        raise ConfigError(f"--input {url}: the storage did not answer: {e}") from None


def _remote_folder(url: str, exclude: str | None, notes: list) -> list[dict]:
    skip = str(exclude).rstrip("/") + "/" if exclude and storage.is_remote(str(exclude)) else None
    out, hidden, other, excluded = [], 0, 0, 0
    for obj, _size in storage.list_objects(url):
        rel = obj[len(url):].lstrip("/")
        if skip is not None and (obj + "/").startswith(skip):
            excluded += 1
        elif any(part.startswith(".") for part in rel.split("/")):
            hidden += 1
        elif posixpath.splitext(rel)[1].lower() not in MESH_EXTENSIONS:
            other += 1
        else:
            out.append({"uri": obj, "uid": None, "license": None})
    for n, what in ((hidden, "hidden objects (a name starting with '.')"), (other, "objects of other types"),
                    (excluded, "objects of the output prefix")):
        if n:
            notes.append(f"skipped {n} {what} under {url}")
    return out


# --------------------------------------------------------------------------
# Folders
# --------------------------------------------------------------------------


def discover_folder(root: Path, exclude: str | Path | None, notes: list) -> list[dict]:
    """Walk ``root`` without following symlinks (bytes names, so any name survives)."""
    top = os.fsencode(os.path.abspath(root))
    skip = os.fsencode(os.path.realpath(exclude)) if exclude else None
    exts = {e.encode() for e in MESH_EXTENSIONS}
    out, hidden, other, excluded = [], 0, 0, 0
    for d, dirs, files in os.walk(top, followlinks=False):
        keep = []
        for name in sorted(dirs):
            full = os.path.join(d, name)
            if name.startswith(b"."):
                hidden += 1
            elif skip is not None and os.path.realpath(full) == skip:
                excluded += 1
            elif os.path.islink(full):
                out.append(_refused(full, "input.symlink", f"a symlink to a folder ({_target(full)}) is not followed"))
            else:
                keep.append(name)
        dirs[:] = keep
        for name in sorted(files):
            full = os.path.join(d, name)
            if name.startswith(b"."):
                hidden += 1
                continue
            item = _folder_entry(full, exts)
            if item is None:
                other += 1
            else:
                out.append(item)
    for n, what in ((hidden, "hidden entries (names starting with '.')"), (other, "files of other types"),
                    (excluded, "output folder inside the input folder")):
        if n:
            notes.append(f"skipped {n} {what} under {root}")
    return sorted(out, key=lambda i: i["uri"])


def _folder_entry(full: bytes, exts: set) -> dict | None:
    """One directory entry as an input item (None: not named as a mesh file, skipped)."""
    if os.path.splitext(full)[1].lower() not in exts:
        return None
    try:
        st = os.lstat(full)
    except OSError as e:
        return _refused(full, "input.special_file", f"cannot stat: {e.strerror}")
    if stat.S_ISLNK(st.st_mode):
        return _refused(full, "input.symlink", f"a symlink ({_target(full)}) is not followed; "
                                               "copy the file into the folder or list it in a manifest")
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file")
        return _refused(full, "input.special_file", f"{kind}; only regular files are read")
    return {"uri": ids.source_uri(full), "uid": None, "license": None}


def _target(full: bytes) -> str:
    try:
        return "-> " + ids.printable(os.fsdecode(os.readlink(full)))[:200]
    except OSError:
        return "unreadable"


def _refused(full: bytes | str, code: str, message: str) -> dict:
    return {"uri": ids.source_uri(full), "uid": None, "license": None, "reject": (code, message)}


# --------------------------------------------------------------------------
# Manifests
# --------------------------------------------------------------------------


def discover_manifest(p: Path | str, notes: list) -> list[dict]:
    """Items of a manifest (a local path, or an object-storage URL), one per distinct uri, plus refused items
    for lines that cannot run."""
    remote = storage.is_remote(os.fspath(p))
    name = posixpath.basename(p) if remote else p.name
    where = p if remote else p.resolve()
    rows = read_manifest(p)
    good = [r for _, r, _ in rows if isinstance(r, dict)]
    if not good or not any("uri" in r for r in good):
        raise ConfigError(f"manifest {p} needs a 'uri' column (optionally 'uid', 'license')")
    out, by_uri, by_uid, repeats = [], {}, {}, []
    for line, row, error in rows:
        key = f"{where}#L{line}"
        if error is not None:
            out.append(_refused(key, "input.bad_manifest_row", f"{name} line {line}: {error}"))
            continue
        uri = _str_or_none(row.get("uri"))
        if uri is None:
            out.append(_refused(key, "input.bad_manifest_row", f"{name} line {line}: empty or missing 'uri'"))
            continue
        item = {"uri": _resolve(uri, p), "uid": _str_or_none(row.get("uid")),
                "license": _str_or_none(row.get("license"))}
        first = by_uri.get(item["uri"])
        if first is not None:
            if (first[1]["uid"], first[1]["license"]) != (item["uid"], item["license"]):
                repeats.append(f"line {line} repeats the uri of line {first[0]} with another uid/license")
            continue
        by_uri[item["uri"]] = (line, item)
        scheme = urllib.parse.urlsplit(item["uri"]).scheme.lower() if "://" in item["uri"] else ""
        if scheme not in LOCAL_SCHEMES + storage.REMOTE_SCHEMES:
            item["reject"] = ("load.unsupported_scheme", f"{scheme}:// URIs are not read by this version "
                              "(local paths, file://, " + ", ".join(f"{s}://" for s in storage.REMOTE_SCHEMES) + ")")
        elif why := storage.unavailable(scheme):
            item["reject"] = ("load.unsupported_scheme", why)
        elif item["uid"] is not None and item["uid"] in by_uid:
            item["reject"] = ("input.duplicate_uid", f"uid {item['uid'][:200]!r} is also line {by_uid[item['uid']]}'s")
        elif item["uid"] is not None:
            by_uid[item["uid"]] = line
        out.append(item)
    if repeats:
        notes.append(f"manifest {name}: {len(repeats)} repeated uri(s), the first line of each is used: "
                     + "; ".join(repeats[:5]) + (" ..." if len(repeats) > 5 else ""))
    return out


def read_manifest(p: Path | str) -> list[tuple[int, dict | None, str | None]]:
    """(line number, row or None, error or None) for each data line of a manifest (a path or a remote URL)."""
    if storage.is_remote(os.fspath(p)):
        return _read_manifest_bytes(p, posixpath.splitext(p)[1].lower(), storage.read_url(p))
    return _read_manifest_bytes(p, p.suffix.lower(), None)


def _read_manifest_bytes(p, suffix: str, data: bytes | None) -> list:
    if suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        try:
            src = pa.BufferReader(data) if data is not None else p
            return [(i + 1, r, None) for i, r in enumerate(pq.read_table(src).to_pylist())]
        except Exception as e:  # noqa: BLE001 - pyarrow raises several types for a broken file
            raise ConfigError(f"manifest {p}: not a readable Parquet file ({type(e).__name__}: {e})") from None
    if suffix == ".csv":
        return _read_csv(data if data is not None else p.read_bytes())
    if suffix in (".jsonl", ".json"):
        return _read_jsonl(data if data is not None else p.read_bytes())
    raise ConfigError(f"manifest {p}: use .parquet, .csv or .jsonl")


def _read_csv(data: bytes) -> list:
    text = data.decode("utf-8-sig", errors="replace")  # spreadsheets write a byte-order mark
    reader = csv.DictReader(io.StringIO(text, newline=""))
    out = []
    try:
        for row in reader:
            extra = row.pop(None, None)
            line = reader.line_num
            if extra:
                out.append((line, None, f"{len(extra)} more field(s) than the header names"))
            else:
                out.append((line, {k.strip() if k else k: v for k, v in row.items()}, None))
    except csv.Error as e:
        out.append((reader.line_num, None, f"CSV: {e}"))
    return out


def _read_jsonl(data: bytes) -> list:
    out = []
    text = data.decode("utf-8-sig", errors="replace")
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except (ValueError, RecursionError) as e:
            out.append((n, None, f"not JSON ({str(e)[:120]})"))
            continue
        if not isinstance(row, dict):
            out.append((n, None, f"a JSON {type(row).__name__}, not an object"))
        else:
            out.append((n, row, None))
    return out


def _resolve(uri: str, manifest: Path | str) -> str:
    if "://" in uri:
        return uri
    if os.path.isabs(uri):
        return uri
    if storage.is_remote(os.fspath(manifest)):   # relative to the remote manifest's folder
        return storage.join_url(manifest.rsplit("/", 1)[0], uri)
    return os.path.normpath(os.path.join(str(manifest.parent.resolve()), uri))


def _str_or_none(v):
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return None
    s = str(v)
    return s if s.strip() else None
