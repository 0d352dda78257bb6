"""The canonicalizer's evaluation protocol: validation sets to fit and choose on, test sets to report on once.

    python -m curation.canon.training.protocol score --set NAME [--data DIR] --out ROWS.jsonl [--n-rot 2]
        [--seed 20000] [--every 1] [--sample-seed 0]
    python -m curation.canon.training.protocol fit --rows A.jsonl,B.jsonl [--write]
    python -m curation.canon.training.protocol report --rows C.jsonl [--convention gltf|obj] [--prior 0.5]
    python -m curation.canon.training.protocol compare --rows NEW.jsonl --base OLD.jsonl

**Sets** (``SETS``): each has a role. ``validation`` sets (the Sweet Home 3D held-out tenth, the CGAL figures, the
procedural held-out shapes, the held-out tenths of the 0 A.D. static meshes and of the MegaGlest meshes) are what the
calibration is fitted on and every choice is made on; ``fit`` refuses any other. ``test`` sets (the 0 A.D. figures
and animals, the 0 A.D. static meshes, the Warzone 2100 structures and features, the Red Eclipse map models, the
shared corpus) are only reported on, once per candidate that is already chosen. No model, weight or threshold of
the shipped canonicalizer was fitted or chosen on a test set (the corpus was read once before, as a do-no-harm gate:
see the canon README).

**Cases.** Every asset, in its canonical pose (+Y up, its front), is scored as the file ``upright`` (as it is), as a
+Z-up export of it (``zup``: ``CONVENTION_FRAMES["+z"]``), under ``--n-rot`` axis-aligned and as many uniformly
random rotations (``evaluate.test_rotations``), the file's own origin turned with it (as an exporter turns the
author's pivot with the object). The canonicalizer is run once per case (``Canonicalizer.analyse``);
a row keeps what the file-convention decision reads (the up masses at +Y and +Z, the model's own up and its mass)
and the truth, so that decisions under any convention, prior or threshold are replayed from the rows by
``canonicalize.file_pose_decision``, the function the funnel calls.

**Rates** for a convention (``gltf``: the file's +Y is its up; ``obj``: +Y or +Z): *upright kept* over the cases
whose conventional up is the true up (the file as it is, a yaw of it, and for ``obj`` its +Z export), *rotated ->
upright* over the others, and split into quarter turns (the +Z export, the axis-aligned turns) and random turns; an
output is upright when its up is within ``evaluate.UP_TOL_DEG`` (10 deg) of the true up. Both with Wilson 95%
intervals (``scipy.stats.binomtest``), per set and per category. The recorded confidence is judged by its expected
calibration error (10 equal-width bins, the cases weighed so that the conventional-upright ones carry the prior's
share); ``selective`` shows what rejecting the objects under a ``min_confidence`` buys.
"""

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from scipy.stats import binomtest, bootstrap

from curation.errors import Reject
from curation.canon import canonicalize as cc
from curation.canon.training import dataset, evaluate, procedural, validate

# name -> (role, kind, what it is); kind "folder:SPLIT" reads --data with dataset.folder_meshes
SETS = {
    "sh3d": ("validation", "folder:val", "Sweet Home 3D held-out tenth (sh3d.py output; dataset.folder_split)"),
    "cgal": ("validation", "folder:all", "CGAL figures and animals (cgal.py output)"),
    "procedural": ("validation", "procedural", "procedural held-out shapes (seed 20000, 2 per category)"),
    "zeroad_static_val": ("validation", "folder:val", "the held-out tenth of the 0 A.D. static meshes (its other nine "
                          "tenths are training data)"),
    "megaglest_val": ("validation", "folder:val", "the held-out tenth of the MegaGlest units and map objects "
                      "(megaglest.py output; its other nine tenths are training data)"),
    "zeroad": ("test", "folder:all", "0 A.D. figures and animals (zero_ad.py output)"),
    "zeroad_static": ("test", "folder:all", "0 A.D. static meshes: trees, rocks, buildings, ships (zero_ad.py --static)"),
    "warzone": ("test", "folder:all", "Warzone 2100 structures and map features (warzone.py output; up only)"),
    "redeclipse": ("test", "folder:all", "Red Eclipse OBJ map models: furniture, props, lamps, rocks (redeclipse.py "
                   "output; up only)"),
    "corpus": ("test", "corpus", "the shared corpus' meshes of known pose (evaluate.KNOWN_POSES)"),
}
CONVENTIONS = {"gltf": ("+y",), "obj": ("+y", "+z")}
ECE_BINS = 10
SELECTIVE_THRESHOLDS = (0.0, 0.5, 0.7, 0.9)   # the min_confidence values report's selective table shows
KEEP_RULE = 0.99             # fit: the largest keep_file_min whose validation upright-kept rate is at least this
FEATURE_SETS = (("total",), ("total", "rest"), ("learned", "geometric", "rest"), ("total", "learned", "geometric", "rest"),
                ("total", "origin", "origin_away"), ("learned", "geometric", "rest", "origin", "origin_away"),
                ("total", "learned", "geometric", "rest", "origin", "origin_away"))
L2 = 1e-2                    # the file_up fit's ridge penalty (features are logits of order 1-40)


def categories(folder: Path) -> dict[str, str]:
    """{mesh stem: category} from a folder's MANIFEST.csv: its ``category`` column, else the source path's
    first directory below the format's root (0 A.D.: structures, props, trees, ...), else ''."""
    out = {}
    man = folder / "MANIFEST.csv"
    if not man.is_file():
        return out
    with open(man, newline="") as fh:
        for row in csv.DictReader(fh):
            stem = Path(row.get("file", "")).stem
            cat = row.get("category", "")
            if not cat and row.get("source"):
                parts = [p for p in row["source"].split("/") if p not in ("art", "meshes")]
                cat = parts[0] if len(parts) > 1 else ""
                if cat == "skeletal":
                    name = parts[-1]
                    cat = "animal" if name.startswith(("animal", "dragon", "bird", "fish")) else "figure"
            out[stem] = cat
    return out


def assets(name: str, data: str, every: int, seed: int):
    """Yield (asset, category, vertices, faces, front, origin) of a set (normalized, canonical pose; origin: the
    file's own origin (3,) in that frame, None for the procedural shapes, which have no author's pivot)."""
    kind = SETS[name][1]
    if kind.startswith("folder:"):
        if not data:
            raise SystemExit(f"--set {name} needs --data (the folder {SETS[name][2]})")
        cats = categories(Path(data))
        no_front = dataset.folder_no_front(data)
        for j, (stem, v, f, o) in enumerate(dataset.folder_meshes(data, kind.split(":")[1], origins=True)):
            if j % max(1, every) == 0:
                yield stem, cats.get(stem, ""), v, f, None if stem in no_front else (0, 0, 1), o
    elif kind == "procedural":
        rng = np.random.default_rng(seed)
        for i in range(2):
            for cat in procedural.CATEGORIES:
                v, f = procedural.make_object(cat, rng, warp=0.08 if i % 2 else 0.0, augment=True)
                yield f"{cat}_{i}", cat, v, f, None if cat in validate.NO_FRONT else (0, 0, 1), None
    else:
        corpus = Path(data or "../shared/corpus")
        for stem in evaluate.KNOWN_POSES:
            if (corpus / stem).is_file():
                try:
                    v, f, o = evaluate.load_normalized(corpus / stem, origin=True)
                except Reject:
                    continue
                yield stem, "corpus", v, f, evaluate.KNOWN_POSES[stem], o


def cases(n_rot: int, rng) -> list[tuple[str, np.ndarray]]:
    """(kind, rotation applied to the canonical asset): the file upright, its +Z-up export, the rotations."""
    return [("upright", np.eye(3)), ("zup", cc.CONVENTION_FRAMES["+z"].T)] + evaluate.test_rotations(n_rot, rng)


def score_set(name: str, canon, data: str = "", n_rot: int = 2, seed: int = 20_000, every: int = 1,
              sample_seed: int = 0):
    """Yield one row per case of every asset of set ``name`` (see the module doc)."""
    scores = canon.fingerprint()
    for j, (asset, cat, v, f, front, origin) in enumerate(assets(name, data, every, seed)):
        rng = np.random.default_rng(seed + j)
        a = evaluate.true_rotation(front)
        for i, (kind, rt) in enumerate(cases(n_rot, rng)):
            vr, o = evaluate.turned_case(v, rt, origin)
            r_true = a @ rt.T                       # the canonicalizing rotation of this case
            t = time.perf_counter()
            out = canon.analyse(vr, f, seed * 1000 + j * 100 + i + 10_000_019 * sample_seed, o)
            dt = time.perf_counter() - t
            r = out["rotation"]
            yield {"set": name, "asset": asset, "category": cat, "case": kind, "has_front": front is not None,
                   "true_up": [float(x) for x in r_true[1]],
                   "y_true": evaluate.angle(r_true[1], np.array([0.0, 1.0, 0.0])) <= evaluate.UP_TOL_DEG,
                   "z_true": evaluate.angle(r_true[1], np.array([0.0, 0.0, 1.0])) <= evaluate.UP_TOL_DEG,
                   "ev_y": out["evidence"]["+y"], "ev_z": out["evidence"]["+z"], "p_model": out["p_model"],
                   "origin_base": out["metrics"].get("origin_base", 0.0),
                   "model_up_err": evaluate.angle(r[1], r_true[1]), "model_front_err": evaluate.angle(r[2], r_true[2]),
                   "sample_seed": sample_seed, "seconds": dt, "scores": scores}


def read_rows(paths: str) -> list[dict]:
    rows = []
    for p in [s for s in paths.split(",") if s]:
        rows += [json.loads(line) for line in Path(p).read_text().splitlines() if line.strip()]
    return rows


def conventional(row: dict, ups) -> bool:
    """The case's conventional up (one of ``ups``) is its true up."""
    return ("+y" in ups and row["y_true"]) or ("+z" in ups and row["z_true"])


def decide(row: dict, ups, calib: dict, prior: float, keep_min: float) -> tuple[bool, float, bool]:
    """(output up within tolerance, confidence, kept the file pose) for one row under convention ``ups``."""
    ev = {"+y": row["ev_y"], "+z": row["ev_z"]}
    keep, conf, _ = cc.file_pose_decision({c: ev[c] for c in ups}, row["p_model"], calib, prior, keep_min)
    if keep is not None:
        return bool(row["y_true"] if keep == "+y" else row["z_true"]), conf, True
    return row["model_up_err"] <= evaluate.UP_TOL_DEG, conf, False


def _logistic(x: np.ndarray, y: np.ndarray, offset: np.ndarray, l2: float = 0.0) -> tuple[np.ndarray, float]:
    """(w, b) of logistic regression P(y) = sigmoid(x w + b + offset) by maximum likelihood, with an L2 penalty
    l2 |w|^2 (x (n, d)). A handful of parameters: scipy's BFGS is all it takes."""
    x = np.atleast_2d(np.asarray(x, float).T).T

    def nll(p):
        z = x @ p[:-1] + p[-1] + offset
        e = np.exp(-np.abs(z))
        g = np.where(z > 0, 1 / (1 + e), e / (1 + e)) - y         # dnll/dz, overflow-free
        return (float(np.sum(np.logaddexp(0.0, z) - y * z) + l2 * p[:-1] @ p[:-1]),
                np.append(x.T @ g + 2 * l2 * p[:-1], g.sum()))
    res = minimize(nll, np.append(np.full(x.shape[1], 0.1), 0.0), jac=True, method="BFGS")
    return res.x[:-1], float(res.x[-1])


def _platt(x: np.ndarray, y: np.ndarray, offset: np.ndarray) -> tuple[float, float]:
    """(a, b) of P(y) = sigmoid(a x + b + offset) (one feature)."""
    w, b = _logistic(x[:, None], y, offset)
    return float(w[0]), b


def _file_up_data(rows: list[dict], features) -> tuple[np.ndarray, np.ndarray]:
    """Features (2n, d) and labels (2n,) of every row's +Y and +Z: is that axis the true up?"""
    x = np.array([[r[ev][k] for k in features] for ev in ("ev_y", "ev_z") for r in rows], float)
    y = np.array([r[t] for t in ("y_true", "z_true") for r in rows], float)
    return x, y


def fit_file_up(rows: list[dict], features) -> dict:
    x, y = _file_up_data(rows, features)
    base = float(np.clip(y.mean(), 1e-3, 1 - 1e-3))
    w, b = _logistic(x, y, np.full(len(y), cc._logit(base)), L2)
    return {"features": list(features), "w": [float(v) for v in w], "b": b}


def choose_keep_min(rows: list[dict], calib: dict, rule: float) -> float:
    """The largest threshold of a grid whose upright-kept rate on ``rows`` (convention gltf, prior 0.5) is >= rule
    (0 when none is: keep every file)."""
    ups = CONVENTIONS["gltf"]
    up_rows = [r for r in rows if conventional(r, ups)]
    keep_min = 0.0
    for t in np.concatenate([np.logspace(-8, -1, 71), np.arange(0.105, 0.951, 0.005)]):
        if np.mean([decide(r, ups, calib, 0.5, t)[0] for r in up_rows]) >= rule:
            keep_min = float(t)
    return keep_min


def cross_validate(rows: list[dict], features, rule: float, folds: int = 5) -> dict:
    """Asset-grouped k-fold: fit the file_up model and keep_file_min on k-1 folds, replay the held-out fold;
    pooled upright-kept and rotated -> upright rates (convention gltf, prior 0.5) and the held-out log-loss."""
    keys = sorted({(r["set"], r["asset"]) for r in rows})
    fold = {keys[k]: i % folds for i, k in enumerate(np.random.default_rng(0).permutation(len(keys)))}
    ups, out, nll = CONVENTIONS["gltf"], [], 0.0
    for f in range(folds):
        train = [r for r in rows if fold[(r["set"], r["asset"])] != f]
        test = [r for r in rows if fold[(r["set"], r["asset"])] == f]
        calib = {"file_up": fit_file_up(train, features), "model_up": {"a": 1.0, "b": 0.0}}
        t = choose_keep_min(train, calib, rule)
        out += [(conventional(r, ups), decide(r, ups, calib, 0.5, t)[0]) for r in test]
        x, y = _file_up_data(test, features)
        z = x @ np.asarray(calib["file_up"]["w"]) + calib["file_up"]["b"] + cc._logit(float(np.mean(y)))
        nll += float(np.sum(np.logaddexp(0.0, z) - y * z))
    up = np.array([o[0] for o in out])
    ok = np.array([o[1] for o in out])
    return {"features": list(features), "upright_kept": float(ok[up].mean()), "rotated_upright": float(ok[~up].mean()),
            "log_loss": nll / (2 * len(rows))}


def fit(rows: list[dict], rule: float = KEEP_RULE, candidates=None) -> dict:
    """The calibration and keep_file_min from validation rows (refuses rows of a test set).

    1. The ``file_up`` features: among ``candidates`` (``FEATURE_SETS``) the one with the best asset-grouped
       cross-validated rotated -> upright rate at the rule (ties: lower log-loss), then refitted on all rows:
       logistic regression of "this axis is the true up" on the evidence of every row's +Y and +Z, with the
       data's base rate as an offset (so ``b`` is prior-free; the funnel adds logit(prior / #ups)).
    2. ``keep_file_min``: the largest threshold whose upright-kept rate on the rows (convention gltf, prior 0.5)
       is >= ``rule``.
    3. ``model_up``: Platt scaling of logit(p_model) -> the model's up is right, over the rows the rule rotates."""
    bad = sorted({r["set"] for r in rows if SETS.get(r["set"], ("test",))[0] != "validation"})
    if bad:
        raise SystemExit(f"fit reads validation sets only; these are not: {bad}")
    fitted_for = [json.loads(t) for t in {json.dumps(r["scores"], sort_keys=True) for r in rows}]
    if len(fitted_for) != 1:
        raise SystemExit(f"the rows come from {len(fitted_for)} different canonicalizers: {fitted_for}")
    cands = [cross_validate(rows, f, rule) for f in (candidates or FEATURE_SETS)]
    best = max(cands, key=lambda c: (round(c["rotated_upright"], 3), -c["log_loss"]))
    calib = {"format": cc.CALIBRATION_FORMAT, "fitted_for": fitted_for[0],
             "file_up": fit_file_up(rows, best["features"]), "model_up": {"a": 1.0, "b": 0.0}}
    keep_min = choose_keep_min(rows, calib, rule)
    rotated = [r for r in rows if not decide(r, CONVENTIONS["gltf"], calib, 0.5, keep_min)[2]]
    if len(rotated) >= 10:
        xm = np.vectorize(cc._logit)(np.array([r["p_model"] for r in rotated]))
        ym = np.array([r["model_up_err"] <= evaluate.UP_TOL_DEG for r in rotated], float)
        am, bm = _platt(xm, ym, np.zeros(len(xm)))
        calib["model_up"] = {"a": am, "b": bm}
    calib.update(keep_file_min=keep_min, rule=f"largest keep_file_min with validation upright kept >= {rule} "
                 "(convention gltf, prior 0.5)", candidates=cands,
                 sets={s: sum(r["set"] == s for r in rows) for s in sorted({r["set"] for r in rows})},
                 assets=len({(r["set"], r["asset"]) for r in rows}), rows=len(rows), model_up_rows=len(rotated))
    return calib


def wilson(k: int, n: int) -> tuple[float, float]:
    if n == 0:
        return float("nan"), float("nan")
    ci = binomtest(k, n).proportion_ci(0.95, method="wilson")
    return float(ci.low), float(ci.high)


def ece(conf: np.ndarray, ok: np.ndarray, w: np.ndarray, bins: int = ECE_BINS) -> float:
    """Weighted expected calibration error over equal-width confidence bins."""
    idx = np.minimum((conf * bins).astype(int), bins - 1)
    total, w = 0.0, w / w.sum()
    for b in range(bins):
        m = idx == b
        if m.any():
            total += abs(np.average(conf[m], weights=w[m]) - np.average(ok[m], weights=w[m])) * w[m].sum()
    return float(total)


def replay(rows: list[dict], ups, calib: dict, prior: float, keep_min: float) -> dict[str, np.ndarray]:
    """The decision on every row, as arrays: ``up`` (the conventional up is the true up), ``ok`` (the output is
    upright), ``conf`` (its confidence), ``kept`` (the file pose was kept) and ``w``, the weights of the ECE and of
    ``selective`` (the conventional-upright cases carry the prior's share)."""
    res = [decide(r, ups, calib, prior, keep_min) for r in rows]
    up = np.array([conventional(r, ups) for r in rows], bool)
    return {"up": up, "ok": np.array([x[0] for x in res], bool), "conf": np.array([x[1] for x in res], float),
            "kept": np.array([x[2] for x in res], bool),
            "w": np.where(up, prior / max(up.sum(), 1), (1 - prior) / max((~up).sum(), 1))}


def rates(rows: list[dict], ups, calib: dict, prior: float, keep_min: float) -> dict:
    """Upright kept / rotated -> upright (with Wilson intervals), the model alone on the same cases, and the ECE."""
    d = replay(rows, ups, calib, prior, keep_min)
    up, ok = d["up"], d["ok"]
    model_ok = np.array([r["model_up_err"] <= evaluate.UP_TOL_DEG for r in rows])
    out = {"n": len(rows), "assets": len({(r["set"], r["asset"]) for r in rows})}
    rand = np.array([r["case"] == "random" for r in rows], bool)
    for key, m in (("upright_kept", up), ("rotated_upright", ~up), ("rotated_quarter", ~up & ~rand),
                   ("rotated_random", ~up & rand)):
        k, n = int(ok[m].sum()), int(m.sum())
        out[key] = (k, n, *wilson(k, n))
        out[f"model_{key}"] = (int(model_ok[m].sum()), n, *wilson(int(model_ok[m].sum()), n))
    out["ece"] = ece(d["conf"], ok.astype(float), d["w"]) if len(rows) else float("nan")
    out["kept"] = float(d["kept"].mean()) if len(rows) else float("nan")
    return out


def selective(rows: list[dict], ups, calib: dict, prior: float, keep_min: float,
              thresholds=SELECTIVE_THRESHOLDS) -> list[tuple[float, float, float]]:
    """What ``min_confidence`` with ``on_low_confidence: reject`` buys: (threshold, share of objects kept, share of
    the kept ones upright) per threshold, the cases weighed as for the ECE (conventional-upright ones carry the
    prior's share)."""
    d = replay(rows, ups, calib, prior, keep_min)
    ok, conf, w = d["ok"].astype(float), d["conf"], d["w"]
    out = []
    for t in thresholds:
        m = conf >= t
        out.append((float(t), float(w[m].sum() / w.sum()), float(np.average(ok[m], weights=w[m])) if m.any()
                    else float("nan")))
    return out


def _cell(t) -> str:
    k, n, lo, hi = t
    return f"{k}/{n} = {k / n:.3f} [{lo:.3f}, {hi:.3f}]" if n else "-"


def _short(t) -> str:
    k, n = t[:2]
    return f"{k}/{n} = {k / n:.3f}" if n else "-"


def compare(rows: list[dict], base: list[dict], resamples: int = 10_000, seed: int = 0) -> dict[str, dict]:
    """Model-alone up accuracy of ``rows`` against ``base`` (the same cases scored by another canonicalizer), per
    set: the paired difference and its 95% bootstrap interval with the *asset* as the unit (an asset's cases are
    not independent), so a small set's interval shows how much of a move is noise.

    Cases are matched by (set, asset, case kind, order within the kind); a case missing from either side is an
    error. Returns {set: {"assets", "cases", "acc", "base_acc", "diff", "low", "high"}}."""
    def keyed(rs):
        out, seen = {}, {}
        for r in rs:
            k = (r["set"], r["asset"], r["case"])
            seen[k] = seen.get(k, -1) + 1
            out[k + (seen[k],)] = float(r["model_up_err"]) <= evaluate.UP_TOL_DEG
        return out
    a, b = keyed(rows), keyed(base)
    if a.keys() != b.keys():
        raise ValueError(f"the two row sets hold different cases ({len(a.keys() ^ b.keys())} unmatched)")
    res = {}
    for name in sorted({k[0] for k in a}):
        per = {}
        for k in a:
            if k[0] == name:
                per.setdefault(k[1], []).append((a[k], b[k]))
        hits = np.array([np.mean(v, axis=0) for v in per.values()])       # (assets, 2): each asset's hit rates
        w = np.array([len(v) for v in per.values()], float)
        d = hits[:, 0] - hits[:, 1]
        if len(d) > 1 and np.ptp(d) > 0:
            ci = bootstrap((d, w), lambda x, ww, axis=-1: np.sum(x * ww, axis) / np.sum(ww, axis), paired=True,
                           n_resamples=resamples, random_state=seed, vectorized=True).confidence_interval
            low, high = float(ci.low), float(ci.high)
        else:                                                               # every asset moved alike: no spread
            low = high = float(np.sum(d * w) / np.sum(w))
        res[name] = {"assets": len(per), "cases": int(w.sum()), "acc": float(np.sum(hits[:, 0] * w) / w.sum()),
                     "base_acc": float(np.sum(hits[:, 1] * w) / w.sum()), "diff": float(np.sum(d * w) / w.sum()),
                     "low": low, "high": high}
    return res


def pivot_assets(rows: list[dict]) -> set | None:
    """The (set, asset) pairs whose file keeps its origin at the middle of its base: the origin cue marks the true up
    of the asset's upright case. None for rows without the ``origin`` evidence (an older scorer)."""
    up = [r for r in rows if r["case"] == "upright"]
    if not up or any("origin" not in r["ev_y"] for r in up):
        return None
    return {(r["set"], r["asset"]) for r in up if r["ev_y"]["origin"] > 0}


def report(rows: list[dict], convention: str, calib: dict, prior: float, keep_min: float) -> str:
    ups = CONVENTIONS[convention]
    lines = [f"convention {convention} (conventional ups {', '.join(ups)}), prior {prior}, keep_file_min {keep_min}",
             "", "| set | group | assets | cases | upright kept | rotated -> upright | of them quarter turns | "
             "of them random turns | model alone: kept | model alone: rotated | ECE |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for s in sorted({r["set"] for r in rows}):
        rs = [r for r in rows if r["set"] == s]
        groups = [("all", rs)] + [(c or "-", [r for r in rs if r["category"] == c])
                                  for c in sorted({r["category"] for r in rs})]
        for g, grs in groups if len(groups) > 2 else groups[:1]:
            m = rates(grs, ups, calib, prior, keep_min)
            lines.append(f"| {s} | {g} | {m['assets']} | {m['n']} | {_cell(m['upright_kept'])} | "
                         f"{_cell(m['rotated_upright'])} | {_short(m['rotated_quarter'])} | "
                         f"{_short(m['rotated_random'])} | {_cell(m['model_upright_kept'])} | "
                         f"{_cell(m['model_rotated_upright'])} | {m['ece']:.3f} |")
    pivot = pivot_assets(rows)
    if pivot is not None:         # rows of a version with the origin cue
        lines += ["", "by the file's origin (at the middle of the base in the upright file: `origin_base`, or not):", "",
                  "| set | group | assets | cases | upright kept | rotated -> upright | model alone: kept | "
                  "model alone: rotated | ECE |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for s in sorted({r["set"] for r in rows}):
            for g, on in (("pivot at the base", True), ("no pivot", False)):
                grs = [r for r in rows if r["set"] == s and ((r["set"], r["asset"]) in pivot) == on]
                if grs:
                    m = rates(grs, ups, calib, prior, keep_min)
                    lines.append(f"| {s} | {g} | {m['assets']} | {m['n']} | {_cell(m['upright_kept'])} | "
                                 f"{_cell(m['rotated_upright'])} | {_cell(m['model_upright_kept'])} | "
                                 f"{_cell(m['model_rotated_upright'])} | {m['ece']:.3f} |")
    lines += ["", f"on_low_confidence: reject (objects kept / upright among them; prior {prior}):", "",
              "| set | " + " | ".join(f"min_confidence {t}" for t in SELECTIVE_THRESHOLDS) + " |",
              "| --- |" + " --- |" * len(SELECTIVE_THRESHOLDS)]
    for s in sorted({r["set"] for r in rows}):
        sel = selective([r for r in rows if r["set"] == s], ups, calib, prior, keep_min)
        lines.append(f"| {s} | " + " | ".join(f"{cov:.3f} / {acc:.3f}" for _, cov, acc in sel) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="the canonicalizer's validation / test protocol")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sc = sub.add_parser("score", help="run the canonicalizer on every case of a set, one JSON row per case")
    sc.add_argument("--set", required=True, choices=sorted(SETS))
    sc.add_argument("--data", default="", help="the set's folder (folder sets) or the corpus (corpus)")
    sc.add_argument("--out", required=True)
    sc.add_argument("--n-rot", type=int, default=2)
    sc.add_argument("--seed", type=int, default=20_000)
    sc.add_argument("--every", type=int, default=1, help="every k-th asset of the set")
    evaluate.add_canonicalizer_args(sc)
    fi = sub.add_parser("fit", help="fit the calibration and keep_file_min on validation rows")
    fi.add_argument("--rows", required=True, help="comma-separated JSONL files of validation sets")
    fi.add_argument("--write", action="store_true", help=f"write {cc.DEFAULT_CALIBRATION}")
    rp = sub.add_parser("report", help="rates, intervals and ECE of the shipped decision on rows")
    rp.add_argument("--rows", required=True)
    rp.add_argument("--convention", default="gltf", choices=sorted(CONVENTIONS))
    rp.add_argument("--prior", type=float, default=cc.CanonicalizeConfig.upright_prior)
    rp.add_argument("--keep-file-min", type=float, default=-1.0, help="< 0: the calibration's fitted value")
    rp.add_argument("--calibration", default="", help="a canon-calibration-v1 JSON ('' = the shipped one)")
    cp = sub.add_parser("compare", help="model-alone up accuracy of one canonicalizer's rows against another's, "
                        "paired per asset, with bootstrap intervals")
    cp.add_argument("--rows", required=True)
    cp.add_argument("--base", required=True, help="the same cases scored by the canonicalizer to compare against")
    a = ap.parse_args(argv)
    if a.cmd == "compare":
        print("| set | assets | cases | model alone up | base | difference [95% bootstrap over assets] |")
        print("| --- | --- | --- | --- | --- | --- |")
        for name, m in compare(read_rows(a.rows), read_rows(a.base)).items():
            print(f"| {name} | {m['assets']} | {m['cases']} | {m['acc']:.4f} | {m['base_acc']:.4f} | "
                  f"{m['diff']:+.4f} [{m['low']:+.4f}, {m['high']:+.4f}] |")
        return 0
    if a.cmd == "score":
        canon = evaluate.canonicalizers(["ensemble"], a)["ensemble"]
        n = 0
        with open(a.out, "w") as fh:
            for row in score_set(a.set, canon, a.data, a.n_rot, a.seed, a.every, a.sample_seed):
                fh.write(json.dumps(row) + "\n")
                n += 1
        print(f"{a.set}: {n} rows -> {a.out}")
    elif a.cmd == "fit":
        calib = fit(read_rows(a.rows))
        calib["command"] = "python -m curation.canon.training.protocol fit --rows " + a.rows + " --write"
        print(json.dumps(calib, indent=1))
        if a.write:
            Path(cc.DEFAULT_CALIBRATION).write_text(json.dumps(calib, indent=1) + "\n")
    else:
        calib = cc.load_calibration(a.calibration or cc.DEFAULT_CALIBRATION)
        rows = read_rows(a.rows)
        other = {r["set"] for r in rows if r["scores"] != calib["fitted_for"]}
        if other:
            raise SystemExit(f"rows of {sorted(other)} were scored by another canonicalizer than the calibration's "
                             f"{calib['fitted_for']}")
        keep_min = a.keep_file_min if a.keep_file_min >= 0 else float(calib["keep_file_min"])
        print(report(rows, a.convention, calib, a.prior, keep_min))
    return 0


if __name__ == "__main__":
    sys.exit(main())
