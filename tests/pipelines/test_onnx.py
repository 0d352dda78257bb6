"""ONNX export of the VAE: onnxruntime matches torch within 1e-4; the shipped pair follows the signature."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from pipelines.config import get_preset
from pipelines.export_onnx import DecoderGraph, EncoderGraph, export
from pipelines.models.vae import ShapeVAE

ort = pytest.importorskip("onnxruntime")
MODELS = Path(__file__).resolve().parents[2] / "curation" / "models"


def _inputs(rng, b, n, m):
    d = rng.normal(size=(b, n, 3))
    nrm = d / np.linalg.norm(d, axis=2, keepdims=True)
    flag = (np.arange(n) >= n // 2).astype(np.float32)[None, :, None].repeat(b, 0)
    surface = np.concatenate([0.6 * nrm, nrm, flag], axis=2).astype(np.float32)
    return surface, rng.uniform(-1, 1, size=(b, m, 3)).astype(np.float32)


def test_onnx_matches_torch_with_dynamic_axes(tmp_path):
    torch.manual_seed(0)
    vae = ShapeVAE(get_preset("tiny-vae").vae).eval()
    info = export(vae, tmp_path, n_tokens=48, truncation=0.01)
    enc = ort.InferenceSession(str(tmp_path / "vae_encoder.onnx"), providers=["CPUExecutionProvider"])
    dec = ort.InferenceSession(str(tmp_path / "vae_decoder.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in enc.get_inputs()] == ["surface"] and [o.name for o in enc.get_outputs()] == ["latents"]
    assert [i.name for i in dec.get_inputs()] == ["latents", "queries"] and [o.name for o in dec.get_outputs()] == ["sdf"]
    rng = np.random.default_rng(0)
    for b, n, m in ((1, 200, 37), (3, 96, 500), (2, 30, 5)):        # n = 30 < n_tokens: K = 30
        surface, queries = _inputs(rng, b, n, m)
        lat = enc.run(None, {"surface": surface})[0]
        sdf = dec.run(None, {"latents": lat, "queries": queries})[0]
        with torch.no_grad():
            lat_t = EncoderGraph(vae, 48)(torch.from_numpy(surface))
            sdf_t = DecoderGraph(vae, 0.01)(lat_t, torch.from_numpy(queries))
        assert lat.shape == (b, min(n, 48), 3 + info["latent_dim"]) and sdf.shape == (b, m)
        np.testing.assert_allclose(lat, lat_t.numpy(), atol=1e-4)
        np.testing.assert_allclose(sdf, sdf_t.numpy(), atol=1e-4)
        assert np.abs(sdf).max() <= 0.01 + 1e-7


def test_shipped_vae_pair():
    if not (MODELS / "vae.json").exists():
        pytest.skip("no shipped VAE in curation/models")
    info = json.loads((MODELS / "vae.json").read_text())
    assert info["sdf_sign"] == "negative inside" and info["truncation"] > 0
    size = sum((MODELS / f).stat().st_size for f in (info["encoder"], info["decoder"]))
    assert size < 5 * 2**20
    enc = ort.InferenceSession(str(MODELS / info["encoder"]), providers=["CPUExecutionProvider"])
    dec = ort.InferenceSession(str(MODELS / info["decoder"]), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    surface, _ = _inputs(rng, 1, 2048, 0)                          # sphere of radius 0.6
    lat = enc.run(None, {"surface": surface})[0]
    queries = np.array([[[0.0, 0.0, 0.0], [0.95, 0.95, 0.95]]], np.float32)
    sdf = dec.run(None, {"latents": lat, "queries": queries})[0]
    assert sdf[0, 0] < 0 < sdf[0, 1]                                # centre inside, corner outside
