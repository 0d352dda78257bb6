"""Sparse brick storage for a narrow band of a fine voxel lattice, and its operations.

The lattice has ``n`` nodes per side, cut into bricks of ``B`` nodes per side. Only
"band" bricks (near the surface) hold per-node data, as packed arrays of shape
(nb, B, B, B); every other brick is uniform and is described by one value in a
dense coarse grid of shape (G, G, G), G = n / B. Memory therefore grows with the
surface area, not with n^3. Operations: halo extension from neighbour bricks,
separable box dilation, and the exterior flood fill (bit-parallel inside bricks, a
work list of bricks and coarse empty bricks between them).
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
    z shifts are bit shifts, x and y are ORs of neighbouring columns; each pass is one compiled loop
    over the bricks. fill: scalar or (G, G, G) bool, the value of non-band bricks.
    """
    if bricks.size != 8:
        raise ValueError("bit-packed dilation needs 8-node bricks")
    bits = np.ascontiguousarray(np.packbits(mask, axis=3)[..., 0])   # (nb, 8, 8); z = 0 is the high bit
    fill8 = np.uint8(255 if fill else 0) if np.isscalar(fill) else np.where(fill, 255, 0).astype(np.uint8)
    for axis in range(3):
        sides = []
        for step in (-1, 1):
            slot, nc = _neighbor(bricks, axis, step)
            val = (np.full(len(slot), fill8, np.uint8) if np.ndim(fill8) == 0
                   else fill8[nc[:, 0], nc[:, 1], nc[:, 2]].astype(np.uint8))
            sides += [np.ascontiguousarray(slot, np.int64), val]
        bits = _dilate_pass(bits, *sides, axis, radius)
    return np.unpackbits(bits[..., None], axis=3).view(bool)


@numba.njit(cache=True, nogil=True)
def _dilate_pass(bits, lo, flo, hi, fhi, axis, r):
    """One separable pass along axis 0 or 1 (columns) or 2 (bits), neighbours' values or their fill."""
    nb = bits.shape[0]
    out = np.empty_like(bits)
    for b in range(nb):
        for i in range(8):
            for j in range(8):
                if axis == 2:
                    w = bits[b, i, j]
                    acc = w
                    below = bits[lo[b], i, j] if lo[b] >= 0 else flo[b]
                    above = bits[hi[b], i, j] if hi[b] >= 0 else fhi[b]
                    for k in range(1, r + 1):
                        acc |= np.uint8((w >> k) | ((w << k) & 0xFF))
                        acc |= np.uint8(((below << (8 - k)) & 0xFF) | (above >> (8 - k)))
                    out[b, i, j] = acc
                    continue
                acc = np.uint8(0)
                for k in range(-r, r + 1):
                    t = i + k
                    if 0 <= t < 8:
                        v = bits[b, t, j] if axis == 0 else bits[b, j, t]
                    elif t < 0:
                        if lo[b] >= 0:
                            v = bits[lo[b], t + 8, j] if axis == 0 else bits[lo[b], j, t + 8]
                        else:
                            v = flo[b]
                    else:
                        if hi[b] >= 0:
                            v = bits[hi[b], t - 8, j] if axis == 0 else bits[hi[b], j, t - 8]
                        else:
                            v = fhi[b]
                    acc |= v
                if axis == 0:
                    out[b, i, j] = acc
                else:
                    out[b, j, i] = acc
    return out


def flood_exterior(open_mask: np.ndarray, bricks: Bricks) -> tuple[np.ndarray, np.ndarray]:
    """6-connected exterior of the open nodes, seeded at the grid border.

    open_mask: (nb, B, B, B) bool, band nodes the flood may enter (non-band bricks are all open).
    Returns (exterior (nb, B, B, B) bool, coarse_exterior (G, G, G) bool for non-band bricks).
    """
    empty = bricks.index < 0
    if not empty[0, 0, 0]:
        raise AssertionError("grid corner brick is in the band: padding too small")
    if bricks.size != 8:
        raise ValueError("the bit-parallel flood needs 8-node bricks")
    nb = len(open_mask)
    open_w = np.packbits(np.ascontiguousarray(open_mask).reshape(nb, 8, 64), axis=2, bitorder="little")
    open_w = np.ascontiguousarray(open_w).view(np.uint64).reshape(nb, 8)
    ext_w, coarse_ext = _flood_bits(open_w, np.ascontiguousarray(bricks.index, np.int32),
                                    np.ascontiguousarray(bricks.coords, np.int64))
    ext = np.unpackbits(ext_w.view(np.uint8).reshape(nb, 8, 8), axis=2, bitorder="little")
    return ext.reshape(open_mask.shape).view(bool), coarse_ext


_Z0 = np.uint64(0x0101010101010101)                          # bits with z = 0 in a (y, z) word (bit 8 y + z)
_Z7 = np.uint64(0x8080808080808080)
_Y0 = np.uint64(0xFF)
_FULL = np.uint64(0xFFFFFFFFFFFFFFFF)


@numba.njit(cache=True, nogil=True)
def _seed(ext_w, open_w, slot, face, in_q, stack, top):
    """OR face bits (placed on the brick's side they enter through) into a band brick; queue it if it grew."""
    changed = False
    for x in range(8):
        f = face[x] & open_w[slot, x]
        if f & ~ext_w[slot, x]:
            ext_w[slot, x] |= f
            changed = True
    if changed and not in_q[slot]:
        in_q[slot] = True
        stack[top] = slot
        top += 1
    return top


@numba.njit(cache=True, nogil=True)
def _flood_bits(open_w, index, coords):
    """Bit-parallel 6-connected flood from the grid corner brick: each band brick is 8 words of 64 (y, z)
    bits, grown inside the brick to a fixed point and passed on through its faces; non-band bricks are
    single graph nodes joined to their non-band face neighbours and to the facing open nodes of band ones.
    Returns (exterior words (nb, 8) uint64, coarse exterior (G, G, G) bool)."""
    nb = open_w.shape[0]
    g0, g1, g2 = index.shape
    ext_w = np.zeros((nb, 8), np.uint64)
    cext = np.zeros((g0, g1, g2), np.bool_)
    in_q = np.zeros(nb, np.bool_)
    stack = np.empty(nb + 1, np.int64)
    cstack = np.empty(g0 * g1 * g2 + 1, np.int64)
    top, ctop = 0, 1
    cstack[0] = 0
    cext[0, 0, 0] = True
    face = np.empty(8, np.uint64)
    zero = np.uint64(0)
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    while top > 0 or ctop > 0:
        if ctop > 0:
            ctop -= 1
            c = cstack[ctop]
            cx, cy, cz = c // (g1 * g2), c // g2 % g1, c % g2
            for d in range(6):
                bx, by, bz = cx + dirs[d, 0], cy + dirs[d, 1], cz + dirs[d, 2]
                if not (0 <= bx < g0 and 0 <= by < g1 and 0 <= bz < g2):
                    continue
                slot = index[bx, by, bz]
                if slot < 0:
                    if not cext[bx, by, bz]:
                        cext[bx, by, bz] = True
                        cstack[ctop] = (bx * g1 + by) * g2 + bz
                        ctop += 1
                    continue
                for x in range(8):                           # the band brick's side facing this brick
                    if d == 0:
                        face[x] = _FULL if x == 0 else zero
                    elif d == 1:
                        face[x] = _FULL if x == 7 else zero
                    elif d == 2:
                        face[x] = _Y0
                    elif d == 3:
                        face[x] = _Y0 << np.uint64(56)
                    elif d == 4:
                        face[x] = _Z0
                    else:
                        face[x] = _Z7
                top = _seed(ext_w, open_w, slot, face, in_q, stack, top)
            continue
        top -= 1
        b = stack[top]
        in_q[b] = False
        changed = True
        while changed:                                       # grow inside the brick to a fixed point
            changed = False
            for x in range(8):
                w = ext_w[b, x]
                g = (w | ((w << np.uint64(1)) & ~_Z0) | ((w >> np.uint64(1)) & ~_Z7)
                     | (w << np.uint64(8)) | (w >> np.uint64(8)))
                if x > 0:
                    g |= ext_w[b, x - 1]
                if x < 7:
                    g |= ext_w[b, x + 1]
                g &= open_w[b, x]
                if g != w:
                    ext_w[b, x] = g
                    changed = True
        for d in range(6):                                   # pass the faces on
            any_bit = zero
            for x in range(8):
                w = ext_w[b, x]
                if d == 0:
                    f = ext_w[b, 7] if x == 0 else zero
                elif d == 1:
                    f = ext_w[b, 0] if x == 7 else zero
                elif d == 2:
                    f = w >> np.uint64(56)
                elif d == 3:
                    f = (w & _Y0) << np.uint64(56)
                elif d == 4:
                    f = (w & _Z7) >> np.uint64(7)
                else:
                    f = (w & _Z0) << np.uint64(7)
                face[x] = f
                any_bit |= f
            if any_bit == zero:
                continue
            bx, by, bz = coords[b, 0] + dirs[d, 0], coords[b, 1] + dirs[d, 1], coords[b, 2] + dirs[d, 2]
            if not (0 <= bx < g0 and 0 <= by < g1 and 0 <= bz < g2):
                continue
            slot = index[bx, by, bz]
            if slot < 0:
                if not cext[bx, by, bz]:
                    cext[bx, by, bz] = True
                    cstack[ctop] = (bx * g1 + by) * g2 + bz
                    ctop += 1
                continue
            top = _seed(ext_w, open_w, slot, face, in_q, stack, top)
    return ext_w, cext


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
