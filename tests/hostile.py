"""Generators of hostile inputs, each with the verdict the funnel must give it.

``file_cases(folder)`` writes one file (or folder entry) per case into ``folder``
and returns ``{name: (status, reason)}``; ``None`` as the status means the entry
must get no ledger row (a skipped hidden entry). Families: empty, garbage,
truncated and mutated files per format, size and count bombs, non-finite and
extreme numbers, glTF companion tricks (traversal, schemes, missing and oversized
buffers, deep JSON), odd names, symlinks and special files.
"""

import json
import os
import random
import socket
import struct
from pathlib import Path

import numpy as np
import trimesh

from tests import meshes

FORMATS = ("obj", "ply", "stl", "off", "glb", "gltf")
OK = ("accepted", None)


def _r(code: str) -> tuple[str, str]:
    return ("rejected", code)


def mesh_bytes(fmt: str, mesh=None) -> bytes:
    """A valid small closed mesh in ``fmt`` (a glTF with its buffer embedded as a data URI)."""
    v, f = mesh if mesh is not None else meshes.icosphere(2)
    tm = trimesh.Trimesh(v, f, process=False)
    if fmt == "gltf":
        return trimesh.exchange.gltf.export_gltf(tm, embed_buffers=True)["model.gltf"]
    data = tm.export(file_type=fmt)
    return data.encode() if isinstance(data, str) else data


def gltf_with_buffer(uri: str, byte_length: int = 36) -> bytes:
    """A one-triangle glTF whose buffer is ``uri`` (the caller decides where it points)."""
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                          "min": [0, 0, 0], "max": [1, 1, 0]}],
           "bufferViews": [{"buffer": 0, "byteLength": 36}], "buffers": [{"uri": uri, "byteLength": byte_length}]}
    return json.dumps(doc).encode()


def triangle_buffer() -> bytes:
    return struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)


def obj_text(vertices, faces) -> bytes:
    lines = ([f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in vertices]
             + [f"f {int(a) + 1} {int(b) + 1} {int(c) + 1}" for a, b, c in faces])
    return ("\n".join(lines) + "\n").encode()


def _write(folder: Path, name: str | bytes, data: bytes) -> None:
    path = os.path.join(os.fsencode(folder), os.fsencode(name))
    with open(path, "wb") as fh:
        fh.write(data)


def file_cases(folder: Path, outside: Path) -> dict:
    """Write the file-level hostile cases into ``folder``; ``outside`` is a folder beside it (link targets)."""
    folder.mkdir(parents=True, exist_ok=True)
    outside.mkdir(parents=True, exist_ok=True)
    cases: dict = {}

    def add(name, data, verdict):
        _write(folder, name, data)
        cases[name] = verdict

    rng = random.Random(0)
    # --- empty and garbage, per format ---------------------------------------------------------
    for fmt in FORMATS:
        add(f"empty.{fmt}", b"", _r("load.empty"))
    garbage = bytes(rng.randrange(256) for _ in range(3000))
    expect_garbage = {"obj": _r("load.empty"), "ply": _r("load.corrupt"), "stl": _r("load.corrupt"),
                      "off": _r("load.corrupt"), "glb": _r("load.corrupt"), "gltf": _r("load.corrupt")}
    for fmt in FORMATS:
        add(f"garbage.{fmt}", garbage, expect_garbage[fmt])
    # --- truncated valid files -------------------------------------------------------------------
    trunc_expect = {
        "ply": _r("load.corrupt"), "stl": _r("load.corrupt"), "glb": _r("load.corrupt"), "gltf": _r("load.corrupt"),
    }
    for fmt in ("ply", "stl", "glb", "gltf"):
        data = mesh_bytes(fmt)
        for frac in (0.1, 0.5, 0.9):
            add(f"trunc{int(frac * 100)}.{fmt}", data[: int(len(data) * frac)], trunc_expect[fmt])
    # --- non-finite and extreme numbers --------------------------------------------------------
    v, f = meshes.icosphere(1)
    for label, value in (("nan", float("nan")), ("inf", float("inf")), ("neginf", float("-inf"))):
        bad = v.copy()
        bad[3, 1] = value
        add(f"nonfinite_{label}.obj", obj_text(bad, f), _r("load.non_finite"))
    add("overflow_literal.obj", b"v 1e999 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\n", _r("load.non_finite"))
    for label, scale in (("1e300", 1e300), ("1e308", 1e308), ("1e20", 1e20)):
        add(f"extreme_{label}.obj", obj_text(v * scale, f), _r("load.extreme_coordinates"))
    add("tiny_1e-300.obj", obj_text(v * 1e-300, f), _r("normalize.zero_extent"))
    # --- count bombs (declared far more than present) ---------------------------------------------
    add("bomb_faces.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        b"property float z\nelement face 4000000000\nproperty list uchar int vertex_indices\nend_header\n"
        b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", _r("load.too_many_faces"))
    add("bomb_count_short.stl", b"\0" * 80 + struct.pack("<I", 2_000_000_000) + b"\0" * 100, _r("load.corrupt"))
    doc = json.loads(gltf_with_buffer("data:application/octet-stream;base64,AAAA"))
    doc["accessors"][0]["count"] = 3 * 200_000_000
    doc["meshes"][0]["primitives"][0]["indices"] = 0
    add("bomb_accessor.gltf", json.dumps(doc).encode(), _r("load.too_many_faces"))
    # --- structure tricks ----------------------------------------------------------------------
    add("deep_json.gltf", b"[" * 100_000 + b"]" * 100_000, _r("load.corrupt"))
    add("deep_object.gltf", b'{"a":' * 50_000 + b"1" + b"}" * 50_000, _r("load.corrupt"))
    add("list_top.gltf", b"[1, 2, 3]", _r("load.corrupt"))
    add("string_count.gltf", gltf_with_buffer("data:application/octet-stream;base64,AAAA").replace(
        b'"count": 3', b'"count": "3"'), _r("load.corrupt"))
    add("lines_only.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\nl 2 3\n", _r("load.no_triangles"))
    add("points_only.ply", trimesh.PointCloud(np.random.default_rng(0).random((50, 3))).export(file_type="ply"),
        _r("load.no_triangles"))
    add("degenerate.obj", b"v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\nf 1 2 3\n", _r("load.degenerate"))
    add("index_out_of_range.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", _r("load.corrupt"))
    # --- glTF companions: traversal, schemes, missing, oversized -----------------------------------
    (outside / "secret.bin").write_bytes(triangle_buffer())
    for label, uri in (("dotdot", "../outside/secret.bin"), ("abs", str(outside / "secret.bin")),
                       ("file_scheme", f"file://{outside / 'secret.bin'}"), ("http", "http://127.0.0.1:9/x.bin"),
                       ("s3", "s3://bucket/x.bin"), ("encoded_dotdot", "..%2Foutside%2Fsecret.bin")):
        add(f"uri_{label}.gltf", gltf_with_buffer(uri), _r("load.external_uri"))
    os.symlink(outside / "secret.bin", folder / "linked_secret.bin")
    add("uri_symlink_out.gltf", gltf_with_buffer("linked_secret.bin"), _r("load.external_uri"))
    cases["linked_secret.bin"] = None     # not a mesh extension: skipped (no row)
    add("uri_missing.gltf", gltf_with_buffer("nowhere.bin"), _r("load.missing_resource"))
    with open(folder / "huge.bin", "wb") as fh:     # sparse: 1.5 GiB declared, no disk used
        fh.truncate(3 << 29)
    cases["huge.bin"] = None
    add("uri_huge_buffer.gltf", gltf_with_buffer("huge.bin", 3 << 29), _r("load.too_large"))
    with open(folder / "huge_main.stl", "wb") as fh:   # sparse 1.1 GiB main file: refused before hashing
        fh.truncate((1 << 30) + (100 << 20))
    cases["huge_main.stl"] = _r("load.too_large")
    # --- odd names (all valid meshes: accepted) -------------------------------------------------
    good = mesh_bytes("obj", meshes.box((1.0, 0.6, 0.4)))
    for k, name in enumerate((b"latin1_\xe9\xff.obj", b"bad_utf8_\xc3\x28.obj", "spaces and 'quotes'.obj",
                              "pct%2e%2e.obj", "newline\nname.obj", "unicode_形状.obj", "semi;colon&amp.obj",
                              "-dash-first.obj")):
        add(name, mesh_bytes("obj", meshes.box((1.0, 0.5 + 0.05 * k, 0.4))), OK)   # distinct bytes: no dedup
    # --- hidden entries, symlinks, special files -----------------------------------------------
    add(".hidden.obj", good, None)
    (folder / ".hidden_dir").mkdir()
    _write(folder / ".hidden_dir", "inside.obj", good)
    (outside / "real.obj").write_bytes(good)
    os.symlink(outside / "real.obj", folder / "link_out.obj")
    cases["link_out.obj"] = _r("input.symlink")
    _write(folder, "target_in.obj", mesh_bytes("obj", meshes.box((0.7, 0.6, 0.4))))
    cases["target_in.obj"] = OK
    os.symlink(folder / "target_in.obj", folder / "link_in.obj")
    cases["link_in.obj"] = _r("input.symlink")
    os.symlink(folder / "loop_b.obj", folder / "loop_a.obj")
    os.symlink(folder / "loop_a.obj", folder / "loop_b.obj")
    cases["loop_a.obj"] = cases["loop_b.obj"] = _r("input.symlink")
    os.symlink(folder / "absent.obj", folder / "dangling.obj")
    cases["dangling.obj"] = _r("input.symlink")
    os.symlink(outside, folder / "linked_dir")
    cases["linked_dir"] = _r("input.symlink")
    os.mkfifo(folder / "fifo.obj")
    cases["fifo.obj"] = _r("input.special_file")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.bind(str(folder / "sock.stl"))
    sock.close()
    cases["sock.stl"] = _r("input.special_file")
    try:
        os.mknod(folder / "device.ply", 0o600 | 0o020000, os.makedev(1, 3))   # a character device (/dev/null's)
        cases["device.ply"] = _r("input.special_file")
    except PermissionError:
        pass
    return cases


def mutations(data: bytes, seed: int, n: int) -> list[bytes]:
    """``n`` fuzzed copies of ``data``: byte flips, a cut, a duplicated slice, a zeroed run."""
    rng = random.Random(seed)
    out = []
    for k in range(n):
        b = bytearray(data)
        kind = k % 4
        if kind == 0:
            for _ in range(max(1, len(b) // 500)):
                i = rng.randrange(len(b))
                b[i] = rng.randrange(256)
        elif kind == 1:
            b = b[: rng.randrange(1, len(b))]
        elif kind == 2:
            i, j = sorted(rng.sample(range(len(b)), 2))
            b = b[:j] + b[i:j] + b[j:]
        else:
            i = rng.randrange(len(b))
            b[i:i + 64] = bytes(min(64, len(b) - i))
        out.append(bytes(b))
    return out
