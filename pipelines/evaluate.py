"""VAE reconstruction quality on shards: volume IoU of inside-occupancy.

For every row: encode its surface (the data config's point count, half uniform, half
curvature) at ``n_tokens`` voxel anchors, decode at the row's ``space`` SDF samples
(uniform in [-1.05, 1.05]^3, so the IoU is a Monte-Carlo estimate of the volume IoU of a
dense grid) and compare ``pred > 0`` (inside) with the stored ``sdf < 0``.

``--latents`` picks what is decoded: ``mean`` (default; what the ONNX filter decodes), ``sample``
(a posterior sample) or ``noise`` (``sigma * eps`` alone, no shape information). ``noise`` scoring
like ``sample`` means the decoder ignores its latents (it rebuilds the shape from the anchors).

    python -m pipelines.evaluate --vae runs/vae/last.pt --data runs/toy/heldout --tokens 256
"""

import argparse
import json

import numpy as np
import torch

from schemas import io as schemas_io

from pipelines import voxel
from pipelines.checkpoint import load_model
from pipelines.data import GEOMETRY_COLUMNS, iter_rows, sample_surface, sample_token_points


def iou(pred_inside: np.ndarray, true_inside: np.ndarray) -> float:
    union = np.logical_or(pred_inside, true_inside).sum()
    return float(np.logical_and(pred_inside, true_inside).sum() / union) if union else 1.0


LATENTS = ("mean", "sample", "noise")


@torch.no_grad()
def row_iou(vae, row: dict, n_surface: int, n_tokens: int, seed: int = 0, chunk: int = 16384,
            latents: str = "mean") -> float:
    """Volume IoU of one samples row reconstructed by ``vae`` from ``latents`` (see :data:`LATENTS`)."""
    rng = np.random.default_rng(seed)
    arrs = schemas_io.row_arrays(row)
    surf = sample_surface(arrs["surface_points"], arrs["surface_normals"], row["n_surface_uniform"], n_surface, rng)
    tp = torch.from_numpy(sample_token_points(arrs["surface_points"], arrs["surface_normals"],
                                              row["n_surface_uniform"], n_tokens, rng))[None]
    tokens = voxel.snap_to_centres(tp[..., :3])
    mean, logvar = vae.encode(torch.from_numpy(surf)[None], tp)
    if latents not in LATENTS:
        raise ValueError(f"latents={latents!r}; choose one of {LATENTS}")
    eps = torch.randn(mean.shape, generator=torch.Generator().manual_seed(seed)) * (0.5 * logvar).exp()
    z = {"mean": mean, "sample": mean + eps, "noise": eps}[latents]
    q = torch.from_numpy(arrs["sdf_space_points"].copy())[None]
    pred = vae.decode(z, tokens, q, chunk=chunk)[0].numpy()
    return iou(pred > 0, arrs["sdf_space_values"] < 0)


def evaluate_vae(vae, data: str, n_surface: int, n_tokens: int, max_rows: int | None = None,
                 latents: str = "mean") -> dict:
    """Per-row and mean IoU over the shards of ``data``."""
    per_row = {}
    for k, row in enumerate(iter_rows(data, GEOMETRY_COLUMNS)):
        if max_rows is not None and k >= max_rows:
            break
        per_row[row["uid"]] = row_iou(vae, row, n_surface, n_tokens, seed=k, latents=latents)
    vals = np.array(list(per_row.values()))
    return {"mean_iou": float(vals.mean()), "min_iou": float(vals.min()), "n": len(vals), "per_row": per_row}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vae", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--tokens", type=int, default=256)
    ap.add_argument("--surface", type=int, default=0, help="surface points (default: the checkpoint's data config)")
    ap.add_argument("--max-rows", type=int)
    ap.add_argument("--latents", choices=LATENTS, default="mean", help="what to decode (default: the posterior mean)")
    ap.add_argument("--per-row", action="store_true")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    vae, cfg = load_model(a.vae)
    res = evaluate_vae(vae, a.data, a.surface or cfg.data.n_surface, a.tokens, a.max_rows, a.latents)
    if not a.per_row:
        res.pop("per_row")
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
