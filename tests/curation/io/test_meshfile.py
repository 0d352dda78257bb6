"""Tests of curation.io.meshfile (the stored mesh: a Draco-compressed GLB).

Properties: a round trip keeps the surface within the quantization bound (exact point-to-triangle
distances both ways, Open3D) and the topology (closed, manifold, same genus and volume, by the reference
``mesh_stats``); the project's own loader reads the file back as the same surface (an independent
decoder path: trimesh's glTF reader with DracoPy); the file is several times smaller than binary PLY;
a mesh past the normalized frame (a canonicalized one turns its corners out of it) keeps the bound relative
to its size.
"""

import numpy as np
import pytest

from curation.geometry.distance import surface_distance
from curation.geometry.metrics import mesh_stats
from curation.io.meshfile import DRACO_BITS, decode_glb, encode_glb, ply_bytes
from tests import meshes as M

BOUND = np.sqrt(3) * 2.0 / 2 ** (DRACO_BITS + 1) + 1e-7     # half a step per axis over a cube of side 2 (+ float32)


@pytest.fixture(scope="module")
def torus():
    v, f = M.torus(0.6, 0.25, 96, 48)
    return np.asarray(v, np.float64), np.asarray(f, np.int64)


def test_round_trip_keeps_the_surface_and_its_topology(torus):
    v, f = torus
    v2, f2 = decode_glb(encode_glb(v, f))
    assert len(f2) == len(f) and len(v2) == len(v)
    assert surface_distance(v2, v, f, n_threads=0).max() <= BOUND
    assert surface_distance(v, v2, f2, n_threads=0).max() <= BOUND
    a, b = mesh_stats(v, f), mesh_stats(v2, f2)
    assert b["is_watertight"] and b["is_manifold"] and b["is_winding_consistent"]
    assert b["n_vertices"] - b["n_faces"] // 2 == a["n_vertices"] - a["n_faces"] // 2
    assert b["volume"] == pytest.approx(a["volume"], rel=1e-5)


def test_the_loader_reads_the_stored_mesh(torus, tmp_path):
    from curation.io.load import LoadConfig, load_mesh

    v, f = torus
    p = tmp_path / "torus.glb"
    p.write_bytes(encode_glb(v, f))
    asset, _ = load_mesh(str(p), LoadConfig())
    assert asset.info["draco"] and asset.info["format"] == "glb"
    assert len(asset.faces) == len(f)
    assert surface_distance(np.asarray(asset.vertices, np.float64), v, f, n_threads=0).max() <= BOUND


def test_smaller_than_binary_ply(torus):
    v, f = torus
    assert len(encode_glb(v, f)) * 4 < len(ply_bytes(v, f))


def test_a_mesh_past_the_normalized_frame_keeps_the_bound_relative_to_its_size(torus):
    v, f = torus
    big = v * 1.7 + 0.4                                 # side 2.89: past [-1, 1]
    side = float((big.max(0) - big.min(0)).max())
    v2, f2 = decode_glb(encode_glb(big, f))
    assert surface_distance(v2, big, f, n_threads=0).max() <= BOUND * side / 2.0 + 1e-7
    with pytest.raises(ValueError):
        encode_glb(np.where(np.arange(len(v))[:, None] == 0, np.nan, v), f)
