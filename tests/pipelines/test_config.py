"""The generator's configs go through schemas.config, the mechanism `curate run --set` uses."""

import dataclasses
import json

import pytest
import torch

from pipelines import train as train_cli
from pipelines.checkpoint import load_model, save_checkpoint
from pipelines.config import PRESETS, ConfigError, from_dict, get_preset, to_dict, with_overrides


def test_overrides_are_yaml_values_like_curate_set():
    cfg = with_overrides(get_preset("tiny-vae"), ["train.lr=1e-3", "vae.rope=true", "train.steps=7",
                                                 "train.token_schedule=[[0, 64], [5, 128]]",
                                                 "data.query_mix=0.5,0.25,0.25", "train.vae_checkpoint=a/b.pt"])
    assert cfg.train.lr == 1e-3 and cfg.vae.rope is True and cfg.train.steps == 7
    assert cfg.train.token_schedule == ((0, 64), (5, 128)) and cfg.data.query_mix == (0.5, 0.25, 0.25)
    assert cfg.train.vae_checkpoint == "a/b.pt" and cfg.name == "tiny-vae"
    typed = with_overrides(get_preset("tiny-vae"), {"train.lr": 1e-3, "train.token_schedule": [[0, 64], [5, 128]]})
    assert typed.train.lr == cfg.train.lr and typed.train.token_schedule == cfg.train.token_schedule


@pytest.mark.parametrize("bad, match", [
    (["train.nope=1"], r"unknown config key\(s\) \['train.nope'\]; valid keys under 'train.'"),
    ({"nope.x": 1}, r"unknown config key\(s\) \['nope'\]"),
    (["train.steps=1.5"], "train.steps must be int"),
    (["train.sample_posterior=maybe"], "train.sample_posterior must be bool"),
    (["train.stage=unet"], "train.stage must be one of vae, dit, refiner"),
    (["train.lr=.inf"], "train.lr must be a finite number"),
    (["train.steps"], "--set takes key=value"),
])
def test_bad_overrides_are_config_errors(bad, match):
    with pytest.raises(ConfigError, match=match):
        with_overrides(get_preset("tiny-vae"), bad)
    assert issubclass(ConfigError, ValueError)


def test_every_preset_round_trips_through_plain_data():
    for name, cfg in PRESETS.items():
        assert from_dict(to_dict(cfg)) == cfg, name
        assert from_dict(json.loads(json.dumps(to_dict(cfg)))) == cfg, name     # train.py's config.json
        # what checkpoints stored before schemas.config: dataclasses.asdict (tuples kept)
        assert from_dict(dataclasses.asdict(cfg)) == cfg, name
    assert from_dict({}).name == "custom"


def test_an_old_checkpoint_still_loads(tmp_path):
    """A checkpoint saved with the former to_dict (dataclasses.asdict, tuples) rebuilds its model and config."""
    cfg = with_overrides(get_preset("tiny-vae"), {"vae.width": 32, "vae.heads": 2})
    from pipelines.checkpoint import build_model

    model = build_model(cfg)
    path = save_checkpoint(tmp_path / "new.pt", model, None, None, 3, cfg)
    state = torch.load(path, map_location="cpu", weights_only=False)
    state["config"] = dataclasses.asdict(cfg)
    torch.save(state, tmp_path / "old.pt")
    for p in (path, tmp_path / "old.pt"):
        loaded, got = load_model(p)
        assert got == cfg
        assert all(torch.equal(a, b) for a, b in zip(loaded.state_dict().values(), model.state_dict().values()))


def test_train_cli_reports_a_bad_override_and_exits_2(capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        train_cli.main(["--preset", "tiny-vae", "--data", str(tmp_path), "--out", str(tmp_path / "o"),
                        "--set", "train.nope=1"])
    assert e.value.code == 2
    assert "unknown config key(s) ['train.nope']" in capsys.readouterr().err


def test_train_cli_shortcuts_are_typed_and_set_is_yaml(monkeypatch, tmp_path):
    seen = {}
    monkeypatch.setattr(train_cli, "train", lambda cfg, data, out, **kw: seen.setdefault("cfg", cfg))
    train_cli.main(["--preset", "tiny-dit", "--data", str(tmp_path), "--out", str(tmp_path / "o"), "--steps", "0",
                    "--vae", "runs/v #1: true.pt", "--set", "train.lr=2e-4", "--set", "data.query_mix=[0.5, 0.5, 0]"])
    cfg = seen["cfg"]
    assert cfg.train.steps == 0 and cfg.train.vae_checkpoint == "runs/v #1: true.pt"   # a path is never parsed
    assert cfg.train.lr == 2e-4 and cfg.data.query_mix == (0.5, 0.5, 0.0) and cfg.name == "tiny-dit"
