"""A dataset card (Markdown) of a run folder: ``curate card OUT [--to CARD.md]``.

It says what went in (inputs, formats, source bytes, licenses), what came out (accepted,
rejected, failed; shards, rows, samples per object, bytes on disk), the per-license counts,
the resolved config and its fingerprint, the code version (the package and schema versions
stamped in the run's files, and the git commit of the code writing the card), the reasons
table, and the command lines that make, inspect and export the run. Everything is read from
the run folder (ledger, shards' metadata and count columns, ``config.yaml``,
``fingerprint.txt``, ``commands.log``, where ``curate run`` appends each command line that wrote
to the folder); for a folder without that log the run command is rebuilt from the stored config
and the inputs' common folder (``MANIFEST`` in its place when the uids or licenses show that the
run read a manifest).
"""

import os
import subprocess
from pathlib import Path

import pyarrow.compute as pc

from curation.io.storage import Folder, folder as as_folder
from curation.outputs.report import funnel


def _bytes_by_part(run: Folder) -> dict[str, int]:
    """Bytes under each top-level folder of the run (``samples``, ``ledger``, ...) and in all of it (``""``),
    from one listing."""
    out = {"": 0}
    for path, size in run.files():
        out[""] += size
        rel = path.relative_to(run.root).parts
        if len(rel) > 1:
            out[rel[0]] = out.get(rel[0], 0) + size
    return out


def _human(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def _git_commit() -> str:
    """``<commit>`` (``+ local changes`` when the tree is dirty) of this package's checkout, or ``unknown``."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return "unknown (not a git checkout)"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return head.stdout.strip() + (" + local changes" if dirty else "")
    except (OSError, subprocess.TimeoutExpired):
        return "unknown (git not available)"


def shard_summary(run) -> dict:
    """Files, rows, versions and per-object sample counts of the samples shards (count columns only)."""
    run = as_folder(run)
    files = run.glob("samples")
    out = {"files": len(files), "rows": 0, "versions": set(), "counts": {}}
    cols = {"surface": "surface_points", "near (uniform)": "sdf_near_uniform_points",
            "near (curvature)": "sdf_near_curvature_points", "space": "sdf_space_points", "views": "render_png"}
    for f in files:
        md = run.metadata(f)
        out["versions"].add((md.get("schema_version"), md.get("package_version")))
        tbl = run.read_parquet(f, columns=list(cols.values()))
        out["rows"] += tbl.num_rows
        for name, col in cols.items():
            n = pc.fill_null(pc.list_value_length(tbl.column(col)), 0)
            n = pc.divide(n, 3) if col != "render_png" else n
            out["counts"].setdefault(name, []).extend(n.to_pylist())
    return out


def _common_folder(uris: list[str]) -> str:
    paths = [u for u in uris if "://" not in u]
    if not paths:
        return "INPUT"
    try:
        return os.path.commonpath([os.path.dirname(os.path.abspath(p)) for p in paths])
    except ValueError:
        return "INPUT"


def _run_command(rows: list[dict], run) -> list[str]:
    """The ``curate run`` lines recorded in ``commands.log``; for a run without one, a line rebuilt from the
    stored config (a manifest when the ids or licenses show one was used, else the inputs' folder)."""
    run = as_folder(run)
    log = run / "commands.log"
    if run.is_file(log):
        lines = [ln.split("\t", 1) for ln in run.read_text(log).splitlines() if "\t" in ln]
        return [f"# {when}\n{cmd}" for when, cmd in lines]
    folder = _common_folder([r["source_uri"] for r in rows])
    from_manifest = any(r["license"] or (r["uid"] and r["sha256"] and r["uid"] != r["sha256"]) for r in rows)
    tail = f"--output {run} --config {run.url(run / 'config.yaml')}"
    if from_manifest:
        return [f"# the uids and licenses came from a manifest (uri, uid, license); its files lie under {folder}",
                f"curate run --input MANIFEST {tail}"]
    return [f"curate run --input {folder} {tail}"]


def _table(head, rows) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return lines


def dataset_card(run_dir: str) -> str:
    """The Markdown card of a run folder (module docstring)."""
    from curation.outputs.html import license_counts
    from curation.engine.ledger import current_rows, read_ledger
    from schemas.reasons import REASONS

    run = Folder(run_dir).resolved()     # a local folder or an s3:// gs:// hf:// prefix
    tbl, _ = current_rows(read_ledger(run))
    rows = tbl.to_pylist() if tbl is not None else []
    f = funnel(tbl)
    sh = shard_summary(run)
    fp = run.read_text(run / "fingerprint.txt").strip() if run.is_file(run / "fingerprint.txt") else "unknown"
    config = run.read_text(run / "config.yaml") if run.is_file(run / "config.yaml") else ""
    formats, src_bytes = {}, 0.0
    for r in rows:
        m = dict(r["metrics"] or [])
        src_bytes += m.get("load.bytes", 0.0)
        ext = Path(r["source_uri"]).suffix.lower().lstrip(".") or "(none)"
        formats[ext] = formats.get(ext, 0) + 1
    st = f["by_status"]
    L = [f"# Dataset card: {run.name}", "",
         f"Curated by `curate run` (ultrashape-curation) into `{run}`.", "",
         "## What went in", "",
         f"- **{f['rows']} input objects**, {_human(src_bytes)} of source files read "
         "(sum of `load.bytes`; unreadable files count 0)",
         "- formats (by extension): " + ", ".join(f"{k} {v}" for k, v in sorted(formats.items())), "",
         "## What came out", "",
         f"- **{st.get('accepted', 0)} accepted** (training rows), {st.get('rejected', 0)} rejected, "
         f"{st.get('failed', 0)} failed (retried on a rerun)",
         f"- {sh['files']} samples shards, {sh['rows']} rows; per object: " + ", ".join(
             f"{k} {min(v)}" + (f"-{max(v)}" if max(v) != min(v) else "") for k, v in sh["counts"].items() if v), ""]
    sizes = _bytes_by_part(run)
    L += _table(["what", "bytes", "size"], [
        [what, sizes.get(part, 0), _human(sizes.get(part, 0))]
        for what, part in (("samples shards (`samples/`)", "samples"), ("ledger (`ledger/`)", "ledger"),
                           ("watertight meshes (`meshes/`)", "meshes"), ("history (`history/`)", "history"),
                           ("the whole folder", ""))])
    L += ["", "## Licenses", ""]
    L += _table(["license", "inputs", "accepted"], [[k, *v] for k, v in sorted(license_counts(rows).items())])
    L += ["", "## Reasons", ""]
    L += _table(["status", "reason", "count", "meaning"],
                [[k.split(":")[0], f"`{k.partition(':')[2]}`" if ":" in k else "-", v,
                  REASONS.get(k.partition(":")[2], "")] for k, v in f["by_reason"].items()])
    versions = "; ".join(f"schema {s}, package {p}" for s, p in sorted(sh["versions"], key=str)) or "no shards"
    L += ["", "## Code and config", "",
          f"- config fingerprint: `{fp}` (hash of the resolved config, schema version and package version)",
          f"- versions stamped in the shards: {versions}",
          f"- code writing this card: git `{_git_commit()}`", "",
          "The resolved config (`config.yaml`):", "", "```yaml", config.rstrip(), "```", "",
          "## Command lines", "",
          "The run (every `curate run` that wrote to the folder, from its `commands.log`):", "",
          "```bash", *_run_command(rows, run), "```", "",
          "Looking at it and exporting it:", "", "```bash",
          f"curate report {run} --html {run.url(run / 'report.html')}",
          f"curate card {run} --to {run.url(run / 'CARD.md')}",
          f"curate export {run} --to data/dataset --format ultrashape   # UltraShape-1.0 trainers",
          f"curate export {run} --to hunyuan_data --format hunyuan21      # Hunyuan3D-2.1 data layout",
          "```", ""]
    return "\n".join(L)
