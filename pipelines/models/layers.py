"""Shared building blocks: Fourier point embedding, attention, 3D RoPE, adaLN blocks.

Shapes use B (batch), N/K/M (set sizes), D (width), H (heads), Dh = D / H.
"""

import math

import torch
import torch.nn.functional as F
from torch import nn


# ----------------------------------------------------------------------------- embeddings
class FourierEmbedder(nn.Module):
    """xyz (..., 3) -> (..., 3 * (2 * n_freqs + 1)): identity plus sin/cos at 2^k * pi."""

    def __init__(self, n_freqs: int = 8):
        super().__init__()
        self.register_buffer("freqs", (2.0 ** torch.arange(n_freqs)) * math.pi, persistent=False)
        self.out_dim = 3 * (2 * n_freqs + 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e = (x[..., None] * self.freqs).flatten(-2)               # (..., 3F)
        return torch.cat([x, e.sin(), e.cos()], dim=-1)


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """t (B,) in [0, 1] -> (B, dim) sinusoidal features (t scaled by 1000, as in DiT)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = 1000.0 * t[:, None].float() * freqs[None]
    return torch.cat([args.cos(), args.sin()], dim=-1)


class TimestepEmbedder(nn.Module):
    def __init__(self, width: int, freq_dim: int = 128):
        super().__init__()
        self.freq_dim = freq_dim
        self.mlp = nn.Sequential(nn.Linear(freq_dim, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, t: torch.Tensor) -> torch.Tensor:      # (B,) -> (B, D)
        return self.mlp(timestep_embedding(t, self.freq_dim))


# ----------------------------------------------------------------------------- 3D RoPE
def rope_3d(idx: torch.Tensor, head_dim: int, base: float = 100.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotary angles for (integer or continuous) voxel coordinates.

    idx: (B, K, 3) voxel indices (x, y, z), any real dtype. The rotated part of the head
    dimension, ``6 * (head_dim // 6)``, is split in three equal parts, one per axis; the
    remaining ``head_dim % 6`` channels pass through unrotated.
    Returns cos, sin: (B, 1, K, rot_dim // 2) each, broadcast over heads.
    """
    n = head_dim // 6                                           # frequency pairs per axis
    if n == 0:
        raise ValueError(f"3D RoPE needs a head dimension of at least 6, got {head_dim}")
    inv = 1.0 / (base ** (torch.arange(n, device=idx.device, dtype=torch.float32) / n))
    ang = (idx.float()[..., None] * inv).flatten(-2)            # (B, K, 3n)
    return ang.cos()[:, None], ang.sin()[:, None]


def apply_rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """x (B, H, K, Dh): the first 2 * cos.shape[-1] channels rotated pairwise by :func:`rope_3d`'s angles."""
    r = 2 * cos.shape[-1]
    x1, x2 = x[..., 0:r:2], x[..., 1:r:2]
    rot = torch.stack([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1).flatten(-2)
    return rot if r == x.shape[-1] else torch.cat([rot, x[..., r:]], dim=-1)


# ----------------------------------------------------------------------------- attention
class Attention(nn.Module):
    """Multi-head attention; self-attention when ``context`` is None.

    x: (B, N, D); context: (B, M, Dc); mask: (B, M) bool, True = attend;
    rope: (cos, sin) from :func:`rope_3d` for the queries (and the keys in self-attention);
    rope_k: the keys' angles in cross-attention. Returns (B, N, D).
    """

    def __init__(self, width: int, heads: int, context_dim: int | None = None, qk_norm: bool = True):
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(width, width, bias=False)
        self.kv = nn.Linear(context_dim or width, 2 * width, bias=False)
        self.proj = nn.Linear(width, width)
        self.q_norm = nn.LayerNorm(width // heads) if qk_norm else nn.Identity()
        self.k_norm = nn.LayerNorm(width // heads) if qk_norm else nn.Identity()

    def forward(self, x, context=None, mask=None, rope=None, rope_k=None):
        B, N, D = x.shape
        ctx = x if context is None else context
        q = self.q(x).view(B, N, self.heads, -1).transpose(1, 2)                 # (B, H, N, Dh)
        k, v = self.kv(ctx).view(B, ctx.shape[1], 2, self.heads, -1).permute(2, 0, 3, 1, 4)
        q, k = self.q_norm(q), self.k_norm(k)
        if rope is not None:
            q = apply_rope(q, *rope)
            k = apply_rope(k, *(rope if context is None else rope_k))
        attn_mask = None if mask is None else mask[:, None, None, :]
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask)       # (B, H, N, Dh)
        return self.proj(out.transpose(1, 2).reshape(B, N, D))


def mlp(width: int, ratio: float = 4.0) -> nn.Sequential:
    hidden = int(width * ratio)
    return nn.Sequential(nn.Linear(width, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, width))


class Block(nn.Module):
    """Pre-norm transformer block: optional self-attention, optional cross-attention, MLP."""

    def __init__(self, width: int, heads: int, context_dim: int | None = None, self_attn: bool = True,
                 qk_norm: bool = True):
        super().__init__()
        self.norm1 = nn.LayerNorm(width) if self_attn else None
        self.attn = Attention(width, heads, qk_norm=qk_norm) if self_attn else None
        self.norm_x = nn.LayerNorm(width) if context_dim else None
        self.norm_c = nn.LayerNorm(context_dim) if context_dim else None
        self.cross = Attention(width, heads, context_dim, qk_norm=qk_norm) if context_dim else None
        self.norm2 = nn.LayerNorm(width)
        self.mlp = mlp(width)

    def forward(self, x, context=None, mask=None, rope=None, rope_cross=None):
        """rope: self-attention angles of x; rope_cross: (angles of x, angles of context)."""
        if self.attn is not None:
            x = x + self.attn(self.norm1(x), rope=rope)
        if self.cross is not None:
            rq, rk = rope_cross if rope_cross is not None else (None, None)
            x = x + self.cross(self.norm_x(x), self.norm_c(context), mask=mask, rope=rq, rope_k=rk)
        return x + self.mlp(self.norm2(x))


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale[:, None]) + shift[:, None]


class DiTBlock(nn.Module):
    """adaLN-Zero DiT block: self-attention (optional RoPE), cross-attention to the condition, MLP.

    x: (B, K, D); c: (B, D) timestep embedding; context: (B, P, Dc); mask: (B, P) bool.
    """

    def __init__(self, width: int, heads: int, context_dim: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(width, heads)
        self.norm_x = nn.LayerNorm(width, eps=1e-6)
        self.cross = Attention(width, heads, context_dim)
        self.norm2 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.mlp = mlp(width)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 6 * width))

    def forward(self, x, c, context, mask=None, rope=None):
        s1, g1, a1, s2, g2, a2 = self.ada(c).chunk(6, dim=-1)
        x = x + a1[:, None] * self.attn(modulate(self.norm1(x), s1, g1), rope=rope)
        x = x + self.cross(self.norm_x(x), context, mask=mask)
        return x + a2[:, None] * self.mlp(modulate(self.norm2(x), s2, g2))


class FinalLayer(nn.Module):
    """adaLN output head: (B, K, D), (B, D) -> (B, K, out_dim)."""

    def __init__(self, width: int, out_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 2 * width))
        self.linear = nn.Linear(width, out_dim)

    def forward(self, x, c):
        shift, scale = self.ada(c).chunk(2, dim=-1)
        return self.linear(modulate(self.norm(x), shift, scale))


def init_weights(module: nn.Module) -> None:
    """Xavier-uniform linears with zero bias; LayerNorm to identity (DiT's initialize_weights)."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm) and m.elementwise_affine:
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


def zero_init_adaln(blocks, final: FinalLayer) -> None:
    """adaLN-Zero: every residual branch and the output head start at zero."""
    for b in blocks:
        nn.init.zeros_(b.ada[-1].weight)
        nn.init.zeros_(b.ada[-1].bias)
    for lin in (final.ada[-1], final.linear):
        nn.init.zeros_(lin.weight)
        nn.init.zeros_(lin.bias)
