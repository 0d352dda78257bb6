"""Train the learned canonicalizer (self-supervised: canonical shapes under random rotations), export ONNX.

    OMP_NUM_THREADS=2 nice -n 10 python -m curation.canon.training.train --data procedural \
        --per-category 150 --rotations 3 --minutes 12 --seed 0 --out curation/models/canon.onnx

``--data`` is ``procedural`` (``curation.canon.training.procedural``) or a folder of canonical meshes (+Y up,
+Z front). Each example is a canonical mesh under a uniformly random rotation, seen in its frame
(``curation.canon.training.dataset``); it is seen in each of its candidate frames, encoded to fields once, and the equivariant scorer is trained with
cross-entropy over all (frame, pose) options, the target being the option nearest the true pose. Writes ``OUT`` (ONNX, input ``points``
(B, N, 3) float32, output ``logits`` (B, 24)) and ``OUT`` with ``.json`` (provenance, accuracy,
the rotation table, sha256).
"""

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from curation import constants as K
from curation.canon import stability as cs
from curation.canon.canonicalize import MIRROR_PERM
from curation.canon.training import dataset
from curation.canon.training.model import PRESETS, CanonNet, lattice_mirror

_MIRROR_PERM = torch.from_numpy(MIRROR_PERM)     # option j of a mirror image is the original's MIRROR_PERM[j]


def load_data(args, seed: int, per_category: int, rotations: int, axis: bool = False) -> dict:
    """Built examples of ``--data``, read from / written to ``--cache`` (a folder) when given (``axis``:
    quarter-turn rotations seen with file-axes frames, ``dataset.example``)."""
    aug = ("-aug" if args.augment else "") + ("-axis" if axis else "") + _nrm(args)
    meshes = (lambda: dataset.procedural_meshes(per_category, seed, args.warp, args.augment)) \
        if args.data == "procedural" else (lambda: dataset.folder_meshes(args.data))
    return _cached_build(args, f"{Path(args.data).name}-{per_category}x{rotations}-s{seed}-n{args.points}-w{args.warp}{aug}",
                         meshes, rotations, seed, axis)


def load_folder(args, folder: str, split: str, rotations: int, seed: int, axis: bool = False) -> dict:
    """Built examples of a folder of canonical meshes (``--extra``; ``split``: ``dataset.folder_split``); with
    ``--extra-augment`` each training rotation sees its own augmented copy (``dataset.augmented``)."""
    ax = "-axis" if axis else ""
    stem = f"{_folder_stem(args, folder, split, rotations, seed)}-n{args.points}{ax}{_nrm(args)}"
    if _augments(args, split):
        return _cached_build(args, stem, lambda: dataset.augmented(dataset.folder_meshes(folder, split), rotations,
                                                                   seed + 7, args.warp), 1, seed, axis)
    return _cached_build(args, stem, lambda: dataset.folder_meshes(folder, split), rotations, seed, axis)


def _augments(args, split: str) -> bool:
    return bool(args.extra_augment) and split == "train"


def _folder_stem(args, folder: str, split: str, rotations: int, seed: int) -> str:
    """The start of a folder set's cache names (examples and fields)."""
    aug = f"-aug{args.warp}" if _augments(args, split) else ""
    return f"folder-{Path(folder).name}-{split}-x{rotations}-s{seed}{aug}"


def encoded_data(args, model, seed: int, per_category: int, rotations: int, axis: bool = False):
    """(labels, fields) of a ``--data`` example set: built or read (``load_data``), encoded or read (``encode_all``)."""
    d = load_data(args, seed, per_category, rotations, axis)
    return mark_no_front(labels(d), set()), encode_all(model, d, _field_cache(args, seed, per_category, rotations, axis))


def encoded_folder(args, model, folder: str, split: str, rotations: int, seed: int, axis: bool = False):
    """(labels, fields) of a folder example set (``load_folder``, ``encode_all``); the meshes its ``poses.json``
    lists as having no front are marked (``mark_no_front``)."""
    d = load_folder(args, folder, split, rotations, seed, axis)
    stem = _folder_stem(args, folder, split, rotations, seed) + ("-axis" if axis else "")
    return mark_no_front(labels(d), dataset.folder_no_front(folder)), encode_all(model, d, _fields_path(args, stem))


def mark_no_front(d: dict, names: set[str]) -> dict:
    """An example set with ``no_front`` (E,) bool: the examples of meshes in ``names`` (a tree, a rock: no defined
    front), whose every option's front then counts as right (``front_err`` 0). So they are trained on their up
    alone: with ``--multi-positive`` (the default) their pose positives are their up positives, and the plain
    cross-entropy loss takes -log of their up's total probability instead of one target; their pose accuracy is
    their up accuracy."""
    sel = np.isin(d["group"], sorted(names))
    out = dict(d, no_front=sel)
    if sel.any():
        out["front_err"] = d["front_err"].copy()
        out["front_err"][sel] = 0.0
    return out


def _cached_build(args, stem: str, meshes, rotations: int, seed: int, axis: bool = False) -> dict:
    """``dataset.build`` of ``meshes()`` (a callable, so nothing is generated on a cache hit), kept in
    ``--cache``/``stem``-v2.npz when a cache folder is given."""
    cache = Path(args.cache) / f"{stem}-v2.npz" if args.cache else None
    if cache is not None and cache.is_file():
        with np.load(cache) as z:
            return {k: z[k] for k in z.files}
    d = dataset.build(meshes(), rotations, seed, keep_points=args.points, with_normals=PRESETS[args.preset].normals,
                      axis=axis)
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache, **d)
    return d


def _nrm(args) -> str:
    """Cache-name tag of a preset that reads normals."""
    return "-nrm" if PRESETS[args.preset].normals else ""


def extra_spec(spec: str, rotations: int) -> tuple[str, int]:
    """``DIR`` or ``DIR:ROTATIONS`` (an --extra folder with its own number of random rotations per mesh)."""
    folder, sep, n = spec.rpartition(":")
    return (folder, int(n)) if sep and n.isdigit() else (spec, rotations)


def pad_frames(d: dict, m: int) -> dict:
    """An example set padded to m candidate frames (sets cached before the file-axes frame have one fewer)."""
    have = d["mask"].shape[1]
    if have >= m:
        return d
    fill = {"framed": 0.0, "normals": 0.0, "mask": False, "up_err": 180.0, "front_err": 180.0, "cues": 0.0}
    out = dict(d)
    for k, v in fill.items():
        if k in d:
            widths = [(0, 0), (0, m - have)] + [(0, 0)] * (d[k].ndim - 2)
            out[k] = np.pad(d[k], widths, constant_values=v)
    return out


def pad_fields(x: torch.Tensor, m: int) -> torch.Tensor:
    """Fields (E, M, C) padded with zero fields to m frames."""
    return torch.nn.functional.pad(x, (0, 0, 0, m - x.shape[1])) if x.shape[1] < m else x


def concat(*sets: dict) -> dict:
    """Example sets as one (padded to the same number of frames)."""
    m = max(d["mask"].shape[1] for d in sets)
    sets = [pad_frames(d, m) for d in sets]
    return {k: np.concatenate([d[k] for d in sets]) for k in sets[0]}


def labels(d: dict) -> dict:
    """An example set without its points and normals (what training needs once the fields are encoded)."""
    return {k: v for k, v in d.items() if k not in ("framed", "normals")}


def _field_cache(args, seed: int, per: int, rot: int, axis: bool = False) -> Path | None:
    aug = "-aug" if args.augment else ""
    return _fields_path(args, f"{Path(args.data).name}-{per}x{rot}-s{seed}-w{args.warp}{aug}" + ("-axis" if axis else ""))


def _fields_path(args, stem: str) -> Path | None:
    """``--cache`` file of the encoded fields of an example set (None without a cache folder)."""
    if not args.cache:
        return None
    c = PRESETS[args.preset]
    return Path(args.cache) / f"fields-{stem}-L{c.lattice}-g{c.sigma}{_nrm(args)}.pt"


@torch.no_grad()
def encode_all(model: CanonNet, d: dict, cache: Path | None = None) -> torch.Tensor:
    """Fields (E, M, C) of every real candidate frame of every example (padding: 0). The encoder is fixed, so
    this runs once (and is read from ``cache`` when that file exists; written there otherwise)."""
    if cache is not None and cache.is_file():
        return torch.load(cache)
    e, m, n, _ = d["framed"].shape
    keep = torch.from_numpy(d["mask"].reshape(-1))
    x = np.concatenate([d["framed"], d["normals"]], -1) if model.cfg.normals else d["framed"]
    flat = torch.from_numpy(x.reshape(e * m, n, x.shape[-1]))[keep]
    out = torch.zeros(e * m, model.scorer[0].in_features)
    out[keep] = torch.cat([model.encode_separable(flat[i:i + 16]) for i in range(0, len(flat), 16)])
    out = out.reshape(e, m, -1)
    if cache is not None:
        torch.save(out, cache)
    return out


def option_logits(model: CanonNet, fields: torch.Tensor, mask: torch.Tensor, cues: torch.Tensor | None = None,
                  cue_w: torch.Tensor | None = None, mirrored: torch.Tensor | None = None) -> torch.Tensor:
    """Logits (B, M * 24) over all (frame, pose) options; padded frames get -1e4.

    With cues (B, M, 6, C) and weights cue_w (C,), each option also gets ``cues @ cue_w`` of its up (the
    rest-pose cues, weighed exactly as ``canonicalize`` weighs them at inference). ``mirrored`` (B,) bool: those
    examples' fields are of the mirror image (``model.lattice_mirror``); their logits are mapped back to the
    original's options through ``canonicalize.MIRROR_PERM``, so the labels stay the original's."""
    b, m, c = fields.shape
    logits = model.score(fields.reshape(b * m, c)).reshape(b, m, 24)
    if mirrored is not None:
        logits = torch.where(mirrored[:, None, None], logits[:, :, _MIRROR_PERM], logits)
    if cues is not None:
        logits = logits + torch.repeat_interleave(cues @ cue_w, 4, dim=2)
    return logits.masked_fill(~mask[:, :, None], -1e4).reshape(b, m * 24)


@torch.no_grad()
def evaluate(model, fields, d: dict, cue_w: torch.Tensor | None = None) -> dict:
    """Up accuracy (chosen up within 10 deg) and pose accuracy (and front within 15 deg) of the argmax option."""
    model.eval()
    mask, cues = torch.from_numpy(d["mask"]), torch.from_numpy(d["cues"])
    o = torch.cat([option_logits(model, fields[i:i + 512], mask[i:i + 512],
                                 cues[i:i + 512] if cue_w is not None else None, cue_w).argmax(1)
                   for i in range(0, len(mask), 512)]).numpy()
    model.train()
    e = np.arange(len(o))
    up = d["up_err"][e, o // 24, (o % 24) // 4] <= 10.0
    front = d["front_err"][e, o // 24, o % 24] <= 15.0
    return {"up_acc": round(float(up.mean()), 4), "pose_acc": round(float((up & front).mean()), 4)}


def positives(d: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """Boolean (E, M * 24) masks of the correct options: pose (up within 10 deg and front within 15 deg) and
    up only; padded frames are never correct, and the nearest option (``target``) always is."""
    up = np.repeat(d["up_err"] <= 10.0, 4, axis=2) & d["mask"][:, :, None]
    pose = up & (d["front_err"] <= 15.0)
    e = np.arange(len(d["target"]))
    flat = [x.reshape(len(e), -1).copy() for x in (pose, up)]
    for x in flat:
        x[e, d["target"]] = True
    return torch.from_numpy(flat[0]), torch.from_numpy(flat[1])


def set_nll(logits: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """Mean of -log(total probability of the positive options): logits (B, Q), pos (B, Q) bool."""
    return set_nll_each(logits, pos).mean()


def set_nll_each(logits: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """(B,) -log(total probability of each row's positive options)."""
    return torch.logsumexp(logits, 1) - torch.logsumexp(logits.masked_fill(~pos, -1e4), 1)


def train(args) -> tuple[CanonNet, dict]:
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    t0 = time.time()
    model, init_meta = CanonNet(PRESETS[args.preset]), {}
    if args.init:                    # fine-tune: start from an exported model's scorer (and its cue weights)
        init_meta = json.loads(Path(args.init).with_suffix(".json").read_text())
        if init_meta.get("preset", args.preset) != args.preset:
            raise SystemExit(f"--init {args.init} is preset {init_meta.get('preset')!r}, not --preset {args.preset!r}")
        model = model_from_onnx(Path(args.init), args.preset).train()
    # each set keeps only its labels once encoded (the points are most of the memory)
    tr, xtr = encoded_data(args, model, args.seed, args.per_category, args.rotations)
    vals = {"val": encoded_data(args, model, args.seed + 10_000, args.val_per_category, 1)}
    va = vals["val"][0]
    parts = [(tr, xtr)]
    if args.axis_per_category:          # quarter-turn misposes seen with the file-axes frame (seed + 1: other shapes)
        parts.append(encoded_data(args, model, args.seed + 1, args.axis_per_category, args.axis_rotations, axis=True))
    for spec in args.extra:          # real canonical meshes beside the procedural ones (held-out files: val)
        folder, rotations = extra_spec(spec, args.extra_rotations)
        sets = [("train", rotations, args.seed, False), ("val", 1, args.seed + 10_000, False)]
        if args.extra_axis_rotations:
            sets += [("train", args.extra_axis_rotations, args.seed + 1, True), ("val", 1, args.seed + 10_001, True)]
        for split, rot, seed, axis in sets:
            d, x = encoded_folder(args, model, folder, split, rot, seed, axis)
            if split == "train":
                parts.append((d, x))
            else:
                vals[f"val_{Path(folder).name}" + ("_axis" if axis else "")] = (d, x)
    m = max(x.shape[1] for _, x in parts)
    tr = concat(*[d for d, _ in parts]) if len(parts) > 1 else tr
    xtr = torch.cat([pad_fields(x, m) for _, x in parts]) if len(parts) > 1 else xtr
    del parts
    mtr, ytr, ctr = torch.from_numpy(tr["mask"]), torch.from_numpy(tr["target"]), torch.from_numpy(tr["cues"])
    pose_tr, up_tr = positives(tr)
    nf_tr = torch.from_numpy(tr["no_front"])
    log(f"data: train {len(ytr)} examples, val {len(va['target'])}, in {time.time() - t0:.0f}s")
    # rest-pose cue weights, trained with the scorer; start = the fixed prior (log 1/CANON_REST_FLOOR if stable)
    cue_w = torch.zeros(ctr.shape[-1])
    cue_w[0] = -float(np.log(K.CANON_REST_FLOOR))
    if init_meta.get("cue_weights"):
        cue_w = torch.tensor(init_meta["cue_weights"], dtype=torch.float32)
    cue_w = torch.nn.Parameter(cue_w) if args.cues else None
    groups = [{"params": list(model.parameters())}] + ([{"params": [cue_w], "weight_decay": 0.0}] if args.cues else [])
    opt = torch.optim.AdamW(groups, lr=args.lr, weight_decay=args.weight_decay)
    if args.init:                    # the starting model on the validation sets, beside the fine-tuned one's
        log("init " + " ".join(f"{name} {evaluate(model, x, d, cue_w)}" for name, (d, x) in vals.items()))
    deadline, step, t1 = time.time() + 60 * args.minutes, 0, time.time()
    mirror_cells = torch.from_numpy(lattice_mirror(model.cfg.lattice, model.cfg.normals))
    while step < args.steps and time.time() < deadline:
        frac = min(1.0, max(step / args.steps, (time.time() - t1) / (60 * args.minutes)))
        for g in opt.param_groups:
            g["lr"] = args.lr * 0.5 * (1 + np.cos(np.pi * frac))
        idx = torch.from_numpy(rng.integers(0, len(ytr), args.batch))
        x = xtr[idx] * torch.exp(0.05 * torch.randn(len(idx), 1, 1))          # contrast jitter of the field
        mirrored = None
        if args.mirror_augment:          # half the examples as their mirror image (same up and front)
            mirrored = torch.from_numpy(rng.random(len(idx)) < 0.5)
            x = torch.where(mirrored[:, None, None], x[:, :, mirror_cells], x)
        logits = option_logits(model, x, mtr[idx], ctr[idx] if cue_w is not None else None, cue_w, mirrored)
        if args.multi_positive:
            loss = set_nll(logits, pose_tr[idx]) + args.up_loss * set_nll(logits, up_tr[idx])
        else:
            loss = F.cross_entropy(logits, ytr[idx], label_smoothing=0.02, reduction="none")
            nf = nf_tr[idx]
            if bool(nf.any()):           # no front: -log of the total probability of the options with the right up
                loss = torch.where(nf, set_nll_each(logits, up_tr[idx]), loss)
            loss = loss.mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % 500 == 0:
            log(f"step {step} loss {loss.item():.3f} " + " ".join(
                f"{name} {evaluate(model, x, d, cue_w)}" for name, (d, x) in vals.items()))
    stats = {"steps": step, "train_examples": int(len(ytr)), "val_examples": int(len(va["target"])),
             "train_seconds": round(time.time() - t0), "train_cpu_seconds": round(time.process_time())}
    if args.init:
        stats.update({"init": Path(args.init).name, "init_sha256": init_meta.get("sha256")})
    for name, (d, x) in vals.items():
        stats.update({f"{name}_{k}": v for k, v in evaluate(model, x, d, cue_w).items()})
        stats[f"{name}_examples"] = int(len(d["target"]))
    if cue_w is not None:
        stats["cue_weights"] = [round(float(w), 4) for w in cue_w.detach()]
        stats["cues"] = list(cs.REST_CUES)
    log(f"done: {stats}")
    return model.eval(), stats


def export(model: CanonNet, out: Path, stats: dict, args) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    ch = 6 if model.cfg.normals else 3
    dummy = torch.zeros(2, args.points, ch)
    torch.onnx.export(model, (dummy,), str(out), input_names=["points"], output_names=["logits"],
                      dynamic_axes={"points": {0: "batch", 1: "n"}, "logits": {0: "batch"}}, dynamo=False,
                      opset_version=17)
    check_export(model, out, ch)
    meta = {"format": "canon-kpfield-equivariant-v1",
            "input": ("points (B, N, 6) float32: frame points (to_frame) and their unit normals in the frame"
                      if model.cfg.normals else "points (B, N, 3) float32, frame points (to_frame)"),
            "normals": bool(model.cfg.normals),
            "output": "logits (B, 24) over curation.canon.features.rotations_24()",
            "rotations": dataset.G24.astype(int).tolist(), "points": args.points, "preset": args.preset,
            "data": args.data, "extra": [Path(e).name for e in args.extra],
            "extra_rotations": args.extra_rotations, "extra_axis_rotations": args.extra_axis_rotations,
            "extra_augment": args.extra_augment,
            "axis_per_category": args.axis_per_category, "axis_rotations": args.axis_rotations, "warp": args.warp, "augment": args.augment, "per_category": args.per_category,
            "rotations_per_mesh": args.rotations, "multi_positive": args.multi_positive, "up_loss": args.up_loss,
            "mirror_augment": args.mirror_augment,
            "seed": args.seed, "command": "python -m curation.canon.training.train " + " ".join(sys.argv[1:]),
            "sha256": hashlib.sha256(out.read_bytes()).hexdigest(), **stats}
    out.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")


def check_export(model: CanonNet, path: Path, channels: int) -> None:
    """The ONNX file gives the torch model's logits for other batch sizes and point counts than the dummy's
    (a shape traced as a constant would break the funnel's variable number of candidate frames)."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).uniform(-1, 1, (5, 300, channels)).astype(np.float32)
    if channels == 6:
        x[..., 3:] /= np.linalg.norm(x[..., 3:], axis=-1, keepdims=True)
    with torch.no_grad():
        want = model(torch.from_numpy(x)).numpy()
    got = sess.run(None, {"points": x})[0]
    if not np.allclose(got, want, atol=1e-3):
        raise RuntimeError(f"exported {path} disagrees with the torch model (max {np.abs(got - want).max():.3g})")


def model_from_onnx(path: Path, preset: str) -> CanonNet:
    """A CanonNet carrying the scorer weights of an exported model (its MatMul initializers, in order)."""
    import onnx
    from onnx import numpy_helper

    model = CanonNet(PRESETS[preset]).eval()
    inits = {i.name: numpy_helper.to_array(i) for i in onnx.load(str(path)).graph.initializer}
    mats = [a for a in inits.values() if a.ndim == 2 and a.dtype == np.float32]
    with torch.no_grad():
        for idx, lin in enumerate(model.scorer):
            if not isinstance(lin, torch.nn.Linear):
                continue
            w = next(a for a in mats if a.shape == (lin.in_features, lin.out_features))
            mats = [a for a in mats if a is not w]
            lin.weight.copy_(torch.from_numpy(w.T.copy()))
            lin.bias.copy_(torch.from_numpy(inits[f"scorer.{idx}.bias"].copy()))
    return model


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="train the learned canonicalizer and export it to ONNX")
    ap.add_argument("--data", default="procedural", help="'procedural' or a folder of canonical meshes")
    ap.add_argument("--per-category", type=int, default=60)
    ap.add_argument("--extra", action="append", default=[],
                    help="DIR[:ROTATIONS]: a folder of canonical meshes to train on beside --data (repeatable; ~1 "
                         "file in 10 is held out for validation), e.g. the output of curation.canon.training.sh3d; ROTATIONS "
                         "overrides --extra-rotations for it (weighs a rare kind of object up)")
    ap.add_argument("--extra-rotations", type=int, default=4, help="random rotations per --extra mesh")
    ap.add_argument("--extra-axis-rotations", type=int, default=0,
                    help="quarter-turn rotations per --extra mesh, seen with the file-axes frame (dataset.example axis)")
    ap.add_argument("--extra-augment", action="store_true",
                    help="each training rotation of an --extra mesh sees its own augmented copy (per-axis stretch, "
                         "noise, open bottom, every other one bent by --warp: dataset.augmented)")
    ap.add_argument("--axis-per-category", type=int, default=0,
                    help="procedural shapes per category (other ones) under --axis-rotations quarter turns each")
    ap.add_argument("--axis-rotations", type=int, default=1)
    ap.add_argument("--warp", type=float, default=0.0, help="bend every other procedural shape up to this much")
    ap.add_argument("--augment", action="store_true", help="scan-like nuisances (procedural.augment_mesh)")
    ap.add_argument("--mirror-augment", action="store_true",
                    help="train half of each batch on the examples' mirror images (x -> -x in the frame; labels mapped "
                         "through canonicalize.MIRROR_PERM), as the canonicalizer's learned_mirror looks at them")
    ap.add_argument("--cues", action=argparse.BooleanOptionalAction, default=True,
                    help="train weights of the rest-pose cues with the scorer (written to the JSON)")
    ap.add_argument("--multi-positive", action=argparse.BooleanOptionalAction, default=True,
                    help="loss: -log P(any correct option) (+ --up-loss x the same for the up alone), not one target")
    ap.add_argument("--up-loss", type=float, default=0.5)
    ap.add_argument("--val-per-category", type=int, default=10)
    ap.add_argument("--rotations", type=int, default=3, help="random rotations per mesh")
    ap.add_argument("--points", type=int, default=K.CANON_NET_POINTS)
    ap.add_argument("--preset", default="small", choices=sorted(PRESETS))
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--weight-decay", type=float, default=1e-3)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--minutes", type=float, default=12.0, help="wall-clock budget of the optimisation")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="curation/models/canon.onnx")
    ap.add_argument("--init", default="", help="fine-tune: start from the weights (and cue weights) of this exported "
                    "ONNX model (its JSON beside it; same --preset) instead of a random initialisation")
    ap.add_argument("--cache", default="", help="folder to keep built examples in (reused when present)")
    ap.add_argument("--reexport", default="", help="export the weights of this ONNX file again (no training); "
                    "its JSON's provenance and figures are kept")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.reexport:
        src = Path(args.reexport)
        meta = json.loads(src.with_suffix(".json").read_text())
        model = model_from_onnx(src, meta.get("preset", args.preset))
        out = Path(args.out)
        export(model, out, {}, argparse.Namespace(**{**vars(args), "points": meta.get("points", args.points)}))
        new = json.loads(out.with_suffix(".json").read_text())
        meta.update({"sha256": new["sha256"], "reexported_from": meta["sha256"], "input": new["input"],
                     "normals": new["normals"]})
        out.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
        log(f"re-exported {src} -> {out}")
        return
    model, stats = train(args)
    export(model, Path(args.out), stats, args)
    log(f"wrote {args.out}")


if __name__ == "__main__":
    main()
