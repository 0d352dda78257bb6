"""Benchmark of the watertight repair against peers on the real-mesh corpus.

Every (mesh, method) pair runs in its own Python process (``--worker``) under a time limit;
the worker measures its own seconds (wall and CPU) and peak RSS right after the method, then
scores the output the same way for every method:
  watertight + manifold (``check``), Chamfer-L1 and F-score at 0.005 / 0.01 from
  point-to-surface distances (``watertight.surface_chamfer``), exterior parts lost (input parts
  visible from outside whose samples are mostly farther than 0.02 from the output) and inner
  shells left (output parts lying inside another output part, by ray parity).
Meshes are normalized to [-1, 1]^3 with margin 0.01 (bounding-box centre, longest side).

Methods: ours<R> (curation.repair.watertight at resolution R, e.g. ours512, ours1024),
mesh2sdf128 / mesh2sdf256 (fix=True, level 2/size), pcu (point-cloud-utils
make_mesh_watertight, default resolution), pymeshlab (clean + close holes + re-orient),
udf256 (dense 256^3 unsigned distance, marching cubes at level 2/256: the Dora/Hunyuan recipe).

  nice -n 10 python bench/bench_repair.py --peers ours512,mesh2sdf128 --limit 5 --time-limit 300
  python bench/bench_repair.py --table runs/bench_repair.jsonl        # print the table only

Full corpus, one method per run (ours records resolution_used: lower than asked when repair.max_crossings
caps the memory), and the peers on a subset with a per-process limit (a timeout counts as a failure):
  nice -n 10 python bench/bench_repair.py --peers ours1024 --time-limit 300 --out runs/bench_ours1024.jsonl
  nice -n 15 python bench/bench_repair.py --peers mesh2sdf128,pymeshlab,pcu,mesh2sdf256,udf256 \
      --subset duck.glb,spot.obj,... --time-limit 100 --out runs/bench_peers.jsonl
  python bench/bench_repair.py --table runs/bench_peers.jsonl runs/bench_ours1024.jsonl --subset duck.glb,... \
      --peers ours1024,mesh2sdf128,mesh2sdf256,pcu,pymeshlab,udf256
"""

import argparse
import csv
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
sys.path.insert(0, str(REPO))
DEFAULT_CORPUS = REPO.parent / "shared" / "corpus"
PEERS = ("ours512", "ours1024", "mesh2sdf128", "mesh2sdf256", "pcu", "pymeshlab", "udf256")
MARGIN = 0.01
_EXTRA: dict = {}                                            # per-method facts (ours: the resolution used)
LOST_TAU = 0.02


# --- input --------------------------------------------------------------------

def corpus_files(corpus: Path) -> list[str]:
    with open(corpus / "MANIFEST.csv", newline="") as fh:
        return [row["file"] for row in csv.DictReader(fh)]


def load_normalized(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(vertices in [-1+margin, 1-margin], faces) or raise if the file holds no triangles."""
    try:
        from curation.io.load import LoadConfig, load_mesh

        asset, _ = load_mesh(path, LoadConfig())
        v, f = asset.vertices, asset.faces
    except ImportError:
        import trimesh

        m = trimesh.load(path, force="mesh", process=True)
        v, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    if len(f) == 0:
        raise ValueError("no triangles")
    from curation.geometry.normalize import NormalizeConfig, normalize

    return normalize(v, NormalizeConfig(margin=MARGIN))[0], np.asarray(f, np.int64)


# --- methods ------------------------------------------------------------------

def run_method(method: str, v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if method.startswith("ours"):
        from curation.repair.watertight import RepairConfig, make_watertight

        ov, of, m = make_watertight(v, f, RepairConfig(resolution=int(method[4:]), quality_metrics=False))
        _EXTRA.update(resolution_used=m["resolution"], n_crossings=m["n_crossings"])
        return ov, of
    if method.startswith("mesh2sdf"):
        import mesh2sdf

        size, s = int(method[8:]), 0.8                       # mesh2sdf's own example scales to [-0.8, 0.8]
        _, mesh = mesh2sdf.compute(v * s, f, size, fix=True, level=2.0 / size, return_mesh=True)
        return np.asarray(mesh.vertices) / s, np.asarray(mesh.faces, np.int64)   # already in [-1, 1]
    if method == "pcu":
        import point_cloud_utils as pcu

        ov, of = pcu.make_mesh_watertight(v, f)
        return np.asarray(ov, np.float64), np.asarray(of, np.int64)
    if method == "pymeshlab":
        return _pymeshlab(v, f)
    if method == "udf256":
        return _udf_offset(v, f, 256)
    raise SystemExit(f"unknown method {method!r}; choose from {PEERS} or ours<R>")


def _pymeshlab(v, f):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f.astype(np.int32)))
    for name, kw in (("meshing_remove_duplicate_vertices", {}), ("meshing_remove_duplicate_faces", {}),
                     ("meshing_remove_null_faces", {}), ("meshing_repair_non_manifold_edges", {}),
                     ("meshing_repair_non_manifold_vertices", {}),
                     ("meshing_close_holes", {"maxholesize": 100000, "selfintersection": False}),
                     ("meshing_re_orient_faces_coherently", {})):
        try:
            getattr(ms, name)(**kw)
        except Exception:                                    # a filter refusing this mesh: keep going
            pass
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def _udf_offset(v, f, size):
    """Dense size^3 unsigned distance (mesh2sdf's distance, sign dropped), marching cubes at 2/size."""
    import mesh2sdf
    from skimage.measure import marching_cubes

    s = 0.8
    udf = np.abs(mesh2sdf.compute(v * s, f, size, fix=False))
    mv, mf, _, _ = marching_cubes(udf, 2.0 / size)
    return (mv * (2.0 / size) - 1.0) / s, mf[:, ::-1].astype(np.int64)


# --- scoring ------------------------------------------------------------------

def _parts(f: np.ndarray, nv: int) -> np.ndarray:
    """Connected part label per face (faces sharing a vertex)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    nf = len(f)
    g = coo_matrix((np.ones(3 * nf), (np.repeat(np.arange(nf), 3), f.reshape(-1) + nf)), shape=(nf + nv,) * 2)
    return connected_components(g, directed=False)[1][:nf]


def _scene(v, f):
    from curation.geometry.distance import mesh_scene

    return mesh_scene(v, f)


def _dirs() -> np.ndarray:
    d = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1]] + [[x, y, z] for x in (1, -1) for y in (1, -1) for z in (1, -1)], float)
    d = np.concatenate([d[:3], -d[:3], d[3:]])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def exterior_parts_lost(vin, fin, vout, fout, rng, max_parts=300, per_part=40, sc_out=None) -> tuple[int, int]:
    """(exterior input parts, of which lost): visible from outside by some of 14 rays, mostly > LOST_TAU away."""
    from curation.geometry.distance import surface_distance, tensor
    from curation.sampling.sample import sample_surface

    lab = _parts(fin, len(vin))
    area = np.linalg.norm(np.cross(vin[fin[:, 1]] - vin[fin[:, 0]], vin[fin[:, 2]] - vin[fin[:, 0]]), axis=1)
    part_area = np.bincount(lab, area)
    order = np.argsort(-part_area)[:max_parts]
    order = order[part_area[order] > 1e-5 * part_area.sum()]
    sc, dirs = _scene(vin, fin), _dirs()
    pts = [sample_surface(vin, fin[lab == p], per_part, rng)[0] for p in order]
    if not pts:
        return 0, 0
    allp = np.concatenate(pts)
    o = np.repeat(allp, len(dirs), 0) + np.tile(dirs, (len(allp), 1)) * 1e-4
    rays = np.concatenate([o, np.tile(dirs, (len(allp), 1))], 1).astype(np.float32)
    hit = sc.cast_rays(tensor(rays), nthreads=1)["t_hit"].numpy()
    visible = ~np.isfinite(hit).reshape(len(allp), len(dirs)).all(axis=1)
    near = ((surface_distance(allp, scene=sc_out) <= LOST_TAU) if len(fout)
            else np.zeros(len(allp), bool))
    part = np.repeat(np.arange(len(pts)), [len(x) for x in pts])
    n_vis = np.bincount(part, visible, minlength=len(pts))
    n_near = np.bincount(part, visible & near, minlength=len(pts))
    ext = n_vis > 0
    return int(ext.sum()), int((ext & (n_near < 0.5 * n_vis)).sum())


def inner_shells_left(v, f, max_parts=300, sc=None) -> int:
    """Output parts that lie inside another output part (odd number of crossings with the others)."""
    from curation.geometry.distance import tensor

    if len(f) == 0:
        return 0
    lab = _parts(f, len(v))
    n = lab.max() + 1
    if n == 1:
        return 0
    sc = _scene(v, f) if sc is None else sc
    first = np.unique(lab, return_index=True)[1][:max_parts]
    origin = v[f[first]].mean(axis=1)
    dirs = np.tile(np.array([[0.5773, 0.5774, 0.5774]], np.float32), (len(first), 1))
    res = sc.list_intersections(tensor(np.concatenate([origin, dirs], 1)), nthreads=1)
    splits, prim = res["ray_splits"].numpy(), res["primitive_ids"].numpy()
    inner = 0
    for i, part in enumerate(lab[first]):
        hits = prim[splits[i]:splits[i + 1]]
        inner += int((lab[hits] != part).sum() % 2 == 1)
    return inner


def score(vin, fin, vout, fout, n_points: int, seed: int = 0) -> dict:
    from curation.repair.check import check_topology
    from curation.repair.watertight import surface_chamfer
    from curation.sampling.sample import sample_surface

    rng = np.random.default_rng(seed)
    top = check_topology(vout, fout) if len(fout) else {"is_watertight": False, "is_manifold": False,
                                                         "n_components": 0, "volume": 0.0, "n_faces": 0}
    out = {k: top[k] for k in ("is_watertight", "is_manifold", "n_components", "volume", "n_faces")}
    if len(fout) == 0:
        return out
    pa = sample_surface(vout, fout, n_points, rng)[0]
    pb = sample_surface(vin, fin, n_points, rng)[0]
    sc_out = _scene(vout, fout)                               # one BVH of the output for all three
    out.update(surface_chamfer(pa, pb, (vout, fout), (vin, fin), scenes=(sc_out, None)))
    out["exterior_parts"], out["parts_lost"] = exterior_parts_lost(vin, fin, vout, fout, rng, sc_out=sc_out)
    out["inner_shells"] = inner_shells_left(vout, fout, sc=sc_out)
    return out


# --- worker / driver ------------------------------------------------------------

def worker(method: str, path: str, out_json: str, n_points: int) -> None:
    try:
        v, f = load_normalized(path)
    except Exception as exc:                                 # not a triangle mesh: not part of the table
        with open(out_json, "w") as fh:
            json.dump({"skipped": f"{type(exc).__name__}: {exc}"[:200]}, fh)
        return
    t0, c0 = time.perf_counter(), time.process_time()
    ov, of = run_method(method, v, f)
    rec = {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0,
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, "faces_in": int(len(f)), **_EXTRA}
    rec.update(score(v, f, np.asarray(ov, np.float64), np.asarray(of, np.int64), n_points))
    with open(out_json, "w") as fh:
        json.dump(rec, fh)


def run_one(method: str, path: Path, limit: float, n_points: int) -> dict:
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as tmp:
        out = tmp.name
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    cmd = [sys.executable, __file__, "--worker", method, str(path), out, "--metric-points", str(n_points)]
    rec = {"method": method, "mesh": path.name}
    try:
        p = subprocess.run(cmd, env=env, timeout=limit, capture_output=True, text=True)
        if p.returncode == 0:
            rec.update(json.load(open(out)))
            rec["status"] = "skipped" if "skipped" in rec else "ok"
        else:
            rec["status"] = "error"
            rec["error"] = (p.stderr.strip().splitlines() or ["?"])[-1][:300]
    except subprocess.TimeoutExpired:
        rec["status"] = "timeout"
    finally:
        if os.path.exists(out):
            os.unlink(out)
    return rec


def table(records: list[dict]) -> str:
    rows = ["| method | n | ok | watertight+manifold | Chamfer-L1 median | p90 | F@0.005 median | F@0.005 median, strict "
            "| F@0.01 median "
            "| ext. parts lost | inner shells left | CPU s/mesh median | max | wall s median | peak RSS MB median | max |",
            "|" + "---|" * 17]
    records = [r for r in records if r["status"] != "skipped"]
    for m in dict.fromkeys(r["method"] for r in records):
        rs = [r for r in records if r["method"] == m]
        ok = [r for r in rs if r["status"] == "ok"]
        wt = sum(bool(r.get("is_watertight") and r.get("is_manifold")) for r in ok)
        def q(k, p=50, ok=ok):
            return np.percentile([r[k] for r in ok if k in r], p) if any(k in r for r in ok) else float("nan")
        rows.append(f"| {m} | {len(rs)} | {len(ok)} | {wt}/{len(rs)} | {q('chamfer_l1'):.5f} | {q('chamfer_l1', 90):.5f} "
                    f"| {q('fscore@0.005'):.3f} | {_strict_f(rs):.3f} | {q('fscore@0.01'):.3f} "
                    f"| {sum(r.get('parts_lost', 0) for r in ok)}/{sum(r.get('exterior_parts', 0) for r in ok)} "
                    f"| {sum(r.get('inner_shells', 0) for r in ok)} | {q('cpu_seconds'):.2f} | {q('cpu_seconds', 100):.1f} "
                    f"| {q('seconds'):.1f} "
                    f"| {q('peak_rss_mb'):.0f} | {q('peak_rss_mb', 100):.0f} |")
    return "\n".join(rows)


def _strict_f(rs: list[dict]) -> float:
    """Median F@0.005 where a failed or timed-out output, or one that is not watertight and manifold or
    that keeps an inner shell, or that encloses no volume (the task's own requirements), scores 0."""
    vals = [r.get("fscore@0.005", 0.0) if r["status"] == "ok" and r.get("is_watertight") and r.get("is_manifold")
            and r.get("inner_shells", 0) == 0 and r.get("volume", 0.0) > 1e-6 else 0.0 for r in rs]
    return float(np.median(vals)) if vals else float("nan")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worker", nargs=3, metavar=("METHOD", "FILE", "OUT_JSON"), help=argparse.SUPPRESS)
    ap.add_argument("--corpus", type=Path, default=DEFAULT_CORPUS)
    ap.add_argument("--peers", default="ours512,mesh2sdf128,mesh2sdf256,pcu,pymeshlab,udf256",
                    help=f"comma list from {PEERS} (ours<R> for any resolution)")
    ap.add_argument("--subset", default="", help="comma list of corpus file names (default: all)")
    ap.add_argument("--limit", type=int, default=0, help="at most this many meshes")
    ap.add_argument("--time-limit", type=float, default=600.0, help="seconds per (mesh, method) process")
    ap.add_argument("--metric-points", type=int, default=20000)
    ap.add_argument("--out", type=Path, default=REPO / "runs" / "bench_repair.jsonl")
    ap.add_argument("--table", type=Path, nargs="+", help="print the table of existing results files and exit "
                    "(with --subset: only those meshes; with --peers: only those methods, in that order)")
    a = ap.parse_args(argv)
    if a.worker:
        return worker(*a.worker, a.metric_points)
    if a.table:
        recs = [json.loads(line) for fn in a.table for line in open(fn)]
        if a.subset:
            recs = [r for r in recs if r["mesh"] in set(a.subset.split(","))]
        order = {m: i for i, m in enumerate(a.peers.split(","))}
        recs = sorted((r for r in recs if r["method"] in order), key=lambda r: order[r["method"]])
        print(table(recs))
        return
    files = corpus_files(a.corpus)
    if a.subset:
        files = [x for x in files if Path(x).name in set(a.subset.split(",")) or x in set(a.subset.split(","))]
    files = files[:a.limit] if a.limit else files
    a.out.parent.mkdir(parents=True, exist_ok=True)
    records = []
    with open(a.out, "a") as fh:
        for x in files:
            for m in a.peers.split(","):
                rec = run_one(m, a.corpus / x, a.time_limit, a.metric_points)
                records.append(rec)
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                print(json.dumps({k: rec.get(k) for k in ("mesh", "method", "status", "seconds", "is_watertight",
                                                         "chamfer_l1", "fscore@0.005", "parts_lost", "inner_shells")}),
                      flush=True)
    print(table(records))


if __name__ == "__main__":
    main()
