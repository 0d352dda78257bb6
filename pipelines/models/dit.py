"""Stage 1: the coarse DiT over ShapeVAE latents.

A vector set of ``n_tokens`` tokens, each ``3 + C`` channels: its voxel-anchor position
(normalized frame) and its VAE latent (divided by the latent std). Permutation-equivariant
(no positional encoding over the set). adaLN-Zero blocks with self-attention, then
cross-attention to the image tokens; velocity prediction for flow matching.
"""

import torch
from torch import nn

from pipelines.config import DiTConfig, ImageConfig
from pipelines.models.image import Conditioner
from pipelines.models.layers import DiTBlock, FinalLayer, TimestepEmbedder, init_weights, zero_init_adaln


class CoarseDiT(nn.Module):
    def __init__(self, cfg: DiTConfig, image: ImageConfig, latent_dim: int):
        super().__init__()
        self.cfg, self.channels = cfg, 3 + latent_dim
        self.x_in = nn.Linear(self.channels, cfg.width)
        self.t_embed = TimestepEmbedder(cfg.width)
        self.cond = Conditioner(image, cfg.width)
        self.blocks = nn.ModuleList(DiTBlock(cfg.width, cfg.heads, cfg.width) for _ in range(cfg.layers))
        self.final = FinalLayer(cfg.width, self.channels)
        self.register_buffer("latent_std", torch.ones(()))          # set from data before training
        init_weights(self)
        zero_init_adaln(self.blocks, self.final)

    def forward(self, x, t, image, keep):
        """Training entry: x (B, K, 3 + C), t (B,), image (B, 4, S, S), keep (B,) bool -> (B, K, 3 + C)."""
        return self.velocity(x, t, *self.cond(image, keep))

    def velocity(self, x, t, context, mask):
        """x (B, K, 3 + C) noisy set, t (B,), context (B, P, D), mask (B, P) -> velocity (B, K, 3 + C)."""
        c = self.t_embed(t)
        h = self.x_in(x)
        for blk in self.blocks:
            h = blk(h, c, context, mask)
        return self.final(h, c)
