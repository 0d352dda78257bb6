"""The sparse signed field of the watertight repair, built from lattice-edge crossings.

Steps (all on band bricks, see ``voxel_bricks``):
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

import numpy as np

from curation.constants import REPAIR_FIELD_EPS, REPAIR_PROPAGATE_STEPS
from curation.mesh.voxel_bricks import Bricks, border_mismatches, dilate, flood_exterior, locate, make_bricks
from curation.mesh.voxel_crossings import Crossings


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


def _key(nodes: np.ndarray, n: int) -> np.ndarray:
    return (nodes[:, 0] * n + nodes[:, 1]) * n + nodes[:, 2]


def build_shell(crossings: list[Crossings], n: int) -> Shell | None:
    """Both end nodes of every crossed edge, with distances and crossing flags; None if no crossing."""
    lows = [_key(cr.nodes, n) for cr in crossings]
    steps = [n * n, n, 1]
    allk = np.concatenate(lows + [k + steps[a] for a, k in enumerate(lows)])
    if len(allk) == 0:
        return None
    keys, inv = np.unique(allk, return_inverse=True)
    coords = np.stack([keys // (n * n), (keys // n) % n, keys % n], axis=1)
    dist = np.full(len(keys), np.inf, np.float32)
    crossed = np.zeros((3, len(keys)), bool)
    sizes = [len(k) for k in lows]
    lo_inv = np.split(inv[:sum(sizes)], np.cumsum(sizes)[:-1])
    up_inv = np.split(inv[sum(sizes):], np.cumsum(sizes)[:-1])
    for a, cr in enumerate(crossings):
        crossed[a, lo_inv[a]] = True
        np.minimum.at(dist, lo_inv[a], (cr.t * cr.cos).astype(np.float32))
        np.minimum.at(dist, up_inv[a], ((1.0 - cr.t) * cr.cos).astype(np.float32))
    return Shell(keys, coords, dist, crossed, n)


def exterior(bricks: Bricks, shell_mask: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Sealed, eroded-back exterior: (E (nb,B,B,B) bool, coarse_ext (G,G,G) bool)."""
    wall = dilate(shell_mask, bricks, radius, 0) if radius > 0 else shell_mask
    ext_k, coarse_ext = flood_exterior(~wall, bricks)
    if radius > 0:
        ext_k = dilate(ext_k, bricks, radius, coarse_ext)
    return ext_k & ~shell_mask, coarse_ext


def _directions(shell: Shell, bricks: Bricks, ext: np.ndarray, flat: np.ndarray):
    """Per direction: (neighbour shell index or -1, neighbour is E, edge crossed), each (ns,).

    flat: (ns,) packed flat index of each shell node. Neighbours inside the same brick are found
    by index arithmetic, the others through the brick index.
    """
    s = bricks.size
    sid = np.full(ext.size, -1, np.int32)
    sid[flat] = np.arange(len(flat), dtype=np.int32)
    flat_ext = ext.reshape(-1)
    loc = shell.coords % s
    out = []
    for a, stride in enumerate((s * s, s, 1)):
        for sign in (-1, 1):
            nflat = flat + sign * stride
            edge = loc[:, a] == (0 if sign < 0 else s - 1)
            if edge.any():
                nc = shell.coords[edge].copy()
                nc[:, a] += sign
                nflat[edge] = locate(bricks, nc)
            nid = sid[nflat].astype(np.int64)
            crossed = shell.crossed[a] if sign > 0 else np.where(nid >= 0, shell.crossed[a][nid], False)
            out.append((nid, flat_ext[nflat], crossed))
    return out


def _any(dirs, term) -> np.ndarray:
    acc = np.zeros(len(dirs[0][0]), bool)
    for nid, is_e, crossed in dirs:
        acc |= term(nid, is_e, crossed)
    return acc


def classify_shell(shell: Shell, bricks: Bricks, ext: np.ndarray, flat: np.ndarray):
    """Shell node sides (ns,) bool each: (inner, closed_outer, sheet); flat: packed index per shell node."""
    dirs = _directions(shell, bricks, ext, flat)
    outer = _any(dirs, lambda nid, e, x: (nid < 0) & e & ~x)
    inner = _any(dirs, lambda nid, e, x: (nid < 0) & ~e & ~x)
    for _ in range(REPAIR_PROPAGATE_STEPS):                  # a node reached by both sides counts as inner
        o, i = outer & ~inner, inner                         # and does not pass "outer" on
        outer = outer | _any(dirs, lambda nid, e, x: (nid >= 0) & ~x & o[np.maximum(nid, 0)])
        inner = i | _any(dirs, lambda nid, e, x: (nid >= 0) & ~x & i[np.maximum(nid, 0)])
    inner = inner | ~outer
    outer = ~inner
    to_outer = _any(dirs, lambda nid, e, x: (nid >= 0) & x & outer[np.maximum(nid, 0)])
    to_inner = _any(dirs, lambda nid, e, x: (nid >= 0) & x & inner[np.maximum(nid, 0)])
    closed = outer & to_inner & ~to_outer
    return inner, closed, outer & ~closed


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
