"""Checks a mesh file passes before it is parsed, and the folder-confined companion resolver.

A file is refused early, without parsing, when it is missing, of an unknown extension, too
large, or declares too many triangles in its header. A glTF's buffer and image URIs must
be relative paths inside the asset's own folder: remote URIs (any scheme), absolute paths
and ``..`` escapes are refused with ``load.external_uri`` and never opened or fetched.
``FolderResolver`` gives trimesh companion files (.bin, .mtl, textures) on the same terms.
The folder is a ``LocalDir`` (a local path) or a ``curation.io.storage.RemoteDir`` (a prefix on
object storage, whose sizes are asked before any byte is downloaded): both offer ``resolve``,
``is_file``, ``size``, ``read``, ``names`` and ``child``.
"""

import json
import os
import re
import stat
import struct
import urllib.parse

from curation import constants as C
from curation.errors import Reject

_GLTF_TRIANGLE_MODES = (4, 5)          # TRIANGLES, TRIANGLE_STRIP (decoded by trimesh)
_GLTF_FAN = 6                          # TRIANGLE_FAN: trimesh skips it; counted, or rejected when alone
_DRACO = "KHR_draco_mesh_compression"
_MESHOPT = ("EXT_meshopt_compression", "KHR_meshopt_compression")  # trimesh reads their buffers raw


def check_file(path: str, max_bytes: int) -> tuple[str, int]:
    """(format, size in bytes) or Reject: not_found, special_file, unsupported_format, too_large, empty.

    Only ``stat`` is called: nothing is opened before the size is known to be within ``max_bytes``.
    """
    try:
        st = os.stat(path)
    except OSError as e:   # absent, a dangling link, a symlink loop (ELOOP), a name too long
        raise Reject("load.not_found", f"{path}: {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise Reject("input.special_file", f"{path}: not a regular file")
    return check_name_and_size(path, st.st_size, max_bytes), st.st_size


def check_name_and_size(name: str, size: int, max_bytes: int, extensions=C.MESH_EXTENSIONS) -> str:
    """The format (extension without the dot) of a file called ``name`` holding ``size`` bytes, or Reject
    unsupported_format, too_large, empty: the checks made before a byte is read, locally or remotely."""
    ext = os.path.splitext(name)[1].lower()
    if ext not in extensions:
        raise Reject("load.unsupported_format", ext or "no extension")
    if size > max_bytes:
        raise Reject("load.too_large", f"{size} bytes > max_bytes {max_bytes}")
    if size == 0:
        raise Reject("load.empty", "zero-byte file")
    return ext[1:]


def _gltf_json(data: bytes, fmt: str) -> dict:
    """The glTF JSON header of a .gltf text or a .glb container, or Reject load.corrupt."""
    try:
        if fmt == "gltf":
            return json.loads(data.decode("utf-8-sig"))
        magic, _version, _length, chunk_len, chunk_type = struct.unpack_from("<4sIIII", data)
        if magic != b"glTF" or chunk_type != 0x4E4F534A:
            raise ValueError("not a glb container")
        return json.loads(data[20:20 + chunk_len])
    except (ValueError, struct.error, UnicodeDecodeError) as exc:
        raise Reject("load.corrupt", f"glTF header: {exc}") from None
    except RecursionError:   # JSON nested thousands deep: the file's defect, not a crash
        raise Reject("load.corrupt", "glTF header: JSON nested too deeply") from None


def check_header(data: bytes, fmt: str, folder: str, info: dict, max_faces: int,
                 budget: int | None = None) -> dict | None:
    """All pre-parse checks of the file's contents; returns the glTF JSON (None for other formats).

    A glTF whose JSON has the wrong structure (a list where an object belongs, a string
    count, ...) is Reject load.corrupt here rather than an exception deep in a parser.
    ``budget``: bytes its companions (buffers, images, data URIs) may add (None: no limit).
    """
    try:
        header = check_gltf(data, fmt, folder, info, budget) if fmt in ("glb", "gltf") else None
        check_declared_faces(data, fmt, header, max_faces)
    except (TypeError, AttributeError, KeyError, IndexError, ValueError) as exc:
        raise Reject("load.corrupt", f"glTF structure: {type(exc).__name__}: {str(exc)[:160]}") from None
    return header


def check_gltf(data: bytes, fmt: str, folder: str, info: dict, budget: int | None = None) -> dict:
    """Vet a glTF before parsing: URIs confined to ``folder``, buffers present, companions within
    ``budget`` bytes, decodable, modes."""
    header = _gltf_json(data, fmt)
    if not isinstance(header, dict):
        raise Reject("load.corrupt", f"glTF header: a JSON {type(header).__name__}, not an object")
    _check_uris(header, folder, budget)
    prims = [p for m in header.get("meshes", []) for p in m.get("primitives", [])]
    used = set(header.get("extensionsUsed", [])) | set(header.get("extensionsRequired", []))
    info.update(draco=_DRACO in used or any(_DRACO in p.get("extensions", {}) for p in prims),
                skinned=bool(header.get("skins")), extensions=sorted(used))
    if info["draco"] and not has_dracopy():
        raise Reject("load.draco_unsupported", "pip install DracoPy")
    _check_decodable(header, used, prims)
    modes = [p.get("mode", 4) for p in prims]
    if prims and not any(m in _GLTF_TRIANGLE_MODES for m in modes):
        if _GLTF_FAN in modes:
            raise Reject("load.unsupported_primitive", f"{modes.count(_GLTF_FAN)} TRIANGLE_FAN primitives")
        raise Reject("load.no_triangles", "only POINTS/LINES primitives")
    return header


def _check_uris(header: dict, folder, budget: int | None = None) -> None:
    """Every buffer/image URI is data: or a path inside ``folder``; buffers must exist; and all of them
    together (files by their size, data URIs by their length) fit in ``budget`` bytes."""
    where = as_dir(folder)
    total = 0
    for kind in ("buffers", "images"):
        for item in header.get(kind, []):
            uri = item.get("uri")
            if uri is None:
                continue
            if uri.startswith("data:"):
                total += len(uri)
                continue
            target = where.resolve(uri)
            if kind == "buffers" and not where.is_file(target):
                raise Reject("load.missing_resource", f"buffer {uri!r} not found")
            if where.is_file(target):
                total += where.size(target)
    if budget is not None and total > budget:
        raise Reject("load.too_large", f"companion buffers and images hold {total} bytes; with the file "
                     f"that is over load.max_bytes")


def _check_decodable(header: dict, used: set, prims: list) -> None:
    """Reject what trimesh would read as garbage: meshopt-compressed buffers, normalized positions."""
    meshopt = used & set(_MESHOPT)
    if meshopt:
        raise Reject("load.unsupported_extension", f"{sorted(meshopt)[0]} buffers are not decoded")
    acc = header.get("accessors", [])
    for p in prims:
        pos = p.get("attributes", {}).get("POSITION")
        if isinstance(pos, int) and 0 <= pos < len(acc) and acc[pos].get("normalized"):
            raise Reject("load.unsupported_extension", "KHR_mesh_quantization normalized POSITION")


def has_dracopy() -> bool:
    try:
        import DracoPy  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_inside(folder: str, uri: str) -> str:
    """Absolute path of a relative ``uri`` inside ``folder``, or Reject load.external_uri.

    Remote (any scheme: http, https, file, ...), absolute, and ``..``-escaping URIs are refused,
    as are symlinks whose target leaves the folder. Nothing is opened.
    """
    scheme = urllib.parse.urlsplit(uri).scheme
    rel = urllib.parse.unquote(uri)
    if scheme or rel.startswith(("/", "\\")) or os.path.isabs(rel):
        raise Reject("load.external_uri", f"URI {uri[:120]!r} is not a relative path")
    root = os.path.realpath(folder)
    target = os.path.realpath(os.path.join(root, rel))
    if os.path.commonpath([root, target]) != root:
        raise Reject("load.external_uri", f"URI {uri[:120]!r} leaves the asset folder")
    return target


def check_declared_faces(data: bytes, fmt: str, header: dict | None, max_faces: int) -> None:
    """Reject load.too_many_faces from the count a header declares, before parsing."""
    declared = _declared_faces(data, fmt, header)
    if declared > max_faces:
        raise Reject("load.too_many_faces", f"{declared} declared faces > max_faces {max_faces}")


def _declared_faces(data: bytes, fmt: str, header: dict | None) -> int:
    """A cheap lower bound on the triangle count from the file's header (0 if unknown)."""
    if fmt == "stl":
        return stl_binary_count(data) or 0
    if fmt == "ply":
        match = re.search(rb"element\s+face\s+(\d+)", data[:4096])
        return int(match.group(1)) if match else 0
    if header is not None:
        acc = header.get("accessors", [])
        counts = [acc[p.get("indices", p.get("attributes", {}).get("POSITION", -1))].get("count", 0)
                  for m in header.get("meshes", []) for p in m.get("primitives", [])
                  if p.get("mode", 4) == 4 and -1 < p.get("indices", p.get("attributes", {}).get(
                      "POSITION", -1)) < len(acc)]
        return sum(counts) // 3
    return 0


def stl_binary_count(data: bytes) -> int | None:
    """Triangle count of a binary STL (None when ASCII); Reject load.corrupt when truncated."""
    n = struct.unpack_from("<I", data, 80)[0] if len(data) >= 84 else None
    if n is not None and len(data) == 84 + 50 * n:
        return n                                   # binary, even when the header says "solid"
    if data[:5].lower() == b"solid" or n is None:
        return None
    if len(data) < 84 + 50 * n:
        raise Reject("load.corrupt", f"binary STL declares {n} triangles, holds {(len(data) - 84) // 50}")
    return n


class LocalDir:
    """A local companion folder: targets are real paths confined by :func:`resolve_inside`."""

    def __init__(self, folder: str):
        self.folder = folder

    def __str__(self) -> str:
        return self.folder

    def resolve(self, uri: str) -> str:
        return resolve_inside(self.folder, uri)

    def is_file(self, target: str) -> bool:
        return os.path.isfile(target)

    def size(self, target: str) -> int:
        return os.path.getsize(target)

    def read(self, target: str) -> bytes:
        with open(target, "rb") as fh:
            return fh.read()

    def names(self) -> list[str]:
        return sorted(os.listdir(self.folder))

    def child(self, namespace: str) -> "LocalDir":
        resolve_inside(self.folder, namespace)
        return LocalDir(os.path.join(self.folder, namespace))


def as_dir(folder):
    """A companion folder object for a local path (``LocalDir``); folder objects pass through."""
    return LocalDir(folder) if isinstance(folder, (str, os.PathLike)) else folder


class FolderResolver:
    """trimesh resolver reading companion files only inside one folder (see resolve_inside).

    ``budget`` bounds the bytes all companions may add (shared with namespaced children): a
    companion that would pass it is not read; it is listed in ``info["dropped"]`` instead.
    ``folder``: a local path, or a folder object (``LocalDir``, ``curation.io.storage.RemoteDir``).
    """

    def __init__(self, folder, info: dict, budget: int | None = None):
        self.dir = as_dir(folder)
        self.folder, self.info = str(self.dir), info
        self._left = [budget]   # one counter shared by namespaced resolvers

    def get(self, name: str) -> bytes:
        from curation.io.storage import StorageError

        try:
            target = self.dir.resolve(name)
        except Reject as exc:
            self.info.setdefault("refused", []).append(name[:120])
            raise FileNotFoundError(str(exc)) from None
        try:
            if not self.dir.is_file(target):
                self.info.setdefault("missing", []).append(name[:120])
                raise FileNotFoundError(name)
            size = self.dir.size(target)
            if self._left[0] is not None:
                if size > self._left[0]:
                    self.info.setdefault("dropped", []).append(f"{name[:120]} ({size} bytes: over load.max_bytes)")
                    raise FileNotFoundError(f"{name}: over the byte budget")
                self._left[0] -= size
            return self.dir.read(target)
        except StorageError as exc:   # kept in the folder's ``errors``: the loader fails the object (error.storage)
            raise FileNotFoundError(f"{name}: {exc}") from None

    __getitem__ = get

    def get_base(self) -> str:
        return self.folder

    def keys(self):
        return iter(self.dir.names())

    def namespaced(self, namespace: str) -> "FolderResolver":
        child = FolderResolver(self.dir.child(namespace), self.info)
        child._left = self._left
        return child

    def write(self, name, data):
        raise PermissionError("the loader never writes")
