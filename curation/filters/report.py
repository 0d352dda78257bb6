"""Calibration report: run the quality gates over a folder of meshes and write a decision table.

    python -m curation.filters.report --corpus ../shared/corpus --out docs/filters-report.md \
        [--repair-resolution 512] [--render-dir docs/renders --render duck.glb --render fox.glb]

For each mesh (the rows of ``MANIFEST.csv`` when the folder has one, else every mesh
file): load with ``curation.io.load.load_mesh``, normalize (bounding-box centre at the
origin, longest side 2 * (1 - margin)), optionally repair with ``make_watertight`` at
``--repair-resolution`` (0 = score the raw loaded mesh), score and decide the geometric
rules with their default thresholds, time a 2x2 grid render at 256^2 and, when an ONNX
pair is given or shipped, the VAE gate. Writes a Markdown table (scores, verdict, reason,
seconds per gate) and, for ``--render`` names, 2x2 labeled grids as PNG.
A developer tool: it prints progress to stderr.
"""

import argparse
import csv
import dataclasses
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from curation import constants as C
from curation.errors import Reject
from curation.filters.geometry import GeometryFilterConfig, decide_geometry, score_geometry
from curation import render
from curation.io.load import LoadConfig, load_mesh
from curation.geometry.normalize import NormalizeConfig, normalize

GRID_LABELS = ["front (+Z)", "+X", "back (-Z)", "-X"]
COLUMNS = [("n_parts", "parts"), ("n_scene_objects", "objects"), ("thickness", "thick"),
           ("occupied_voxels", "voxels"), ("axis_aligned_frac", "axis"), ("n_face_directions", "dirs"),
           ("hull_fill", "hull"), ("sphere_dev", "sphere"), ("ground_cover", "ground")]


def _files(corpus: Path) -> list[str]:
    manifest = corpus / "MANIFEST.csv"
    if manifest.is_file():
        with open(manifest, newline="") as fh:
            return [row["file"] for row in csv.DictReader(fh)]
    return sorted(str(p.relative_to(corpus)) for p in corpus.rglob("*") if p.suffix.lower() in C.MESH_EXTENSIONS)


def grid_png(vertices, faces, asset=None) -> tuple[bytes, float]:
    """A 2x2 labeled orbit grid at 256^2 (PNG bytes) and the render seconds."""
    t0 = time.perf_counter()
    images = render.render_views(vertices, faces, render.orbit_cameras(4, distance=3.6), 40.0, 256, asset=asset)
    seconds = time.perf_counter() - t0
    return render.grid_image(images, GRID_LABELS), seconds


def _row(path: Path, args, vae) -> dict:
    row = {"file": str(path.relative_to(args.corpus)), "t": {}}
    t0 = time.perf_counter()
    try:
        asset, _ = load_mesh(str(path), LoadConfig())
        v, f = normalize(asset.vertices, NormalizeConfig())[0], asset.faces
    except Reject as exc:
        row.update(verdict=exc.code, detail=exc.detail)
        return row
    row["t"]["load"] = time.perf_counter() - t0
    row["faces_raw"], raw = len(f), (v, f)
    if args.repair_resolution:
        from curation.repair.watertight import RepairConfig, make_watertight
        t0 = time.perf_counter()
        try:
            v, f, _ = make_watertight(v, f, RepairConfig(resolution=args.repair_resolution, quality_metrics=False))
        except Exception as exc:  # noqa: BLE001 - the report records any repair failure per object
            row.update(verdict="repair error", detail=f"{type(exc).__name__}: {exc}"[:120])
            return row
        row["t"]["repair"] = time.perf_counter() - t0
    row["faces"] = len(f)
    t0 = time.perf_counter()
    scores = score_geometry(v, f, GeometryFilterConfig(), parts_mesh=raw if args.repair_resolution else None)
    decision = decide_geometry(scores, GeometryFilterConfig())
    row["t"]["geometry"] = time.perf_counter() - t0
    row.update(scores=scores, verdict=decision.code if decision else "keep", detail=decision.detail if decision else "")
    row["png"], row["t"]["render"] = grid_png(v, f, asset if not args.repair_resolution else None)
    if vae is not None:
        t0 = time.perf_counter()
        vs = vae.score(v, f, None, 0)
        vd = vae.decide(vs)
        row["t"]["vae"] = time.perf_counter() - t0
        row["vae"] = f"{vd.code if vd else 'keep'} (cd {vs['vae_chamfer']:.3f}, iou {vs['vae_iou']:.2f})"
    return row


def _fmt(x) -> str:
    if isinstance(x, float):
        return f"{x:.3f}" if abs(x) < 100 else f"{x:.0f}"
    return str(x)


def _table(rows: list[dict], gates: list[str], has_vae: bool) -> list[str]:
    head = ["file", "faces", "verdict", "reason"] + [c for _, c in COLUMNS] + [f"{g} s" for g in gates]
    head += ["vae"] if has_vae else []
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        s = r.get("scores", {})
        cells = [r["file"], _fmt(r.get("faces", "")), r["verdict"], r.get("detail", "").replace("|", "/")]
        cells += [_fmt(s.get(k, "")) for k, _ in COLUMNS]
        cells += [_fmt(r["t"][g]) if g in r["t"] else "" for g in gates]
        cells += [r.get("vae", "")] if has_vae else []
        out.append("| " + " | ".join(cells) + " |")
    return out


def _summary(rows: list[dict], gates: list[str]) -> list[str]:
    verdicts = {}
    for r in rows:
        verdicts[r["verdict"]] = verdicts.get(r["verdict"], 0) + 1
    out = ["| verdict | objects |", "|---|---|"] + [f"| {k} | {n} |" for k, n in sorted(verdicts.items())]
    out += ["", "| gate | objects | mean s | median s | max s |", "|---|---|---|---|---|"]
    for g in gates:
        ts = [r["t"][g] for r in rows if g in r["t"]]
        if ts:
            out.append(f"| {g} | {len(ts)} | {statistics.mean(ts):.3f} | {statistics.median(ts):.3f} | {max(ts):.3f} |")
    return out


def _vae(args):
    if not (args.vae_encoder or args.vae_decoder):
        return None
    from curation.filters.vae import VaeFilter, VaeFilterConfig
    vae = VaeFilter(VaeFilterConfig(enabled=True, encoder_path=args.vae_encoder, decoder_path=args.vae_decoder))
    vae.setup()
    return vae


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Decision table of the geometric quality rules over a mesh folder.")
    ap.add_argument("--corpus", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True, help="Markdown file to write")
    ap.add_argument("--repair-resolution", type=int, default=0, help="repair first at this resolution (0 = raw)")
    ap.add_argument("--render-dir", type=Path, help="write 2x2 grids of the --render files here")
    ap.add_argument("--render", action="append", default=[], help="corpus file to write a grid of (repeatable)")
    ap.add_argument("--vae-encoder", default="", help="also run the VAE gate with this encoder (and decoder)")
    ap.add_argument("--vae-decoder", default="")
    args = ap.parse_args(argv)
    args.load_before = os.getloadavg()[0]
    vae = _vae(args)
    grid_png(np.zeros((3, 3)), np.zeros((1, 3), np.int64))          # import Open3D outside the timings
    rows = []
    for name in _files(args.corpus):
        print(f"[report] {name}", file=sys.stderr, flush=True)
        rows.append(_row(args.corpus / name, args, vae))
        if name in args.render and "png" in rows[-1] and args.render_dir:
            args.render_dir.mkdir(parents=True, exist_ok=True)
            (args.render_dir / f"{Path(name).stem}.png").write_bytes(rows[-1]["png"])
    gates = ["load"] + (["repair"] if args.repair_resolution else []) + ["geometry", "render"] + \
        (["vae"] if vae else [])
    _write(args, rows, gates, vae is not None)
    return 0


def _write(args, rows, gates, has_vae) -> None:
    cfg = dataclasses.asdict(GeometryFilterConfig())
    mesh = f"repaired with make_watertight at resolution {args.repair_resolution} (parts and scene objects " \
        "counted on the loaded mesh before repair)" if args.repair_resolution \
        else "the RAW loaded mesh (not repaired: volumes of open meshes come from filled 128^3 voxels)"
    lines = [
        "# Geometric quality rules: decision table", "",
        f"Command: `python -m curation.filters.report {' '.join(sys.argv[1:])}`", "",
        f"Input per object: {mesh}, normalized to [-1, 1]. Thresholds: the defaults of GeometryFilterConfig:", "",
        "`" + ", ".join(f"{k}={v}" for k, v in cfg.items()) + "`", "",
        "Seconds are wall time on one core (OMP_NUM_THREADS=1 recommended); render = a 2x2 grid at 256^2. "
        f"Machine load average during the run: {args.load_before:.1f} at the start, "
        f"{os.getloadavg()[0]:.1f} at the end, on {os.cpu_count()} CPUs (timings inflate with load).", "",
        "## Summary", "", *_summary(rows, gates), "", "## Per object", "", *_table(rows, gates, has_vae), "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
