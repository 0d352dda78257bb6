"""Export a trained ShapeVAE to the ONNX pair the curation VAE filter runs (onnxruntime).

``vae_encoder.onnx``
    input  ``surface``  float32 (B, N, 7): xyz (normalized frame), unit outward normal,
           curvature flag (0 = area-uniform row, 1 = curvature-weighted row).
    output ``latents``  float32 (B, K, 3 + C): per token, its anchor (3, the centre of the
           128^3 voxel holding the point) then the posterior MEAN (C). K = min(N, n_tokens).
    Anchors are chosen in the graph, deterministically and without FPS: the FIRST
    ``n_tokens`` rows of ``surface``, snapped to their voxel centres. Put an area-uniform
    random subset first (a shard's uniform rows are i.i.d., so its first rows will do).
``vae_decoder.onnx``
    inputs ``latents`` float32 (B, K, 3 + C) (the encoder's output), ``queries`` float32 (B, M, 3).
    output ``sdf`` float32 (B, M): signed distance in NORMALIZED-FRAME UNITS, NEGATIVE INSIDE,
           truncated: the model learns clip(sdf, +-0.01), so values saturate at +-0.01 (TSDF)
           more than ~0.01 from the surface; the graph clamps to [-0.01, 0.01].
Dynamic axes: B, N (encoder), K, M (decoder). Opset 17.

    python -m pipelines.export_onnx --vae runs/vae/last.pt --out curation/models --tokens 512
"""

import argparse
import json
from pathlib import Path

import torch
from torch import nn

from schemas.version import SCHEMA_VERSION

from pipelines import voxel
from pipelines.checkpoint import load_model

FORMAT = "pipelines-vae-onnx-1"


class EncoderGraph(nn.Module):
    def __init__(self, vae, n_tokens: int):
        super().__init__()
        self.vae, self.n_tokens = vae.eval(), n_tokens

    def forward(self, surface: torch.Tensor) -> torch.Tensor:
        rows = surface[:, : self.n_tokens]                                   # (B, K, 7) token rows
        tokens = voxel.snap_to_centres(rows[..., :3])                        # (B, K, 3) anchors
        mean, _ = self.vae.encode(surface, rows, tokens)                     # (B, K, C)
        return torch.cat([tokens, mean], dim=-1)


class DecoderGraph(nn.Module):
    def __init__(self, vae, truncation: float):
        super().__init__()
        self.vae, self.truncation = vae.eval(), truncation

    def forward(self, latents: torch.Tensor, queries: torch.Tensor) -> torch.Tensor:
        pred = self.vae.decode(latents[..., 3:], latents[..., :3], queries)   # positive inside, [-1, 1]
        return torch.clamp(-pred * self.truncation, -self.truncation, self.truncation)


def export(vae, out: str | Path, n_tokens: int, truncation: float, meta: dict | None = None) -> dict:
    """Write ``vae_encoder.onnx``, ``vae_decoder.onnx`` and ``vae.json`` into ``out``; returns the json dict."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    c = vae.cfg.latent_dim
    surface = torch.randn(1, max(2 * n_tokens, 64), 7)
    latents = torch.randn(1, n_tokens, 3 + c)
    queries = torch.rand(1, 100, 3) * 2 - 1
    kw = dict(opset_version=17, dynamo=False, do_constant_folding=True)
    with torch.no_grad():
        torch.onnx.export(EncoderGraph(vae, n_tokens), (surface,), out / "vae_encoder.onnx", input_names=["surface"],
                          output_names=["latents"], dynamic_axes={"surface": {0: "B", 1: "N"}, "latents": {0: "B", 1: "K"}},
                          **kw)
        torch.onnx.export(DecoderGraph(vae, truncation), (latents, queries), out / "vae_decoder.onnx",
                          input_names=["latents", "queries"], output_names=["sdf"],
                          dynamic_axes={"latents": {0: "B", 1: "K"}, "queries": {0: "B", 1: "M"}, "sdf": {0: "B", 1: "M"}},
                          **kw)
    info = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "encoder": "vae_encoder.onnx",
            "decoder": "vae_decoder.onnx", "n_tokens": n_tokens, "latent_dim": c, "latents_channels": 3 + c,
            "anchor_grid": voxel.RES, "surface_channels": ["x", "y", "z", "nx", "ny", "nz", "curvature_flag"],
            "anchors": f"first min(N, {n_tokens}) rows of surface, snapped to 128^3 voxel centres: put uniform rows first",
            "sdf_sign": "negative inside", "sdf_unit": "normalized-frame units", "truncation": truncation,
            "sdf_range": [-truncation, truncation], "vae_config": vae.cfg.__dict__, **(meta or {})}
    (out / "vae.json").write_text(json.dumps(info, indent=1) + "\n")
    return info


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vae", required=True, help="ShapeVAE checkpoint (EMA weights are exported)")
    ap.add_argument("--out", default="curation/models")
    ap.add_argument("--tokens", type=int, default=512)
    ap.add_argument("--meta", help="JSON file merged into vae.json (training command, data, figures)")
    a = ap.parse_args(argv)
    vae, cfg = load_model(a.vae)
    meta = json.loads(Path(a.meta).read_text()) if a.meta else {}
    meta.setdefault("recommended_surface_points", cfg.data.n_surface)
    info = export(vae, a.out, a.tokens, cfg.data.truncation, meta)
    print(json.dumps({k: info[k] for k in ("encoder", "decoder", "n_tokens", "latent_dim", "truncation")}))


if __name__ == "__main__":
    main()
