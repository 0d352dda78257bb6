"""The sparse bit-parallel brick flood agrees with dense scipy.ndimage labelling on a small lattice."""

import numpy as np
import pytest
from scipy import ndimage

from curation.repair.bricks import Bricks, dilate, flood_exterior


def _band(g: int, rng) -> Bricks:
    """Random band bricks inside a g^3 grid (outer layer never in the band)."""
    occ = np.zeros((g,) * 3, bool)
    occ[1:-1, 1:-1, 1:-1] = rng.random((g - 2,) * 3) < 0.7
    coords = np.argwhere(occ).astype(np.int64)
    index = np.full((g,) * 3, -1, np.int32)
    index[tuple(coords.T)] = np.arange(len(coords), dtype=np.int32)
    return Bricks(8, coords, index)


def _dense(packed: np.ndarray, bricks: Bricks, outside) -> np.ndarray:
    g = bricks.index.shape[0]
    out = np.broadcast_to(np.asarray(outside, bool).repeat(8, 0).repeat(8, 1).repeat(8, 2)
                          if np.ndim(outside) else np.full((g * 8,) * 3, bool(outside)), (g * 8,) * 3).copy()
    for slot, (x, y, z) in enumerate(bricks.coords):
        out[x * 8:(x + 1) * 8, y * 8:(y + 1) * 8, z * 8:(z + 1) * 8] = packed[slot]
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_flood_matches_dense_labelling(seed):
    rng = np.random.default_rng(seed)
    bricks = _band(5, rng)
    open_mask = rng.random((bricks.n, 8, 8, 8)) < 0.62           # near the percolation threshold: long paths
    ext, coarse = flood_exterior(open_mask, bricks)
    lab, _ = ndimage.label(_dense(open_mask, bricks, True))      # 6-connected; non-band bricks are open
    want = lab == lab[0, 0, 0]
    assert np.array_equal(_dense(ext, bricks, coarse), want)


@pytest.mark.parametrize("radius", [1, 3])
def test_dilation_matches_dense_box(radius):
    rng = np.random.default_rng(radius)
    g = 6
    coords = np.argwhere(np.ones((g - 2,) * 3, bool)).astype(np.int64) + 1
    index = np.full((g,) * 3, -1, np.int32)
    index[tuple(coords.T)] = np.arange(len(coords), dtype=np.int32)
    bricks = Bricks(8, coords, index)
    inner = np.all((coords >= 2) & (coords <= g - 3), axis=1)    # seeds away from the band's outer border
    mask = (rng.random((bricks.n, 8, 8, 8)) < 0.003) & inner[:, None, None, None]
    got = _dense(dilate(mask, bricks, radius, 0), bricks, False)
    want = ndimage.binary_dilation(_dense(mask, bricks, False), np.ones((2 * radius + 1,) * 3, bool))
    assert np.array_equal(got, want)
    full = _dense(dilate(mask, bricks, radius, 1), bricks, False)  # fill 1: non-band neighbours spill in
    assert full[8:16, 8:16, 8:16].any() and np.all(full[8:8 + radius, 8:40, 8:40])
