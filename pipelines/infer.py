"""Inference: (coarse mesh | stage-1 latents | stage 1 from an image) + image -> refined mesh.

    stage 1 (CoarseDiT, image A)  -> coarse anchors + latents -> VAE decode -> coarse mesh
    coarse mesh -> occupied 128^3 voxels -> N anchors (N may exceed the training count:
    test-time scaling) -> stage 2 (RefinerDiT, image B; B = A unless stylizing)
    -> latents -> VAE decode on a res^3 grid -> marching cubes (skimage) -> mesh

Stylization is training-free: run stage 1 from image A and stage 2 from image B.

    python -m pipelines.infer --vae V.pt --refiner R.pt --image a.png --coarse-mesh c.ply --out m.ply
    python -m pipelines.infer --vae V.pt --refiner R.pt --dit D.pt --image a.png --style-image b.png --out m.ply
"""

import argparse
import io
import json
from pathlib import Path

import numpy as np
import torch

from pipelines import voxel
from pipelines.checkpoint import load_model
from pipelines.flow import sample_euler


def load_image(src: str | Path | bytes, size: int) -> torch.Tensor:
    """A PNG path or PNG bytes -> (1, 4, size, size) float32 RGBA in [0, 1]."""
    from PIL import Image

    img = Image.open(io.BytesIO(src) if isinstance(src, bytes) else src).convert("RGBA")
    img = img.resize((size, size), Image.BILINEAR)
    return torch.from_numpy((np.asarray(img, np.float32) / 255.0).transpose(2, 0, 1).copy())[None]


def anchors_from_mesh(mesh, n_tokens: int, seed: int = 0, n_points: int = 200_000) -> np.ndarray:
    """Voxel anchors of a mesh in the normalized frame -> (n_tokens, 3) int64 indices on the 128^3 grid."""
    import trimesh

    pts, _ = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
    return voxel.sample_voxels(voxel.occupied_voxels(pts), n_tokens, np.random.default_rng(seed))


@torch.no_grad()
def decode_grid(vae, latents: torch.Tensor, tokens: torch.Tensor, res: int = 64, chunk: int = 8192) -> np.ndarray:
    """latents (1, K, C), tokens (1, K, 3) -> (res, res, res) float32 target (positive inside), [-1, 1]^3 lattice."""
    q = torch.from_numpy(voxel.grid_points(res))[None]
    return vae.decode(latents, tokens, q, chunk=chunk)[0].reshape(res, res, res).numpy()


def _guided(fn, model, image: torch.Tensor):
    """(conditional, unconditional) velocity callables for one image."""
    keep, drop = torch.ones(len(image), dtype=torch.bool), torch.zeros(len(image), dtype=torch.bool)
    ctx_c, ctx_u = model.cond(image, keep), model.cond(image, drop)
    return (lambda x, t: fn(x, t, *ctx_c)), (lambda x, t: fn(x, t, *ctx_u))


@torch.no_grad()
def sample_coarse(dit, image: torch.Tensor, steps: int = 25, guidance: float = 3.0, seed: int = 0):
    """Stage 1: image (1, 4, S, S) -> anchor centres (1, K, 3) snapped to voxels, latents (1, K, C)."""
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(1, dit.cfg.n_tokens, dit.channels, generator=g)
    cond, uncond = _guided(dit.velocity, dit, image)
    x = sample_euler(cond, noise, steps, guidance, uncond)
    tokens = voxel.snap_to_centres(x[..., :3].clamp(-1.0, 1.0))
    return tokens, x[..., 3:] * dit.latent_std


@torch.no_grad()
def sample_refined(refiner, image: torch.Tensor, token_idx: np.ndarray, steps: int = 25, guidance: float = 3.0,
                   seed: int = 0) -> torch.Tensor:
    """Stage 2: image and (K, 3) voxel indices -> latents (1, K, C) at those anchors."""
    idx = torch.from_numpy(token_idx)[None]
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(1, len(token_idx), refiner.channels, generator=g)
    cond, uncond = _guided(lambda x, t, c, m: refiner.velocity(x, t, idx, c, m), refiner, image)
    return sample_euler(cond, noise, steps, guidance, uncond) * refiner.latent_std


def mesh_from_latents(vae, latents, tokens, res: int = 64):
    """Decode on a res^3 lattice and run marching cubes -> (trimesh.Trimesh, grid)."""
    grid = decode_grid(vae, latents, tokens, res)
    return voxel.grid_to_mesh(grid), grid


def generate(vae, refiner, image, coarse_mesh=None, dit=None, coarse=None, style_image=None,
             n_tokens: int = 1024, res: int = 64, steps: int = 25, guidance: float = 3.0, seed: int = 0) -> dict:
    """The two-stage path. One of ``coarse_mesh`` (trimesh), ``coarse`` ((tokens, latents) of stage 1)
    or ``dit`` (run stage 1 on ``image``) gives the coarse shape; stage 2 uses ``style_image`` or ``image``.
    Returns {"mesh", "coarse_mesh", "grid", "token_idx"}."""
    if coarse_mesh is None:
        if coarse is None:
            if dit is None:
                raise ValueError("give a coarse mesh, stage-1 latents or a stage-1 DiT checkpoint")
            coarse = sample_coarse(dit, image, steps, guidance, seed)
        coarse_mesh, _ = mesh_from_latents(vae, coarse[1], coarse[0], res)
    idx = anchors_from_mesh(coarse_mesh, n_tokens, seed)
    lat = sample_refined(refiner, style_image if style_image is not None else image, idx, steps, guidance, seed)
    tokens = torch.from_numpy(voxel.voxel_centres(idx))[None]
    mesh, grid = mesh_from_latents(vae, lat, tokens, res)
    return {"mesh": mesh, "coarse_mesh": coarse_mesh, "grid": grid, "token_idx": idx}


def main(argv=None) -> None:
    import trimesh

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vae", required=True)
    ap.add_argument("--refiner", required=True)
    ap.add_argument("--image", required=True, help="condition RGBA PNG (stage 1, and stage 2 unless --style-image)")
    ap.add_argument("--coarse-mesh", help="coarse mesh in the normalized frame")
    ap.add_argument("--coarse-latents", help=".npz with tokens (K, 3) and latents (K, C) from stage 1")
    ap.add_argument("--dit", help="stage-1 checkpoint (when no coarse mesh / latents are given)")
    ap.add_argument("--style-image", help="stage-2 image (training-free stylization)")
    ap.add_argument("--tokens", type=int, default=1024, help="stage-2 anchors (may exceed the training count)")
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--steps", type=int, default=25)
    ap.add_argument("--guidance", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    vae, _ = load_model(a.vae)
    refiner, rcfg = load_model(a.refiner)
    dit = load_model(a.dit)[0] if a.dit else None
    size = rcfg.image.size
    image = load_image(a.image, size)
    style = load_image(a.style_image, size) if a.style_image else None
    cm = trimesh.load(a.coarse_mesh, force="mesh") if a.coarse_mesh else None
    coarse = None
    if a.coarse_latents:
        z = np.load(a.coarse_latents)
        coarse = (torch.from_numpy(z["tokens"]).float()[None], torch.from_numpy(z["latents"]).float()[None])
    res = generate(vae, refiner, image, cm, dit, coarse, style, a.tokens, a.res, a.steps, a.guidance, a.seed)
    res["mesh"].export(a.out)
    m = res["mesh"]
    print(json.dumps({"out": a.out, "faces": len(m.faces), "watertight": bool(m.is_watertight),
                      "volume": float(m.volume), "tokens": len(res["token_idx"])}))


if __name__ == "__main__":
    main()
