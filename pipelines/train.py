"""Train one stage of the generator (vae | dit | refiner) from samples shards.

    python -m pipelines.train --preset tiny-vae --data runs/toy/train --out runs/vae
    python -m pipelines.train --preset tiny-refiner --data runs/toy/train --out runs/ref \
        --set train.vae_checkpoint=runs/vae/last.pt
    torchrun --nproc_per_node 8 -m pipelines.train --preset paper-vae --data SHARDS --out OUT

Resumes from ``OUT/last.pt`` when present. Logs one JSON line per ``log_every`` steps to
stdout and ``OUT/log.jsonl``.
"""

import argparse
import copy
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

from pipelines.checkpoint import build_model, load_model, read_checkpoint, save_checkpoint
from pipelines.config import Config, ConfigError, get_preset, to_dict, tokens_at, with_overrides
from pipelines.data import ShardDataset
from pipelines.flow import flow_loss
from pipelines.models.vae import vae_loss


# ----------------------------------------------------------------------------- set-up
def setup_distributed() -> tuple[int, int, torch.device]:
    """(rank, world, device); initialises the process group under torchrun (WORLD_SIZE > 1)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    cuda = torch.cuda.is_available()
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if cuda else "gloo")
    rank = dist.get_rank() if dist.is_initialized() else 0
    local = int(os.environ.get("LOCAL_RANK", "0"))
    device = torch.device(f"cuda:{local}") if cuda else torch.device("cpu")
    if cuda:
        torch.cuda.set_device(device)
    return rank, world, device


def make_loader(cfg: Config, data: str, seed: int) -> DataLoader:
    dcfg = cfg.data if cfg.train.stage != "vae" else dataclasses.replace(cfg.data, image_size=0)
    ds = ShardDataset(data, dcfg, seed=seed)
    return DataLoader(ds, batch_size=cfg.train.batch_size, num_workers=cfg.train.num_workers,
                      persistent_workers=cfg.train.num_workers > 0)


def lr_at(cfg: Config, step: int) -> float:
    """Linear warmup, then cosine decay to 10% of ``train.lr`` at the last step."""
    t = cfg.train
    if step < t.warmup:
        return t.lr * (step + 1) / t.warmup
    frac = min(1.0, (step - t.warmup) / max(1, t.steps - t.warmup))
    return t.lr * (0.1 + 0.45 * (1 + math.cos(math.pi * frac)))


@torch.no_grad()
def update_ema(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    for pe, p in zip(ema.parameters(), model.parameters()):
        pe.lerp_(p.detach(), 1.0 - decay)
    for be, b in zip(ema.buffers(), model.buffers()):
        be.copy_(b)


# ----------------------------------------------------------------------------- stage steps
def _keep(batch: dict, p_drop: float, device) -> torch.Tensor:
    """(B,) bool: rows that keep their image (has one and not dropped for CFG)."""
    has = batch["has_image"].to(device) > 0.5
    return has & (torch.rand(has.shape, device=device) >= p_drop)


def vae_step(model, batch, cfg: Config, step: int, **_):
    k = tokens_at(cfg.train.token_schedule, step)
    pred, mean, logvar = model(batch["surface"], batch["token_points"][:, :k], batch["queries"],
                               sample=cfg.train.sample_posterior)
    return vae_loss(pred, batch["target"], mean, logvar, cfg.train.kl_weight)


@torch.no_grad()
def encode_latents(vae, batch, k: int) -> torch.Tensor:
    """Posterior means (B, k, C) at the first ``k`` voxel anchors of each sample."""
    return vae.encode(batch["surface"], batch["token_points"][:, :k])[0]


def dit_step(model, batch, cfg: Config, step: int, vae=None, core=None):
    k = cfg.dit.n_tokens
    lat = encode_latents(vae, batch, k) / core.latent_std
    x0 = torch.cat([batch["tokens"][:, :k], lat], dim=-1)                   # (B, K, 3 + C)
    keep = _keep(batch, cfg.train.cond_drop, x0.device)
    loss = flow_loss(lambda xt, t: model(xt, t.to(x0.device), batch["image"], keep), x0)
    return loss, {"loss": loss.item()}


def refiner_step(model, batch, cfg: Config, step: int, vae=None, core=None):
    k = tokens_at(cfg.train.token_schedule, step)
    x0 = encode_latents(vae, batch, k) / core.latent_std                     # (B, K, C)
    idx = batch["token_idx"][:, :k]
    keep = _keep(batch, cfg.train.cond_drop, x0.device)
    loss = flow_loss(lambda xt, t: model(xt, t.to(x0.device), idx, batch["image"], keep), x0)
    return loss, {"loss": loss.item()}


STEPS = {"vae": vae_step, "dit": dit_step, "refiner": refiner_step}


def init_latent_std(core, vae, batch, cfg: Config) -> float:
    """Set the DiT's ``latent_std`` buffer from one batch (averaged over ranks)."""
    k = cfg.dit.n_tokens if cfg.train.stage == "dit" else tokens_at(cfg.train.token_schedule, 0)
    std = encode_latents(vae, batch, k).std()
    if dist.is_initialized():
        dist.all_reduce(std)
        std /= dist.get_world_size()
    core.latent_std.fill_(float(std))
    return float(std)


# ----------------------------------------------------------------------------- loop
def train(cfg: Config, data: str, out: str, resume: bool = True, stop_at: int | None = None) -> dict:
    """Train ``cfg.train.stage`` for ``cfg.train.steps`` steps (or until step ``stop_at``, keeping the
    learning-rate schedule of ``cfg.train.steps``, so a later call resumes it); returns the last logged metrics."""
    torch.set_num_threads(cfg.train.threads)
    rank, world, device = setup_distributed()
    torch.manual_seed(cfg.train.seed + rank)
    out = Path(out)
    vae = None
    if cfg.train.stage != "vae":
        if not cfg.train.vae_checkpoint:
            raise ValueError("the dit and refiner stages need a trained VAE: --set train.vae_checkpoint=PATH")
        vae, vcfg = load_model(cfg.train.vae_checkpoint)
        vae = vae.to(device).requires_grad_(False)
        cfg = dataclasses.replace(cfg, vae=vcfg.vae)
    core = build_model(cfg).to(device)
    opt = torch.optim.AdamW(core.parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    ema = copy.deepcopy(core).requires_grad_(False)
    step = 0
    if resume and (out / "last.pt").exists():
        state = read_checkpoint(out / "last.pt")
        core.load_state_dict(state["model"])
        ema.load_state_dict(state["ema"])
        opt.load_state_dict(state["optimizer"])
        step = state["step"]
    model = torch.nn.parallel.DistributedDataParallel(core) if world > 1 else core
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(to_dict(cfg), indent=1))
    end = cfg.train.steps if stop_at is None else min(stop_at, cfg.train.steps)
    return _loop(cfg, model, core, ema, opt, vae, step, end, data, out, rank, device)


def _loop(cfg, model, core, ema, opt, vae, step, end, data, out, rank, device) -> dict:
    loader = iter(make_loader(cfg, data, seed=cfg.train.seed + 1000 * step))
    fn, log, t0, n_timed = STEPS[cfg.train.stage], {}, time.perf_counter(), 0
    model.train()
    while step < end:
        batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in next(loader).items()}
        if vae is not None and step == 0:
            init_latent_std(core, vae, batch, cfg)
        for g in opt.param_groups:
            g["lr"] = lr_at(cfg, step)
        loss, metrics = fn(model, batch, cfg, step, vae=vae, core=core)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(core.parameters(), cfg.train.grad_clip)
        opt.step()
        update_ema(ema, core, min(cfg.train.ema_decay, (1 + step) / (10 + step)))
        step, n_timed = step + 1, n_timed + 1
        if rank == 0 and (step % cfg.train.log_every == 0 or step == end):
            log = {"step": step, **metrics, "lr": lr_at(cfg, step - 1),
                   "s_per_step": (time.perf_counter() - t0) / n_timed}
            t0, n_timed = time.perf_counter(), 0
            _log(out, log)
        if rank == 0 and (step % cfg.train.ckpt_every == 0 or step == end):
            save_checkpoint(out / "last.pt", core, ema, opt, step, cfg, {"last_log": log})
    return log


def _log(out: Path, rec: dict) -> None:
    line = json.dumps({k: round(v, 6) if isinstance(v, float) else v for k, v in rec.items()})
    print(line, flush=True)
    with open(out / "log.jsonl", "a") as fh:
        fh.write(line + "\n")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", required=True, help="a named preset: tiny-vae, tiny-dit, tiny-refiner, paper-*")
    ap.add_argument("--data", required=True, help="a shard folder or a `curate run` output folder")
    ap.add_argument("--out", required=True, help="checkpoint and log folder (resumes from OUT/last.pt)")
    ap.add_argument("--steps", type=int, help="shortcut for --set train.steps=N")
    ap.add_argument("--vae", help="shortcut for --set train.vae_checkpoint=PATH")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="dotted override, repeatable; VALUE is YAML (true, 1e-3, [[0, 64]]), as in `curate run --set`")
    ap.add_argument("--stop-at", type=int, help="stop after this step (the schedule stays that of train.steps)")
    ap.add_argument("--no-resume", action="store_true")
    return ap.parse_args(argv)


def main(argv=None) -> None:
    a = parse_args(argv)
    try:
        cfg = with_overrides(get_preset(a.preset), a.set)     # KEY=VALUE, the value YAML (as `curate run --set`)
        typed = {}                                           # the shortcuts' values are typed: a path is never parsed
        if a.steps is not None:
            typed["train.steps"] = a.steps
        if a.vae:
            typed["train.vae_checkpoint"] = a.vae
        cfg = with_overrides(cfg, typed)
    except ConfigError as e:
        print(f"pipelines.train: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    train(cfg, a.data, a.out, resume=not a.no_resume, stop_at=a.stop_at)
    if dist.is_initialized():
        dist.destroy_process_group()


if __name__ == "__main__":
    main()
