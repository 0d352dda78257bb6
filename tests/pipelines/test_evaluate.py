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


class _OracleVAE:
    """Decodes the analytic sphere of radius ``r`` (inside > 0), whatever it is given: an independent oracle."""

    def __init__(self, r: float, latent_dim: int = 8):
        self.r, self.c = r, latent_dim

    def encode(self, surface, tokens):
        k = tokens.shape[1]
        return torch.zeros(1, k, self.c), torch.zeros(1, k, self.c)

    def decode(self, z, tokens, q, chunk=16384):
        return self.r - q.norm(dim=-1)


@pytest.mark.parametrize("shrink", [0.0, 0.1, 0.25])
def test_row_iou_is_the_volume_iou_of_the_decoded_shape(sphere_shards, shrink):
    """A decoder of the row's own sphere scores 1; one of a concentric sphere smaller by ``shrink`` scores the
    analytic volume ratio ((r - shrink) / r)^3, up to the Monte-Carlo error of the row's space samples."""
    rows = {row["uid"]: row for row in iter_rows(sphere_shards, GEOMETRY_COLUMNS)}
    r = 0.3 + 0.08 * 7                                            # sphere-7: the largest in the fixture
    got = row_iou(_OracleVAE(r - shrink), rows["sphere-7"], 128, 32)
    want = ((r - shrink) / r) ** 3
    assert got == pytest.approx(want, abs=0.0 if shrink == 0.0 else 0.08), (got, want)
    assert row_iou(_OracleVAE(-1.0), rows["sphere-7"], 128, 32) == 0.0    # decodes nothing inside
