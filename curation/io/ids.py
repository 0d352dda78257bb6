"""Identifiers are data, never paths: the one place an object id becomes a file name.

An object's ``uid`` comes from outside (a manifest column) or is the sha256 of
its bytes. Anything that names a file after an object (the sink's meshes, the
dedup clean-up, the exporter, renders) goes through :func:`file_stem`, which
returns the uid itself when it is a plain name (letters, digits, ``.``, ``_``,
``-``; starting with a letter or digit; at most 128 characters) and otherwise
``id-`` plus the first 32 hex digits of the uid's sha256. The mapping is
deterministic and cannot leave the folder it is joined to: no separator, no
``..``, no absolute path, no control character, no empty name.

Source paths that are not valid UTF-8 (a folder can hold any byte sequence as
a name) are stored losslessly as ``file://`` URIs with the raw bytes
percent-encoded (RFC 8089); :func:`local_path` turns such a URI back into the
exact bytes.
"""

import hashlib
import os
import re
import urllib.parse

_PLAIN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")


def is_plain(uid: str) -> bool:
    """True when ``uid`` can be used verbatim as a file name on any file system."""
    return bool(_PLAIN.fullmatch(uid))


def file_stem(uid: str) -> str:
    """The file name stem for object ``uid``: the uid when plain, else ``id-<sha256[:32]>``."""
    if is_plain(uid):
        return uid
    raw = uid.encode("utf-8", "surrogateescape")
    return "id-" + hashlib.sha256(raw).hexdigest()[:32]


def source_uri(path: str | bytes | os.PathLike) -> str:
    """The ledger's ``source_uri`` of a local file: its path, or a percent-encoded ``file://`` URI.

    A path that UTF-8 cannot represent (bytes that ``os.fsdecode`` keeps as
    surrogates) becomes ``file://`` + the percent-encoded raw bytes, so it can
    be written to Parquet and read back to the same file.
    """
    raw = os.fsencode(path)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return "file://" + urllib.parse.quote_from_bytes(raw, safe="/")


def local_path(uri: str) -> str:
    """A local path for ``uri``: a ``file://`` URI decodes to the exact bytes (as ``os.fsdecode`` gives them,
    undecodable bytes as surrogates, which every ``os`` function takes); anything else is returned as is."""
    if uri.startswith("file://"):
        return os.fsdecode(urllib.parse.unquote_to_bytes(uri[len("file://"):]))
    return uri


def printable(text: str) -> str:
    """``text`` as valid UTF-8 for a Parquet string column: undecodable bytes (surrogates) as ``\\xNN``."""
    try:
        text.encode("utf-8")
        return text
    except UnicodeEncodeError:
        return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
