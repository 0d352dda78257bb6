"""Benchmark of the whole funnel per object: CPU seconds per stage and peak RSS, face budget on and off.

Every (object, variant) runs in its own Python process (``--worker``), one object at a time (one
worker), through the in-process stage chain with the default config (no VLM endpoint, so no VLM
gate) plus the variant's overrides: ``on`` is the default (the flat-box pass, ``repair.flat_tolerance_voxels``
0.025, then the error-bounded face budget, ``repair.max_error`` 1e-4 with the cap ``repair.max_faces`` 2 M),
``prev`` the previous default (no bound, a 400 K cap, for the ratio in the same run), ``noflat`` the default
without the flat-box pass, ``nobudget`` the repair with the flat-box pass and no budget (the un-budgeted
repair), ``off`` neither step (the raw marching-cubes repair). The worker times each stage with
``time.process_time`` and reads its peak RSS after each stage. By default the worker first runs one small object
(a capsule at resolution 256) through the same stages, so the figures are a worker's steady state, as in the
funnel's actor pool, where one process curates thousands of objects: without it (``--cold``) every object also
pays the process's imports and compiled-kernel loads (Open3D's import alone is ~2 CPU-s, the numba caches ~3).
The peak RSS includes the warm-up's.

For objects run both ways, the ``on`` run's budgeted mesh and SDF samples are compared with the ``nobudget``
and ``off`` runs' meshes: F-score@0.005 and Chamfer-L1 between the surfaces (exact point-to-triangle
distances, 30 K samples a side) and, on 20 K near-surface SDF samples (both near sets) with |d| <= 0.05,
the largest and 99th-percentile |d_on - d_full|, the fraction within 1e-4, the same for the magnitudes
(``sdf_abs_*``: | |d_on| - |d_full| |, which the two surfaces' distance bounds whatever the sign test says), and the
sign agreement; and from every vertex of the reference mesh to the budgeted surface, the largest distance
(``vertex_dev_max``) and how many are over 1e-4. ``d_full``: unsigned exact distance to the reference mesh, with the sign of Open3D's inside test
(ray parity, 9 rays, majority).
``--files`` adds any other files (a held-out set: ``--files-n`` of them drawn with ``--files-seed``).

  nice python bench/bench_funnel.py --synth --corpus-subset duck.glb,spot.obj --variants on,prev,nobudget
  python bench/bench_funnel.py --table runs/bench_funnel.jsonl       # the table of earlier runs
  python bench/bench_funnel.py --candidates mesh.npz ...             # the budget's phases (npz: v, f)
  python bench/bench_funnel.py --save-repairs runs/rep a.glb b.obj    # un-budgeted repairs as npz
  python bench/bench_funnel.py --vertex-check runs/rep/*.npz          # the budget with / without feature protection
  python bench/bench_funnel.py --fqms runs/rep/*.npz                  # the compiled FQMS port against pyfqmr
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CODE = Path(os.environ.get("BENCH_FUNNEL_TREE") or REPO)   # the checkout whose curation package a worker measures
sys.path.insert(0, str(CODE))
DEFAULT_CORPUS = REPO.parent / "shared" / "corpus"
# on: the default; prev: the previous default (a 400 K cap, no error bound, no surface bound); noflat: no flat boxes;
# nobudget: the un-budgeted repair (flat boxes on); off: neither, the raw marching-cubes repair
_NOBUDGET = ["repair.max_faces=0", "repair.max_error=0", "repair.max_surface_faces=0"]
VARIANTS = {"on": [], "prev": ["repair.max_error=0", "repair.max_faces=400000", "repair.max_surface_faces=0"],
            "noflat": ["repair.flat_tolerance_voxels=0"], "nobudget": _NOBUDGET,
            "off": _NOBUDGET + ["repair.flat_tolerance_voxels=0"]}
REFERENCES = ("nobudget", "off")
WARM_UP = ["repair.resolution=256"]


def _rss_mb() -> float:
    """This process's peak RSS (VmHWM). Not ru_maxrss: Linux carries that over exec from the forked copy of the
    parent, so a worker would report at least the parent's RSS at the fork."""
    try:
        with open("/proc/self/status") as fh:
            return next(int(ln.split()[1]) for ln in fh if ln.startswith("VmHWM:")) / 1024.0
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _warm_up(variant: str) -> dict:
    """One small object (a capsule, resolution 256) through every stage of this variant, so that the measured
    object pays no import or compiled-kernel load: what a worker in the funnel's actor pool pays once, not per object."""
    import trimesh

    from curation.config import load_config
    from curation.engine.stages import Record, build_stages

    t = time.process_time()
    path = Path(tempfile.mkdtemp(prefix="bench_funnel_warm_")) / "capsule.obj"
    trimesh.creation.capsule(height=0.6, radius=0.2, count=[24, 24]).export(path)
    stages, _ = build_stages(load_config(CODE / "configs" / "default.yaml", VARIANTS[variant] + WARM_UP))
    rec = Record(source_uri=str(path))
    for s in stages:
        s.setup()
        rec = s(rec)
    return {"warm_up_status": "accepted" if rec.is_pending else rec.status, "cpu_warm_up": time.process_time() - t}


def worker(path: str, variant: str, keep: str, warm: str = "1") -> dict:
    """Run one object through the funnel in this process; the per-stage CPU seconds and peak RSS. warm "1": after
    :func:`_warm_up` (the steady state of a worker), "0": cold (the figures include imports and kernel loads)."""
    from curation.config import load_config
    from curation.engine.stages import Record, build_stages, run_chain  # noqa: F401 - run_chain: the same order

    warm_up = _warm_up(variant) if warm == "1" else {}
    cfg = load_config(CODE / "configs" / "default.yaml", VARIANTS[variant])
    stages, _ = build_stages(cfg)
    for s in stages:
        s.setup()
    rec = Record(source_uri=path)
    cpu, rss = {}, {}
    for s in stages:
        t = time.process_time()
        rec = s(rec)
        if s.name in rec.seconds:
            cpu[s.name], rss[s.name] = time.process_time() - t, _rss_mb()
    m = rec.metrics
    out = {"status": "accepted" if rec.is_pending else rec.status, "reason": rec.reason, "message": rec.message[:200],
           "cpu": cpu, "cpu_total": sum(cpu.values()), "rss_mb": rss, "peak_rss_mb": _rss_mb(),
           "faces": m.get("repair.faces_out"), "faces_before": m.get("repair.budget_faces_before"),
           "budgeted": m.get("repair.budget_budgeted"), "fallback": rec.info.get("repair.budget_fallback", ""),
           "error_bounded": m.get("repair.budget_error_bounded"), "faces_bounded": m.get("repair.budget_faces_bounded"),
           "deviation_max": m.get("repair.budget_deviation_max"), "resolution": m.get("repair.resolution"),
           "feature_deviation_max": m.get("repair.budget_feature_deviation_max"),
           "warm": warm == "1", **warm_up}
    if keep and rec.is_pending:
        from curation.io.meshfile import encode_glb, ply_bytes    # the sink's encoding, and binary PLY beside it
        out["mesh_bytes"] = len(encode_glb(rec.vertices, rec.faces))
        out["mesh_bytes_ply"] = len(ply_bytes(rec.vertices, rec.faces))
        near = np.concatenate([rec.out["sdf_near_uniform_points"], rec.out["sdf_near_curvature_points"]])
        vals = np.concatenate([rec.out["sdf_near_uniform_values"], rec.out["sdf_near_curvature_values"]])
        pick = np.random.default_rng(0).choice(len(near), min(20000, len(near)), replace=False)
        np.savez(keep, v=rec.vertices, f=rec.faces, p=near[pick], d=vals[pick], res=m.get("repair.resolution", 1024))
    return out


def compare(on_npz: str, full_npz: str) -> dict:
    """Budgeted (``on``) against un-budgeted (``off``): surface F-score / Chamfer and SDF agreement."""
    from curation.geometry.distance import inside, surface_distance
    from curation.repair.watertight import surface_chamfer
    from curation.sampling.sample import sample_surface

    a, b = np.load(on_npz), np.load(full_npz)
    rng = np.random.default_rng(0)
    pa = sample_surface(a["v"], a["f"], 30000, rng)[0]
    pb = sample_surface(b["v"], b["f"], 30000, rng)[0]
    out = surface_chamfer(pa, pb, (a["v"], a["f"]), (b["v"], b["f"]), (0.005,))
    p, d_on = a["p"].astype(np.float64), a["d"].astype(np.float64)
    unsigned = surface_distance(p, b["v"], b["f"])
    d_full = unsigned * np.where(inside(p, b["v"], b["f"], n_rays=9, n_threads=0), -1.0, 1.0)
    band = (np.abs(d_full) <= 0.05) & (np.abs(d_on) <= 0.05)
    err = np.abs(d_on - d_full)[band]
    err_u = np.abs(np.abs(d_on) - unsigned)[band]      # the magnitude, apart from the reference's ray-parity sign
    dv = surface_distance(b["v"], a["v"], a["f"])     # every vertex of the reference to the budgeted surface
    return {"vertex_dev_max": float(dv.max()), "vertices_over_1e-4": int((dv > 1e-4).sum()),
            "fscore@0.005": out["fscore@0.005"], "chamfer_l1": out["chamfer_l1"], "sdf_err_max": float(err.max()),
            "sdf_err_p99": float(np.quantile(err, 0.99)), "sdf_within_1e-4": float((err <= 1e-4).mean()),
            "sdf_abs_err_max": float(err_u.max()), "sdf_abs_within_1e-4": float((err_u <= 1e-4).mean()),
            "sdf_sign_agree": float((np.sign(d_on) == np.sign(d_full)).mean()), "sdf_points": int(band.sum())}


def run_one(path: str, variant: str, keep: str, limit: float, warm: bool = True, tree: str = "") -> dict:
    """One worker process; tree: another checkout whose curation package it measures ("" = this one)."""
    cmd = [sys.executable, __file__, "--worker", path, variant, keep, "1" if warm else "0"]
    env = {**os.environ, "BENCH_FUNNEL_TREE": tree} if tree else None
    t0 = time.perf_counter()
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=limit, env=env)
        lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
        row = json.loads(lines[-1]) if lines else {"status": "crashed", "message": res.stderr[-300:]}
    except subprocess.TimeoutExpired:
        row = {"status": "timeout"}
    return {"file": path, "variant": variant, "code": "other" if tree else "this", "wall_s": time.perf_counter() - t0,
            **row}


def _q(xs, q):
    xs = [x for x in xs if x is not None]
    return float(np.quantile(xs, q)) if xs else float("nan")


def table(rows: list[dict]) -> None:
    """Medians and p90s per variant and set; the on/off ratio over objects run both ways."""
    sets = sorted({r.get("set", "") for r in rows})
    sets += ["all"] if len(sets) > 1 else []
    stages = ["load", "normalize", "repair", "geometry", "vae", "render", "sample"]

    def label(r):
        return r["variant"] + ("@other" if r.get("code") == "other" else "")

    labels = [v + c for v in VARIANTS for c in ("", "@other")]
    for s in sets:
        for variant in labels:
            rs = [r for r in rows if s in ("all", r.get("set", "")) and label(r) == variant]
            if not rs:
                continue
            ok = [r for r in rs if r["status"] == "accepted"]
            print(f"\n[{s}] {variant}: {len(rs)} objects, {len(ok)} accepted, "
                  f"{sum(r['status'] in ('timeout', 'crashed') or (r.get('reason') or '').startswith('error.') for r in rs)}"
                  f" error/timeout")
            print("  stage        median CPU-s   p90 CPU-s")
            for st in stages:
                vals = [r["cpu"].get(st) for r in rs if "cpu" in r]
                print(f"  {st:12s} {_q(vals, 0.5):11.2f} {_q(vals, 0.9):11.2f}")
            tot = [r.get("cpu_total") for r in rs]
            rss = [r.get("peak_rss_mb") for r in rs]
            print(f"  {'object':12s} {_q(tot, 0.5):11.2f} {_q(tot, 0.9):11.2f}   peak RSS MB median {_q(rss, 0.5):.0f}"
                  f" max {max([x for x in rss if x] or [0]):.0f}")
            faces = [r.get("faces") for r in ok]
            mb = [r.get("mesh_bytes", 0) / 1e6 for r in ok if r.get("mesh_bytes_ply")]
            mb_ply = [r.get("mesh_bytes_ply", 0) / 1e6 for r in ok if r.get("mesh_bytes_ply")]
            repaired = [r for r in rs if r.get("faces_before")]          # every object the repair reached
            print(f"  faces median {_q(faces, 0.5):.0f} (accepted); stored mesh (Draco GLB) MB median {_q(mb, 0.5):.2f} "
                  f"max {max(mb or [0]):.2f}, as binary PLY median {_q(mb_ply, 0.5):.2f}; budget fallbacks {sum(bool(r.get('fallback')) for r in repaired)} of "
                  f"{len(repaired)} repaired; error-bounded {sum(bool(r.get('error_bounded')) for r in repaired)}")
        both = {}
        for r in rows:
            if s in ("all", r.get("set", "")) and "cpu_total" in r:
                both.setdefault(r["file"], {})[label(r)] = r
        for other in ("on@other", "prev", "noflat", "nobudget", "off"):
            twin = [v for v in both.values() if "on" in v and other in v]
            if twin:
                ratio = [p[other]["cpu_total"] / p["on"]["cpu_total"] for p in twin]
                print(f"  {other}/on CPU ratio over {len(twin)} objects: median {_q(ratio, 0.5):.2f} "
                      f"(min {min(ratio):.2f}, max {max(ratio):.2f})")
        for ref in REFERENCES:
            cmp_ = [v["on"][f"compare_{ref}"] for v in both.values() if "on" in v and v["on"].get(f"compare_{ref}")]
            if cmp_:
                print(f"  on vs {ref}, {len(cmp_)} objects:")
            for k in ("vertex_dev_max", "vertices_over_1e-4", "fscore@0.005", "chamfer_l1", "sdf_err_max",
                      "sdf_err_p99", "sdf_within_1e-4", "sdf_abs_err_max", "sdf_abs_within_1e-4", "sdf_sign_agree"):
                vals = [c[k] for c in cmp_ if k in c]
                if vals:
                    print(f"    {k:16s} median {_q(vals, 0.5):.4g}  min {min(vals):.4g}  max {max(vals):.4g}")


def candidates(paths: list[str]) -> None:
    """The budget's two phases on repaired meshes (npz with v, f): faces, CPU-s, two-sided deviation."""
    from curation.repair.simplify import budget_faces, surface_deviation
    from curation.repair.watertight import RepairConfig

    cfg = RepairConfig()
    for p in paths:
        d = np.load(p)
        v, f = d["v"], d["f"]
        for label, cap, err in (("bounded", 0, cfg.max_error), ("capped 400 K", 400_000, 0.0)):
            t = time.process_time()
            bv, bf, m = budget_faces(v, f, cap, err, cfg.max_deviation_voxels * 2.0 / cfg.resolution)
            sec = time.process_time() - t
            d_ub, d_bu = surface_deviation(v, f, bv, bf, 100_000, 1), surface_deviation(bv, bf, v, f, 100_000, 2)
            print(f"{Path(p).name}: {label}: {len(f)} -> {len(bf)} faces in {sec:.1f} CPU-s, fallback "
                  f"'{m['fallback']}'; deviation (100 K samples each way) max {max(d_ub.max(), d_bu.max()):.2e}, "
                  f"p99 {max(np.quantile(d_ub, 0.99), np.quantile(d_bu, 0.99)):.1e}", flush=True)


def save_repairs(out: str, files: list[str]) -> None:
    """The un-budgeted repairs (default config, no face budget, no gate) of files, as out/<stem>.npz (v, f)."""
    from curation.config import load_config
    from curation.engine.stages import Record, build_stages

    stages, _ = build_stages(load_config(CODE / "configs" / "default.yaml", _NOBUDGET + ["geometry.enabled=false"]))
    stages = [s for s in stages if s.name in ("load", "normalize", "repair")]
    for s in stages:
        s.setup()
    Path(out).mkdir(parents=True, exist_ok=True)
    for path in files:
        rec = Record(source_uri=path)
        for s in stages:
            rec = s(rec)
        if rec.is_pending:
            np.savez(Path(out) / f"{Path(path).stem}.npz", v=rec.vertices, f=rec.faces)
        print(f"{Path(path).name}: {rec.status if not rec.is_pending else len(rec.faces)} {rec.reason or ''}", flush=True)


def vertex_check(paths: list[str]) -> None:
    """The default budget with its feature protection and without (``protect_cos`` -2), on saved un-budgeted repairs
    (npz: v, f), in alternating order: faces, CPU-s, and every input vertex's distance to the kept mesh (Open3D)."""
    from curation.geometry.distance import surface_distance
    from curation.repair import simplify
    from curation.repair.watertight import RepairConfig

    cfg, rows = RepairConfig(), []
    for k, p in enumerate(paths):
        d = np.load(p)
        v, f = d["v"], d["f"].astype(np.int64)
        row = {}
        for name in (("protect", "plain") if k % 2 == 0 else ("plain", "protect")):
            cos = simplify.PROTECT_COS if name == "protect" else -2.0        # -2: below every cosine, nothing held
            t = time.process_time()
            bv, bf, m = simplify.budget_faces(v, f, cfg.max_faces, cfg.max_error,
                                              cfg.max_deviation_voxels * 2.0 / cfg.resolution, protect_cos=cos)
            sec = time.process_time() - t
            dv = surface_distance(v, bv, bf)
            row[name] = {"faces": len(bf), "cpu": sec, "bounded": bool(m["error_bounded"]), "over": int((dv > 1e-4).sum()),
                         "max": float(dv.max()), "feature_max": m.get("feature_deviation_max", 0.0)}
        rows.append(row)
        a, b = row["protect"], row["plain"]
        print(f"{Path(p).stem[:32]:32s} {len(f):8d} faces | protect {a['faces']:8d} {a['cpu']:5.1f} s over 1e-4 "
              f"{a['over']:3d} max {a['max']:.1e} | plain {b['faces']:8d} {b['cpu']:5.1f} s over 1e-4 {b['over']:3d} "
              f"max {b['max']:.1e}{'' if a['bounded'] and b['bounded'] else '  (capped: past the bound)'}", flush=True)
    ok = [r for r in rows if r["protect"]["bounded"] and r["plain"]["bounded"]]
    if ok:
        fr = [r["protect"]["faces"] / r["plain"]["faces"] for r in ok]
        cr = [r["protect"]["cpu"] / r["plain"]["cpu"] for r in ok]
        print(f"bounded both ways: {len(ok)}; any vertex over 1e-4: protect {sum(r['protect']['over'] > 0 for r in ok)}, "
              f"plain {sum(r['plain']['over'] > 0 for r in ok)}; faces protect/plain median {_q(fr, 0.5):.3f} "
              f"({min(fr):.2f}-{max(fr):.2f}); CPU protect/plain median {_q(cr, 0.5):.2f} ({min(cr):.2f}-{max(cr):.2f})")


def fqms_check(paths: list[str], reps: int = 1) -> None:
    """The face budget's collapses (the bounded phase with its protected cut and without it, and a cap collapse to a
    tenth of the faces) through the compiled FQMS port (``curation.repair.fqms``) and through pyfqmr, on saved
    un-budgeted repairs (npz: v, f), alternating which runs first: whether the meshes are identical, CPU-s of each."""
    from curation.repair import fqms, simplify
    from curation.repair.watertight import RepairConfig

    cfg, ratios, same = RepairConfig(), [], []
    fqms.simplify(np.eye(3), np.array([[0, 1, 2]]))                       # the numba cache, before any timing
    for k, p in enumerate(paths):
        d = np.load(p)
        v, f = d["v"], d["f"].astype(np.int64)
        protect = simplify.feature_vertices(v, f, simplify.PROTECT_COS)       # what budget_faces holds
        calls = {"bound+protect": (0, cfg.max_error ** 2, 0.0, simplify.BOUNDED_PASSES, protect),
                 "bound": (0, cfg.max_error ** 2, 0.0, simplify.BOUNDED_PASSES, None),
                 "cap": (len(f) // 10, cfg.max_error ** 2, simplify.CAP_GROWTH[0], 100, None)}
        line = []
        for name, args in calls.items():
            cpu, out = {"port": [], "pyfqmr": []}, {}
            for r in range(reps):
                for eng in (("port", "pyfqmr") if (k + r) % 2 == 0 else ("pyfqmr", "port")):
                    fn = fqms.simplify if eng == "port" else fqms.pyfqmr_simplify
                    t = time.process_time()
                    out[eng] = simplify._collapse(v, f, *args, simplify=fn)
                    cpu[eng].append(time.process_time() - t)
            ident = all(np.array_equal(a, b) for a, b in zip(out["port"], out["pyfqmr"]))
            ratio = _q(cpu["port"], 0.5) / _q(cpu["pyfqmr"], 0.5)
            same.append(ident)
            ratios.append(ratio)
            line.append(f"{name} {len(out['port'][1]):8d} faces {'identical' if ident else 'DIFFERENT'} "
                        f"port {_q(cpu['port'], 0.5):5.2f} s pyfqmr {_q(cpu['pyfqmr'], 0.5):5.2f} s ({ratio:.2f})")
        print(f"{Path(p).stem[:28]:28s} {len(f):8d} | " + " | ".join(line), flush=True)
    print(f"{len(paths)} repairs, {len(same)} collapses: identical {sum(same)}; CPU port / pyfqmr median "
          f"{_q(ratios, 0.5):.2f} ({min(ratios):.2f}-{max(ratios):.2f}), medians of {reps} runs each")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worker", nargs="+", help=argparse.SUPPRESS)
    ap.add_argument("--cold", action="store_true", help="no warm-up object first: the figures include the process's "
                    "imports and compiled-kernel loads (~5 CPU-s)")
    ap.add_argument("--corpus", default=str(DEFAULT_CORPUS))
    ap.add_argument("--corpus-subset", default="", help="comma-separated corpus files ('all' for the manifest)")
    ap.add_argument("--synth", action="store_true", help="also the `curate synth` sample corpus")
    ap.add_argument("--synth-subset", default="", help="comma-separated synth files (default all)")
    ap.add_argument("--variants", default="on,off")
    ap.add_argument("--off-subset", default="", help="objects (file names) to run as nobudget / off (default all)")
    ap.add_argument("--files", default="", help="a folder (or a comma-separated list) of other files: a held-out set")
    ap.add_argument("--files-n", type=int, default=0, help="draw this many of --files (0: all)")
    ap.add_argument("--files-seed", type=int, default=0)
    ap.add_argument("--time-limit", type=float, default=900.0)
    ap.add_argument("--out", default=str(REPO / "runs" / "bench_funnel.jsonl"))
    ap.add_argument("--other-tree", default="", help="also run every object and variant on another checkout (e.g. a "
                    "git worktree of the previous commit), in the same run: rows with code 'other'")
    ap.add_argument("--table", nargs="*")
    ap.add_argument("--candidates", nargs="*")
    ap.add_argument("--save-repairs", nargs="+", metavar=("OUT", "FILE"), help="un-budgeted repairs of FILEs as "
                    "OUT/<stem>.npz (for --vertex-check and --candidates)")
    ap.add_argument("--vertex-check", nargs="*", metavar="NPZ", help="the budget with and without its feature "
                    "protection on saved repairs: every input vertex's distance to the kept mesh")
    ap.add_argument("--fqms", nargs="*", metavar="NPZ", help="the compiled FQMS port against pyfqmr on saved "
                    "repairs: identical meshes, CPU of each")
    a = ap.parse_args(argv)
    if a.fqms:
        fqms_check(a.fqms)
        return 0
    if a.save_repairs:
        save_repairs(a.save_repairs[0], a.save_repairs[1:])
        return 0
    if a.vertex_check:
        vertex_check(a.vertex_check)
        return 0
    if a.worker:
        print(json.dumps(worker(*a.worker)))
        return 0
    if a.candidates:
        candidates(a.candidates)
        return 0
    if a.table is not None:
        rows = [json.loads(ln) for p in a.table for ln in Path(p).read_text().splitlines() if ln.strip()]
        table(rows)
        return 0
    objects = _objects(a)
    tmp = Path(tempfile.mkdtemp(prefix="bench_funnel_"))
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    rows = []
    off_only = set(filter(None, a.off_subset.split(",")))
    for set_name, path in objects:
        name = Path(path).name
        keep = {v: str(tmp / f"{abs(hash(path))}_{v}.npz") for v in VARIANTS}
        got = {}
        for variant in a.variants.split(","):
            if variant in REFERENCES and off_only and name not in off_only:
                continue
            if a.other_tree:                                 # the other checkout first, then this one
                other = {"set": set_name, **run_one(path, variant, "", a.time_limit, not a.cold, a.other_tree)}
                got[f"{variant}@other"] = other
            row = {"set": set_name, **run_one(path, variant, keep[variant], a.time_limit, not a.cold)}
            got[variant] = row
        for ref in REFERENCES:
            if "on" in got and ref in got and got["on"]["status"] == got[ref]["status"] == "accepted":
                got["on"][f"compare_{ref}"] = compare(keep["on"], keep[ref])
        for row in got.values():
            rows.append(row)
            with open(a.out, "a") as fh:
                fh.write(json.dumps(row) + "\n")
            print(f"{set_name:6s} {name:28s} {row['variant']:6s} {row['status']:9s} {row.get('reason') or '':22s} "
                  f"CPU {row.get('cpu_total', float('nan')):7.1f} s  RSS {row.get('peak_rss_mb', float('nan')):6.0f} MB"
                  f"  faces {row.get('faces')}", flush=True)
        for f in keep.values():
            if os.path.exists(f):
                os.remove(f)
    table(rows)
    return 0


def _objects(a) -> list[tuple[str, str]]:
    out = []
    if a.corpus_subset:
        import csv
        with open(Path(a.corpus) / "MANIFEST.csv", newline="") as fh:
            files = [r["file"] for r in csv.DictReader(fh)]
        wanted = files if a.corpus_subset == "all" else a.corpus_subset.split(",")
        out += [("corpus", str(Path(a.corpus) / f)) for f in wanted]
    if a.files:
        root = Path(a.files)
        files = sorted(str(p) for p in root.rglob("*") if p.is_file()) if root.is_dir() else a.files.split(",")
        if a.files_n and a.files_n < len(files):
            files = sorted(np.random.default_rng(a.files_seed).choice(files, a.files_n, replace=False).tolist())
        out += [("files", f) for f in files]
    if a.synth:
        from curation.tools.synth import write_sample_corpus
        folder = Path(tempfile.mkdtemp(prefix="bench_funnel_synth_"))
        entries = write_sample_corpus(str(folder))
        names = [Path(e["uri"]).name for e in entries]
        wanted = set(a.synth_subset.split(",")) if a.synth_subset else set(names)
        out += [("synth", str(folder / n)) for n in names if n in wanted]
    return out


if __name__ == "__main__":
    sys.exit(main())
