"""Sparse brick storage for a narrow band of a fine voxel lattice, and its operations.

The lattice has ``n`` nodes per side, cut into bricks of ``B`` nodes per side. Only
"band" bricks (near the surface) hold per-node data, as packed arrays of shape
(nb, B, B, B); every other brick is uniform and is described by one value in a
dense coarse grid of shape (G, G, G), G = n / B. Memory therefore grows with the
surface area, not with n^3. Operations: halo extension from neighbour bricks,
separable box dilation, and the exterior flood fill (per-brick labelling joined by
a graph over brick faces and coarse empty space).
"""

import dataclasses

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


@dataclasses.dataclass(frozen=True)
class Bricks:
    """Band bricks: coords (nb, 3) int64 brick indices; index (G, G, G) int32, -1 outside the band."""

    size: int
    coords: np.ndarray
    index: np.ndarray

    @property
    def n(self) -> int:
        return len(self.coords)


def make_bricks(nodes: np.ndarray, size: int, grid: int, reach: int, full: bool = False) -> Bricks:
    """Band bricks: every brick holding a node within L-infinity distance ``reach`` of ``nodes``.

    nodes: (k, 3) int64 lattice nodes (the shell); reach < size. With ``full`` the band is the
    shell's bricks plus all 26 neighbours (larger, used as the safe fallback).
    """
    occ = np.zeros((grid,) * 3, bool)
    bc, loc = nodes // size, nodes % size
    if full:
        occ[bc[:, 0], bc[:, 1], bc[:, 2]] = True
        occ = ndimage.binary_dilation(occ, structure=np.ones((3, 3, 3), bool))
    else:
        side = np.where(loc < reach, 0, np.where(loc >= size - reach, 2, 1))   # per axis: -1 / none / +1
        code = np.unique(((bc[:, 0] * grid + bc[:, 1]) * grid + bc[:, 2]) * 27
                         + side[:, 0] * 9 + side[:, 1] * 3 + side[:, 2])
        key, side = code // 27, np.stack([code % 27 // 9, code % 9 // 3, code % 3], axis=1) - 1
        bc = np.stack([key // (grid * grid), key // grid % grid, key % grid], axis=1)
        for o in np.ndindex(2, 2, 2):                        # the brick, and each touched neighbour
            sel = np.all((np.array(o) == 0) | (side != 0), axis=1)
            t = bc[sel] + side[sel] * np.array(o)
            occ[t[:, 0], t[:, 1], t[:, 2]] = True
    coords = np.argwhere(occ).astype(np.int64)
    index = np.full(occ.shape, -1, np.int32)
    index[coords[:, 0], coords[:, 1], coords[:, 2]] = np.arange(len(coords), dtype=np.int32)
    return Bricks(size, coords, index)


def locate(bricks: Bricks, nodes: np.ndarray) -> np.ndarray:
    """Flat indices into a packed (nb, B, B, B) array of lattice ``nodes`` (k, 3) int64 (all in the band)."""
    s = bricks.size
    bc, loc = nodes // s, nodes % s
    slot = bricks.index[bc[:, 0], bc[:, 1], bc[:, 2]].astype(np.int64)
    if np.any(slot < 0):
        raise AssertionError("node outside the band bricks")
    return ((slot * s + loc[:, 0]) * s + loc[:, 1]) * s + loc[:, 2]


def _neighbor(bricks: Bricks, axis: int, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Slot of each band brick's neighbour along axis (-1 if not in the band) and the neighbour's coords."""
    nc = bricks.coords.copy()
    nc[:, axis] += step
    return bricks.index[nc[:, 0], nc[:, 1], nc[:, 2]], nc


def extend(arr: np.ndarray, bricks: Bricks, axis: int, lo: int, hi: int, fill) -> np.ndarray:
    """Add ``lo`` layers before and ``hi`` after each brick along ``axis`` (0-2), taken from neighbours.

    arr: (nb, d0, d1, d2) packed data whose extent along ``axis`` is B (other axes may already be
    extended). fill: scalar, or (G, G, G) array giving the uniform value of a non-band neighbour.
    Returns (nb, ...) with lo + B + hi along ``axis``.
    """
    s = bricks.size
    ax = axis + 1
    pieces = []
    for step, width in ((-1, lo), (1, hi)):
        if width == 0:
            pieces.append(None)
            continue
        slot, nc = _neighbor(bricks, axis, step)
        sl = [slice(None)] * arr.ndim
        sl[ax] = slice(s - width, s) if step < 0 else slice(0, width)
        src = arr[tuple(sl)][np.maximum(slot, 0)]
        missing = slot < 0
        if missing.any():
            val = fill if np.isscalar(fill) else fill[nc[missing, 0], nc[missing, 1], nc[missing, 2]]
            src[missing] = np.reshape(val, (-1,) + (1,) * (arr.ndim - 1)) if not np.isscalar(val) else val
        pieces.append(src)
    parts = [p for p in (pieces[0], arr, pieces[1]) if p is not None]
    return np.concatenate(parts, axis=ax)


def dilate(mask: np.ndarray, bricks: Bricks, radius: int, fill) -> np.ndarray:
    """Box (L-infinity) dilation of a packed bool mask by ``radius`` nodes (radius < B = 8), separable.

    The z axis is bit-packed (one uint8 per (x, y) column of a brick), so the work is 8x smaller:
    z shifts are bit shifts, x and y are ORs of shifted slices. fill: scalar or (G, G, G) bool.
    """
    if bricks.size != 8:
        raise ValueError("bit-packed dilation needs 8-node bricks")
    bits = np.packbits(mask, axis=3)                         # (nb, 8, 8, 1); z = 0 is the high bit
    fill8 = np.uint8(255 if fill else 0) if np.isscalar(fill) else np.where(fill, 255, 0).astype(np.uint8)
    for axis in (0, 1):
        ext = extend(bits, bricks, axis, radius, radius, fill8)
        out = np.zeros_like(bits)
        for k in range(2 * radius + 1):
            sl = [slice(None)] * 4
            sl[axis + 1] = slice(k, k + bricks.size)
            out |= ext[tuple(sl)]
        bits = out
    bits = _dilate_bits_z(bits, bricks, radius, fill8)
    return np.unpackbits(bits, axis=3).astype(bool)


def _dilate_bits_z(bits: np.ndarray, bricks: Bricks, radius: int, fill8) -> np.ndarray:
    """Dilate along the bit-packed z axis, with the spill from the z-1 / z+1 neighbour bricks."""
    lo, _ = _neighbor(bricks, 2, -1)
    hi, _ = _neighbor(bricks, 2, 1)
    nbr = []
    for slot, step in ((lo, -1), (hi, 1)):
        v = bits[np.maximum(slot, 0)].copy()
        miss = slot < 0
        if miss.any():
            if np.isscalar(fill8) or np.ndim(fill8) == 0:
                v[miss] = fill8
            else:
                nc = bricks.coords[miss] + np.array([0, 0, step])
                v[miss] = fill8[nc[:, 0], nc[:, 1], nc[:, 2]].reshape(-1, 1, 1, 1)
        nbr.append(v)
    out = bits.copy()
    for k in range(1, radius + 1):
        out |= (bits >> k) | (bits << k)                    # uint8 shifts drop the bits that leave the brick
        out |= (nbr[0] << (8 - k)) | (nbr[1] >> (8 - k))
    return out


def flood_exterior(open_mask: np.ndarray, bricks: Bricks) -> tuple[np.ndarray, np.ndarray]:
    """6-connected exterior of the open nodes, seeded at the grid border.

    open_mask: (nb, B, B, B) bool, band nodes the flood may enter (non-band bricks are all open).
    Returns (exterior (nb, B, B, B) bool, coarse_exterior (G, G, G) bool for non-band bricks).
    """
    s4 = np.zeros((3, 3, 3, 3), bool)
    s4[1] = ndimage.generate_binary_structure(3, 1)
    lab, n_fine = ndimage.label(open_mask, structure=s4)
    empty = bricks.index < 0
    coarse, n_coarse = ndimage.label(empty)
    coarse_id = np.where(empty, coarse + n_fine, 0)
    edges = [_face_edges(lab, bricks, coarse_id, axis) for axis in range(3)]
    edges = np.concatenate([e for pair in edges for e in pair], axis=0) if edges else np.zeros((0, 2), np.int64)
    n = n_fine + n_coarse + 1
    graph = coo_matrix((np.ones(len(edges), np.int8), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    seed = coarse_id[0, 0, 0]
    if seed == 0:
        raise AssertionError("grid corner brick is in the band: padding too small")
    ext_comp = comp[seed]
    exterior = (comp[lab] == ext_comp) & (lab > 0)
    coarse_ext = empty & (comp[coarse_id] == ext_comp)
    return exterior, coarse_ext


def _face_edges(lab: np.ndarray, bricks: Bricks, coarse_id: np.ndarray, axis: int) -> list[np.ndarray]:
    """Graph edges across the faces of band bricks along ``axis``: band-band (+ side) and band-coarse (both)."""
    s, ax = bricks.size, axis + 1
    out = []
    for step in (1, -1):
        slot, nc = _neighbor(bricks, axis, step)
        own = np.take(lab, s - 1 if step > 0 else 0, axis=ax).reshape(len(slot), -1)
        band = slot >= 0
        if step > 0 and band.any():
            other = np.take(lab[slot[band]], 0, axis=ax).reshape(int(band.sum()), -1)
            out.append(_face_pairs(own[band], other))
        if (~band).any():
            cid = coarse_id[nc[~band, 0], nc[~band, 1], nc[~band, 2]]
            mine = own[~band]
            out.append(_face_pairs(mine, np.broadcast_to(cid[:, None], mine.shape)))
    return out


def _face_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distinct (a, b) label pairs with both labels > 0, from (faces, nodes) arrays: sorted per face first."""
    key = np.where((a > 0) & (b > 0), (a.astype(np.int64) << 32) | b.astype(np.int64), -1)
    key = np.sort(key, axis=1)
    first = np.ones(key.shape, bool)
    first[:, 1:] = key[:, 1:] != key[:, :-1]
    key = np.unique(key[first & (key >= 0)])
    return np.stack([key >> 32, key & 0xFFFFFFFF], axis=1)


def border_mismatches(values: np.ndarray, bricks: Bricks, coarse: np.ndarray) -> int:
    """Band nodes touching a non-band brick whose bool value differs from that brick's coarse value.

    values: (nb, B, B, B) bool; coarse: (G, G, G) bool. Zero means the band/empty-space border
    is consistent (no sign change can hide in a cell that the band does not cover).
    """
    s, bad = bricks.size, 0
    for o in np.ndindex(3, 3, 3):
        off = np.array(o) - 1
        if not off.any():
            continue
        slot, nc = bricks.index[tuple((bricks.coords + off).T)], bricks.coords + off
        miss = np.flatnonzero(slot < 0)
        if len(miss) == 0:
            continue
        sl = tuple([miss] + [slice(0, 1) if x < 0 else slice(s - 1, s) if x > 0 else slice(None) for x in off])
        want = coarse[nc[miss, 0], nc[miss, 1], nc[miss, 2]].reshape(-1, 1, 1, 1)
        bad += int((values[sl] != want).sum())
    return bad
