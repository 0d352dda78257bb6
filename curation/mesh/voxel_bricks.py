"""Sparse brick storage for a narrow band of a fine voxel lattice, and its operations.

The lattice has ``n`` nodes per side, cut into bricks of ``B`` nodes per side. Only
"band" bricks (near the surface) hold per-node data, as packed arrays of shape
(nb, B, B, B); every other brick is uniform and is described by one value in a
dense coarse grid of shape (G, G, G), G = n / B. Memory therefore grows with the
surface area, not with n^3. Operations: halo extension from neighbour bricks,
separable box dilation, and the exterior flood fill (one compiled depth-first walk over
band nodes and coarse empty bricks).
"""

import dataclasses

import numba
import numpy as np
from scipy import ndimage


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
    if full:
        bc = nodes // size
        occ[bc[:, 0], bc[:, 1], bc[:, 2]] = True
        occ = ndimage.binary_dilation(occ, structure=np.ones((3, 3, 3), bool))
    else:
        _mark_reach(np.ascontiguousarray(nodes, np.int64), size, reach, occ)
    coords = np.argwhere(occ).astype(np.int64)
    index = np.full(occ.shape, -1, np.int32)
    index[coords[:, 0], coords[:, 1], coords[:, 2]] = np.arange(len(coords), dtype=np.int32)
    return Bricks(size, coords, index)


@numba.njit(cache=True, nogil=True)
def _mark_reach(nodes, size, reach, occ):
    """Mark each node's brick, and the neighbours (faces, edges, corners) it is within ``reach`` of."""
    side = np.empty(3, np.int64)
    for r in range(nodes.shape[0]):
        for a in range(3):
            loc = nodes[r, a] % size
            side[a] = -1 if loc < reach else (1 if loc >= size - reach else 0)
        bx, by, bz = nodes[r, 0] // size, nodes[r, 1] // size, nodes[r, 2] // size
        for o in range(8):                                   # the brick, and each touched neighbour
            ox, oy, oz = o >> 2 & 1, o >> 1 & 1, o & 1
            if (ox and side[0] == 0) or (oy and side[1] == 0) or (oz and side[2] == 0):
                continue
            occ[bx + ox * side[0], by + oy * side[1], bz + oz * side[2]] = True


def locate(bricks: Bricks, nodes: np.ndarray) -> np.ndarray:
    """Flat indices into a packed (nb, B, B, B) array of lattice ``nodes`` (k, 3) int64 (all in the band)."""
    out = _locate(np.ascontiguousarray(nodes, np.int64), bricks.index, bricks.size)
    if len(out) and out.min() < 0:
        raise AssertionError("node outside the band bricks")
    return out


@numba.njit(cache=True, nogil=True)
def _locate(nodes, index, s):
    out = np.empty(nodes.shape[0], np.int64)
    for r in range(nodes.shape[0]):
        x, y, z = nodes[r, 0], nodes[r, 1], nodes[r, 2]
        slot = index[x // s, y // s, z // s]
        out[r] = -1 if slot < 0 else ((slot * s + x % s) * s + y % s) * s + z % s
    return out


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
    empty = bricks.index < 0
    if not empty[0, 0, 0]:
        raise AssertionError("grid corner brick is in the band: padding too small")
    ext, coarse_ext = _flood(np.ascontiguousarray(open_mask, np.bool_).reshape(-1),
                             np.ascontiguousarray(bricks.index, np.int32), bricks.size)
    return ext.reshape(open_mask.shape), coarse_ext


@numba.njit(cache=True, nogil=True)
def _flood(open_flat, index, s):
    """Depth-first 6-connected flood from the grid corner brick over band nodes and non-band bricks.

    open_flat: (nb * s^3,) bool; index: (G, G, G) int32 slots. A non-band brick is one graph node,
    joined to its non-band face neighbours and to the open nodes on the facing side of band
    neighbours. Returns (exterior (nb * s^3,) bool, coarse exterior (G, G, G) bool).
    """
    g0, g1, g2 = index.shape
    s3 = s * s * s
    ext = np.zeros(open_flat.shape[0], np.bool_)
    cext = np.zeros((g0, g1, g2), np.bool_)
    slot_coords = np.empty((open_flat.shape[0] // s3, 3), np.int64)
    for x in range(g0):
        for y in range(g1):
            for z in range(g2):
                if index[x, y, z] >= 0:
                    slot_coords[index[x, y, z], 0], slot_coords[index[x, y, z], 1] = x, y
                    slot_coords[index[x, y, z], 2] = z
    stack = np.empty(1 << 20, np.int64)
    stack[0] = -1                                            # coarse brick (0, 0, 0) is -1 - 0
    cext[0, 0, 0] = True
    top = 1
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    while top > 0:
        top -= 1
        x = stack[top]
        if top + 6 * s * s + 8 > stack.shape[0]:
            grown = np.empty(2 * stack.shape[0], np.int64)
            grown[:top] = stack[:top]
            stack = grown
        if x >= 0:
            slot, loc = x // s3, x % s3
            li, lj, lk = loc // (s * s), loc // s % s, loc % s
            for d in range(6):
                ni, nj, nk = li + dirs[d, 0], lj + dirs[d, 1], lk + dirs[d, 2]
                if 0 <= ni < s and 0 <= nj < s and 0 <= nk < s:
                    nslot = slot
                else:
                    bx = slot_coords[slot, 0] + dirs[d, 0]
                    by = slot_coords[slot, 1] + dirs[d, 1]
                    bz = slot_coords[slot, 2] + dirs[d, 2]
                    if not (0 <= bx < g0 and 0 <= by < g1 and 0 <= bz < g2):
                        continue
                    nslot = index[bx, by, bz]
                    ni, nj, nk = ni % s, nj % s, nk % s
                    if nslot < 0:
                        if not cext[bx, by, bz]:
                            cext[bx, by, bz] = True
                            stack[top] = -1 - ((bx * g1 + by) * g2 + bz)
                            top += 1
                        continue
                y = nslot * s3 + (ni * s + nj) * s + nk
                if open_flat[y] and not ext[y]:
                    ext[y] = True
                    stack[top] = y
                    top += 1
        else:
            c = -1 - x
            cx, cy, cz = c // (g1 * g2), c // g2 % g1, c % g2
            for d in range(6):
                bx, by, bz = cx + dirs[d, 0], cy + dirs[d, 1], cz + dirs[d, 2]
                if not (0 <= bx < g0 and 0 <= by < g1 and 0 <= bz < g2):
                    continue
                nslot = index[bx, by, bz]
                if nslot < 0:
                    if not cext[bx, by, bz]:
                        cext[bx, by, bz] = True
                        stack[top] = -1 - ((bx * g1 + by) * g2 + bz)
                        top += 1
                    continue
                a = 0 if dirs[d, 0] != 0 else (1 if dirs[d, 1] != 0 else 2)
                layer = 0 if dirs[d, a] > 0 else s - 1       # the band brick's side facing this brick
                for u in range(s):
                    for v in range(s):
                        if a == 0:
                            loc = (layer * s + u) * s + v
                        elif a == 1:
                            loc = (u * s + layer) * s + v
                        else:
                            loc = (u * s + v) * s + layer
                        y = nslot * s3 + loc
                        if open_flat[y] and not ext[y]:
                            ext[y] = True
                            if top >= stack.shape[0]:
                                grown = np.empty(2 * stack.shape[0], np.int64)
                                grown[:top] = stack[:top]
                                stack = grown
                            stack[top] = y
                            top += 1
    return ext, cext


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
