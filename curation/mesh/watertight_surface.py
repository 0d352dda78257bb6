"""Marching cubes on the sparse brick field, stitched into one mesh, and optional decimation.

Each band brick whose (B+1)^3 block (the brick plus one node layer from its +x/+y/+z
neighbours) changes sign is stacked along axis 0 into one volume per chunk; the cells
straddling two stacked bricks are masked out. Lewiner marching cubes resolves face
ambiguities from the face's own corner values, so neighbouring bricks agree. Vertices
are keyed by the lattice edge they lie on and merged globally; their positions are
recomputed in float64 from the two corner values.
"""

import numpy as np
from skimage.measure import marching_cubes

from curation.constants import REPAIR_MC_CHUNK
from curation.mesh.voxel_bricks import Bricks


def _active_blocks(field: np.ndarray, bricks: Bricks, coarse_ext: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Band bricks whose (B+1)^3 block can change sign, and those blocks (k, B+1, B+1, B+1) float32."""
    flat = field.reshape(len(field), -1)
    neg, pos = ~coarse_ext, coarse_ext.copy()                # non-band bricks: uniform sign
    c = bricks.coords
    neg[c[:, 0], c[:, 1], c[:, 2]] = flat.min(axis=1) < 0
    pos[c[:, 0], c[:, 1], c[:, 2]] = flat.max(axis=1) > 0
    any_neg, any_pos = np.zeros(len(c), bool), np.zeros(len(c), bool)
    for o in np.ndindex(2, 2, 2):
        t = c + np.array(o)
        any_neg |= neg[t[:, 0], t[:, 1], t[:, 2]]
        any_pos |= pos[t[:, 0], t[:, 1], t[:, 2]]
    active = np.flatnonzero(any_neg & any_pos)
    fill = np.where(coarse_ext, 1.0, -1.0).astype(np.float32)
    return active, _gather_blocks(field, bricks, active, fill)


def _gather_blocks(field, bricks: Bricks, slots: np.ndarray, fill: np.ndarray) -> np.ndarray:
    """Each selected brick plus one node layer from its +x/+y/+z neighbours (8 brick gathers)."""
    s = bricks.size
    out = np.empty((len(slots), s + 1, s + 1, s + 1), np.float32)
    for o in np.ndindex(2, 2, 2):
        nc = bricks.coords[slots] + np.array(o)
        nslot = bricks.index[nc[:, 0], nc[:, 1], nc[:, 2]]
        dst = tuple(slice(0, s) if k == 0 else slice(s, s + 1) for k in o)
        src = tuple(slice(0, s) if k == 0 else slice(0, 1) for k in o)
        ok = nslot >= 0
        view = out[(slice(None),) + dst]
        view[ok] = field[nslot[ok]][(slice(None),) + src]
        if (~ok).any():
            view[~ok] = fill[nc[~ok, 0], nc[~ok, 1], nc[~ok, 2]].reshape(-1, 1, 1, 1)
    return out


def extract_surface(field: np.ndarray, bricks: Bricks, coarse_ext: np.ndarray, n_nodes: int):
    """Triangles of the zero level set: (lattice vertices (v, 3) float64, faces (f, 3) int64), outward."""
    active, blocks = _active_blocks(field, bricks, coarse_ext)
    flat = blocks.reshape(len(blocks), -1)
    live = (flat.min(axis=1) < 0) & (flat.max(axis=1) > 0)
    active, blocks = active[live], blocks[live]
    keys, pos, tris, border = [], [], [], []
    base = neg_base = 0
    for start in range(0, len(active), REPAIR_MC_CHUNK):
        sl = slice(start, start + REPAIR_MC_CHUNK)
        k, p, f, b = _chunk_mc(blocks[sl], bricks.coords[active[sl]] * bricks.size, n_nodes, neg_base)
        neg_base += int((k < 0).sum())
        border.append(b)
        keys.append(k)
        pos.append(p)
        tris.append(f + base)
        base += len(k)
    if not keys:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    keys, pos, tris, border = (np.concatenate(x) for x in (keys, pos, tris, border))
    _, first, inverse = np.unique(keys[border], return_index=True, return_inverse=True)
    n_in = int((~border).sum())                              # vertices inside one block are unique already
    newid = np.empty(len(keys), np.int64)
    newid[~border] = np.arange(n_in)
    newid[border] = n_in + inverse
    faces = newid[tris]
    good = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    return np.concatenate([pos[~border], pos[border][first]]), faces[good]


def _chunk_mc(blocks: np.ndarray, origins: np.ndarray, n_nodes: int, neg_base: int):
    """Marching cubes on stacked blocks: (edge keys (v,), lattice positions (v, 3), faces (f, 3), border (v,))."""
    nb, e = len(blocks), blocks.shape[1]                     # e = B + 1
    vol = blocks.reshape(nb * e, e, e)
    mask = np.ones(vol.shape, bool)
    mask[0::e] = False                                       # skimage masks a cell by its upper corner:
                                                             # row 0 of a brick drops the cell between two bricks
    verts, faces, _, _ = marching_cubes(vol, 0.0, mask=mask, gradient_direction="ascent",
                                        allow_degenerate=True)
    verts = verts.astype(np.float64)
    slot = np.minimum(np.floor(verts[:, 0] / e).astype(np.int64), nb - 1)
    local = verts.copy()
    local[:, 0] -= slot * e
    lower = np.floor(local + 1e-4).astype(np.int64)
    frac = local - lower
    axis = np.argmax(frac, axis=1)
    on_edge = (frac > 1e-3).sum(axis=1) == 1                 # Lewiner adds a few cell-interior vertices
    rows = np.arange(len(verts))
    lower = np.clip(lower, 0, e - 1)
    up = lower.copy()
    up[rows, axis] += 1
    up = np.minimum(up, e - 1)
    f0 = blocks[slot, lower[:, 0], lower[:, 1], lower[:, 2]].astype(np.float64)
    f1 = blocks[slot, up[:, 0], up[:, 1], up[:, 2]].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(on_edge, f0 / np.where(on_edge, f0 - f1, 1.0), 0.0)
    g = (origins[slot] + lower).astype(np.float64)
    g[rows, axis] += t
    g[~on_edge] = origins[slot[~on_edge]] + local[~on_edge]
    node = origins[slot] + lower
    key = ((node[:, 0] * n_nodes + node[:, 1]) * n_nodes + node[:, 2]) * 3 + axis
    key[~on_edge] = -1 - neg_base - np.arange(int((~on_edge).sum()), dtype=np.int64)
    other = (lower == 0) | (lower == e - 1)
    other[rows, axis] = False                                # the edge's own axis does not make it shared
    border = on_edge & other.any(axis=1)                     # on a block face: shared with a neighbour block
    return key, g, faces.astype(np.int64), border

