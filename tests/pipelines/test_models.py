"""Forward shapes on the tiny presets, 3D RoPE, the image encoders, flow matching."""

import dataclasses

import pytest
import torch

from pipelines import voxel
from pipelines.checkpoint import build_model
from pipelines.config import ImageConfig, get_preset
from pipelines.flow import flow_loss, sample_euler
from pipelines.models.image import Conditioner, build_image_encoder
from pipelines.models.layers import apply_rope, rope_3d

B, K, N, M, S = 2, 32, 128, 50, 64


def _image(b=B):
    img = torch.rand(b, 4, S, S)
    img[:, 3, :, : S // 2] = 0.0                       # left half background
    return img


@pytest.mark.parametrize("rope", [False, True])
def test_vae_shapes(rope):
    cfg = get_preset("tiny-vae")
    cfg = dataclasses.replace(cfg, vae=dataclasses.replace(cfg.vae, rope=rope))
    vae = build_model(cfg).eval()
    surface, q = torch.randn(B, N, 7), torch.rand(B, M, 3)
    pred, mean, logvar = vae(surface, surface[:, :K], q, sample=False)
    assert pred.shape == (B, M) and mean.shape == logvar.shape == (B, K, cfg.vae.latent_dim)
    # token count is free at test time; chunked decoding equals one pass
    more = torch.cat([surface, surface], dim=1)[:, : 3 * K]
    z = vae.encode(surface, more)[0]
    anchors = voxel.snap_to_centres(more[..., :3])
    assert torch.allclose(vae.decode(z, anchors, q), vae.decode(z, anchors, q, chunk=7), atol=1e-5)
    assert torch.allclose(vae.anchors(more), anchors)             # no jitter in eval mode


def test_dit_and_refiner_shapes():
    for name in ("tiny-dit", "tiny-refiner"):
        cfg = get_preset(name)
        model = build_model(cfg)
        c = cfg.vae.latent_dim
        keep = torch.tensor([True, False])
        if name == "tiny-dit":
            out = model(torch.randn(B, cfg.dit.n_tokens, 3 + c), torch.rand(B), _image(), keep)
            assert out.shape == (B, cfg.dit.n_tokens, 3 + c)
        else:
            idx = torch.randint(0, 128, (B, K, 3))
            assert model(torch.randn(B, K, c), torch.rand(B), idx, _image(), keep).shape == (B, K, c)


def test_rope_depends_only_on_relative_voxel_offsets():
    q, k = torch.randn(1, 2, 5, 24), torch.randn(1, 2, 5, 24)
    idx = torch.randint(0, 100, (1, 5, 3))
    scores = []
    for shift in (0, 17):
        cos, sin = rope_3d(idx + shift, 24)
        scores.append(apply_rope(q, cos, sin) @ apply_rope(k, cos, sin).transpose(-1, -2))
    assert torch.allclose(scores[0], scores[1], atol=1e-4)
    cos, _ = rope_3d(idx, 16)                                       # 12 of 16 channels rotated
    assert cos.shape[-1] == 6
    with pytest.raises(ValueError, match="at least 6"):
        rope_3d(idx, 4)


def test_conditioner_masks_background_and_dropped_images():
    cond = Conditioner(ImageConfig(size=S, patch=8, width=32), 48)
    ctx, mask = cond(_image(), torch.tensor([True, False]))
    assert ctx.shape == (B, 1 + (S // 8) ** 2, 48)
    assert mask[:, 0].all()                                         # null token always visible
    assert mask[0, 1:].sum() == (S // 8) ** 2 // 2                  # right half foreground
    assert not mask[1, 1:].any()                                    # dropped for CFG


def test_dinov2_without_transformers_names_the_install():
    pytest.importorskip("torch")
    try:
        import transformers  # noqa: F401
        pytest.skip("transformers is installed")
    except ImportError:
        pass
    with pytest.raises(ImportError, match="pip install transformers"):
        build_image_encoder(ImageConfig(kind="dinov2", dinov2_path="/nonexistent"))


def test_flow_matching_learns_a_constant_and_samples_it():
    torch.manual_seed(0)
    target = torch.tensor([0.5, -1.0])
    net = torch.nn.Sequential(torch.nn.Linear(3, 64), torch.nn.SiLU(), torch.nn.Linear(64, 2))
    opt = torch.optim.Adam(net.parameters(), 1e-2)
    fn = lambda x, t: net(torch.cat([x, t[:, None]], dim=1))  # noqa: E731
    for _ in range(400):
        loss = flow_loss(fn, target.expand(64, 2))
        opt.zero_grad()
        loss.backward()
        opt.step()
    x = sample_euler(fn, torch.randn(16, 2), steps=20)
    assert torch.allclose(x.mean(0), target, atol=0.15)


def test_presets_are_consistent():
    for name in ("paper-vae", "paper-refiner"):
        cfg = get_preset(name)
        assert cfg.vae.width == 1024 and cfg.vae.enc_layers == 8 and cfg.vae.dec_layers == 16
        assert cfg.vae.latent_dim == 64 and max(k for _, k in cfg.train.token_schedule) == 8192
    assert (get_preset("paper-refiner").dit.width // get_preset("paper-refiner").dit.heads) % 6 == 0
