"""Tests of the table-free marching cubes (curation.repair.surface) and the fast topology check.

Random sign fields are the worst case for marching cubes (most cube faces ambiguous, loops of
up to 12 crossings): the output must still be closed, 2-manifold and consistently wound, and a
single-brick ball must come out as one outward sphere.
"""

import numpy as np
import pytest

from curation.geometry.metrics import mesh_stats
from curation.repair.bricks import Bricks
from curation.repair.check import check_topology, drop_cavities
from curation.repair.surface import extract_surface


def _bricks(g: int) -> Bricks:
    """All bricks of a g^3 grid except the outer layer are band bricks."""
    coords = np.argwhere(np.ones((g - 2,) * 3, bool)).astype(np.int64) + 1
    index = np.full((g,) * 3, -1, np.int32)
    index[tuple(coords.T)] = np.arange(len(coords), dtype=np.int32)
    return Bricks(8, coords, index)


def _field(bricks: Bricks, fn) -> np.ndarray:
    """fn(x, y, z) on every band node (lattice coordinates), float32 (nb, 8, 8, 8)."""
    loc = np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1)
    nodes = bricks.coords[:, None, None, None, :] * 8 + loc[None]
    return fn(nodes[..., 0], nodes[..., 1], nodes[..., 2]).astype(np.float32)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_signs_give_a_closed_manifold(seed):
    rng = np.random.default_rng(seed)
    g = 4
    bricks = _bricks(g)
    noise = rng.uniform(0.05, 1.0, (bricks.n, 8, 8, 8)) * rng.choice([-1.0, 1.0], (bricks.n, 8, 8, 8))
    inner = _field(bricks, lambda x, y, z: (np.minimum.reduce([x, y, z]) > 9) & (np.maximum.reduce([x, y, z]) < 22))
    field = np.where(inner, noise, 1.0).astype(np.float32)   # exterior (+1) around the random core
    v, f = extract_surface(field, bricks, np.ones((g,) * 3, bool), g * 8)
    top, ref = check_topology(v, f), mesh_stats(v, f)
    assert top["is_watertight"] and top["is_manifold"] and top["is_winding_consistent"]
    assert ref["is_watertight"] and ref["is_manifold"] and ref["is_winding_consistent"]
    assert top["n_components"] == ref["n_components"] > 1
    assert len(np.unique(f)) == len(v)                         # every vertex used


def test_ball_is_one_outward_sphere():
    g = 5
    bricks = _bricks(g)
    r = 9.3
    field = _field(bricks, lambda x, y, z: np.sqrt((x - 20.1) ** 2 + (y - 19.7) ** 2 + (z - 20.3) ** 2) - r)
    v, f = extract_surface(field, bricks, np.ones((g,) * 3, bool), g * 8)
    top = check_topology(v, f)
    assert top["is_watertight"] and top["is_manifold"] and top["n_components"] == 1
    assert top["volume"] == pytest.approx(4 / 3 * np.pi * r ** 3, rel=0.02)   # > 0: normals point outward
    d = np.linalg.norm(v - [20.1, 19.7, 20.3], axis=1)
    assert np.abs(d - r).max() < 0.1


def test_check_flags_flips_and_pinched_vertices():
    field_bricks = _bricks(5)
    field = _field(field_bricks, lambda x, y, z: np.sqrt((x - 20) ** 2 + (y - 20) ** 2 + (z - 20) ** 2) - 8.5)
    v, f = extract_surface(field, field_bricks, np.ones((5,) * 3, bool), 40)
    bad = f.copy()
    bad[0] = bad[0, ::-1]
    top = check_topology(v, bad)
    assert top["is_watertight"] and not top["is_winding_consistent"] and not top["is_manifold"]
    assert not check_topology(v, f[1:])["is_watertight"]
    # two tetrahedra sharing one vertex: closed and consistently wound, but not vertex-manifold
    tv = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    tf = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    v2 = np.concatenate([tv, -tv[1:]])
    f2 = np.concatenate([tf, np.where(tf == 0, 0, tf + 3)[:, ::-1]])
    ref = mesh_stats(v2, f2)
    top = check_topology(v2, f2)
    assert top["is_watertight"] and top["is_winding_consistent"] == ref["is_winding_consistent"]
    assert top["is_manifold"] == (ref["is_manifold"] and ref["is_winding_consistent"]) is False
    # an inward copy inside the sphere is a cavity: dropped, the outer sphere kept
    inner = np.concatenate([f, f[:, ::-1] + len(v)])
    kept, n_removed, st = drop_cavities(np.concatenate([v, (v - 20) * 0.5 + 20]), inner)
    assert n_removed == 1 and np.array_equal(kept, f) and st["n_components"] == 1 and st["is_manifold"]


def test_drop_cavities_orients_an_inward_mesh():
    bricks = _bricks(5)
    field = _field(bricks, lambda x, y, z: np.sqrt((x - 20) ** 2 + (y - 20) ** 2 + (z - 20) ** 2) - 8.5)
    v, f = extract_surface(field, bricks, np.ones((5,) * 3, bool), 40)
    out, n_removed, st = drop_cavities(v, f[:, ::-1], orient=True)
    assert n_removed == 0 and np.array_equal(out, f) and st["volume"] > 0
    assert st["volume"] == pytest.approx(check_topology(v, f)["volume"])
