"""Stage 2: the refiner DiT over voxel-anchored tokens.

Tokens sit at fixed voxel centres of the coarse shape (indices on the 128^3 grid); the
model denoises their ShapeVAE latents (C channels, divided by the latent std). Positions
enter twice: 3D RoPE in self-attention (the head dimension split in three, one part per
x / y / z voxel index: relative geometry) and a Fourier embedding added to the input
(absolute position, which the image cross-attention needs). Image tokens come through
cross-attention with background patches masked.
"""

import torch
from torch import nn

from pipelines import voxel
from pipelines.config import DiTConfig, ImageConfig
from pipelines.models.image import Conditioner
from pipelines.models.layers import (DiTBlock, FinalLayer, FourierEmbedder, TimestepEmbedder, init_weights,
                                     rope_3d, zero_init_adaln)


class RefinerDiT(nn.Module):
    def __init__(self, cfg: DiTConfig, image: ImageConfig, latent_dim: int):
        super().__init__()
        if (cfg.width // cfg.heads) % 6:
            raise ValueError(f"refiner head dimension {cfg.width // cfg.heads} must be divisible by 6 for 3D RoPE")
        self.cfg, self.channels = cfg, latent_dim
        self.x_in = nn.Linear(latent_dim, cfg.width)
        self.embed = FourierEmbedder(6)
        self.pos_in = nn.Linear(self.embed.out_dim, cfg.width)
        self.t_embed = TimestepEmbedder(cfg.width)
        self.cond = Conditioner(image, cfg.width)
        self.blocks = nn.ModuleList(DiTBlock(cfg.width, cfg.heads, cfg.width) for _ in range(cfg.layers))
        self.final = FinalLayer(cfg.width, latent_dim)
        self.register_buffer("latent_std", torch.ones(()))
        init_weights(self)
        zero_init_adaln(self.blocks, self.final)

    def forward(self, x, t, token_idx, image, keep):
        """Training entry: x (B, K, C), t (B,), token_idx (B, K, 3), image (B, 4, S, S), keep (B,) bool."""
        return self.velocity(x, t, token_idx, *self.cond(image, keep))

    def velocity(self, x, t, token_idx, context, mask):
        """x (B, K, C) noisy latents, t (B,), token_idx (B, K, 3) voxel indices, context (B, P, D),
        mask (B, P) -> velocity (B, K, C)."""
        rope = rope_3d(token_idx, self.cfg.width // self.cfg.heads, self.cfg.rope_base)
        centres = (token_idx.float() + 0.5) * voxel.VOXEL - 1.0
        h = self.x_in(x) + self.pos_in(self.embed(centres))
        c = self.t_embed(t)
        for blk in self.blocks:
            h = blk(h, c, context, mask, rope=rope)
        return self.final(h, c)
