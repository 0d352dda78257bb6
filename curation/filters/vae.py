"""VAE reconstruction test (onnxruntime): encode the object's surface, decode an SDF, compare.

An object the generator's shape VAE cannot reconstruct is a poor training sample: its
reconstruction falls apart (``filter.vae.fragmented``) or lands far from the input
(``filter.vae.far``). The ONNX pair's signature (also in ``docs/vae-onnx.md``):

- ``vae_encoder.onnx``: input ``surface`` float32 (B, N, 7): xyz in the normalized frame,
  unit normal, 0/1 curvature-sample flag. Output ``latents`` (any float32 shape, B first).
  Optionally also ``mean`` and ``logvar`` of the posterior: then ``sample_latent=True``
  decodes ``mean + exp(logvar / 2) * eps`` (eps seeded), False decodes ``mean``; with
  ``latents`` alone the encoder's output is decoded and ``sample_latent=True`` is a
  configuration error. A fixed N in the input's shape wins over ``n_points``; ``n_points`` 0
  takes ``recommended_surface_points`` from a ``vae.json`` beside the encoder (as
  ``pipelines/export_onnx.py`` writes it), else 8192. The rows are a seeded random subset,
  uniform rows (flag 0) first: an encoder may take its token anchors from the first rows.
- ``vae_decoder.onnx``: inputs ``latents`` (as the encoder gives them) and ``queries``
  float32 (B, M, 3), normalized frame; output ``sdf`` float32 (B, M), negative inside.

``score`` decodes the SDF on a ``grid_resolution``^3 grid over [-1, 1]^3, extracts the
zero level set with marching cubes and measures: components of the decoded inside (vs the
input's, from Open3D's inside test of the watertight input on the same grid), Chamfer-L1
between surface samples of both, and the volume IoU on the grid. The input is the
watertight mesh in the normalized frame.
"""

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import scipy.ndimage

from curation import constants as C
from curation.errors import ConfigError, Reject
from curation.geometry import distance
from curation.geometry.metrics import chamfer_fscore
from curation.sampling.sample import sample_surface as _sample_surface

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
DEFAULT_POINTS = 8192          # encoder rows when neither the config, the graph nor vae.json says


@dataclasses.dataclass(frozen=True)
class VaeFilterConfig:
    enabled: bool = True
    score_only: bool = True              # record the scores, never reject (calibration)
    encoder_path: str = ""               # "" = curation/models/vae_encoder.onnx (shipped)
    decoder_path: str = ""               # "" = curation/models/vae_decoder.onnx (shipped)
    n_points: int = 0                    # surface rows given to the encoder; 0 = vae.json's recommended_surface_points, else 8192
    sample_latent: bool = False          # decode a posterior sample instead of the mean (needs mean/logvar outputs)
    grid_resolution: int = 32            # decoded SDF grid points per axis over [-1, 1] (32: ~1.7 CPU-s a budgeted
                                         # object with the shipped VAE, 64: ~9.5 s, same IoU / Chamfer to 0.01; bench_funnel)
    query_batch: int = 65536             # decoder queries per call
    coarse_to_fine: bool = True          # decode a half-resolution grid first, refine near the surface only
    n_eval_points: int = 20000           # surface samples per side for the Chamfer distance
    component_min_frac: float = 0.01     # inside components below this fraction of the largest are ignored
    max_extra_components: int = 2        # decoded components beyond the input's above this -> fragmented
    max_chamfer: float = 0.12            # Chamfer-L1 above this (normalized units) -> far (shipped tiny VAE)
    min_iou: float = 0.3                 # volume IoU below this -> far (shipped tiny VAE)
    threads: int = 1                     # onnxruntime intra-op threads
    seed: int = 0                        # run-level salt of the surface subset / posterior draw, mixed with the object id


def _model_path(path: str, default: str) -> str:
    p = path or str(MODELS_DIR / default)
    if not os.path.isfile(p):
        raise ConfigError(f"VAE model {p!r} does not exist: set vae.encoder_path / vae.decoder_path to an ONNX "
                          f"pair (see docs/vae-onnx.md) or disable the gate with vae.enabled=false")
    return p


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """(n, 7) float32 area-weighted surface samples (``curation.sampling.sample.sample_surface``): xyz,
    unit face normal, curvature flag 0 (the encoder's input layout)."""
    pts, normals, _ = _sample_surface(vertices, faces, n, seed)
    return np.concatenate([pts, normals, np.zeros((n, 1))], 1).astype(np.float32)


def grid_points(resolution: int) -> np.ndarray:
    """(R^3, 3) float32 grid over [-VAE_GRID_BOUND, VAE_GRID_BOUND]^3, C order (x slowest)."""
    ax = np.linspace(-C.VAE_GRID_BOUND, C.VAE_GRID_BOUND, resolution, dtype=np.float32)
    return np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)


def _components(inside: np.ndarray, min_frac: float) -> int:
    labels, n = scipy.ndimage.label(inside, structure=np.ones((3, 3, 3), bool))
    if n == 0:
        return 0
    sizes = np.bincount(labels.ravel())[1:]
    return int((sizes >= min_frac * sizes.max()).sum())


def _inside_input(vertices, faces, points) -> np.ndarray:
    return distance.inside(points, vertices, faces, n_threads=1)


class VaeFilter:
    """The VAE reconstruction gate: ``setup()`` loads the sessions, ``score`` measures, ``decide`` judges."""

    def __init__(self, cfg: VaeFilterConfig):
        self.cfg = cfg
        self._enc = self._dec = None

    def setup(self) -> None:
        """Open the onnxruntime sessions and check their signature. Raises ConfigError."""
        import onnxruntime as ort
        opts = ort.SessionOptions()
        opts.intra_op_num_threads, opts.inter_op_num_threads = self.cfg.threads, 1
        # no memory arena: it keeps the peak of a grid decode (2.9 GB with the shipped VAE) for the worker's life,
        # and the sample stage after it in the same worker then crossed the 8 GB limit on a plain glb duck; the
        # score is about 10% slower without it (duck repaired at 1024: 17.1 -> 19.0 s, medians of two runs; an
        # arena shrunk after every run costs the same)
        opts.enable_cpu_mem_arena = False
        enc = ort.InferenceSession(_model_path(self.cfg.encoder_path, "vae_encoder.onnx"), opts,
                                   providers=["CPUExecutionProvider"])
        dec = ort.InferenceSession(_model_path(self.cfg.decoder_path, "vae_decoder.onnx"), opts,
                                   providers=["CPUExecutionProvider"])
        self._check_signature(enc, dec)
        self._enc, self._dec = enc, dec

    def _check_signature(self, enc, dec) -> None:
        ins = [i.name for i in enc.get_inputs()]
        self._enc_outputs = [o.name for o in enc.get_outputs()]
        if ins != ["surface"] or "latents" not in self._enc_outputs:
            raise ConfigError(f"vae encoder must take 'surface' and give 'latents' (docs/vae-onnx.md); "
                              f"it takes {ins} and gives {self._enc_outputs}")
        if sorted(i.name for i in dec.get_inputs()) != ["latents", "queries"] or \
                [o.name for o in dec.get_outputs()][:1] != ["sdf"]:
            raise ConfigError("vae decoder must take 'latents' and 'queries' and give 'sdf' (docs/vae-onnx.md)")
        if self.cfg.sample_latent and not {"mean", "logvar"} <= set(self._enc_outputs):
            raise ConfigError("vae.sample_latent=true needs an encoder with 'mean' and 'logvar' outputs; "
                              f"this one gives {self._enc_outputs}: set vae.sample_latent=false")
        n = enc.get_inputs()[0].shape[1]
        self._n_points = n if isinstance(n, int) and n > 0 else (self.cfg.n_points or self._recommended_points())

    def _recommended_points(self) -> int:
        meta = Path(_model_path(self.cfg.encoder_path, "vae_encoder.onnx")).with_name("vae.json")
        try:
            return int(json.loads(meta.read_text()).get("recommended_surface_points", DEFAULT_POINTS))
        except (OSError, ValueError, TypeError):
            return DEFAULT_POINTS

    # --- encode / decode ---------------------------------------------------------

    def encode(self, surface: np.ndarray, seed: int = 0) -> np.ndarray:
        """Latents (1, ...) float32 of one object's surface samples (N, 7) float32."""
        rng = np.random.default_rng(seed)
        n = self._n_points
        idx = rng.choice(len(surface), size=n, replace=len(surface) < n)
        idx = idx[np.argsort(surface[idx, 6] > 0.5, kind="stable")]   # uniform rows first (token anchors)
        out = dict(zip(self._enc_outputs, self._enc.run(None, {"surface": surface[idx][None].astype(np.float32)})))
        if self.cfg.sample_latent:
            eps = rng.standard_normal(out["mean"].shape).astype(np.float32)
            return out["mean"] + np.exp(0.5 * out["logvar"]) * eps
        return out["mean"] if "mean" in out else out["latents"]

    def _query(self, latents: np.ndarray, q: np.ndarray) -> np.ndarray:
        sdf = np.empty(len(q), np.float32)
        for i in range(0, len(q), self.cfg.query_batch):
            chunk = q[i:i + self.cfg.query_batch][None]
            sdf[i:i + len(chunk[0])] = self._dec.run(["sdf"], {"latents": latents, "queries": chunk})[0][0]
        return sdf

    def decode_grid(self, latents: np.ndarray) -> np.ndarray:
        """SDF (R, R, R) float32 on ``grid_points(R)``; negative inside.

        With ``coarse_to_fine`` the decoder runs on a grid of half the resolution first;
        fine points are decoded only where the trilinear upsampling of it is near the surface
        (within two coarse steps, or not saturated for a truncated SDF), dilated by one
        point; elsewhere the upsampled value is kept. Features thinner than the coarse step
        that no coarse point comes near can be missed.
        """
        r = self.cfg.grid_resolution
        if not self.cfg.coarse_to_fine or r < 16:
            return self._query(latents, grid_points(r)).reshape(r, r, r)
        rc = r // 2
        coarse = self._query(latents, grid_points(rc)).reshape(rc, rc, rc)
        idx = np.linspace(0.0, rc - 1.0, r)                           # fine points in coarse index units
        up = scipy.ndimage.map_coordinates(coarse, np.stack(np.meshgrid(idx, idx, idx, indexing="ij")).reshape(3, -1),
                                           order=1, mode="nearest").reshape(r, r, r)
        band = min(2.0 * 2.0 * C.VAE_GRID_BOUND / (rc - 1), 0.999 * float(np.abs(coarse).max()))
        near = scipy.ndimage.binary_dilation(np.abs(up) < band, np.ones((3, 3, 3), bool))
        fine = up.ravel().copy()
        sel = np.flatnonzero(near.ravel())
        if rc ** 3 + len(sel) >= r ** 3:                              # no gain (an unsaturated, busy field)
            sel = np.arange(r ** 3)
        fine[sel] = self._query(latents, grid_points(r)[sel])
        self.last_queries = int(rc ** 3 + len(sel))
        return fine.reshape(r, r, r)

    # --- score / decide ---------------------------------------------------------------

    def score(self, vertices: np.ndarray, faces: np.ndarray, surface: np.ndarray | None = None,
              seed: int = 0) -> dict:
        """Reconstruct and measure one object; plain numbers.

        vertices (n, 3) / faces (m, 3): the watertight mesh, normalized frame. surface: (N, 7)
        float32 samples (xyz, normal, curvature flag) or None to sample the faces here.
        Keys: vae_components, vae_input_components, vae_chamfer, vae_iou, vae_inside_frac.
        """
        if self._enc is None:
            self.setup()
        if surface is None:
            surface = sample_surface(vertices, faces, max(self._n_points, self.cfg.n_eval_points), seed)
        sdf = self.decode_grid(self.encode(surface, seed))
        inside = sdf < 0
        r = self.cfg.grid_resolution
        ref = _inside_input(vertices, faces, grid_points(r)).reshape(r, r, r)
        union = (inside | ref).sum()
        out = {"vae_components": _components(inside, self.cfg.component_min_frac),
               "vae_input_components": _components(ref, self.cfg.component_min_frac),
               "vae_iou": float((inside & ref).sum() / union) if union else 0.0,
               "vae_inside_frac": float(inside.mean())}
        out["vae_chamfer"] = self._chamfer(sdf, surface[:, :3], seed)
        return out

    def _chamfer(self, sdf: np.ndarray, ref_points: np.ndarray, seed: int) -> float:
        from skimage.measure import marching_cubes
        if not (sdf.min() < 0 < sdf.max()):
            return float("inf")
        r = self.cfg.grid_resolution
        step = 2.0 * C.VAE_GRID_BOUND / (r - 1)
        verts, faces, _, _ = marching_cubes(sdf, level=0.0, spacing=(step, step, step))
        recon = sample_surface(verts - C.VAE_GRID_BOUND, faces, self.cfg.n_eval_points, seed)[:, :3]
        rng = np.random.default_rng(seed)
        ref = ref_points[rng.choice(len(ref_points), size=min(len(ref_points), self.cfg.n_eval_points), replace=False)]
        return chamfer_fscore(recon, ref, taus=())["chamfer_l1"]

    def decide(self, scores: dict) -> Reject | None:
        """``filter.vae.fragmented`` or ``filter.vae.far`` (Chamfer or IoU); None when fine.

        The verdict is the same in score-only mode: keeping the object (and recording the verdict as
        ``vae.would_reject``) is the stage's business.
        """
        cfg = self.cfg
        extra = scores["vae_components"] - max(scores["vae_input_components"], 1)
        if extra > cfg.max_extra_components:
            return Reject("filter.vae.fragmented", f"{scores['vae_components']} decoded components vs "
                          f"{scores['vae_input_components']} in the input", metrics=scores)
        if not scores["vae_chamfer"] <= cfg.max_chamfer or scores["vae_iou"] < cfg.min_iou:
            return Reject("filter.vae.far", f"Chamfer-L1 {scores['vae_chamfer']:.4g} (max {cfg.max_chamfer}), "
                          f"IoU {scores['vae_iou']:.3f} (min {cfg.min_iou})", metrics=scores)
        return None
