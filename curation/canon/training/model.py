"""Rotation-equivariant pose scorer: which of the 24 axis-aligned poses of a framed point cloud is upright.

Input ``points`` (B, N, 3) float32: surface samples in the object's frame (``features.to_frame``:
bbox-centred, max |coordinate| = 1), any N. Output ``logits`` (B, 24) float32 over
``features.rotations_24()`` (index = 4 * up_axis + front_axis).

Encoder: a fixed kernel-point layer turns the points into a soft occupancy field on an L^3 lattice
(Gaussian kernel per lattice point, mean over points, normalized, square root). Scorer: one MLP gives the
field a scalar "looks canonical" score; it is applied to the field turned by each of the 24 rotations
(exact permutations of the symmetric lattice), so the 24 logits are equivariant by construction: turning
the input by an axis-aligned rotation permutes the logits, and every training example teaches all 24.
The kernel is separable on the product lattice, so ``forward`` (and the exported graph) computes the field from
three 1-D kernels per point (``encode_separable``; ``encode`` is the direct L^3 form it equals).
"""

import dataclasses

import numpy as np
import torch
from torch import nn

from curation.canon.features import rotations_24


@dataclasses.dataclass(frozen=True)
class CanonNetConfig:
    lattice: int = 8                           # L: the field has L^3 cells spanning [-1, 1]^3
    sigma: float = 0.8                         # kernel width in cell spacings
    widths: tuple[int, ...] = (128, 64)        # hidden widths of the scorer MLP
    dropout: float = 0.1
    normals: bool = False                      # input (B, N, 6): points and unit normals (sign ignored)


PRESETS = {"tiny": CanonNetConfig(lattice=6, widths=(32,)), "small": CanonNetConfig(),
           "medium": CanonNetConfig(lattice=10, widths=(256, 64)),
           "small-normals": CanonNetConfig(normals=True, widths=(256, 64)),
           "medium-normals": CanonNetConfig(lattice=10, normals=True, widths=(256, 64))}


def lattice(n: int) -> np.ndarray:
    """Cell centres (n^3, 3) float64 of an n^3 lattice spanning [-1, 1]^3, symmetric under the 24 rotations."""
    t = (np.arange(n) + 0.5) / n * 2 - 1
    return np.stack(np.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)


def lattice_permutations(n: int) -> np.ndarray:
    """(24, n^3) int64: field turned by G_k = field[perm[k]] (cell c of the turned field is cell G_k^T c)."""
    c = lattice(n)
    idx = np.round((c + 1) / 2 * n - 0.5).astype(int)
    flat = {tuple(i): j for j, i in enumerate(idx)}
    out = []
    for g in rotations_24():
        src = np.round(((c @ g) + 1) / 2 * n - 0.5).astype(int)     # rows: G^T c
        out.append([flat[tuple(s)] for s in src])
    return np.asarray(out, np.int64)


def lattice_mirror(n: int, normals: bool = False) -> np.ndarray:
    """(C,) or with normals (4 C,) int64: the field of the mirrored points (x -> -x) is field[mirror] (the lattice
    is symmetric in x; squared normal components do not change sign)."""
    idx = np.arange(n ** 3).reshape(n, n, n)[::-1].reshape(-1)
    return np.concatenate([idx + b * n ** 3 for b in range(4)]) if normals else idx


class CanonNet(nn.Module):
    def __init__(self, cfg: CanonNetConfig):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("centres", torch.tensor(lattice(cfg.lattice), dtype=torch.float32))
        perm = lattice_permutations(cfg.lattice)                                 # (24, C)
        if cfg.normals:
            # the 24 rotations are signed axis permutations: squared normal component i of the turned field is
            # component axis[k, i] of the original's, at the permuted cell; one index over the (4 C) field
            cells = perm.shape[1]
            axis = np.abs(rotations_24()).argmax(2)                              # (24, 3)
            nrm = cells + axis[:, :, None] * cells + perm[:, None, :]            # (24, 3, C)
            perm = np.concatenate([perm, nrm.reshape(24, -1)], 1)                # (24, 4 C)
        self.register_buffer("perm", torch.tensor(perm))
        self.inv_two_var = float(1.0 / (2 * (cfg.sigma * 2.0 / cfg.lattice) ** 2))
        layers, c = [], cfg.lattice ** 3 * (4 if cfg.normals else 1)
        for w in cfg.widths:
            layers += [nn.Linear(c, w), nn.ReLU(), nn.Dropout(cfg.dropout)]
            c = w
        layers.append(nn.Linear(c, 1))
        self.scorer = nn.Sequential(*layers)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.zeros_(m.bias)

    def encode(self, points: torch.Tensor) -> torch.Tensor:
        """Field (B, C) or, with normals, (B, 4 C): sqrt occupancy, then per axis i the cell's mean squared
        normal component n_i^2 times its sqrt occupancy (a flat base shows up as n_y^2 ~ 1 at the bottom)."""
        c = self.centres
        xyz = points[..., :3]
        d2 = (xyz * xyz).sum(-1, keepdim=True) - 2.0 * xyz @ c.T + (c * c).sum(-1)     # (B, N, C)
        d2 = torch.clamp(d2, min=0.0)
        w = torch.exp(-d2 * self.inv_two_var)                                    # (B, N, C)
        field = w.mean(1)                                                        # (B, C)
        field = field / (field.sum(1, keepdim=True) + 1e-12) * field.shape[1]
        occ = torch.sqrt(field + 1e-6)                                           # (B, C)
        if not self.cfg.normals:
            return occ
        n2 = points[..., 3:6] ** 2                                               # (B, N, 3)
        mean_n2 = torch.einsum("bnc,bnd->bcd", w, n2) / (w.sum(1)[..., None] + 1e-9)   # (B, C, 3)
        return torch.cat([occ, (mean_n2 * occ[..., None]).transpose(1, 2).flatten(1)], 1)    # no len(): the
        # ONNX export keeps the batch dimension dynamic

    def encode_separable(self, points: torch.Tensor) -> torch.Tensor:
        """``encode`` computed through the separable kernel: the lattice is a product grid, so a cell's Gaussian
        weight is the product of three 1-D ones (L exponentials per point and axis instead of L^3); equal to
        ``encode`` up to float rounding and several times faster (``forward``, hence the exported graph, and
        training's one-time encoding of every example use it)."""
        n = self.cfg.lattice
        t = self.centres[:: n * n, 0]                                             # (L,) the 1-D cell centres
        g = torch.exp(-(points[..., :3, None] - t) ** 2 * self.inv_two_var)      # (B, N, 3, L)
        gx, gy, gz = g[:, :, 0], g[:, :, 1], g[:, :, 2]
        gxy = (gx[..., :, None] * gy[..., None, :]).flatten(2)                   # (B, N, L^2)
        cells = gxy.shape[-1] * n
        w_sum = torch.einsum("bnp,bnk->bpk", gxy, gz).reshape(-1, cells)         # (B, C): sum of weights
        field = w_sum / points.shape[1]
        field = field / (field.sum(1, keepdim=True) + 1e-12) * cells
        occ = torch.sqrt(field + 1e-6)
        if not self.cfg.normals:
            return occ
        n2 = points[..., 3:6] ** 2                                               # (B, N, 3)
        gzn = (gz[..., :, None] * n2[..., None, :]).flatten(2)                   # (B, N, L * 3)
        wn2 = torch.einsum("bnp,bnq->bpq", gxy, gzn).reshape(-1, cells, 3)       # (B, C, 3)
        mean_n2 = wn2 / (w_sum[..., None] + 1e-9)
        return torch.cat([occ, (mean_n2 * occ[..., None]).transpose(1, 2).flatten(1)], 1)

    def score(self, field: torch.Tensor) -> torch.Tensor:
        return self.scorer(field[:, self.perm]).squeeze(-1)                      # (B, 24)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.score(self.encode_separable(points))                       # (B, 24)
