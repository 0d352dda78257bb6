"""The sparse signed field of the watertight repair, built from lattice-edge crossings.

Steps (all on band bricks, see ``voxel_bricks``):
1. shell S: both end nodes of every crossed lattice edge (6-tight: no 6-path crosses the
   surface without passing through S);
2. wall W = S dilated by r (box); the exterior E_k is the 6-connected flood from the grid
   border through nodes outside W (gaps narrower than about 2r + 1 voxels are sealed);
3. the wall is eroded back: E = (E_k dilated by r) minus S, which cannot cross S, so closed
   walls are not offset; D = the rest of the non-shell nodes (interior, sealed plugs);
4. each shell node is given its side from uncrossed edges to E (outer) or D (inner), spread a
   few steps through the shell; an outer node joined by a crossed edge to another outer node
   lies on a sheet (exterior on both sides) and becomes a thin solid;
5. field (voxels): +1 on E, -1 on D, -d inner, +d outer, d - t on sheets (t = half thickness), where d
   is the distance to the crossing triangle's plane. Inner shells, having interior on both
   sides, get no sign change and vanish.
Winding and normals are never used.
"""

import numpy as np

from curation.constants import REPAIR_FIELD_EPS, REPAIR_PROPAGATE_STEPS
from curation.mesh.voxel_bricks import Bricks, dilate, extend, flood_exterior, locate, make_bricks
from curation.mesh.voxel_crossings import Crossings


def shell_arrays(crossings: list[Crossings], size: int, grid: int) -> tuple[Bricks, np.ndarray, list, np.ndarray]:
    """Band bricks and packed shell data: (bricks, S (nb,B,B,B) bool, [X_axis] bool, d float32 voxels)."""
    ends = []
    for cr in crossings:
        up = cr.nodes.copy()
        up[:, cr.axis] += 1
        ends += [cr.nodes, up]
    nodes = np.concatenate(ends) if ends else np.zeros((0, 3), np.int64)
    if len(nodes) == 0:
        return None, None, None, None
    bricks = make_bricks(nodes, size, grid)
    shape = (bricks.n, size, size, size)
    shell = np.zeros(shape, bool)
    dist = np.full(int(np.prod(shape)), np.inf, np.float32)
    crossed = []
    for cr in crossings:
        up = cr.nodes.copy()
        up[:, cr.axis] += 1
        lo_i, up_i = locate(bricks, cr.nodes), locate(bricks, up)
        x = np.zeros(shape, bool)
        x.reshape(-1)[lo_i] = True
        crossed.append(x)
        shell.reshape(-1)[lo_i] = True
        shell.reshape(-1)[up_i] = True
        np.minimum.at(dist, lo_i, (cr.t * cr.cos).astype(np.float32))
        np.minimum.at(dist, up_i, ((1.0 - cr.t) * cr.cos).astype(np.float32))
    return bricks, shell, crossed, dist.reshape(shape)


def exterior(bricks: Bricks, shell: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Sealed, eroded-back exterior: (E (nb,B,B,B) bool, coarse_ext (G,G,G) bool)."""
    wall = dilate(shell, bricks, radius, 0) if radius > 0 else shell
    ext_k, coarse_ext = flood_exterior(~wall, bricks)
    if radius > 0:
        ext_k = dilate(ext_k, bricks, radius, coarse_ext)
    return ext_k & ~shell, coarse_ext


def _neighbors(arr: np.ndarray, bricks: Bricks, axis: int, fill):
    """(value at p - e_axis, value at p + e_axis) for a packed array."""
    ext = extend(arr, bricks, axis, 1, 1, fill)
    ax, s = axis + 1, bricks.size
    minus = [slice(None)] * 4
    plus = [slice(None)] * 4
    minus[ax], plus[ax] = slice(0, s), slice(2, s + 2)
    return ext[tuple(minus)], ext[tuple(plus)]


def _edge_terms(bricks: Bricks, crossed: list[np.ndarray]):
    """Per direction (axis, sign): bool array 'the edge from p in that direction is crossed'."""
    out = []
    for axis in range(3):
        minus, _ = _neighbors(crossed[axis], bricks, axis, False)
        out += [(axis, minus), (axis, crossed[axis])]
    return out


def _any_neighbor(values: np.ndarray, bricks: Bricks, edges, want_crossed: bool, fill) -> np.ndarray:
    """OR over the 6 directions of (neighbour value & edge crossed == want_crossed)."""
    acc = np.zeros(values.shape, bool)
    nb = {axis: _neighbors(values, bricks, axis, fill) for axis in range(3)}
    for k, (axis, cross) in enumerate(edges):
        nv = nb[axis][k % 2]
        acc |= nv & (cross if want_crossed else ~cross)
    return acc


def classify_shell(bricks, shell, crossed, ext, coarse_ext):
    """Shell node sides: (inner, closed_outer, sheet) packed bool arrays."""
    edges = _edge_terms(bricks, crossed)
    interior = ~ext & ~shell
    outer = shell & _any_neighbor(ext, bricks, edges, False, coarse_ext)
    inner = shell & _any_neighbor(interior, bricks, edges, False, ~coarse_ext)
    for _ in range(REPAIR_PROPAGATE_STEPS):
        outer = outer | (shell & _any_neighbor(outer, bricks, edges, False, False))
        inner = inner | (shell & _any_neighbor(inner, bricks, edges, False, False))
    inner = shell & (inner | ~outer)
    outer = shell & ~inner
    to_outer = _any_neighbor(outer, bricks, edges, True, False)
    to_inner = _any_neighbor(inner, bricks, edges, True, False)
    closed = outer & to_inner & ~to_outer
    return inner, closed, outer & ~closed


def signed_field(ext, shell, dist, inner, closed, sheet, half_thickness: float) -> np.ndarray:
    """Packed float32 field in voxels: negative inside, positive outside, never within eps of 0."""
    eps = REPAIR_FIELD_EPS
    field = np.where(ext, 1.0, -1.0).astype(np.float32)
    d = np.where(shell, dist, 1.0).astype(np.float32)
    field[inner] = -np.maximum(d[inner], eps)
    field[closed] = np.maximum(d[closed], eps)
    s = d[sheet] - half_thickness                            # positive beyond the half thickness
    field[sheet] = np.where(np.abs(s) < eps, -eps, s)
    return field


def build_field(crossings, size: int, grid: int, radius: int, half_thickness: float, timer) -> tuple:
    """(bricks, field (nb,B,B,B) float32, coarse_ext (G,G,G) bool, counts dict); bricks None if no crossing."""
    bricks, shell, crossed, dist = shell_arrays(crossings, size, grid)
    timer("shell")
    if bricks is None:
        return None, None, None, {}
    ext, coarse_ext = exterior(bricks, shell, radius)
    timer("flood")
    inner, closed, sheet = classify_shell(bricks, shell, crossed, ext, coarse_ext)
    field = signed_field(ext, shell, dist, inner, closed, sheet, half_thickness)
    timer("field")
    counts = {"n_band_bricks": int(bricks.n), "n_shell_nodes": int(shell.sum()),
              "n_sheet_nodes": int(sheet.sum()), "n_inner_shell_nodes": int(inner.sum())}
    return bricks, field, coarse_ext, counts
