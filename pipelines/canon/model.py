"""Rotation-equivariant pose scorer: which of the 24 axis-aligned poses of a framed point cloud is upright.

Input ``points`` (B, N, 3) float32: surface samples in the object's frame (``canon_features.to_frame``:
bbox-centred, max |coordinate| = 1), any N. Output ``logits`` (B, 24) float32 over
``canon_features.rotations_24()`` (index = 4 * up_axis + front_axis).

Encoder: a fixed kernel-point layer turns the points into a soft occupancy field on an L^3 lattice
(Gaussian kernel per lattice point, mean over points, normalized, square root). Scorer: one MLP gives the
field a scalar "looks canonical" score; it is applied to the field turned by each of the 24 rotations
(exact permutations of the symmetric lattice), so the 24 logits are equivariant by construction: turning
the input by an axis-aligned rotation permutes the logits, and every training example teaches all 24.
"""

import dataclasses

import numpy as np
import torch
from torch import nn

from curation.mesh.canon_features import rotations_24


@dataclasses.dataclass(frozen=True)
class CanonNetConfig:
    lattice: int = 8                           # L: the field has L^3 cells spanning [-1, 1]^3
    sigma: float = 0.8                         # kernel width in cell spacings
    widths: tuple[int, ...] = (128, 64)        # hidden widths of the scorer MLP
    dropout: float = 0.1


PRESETS = {"tiny": CanonNetConfig(lattice=6, widths=(32,)), "small": CanonNetConfig(),
           "medium": CanonNetConfig(lattice=10, widths=(256, 64))}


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


class CanonNet(nn.Module):
    def __init__(self, cfg: CanonNetConfig):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("centres", torch.tensor(lattice(cfg.lattice), dtype=torch.float32))
        self.register_buffer("perm", torch.tensor(lattice_permutations(cfg.lattice)))
        self.inv_two_var = float(1.0 / (2 * (cfg.sigma * 2.0 / cfg.lattice) ** 2))
        layers, c = [], cfg.lattice ** 3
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
        c = self.centres
        d2 = (points * points).sum(-1, keepdim=True) - 2.0 * points @ c.T + (c * c).sum(-1)   # (B, N, C)
        d2 = torch.clamp(d2, min=0.0)
        field = torch.exp(-d2 * self.inv_two_var).mean(1)                       # (B, C)
        field = field / (field.sum(1, keepdim=True) + 1e-12) * field.shape[1]
        return torch.sqrt(field + 1e-6)                                          # (B, C)

    def score(self, field: torch.Tensor) -> torch.Tensor:
        turned = field[:, self.perm]                                             # (B, 24, C)
        return self.scorer(turned).squeeze(-1)                                   # (B, 24)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.score(self.encode(points))                                   # (B, 24)
