"""Checkpoints: model, EMA, optimizer, step, config and schema version in one file.

``build_model(cfg)`` makes the model of ``cfg.train.stage``; ``load_model(path)`` rebuilds
it from a checkpoint alone (EMA weights by default), which is what inference and export use.
"""

import os
from pathlib import Path

import torch

from schemas.version import SCHEMA_VERSION

from pipelines.config import Config, from_dict, to_dict
from pipelines.models.dit import CoarseDiT
from pipelines.models.refiner import RefinerDiT
from pipelines.models.vae import ShapeVAE

FORMAT = "pipelines-checkpoint-1"


def build_model(cfg: Config) -> torch.nn.Module:
    stage = cfg.train.stage
    if stage == "vae":
        return ShapeVAE(cfg.vae)
    if stage == "dit":
        return CoarseDiT(cfg.dit, cfg.image, cfg.vae.latent_dim)
    if stage == "refiner":
        return RefinerDiT(cfg.dit, cfg.image, cfg.vae.latent_dim)
    raise ValueError(f"unknown train.stage {stage!r}; choose vae, dit or refiner")


def save_checkpoint(path: str | Path, model, ema, optimizer, step: int, cfg: Config, extra: dict | None = None) -> Path:
    """Write atomically (temporary name, then ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "step": step, "config": to_dict(cfg),
             "model": model.state_dict(), "ema": ema.state_dict() if ema is not None else None,
             "optimizer": optimizer.state_dict() if optimizer is not None else None, "extra": extra or {}}
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)
    return path


def read_checkpoint(path: str | Path) -> dict:
    state = torch.load(path, map_location="cpu", weights_only=False)
    if state.get("format") != FORMAT:
        raise ValueError(f"{path} is not a pipelines checkpoint (format {state.get('format')!r})")
    if state["schema_version"].split(".")[0] != SCHEMA_VERSION.split(".")[0]:
        raise ValueError(f"{path} was trained on schema {state['schema_version']}; this package reads {SCHEMA_VERSION}")
    return state


def load_model(path: str | Path, use_ema: bool = True) -> tuple[torch.nn.Module, Config]:
    """Rebuild a model from a checkpoint, in eval mode -> (model, config)."""
    state = read_checkpoint(path)
    cfg = from_dict(state["config"])
    model = build_model(cfg)
    weights = state["ema"] if use_ema and state["ema"] is not None else state["model"]
    model.load_state_dict(weights)
    return model.eval(), cfg
