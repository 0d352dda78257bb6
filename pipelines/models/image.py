"""Pluggable image encoders for the condition renders.

``build_image_encoder(cfg)`` returns a module mapping RGBA images (B, 4, S, S) in [0, 1]
to ``(tokens (B, P, D), mask (B, P) bool)``: one token per patch, ``mask`` False on
background patches (alpha zero everywhere in the patch), so cross-attention ignores them.

- ``patch`` (default): a small built-in conv-stem + transformer encoder, trained with the DiT.
- ``dinov2``: DINOv2 through ``transformers`` from a LOCAL folder (``ImageConfig.dinov2_path``),
  frozen; imported lazily; nothing is downloaded.
"""

import torch
import torch.nn.functional as F
from torch import nn

from pipelines.config import ImageConfig
from pipelines.models.layers import Block, init_weights


def patch_mask(alpha: torch.Tensor, patch: int) -> torch.Tensor:
    """alpha (B, 1, S, S) -> (B, P) bool, True where a patch has any foreground."""
    return (F.max_pool2d(alpha, patch) > 0.0).flatten(1)


class PatchImageEncoder(nn.Module):
    """Conv stem (stride = patch) + learned positions + ``layers`` transformer blocks."""

    def __init__(self, cfg: ImageConfig):
        super().__init__()
        self.cfg, self.out_dim = cfg, cfg.width
        self.stem = nn.Sequential(nn.Conv2d(3, cfg.width // 2, 3, padding=1), nn.GELU(),
                                  nn.Conv2d(cfg.width // 2, cfg.width, cfg.patch, stride=cfg.patch))
        n = (cfg.size // cfg.patch) ** 2
        self.pos = nn.Parameter(torch.zeros(1, n, cfg.width))
        self.blocks = nn.ModuleList(Block(cfg.width, max(1, cfg.width // 32)) for _ in range(cfg.layers))
        self.norm = nn.LayerNorm(cfg.width)
        init_weights(self)
        nn.init.normal_(self.pos, std=0.02)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        rgb = image[:, :3] * image[:, 3:4]                                    # black background
        x = self.stem(rgb * 2.0 - 1.0).flatten(2).transpose(1, 2) + self.pos   # (B, P, D)
        for blk in self.blocks:
            x = blk(x)
        return self.norm(x), patch_mask(image[:, 3:4], self.cfg.patch)


class DinoV2Encoder(nn.Module):
    """Frozen DINOv2 (``transformers.AutoModel``) from local weights; CLS token always kept."""

    MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)

    def __init__(self, cfg: ImageConfig):
        super().__init__()
        try:
            from transformers import AutoModel
        except ImportError as exc:
            raise ImportError("the dinov2 image encoder needs transformers: `pip install transformers`, and "
                              "ImageConfig.dinov2_path set to a LOCAL folder holding a DINOv2 checkpoint "
                              "(e.g. a saved facebook/dinov2-large); nothing is downloaded at run time") from exc
        if not cfg.dinov2_path:
            raise ValueError("image.kind=dinov2 needs image.dinov2_path: a local folder with a DINOv2 checkpoint")
        self.cfg = cfg
        self.model = AutoModel.from_pretrained(cfg.dinov2_path, local_files_only=True).eval().requires_grad_(False)
        self.out_dim = self.model.config.hidden_size
        self.register_buffer("mean", torch.tensor(self.MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(self.STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        rgb = (image[:, :3] * image[:, 3:4] - self.mean) / self.std
        with torch.no_grad():
            tokens = self.model(pixel_values=rgb).last_hidden_state                 # (B, 1 + P, D)
        patch = self.model.config.patch_size
        mask = patch_mask(image[:, 3:4], patch)
        cls = torch.ones_like(mask[:, :1])
        return tokens, torch.cat([cls, mask], dim=1)[:, : tokens.shape[1]]


def build_image_encoder(cfg: ImageConfig) -> nn.Module:
    if cfg.kind == "patch":
        return PatchImageEncoder(cfg)
    if cfg.kind == "dinov2":
        return DinoV2Encoder(cfg)
    raise ValueError(f"unknown image encoder {cfg.kind!r}; choose patch or dinov2")


class Conditioner(nn.Module):
    """Image -> cross-attention context with a learned null token and condition dropout.

    Returns context (B, 1 + P, Dc) and mask (B, 1 + P) bool. Token 0 is a learned null
    token that is always visible, so a fully masked image (dropped for classifier-free
    guidance, no render, or all background) still attends to something.
    """

    def __init__(self, cfg: ImageConfig, context_dim: int):
        super().__init__()
        self.encoder = build_image_encoder(cfg)
        self.proj = nn.Sequential(nn.LayerNorm(self.encoder.out_dim), nn.Linear(self.encoder.out_dim, context_dim))
        self.null = nn.Parameter(torch.zeros(1, 1, context_dim))
        nn.init.normal_(self.null, std=0.02)

    def forward(self, image: torch.Tensor, keep: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """image (B, 4, S, S); keep (B,) bool: False drops the image (unconditional)."""
        tokens, mask = self.encoder(image)
        ctx = torch.cat([self.null.expand(len(image), -1, -1), self.proj(tokens)], dim=1)
        mask = torch.cat([torch.ones_like(mask[:, :1]), mask & keep[:, None]], dim=1)
        return ctx, mask
