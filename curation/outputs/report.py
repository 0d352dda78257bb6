"""The funnel table: counts per status and reason, seconds per stage, from a ledger."""

import json

import numpy as np
import pyarrow as pa


FUNNEL_COLUMNS = ["status", "reason", "seconds", "seconds_total"]   # all that funnel() reads


def funnel(tbl: pa.Table | None) -> dict:
    """Counts per (status, reason) and per-stage seconds (count, median, p90, total) of ledger rows."""
    if tbl is None or tbl.num_rows == 0:
        return {"rows": 0, "by_status": {}, "by_reason": {}, "seconds": {}}
    status = tbl.column("status").to_pylist()
    reason = tbl.column("reason").to_pylist()
    by_status, by_reason = {}, {}
    for s, r in zip(status, reason):
        by_status[s] = by_status.get(s, 0) + 1
        key = f"{s}:{r}" if r else s
        by_reason[key] = by_reason.get(key, 0) + 1
    per_stage = {}
    for row in tbl.column("seconds").to_pylist():
        for k, v in row or []:
            per_stage.setdefault(k, []).append(v)
    totals = [t for t in tbl.column("seconds_total").to_pylist() if t is not None]
    if totals:
        per_stage["(object)"] = totals
    seconds = {k: {"n": len(v), "median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
                   "total": float(np.sum(v))} for k, v in per_stage.items()}
    return {"rows": tbl.num_rows, "by_status": by_status, "by_reason": dict(sorted(by_reason.items())),
            "seconds": seconds}


def format_funnel(f: dict) -> str:
    """The funnel as a plain-text table."""
    lines = [f"objects: {f['rows']}"]
    for s in ("accepted", "rejected", "failed"):
        if s in f["by_status"]:
            lines.append(f"  {s:<9} {f['by_status'][s]:>6}")
    lines.append("")
    lines.append(f"{'status:reason':<44} {'count':>6}")
    for k, v in f["by_reason"].items():
        lines.append(f"{k:<44} {v:>6}")
    if f["seconds"]:
        lines.append("")
        lines.append(f"{'stage':<16} {'n':>5} {'median s':>10} {'p90 s':>10} {'total s':>10}")
        for k, v in f["seconds"].items():
            lines.append(f"{k:<16} {v['n']:>5} {v['median']:>10.3f} {v['p90']:>10.3f} {v['total']:>10.1f}")
    return "\n".join(lines)


def as_json(f: dict) -> str:
    return json.dumps(f, indent=2, sort_keys=True)
