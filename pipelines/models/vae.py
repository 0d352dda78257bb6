"""ShapeVAE: a vector-set VAE (3DShape2VecSet / Hunyuan3D-2.1 lineage) with voxel-anchored tokens.

Encoder: surface points (xyz Fourier features, normal, curvature flag) are attended by
query tokens anchored at centres of occupied 128^3 voxels (not FPS samples): a token is
one surface row inside its voxel, embedded as Fourier(anchor) plus the row's offset from
the anchor and its normal (3DShape2VecSet's point queries, snapped to the voxel grid); then
self-attention, then a diagonal Gaussian per token (KL latents). Decoder: latents plus
their anchor positions -> self-attention -> query points cross-attend -> SDF in the
training target's convention (positive inside, in units of the truncation band).

Because anchors are voxel centres, the token count is free at test time: subsample the
occupied voxels to any count (more tokens -> finer detail).
"""

import torch
from torch import nn

from pipelines import voxel
from pipelines.config import VAEConfig
from pipelines.models.layers import Block, FourierEmbedder, init_weights, rope_3d


class ShapeVAE(nn.Module):
    def __init__(self, cfg: VAEConfig):
        super().__init__()
        self.cfg = cfg
        w = cfg.width
        self.embed = FourierEmbedder(cfg.n_freqs)
        e = self.embed.out_dim
        # --- encoder
        self.point_in = nn.Linear(e + 4, w)                     # Fourier(xyz), normal, flag
        self.token_in = nn.Linear(e + 6, w)                     # Fourier(anchor), offset / voxel, normal
        self.enc_cross = Block(w, cfg.heads, context_dim=w, self_attn=False, qk_norm=cfg.qk_norm)
        self.enc_self = nn.ModuleList(Block(w, cfg.heads, qk_norm=cfg.qk_norm) for _ in range(cfg.enc_layers))
        self.enc_norm = nn.LayerNorm(w)
        self.to_moments = nn.Linear(w, 2 * cfg.latent_dim)
        # --- decoder
        self.latent_in = nn.Linear(cfg.latent_dim, w)
        self.anchor_in = nn.Linear(e, w)
        self.dec_self = nn.ModuleList(Block(w, cfg.heads, qk_norm=cfg.qk_norm) for _ in range(cfg.dec_layers))
        self.query_in = nn.Linear(e, w)
        self.dec_cross = Block(w, cfg.heads, context_dim=w, self_attn=False, qk_norm=cfg.qk_norm)
        self.out_norm = nn.LayerNorm(w)
        self.out = nn.Linear(w, 1)
        init_weights(self)

    def _rope(self, xyz: torch.Tensor):
        """3D RoPE angles of continuous positions in 128^3-voxel units (None when ``cfg.rope`` is off)."""
        if not self.cfg.rope:
            return None
        return rope_3d((xyz + 1.0) * (voxel.RES / 2.0), self.cfg.width // self.cfg.heads, self.cfg.rope_base)

    # ------------------------------------------------------------------------- encoder
    def anchors(self, token_points: torch.Tensor) -> torch.Tensor:
        """token_points (B, K, >=3) -> (B, K, 3) anchors: voxel centres, jittered uniformly within
        the voxel in training when ``cfg.token_jitter`` (robustness to off-centre anchors)."""
        a = voxel.snap_to_centres(token_points[..., :3])
        if self.training and self.cfg.token_jitter:
            a = a + (torch.rand_like(a) - 0.5) * voxel.VOXEL
        return a

    def encode(self, surface: torch.Tensor, token_points: torch.Tensor,
               anchors: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """surface (B, N, 7), token_points (B, K, 7) one surface row per token, anchors (B, K, 3)
        (default: their voxel centres) -> mean, logvar (B, K, C)."""
        tokens = voxel.snap_to_centres(token_points[..., :3]) if anchors is None else anchors
        pts = self.point_in(torch.cat([self.embed(surface[..., :3]), surface[..., 3:7]], dim=-1))  # (B, N, W)
        offset = (token_points[..., :3] - tokens) / voxel.VOXEL
        tq = self.token_in(torch.cat([self.embed(tokens), offset, token_points[..., 3:6]], dim=-1))  # (B, K, W)
        rt = self._rope(tokens)
        rc = (rt, self._rope(surface[..., :3])) if rt is not None else None
        x = self.enc_cross(tq, pts, rope_cross=rc)                                             # (B, K, W)
        for blk in self.enc_self:
            x = blk(x, rope=rt)
        mean, logvar = self.to_moments(self.enc_norm(x)).chunk(2, dim=-1)
        return mean, logvar.clamp(-30.0, 20.0)

    # ------------------------------------------------------------------------- decoder
    def decode_tokens(self, latents: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        """latents (B, K, C), tokens (B, K, 3) -> ((B, K, W) decoded token features, RoPE angles or None)."""
        h = self.latent_in(latents) + self.anchor_in(self.embed(tokens))
        rt = self._rope(tokens)
        for blk in self.dec_self:
            h = blk(h, rope=rt)
        return h, rt

    def query(self, h, queries: torch.Tensor) -> torch.Tensor:
        """h: (token features (B, K, W), their RoPE angles) from :meth:`decode_tokens`,
        queries (B, M, 3) -> (B, M) predicted target (positive inside)."""
        h, rt = h
        rc = (self._rope(queries), rt) if rt is not None else None
        q = self.dec_cross(self.query_in(self.embed(queries)), h, rope_cross=rc)
        return self.out(self.out_norm(q)).squeeze(-1)

    def decode(self, latents, tokens, queries, chunk: int = 0) -> torch.Tensor:
        """latents (B, K, C), tokens (B, K, 3), queries (B, M, 3) -> (B, M); ``chunk`` bounds memory."""
        h = self.decode_tokens(latents, tokens)
        if not chunk or queries.shape[1] <= chunk:
            return self.query(h, queries)
        return torch.cat([self.query(h, q) for q in queries.split(chunk, dim=1)], dim=1)

    # ------------------------------------------------------------------------- training
    def forward(self, surface, token_points, queries, sample: bool = True):
        """surface (B, N, 7), token_points (B, K, 7), queries (B, M, 3)
        -> pred (B, M), mean (B, K, C), logvar (B, K, C)."""
        anchors = self.anchors(token_points)
        mean, logvar = self.encode(surface, token_points, anchors)
        z = mean + torch.randn_like(mean) * (0.5 * logvar).exp() if sample else mean
        return self.decode(z, anchors, queries), mean, logvar


def vae_loss(pred: torch.Tensor, target: torch.Tensor, mean: torch.Tensor, logvar: torch.Tensor,
             kl_weight: float) -> tuple[torch.Tensor, dict]:
    """MSE + L1 on the target plus ``kl_weight`` * KL(q || N(0, I)) (mean over tokens and channels)."""
    mse = torch.mean((pred - target) ** 2)
    l1 = torch.mean(torch.abs(pred - target))
    kl = 0.5 * torch.mean(mean ** 2 + logvar.exp() - 1.0 - logvar)
    loss = mse + l1 + kl_weight * kl
    return loss, {"loss": loss.item(), "mse": mse.item(), "l1": l1.item(), "kl": kl.item()}
