"""Typed configs of the generator and the registry of named presets.

A :class:`Config` is frozen and composed of one dataclass per part. ``PRESETS`` maps a
name (what ``python -m pipelines.train --preset`` offers) to a Config. Overrides use dotted
keys, the same mechanism as ``curate run --set`` (``schemas.config``): ``key=value`` texts
whose value is YAML (``with_overrides(cfg, ["train.lr=1e-3", "train.token_schedule=[[0, 64]]"])``)
or a mapping of typed values (``with_overrides(cfg, {"train.steps": 100})``); unknown keys
are a ``ConfigError`` (a ValueError) naming the valid ones.
"""

from dataclasses import dataclass, field

from schemas import config as shared
from schemas.config import ConfigError


@dataclass(frozen=True)
class VAEConfig:
    width: int = 64
    heads: int = 4
    enc_layers: int = 1          # self-attention layers after the token <- points cross-attention
    dec_layers: int = 2          # self-attention layers before the query <- tokens cross-attention
    latent_dim: int = 8
    n_freqs: int = 8             # Fourier frequencies 2^k * pi, k < n_freqs
    token_jitter: bool = True    # training: tokens uniform within their 128^3 voxel
    qk_norm: bool = False        # LayerNorm on q, k: bounds the logits (soft attention), slows local fits
    rope: bool = False           # 3D RoPE (continuous voxel coordinates) in every attention: locality bias
    rope_base: float = 100.0


@dataclass(frozen=True)
class ImageConfig:
    kind: str = "patch"          # "patch" (built-in, trained) or "dinov2" (transformers, frozen, local weights)
    size: int = 64               # input resolution, pixels (DINOv2: 518)
    patch: int = 8
    width: int = 64
    layers: int = 1
    dinov2_path: str = ""        # local folder with a DINOv2 checkpoint (config.json + weights)


@dataclass(frozen=True)
class DiTConfig:
    width: int = 96              # refiner: width / heads must be divisible by 6 (3D RoPE)
    heads: int = 4
    layers: int = 2
    n_tokens: int = 128          # coarse vector-set size
    rope_base: float = 100.0     # refiner only


@dataclass(frozen=True)
class DataConfig:
    n_surface: int = 2048        # points per step, half uniform, half curvature
    n_queries: int = 2048        # SDF supervision points per step
    query_mix: tuple[float, float, float] = (0.4, 0.2, 0.4)   # near_uniform, near_curvature, space
    n_tokens_max: int = 256      # voxel anchors per sample (the schedule keeps a prefix)
    image_size: int = 0          # 0: no condition images
    shuffle_buffer: int = 16
    truncation: float = 0.01     # SDF clip, normalized units (target = clip(-sdf, +-t) / t)


@dataclass(frozen=True)
class TrainConfig:
    stage: str = "vae"           # vae | dit | refiner
    steps: int = 1000
    batch_size: int = 4
    lr: float = 1e-3
    weight_decay: float = 0.0
    warmup: int = 50
    grad_clip: float = 1.0
    ema_decay: float = 0.999
    kl_weight: float = 1e-4
    sample_posterior: bool = True  # VAE: decode a posterior sample in training; False: the mean (what evaluate and the ONNX filter decode)
    token_schedule: tuple[tuple[int, int], ...] = ((0, 256),)   # (from step, tokens)
    cond_drop: float = 0.1       # condition dropout for classifier-free guidance
    vae_checkpoint: str = ""     # frozen VAE for the dit / refiner stages
    num_workers: int = 0
    log_every: int = 25
    ckpt_every: int = 500
    seed: int = 0
    threads: int = 1


@dataclass(frozen=True)
class Config:
    name: str = "tiny-vae"
    vae: VAEConfig = field(default_factory=VAEConfig)
    image: ImageConfig = field(default_factory=ImageConfig)
    dit: DiTConfig = field(default_factory=DiTConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


# Allowed values, checked whenever a Config is built (``from_dict``, ``with_overrides``): see
# ``schemas.config.check_limits``. Every number must also be finite.
LIMITS: dict[str, tuple] = {
    "image.kind": ("patch", "dinov2"),
    "train.stage": ("vae", "dit", "refiner"),
}


def to_dict(cfg: Config) -> dict:
    """The config as plain data (tuples as lists): what checkpoints and ``config.json`` store."""
    return shared.to_dict(cfg)


def from_dict(d: dict) -> Config:
    """Inverse of :func:`to_dict` (lists or tuples become tuples; a missing name is "custom");
    unknown keys and values outside ``LIMITS`` raise ConfigError (a ValueError)."""
    cfg = shared.build(Config, {**d, "name": d.get("name", "custom")})
    shared.check_limits(cfg, LIMITS)
    return cfg


def with_overrides(cfg: Config, overrides) -> Config:
    """Apply dotted overrides: ``key=value`` texts (``--set``; values read as YAML) such as
    ``["train.steps=100", "train.lr=1e-3"]``, or a mapping such as ``{"train.steps": 100}``."""
    return from_dict(shared.apply_overrides(to_dict(cfg), overrides, example="train.steps=100"))


# ----------------------------------------------------------------------------- presets
_TINY_DATA = DataConfig(n_surface=2048, n_queries=2048, n_tokens_max=256, image_size=64)
_PAPER_VAE = VAEConfig(width=1024, heads=16, enc_layers=8, dec_layers=16, latent_dim=64)
_PAPER_IMAGE = ImageConfig(kind="dinov2", size=518, patch=14, width=1024)
_PAPER_DATA = DataConfig(n_surface=81_920, n_queries=81_920, n_tokens_max=8192, image_size=518)

PRESETS: dict[str, Config] = {
    # CPU-sized: tests and the shipped default VAE of the curation VAE filter.
    "tiny-vae": Config("tiny-vae", data=_TINY_DATA,
                       train=TrainConfig(stage="vae", steps=2000, token_schedule=((0, 128), (500, 256)))),
    # CPU overfit check on real shards (pipelines/README.md, "Overfitting real shards"): twice the width
    # (head dim 32: five RoPE frequencies per axis instead of two), 3x the learning rate, a short EMA,
    # and the decoder trained on the posterior mean, which is what evaluation and the filter decode.
    "tiny-vae-overfit": Config("tiny-vae-overfit", vae=VAEConfig(width=128, rope=True), data=_TINY_DATA,
                               train=TrainConfig(stage="vae", steps=2000, lr=3e-3, ema_decay=0.995,
                                                 sample_posterior=False, token_schedule=((0, 256),))),
    "tiny-dit": Config("tiny-dit", data=_TINY_DATA,
                       train=TrainConfig(stage="dit", steps=300, lr=5e-4)),
    "tiny-refiner": Config("tiny-refiner", data=_TINY_DATA,
                           train=TrainConfig(stage="refiner", steps=300, lr=5e-4, token_schedule=((0, 128), (150, 256)))),
    # Paper scale (UltraShape 1.0 / Hunyuan3D-2.1 sizes): needs GPUs; documented, not run here.
    "paper-vae": Config("paper-vae", vae=_PAPER_VAE, data=_PAPER_DATA,
                        train=TrainConfig(stage="vae", steps=200_000, batch_size=8, lr=1e-4, kl_weight=1e-3,
                                          token_schedule=((0, 2048), (20_000, 4096), (60_000, 8192)))),
    "paper-dit": Config("paper-dit", vae=_PAPER_VAE, image=_PAPER_IMAGE, data=_PAPER_DATA,
                        dit=DiTConfig(width=1536, heads=16, layers=21, n_tokens=4096),
                        train=TrainConfig(stage="dit", steps=300_000, batch_size=8, lr=1e-4)),
    "paper-refiner": Config("paper-refiner", vae=_PAPER_VAE, image=_PAPER_IMAGE, data=_PAPER_DATA,
                            dit=DiTConfig(width=1536, heads=16, layers=21, n_tokens=8192),
                            train=TrainConfig(stage="refiner", steps=300_000, batch_size=8, lr=1e-4,
                                              token_schedule=((0, 4096), (50_000, 8192)))),
}
INFER_TOKENS = {"tiny": 1024, "paper": 32_768}    # test-time token counts (more than in training)


def get_preset(name: str) -> Config:
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]


def tokens_at(schedule: tuple[tuple[int, int], ...], step: int) -> int:
    """Progressive token schedule: the token count of the last milestone at or before ``step``."""
    n = schedule[0][1]
    for start, k in schedule:
        if step >= start:
            n = k
    return n
