"""Exact crossings of lattice edges with triangles (the "Hermite data" of a voxel grid).

Every grid line parallel to an axis is intersected with every triangle by an exact
2D point-in-triangle test in the two other axes (inclusive, so a line through a
shared mesh edge or vertex counts as crossing both triangles: no leak through seams).
A crossing is reported as the lattice edge it lies on: its lower node (3 ints), the
fraction ``t`` in [0, 1) along the edge and ``cos``, the absolute cosine between the
edge axis and the triangle normal (so ``t * cos`` is the distance from the lower node
to the triangle's plane, in voxels). Orientation and winding are never used.

Frame: lattice coordinates, one unit = one voxel, see ``lattice_coords``.
"""

import dataclasses

import numba
import numpy as np

from curation.constants import REPAIR_INSIDE_TOL


@dataclasses.dataclass(frozen=True)
class Crossings:
    """Crossed lattice edges along one axis: nodes (k, 3) int64 lower node, t (k,) and cos (k,) float64."""

    axis: int
    nodes: np.ndarray
    t: np.ndarray
    cos: np.ndarray


def lattice_coords(vertices: np.ndarray, resolution: int, pad: int) -> np.ndarray:
    """Normalized frame [-1, 1]^3 -> lattice coordinates: node i sits at x = -1 + (i - pad) * 2 / resolution."""
    return (np.asarray(vertices, np.float64) + 1.0) * (resolution / 2.0) + pad


def normalized_coords(lattice: np.ndarray, resolution: int, pad: int) -> np.ndarray:
    """Inverse of ``lattice_coords``: (n, 3) lattice coordinates -> normalized frame."""
    return (np.asarray(lattice, np.float64) - pad) * (2.0 / resolution) - 1.0


def count_crossings(u: np.ndarray, faces: np.ndarray) -> int:
    """Number of lattice-edge crossings ``find_crossings`` would return, without storing them."""
    tri = u[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    return sum(int(_axis_crossings(tri, normal, norm, a, count_only=True)) for a in range(3))


def find_crossings(u: np.ndarray, faces: np.ndarray) -> list[Crossings]:
    """All lattice-edge crossings of the triangles, per axis.

    u: (n, 3) float64 vertex lattice coordinates; faces: (m, 3) int64.
    Returns three ``Crossings`` (axis 0, 1, 2). Triangles parallel to an axis give no
    crossings along it (the lines lie in their plane); zero-area triangles give none.
    """
    tri = u[faces]                                           # (m, 3 corners, 3 coords)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    return [_axis_crossings(tri, normal, norm, a) for a in range(3)]


def _axis_crossings(tri: np.ndarray, normal: np.ndarray, norm: np.ndarray, a: int, count_only: bool = False):
    b, c = (a + 1) % 3, (a + 2) % 3
    den = normal[:, a]                                       # 2D signed double area in the (b, c) plane
    idx = np.flatnonzero(np.abs(den) > REPAIR_INSIDE_TOL * np.maximum(norm, 1e-300))
    coef = _linear_forms(tri[idx], den[idx], a, b, c)        # (k, 4, 3): lambda_0..2 and u_a, affine in q
    lo_b = np.ceil(tri[idx, :, b].min(axis=1)).astype(np.int64)
    hi_b = np.floor(tri[idx, :, b].max(axis=1)).astype(np.int64)
    lo_c = np.ceil(tri[idx, :, c].min(axis=1)).astype(np.int64)
    hi_c = np.floor(tri[idx, :, c].max(axis=1)).astype(np.int64)
    cos = np.abs(den[idx]) / norm[idx]
    nodes, t, cs = _candidates(coef, lo_b, hi_b, lo_c, hi_c, cos, a, b, c, REPAIR_INSIDE_TOL, count_only)
    return len(t) if count_only else Crossings(a, nodes, t, cs)


def _linear_forms(tri: np.ndarray, den: np.ndarray, a: int, b: int, c: int) -> np.ndarray:
    """Per triangle, rows (const, d/dq_b, d/dq_c) of lambda_0, lambda_1, lambda_2 and of u_a at (q_b, q_c)."""
    pb, pc, pa = tri[:, :, b], tri[:, :, c], tri[:, :, a]
    coef = np.empty((len(tri), 4, 3))
    for i in range(3):                                       # lambda_i = area(q, P_i+1, P_i+2) / area
        j, k = (i + 1) % 3, (i + 2) % 3
        db, dc = pb[:, k] - pb[:, j], pc[:, k] - pc[:, j]
        coef[:, i, 0] = (dc * pb[:, j] - db * pc[:, j]) / den
        coef[:, i, 1] = -dc / den
        coef[:, i, 2] = db / den
    coef[:, 3] = np.einsum("ki,kij->kj", pa, coef[:, :3])    # u_a = sum_i lambda_i * P_i,a
    return coef


@numba.njit(cache=True, nogil=True)
def _candidates(coef, lo_b, hi_b, lo_c, hi_c, cos, a, b, c, tol, count_only):
    """Test the lattice points (q_b, q_c) inside each triangle's (b, c) bounding box (two passes: count, fill).

    Returns (lower nodes (k, 3) int64, t (k,) float64 in [0, 1), cos (k,) float64), triangle by triangle;
    with count_only, empty nodes and cos and a t of length k that is never filled.
    """
    total = 0
    nodes = np.empty((0, 3), np.int64)
    cs = np.empty(0, np.float64)
    for pas in range(2):
        if pas == 1:
            ts = np.empty(total, np.float64)
            if count_only:
                break
            nodes = np.empty((total, 3), np.int64)
            cs = np.empty(total, np.float64)
        n = 0
        for r in range(coef.shape[0]):
            for qb in range(lo_b[r], hi_b[r] + 1):
                fb = np.float64(qb)
                for qc in range(lo_c[r], hi_c[r] + 1):
                    fc = np.float64(qc)
                    inside = True
                    for i in range(3):
                        if coef[r, i, 0] + coef[r, i, 1] * fb + coef[r, i, 2] * fc < -tol:
                            inside = False
                            break
                    if not inside:
                        continue
                    if pas == 1:
                        ua = coef[r, 3, 0] + coef[r, 3, 1] * fb + coef[r, 3, 2] * fc
                        lower = np.floor(ua)
                        nodes[n, a] = np.int64(lower)
                        nodes[n, b] = qb
                        nodes[n, c] = qc
                        ts[n] = ua - lower
                        cs[n] = cos[r]
                    n += 1
        total = n
    return nodes, ts, cs
