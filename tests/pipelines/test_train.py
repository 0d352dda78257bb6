"""Overfit one batch, checkpoint round trip, the three stages end to end, marching cubes."""

import dataclasses

import numpy as np
import pytest
import torch

from pipelines import voxel
from pipelines.checkpoint import build_model, load_model, read_checkpoint, save_checkpoint
from pipelines.config import get_preset, tokens_at, with_overrides
from pipelines.data import ShardDataset
from pipelines.infer import decode_grid, sample_coarse, sample_refined
from pipelines.models.vae import vae_loss
from pipelines.train import lr_at, train

SMALL = {"data.n_surface": 256, "data.n_queries": 256, "data.n_tokens_max": 64, "data.image_size": 32,
         "data.shuffle_buffer": 2, "image.size": 32, "dit.n_tokens": 32, "train.batch_size": 2,
         "train.log_every": 1, "train.warmup": 2, "train.token_schedule": [[0, 32], [2, 64]]}


def small(preset: str, **extra):
    return with_overrides(get_preset(preset), {**SMALL, **extra})


def test_overfit_one_batch(sphere_shards):
    torch.manual_seed(0)
    cfg = small("tiny-vae", **{"vae.width": 32, "vae.heads": 2})
    batch = next(iter(torch.utils.data.DataLoader(ShardDataset(sphere_shards, cfg.data), batch_size=2)))
    vae = build_model(cfg)
    opt = torch.optim.Adam(vae.parameters(), 2e-3)
    losses = []
    for _ in range(60):
        pred, mean, logvar = vae(batch["surface"], batch["token_points"], batch["queries"])
        loss, _ = vae_loss(pred, batch["target"], mean, logvar, 1e-4)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])


def test_checkpoint_round_trip_and_resume(sphere_shards, tmp_path):
    cfg = small("tiny-vae", **{"train.steps": 3})
    train(cfg, str(sphere_shards), str(tmp_path))
    state = read_checkpoint(tmp_path / "last.pt")
    assert state["step"] == 3 and state["schema_version"].startswith("1.")
    assert set(state) >= {"model", "ema", "optimizer", "config", "step"}
    vae, cfg2 = load_model(tmp_path / "last.pt")
    assert cfg2 == cfg
    surface = torch.randn(1, 64, 7)
    x = (surface, surface[:, :16], torch.rand(1, 20, 3))
    vae2 = build_model(cfg2).eval()
    vae2.load_state_dict(state["ema"])
    save_checkpoint(tmp_path / "copy.pt", vae2, vae2, None, 3, cfg2)
    vae3, _ = load_model(tmp_path / "copy.pt")
    with torch.no_grad():
        assert torch.equal(vae(*x, sample=False)[0], vae3(*x, sample=False)[0])
    train(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=5)), str(sphere_shards), str(tmp_path))
    assert read_checkpoint(tmp_path / "last.pt")["step"] == 5        # resumed from 3, not restarted


def test_two_stages_train_and_sample(sphere_shards, tmp_path):
    train(small("tiny-vae", **{"train.steps": 2}), str(sphere_shards), str(tmp_path / "vae"))
    vae_ckpt = str(tmp_path / "vae" / "last.pt")
    for stage in ("dit", "refiner"):
        log = train(small(f"tiny-{stage}", **{"train.steps": 2, "train.vae_checkpoint": vae_ckpt,
                                              "dit.width": 48, "dit.heads": 2, "dit.layers": 1}),
                    str(sphere_shards), str(tmp_path / stage))
        assert np.isfinite(log["loss"])
    vae, _ = load_model(vae_ckpt)
    dit, _ = load_model(tmp_path / "dit" / "last.pt")
    ref, _ = load_model(tmp_path / "refiner" / "last.pt")
    image = torch.rand(1, 4, 32, 32)
    tokens, lat = sample_coarse(dit, image, steps=2)
    assert tokens.shape == (1, 32, 3) and lat.shape == (1, 32, vae.cfg.latent_dim)
    assert torch.allclose(voxel.snap_to_centres(tokens), tokens)
    idx = np.random.default_rng(0).integers(0, 128, size=(100, 3))    # more tokens than in training
    z = sample_refined(ref, image, idx, steps=2)
    assert z.shape == (1, 100, vae.cfg.latent_dim) and torch.isfinite(z).all()
    grid = decode_grid(vae, z, torch.from_numpy(voxel.voxel_centres(idx))[None], res=16)
    assert grid.shape == (16, 16, 16)


def test_marching_cubes_gives_watertight_outward_mesh():
    r = 0.6
    g = voxel.grid_points(48)
    grid = np.clip((r - np.linalg.norm(g, axis=1)) / 0.01, -1, 1).reshape(48, 48, 48)   # positive inside
    mesh = voxel.grid_to_mesh(grid)
    assert mesh.is_watertight and mesh.volume == pytest.approx(4 / 3 * np.pi * r**3, rel=0.05)
    with pytest.raises(ValueError, match="zero crossing"):
        voxel.grid_to_mesh(-np.ones((8, 8, 8)))


def test_token_schedule():
    assert [tokens_at(((0, 128), (500, 256)), s) for s in (0, 499, 500, 10_000)] == [128, 128, 256, 256]


def test_stop_at_keeps_the_schedule_and_resumes(sphere_shards, tmp_path):
    cfg = small("tiny-vae", **{"train.steps": 6})
    log = train(cfg, str(sphere_shards), str(tmp_path), stop_at=4)
    assert read_checkpoint(tmp_path / "last.pt")["step"] == 4
    four = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=4))
    assert log["step"] == 4 and log["lr"] == pytest.approx(lr_at(cfg, 3))
    assert abs(lr_at(cfg, 3) - lr_at(four, 3)) > 0.1 * cfg.train.lr          # the 6-step schedule, not a 4-step one
    assert train(cfg, str(sphere_shards), str(tmp_path))["step"] == 6
