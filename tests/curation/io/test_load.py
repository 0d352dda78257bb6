"""Loader: every real corpus entry loads with its face count or is rejected with its code;
generated files cover URI confinement, corrupt bytes, limits, quads, NaN and strips."""

import base64
import json
import struct
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from curation.errors import Reject
from curation.io import load as L
from curation.io import checks as load_checks
from curation.io.load import LoadConfig, load_mesh, sha256_file, strips_to_faces
from tests import meshes

CFG = LoadConfig()

# Entries whose expected outcome is not the manifest's trimesh count:
#  - brain_tristrips.ply: trimesh ignores the PLY `tristrips` element (manifest says 0 faces);
#    the strip of 54404 indices decodes to 36752 triangles once the repeated-index joiner
#    triangles that stitch strips together are dropped (the README's figure).
#  - points/lines only: rejected, not an empty mesh.
EXPECTED_FACES = {"brain_tristrips.ply": 36752}
EXPECTED_REJECT = {
    "pond_pointcloud.ply": "load.no_triangles",
    "line_only.obj": "load.no_triangles",
    "gltf_lines/Mesh_PrimitiveMode_01.gltf": "load.no_triangles",
}


def test_corpus_entries_load_or_reject(corpus_dir, corpus_manifest):
    """n_faces_raw equals the manifest's trimesh count (quads and n-gons triangulated as trimesh
    does); after merging by position, faces whose corners collapse are dropped and counted."""
    for row in corpus_manifest:
        name = row["file"]
        if name in EXPECTED_REJECT:
            with pytest.raises(Reject) as err:
                load_mesh(str(corpus_dir / name), CFG)
            assert err.value.code == EXPECTED_REJECT[name], name
            continue
        asset, m = load_mesh(str(corpus_dir / name), CFG)
        assert m["n_faces_raw"] == EXPECTED_FACES.get(name, int(row["faces"])), name
        assert m["n_faces"] + m["n_degenerate_faces"] == m["n_faces_raw"], name
        _check_asset(asset, m, name)
        if row["format"].startswith(("stl", "ply")):
            assert asset.info["format_detail"] == row["format"], name


def _check_asset(asset, m, name):
    v, f = asset.vertices, asset.faces
    assert v.dtype == np.float64 and v.shape[1] == 3 and f.dtype == np.int64 and f.shape[1] == 3
    assert len(f) == m["n_faces"] and len(v) == m["n_vertices"] and np.isfinite(v).all()
    assert f.min() >= 0 and f.max() < len(v), name
    assert np.ptp(v, axis=0).max() > 0, name            # never the all-zero Draco placeholder
    assert asset.face_material.shape == (len(f),) and asset.face_material.max() < len(asset.materials)
    if asset.face_uv is not None:
        assert asset.face_uv.shape == (len(f), 3, 2) and asset.face_uv.dtype == np.float32
    for mat in asset.materials:
        assert mat.base_color.shape == (4,) and mat.base_color.dtype == np.float32
        assert mat.texture is None or (mat.texture.ndim == 3 and mat.texture.shape[2] == 4
                                       and mat.texture.dtype == np.uint8)


def test_corpus_specific_facts(corpus_dir):
    """Merged vertex counts the README measured; scenes in world space; Draco decoded."""
    fox, m = load_mesh(str(corpus_dir / "fox.glb"), CFG)
    assert m["n_vertices"] == 290 and fox.info["skinned"] and fox.info["has_texture"]
    assert trimesh.Trimesh(fox.vertices, fox.faces, process=False).is_watertight
    truck, m = load_mesh(str(corpus_dir / "cesium_milk_truck.glb"), CFG)
    assert m["n_vertices"] == 1840 and m["n_nodes"] == 5
    ref = trimesh.load(str(corpus_dir / "cesium_milk_truck.glb"), force="mesh")
    np.testing.assert_allclose(truck.vertices.min(0), ref.bounds[0], atol=1e-9)
    cave, m = load_mesh(str(corpus_dir / "cave_scan_draco.glb"), CFG)
    assert cave.info["draco"] and np.ptp(cave.vertices, axis=0).min() > 1.0
    knot, _ = load_mesh(str(corpus_dir / "textured_knot/texturedknot.obj"), CFG)
    assert knot.info["has_texture"] and trimesh.Trimesh(knot.vertices, knot.faces).is_watertight
    brain, _ = load_mesh(str(corpus_dir / "brain_tristrips.ply"), CFG)
    assert trimesh.Trimesh(brain.vertices, brain.faces, process=False).is_winding_consistent
    beetle, _ = load_mesh(str(corpus_dir / "beetle.obj"), CFG)   # its .mtl is missing
    assert len(beetle.faces) == 2053 and beetle.info["missing"]
    spot, _ = load_mesh(str(corpus_dir / "spot.obj"), CFG)       # UVs, no material: no placeholder
    assert spot.info["has_uv"] and not spot.info["has_texture"]
    capsule, _ = load_mesh(str(corpus_dir / "capsule/capsule.obj"), CFG)
    tex = capsule.materials[0].texture
    assert max(tex.shape[:2]) == CFG.max_texture_size and (capsule.materials[0].base_color == 1).all()


def test_corpus_big_mesh_is_fast(corpus_dir):
    load_mesh(str(corpus_dir / "unit_cube.stl"), CFG)            # trimesh imported
    t = time.process_time()                                      # CPU time: robust to a busy machine
    _, m = load_mesh(str(corpus_dir / "ogre.obj"), CFG)          # 124K faces, text OBJ
    assert m["n_faces"] > 100_000 and time.process_time() - t < 2.0


# --- generated files ----------------------------------------------------------

def _gltf_dict(vertices, faces, buffer_uri: str | None = None, extra: dict | None = None):
    """(glTF JSON dict, binary buffer) of one node with one triangle primitive."""
    blob = vertices.astype("<f4").tobytes() + faces.astype("<u4").tobytes()
    nv = len(vertices) * 12
    gltf = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
            "nodes": [{"mesh": 0}], "meshes": [{"primitives": [{"attributes": {"POSITION": 0},
                                                                "indices": 1}]}],
            "buffers": [{"byteLength": len(blob)} | ({"uri": buffer_uri} if buffer_uri else {})],
            "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": nv},
                            {"buffer": 0, "byteOffset": nv, "byteLength": len(blob) - nv}],
            "accessors": [{"bufferView": 0, "componentType": 5126, "count": len(vertices), "type": "VEC3",
                           "min": vertices.min(0).tolist(), "max": vertices.max(0).tolist()},
                          {"bufferView": 1, "componentType": 5125, "count": faces.size, "type": "SCALAR"}]}
    gltf.update(extra or {})
    return gltf, blob


def _write_glb(path: Path, vertices, faces, buffer_uri: str | None = None, extra: dict | None = None):
    """A minimal glb (one node, one triangle primitive); with ``buffer_uri`` the buffer is external."""
    gltf, blob = _gltf_dict(vertices, faces, buffer_uri, extra)
    js = json.dumps(gltf).encode()
    js += b" " * (-len(js) % 4)
    chunks = struct.pack("<II", len(js), 0x4E4F534A) + js
    if buffer_uri is None:
        chunks += struct.pack("<II", len(blob), 0x004E4942) + blob
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks)
    return blob


class _OpenSpy:
    """Audit hook recording every file opened and every socket connect while active."""

    active = False
    opened: list = []
    connects: list = []

    @classmethod
    def hook(cls, event, args):
        if not cls.active:
            return
        if event == "open" and isinstance(args[0], (str, bytes, Path)):
            cls.opened.append(str(args[0]))
        elif event in ("socket.connect", "socket.getaddrinfo", "urllib.Request"):
            cls.connects.append(event)


sys.addaudithook(_OpenSpy.hook)


@pytest.fixture
def spy():
    """The spy, off; a test turns it on with ``spy.active = True`` once its files are written."""
    _OpenSpy.opened.clear()
    _OpenSpy.connects.clear()
    yield _OpenSpy
    _OpenSpy.active = False


@pytest.mark.parametrize("uri", ["http://example.com/secret.bin", "https://example.com/a.bin",
                                 "../outside.bin", "sub/../../outside.bin", "%2E%2E/outside.bin",
                                 "/etc/passwd", "file:///etc/passwd"])
def test_gltf_external_uri_refused_and_never_opened(tmp_path, spy, uri):
    v, f = meshes.box()
    asset_dir = tmp_path / "asset"
    asset_dir.mkdir()
    blob = _write_glb(asset_dir / "a.glb", v, f, buffer_uri=uri)
    (tmp_path / "outside.bin").write_bytes(blob)               # a real file the URI points at
    spy.active = True
    with pytest.raises(Reject) as err:
        load_mesh(str(asset_dir / "a.glb"), CFG)
    assert err.value.code == "load.external_uri"
    assert not any(p.endswith("outside.bin") or p.startswith("/etc") for p in spy.opened), spy.opened
    assert not spy.connects


def test_gltf_symlink_leaving_folder_refused(tmp_path, spy):
    v, f = meshes.box()
    (tmp_path / "asset").mkdir()
    blob = _write_glb(tmp_path / "asset" / "a.glb", v, f, buffer_uri="link.bin")
    (tmp_path / "outside.bin").write_bytes(blob)
    (tmp_path / "asset" / "link.bin").symlink_to(tmp_path / "outside.bin")
    spy.active = True
    with pytest.raises(Reject) as err:
        load_mesh(str(tmp_path / "asset" / "a.glb"), CFG)
    assert err.value.code == "load.external_uri"
    assert not any(p.endswith(("outside.bin", "link.bin")) for p in spy.opened), spy.opened


def test_gltf_external_image_refused(tmp_path):
    v, f = meshes.box()
    _write_glb(tmp_path / "a.glb", v, f, extra={"images": [{"uri": "../tex.png"}]})
    with pytest.raises(Reject) as err:
        load_mesh(str(tmp_path / "a.glb"), CFG)
    assert err.value.code == "load.external_uri"


def test_gltf_inside_buffer_data_uri_and_missing(tmp_path, spy):
    v, f = meshes.box()
    blob = _write_glb(tmp_path / "a.gltf.glb", v, f, buffer_uri="sub/a%20b.bin")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "a b.bin").write_bytes(blob)
    spy.active = True
    asset, m = load_mesh(str(tmp_path / "a.gltf.glb"), CFG)
    spy.active = False
    assert m["n_faces"] == 12 and m["n_vertices"] == 8
    assert any(p.endswith("sub/a b.bin") for p in spy.opened)  # the spy sees the loader's opens
    _write_glb(tmp_path / "d.glb", v, f, buffer_uri="data:application/octet-stream;base64,"
               + base64.b64encode(blob).decode())
    assert load_mesh(str(tmp_path / "d.glb"), CFG)[1]["n_faces"] == 12
    _write_glb(tmp_path / "m.glb", v, f, buffer_uri="missing.bin")
    with pytest.raises(Reject) as err:
        load_mesh(str(tmp_path / "m.glb"), CFG)
    assert err.value.code == "load.missing_resource"


def test_gltf_fans_rejected_alone_counted_when_mixed(tmp_path):
    v, f = meshes.box()
    fan = {"meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1, "mode": 6}]}]}
    _write_glb(tmp_path / "fan.glb", v, f, extra=fan)
    with pytest.raises(Reject) as err:
        load_mesh(str(tmp_path / "fan.glb"), CFG)
    assert err.value.code == "load.unsupported_primitive"
    prims = [{"attributes": {"POSITION": 0}, "indices": 1}, {"attributes": {"POSITION": 0}, "mode": 6}]
    _write_glb(tmp_path / "mixed.glb", v, f, extra={"meshes": [{"primitives": prims}]})
    _, m = load_mesh(str(tmp_path / "mixed.glb"), CFG)
    assert m["n_faces"] == 12 and m["n_skipped_primitives"] == 1


def test_gltf_undecodable_extensions_rejected(tmp_path):
    v, f = meshes.box()
    _write_glb(tmp_path / "mo.glb", v, f, extra={"extensionsUsed": ["EXT_meshopt_compression"],
                                                "extensionsRequired": ["EXT_meshopt_compression"]})
    with pytest.raises(Reject) as err:
        load_mesh(str(tmp_path / "mo.glb"), CFG)
    assert err.value.code == "load.unsupported_extension"


def test_gltf_instancing_counted_before_flattening(tmp_path):
    v, f = meshes.icosphere(2)
    nodes = [{"mesh": 0, "translation": [3.0 * i, 0, 0]} for i in range(50)]
    _write_glb(tmp_path / "many.glb", v, f, extra={"nodes": nodes, "scenes": [{"nodes": list(range(50))}]})
    assert load_mesh(str(tmp_path / "many.glb"), CFG)[1]["n_faces"] == 50 * len(f)
    with pytest.raises(Reject) as err:
        load_mesh(str(tmp_path / "many.glb"), LoadConfig(max_faces=49 * len(f)))
    assert err.value.code == "load.too_many_faces"


def test_gltf_scene_transforms_and_mirror(tmp_path):
    v, f = meshes.box()
    nodes = {"nodes": [{"children": [1]}, {"mesh": 0, "translation": [10, 0, 0], "scale": [-1, 1, 1]}],
             "scenes": [{"nodes": [0]}]}
    _write_glb(tmp_path / "s.glb", v, f, extra=nodes)
    asset, _ = load_mesh(str(tmp_path / "s.glb"), CFG)
    np.testing.assert_allclose(asset.vertices.mean(0), [10, 0, 0], atol=1e-9)
    assert meshes.signed_volume(asset.vertices, asset.faces) == pytest.approx(1.0)  # winding fixed


@pytest.mark.parametrize("name,data", [("bad.glb", b"glTF\x02\x00\x00\x00garbage"),
                                       ("bad.gltf", b"{not json"),
                                       ("bad.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 5\n"
                                                   b"property float x\nend_header\n\x00"),
                                       ("bad.off", b"OFF\n3 1 0\n0 0 0\n1 0\n"),
                                       ("index.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n"),
                                       ("bad.stl", b"\x00" * 80 + b"\xe8\x03\x00\x00" + b"\xff" * 30)])
def test_corrupt_bytes(tmp_path, name, data):
    (tmp_path / name).write_bytes(data)
    with pytest.raises(Reject) as err:
        load_mesh(str(tmp_path / name), CFG)
    assert err.value.code == "load.corrupt", err.value.detail


def test_missing_unsupported_empty(tmp_path):
    for name, code in [("nope.obj", "load.not_found"), ("a.fbx", "load.unsupported_format"),
                       ("z.obj", "load.empty")]:
        if code != "load.not_found":
            (tmp_path / name).write_bytes(b"" if code == "load.empty" else b"x")
        with pytest.raises(Reject) as err:
            load_mesh(str(tmp_path / name), CFG)
        assert err.value.code == code


def _obj(path: Path, vertices, faces_text: str):
    path.write_text("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in vertices) + faces_text)


def test_size_and_face_limits(tmp_path):
    v, f = meshes.icosphere(2)
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "s.stl")
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "s.obj")
    size = (tmp_path / "s.stl").stat().st_size
    with pytest.raises(Reject) as err:
        load_mesh(str(tmp_path / "s.stl"), LoadConfig(max_bytes=size - 1))
    assert err.value.code == "load.too_large"
    for name in ("s.stl", "s.obj"):        # declared-count (binary stl) and parsed-count paths
        with pytest.raises(Reject) as err:
            load_mesh(str(tmp_path / name), LoadConfig(max_faces=len(f) - 1))
        assert err.value.code == "load.too_many_faces"
        assert load_mesh(str(tmp_path / name), LoadConfig(max_faces=len(f)))[1]["n_faces"] == len(f)


def test_obj_quad_ngon_and_missing_mtl(tmp_path):
    v = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (3, 1, 0), (2.5, 2, 0), (1.5, 1.5, 0)]
    _obj(tmp_path / "q.obj", v, "mtllib gone.mtl\nusemtl x\nf 1 2 3 4\nf 5 6 7 8 2\n")
    asset, m = load_mesh(str(tmp_path / "q.obj"), CFG)
    assert m["n_faces"] == 2 + 3 and len(asset.vertices) == 8
    normals = np.cross(*(asset.vertices[asset.faces[:, i]] - asset.vertices[asset.faces[:, 0]]
                         for i in (1, 2)))
    assert (normals[:, 2] > 0).all()                       # file winding (CCW seen from +Z) kept


def test_obj_mtl_outside_folder_not_opened(tmp_path, spy):
    (tmp_path / "asset").mkdir()
    (tmp_path / "outside.mtl").write_text("newmtl x\nKd 1 0 0\nmap_Kd outside.png\n")
    _obj(tmp_path / "asset" / "a.obj", [(0, 0, 0), (1, 0, 0), (0, 1, 0)],
         "mtllib ../outside.mtl\nusemtl x\nf 1 2 3\n")
    spy.active = True
    asset, m = load_mesh(str(tmp_path / "asset" / "a.obj"), CFG)   # appearance is optional: loads
    assert m["n_faces"] == 1 and not any(p.endswith("outside.mtl") for p in spy.opened), spy.opened
    assert any(r.endswith("outside.mtl") for r in asset.info.get("refused", []))


def test_obj_points_lines_nan_and_collapsed(tmp_path):
    _obj(tmp_path / "l.obj", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], "l 1 2 3\n")
    _obj(tmp_path / "n.obj", [(0, 0, 0), (1, float("nan"), 0), (0, 1, 0)], "f 1 2 3\n")
    _obj(tmp_path / "c.obj", [(1, 1, 1), (1, 1, 1), (1, 1, 1)], "f 1 2 3\nf 3 2 1\n")
    for name, code in [("l.obj", "load.no_triangles"), ("n.obj", "load.non_finite"),
                       ("c.obj", "load.degenerate")]:
        with pytest.raises(Reject) as err:
            load_mesh(str(tmp_path / name), CFG)
        assert err.value.code == code, name


def test_draco_guards(monkeypatch):
    part = L._Part(np.zeros((30, 3)), np.arange(30).reshape(10, 3))
    with pytest.raises(Reject) as err:
        L._guard_collapsed([part], {"draco": True})
    assert err.value.code == "load.draco_unsupported"
    assert L._guard_collapsed([part], {}) == 1              # not Draco: counted, then degenerate


def test_draco_without_decoder(tmp_path, monkeypatch):
    v, f = meshes.box()
    _write_glb(tmp_path / "d.glb", v, f, extra={"extensionsUsed": ["KHR_draco_mesh_compression"]})
    monkeypatch.setattr(load_checks, "has_dracopy", lambda: False)
    with pytest.raises(Reject) as err:
        load_mesh(str(tmp_path / "d.glb"), CFG)
    assert err.value.code == "load.draco_unsupported"


def test_ply_tristrips_and_binary(tmp_path):
    strip = np.array([0, 1, 2, 3, -1, 4, 5, 6, 6, 7], np.int32)
    v = np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0], [0, 0, 1], [0, 1, 1], [1, 0, 1], [1, 1, 1]],
                 np.float32)
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 8\nproperty float x\nproperty float y\n"
            b"property float z\nelement tristrips 1\nproperty list int int vertex_indices\nend_header\n")
    (tmp_path / "t.ply").write_bytes(head + v.tobytes() + struct.pack("<i", len(strip)) + strip.tobytes())
    asset, m = load_mesh(str(tmp_path / "t.ply"), CFG)
    assert asset.info["tristrips"] and m["n_faces"] == 2 + 1
    normals = np.cross(*(asset.vertices[asset.faces[:, i]] - asset.vertices[asset.faces[:, 0]]
                         for i in (1, 2)))
    assert np.allclose(normals[:2, 2], normals[0, 2])        # alternating winding: one orientation
    np.testing.assert_array_equal(strips_to_faces([0, 1, 2, 3, 4]), [[0, 1, 2], [2, 1, 3], [2, 3, 4]])


@pytest.mark.parametrize("k", [4, 5, 6])
def test_ply_uniform_ngons_are_fanned(tmp_path, k):
    ring = [(np.cos(a), np.sin(a), 0.0) for a in np.linspace(0, 2 * np.pi, k, endpoint=False)]
    head = (f"ply\nformat ascii 1.0\nelement vertex {k}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n")
    body = "".join(f"{x} {y} {z}\n" for x, y, z in ring) + f"{k} " + " ".join(map(str, range(k))) + "\n"
    (tmp_path / "p.ply").write_text(head + body)
    asset, m = load_mesh(str(tmp_path / "p.ply"), CFG)
    assert m["n_faces"] == k - 2 and set(asset.faces.ravel()) == set(range(k))
    area = 0.5 * np.linalg.norm(np.cross(*(asset.vertices[asset.faces[:, i]] - asset.vertices[asset.faces[:, 0]]
                                          for i in (1, 2))), axis=1).sum()
    assert area == pytest.approx(0.5 * k * np.sin(2 * np.pi / k))


def test_off_fast_path_and_modelnet_header(tmp_path):
    v, f = meshes.box()
    body = "".join(f"{x} {y} {z}\n" for x, y, z in v) + "".join(f"3 {a} {b} {c}\n" for a, b, c in f)
    for name, head in [("plain.off", "OFF\n8 12 0\n"), ("glued.off", "OFF8 12 0\n"),
                       ("comment.off", "OFF\n# a comment\n8 12 0\n")]:
        (tmp_path / name).write_text(head + body)
        asset, m = load_mesh(str(tmp_path / name), CFG)
        assert m["n_faces"] == 12 and meshes.signed_volume(asset.vertices, asset.faces) == pytest.approx(1.0)


@pytest.mark.parametrize("ext", ["ply", "stl", "off", "glb", "obj"])
def test_round_trip_formats(tmp_path, ext):
    v, f = meshes.torus()
    trimesh.Trimesh(v, f, process=False).export(tmp_path / f"t.{ext}")
    asset, m = load_mesh(str(tmp_path / f"t.{ext}"), CFG)
    assert m["n_faces"] == len(f) and m["n_vertices"] == len(v)
    assert meshes.signed_volume(asset.vertices, asset.faces) == pytest.approx(meshes.signed_volume(v, f),
                                                                             rel=1e-5)


def test_merge_by_position_and_sha(tmp_path):
    v, f = meshes.soup(meshes.box())
    merged, faces = L.merge_by_position(v, f)
    assert len(merged) == 8 and trimesh.Trimesh(merged, faces, process=False).is_watertight
    (tmp_path / "x").write_bytes(b"abc")
    assert sha256_file(str(tmp_path / "x")).startswith("ba7816bf")
    with pytest.raises(Reject) as err:
        sha256_file(str(tmp_path / "absent"))
    assert err.value.code == "load.not_found"


def test_mutated_files_reject_or_load_a_valid_asset(tmp_path):
    """Seeded byte flips, truncations and insertions of the sample corpus: each either raises ``Reject`` with a
    final ``load.*`` code (a defect of the file, never a retryable ``error.*``) or returns an asset whose arrays
    keep the loader's contract (finite float64 vertices, int64 faces indexing them)."""
    from curation.tools.synth import write_sample_corpus

    rng = np.random.default_rng(0)
    outcomes = {"rejected": 0, "loaded": 0}
    for entry in write_sample_corpus(str(tmp_path / "src"), seed=0):
        src = Path(entry["uri"]).read_bytes()
        for k in range(8):
            data = bytearray(src)
            cut = int(rng.integers(1, len(data)))
            if k % 3 == 0:
                data[cut] = int(rng.integers(256))
            elif k % 3 == 1:
                data = data[:cut]
            else:
                data[cut:cut] = rng.integers(0, 256, 16).astype(np.uint8).tobytes()
            path = tmp_path / f"m.{entry['format']}"
            path.write_bytes(bytes(data))
            case = f"{entry['uid']} mutation {k} at byte {cut}"
            try:
                asset, metrics = load_mesh(str(path), LoadConfig(max_faces=1_000_000))
            except Reject as e:
                assert e.code.startswith("load."), (case, e.code)
                outcomes["rejected"] += 1
                continue
            outcomes["loaded"] += 1
            v, f = asset.vertices, asset.faces
            assert v.ndim == 2 and v.shape[1] == 3 and v.dtype == np.float64, case
            assert np.isfinite(v).all(), case
            assert f.ndim == 2 and f.shape[1] == 3 and f.dtype == np.int64, case
            assert len(f) > 0 and f.min() >= 0 and f.max() < len(v), case
            assert metrics["n_faces"] == len(f), case
    # the mutations exercise both outcomes, so neither branch's checks are vacuous
    assert outcomes["rejected"] > 0 and outcomes["loaded"] > 0, outcomes


@pytest.mark.parametrize("mutate", [
    lambda j: j.__setitem__("buffers", 5),
    lambda j: j["buffers"][0].__setitem__("uri", 5),
    lambda j: j["buffers"][0].__setitem__("uri", "a\x00b.bin"),
    lambda j: j["meshes"][0].__setitem__("primitives", None),
    lambda j: j["meshes"][0]["primitives"][0].__setitem__("indices", "a"),
    lambda j: j["accessors"][0].__setitem__("count", "x"),
    lambda j: j.__setitem__("nodes", "x"),
    lambda j: j["nodes"][0].__setitem__("matrix", [1, 2]),
    lambda j: j["bufferViews"][0].__setitem__("byteOffset", 10 ** 9),
])
def test_malformed_gltf_json_is_corrupt(tmp_path, mutate):
    v, f = meshes.box()
    header, blob = _gltf_dict(v, f, buffer_uri="a.bin")
    (tmp_path / "a.bin").write_bytes(blob)
    mutate(header)
    (tmp_path / "bad.gltf").write_text(json.dumps(header))
    with pytest.raises(Reject) as err:
        load_mesh(str(tmp_path / "bad.gltf"), CFG)
    assert err.value.code == "load.corrupt"


def test_skinned_gltf_mesh_is_taken_at_bind_pose_ignoring_its_node_transforms(tmp_path):
    """glTF spec: a skinned mesh node's world transform is ignored; the stored vertices are the bind pose."""
    v, f = meshes.box((1.0, 2.0, 3.0), center=(0.5, 0.0, 0.0))
    quarter = [np.sin(np.pi / 4), 0.0, 0.0, np.cos(np.pi / 4)]  # 90 deg about X (xyzw)
    nodes = [{"name": "armature", "rotation": quarter, "children": [1, 2]},
             {"name": "body", "mesh": 0, "translation": [5.0, 0.0, 0.0], "scale": [2.0, 2.0, 2.0]},
             {"name": "joint"}]
    plain = {"scenes": [{"nodes": [0]}], "nodes": nodes}
    _write_glb(tmp_path / "plain.glb", v, f, extra=plain)
    skinned = {"scenes": [{"nodes": [0]}], "skins": [{"joints": [2]}],
               "nodes": [nodes[0], {**nodes[1], "skin": 0}, nodes[2]]}
    _write_glb(tmp_path / "skinned.glb", v, f, extra=skinned)
    a_plain, _ = load_mesh(str(tmp_path / "plain.glb"), CFG)
    a_skin, _ = load_mesh(str(tmp_path / "skinned.glb"), CFG)
    assert a_skin.info["skinned"] and not a_plain.info["skinned"]
    np.testing.assert_allclose(np.sort(a_skin.vertices, axis=0), np.sort(v, axis=0), atol=1e-6)
    ext = np.ptp(a_plain.vertices, axis=0)  # the control: node transforms applied (x2, then Y <-> Z)
    np.testing.assert_allclose(ext, [2.0, 6.0, 4.0], atol=1e-5)
