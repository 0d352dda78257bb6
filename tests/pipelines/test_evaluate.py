"""pipelines.evaluate: volume IoU from the posterior mean, a sample, or latent-free noise."""

import pytest
import torch

from pipelines.checkpoint import build_model
from pipelines.config import get_preset, with_overrides
from pipelines.data import GEOMETRY_COLUMNS, iter_rows
from pipelines.evaluate import row_iou


def test_latent_choice(sphere_shards):
    torch.manual_seed(0)
    cfg = with_overrides(get_preset("tiny-vae"), {"vae.width": 32, "vae.heads": 2})
    vae = build_model(cfg).eval()
    row = next(iter_rows(sphere_shards, GEOMETRY_COLUMNS))
    c = vae.cfg.latent_dim
    with torch.no_grad():                       # a near-deterministic posterior: sigma = exp(-15)
        vae.to_moments.weight[c:] = 0.0
        vae.to_moments.bias[c:] = -30.0
    iou = {k: row_iou(vae, row, 128, 32, latents=k) for k in ("mean", "sample", "noise")}
    assert iou["sample"] == pytest.approx(iou["mean"], abs=1e-6)
    with torch.no_grad():                       # sigma = 1: a sample is not the mean
        vae.to_moments.bias[c:] = 0.0
    assert row_iou(vae, row, 128, 32, latents="sample") == row_iou(vae, row, 128, 32, latents="sample")  # seeded
    with pytest.raises(ValueError, match="latents"):
        row_iou(vae, row, 128, 32, latents="median")
