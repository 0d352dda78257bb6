"""Voxel anchors on the 128^3 grid over [-1, 1]^3, query grids and marching cubes.

Voxel ``i`` along an axis spans ``[-1 + i * h, -1 + (i + 1) * h)`` with ``h = 2 / 128``;
its centre is ``-1 + (i + 0.5) * h``. Points are in the normalized frame (see
``schemas.samples``).
"""

import numpy as np
import torch

RES = 128                 # anchor grid resolution over [-1, 1]^3
VOXEL = 2.0 / RES         # voxel edge, normalized units


def voxel_index(points: np.ndarray, res: int = RES) -> np.ndarray:
    """points: (n, 3) float, normalized frame -> (n, 3) int64 voxel indices in [0, res)."""
    idx = np.floor((np.asarray(points, dtype=np.float64) + 1.0) * (res / 2.0)).astype(np.int64)
    return np.clip(idx, 0, res - 1)


def voxel_centres(idx: np.ndarray, res: int = RES) -> np.ndarray:
    """idx: (k, 3) int voxel indices -> (k, 3) float32 centres, normalized frame."""
    return ((np.asarray(idx, dtype=np.float32) + 0.5) * (2.0 / res) - 1.0).astype(np.float32)


def occupied_voxels(points: np.ndarray, res: int = RES) -> np.ndarray:
    """Unique occupied voxels of a point set: (n, 3) points -> (v, 3) int64 indices, sorted."""
    idx = voxel_index(points, res)
    flat = np.unique((idx[:, 0] * res + idx[:, 1]) * res + idx[:, 2])   # 1-D unique: ~20x faster than axis=0
    return np.stack([flat // (res * res), (flat // res) % res, flat % res], axis=1)


def sample_voxels(occupied: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """A random order of ``k`` occupied voxels (v, 3) -> (k, 3); repeats only when v < k.

    Any prefix of the result is itself a uniform subsample, which is what the progressive
    token schedule relies on (the training loop keeps the first K(step) tokens).
    """
    v = len(occupied)
    if v == 0:
        raise ValueError("no occupied voxels: the surface point set is empty")
    order = rng.permutation(v)
    if v < k:
        order = np.concatenate([order, rng.integers(0, v, size=k - v)])
    return occupied[order[:k]]


def snap_to_centres(xyz: torch.Tensor, res: int = RES) -> torch.Tensor:
    """Torch (ONNX-exportable) snapping: (..., 3) points -> (..., 3) centres of their voxels."""
    idx = torch.clamp(torch.floor((xyz + 1.0) * (res / 2.0)), 0, res - 1)
    return (idx + 0.5) * (2.0 / res) - 1.0


def centres_to_index(centres: torch.Tensor, res: int = RES) -> torch.Tensor:
    """(..., 3) voxel centres -> (..., 3) float voxel indices (rounded), for 3D RoPE."""
    return torch.round((centres + 1.0) * (res / 2.0) - 0.5)


def grid_points(res: int, bound: float = 1.0) -> np.ndarray:
    """(res^3, 3) float32 node points of a res^3 lattice over [-bound, bound]^3, ij-indexed."""
    ax = np.linspace(-bound, bound, res, dtype=np.float32)
    g = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1)
    return g.reshape(-1, 3)


def grid_to_mesh(grid: np.ndarray, bound: float = 1.0, level: float = 0.0):
    """Marching cubes of a (r, r, r) grid, positive inside, over [-bound, bound]^3 -> trimesh.Trimesh.

    The grid is padded with one layer of 'outside' so the surface is closed where the
    shape touches the box. Raises ValueError when the level set is empty.
    """
    import trimesh
    from skimage import measure

    r = grid.shape[0]
    pad = np.pad(np.asarray(grid, dtype=np.float32), 1, constant_values=min(float(grid.min()), level) - 1.0)
    if not (pad.max() > level > pad.min()):
        raise ValueError("the decoded grid has no zero crossing: no surface to extract")
    step = 2.0 * bound / (r - 1)
    verts, faces, _, _ = measure.marching_cubes(pad, level=level, spacing=(step, step, step))
    verts = verts - bound - step                                  # undo the padding offset
    mesh = trimesh.Trimesh(verts, faces[:, ::-1], process=True)  # outward winding for positive-inside
    return mesh
