"""The one file-system layer: local folders and object storage (``s3://``, ``gs://``, ``hf://``) alike.

Built on ``pyarrow.fs`` because the sink writes Parquet with pyarrow, which then streams straight to
S3/GCS; ``hf://`` (which pyarrow lacks) goes through fsspec's ``HfFileSystem`` wrapped in
``PyFileSystem(FSSpecHandler)``. Credentials come from each file system's usual environment and config
files (``AWS_*`` variables, ``AWS_ENDPOINT_URL`` for a non-AWS server, ``~/.aws``, GCS application
credentials, ``HF_TOKEN``), never from the run config, so they never enter its fingerprint. Ray workers
read the same variables from their own environment.

Two things are built on it:

- :class:`Folder`, an output folder (the sink, the ledger readers, compaction, reconcile, the reports).
  A local folder keeps the exact local behaviour (``pathlib``, temporary name then ``os.replace``);
  an object-storage folder writes each object whole, by one upload of its complete bytes, which makes
  it appear all at once under its final name (no rename exists there, none is needed: see
  ``docs/data-format.md``, "Object storage").
- :func:`read_object` and :class:`RemoteDir`, the loader's view of a remote input and its companions
  (``.bin``, ``.mtl``, textures): every size is checked with an ``info`` call against
  ``load.max_bytes`` before a byte is downloaded, and never more than that size is read.

Every remote call is retried with exponential backoff (:data:`RETRY`); what still fails is a
:class:`StorageError`, which the load stage records as ``error.storage`` (``failed``: a rerun retries
it). A missing object is no error of storage: ``FileNotFoundError`` (``load.not_found``).
"""

import dataclasses
import fnmatch
import functools
import io
import os
import posixpath
import random
import time
import urllib.parse
from pathlib import Path, PurePosixPath

import pyarrow as pa
import pyarrow.fs as pafs
import pyarrow.parquet as pq

REMOTE_SCHEMES = ("s3", "gs", "gcs", "hf")


@dataclasses.dataclass(frozen=True)
class RetryPolicy:
    """Bounded retries of one remote call: ``attempts`` tries, sleeping ``backoff_s * 2**k`` (plus up to
    50% jitter) after the k-th failure. (Meant to become the run config's ``storage`` section.)"""

    attempts: int = 4
    backoff_s: float = 0.5


RETRY = RetryPolicy(attempts=int(os.environ.get("CURATE_STORAGE_ATTEMPTS", "4")),
                    backoff_s=float(os.environ.get("CURATE_STORAGE_BACKOFF_S", "0.5")))


SDK_ATTEMPTS = 3     # tries the S3 client library makes of one request, inside each of ours
CONNECT_TIMEOUT_S, REQUEST_TIMEOUT_S = 10.0, 60.0    # S3: seconds to connect, and to wait on a request's socket


class StorageError(Exception):
    """A storage call that kept failing after its retries (a reset connection, a 5xx, a timeout...)."""


def scheme_of(location: str | os.PathLike) -> str:
    s = os.fspath(location)
    if isinstance(s, bytes) or "://" not in s:
        return ""
    return urllib.parse.urlsplit(s).scheme.lower()


def is_remote(location) -> bool:
    """True for a URL this layer reads and writes on object storage (not a local path or ``file://``)."""
    return scheme_of(location) in REMOTE_SCHEMES


def unavailable(scheme: str) -> str | None:
    """Why URLs of ``scheme`` cannot be read here (a missing client library), or None."""
    if scheme == "hf":
        try:
            import huggingface_hub  # noqa: F401
        except ImportError:
            return "hf:// needs the huggingface_hub package (pip install huggingface_hub)"
    return None


@functools.lru_cache(maxsize=64)
def _filesystem(scheme: str, netloc: str) -> pafs.FileSystem:
    """One file system per (scheme, bucket), made once per process."""
    if scheme == "hf":
        from huggingface_hub import HfFileSystem

        return pafs.PyFileSystem(pafs.FSSpecHandler(HfFileSystem()))
    if scheme == "s3":
        # Built here rather than by FileSystem.from_uri to bound the SDK's own retries: its default strategy
        # retries a 503 about 30 times inside each of our tries (25 s for one object); ours back off between.
        endpoint = os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL") or None
        region = os.environ.get("AWS_REGION") or os.environ.get("AWS_DEFAULT_REGION")
        if endpoint is None:    # AWS itself: the bucket's own region
            region = retry(lambda: pafs.resolve_s3_region(netloc), f"region of s3://{netloc}")
        # allow_delayed_open: a file under the part size goes up in one PutObject at close (else 3 requests)
        # connect/request timeouts: a stalled connection becomes an OSError, retried here, then error.storage
        return pafs.S3FileSystem(region=region or "us-east-1", endpoint_override=endpoint, allow_delayed_open=True,
                                 connect_timeout=CONNECT_TIMEOUT_S, request_timeout=REQUEST_TIMEOUT_S,
                                 retry_strategy=pafs.AwsStandardS3RetryStrategy(max_attempts=SDK_ATTEMPTS))
    uri = f"{'gs' if scheme == 'gcs' else scheme}://{netloc}"
    fs, _ = retry(lambda: pafs.FileSystem.from_uri(uri), f"connect {uri}")
    return fs


def resolve(url: str) -> tuple[pafs.FileSystem, str]:
    """(file system, path on it) of a remote URL: ``s3://bucket/key`` -> (S3FileSystem, ``bucket/key``)."""
    scheme, _, rest = url.partition("://")
    scheme = scheme.lower()
    if scheme not in REMOTE_SCHEMES:
        raise ValueError(f"not an object-storage URL: {url!r}")
    netloc, _, key = rest.partition("/")     # the key verbatim: '#', '?', '%' are parts of object names
    return _filesystem(scheme, netloc), f"{netloc}/{key.strip('/')}".rstrip("/")


def join_url(base: str, *parts: str) -> str:
    """``base`` (a URL of a folder) joined with relative ``parts``, ``..`` folded (never above the bucket)."""
    head, _, rest = base.partition("://")
    netloc, _, key = rest.partition("/")
    key = posixpath.normpath(posixpath.join("/" + key, *parts)).lstrip("/")
    return f"{head}://{netloc}/{key}"


def retry(fn, what: str, policy: RetryPolicy | None = None):
    """``fn()``, retried on ``OSError`` (not ``FileNotFoundError``: a missing object is an answer) with
    backoff; StorageError once ``policy.attempts`` tries have failed."""
    policy = policy or RETRY
    last = None
    for k in range(max(1, policy.attempts)):
        try:
            return fn()
        except FileNotFoundError:
            raise
        except OSError as e:     # pyarrow raises OSError for every S3/GCS failure (5xx, reset, timeout, 403)
            last = e
            if k + 1 < policy.attempts:
                time.sleep(policy.backoff_s * 2 ** k * (1 + 0.5 * random.random()))
    raise StorageError(f"{what}: {type(last).__name__}: {str(last)[:400]} (after {policy.attempts} tries)")


def info(fs: pafs.FileSystem, path: str) -> pafs.FileInfo:
    return retry(lambda: fs.get_file_info(path), f"info {path}")


def read_bytes(fs: pafs.FileSystem, path: "str | pafs.FileInfo", size: int) -> bytes:
    """At most the first ``size`` bytes of an object whose size was checked (never more, whatever it holds now).
    ``path``: the object's path or its ``FileInfo``."""
    path = getattr(path, "path", path)

    def get():
        with fs.open_input_stream(path) as fh:
            return fh.read(size)
    return retry(get, f"read {path}")


def put_bytes(fs: pafs.FileSystem, path: str, data: bytes) -> None:
    """Write a whole object in one upload: it appears complete under ``path``, or not at all."""
    def put():
        with fs.open_output_stream(path) as fh:
            fh.write(data)
    retry(put, f"write {path}")


def listing(fs: pafs.FileSystem, path: str, recursive: bool = False) -> list[pafs.FileInfo]:
    """What lies under ``path`` (files and, not recursive, sub-prefixes); [] when nothing does."""
    sel = pafs.FileSelector(path, recursive=recursive, allow_not_found=True)
    return retry(lambda: fs.get_file_info(sel), f"list {path}")


def read_whole(fs: pafs.FileSystem, path: str, name: str) -> bytes:
    """All the bytes of one object (its size asked first); FileNotFoundError(``name``) when it is absent."""
    st = info(fs, path)
    if st.type != pafs.FileType.File:
        raise FileNotFoundError(name)
    return read_bytes(fs, st, st.size)


def write_file(location: str, data: bytes) -> None:
    """Write a whole file to a local path (its folder made if needed) or an object-storage URL (one upload: it
    appears complete)."""
    if is_remote(location):
        fs, key = resolve(location)
        put_bytes(fs, key, data)
    else:
        p = Path(location)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)


# --------------------------------------------------------------------------
# Remote inputs
# --------------------------------------------------------------------------


@dataclasses.dataclass
class RemoteObject:
    """A remote input's bytes (size-checked before download) and the folder its companions live in."""

    url: str
    fmt: str
    size: int
    data: bytes
    folder: "RemoteDir"


def read_object(url: str, max_bytes: int, extensions) -> RemoteObject:
    """Check (extension, size against ``max_bytes``) then download one remote input.

    Raises ``Reject`` (``load.not_found``, ``load.unsupported_format``, ``load.too_large``,
    ``load.empty``) for what is final, ``StorageError`` for what a retry may fix.
    """
    from curation.errors import Reject
    from curation.io.checks import check_name_and_size

    fs, path = resolve(url)
    st = info(fs, path)
    if st.type != pafs.FileType.File:
        raise Reject("load.not_found", f"{url}: no such object")
    fmt = check_name_and_size(path, st.size, max_bytes, extensions)
    try:
        data = read_bytes(fs, st, st.size)
    except FileNotFoundError:
        raise Reject("load.not_found", f"{url}: deleted while being read") from None
    if len(data) != st.size:
        raise StorageError(f"read {path}: {len(data)} bytes of {st.size} (the object changed or the read was cut)")
    return RemoteObject(url, fmt, st.size, data, RemoteDir(fs, posixpath.dirname(path)))


class RemoteDir:
    """The loader's companion folder on object storage: relative names only, never above it.

    Mirrors ``curation.io.checks.LocalDir`` (``resolve``, ``is_file``, ``size``, ``read``, ``names``,
    ``child``). Storage failures are raised as ``StorageError`` and also kept in ``errors`` (shared with
    children), because trimesh swallows some exceptions of its resolver (a texture it cannot get).
    """

    def __init__(self, fs: pafs.FileSystem, prefix: str, errors: list | None = None):
        self.fs, self.prefix = fs, prefix.rstrip("/")
        self.errors = errors if errors is not None else []
        self._info: dict[str, pafs.FileInfo] = {}

    def __str__(self) -> str:
        return self.prefix

    def resolve(self, uri: str) -> str:
        from curation.errors import Reject

        scheme = urllib.parse.urlsplit(uri).scheme
        rel = urllib.parse.unquote(uri).replace("\\", "/")
        if scheme or rel.startswith("/"):
            raise Reject("load.external_uri", f"URI {uri[:120]!r} is not a relative path")
        target = posixpath.normpath(posixpath.join(self.prefix, rel))
        if not target.startswith(self.prefix + "/"):
            raise Reject("load.external_uri", f"URI {uri[:120]!r} leaves the asset folder")
        return target

    def _stat(self, target: str) -> pafs.FileInfo:
        if target not in self._info:
            try:
                self._info[target] = info(self.fs, target)
            except StorageError as e:
                self.errors.append(str(e))
                raise
        return self._info[target]

    def is_file(self, target: str) -> bool:
        return self._stat(target).type == pafs.FileType.File

    def size(self, target: str) -> int:
        return self._stat(target).size

    def read(self, target: str) -> bytes:
        try:
            st = self._stat(target)
            return read_bytes(self.fs, st, st.size)
        except StorageError as e:
            self.errors.append(str(e))
            raise

    def names(self) -> list[str]:
        return sorted(posixpath.basename(i.path) for i in listing(self.fs, self.prefix))

    def child(self, namespace: str) -> "RemoteDir":
        return RemoteDir(self.fs, self.resolve(namespace), self.errors)


def list_objects(url: str) -> list[tuple[str, int]]:
    """(URL, size) of every object under a remote folder, sorted, recursively."""
    fs, path = resolve(url)
    head = url.split("://", 1)[0]
    return sorted((f"{head}://{i.path}", i.size) for i in listing(fs, path, recursive=True)
                  if i.type == pafs.FileType.File)


def read_url(url: str) -> bytes:
    """All the bytes of a small remote object (a manifest); FileNotFoundError when it is absent."""
    fs, path = resolve(url)
    return read_whole(fs, path, url)


def url_kind(url: str) -> str:
    """``file``, ``folder`` (a prefix holding objects) or ``none``."""
    fs, path = resolve(url)
    st = info(fs, path)
    if st.type == pafs.FileType.File:
        return "file"
    return "folder" if listing(fs, path) else "none"


# --------------------------------------------------------------------------
# Output folders
# --------------------------------------------------------------------------


class Folder:
    """An output folder, local or on object storage, addressed by paths under :attr:`root`.

    ``root`` is a ``pathlib.Path`` for a local folder (every method then does what the code did before
    this layer: pathlib calls, atomic temporary-name-then-rename writes) and a ``PurePosixPath`` of the
    file system's own path (``bucket/prefix``) for object storage, where every call goes through
    pyarrow's file system with retries.
    """

    def __init__(self, location: "str | os.PathLike | Folder"):
        loc = os.fspath(location) if not isinstance(location, Folder) else location.uri
        self.local = not is_remote(loc)
        if self.local:
            self.fs = None
            self.root = Path(loc)
            self.uri = str(self.root)
        else:
            self.fs, path = resolve(loc)
            self.root = PurePosixPath(path)
            self.uri = f"{scheme_of(loc)}://{path}"

    def __str__(self) -> str:
        return self.uri

    def __truediv__(self, rel: str):
        return self.root / rel

    @property
    def name(self) -> str:
        return self.root.name

    def url(self, p) -> str:
        """A path of this folder as the user would name it (local path, or ``s3://bucket/key``)."""
        return str(p) if self.local else f"{self.uri.split('://', 1)[0]}://{p}"

    def resolved(self) -> "Folder":
        return Folder(self.root.resolve()) if self.local else self

    # -- listing and metadata ------------------------------------------------
    def glob(self, sub: str, pattern: str = "*.parquet") -> list:
        """Sorted files of ``sub`` (not recursive) whose names match ``pattern``."""
        if self.local:
            return sorted((self.root / sub).glob(pattern))
        return sorted(PurePosixPath(i.path) for i in listing(self.fs, str(self.root / sub))
                      if i.type == pafs.FileType.File and fnmatch.fnmatchcase(posixpath.basename(i.path), pattern))

    def files(self, sub: str = "") -> list[tuple[object, int]]:
        """(path, size) of every file under ``sub`` (recursive), for byte counts."""
        base = self.root / sub if sub else self.root
        if self.local:
            if base.is_file():
                return [(base, base.stat().st_size)]
            return [(p, p.stat().st_size) for p in sorted(base.rglob("*")) if p.is_file()] if base.is_dir() else []
        found = listing(self.fs, str(base), recursive=True)
        if not found:
            st = info(self.fs, str(base))
            return [(base, st.size)] if st.type == pafs.FileType.File else []
        return sorted((PurePosixPath(i.path), i.size) for i in found if i.type == pafs.FileType.File)

    def is_file(self, p) -> bool:
        if self.local:
            return Path(p).is_file()
        return info(self.fs, str(p)).type == pafs.FileType.File

    def is_dir(self, sub: str = "") -> bool:
        """The folder (or ``sub``) exists: on object storage, some object lies under it."""
        base = self.root / sub if sub else self.root
        if self.local:
            return base.is_dir()
        return bool(listing(self.fs, str(base)))

    def mkdir(self) -> None:
        if self.local:
            self.root.mkdir(parents=True, exist_ok=True)   # object storage has no folders to make

    # -- whole files -------------------------------------------------------------
    def read_bytes(self, p) -> bytes:
        if self.local:
            return Path(p).read_bytes()
        return read_whole(self.fs, str(p), self.url(p))

    def read_text(self, p) -> str:
        return Path(p).read_text() if self.local else self.read_bytes(p).decode()

    def write_text(self, p, text: str) -> None:
        if self.local:
            Path(p).write_text(text)
        else:
            put_bytes(self.fs, str(p), text.encode())

    def append_text(self, p, text: str) -> None:
        """Append to a small text file (``commands.log``); on object storage a read and a whole rewrite."""
        if self.local:
            with open(p, "a") as fh:
                fh.write(text)
            return
        old = self.read_bytes(p) if self.is_file(p) else b""
        put_bytes(self.fs, str(p), old + text.encode())

    def write_atomic(self, p, data: bytes) -> None:
        """A file that appears whole or not at all: temporary name then rename; on object storage one upload."""
        if self.local:
            p = Path(p)
            p.parent.mkdir(parents=True, exist_ok=True)
            import uuid

            tmp = p.with_name(f".{p.name}.{uuid.uuid4().hex}.tmp")
            tmp.write_bytes(data)
            os.replace(tmp, p)
        else:
            put_bytes(self.fs, str(p), data)

    def unlink(self, p) -> None:
        """Delete a file; a file already gone is fine (a crashed run may have deleted it)."""
        if self.local:
            Path(p).unlink(missing_ok=True)
            return
        try:
            retry(lambda: self.fs.delete_file(str(p)), f"delete {p}")
        except FileNotFoundError:
            pass

    def replace(self, src, dst) -> None:
        """Move a file. On object storage a copy then a delete, idempotent: redone after a crash between the
        two (the source still there, the copy rewritten), or after both (nothing left to move)."""
        if self.local:
            Path(dst).parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
            return
        try:
            retry(lambda: self.fs.copy_file(str(src), str(dst)), f"copy {src}")
        except FileNotFoundError:
            if self.is_file(dst):
                return
            raise
        self.unlink(src)

    # -- Parquet -------------------------------------------------------------------
    def _where(self, p):
        return (p, None) if self.local else (str(p), self.fs)

    def read_parquet(self, p, columns: list[str] | None = None) -> pa.Table:
        path, fs = self._where(p)
        if fs is None:
            return pq.read_table(path, columns=columns)
        return retry(lambda: pq.read_table(path, columns=columns, filesystem=fs), f"read {path}")

    def parquet_metadata(self, p) -> pq.FileMetaData:
        path, fs = self._where(p)
        if fs is None:
            return pq.read_metadata(path)
        return retry(lambda: pq.read_metadata(path, filesystem=fs), f"read {path}")

    def metadata(self, p) -> dict[str, str]:
        """The key-value metadata of a file written by ``schemas.io.write_table``."""
        md = self.parquet_metadata(p).metadata or {}
        return {k.decode(): v.decode() for k, v in md.items() if not k.startswith(b"ARROW")}

    def read_column(self, p, column: str) -> list:
        """One column of a file without pre-buffering it (the shards are large, and many)."""
        path, fs = self._where(p)
        if fs is None:
            return pq.ParquetFile(path, pre_buffer=False).read(columns=[column]).column(column).to_pylist()
        return retry(lambda: pq.ParquetFile(path, pre_buffer=False, filesystem=fs).read(columns=[column])
                     .column(column).to_pylist(), f"read {path}")

    def parquet_file(self, p) -> pq.ParquetFile:
        """A ``ParquetFile`` to read row group by row group (its later reads are not retried)."""
        path, fs = self._where(p)
        return pq.ParquetFile(path) if fs is None else retry(lambda: pq.ParquetFile(path, filesystem=fs),
                                                             f"open {path}")

    def write_parquet(self, tbl: pa.Table, p, table: str, fingerprint: str, **kw):
        """``schemas.io.write_table`` into this folder (locally: temporary name, then rename)."""
        from schemas import io as sio

        if self.local:
            return sio.write_table(tbl, p, table, fingerprint, **kw)
        buf = io.BytesIO()
        sio.write_table(tbl, buf, table, fingerprint, **kw)
        put_bytes(self.fs, str(p), buf.getvalue())
        return p


def folder(location) -> Folder:
    """``location`` as a :class:`Folder` (a Folder passes through)."""
    return location if isinstance(location, Folder) else Folder(location)
