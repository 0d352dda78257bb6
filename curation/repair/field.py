"""The sparse signed field of the watertight repair, built from lattice-edge crossings.

Steps (all on band bricks, see ``bricks``):
1. shell S: both end nodes of every crossed lattice edge (6-tight: no 6-path crosses the
   surface without passing through S);
2. wall W = S dilated by r (box); the exterior E_k is the 6-connected flood from the grid
   border through nodes outside W (gaps narrower than about 2r + 1 voxels are sealed);
3. the wall is eroded back: E = (E_k dilated by r) minus S, which cannot cross S, so closed
   walls are not offset; D = the rest of the non-shell nodes (interior, sealed plugs);
4. each shell node is given its side from uncrossed edges to E (outer) or D (inner), spread a
   few steps through the shell (a node reached from both sides is inner and passes nothing on); an outer node joined by a crossed edge to another outer node
   lies on a sheet (exterior on both sides) and becomes a thin solid;
5. field (voxels): +1 on E, -1 on D, -d inner, +d outer, d - t on sheets (t = half thickness), where d
   is the distance to the crossing triangle's plane. Inner shells, having interior on both
   sides, get no sign change and vanish.
Winding and normals are never used.
"""

import dataclasses

import numba
import numpy as np

from curation.constants import REPAIR_FIELD_EPS, REPAIR_PROPAGATE_STEPS
from curation.repair.bricks import Bricks, border_mismatches, dilate, flood_exterior, locate, make_bricks
from curation.repair.crossings import Crossings


@dataclasses.dataclass
class Shell:
    """Shell nodes as a sorted list: keys (ns,) int64 global node keys, coords (ns, 3) int64,
    dist (ns,) float32 voxels to the nearest crossing triangle's plane, crossed (3, ns) bool: the
    edge from the node to its +axis neighbour is crossed. n = nodes per lattice side."""

    keys: np.ndarray
    coords: np.ndarray
    dist: np.ndarray
    crossed: np.ndarray
    n: int


def build_shell(crossings: list[Crossings], n: int) -> Shell | None:
    """Both end nodes of every crossed edge, with distances and crossing flags; None if no crossing.

    Each edge end is packed into one int64 (node key, its distance quantized to 2^-d voxels with d >= 24,
    and a 2-bit code: lower end of an axis-a edge, or upper end), sorted once, and reduced per key.
    """
    total = sum(len(c.t) for c in crossings)
    if total == 0:
        return None
    kbits = int(np.ceil(np.log2(float(n) ** 3 + 1)))
    dbits = 61 - kbits
    if dbits < 20:
        raise ValueError("lattice too large for the packed shell keys")
    packed = np.empty(2 * total, np.int64)
    at = 0
    for a, cr in enumerate(crossings):
        _pack_ends(cr.nodes, cr.t, cr.cos, a, n, dbits, packed[at:at + 2 * len(cr.t)])
        at += 2 * len(cr.t)
    packed.sort()
    keys, coords, dist, crossed = _reduce_ends(packed, dbits, n)
    del packed
    return Shell(keys, coords, dist, crossed, n)


@numba.njit(cache=True, nogil=True)
def _pack_ends(nodes, t, cos, a, n, dbits, out):
    scale = np.float64((1 << dbits) - 1)
    step = (n * n, n, 1)[a]
    for r in range(t.shape[0]):
        key = (nodes[r, 0] * n + nodes[r, 1]) * n + nodes[r, 2]
        d_lo = min(max(np.float64(np.float32(t[r] * cos[r])), 0.0), 1.0)
        d_hi = min(max(np.float64(np.float32((1.0 - t[r]) * cos[r])), 0.0), 1.0)
        out[2 * r] = (key << (dbits + 2)) | (np.int64(np.round(d_lo * scale)) << 2) | a
        out[2 * r + 1] = ((key + step) << (dbits + 2)) | (np.int64(np.round(d_hi * scale)) << 2) | 3


@numba.njit(cache=True, nogil=True)
def _reduce_ends(packed, dbits, n):
    """Sorted packed ends -> (keys (ns,) int64, coords (ns, 3) int64, dist (ns,) float32: the smallest,
    crossed (3, ns) bool)."""
    m = packed.shape[0]
    ns = 0
    for r in range(m):
        if r == 0 or (packed[r] >> (dbits + 2)) != (packed[r - 1] >> (dbits + 2)):
            ns += 1
    keys = np.empty(ns, np.int64)
    coords = np.empty((ns, 3), np.int64)
    dist = np.empty(ns, np.float32)
    crossed = np.zeros((3, ns), np.bool_)
    scale = np.float64((1 << dbits) - 1)
    mask = (np.int64(1) << dbits) - 1
    i = -1
    for r in range(m):
        key = packed[r] >> (dbits + 2)
        if i < 0 or key != keys[i]:
            i += 1
            keys[i] = key
            coords[i, 0], coords[i, 1], coords[i, 2] = key // (n * n), key // n % n, key % n
            dist[i] = np.float32(((packed[r] >> 2) & mask) / scale)   # the first of a key has the smallest distance
        code = packed[r] & 3
        if code < 3:
            crossed[code, i] = True
    return keys, coords, dist, crossed


def exterior(bricks: Bricks, shell_mask: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Sealed, eroded-back exterior: (E (nb,B,B,B) bool, coarse_ext (G,G,G) bool)."""
    wall = dilate(shell_mask, bricks, radius, 0) if radius > 0 else shell_mask
    ext_k, coarse_ext = flood_exterior(~wall, bricks)
    if radius > 0:
        ext_k = dilate(ext_k, bricks, radius, coarse_ext)
    return ext_k & ~shell_mask, coarse_ext


def classify_shell(shell: Shell, bricks: Bricks, ext: np.ndarray, flat: np.ndarray):
    """Shell node sides (ns,) bool each: (inner, closed_outer, sheet); flat: packed index per shell node."""
    nid = _neighbours(shell.keys, shell.n)
    is_e = _exterior_neighbours(nid, shell.coords, ext.reshape(-1), bricks.index, bricks.size)
    return _sides(nid, is_e, shell.crossed, REPAIR_PROPAGATE_STEPS)


@numba.njit(cache=True, nogil=True)
def _neighbours(keys, n):
    """(6, ns) int32: shell index of the -x, +x, -y, +y, -z, +z neighbour node, or -1 (sorted-key merges)."""
    ns = keys.shape[0]
    out = np.full((6, ns), -1, np.int32)
    for d in range(6):
        step = (n * n, n, 1)[d // 2]
        off = step if d % 2 else -step
        j = 0
        for i in range(ns):
            target = keys[i] + off
            while j < ns and keys[j] < target:
                j += 1
            if j < ns and keys[j] == target:
                out[d, i] = j
    return out


@numba.njit(cache=True, nogil=True)
def _exterior_neighbours(nid, coords, ext_flat, index, s):
    """(6, ns) bool: the neighbour node is a non-shell exterior node (looked up in the packed band)."""
    ns = coords.shape[0]
    out = np.zeros((6, ns), np.bool_)
    for d in range(6):
        a = d // 2
        sign = 1 if d % 2 else -1
        for i in range(ns):
            if nid[d, i] >= 0:
                continue
            x, y, z = coords[i, 0], coords[i, 1], coords[i, 2]
            if a == 0:
                x += sign
            elif a == 1:
                y += sign
            else:
                z += sign
            slot = index[x // s, y // s, z // s]
            if slot < 0:
                raise AssertionError("shell neighbour outside the band bricks")
            out[d, i] = ext_flat[((slot * s + x % s) * s + y % s) * s + z % s]
    return out


@numba.njit(cache=True, nogil=True)
def _sides(nid, is_e, crossed, steps):
    """Side labels from uncrossed edges to E / D, spread ``steps`` times through uncrossed shell edges (a
    node reached by both sides counts as inner and passes nothing on); then an outer node is a closed
    outer node when a crossed edge leads to an inner node and none to an outer one, else a sheet node."""
    ns = nid.shape[1]
    outer = np.zeros(ns, np.bool_)
    inner = np.zeros(ns, np.bool_)
    for i in range(ns):
        for d in range(6):
            if nid[d, i] < 0:                                # a crossed edge always joins two shell nodes
                if is_e[d, i]:
                    outer[i] = True
                else:
                    inner[i] = True
    for _ in range(steps):
        o = outer & ~inner
        i0 = inner.copy()
        for i in range(ns):
            for d in range(6):
                j = nid[d, i]
                if j < 0 or _crossed(crossed, nid, d, i):
                    continue
                if o[j]:
                    outer[i] = True
                if i0[j]:
                    inner[i] = True
    inner |= ~outer
    closed = np.zeros(ns, np.bool_)
    sheet = np.zeros(ns, np.bool_)
    for i in range(ns):
        if inner[i]:
            continue
        to_outer = False
        to_inner = False
        for d in range(6):
            j = nid[d, i]
            if j >= 0 and _crossed(crossed, nid, d, i):
                if inner[j]:
                    to_inner = True
                else:
                    to_outer = True
        closed[i] = to_inner and not to_outer
        sheet[i] = not closed[i]
    return inner, closed, sheet


@numba.njit(cache=True, nogil=True, inline="always")
def _crossed(crossed, nid, d, i):
    """The edge from shell node i in direction d is crossed (crossed[a, k]: edge from k to its +a neighbour)."""
    a = d // 2
    if d % 2:
        return crossed[a, i]
    j = nid[d, i]
    return j >= 0 and crossed[a, j]


def shell_values(shell: Shell, inner, closed, sheet, half_thickness: float) -> np.ndarray:
    """(ns,) float32 field at shell nodes, voxels: -d inner, +d closed outer, d - t on sheets; |f| >= eps."""
    eps = REPAIR_FIELD_EPS
    d = np.minimum(shell.dist, 1.0)
    val = np.where(inner, -np.maximum(d, eps), np.maximum(d, eps)).astype(np.float32)
    s = d[sheet] - half_thickness                            # positive beyond the half thickness
    val[sheet] = np.where(np.abs(s) < eps, -eps, s)
    return val


def build_field(crossings, size: int, grid: int, radius: int, half_thickness: float, timer) -> tuple:
    """(bricks, field (nb,B,B,B) float32, coarse_ext (G,G,G) bool, counts dict); bricks None if no crossing."""
    shell = build_shell(crossings, grid * size)
    if shell is None:
        return None, None, None, {}
    timer("shell")
    for full in (False, True):
        bricks = make_bricks(shell.coords, size, grid, max(radius, 1), full=full)
        shell_mask = np.zeros((bricks.n, size, size, size), bool)
        flat = locate(bricks, shell.coords)
        shell_mask.reshape(-1)[flat] = True
        ext, coarse_ext = exterior(bricks, shell_mask, radius)
        if full or border_mismatches(ext, bricks, coarse_ext) == 0:
            break
    timer("flood")
    inner, closed, sheet = classify_shell(shell, bricks, ext, flat)
    field = np.where(ext, np.float32(1.0), np.float32(-1.0))
    field.reshape(-1)[flat] = shell_values(shell, inner, closed, sheet, half_thickness)
    timer("field")
    counts = {"n_band_bricks": int(bricks.n), "n_shell_nodes": int(len(shell.keys)), "band_fallback": bool(full),
              "n_sheet_nodes": int(sheet.sum()), "n_inner_shell_nodes": int(inner.sum())}
    return bricks, field, coarse_ext, counts
