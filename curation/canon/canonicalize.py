"""Pose canonicalization to +Y up, +Z front (the Hunyuan3D / UltraShape convention).

Input: a mesh in the normalized frame (bbox centre at the origin, fits [-1, 1]). Output: a proper
rotation ``R`` (3, 3) float64, det +1, with ``v_canonical = v @ R.T`` (so ``R[1]`` is the input-frame
direction that becomes +Y up and ``R[2]`` the one that becomes +Z front), a confidence in [0, 1] and
a metrics dict of scalars.

Every method first proposes candidate frames ``F_m`` (``features.candidate_frames``: with ``file_axes``
the input's own axes (most misposed files are off by a quarter turn), the object's Manhattan-aligned axes for
man-made shapes, its principal axes, and one frame per large convex-hull plane, whose inward normal is the up of
the object resting on it), scores all options ``(m, k)``: the 24
axis-aligned rotations ``G_k`` of each frame, and returns ``R = G_k @ F_m`` of the best, finally snapping
up onto a convex-hull support plane when one is within CANON_SNAP_MAX_DEG (the resting plane), or else onto
a flat or shallow base modelled at the bottom (a trunk's foot, a figure's soles; ``snap_up``).

- ``geometric``: hand-made features per candidate up (support polygon area, centre-of-mass margin inside it
  and height, flat area at the bottom and top, reflection symmetry of the other axes, ...) and per
  candidate front (bilateral symmetry of the side axis, mass offsets along the front), each scored by a
  linear model whose weights were fitted on procedural shapes (``curation/canon/training/fit_geometric.py``;
  weights in ``curation/constants.py``). Works without any model file.
- ``learned``: an ONNX model (``pipelines/canon``: a kernel-point field of 1024 frame points and, when its JSON
  says ``normals``, their squared normal components, scored by an MLP under each of the 24 rotations, so its
  logits are rotation-equivariant) gives logits (M, 24), averaged over ``learned_subsets`` disjoint point
  subsets of the samples (and over the members of a model set, ``model_files``) and, with ``learned_mirror``
  (default), over each frame's mirror image x -> -x: its option k is the original's option ``MIRROR_PERM[k]``
  (the mirror image of an object has its up and front; the model is equivariant under turns, not mirrors, so
  the two are two looks at the object). The shipped one (model F) was trained on procedural shapes and 799
  real Sweet Home 3D meshes.
- ``ensemble`` (the default): ``w_g`` x the geometric plus ``w_l`` x the learned log-distribution over all
  options (a weighted product of experts; the weights come from the model JSON, fitted on held-out real meshes by
  ``curation/canon/training/fit_ensemble.py``, or from ``ensemble_weights``); with ``ensemble_front: learned`` the front
  among the options sharing the chosen up follows the learned term alone.

With ``rest_prior`` (default) every method adds a physical prior from the object's gravity rest poses
(``stability.rest_poses``, a quasi-static rolling test on the convex hull): for ``geometric`` (and a
model JSON without ``cue_weights``) an up that is no rest pose's up gets log CANON_REST_FLOOR; ``learned`` and
``ensemble`` add ``stability.rest_cues`` (stable, log basin probability, relative centre-of-mass height)
weighed by the model's ``cue_weights``, which were trained with it. Candidate frames include the most
probable rest poses. A sheet (zero thickness: a ground plane, a decal) rests on a face, never on an edge (an up
along the sheet gets log CANON_SHEET_FLOOR), and, when its faces wind consistently, on its back: the side its
faces face is up. With ``open_base`` (default) every method also reads the mesh's acquisition holes
(``stability.open_holes``: ragged holes of a single-surface mesh, which a scanner leaves on the side the
object stood on): an up under which such holes cover the bottom gets up to ln 1000 (``open_base``; a closed
or modelled mesh has none, so nothing changes for it). With ``origin_base`` (default) and the file's own origin
given (the stage passes it), an up that puts that origin at the middle of the object's base, where modelling tools
and game engines put the pivot, gets CANON_ORIGIN_WEIGHT (``features.origin_base``).

Confidence is the probability of the chosen *up* axis (front is less certain by nature: a table's
front is ambiguous); the front's conditional probability is in ``metrics["front_confidence"]``.
"""

import dataclasses
import functools
import json
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, cKDTree
from scipy.special import expit

from curation import constants as K
from curation.errors import ConfigError, Reject
from curation.canon import features as cf
from curation.canon import stability as cs

DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "models" / "canon.onnx"
DEFAULT_CALIBRATION = DEFAULT_MODEL.with_name("canon_calibration.json")
CALIBRATION_FORMAT = "canon-calibration-v1"
# a file format's conventional ups (in the order ties are broken) and the rotation each makes canonical: glTF is +Y up and
# +Z front by its specification; OBJ, PLY and OFF files come +Y up (Maya, Blender's default OBJ export, the Stanford
# scans) or +Z up (CAD tools, 3ds Max), STL mostly +Z up (printing, CAD); a +Z up file's front is -Y (Blender's)
CONVENTION_FRAMES = {"+y": np.eye(3), "+z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])}
FILE_CONVENTIONS = {"glb": ("+y",), "gltf": ("+y",), "obj": ("+y", "+z"), "ply": ("+y", "+z"), "off": ("+y", "+z"),
                    "stl": ("+z", "+y")}
# the geometric method's fitted linear scores, written by `python -m curation.canon.training.fit_geometric --write`
GEOMETRIC_WEIGHTS = DEFAULT_MODEL.with_name("canon_geometric.json")
GEOMETRIC_FORMAT = "canon-geometric-linear-v1"
GEOMETRIC_MLP_FORMAT = "canon-geometric-mlp-v1"    # the up score an MLP of cf.up_context (fit_geometric --mlp)
METHODS = ("geometric", "learned", "ensemble")
SET_FORMAT = "canon-model-set-v1"
_S = np.diag([-1.0, 1.0, 1.0])      # the mirror x -> -x (keeps up and front; any mirror is this one and a turn)
# option j of a frame is option MIRROR_PERM[j] of its mirror image (points S x): G_j = S G_k S turns the original into
# the mirror image of what G_k makes of the mirrored points, which has the same up and front (an involution)
_UNRESOLVED = object()                # Canonicalizer._calibration before its first calibration() call
MIRROR_PERM = np.array([int(np.argmax(np.einsum("kij,ij->k", cf.rotations_24(), _S @ g @ _S)))
                        for g in cf.rotations_24()])


@dataclasses.dataclass(frozen=True)
class CanonicalizeConfig:
    enabled: bool = False
    method: str = "ensemble"        # geometric | learned | ensemble (the best measured: see curation/canon/README.md)
    model_path: str = ""            # the learned method's model: an ONNX file (its JSON beside it) or a model-set JSON
                                    # (its members' logits averaged); "" = the shipped curation/models/canon.onnx
    geometry: str = "loaded"        # the funnel's stage scores the loaded mesh (before repair, same frame) or the
                                    # "repaired" one; the rotation turns both (held-out SH3D ensemble up / pose
                                    # 0.653 / 0.375 loaded, 0.628 / 0.339 repaired at 256)
    min_confidence: float = 0.5     # up-axis probability below this is low confidence
    on_low_confidence: str = "flag"  # flag (keep, mark) | reject (canonicalize.low_confidence)
    snap_up: bool = True            # refine up onto a convex-hull support plane, or a modelled base, near the chosen up
    learned_subsets: int = 4        # learned: mean logits over this many disjoint 1024-point subsets of the 4096
                                    # samples (held-out SH3D ensemble up / pose 0.631 / 0.336 with 1, 0.653 / 0.369 with 4;
                                    # above 4 the learned term alone gets more samples: 8 gave no better mean)
    learned_mirror: bool = True     # learned: also score the mirror image of each framed point set (x -> -x) and
                                    # average its logits, mapped back to the original's options (MIRROR_PERM): an
                                    # object's mirror image has the same up and front, the model is not mirror-blind
                                    # (ensemble up / pose, 3 sample seeds: SH3D held-out 0.652 / 0.352 vs 0.648 / 0.356
                                    # without, CGAL figures 0.762 / 0.778 vs 0.729 / 0.745; ~0.07 s more per call)
    file_axes: bool = True          # the input's own axes are a candidate frame too (quarter-turn misposes)
    rest_prior: bool = True         # penalize ups that are not a gravity rest pose (canon_stability.stable_prior)
    rest_com: str = "surface"       # the rest poses' centre of mass: "surface" (the samples' centroid) or "solid" (a closed,
                                    # consistently wound mesh's volume centroid, canon_stability.solid_centroid; else surface)
    open_base: bool = True          # a scan's ragged hole under an up (its blind side, where it stood) favours that up
                                    # (stability.open_holes / open_base; curation/canon/README.md)
    origin_base: bool = True        # the file's origin at the middle of the base under an up (where modelling tools and
                                    # game engines put the pivot) adds CANON_ORIGIN_WEIGHT to that up (features.origin_base)
    symmetry_front: bool = True     # front axis = perpendicular of the best mirror plane about up; sign from the scores
    ensemble_front: str = "learned"   # ensemble: the front from the learned model alone (geometric front cues are weak), or "combined"
    ensemble_weights: tuple[float, ...] = ()  # ensemble: (w_geometric, w_learned) of the two log-probabilities; () = the model
                                    # JSON's (fitted with it: curation.canon.training.fit_ensemble), else (1, 1)
    trust_file: bool = True         # the file format's own up (glTF +Y; OBJ / PLY / OFF / STL +Y or +Z) is evidence: the
                                    # file keeps its pose unless its calibrated probability of being upright is below
                                    # keep_file_min (see "Do no harm" in curation/canon/README.md)
    upright_prior: float = 0.5      # trust_file: the prior probability that a file's conventional axes are upright
    keep_file_min: float = -1.0     # trust_file: keep the conventional pose while its calibrated probability is >= this;
                                    # < 0 = the calibration's fitted keep_file_min (chosen on validation sets for >= 99%
                                    # of upright files kept)
    geometric_path: str = ""        # the geometric scores' weights (canon-geometric-linear-v1 or -mlp-v1 JSON); "" =
                                    # curation/models/canon_geometric.json (written by curation.canon.training.fit_geometric)
    calibration_path: str = ""      # the confidence calibration (canon-calibration-v1 JSON); "" = curation/models/
                                    # canon_calibration.json (written by curation.canon.training.protocol fit)


def make_canonicalizer(cfg: CanonicalizeConfig):
    """The canonicalizer object for ``cfg.method``; call ``setup()`` once, then ``obj(v, f, seed)``."""
    if cfg.method not in METHODS:
        raise ConfigError(f"canonicalize.method must be one of {METHODS}, got {cfg.method!r}")
    if cfg.ensemble_front not in ("combined", "learned"):
        raise ConfigError(f"canonicalize.ensemble_front must be 'combined' or 'learned', got {cfg.ensemble_front!r}")
    if cfg.geometry not in ("loaded", "repaired"):
        raise ConfigError(f"canonicalize.geometry must be 'loaded' or 'repaired', got {cfg.geometry!r}")
    if cfg.rest_com not in ("surface", "solid"):
        raise ConfigError(f"canonicalize.rest_com must be 'surface' or 'solid', got {cfg.rest_com!r}")
    if cfg.on_low_confidence not in ("flag", "reject"):
        raise ConfigError(f"canonicalize.on_low_confidence must be 'flag' or 'reject', got {cfg.on_low_confidence!r}")
    return Canonicalizer(cfg)


class Canonicalizer:
    """Callable ``(vertices (n, 3) float64, faces (m, 3) int64, seed) -> (R (3, 3), confidence, metrics)``."""

    def __init__(self, cfg: CanonicalizeConfig):
        self.cfg = cfg
        self._sessions: list = []
        self._meta: dict = {}
        self._calibration: dict | None | object = _UNRESOLVED

    def setup(self) -> None:
        """Read the geometric weights (geometric/ensemble) and load the ONNX sessions (learned/ensemble; a missing
        model file makes each call raise model_missing)."""
        if self.cfg.method != "learned":
            self.geometric_weights()      # a broken weights file fails here, before any object
        if self.cfg.method == "geometric" or self._sessions:
            return
        try:
            files, meta = model_files(self.cfg.model_path or DEFAULT_MODEL)
        except FileNotFoundError:
            return
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        opts.enable_cpu_mem_arena = False     # the worker's later stages get the memory back (see filters.vae)
        self._sessions = [ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"]) for p in files]
        self._meta = meta

    def __call__(self, vertices: np.ndarray, faces: np.ndarray, seed: int,
                 file_format: str = "", origin: np.ndarray | None = None) -> tuple[np.ndarray, float, dict]:
        """(R, confidence, metrics). With ``trust_file`` and a ``file_format`` of ``FILE_CONVENTIONS`` the file keeps
        its conventional pose (``CONVENTION_FRAMES``, no snap) unless the calibrated probability of that pose is
        below ``keep_file_min``; confidence is the calibrated probability that the returned up is right. ``origin``
        (3,): the file's own origin in the vertices' frame (read by ``origin_base``; None: unknown)."""
        a = self.analyse(vertices, faces, seed, origin)
        calib = self.calibration()
        metrics = a["metrics"]
        if calib is None:        # not fitted for this method and model: the model's answer and its own mass
            metrics.update(model_confidence=a["p_model"], file_up_probability=-1.0, kept_file_pose=False,
                           calibrated=False)
            return a["rotation"], float(a["p_model"]), metrics
        ups = FILE_CONVENTIONS.get(file_format.lower(), ()) if self.cfg.trust_file else ()
        keep_min = self.cfg.keep_file_min if self.cfg.keep_file_min >= 0 else float(calib["keep_file_min"])
        keep, conf, p_file = file_pose_decision({c: a["evidence"][c] for c in ups}, a["p_model"], calib,
                                                self.cfg.upright_prior, keep_min)
        metrics.update(model_confidence=a["p_model"], file_up_probability=p_file, kept_file_pose=keep is not None,
                       calibrated=True)
        if ups:
            metrics["convention"] = keep or "rotated"
        rot = CONVENTION_FRAMES[keep].copy() if keep else a["rotation"]
        return rot, conf, metrics

    def analyse(self, vertices: np.ndarray, faces: np.ndarray, seed: int, origin: np.ndarray | None = None) -> dict:
        """The model's own answer and the evidence the file-convention decision reads: ``rotation`` (3, 3, snapped,
        with its front), ``p_model`` (the probability mass of its up), ``evidence`` {"+y", "+z": {term: the logit
        of the probability mass that term gives the options whose up is within CANON_SAME_UP_DEG of that input
        axis}} for the terms ``EVIDENCE`` (``total`` is the method's own distribution; ``rest`` is the best rest
        term of those options, in log units; ``origin`` 1 when ``origin_base`` marks one of them, ``origin_away`` 1
        when it marks options but none of them), ``metrics``."""
        terms = self.score_terms(vertices, faces, seed, origin)
        front = terms["learned"] if self.cfg.method == "ensemble" and self.cfg.ensemble_front == "learned" else None
        logp = self.combine(terms)
        rot, p_model, metrics = _decide(logp, terms["frames"], terms["pts"], self.cfg, terms["metrics"], front,
                                        terms["nrm"])
        ups = option_rotations(terms["frames"]).reshape(-1, 3, 3)[:, 1]
        cos = np.cos(np.radians(K.CANON_SAME_UP_DEG))
        dists = {"total": logp, "learned": terms.get("learned"), "geometric": terms.get("geometric")}
        rest = np.broadcast_to(np.asarray(terms.get("rest", 0.0), float), logp.shape).ravel()
        cue = np.broadcast_to(np.asarray(terms.get("origin", 0.0), float), logp.shape).ravel() > 0
        evidence = {}
        for c, fr in CONVENTION_FRAMES.items():
            near = ups @ fr[1] > cos
            ev = {k: _mass_logit(d.ravel(), near) if d is not None else 0.0 for k, d in dists.items()}
            ev["rest"] = float(np.clip(rest[near].max(), -EVIDENCE_CLIP, EVIDENCE_CLIP)) if near.any() else -EVIDENCE_CLIP
            ev["origin"] = float(cue[near].any())
            ev["origin_away"] = float(cue.any() and not cue[near].any())
            evidence[c] = ev
        return {"rotation": rot, "p_model": p_model, "evidence": evidence, "metrics": metrics}

    def calibration(self) -> dict | None:
        """The calibration file's maps when it was fitted for these scores (its ``fitted_for`` equals
        ``fingerprint()``), else None: a calibration belongs to the scores it was fitted on. Resolved on the first
        call (the config is frozen), so objects do not pay for the comparison."""
        if self._calibration is _UNRESOLVED:
            calib = load_calibration(self.cfg.calibration_path or DEFAULT_CALIBRATION)
            self._calibration = calib if calib["fitted_for"] == self.fingerprint() else None
        return self._calibration

    def fingerprint(self) -> dict:
        """What this canonicalizer's scores depend on: {"method", "model_sha256" ('' for ``geometric``),
        "geometric_sha256" (``geometric_digest`` of its geometric weights; '' for ``learned``), "options": the scoring
        options of SCORING_OPTIONS, with the ensemble's resolved weights}."""
        sha = "" if self.cfg.method == "geometric" else _model_sha256(self.cfg.model_path or DEFAULT_MODEL)
        if sha and not self._meta and self.cfg.method == "ensemble":
            self._meta = model_files(self.cfg.model_path or DEFAULT_MODEL)[1]    # its JSON's ensemble weights
        opts = {k: getattr(self.cfg, k) for k in SCORING_OPTIONS}
        opts["ensemble_weights"] = list(self.ensemble_weights()) if self.cfg.method == "ensemble" else []
        geo = "" if self.cfg.method == "learned" else geometric_digest(*self.geometric_weights())
        return {"method": self.cfg.method, "model_sha256": sha, "geometric_sha256": geo, "options": opts}

    def geometric_weights(self) -> tuple[np.ndarray, np.ndarray]:
        """The geometric scores' (up, front) weights of ``cfg.geometric_path`` (the shipped file when "")."""
        return geometric_weights(Path(self.cfg.geometric_path) if self.cfg.geometric_path else GEOMETRIC_WEIGHTS)

    def score_terms(self, vertices: np.ndarray, faces: np.ndarray, seed: int, origin: np.ndarray | None = None) -> dict:
        """The per-option terms (M, 24) the method adds up: ``geometric`` / ``learned`` log-distributions over
        all options (those of the method), ``rest`` (the rest-pose prior / cues, with rest_prior), ``origin``
        (with origin_base and an ``origin``: CANON_ORIGIN_WEIGHT where ``features.origin_base`` marks), plus
        ``frames`` (M, 3, 3), ``pts`` (n, 3) the surface samples and ``metrics``."""
        if self.cfg.method != "geometric" and not self._sessions:
            self.setup()
            if not self._sessions:
                raise Reject("canonicalize.model_missing", str(self.cfg.model_path or DEFAULT_MODEL))
        # the learned subsets may ask for more samples than the CANON_SAMPLE_POINTS everything else reads
        n_all = K.CANON_SAMPLE_POINTS
        if self.cfg.method != "geometric":
            n_all = max(n_all, self.cfg.learned_subsets * K.CANON_NET_POINTS)
        pts_all, nrm_all = cf.sample_surface(np.asarray(vertices, float), np.asarray(faces, np.int64), n_all, seed)
        pts, nrm = pts_all[:K.CANON_SAMPLE_POINTS], nrm_all[:K.CANON_SAMPLE_POINTS]
        frames, finfo = cf.candidate_frames(pts, nrm, self.cfg.file_axes)
        framed = np.stack([cf.to_frame(pts, f) for f in frames])              # (M, n, 3)
        framed_nrm = nrm @ frames.transpose(0, 2, 1)                            # (M, n, 3) normals in each frame
        metrics: dict = {"method": self.cfg.method, "frame": finfo["frame"], "manhattan": finfo["manhattan"],
                         "n_frames": len(frames)}
        out = {"frames": frames, "pts": pts, "nrm": nrm, "metrics": metrics}
        if self.cfg.method in ("geometric", "ensemble"):
            w = self.geometric_weights()
            out["geometric"] = _log_softmax(np.stack([geometric_scores(p, n, w) for p, n in zip(framed, framed_nrm)]))
        if self.cfg.method in ("learned", "ensemble"):
            # the model also reads the normals (sign-free) when its JSON says so; disjoint subsets of the samples
            # go through it as one batch and their logits are averaged, and over the members of a model set
            if len(pts_all) > len(pts):
                framed = np.stack([cf.to_frame(pts_all, f) for f in frames])
                framed_nrm = nrm_all @ frames.transpose(0, 2, 1)
            x = np.concatenate([framed, framed_nrm], -1) if self._meta.get("normals") else framed
            s, n = max(1, min(self.cfg.learned_subsets, len(pts_all) // K.CANON_NET_POINTS)), K.CANON_NET_POINTS
            batch = np.concatenate([x[:, j * n:(j + 1) * n] for j in range(s)])   # (s M, n, C)
            if self.cfg.learned_mirror:    # the mirror images too, in the same batch (their squared normals are the same)
                batch = np.concatenate([batch, batch * np.where(np.arange(batch.shape[-1]) % 3 == 0, -1.0, 1.0)])
            logits = np.mean([learned_scores(m, batch) for m in self._sessions], 0)
            if self.cfg.learned_mirror:
                half = len(logits) // 2
                logits = 0.5 * (logits[:half] + logits[half:][:, MIRROR_PERM])
            logits = logits.reshape(s, len(frames), 24)
            out["learned"] = _log_softmax(logits.mean(0))
        ups = option_rotations(frames)[:, :, 1]                               # (M, 24, 3) each option's up
        if self.cfg.rest_prior:
            step = max(1, len(pts) // K.CANON_HULL_POINTS)
            com = cs.solid_centroid(vertices, faces) if self.cfg.rest_com == "solid" else None
            metrics["solid_com"] = com is not None
            down, prob, height = cs.rest_poses(pts[::step], pts.mean(0) if com is None else com, nrm[::step])
            weights = self._meta.get("cue_weights") if self.cfg.method != "geometric" else None
            if weights is not None:        # rest-pose cues weighed as the model was trained with them
                out["rest"] = cs.rest_cues(ups, down, prob, height) @ np.asarray(weights, float)
            else:
                out["rest"] = cs.stable_prior(ups, down)
            sheet = cs.sheet_normal(pts[::step]) is not None
            if sheet:                      # a sheet of zero thickness cannot stand on an edge: only its faces
                out["rest"] = out["rest"] + cs.stable_prior(ups, down, K.CANON_SHEET_FLOOR)
            metrics["rest_poses"], metrics["sheet"] = len(down), sheet
        if self.cfg.open_base:
            holes = cs.open_holes(vertices, faces)
            metrics["open_holes"] = len(holes)
            if holes:
                cover = np.repeat(cs.open_base(ups[:, ::4], holes, pts), 4, axis=1)   # 6 ups a frame, 4 fronts each
                out["rest"] = out.get("rest", 0.0) + K.CANON_OPEN_BASE_WEIGHT * np.minimum(
                    1.0, cover / K.CANON_OPEN_BASE_FULL)
                metrics["open_base"] = float(cover.max())
        if self.cfg.origin_base and origin is not None:
            cue = cf.origin_base(vertices, origin, frames)
            out["origin"] = K.CANON_ORIGIN_WEIGHT * cue
            metrics["origin_base"] = float(cue.any())
        return out

    def ensemble_weights(self) -> tuple[float, float]:
        w = self.cfg.ensemble_weights or self._meta.get("ensemble_weights") or (1.0, 1.0)
        if len(w) != 2:
            raise ConfigError(f"canonicalize.ensemble_weights must be two numbers, got {w!r}")
        return float(w[0]), float(w[1])

    def combine(self, terms: dict) -> np.ndarray:
        """Total log-score (M, 24) of the options: for ``ensemble`` the two methods' log-distributions weighed
        by ``ensemble_weights`` (a weighted product of experts), plus the rest and origin terms."""
        wg, wl = self.ensemble_weights() if self.cfg.method == "ensemble" else (1.0, 1.0)
        logp = np.zeros((len(terms["frames"]), 24))
        if "geometric" in terms:
            logp = logp + wg * terms["geometric"]
        if "learned" in terms:
            logp = logp + wl * terms["learned"]
        return logp + terms.get("rest", 0.0) + terms.get("origin", 0.0)


@functools.cache
def load_calibration(path) -> dict:
    """The ``canon-calibration-v1`` maps: {"file_up": {"features", "w", "b"}: a logistic model of the evidence
    (``b`` is prior-free: the fit's base rate was an offset), "model_up": {"a", "b"}: Platt scaling of the logit of
    the model's up mass, "keep_file_min", "fitted_for": {"method", "model_sha256", "geometric_sha256", "options"}}.
    Read once per path."""
    meta = _read_format_json(path, CALIBRATION_FORMAT, "the canonicalizer's calibration", ConfigError)
    fitted = meta.get("fitted_for")
    if not isinstance(fitted, dict) or set(fitted) != {"method", "model_sha256", "geometric_sha256", "options"}:
        raise ConfigError(f"{str(path)!r}: fitted_for must name the method, model_sha256, geometric_sha256 and "
                          f"options, got {fitted!r}")
    if not isinstance(meta.get("keep_file_min"), (int, float)) or not 0.0 <= meta["keep_file_min"] <= 1.0:
        raise ConfigError(f"{str(path)!r}: keep_file_min must be a number in [0, 1], got {meta.get('keep_file_min')!r}")
    m, fu = meta.get("model_up") or {}, meta.get("file_up") or {}
    if not all(isinstance(m.get(x), (int, float)) and np.isfinite(m[x]) for x in ("a", "b")):
        raise ConfigError(f"{str(path)!r}: model_up needs finite a and b, got {m!r}")
    feats, w = fu.get("features"), fu.get("w")
    numbers = isinstance(w, list) and all(isinstance(x, (int, float)) for x in w + [fu.get("b")])
    if (not isinstance(feats, list) or not set(feats) <= set(EVIDENCE) or not numbers or len(w) != len(feats)
            or not np.isfinite(np.asarray(w + [fu["b"]], float)).all()):
        raise ConfigError(f"{str(path)!r}: file_up needs features (of {EVIDENCE}), as many finite w and a finite b, "
                          f"got {fu!r}")
    return meta


EVIDENCE = ("total", "learned", "geometric", "rest", "origin", "origin_away")   # what analyse() measures per conventional up
# the options that change the scores a calibration was fitted on (besides the method, the model and the ensemble weights)
SCORING_OPTIONS = ("learned_subsets", "learned_mirror", "file_axes", "rest_prior", "rest_com", "open_base",
                   "origin_base", "snap_up", "symmetry_front", "ensemble_front")
EVIDENCE_CLIP = 40.0


def _mass_logit(logp: np.ndarray, mask: np.ndarray) -> float:
    """The logit of the probability mass of the masked entries of a log-score vector, clipped to +-EVIDENCE_CLIP."""
    if not mask.any():
        return -EVIDENCE_CLIP
    top = logp.max()
    tot = np.log(np.exp(logp - top).sum())
    a = np.log(np.exp(logp[mask] - top).sum()) - tot                  # log mass, <= 0
    b = np.log(max(np.exp(logp[~mask] - top).sum(), 1e-300)) - tot if (~mask).any() else -2 * EVIDENCE_CLIP
    return float(np.clip(a - b, -EVIDENCE_CLIP, EVIDENCE_CLIP))


@functools.cache
def _model_sha256(path) -> str:
    """sha256 of a model file (of a model set's JSON: its members are named there); '' when missing."""
    import hashlib

    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return ""


def _logit(p: float) -> float:
    p = min(max(float(p), 1e-6), 1.0 - 1e-6)
    return float(np.log(p / (1.0 - p)))


def _sigmoid(z: float) -> float:
    return float(1.0 / (1.0 + np.exp(-z)))


def file_pose_decision(evidence: dict, p_model: float, calib: dict, prior: float,
                       keep_min: float) -> tuple[str | None, float, float]:
    """Keep the file's conventional pose, or the model's? (kept up key or None, confidence, file probability).

    evidence {conventional up key: {term: value}} (``Canonicalizer.analyse``; empty: no convention, the model
    decides). Each conventional up's calibrated probability of being the true up is
    sigmoid(w . x + b + logit(prior / len(evidence))), x the calibration's ``file_up`` features of its evidence; the
    most probable one is kept when that probability is >= keep_min, and then it is the confidence. Otherwise the
    model's pose is returned with confidence sigmoid(a logit(p_model) + b) (``calib["model_up"]``). The file
    probability is -1 without a convention. The evaluation protocol (``curation.canon.training.protocol``) replays
    its rows through this same function."""
    m = calib["model_up"]
    model_conf = _sigmoid(m["a"] * _logit(p_model) + m["b"])
    if not evidence:
        return None, model_conf, -1.0
    fu, offset = calib["file_up"], _logit(prior / len(evidence))
    w = np.asarray(fu["w"], float)
    post = {c: _sigmoid(float(w @ [ev[k] for k in fu["features"]]) + fu["b"] + offset) for c, ev in evidence.items()}
    best = max(post, key=post.get)          # dicts keep the convention's order: ties go to its first up
    if post[best] >= keep_min:
        return best, post[best], post[best]
    return None, model_conf, post[best]


def option_rotations(frames: np.ndarray) -> np.ndarray:
    """All (M, 24, 3, 3) candidate canonicalizing rotations G_k @ F_m of frames (M, 3, 3)."""
    return np.einsum("kij,mjl->mkil", cf.rotations_24(), frames)


def _decide(logp: np.ndarray, frames: np.ndarray, pts: np.ndarray, cfg: CanonicalizeConfig, metrics: dict,
            front_logp: np.ndarray | None = None, nrm: np.ndarray | None = None):
    """Pick the most probable option of logp (M, 24); confidence = probability mass of options with that up.

    Then (cfg.snap_up) snap up onto a support plane or base (``snap_up``, repeated until it settles) and (cfg.symmetry_front) turn the front onto the
    bilateral-symmetry axis, keeping the sign the options' probabilities favour. With front_logp (M, 24) the
    front (option among those sharing the chosen up, and the sign) follows it instead of logp."""
    prob = np.exp(logp - logp.max()).ravel()
    prob /= prob.sum()
    rots = option_rotations(frames).reshape(-1, 3, 3)
    k = _choose(prob, rots)
    rot = rots[k]
    same_up = rots[:, 1] @ rot[1] > np.cos(np.radians(K.CANON_SAME_UP_DEG))
    p_up = float(prob[same_up].sum())
    p_front = prob
    if front_logp is not None:
        p_front = np.exp(front_logp - front_logp.max()).ravel()
        p_front = p_front / p_front.sum()
        kf = int(np.flatnonzero(same_up)[np.argmax(p_front[same_up])])
        front = _unit(rots[kf][2] - (rots[kf][2] @ rot[1]) * rot[1])          # its front, made normal to up
        rot = np.stack([np.cross(rot[1], front), rot[1], front])
    snap_deg, sym_res = 0.0, -1.0
    if cfg.snap_up:
        rot, snap_deg = snap_up(rot, pts, nrm, K.CANON_SNAP_ITERS)
    if cfg.symmetry_front:
        rot, sym_res = symmetric_front(rot, pts, rots[same_up], p_front[same_up])
    metrics.update({"up_confidence": p_up, "front_confidence": float(prob[k]) / max(p_up, 1e-12),
                    "snap_deg": snap_deg, "option": k, "symmetry_residual": sym_res})
    return rot, float(np.clip(p_up, 0.0, 1.0)), metrics


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


def _choose(prob: np.ndarray, rots: np.ndarray) -> int:
    """The most probable option (index into prob (q,) / rots (q, 3, 3))."""
    return int(np.argmax(prob))


def symmetric_front(rot: np.ndarray, pts: np.ndarray, rots: np.ndarray, prob: np.ndarray) -> tuple[np.ndarray, float]:
    """``rot`` (3, 3) with its front turned onto the normal-to-up axis of the best mirror plane about its up.

    pts (n, 3) input-frame samples; rots (q, 3, 3) / prob (q,) the scored options sharing rot's up: the front
    sign is the one whose half-space (cosine > CANON_FRONT_SIGN_COS) holds more of their probability (ties:
    the side of rot's own front). Returns (rotation, mirror residual in the points' units).
    """
    up = rot[1]
    side, res = cs.bilateral_side(pts[:: max(1, len(pts) // K.CANON_SYM_FRONT_POINTS)], up, K.CANON_SYM_FRONT_STEPS)
    f = np.cross(side, up)
    f /= np.linalg.norm(f)
    cos = rots[:, 2] @ f
    plus, minus = prob[cos > K.CANON_FRONT_SIGN_COS].sum(), prob[cos < -K.CANON_FRONT_SIGN_COS].sum()
    if plus < minus or (plus == minus and rot[2] @ f < 0):
        f = -f
    return np.stack([np.cross(up, f), up, f]), float(res)


def _log_softmax(s: np.ndarray) -> np.ndarray:
    """log-softmax over all entries of s (any shape)."""
    s = s - s.max()
    return s - np.log(np.exp(s).sum())


def geometric_scores(p: np.ndarray, nrm: np.ndarray, weights=None) -> np.ndarray:
    """Scores (24,) of the axis-aligned poses of one frame: p (n, 3) frame points, nrm (n, 3) frame normals;
    ``weights`` (up, front) as ``geometric_weights`` returns them (None: the shipped ones).

    Linear up score of the pose's up axis plus the log-probability of its front among the 4 for that up;
    comparable across frames (the caller normalizes over all frames and poses).
    """
    sub = p[:: max(1, len(p) // 2048)]
    sym = cf.symmetry_residuals(sub, cKDTree(sub))
    w_up, w_front = weights if weights is not None else geometric_weights()
    feats = cf.up_features(p, nrm, sym)
    up_s = w_up(feats) if isinstance(w_up, UpMLP) else feats @ w_up
    out = np.empty(24)
    eye = np.eye(3)
    for u in range(6):
        up = eye[u // 2] * (1 if u % 2 == 0 else -1)
        front_s = cf.front_features(p, up, sym) @ w_front
        out[4 * u: 4 * u + 4] = up_s[u] + _log_softmax(front_s)
    return out


def _read_format_json(path, fmt, what: str, error: type) -> dict:
    """A JSON file whose "format" must be ``fmt`` (or one of a tuple of them); an unreadable file or another format
    raises ``error``."""
    try:
        meta = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise error(f"cannot read {what} {str(path)!r}: {e}") from None
    fmts = (fmt,) if isinstance(fmt, str) else tuple(fmt)
    if meta.get("format") not in fmts:
        raise error(f"{str(path)!r} is not a {' or '.join(fmts)} file (format {meta.get('format')!r})")
    return meta


class UpMLP:
    """The geometric up score as a small MLP: ``(..., 6, UP_FEATURES)`` up features -> ``(..., 6)`` scores, each up read
    with its context (``features.up_context``), standardized, then SiLU layers and a linear output. Arrays
    read-only; written by ``curation.canon.training.fit_geometric --mlp``."""

    def __init__(self, mean, std, layers):
        self.mean, self.std = (np.asarray(a, np.float64) for a in (mean, std))
        self.layers = [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in layers]
        for a in (self.mean, self.std, *(x for wb in self.layers for x in wb)):
            a.setflags(write=False)

    def __call__(self, feats: np.ndarray) -> np.ndarray:
        h = (cf.up_context(feats) - self.mean) / self.std
        for i, (w, b) in enumerate(self.layers):
            h = h @ w.T + b
            if i < len(self.layers) - 1:
                h = h * expit(h)                                 # SiLU
        return h[..., 0]

    def arrays(self) -> list:
        return [self.mean, self.std] + [x for wb in self.layers for x in wb]


def _up_mlp(meta: dict, path) -> UpMLP:
    spec = meta.get("up_mlp") or {}
    try:
        mlp = UpMLP(spec["mean"], spec["std"], spec["layers"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{str(path)!r}: up_mlp needs mean, std and layers [[W, b], ...]: {e}") from None
    d = cf.UP_CONTEXT_FEATURES
    shapes_ok = mlp.mean.shape == mlp.std.shape == (d,) and (mlp.std > 0).all() and mlp.layers
    for w, b in mlp.layers:
        shapes_ok = shapes_ok and w.ndim == 2 and w.shape[1] == d and b.shape == (w.shape[0],)
        d = w.shape[0] if w.ndim == 2 else -1
    if not shapes_ok or d != 1 or not all(np.isfinite(a).all() for a in mlp.arrays()):
        raise ValueError(f"{str(path)!r}: up_mlp must map {cf.UP_CONTEXT_FEATURES} inputs to 1 output with "
                         "finite weights and positive std")
    return mlp


@functools.cache
def geometric_weights(path: Path = GEOMETRIC_WEIGHTS) -> tuple:
    """The geometric scores' weights from ``canon_geometric.json`` beside the shipped model (read once per process,
    on first use): (up, front (FRONT_FEATURES,) float64), up either linear weights (UP_FEATURES,) float64
    (``canon-geometric-linear-v1``) or an ``UpMLP`` (``canon-geometric-mlp-v1``); read-only."""
    meta = _read_format_json(path, (GEOMETRIC_FORMAT, GEOMETRIC_MLP_FORMAT), "the geometric canonicalizer's weights",
                             ValueError)
    linear = meta["format"] == GEOMETRIC_FORMAT
    up = _weight_vector(meta, "up_weights", cf.UP_FEATURES, path) if linear else _up_mlp(meta, path)
    return up, _weight_vector(meta, "front_weights", cf.FRONT_FEATURES, path)


def _weight_vector(meta: dict, key: str, n: int, path) -> np.ndarray:
    """meta[key] as n finite float64 numbers, read-only; else ValueError."""
    w = np.asarray(meta.get(key, ()), dtype=np.float64)
    if w.shape != (n,) or not np.isfinite(w).all():
        raise ValueError(f"{str(path)!r}: {key} must be {n} finite numbers, got {meta.get(key)!r}")
    w.setflags(write=False)
    return w


def geometric_digest(w_up, w_front: np.ndarray) -> str:
    """sha256 of the geometric weights' values (what the scores depend on; the file's notes may change)."""
    import hashlib

    ups = w_up.arrays() if isinstance(w_up, UpMLP) else [w_up]
    return hashlib.sha256(json.dumps([np.asarray(a).ravel().tolist() for a in ups]
                                     + [[float(x) for x in w_front]]).encode()).hexdigest()


def model_files(path) -> tuple[list[Path], dict]:
    """The ONNX files of a learned model and the metadata the canonicalizer reads (``normals``, ``cue_weights``,
    ``ensemble_weights``). ``path``: an ONNX file, its JSON beside it (``x.onnx`` -> ``x.json``); or a model-set
    JSON (``"format": "canon-model-set-v1"``, ``"members": [ONNX files relative to it]``) whose members' logits
    are averaged: its keys over the first member's JSON (the set carries the ensemble weights fitted for it).
    Raises FileNotFoundError for a missing file, ConfigError for members that read different inputs."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(str(path))
    if path.suffix != ".json":
        meta = path.with_suffix(".json")
        return [path], (json.loads(meta.read_text()) if meta.is_file() else {})
    spec = json.loads(path.read_text())
    if spec.get("format") != SET_FORMAT or not spec.get("members"):
        raise ConfigError(f"{path}: a model set needs format {SET_FORMAT!r} and members, got {spec.get('format')!r}")
    files = [path.parent / m for m in spec["members"]]
    metas = []
    for p in files:
        if not p.is_file():
            raise FileNotFoundError(str(p))
        meta = p.with_suffix(".json")
        metas.append(json.loads(meta.read_text()) if meta.is_file() else {})
    if len({bool(m.get("normals")) for m in metas}) > 1:
        raise ConfigError(f"{path}: members disagree on 'normals' (their inputs differ)")
    return files, {**metas[0], **{k: v for k, v in spec.items() if k not in ("format", "members")}}


def learned_scores(session, framed: np.ndarray) -> np.ndarray:
    """Logits (M, 24) of the ONNX model for framed points (M, n, 3) (``to_frame`` of each candidate frame;
    (M, n, 6) with the frame normals for a model whose JSON says ``normals``)."""
    name = session.get_inputs()[0].name
    return session.run(None, {name: framed.astype(np.float32)})[0].astype(float)


def snap_up(rot: np.ndarray, pts: np.ndarray, nrm: np.ndarray | None = None,
            iters: int = 1) -> tuple[np.ndarray, float]:
    """Tilt ``rot`` (3, 3) so up is normal to the support plane or the base near it; (rot, degrees moved).

    pts (n, 3) surface samples in the input frame, nrm (n, 3) their unit face normals. A support plane is a
    plane of convex-hull facets (within CANON_SNAP_PLANE_DEG) whose outward normal is within CANON_SNAP_MAX_DEG
    of the current down; the largest one that covers at least CANON_SNAP_MIN_AREA of the hull area wins. Failing
    that (with nrm), the *base*: the samples of the lowest CANON_SUPPORT_BAND of the height whose normal is within
    CANON_SNAP_BASE_DEG of down (either winding); if they are at least CANON_SNAP_MIN_BASE of the samples and flat
    (their mean normal's length, one for a plane, at least cos CANON_SNAP_BASE_SPREAD_DEG: a flat or shallow cap
    modelled at the bottom, such as a trunk's foot or a statue's plinth, is a base even when it is small beside
    the hull; a rounded bottom is not), up becomes their mean normal, reversed. Neither: ``rot`` unchanged. A sheet
    (``stability.sheet_normal``) rests on its plane: up becomes the plane normal on up's side.

    Up to ``iters`` snaps, each from the last one's up (a base seen from a tilted up is only partly in its band),
    until one moves less than CANON_SNAP_DONE_DEG; the degrees returned are between the first and the last up.
    """
    sheet = cs.sheet_normal(pts)
    hull_normals = hull_area = None
    if sheet is None:
        try:
            hull = ConvexHull(pts)
        except Exception:  # degenerate point set (a line): nothing to rest on
            return rot, 0.0
        hull_normals = hull.equations[:, :3]
        tri = pts[hull.simplices]
        hull_area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    up0 = rot[1]
    for _ in range(iters):
        n = _support_normal(rot, pts, nrm, sheet, hull_normals, hull_area)
        if n is None:
            break
        rot, moved = _snapped(rot, n)
        if moved < K.CANON_SNAP_DONE_DEG:
            break
    return rot, float(np.degrees(np.arccos(np.clip(up0 @ rot[1], -1.0, 1.0))))


def _support_normal(rot, pts, nrm, sheet, normals, area) -> np.ndarray | None:
    """The outward normal (3,) of what ``rot``'s object rests on (see ``snap_up``), or None: the sheet's plane,
    else the hull support plane (hull facet normals (q, 3) and areas (q,)), else the base."""
    down = -rot[1]
    if sheet is not None:
        n = sheet[0] * (-1.0 if sheet[0] @ rot[1] > 0 else 1.0)      # the outward normal on the floor's side
        return n if n @ down > np.cos(np.radians(K.CANON_SNAP_MAX_DEG)) else None
    cand = normals @ down > np.cos(np.radians(K.CANON_SNAP_MAX_DEG))
    if cand.any():
        nc, ac = normals[cand], area[cand]
        same = nc @ nc.T > np.cos(np.radians(K.CANON_SNAP_PLANE_DEG))
        grouped = same @ ac
        best = int(np.argmax(grouped))
        if grouped[best] >= K.CANON_SNAP_MIN_AREA * area.sum():
            return (ac[same[best]][:, None] * nc[same[best]]).sum(0)
    if nrm is None:
        return None
    h = pts @ down                                      # depth below the centre: the base is the deepest band
    c = nrm @ down
    base = (h >= h.max() - K.CANON_SUPPORT_BAND * np.ptp(h)) & (np.abs(c) > np.cos(np.radians(K.CANON_SNAP_BASE_DEG)))
    m = (nrm[base] * np.sign(c[base])[:, None]).mean(0) if base.any() else np.zeros(3)
    if base.mean() >= K.CANON_SNAP_MIN_BASE and np.linalg.norm(m) >= np.cos(np.radians(K.CANON_SNAP_BASE_SPREAD_DEG)):
        return m
    return None


def _snapped(rot: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, float]:
    """rot (3, 3) turned the least so that its up is -n (n (3,): the support's outward normal); (rot, degrees)."""
    a = rot @ (-n / np.linalg.norm(n))             # the new up, in canonical coordinates (near +Y)
    corr = _rotation_between(a, np.array([0.0, 1.0, 0.0]))
    return corr @ rot, float(np.degrees(np.arccos(np.clip(a[1], -1.0, 1.0))))


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit vector a to unit vector b (a, b not opposite)."""
    v, c = np.cross(a, b), float(a @ b)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)
