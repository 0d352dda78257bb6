"""The dataset report as one self-contained HTML page (``curate report OUT --html FILE``).

Sections: the funnel (inputs -> each stage -> accepted) and the reasons table; per-stage
time distributions; thumbnails of accepted objects (their stored condition renders) and of
each rejection reason (the source rendered at report time with the funnel's own loader,
normalizer and renderer, since rejected objects have no stored renders); for every gate
score that one threshold decides, its distribution with the run's threshold marked and a
threshold explorer (plain inline JS over the ledger's stored ``metrics``: move a threshold,
see how many scored objects pass and which flip, no rerun); license counts.

Plots are Plotly figures with plotly.js inlined once, so the page needs no server and no
network. Everything the page shows is read from the run folder: the ledger, the samples
shards' ``render_png`` column, ``config.yaml`` and ``fingerprint.txt``.
"""

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

from curation.outputs.report import funnel

# (ledger metric, config section, config key, the object passes when `value OP threshold`, reason code)
# Only rules that one threshold decides; composite rules (primitive, ground plane, VAE fragments) are left out.
GATE_RULES = [
    ("geometry.area", "geometry", "min_area", ">=", "filter.geometry.degenerate"),
    ("geometry.extent_mid", "geometry", "min_middle_extent", ">=", "filter.geometry.degenerate"),
    ("geometry.thickness", "geometry", "thin_max_thickness", ">=", "filter.geometry.thin_shell"),
    ("geometry.occupied_voxels", "geometry", "min_occupied_voxels", ">=", "filter.geometry.too_few_voxels"),
    ("geometry.n_parts", "geometry", "max_parts", "<=", "filter.geometry.too_many_parts"),
    ("geometry.n_scene_objects", "geometry", "max_scene_objects", "<=", "filter.geometry.scene_like"),
    ("vae.chamfer", "vae", "max_chamfer", "<=", "filter.vae.far"),
    ("vae.iou", "vae", "min_iou", ">=", "filter.vae.far"),
    ("vlm.quality", "vlm", "min_quality", ">=", "filter.vlm.low_quality"),
    ("canonicalize.confidence", "canonicalize", "min_confidence", ">=", "canonicalize.low_confidence"),
]
THUMBS_ACCEPTED = 8
THUMBS_PER_REASON = 4
THUMB_PX = 128


def stage_of(reason: str | None) -> str:
    """The funnel step that decided a reason code (``filter.geometry.x`` -> geometry, ``error.*`` -> errors)."""
    if not reason:
        return "accepted"
    head, _, rest = reason.partition(".")
    if head == "filter":
        return rest.split(".")[0]
    return {"error": "errors", "input": "inputs"}.get(head, head)


def funnel_steps(rows: list[dict], stages: list[str]) -> list[tuple[str, int]]:
    """[(step, objects left after it)], from ``inputs`` through each stage that ran, dedup and errors, to ``accepted``.

    ``rows``: ledger rows as dicts; ``stages``: ``engine.stages`` in order. A rejection is charged to
    the step its reason code names (:func:`stage_of`); ``error.*`` failures to ``errors``.
    """
    removed, ran = {}, set()
    for r in rows:
        ran.update(k for k, _ in (r["seconds"] or []))
        if r["status"] != "accepted":
            removed[stage_of(r["reason"])] = removed.get(stage_of(r["reason"]), 0) + 1
    stages = [s for s in stages if s in removed or s in ran]  # a stage no object ran (disabled) is left out
    order = stages + ["dedup", "errors"]
    order += sorted(k for k in removed if k not in order)
    left, steps = len(rows), [("inputs", len(rows))]
    for s in order:
        if s in removed or s in stages:
            left -= removed.get(s, 0)
            steps.append((s, left))
    steps.append(("accepted", sum(r["status"] == "accepted" for r in rows)))
    return steps


def gate_scores(rows: list[dict], cfg) -> list[dict]:
    """Per rule with stored scores: metric, threshold, op, reason and [uid, value, status, reason] per scored object."""
    out = []
    for metric, section, key, op, code in GATE_RULES:
        scored = [[r["uid"] or r["source_uri"], m[metric], r["status"], r["reason"]]
                  for r in rows if (m := r["metrics"]) and metric in m]
        if scored:
            sec = getattr(cfg, section)
            out.append({"metric": metric, "key": f"{section}.{key}", "threshold": float(getattr(sec, key)), "op": op,
                        "reason": code, "score_only": bool(getattr(sec, "score_only", False)), "objects": scored})
    return out


def _png_uri(data: bytes, px: int = THUMB_PX) -> str:
    from PIL import Image

    img = Image.open(io.BytesIO(data))
    img.thumbnail((px, px))
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def accepted_thumbnails(run, n: int = THUMBS_ACCEPTED) -> list[tuple[str, str]]:
    """[(uid, data URI)] of the first stored render of up to ``n`` accepted objects."""
    from curation.io.storage import folder

    out = []
    run = folder(run)
    for shard in run.glob("samples"):
        pf = run.parquet_file(shard)
        for g in range(pf.num_row_groups):
            tbl = pf.read_row_group(g, columns=["uid", "render_png"])
            for uid, pngs in zip(tbl.column("uid").to_pylist(), tbl.column("render_png").to_pylist()):
                if pngs:
                    out.append((uid, _png_uri(pngs[0])))
                if len(out) >= n:
                    return out
    return out


def source_thumbnail(source_uri: str, cfg) -> str:
    """A data URI of the source asset rendered from the front (load -> normalize -> render); raises on failure."""
    from curation.constants import MESH_EXTENSIONS
    from curation.io import storage
    from curation.io.ids import local_path
    from curation import render
    from curation.io.load import load_mesh
    from curation.geometry.normalize import normalize

    path = local_path(source_uri)
    fetched = storage.read_object(path, cfg.load.max_bytes, MESH_EXTENSIONS) if storage.is_remote(path) else None
    asset, _ = load_mesh(path if isinstance(path, str) else path.decode("utf-8", "surrogateescape"), cfg.load, fetched)
    v, _, _, _ = normalize(asset.vertices, cfg.normalize)
    asset.vertices = v  # the asset is this function's own copy, loaded just above
    cams = render.orbit_cameras(1, 20.0, cfg.render.distance)
    img = render.render_views(v, asset.faces, cams, cfg.render.fov_deg, THUMB_PX, asset=asset, cfg=cfg.render)[0]
    if int(img[..., 3].max()) == 0:
        raise ValueError("nothing visible")
    return _png_uri(render.encode_png(img))


def rejected_thumbnails(rows: list[dict], cfg, per_reason: int = THUMBS_PER_REASON, render_sources: bool = True):
    """{reason: [(uid, data URI or None, note)]} for up to ``per_reason`` objects of each non-accepted reason."""
    out = {}
    for r in sorted(rows, key=lambda r: (r["reason"] or "", r["source_uri"])):
        if r["status"] == "accepted" or len(out.setdefault(r["reason"], [])) >= per_reason:
            continue
        uri, note = None, r["message"] or ""
        # no source render for load.* (no geometry) nor failed objects (their source may crash or hang a process)
        if render_sources and r["status"] == "rejected" and not (r["reason"] or "").startswith("load."):
            try:
                uri = source_thumbnail(r["source_uri"], cfg)
            except Exception as exc:  # a report must not die on one unreadable source
                note = f"no picture: {type(exc).__name__}: {exc}"
        out[r["reason"]].append((r["uid"] or r["source_uri"], uri, note))
    return out


# --- the page ------------------------------------------------------------------

def _clean(v):
    return None if v is None or not np.isfinite(v) else float(v)


def _div(fig, div_id: str) -> str:
    import plotly.io as pio

    fig.update_layout(margin=dict(l=40, r=20, t=40, b=40), template="plotly_white")
    return pio.to_html(fig, include_plotlyjs=False, full_html=False, div_id=div_id,
                       config={"displaylogo": False, "responsive": True})


def _funnel_fig(steps):
    import plotly.graph_objects as go

    return go.Figure(go.Funnel(y=[s for s, _ in steps], x=[n for _, n in steps], textinfo="value+percent initial",
                               textposition="inside", textfont=dict(size=14), marker_color="#457b9d"),
                     layout=dict(title="objects left after each step", height=100 + 40 * len(steps)))


def _reasons_fig(by_reason: dict):
    import plotly.graph_objects as go

    items = sorted(by_reason.items(), key=lambda kv: kv[1])
    colors = ["#2a9d8f" if k == "accepted" else "#e76f51" if k.startswith("rejected") else "#e9c46a" for k, _ in items]
    return go.Figure(go.Bar(x=[v for _, v in items], y=[k for k, _ in items], orientation="h", marker_color=colors),
                     layout=dict(title="status:reason", height=120 + 26 * len(items)))


def _times_fig(rows: list[dict]):
    import plotly.graph_objects as go

    per = {}
    for r in rows:
        for k, v in r["seconds"] or []:
            per.setdefault(k, []).append(v)
    fig = go.Figure([go.Box(x=v, name=k, orientation="h", boxpoints="outliers") for k, v in per.items()])
    fig.update_layout(title="seconds per object, by stage", xaxis_type="log", showlegend=False,
                      height=120 + 40 * len(per))
    return fig


def _gate_fig(g: dict):
    import plotly.graph_objects as go

    vals = [v for _, v, _, _ in g["objects"] if v is not None]
    fig = go.Figure(go.Histogram(x=vals, nbinsx=40, marker_color="#264653"))
    for dash, color in (("dash", "#d62828"), ("dot", "#1d71f2")):  # shapes[0]: the run's; shapes[1]: the explorer's
        fig.add_shape(type="line", x0=g["threshold"], x1=g["threshold"], y0=0, y1=1, yref="paper",
                      line=dict(color=color, dash=dash, width=2))
    mode = ", score-only: recorded, not enforced" if g["score_only"] else ""
    fig.update_layout(title=f"{g['metric']} (passes when {g['op']} {g['key']} = {g['threshold']:g}{mode})", height=280,
                      bargap=0.05)
    return fig


def _licenses_fig(lic: dict):
    import plotly.graph_objects as go

    names = sorted(lic)
    return go.Figure([go.Bar(name="inputs", x=names, y=[lic[n][0] for n in names]),
                      go.Bar(name="accepted", x=names, y=[lic[n][1] for n in names])],
                     layout=dict(title="objects per license", barmode="group", height=320))


def _thumb(uid: str, uri: str | None, note: str = "") -> str:
    img = f'<img src="{uri}" alt="{html.escape(uid)}">' if uri else '<div class="noimg">no picture</div>'
    return (f'<figure>{img}<figcaption title="{html.escape(uid)}">{html.escape(uid[:24])}'
            f'{"<br><small>" + html.escape(note[:120]) + "</small>" if note else ""}</figcaption></figure>')


def _table(head: list[str], rows: list[list]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def license_counts(rows: list[dict]) -> dict[str, list[int]]:
    """{license: [inputs, accepted]}; a null license counts as ``(unknown)``."""
    lic = {}
    for r in rows:
        c = lic.setdefault(r["license"] or "(unknown)", [0, 0])
        c[0] += 1
        c[1] += r["status"] == "accepted"
    return lic


def build_html(run_dir: str, source_thumbnails: bool = True) -> str:
    """The report page of a run folder, as one HTML string with every script and image inline."""
    from plotly.offline import get_plotlyjs

    from curation.config import load_config
    from curation.engine.ledger import current_rows, read_ledger
    from schemas.reasons import REASONS

    from curation.io.storage import Folder

    run = Folder(run_dir)
    cfg = _run_config(run, load_config)
    tbl, _ = current_rows(read_ledger(run))
    rows = tbl.to_pylist() if tbl is not None else []
    for r in rows:
        r["metrics"] = {k: _clean(v) for k, v in (r["metrics"] or [])}
    f = funnel(tbl)
    steps = funnel_steps(rows, list(cfg.engine.stages))
    gates = gate_scores(rows, cfg)
    lic = license_counts(rows)
    fp = run.read_text(run / "fingerprint.txt").strip() if run.is_file(run / "fingerprint.txt") else "?"
    reasons = [[k.split(":")[0], k.partition(":")[2] or "-", v, REASONS.get(k.partition(":")[2], "")]
               for k, v in f["by_reason"].items()]
    parts = [f"<h1>Dataset report</h1><p class='meta'>run <code>{html.escape(run.resolved().uri)}</code> · "
             f"fingerprint <code>{html.escape(fp)}</code> · {f['rows']} inputs · "
             f"{f['by_status'].get('accepted', 0)} accepted · {f['by_status'].get('rejected', 0)} rejected · "
             f"{f['by_status'].get('failed', 0)} failed</p>",
             "<section id='funnel'><h2>Funnel</h2>", _div(_funnel_fig(steps), "plot-funnel"),
             _div(_reasons_fig(f["by_reason"]), "plot-reasons"),
             _table(["status", "reason", "count", "meaning"], reasons), "</section>",
             "<section id='times'><h2>Time per stage</h2>", _div(_times_fig(rows), "plot-times"), "</section>",
             "<section id='thumbs'><h2>Thumbnails</h2><h3>accepted</h3><div class='grid'>",
             "".join(_thumb(u, d) for u, d in accepted_thumbnails(run)) or "<p>no stored renders</p>", "</div>"]
    for reason, items in rejected_thumbnails(rows, cfg, render_sources=source_thumbnails).items():
        parts += [f"<h3>{html.escape(str(reason))}</h3><div class='grid'>", "".join(_thumb(*t) for t in items),
                  "</div>"]
    parts.append("</section><section id='gates'><h2>Gate scores and the threshold explorer</h2>")
    if gates:
        opts = "".join(f"<option value='{i}'>{html.escape(g['metric'])} ({html.escape(g['key'])})</option>"
                       for i, g in enumerate(gates))
        parts.append(f"<div id='explorer'><p><select id='explorer-gate'>{opts}"
                     "</select> threshold <input id='explorer-slider' type='range'> "
                     "<input id='explorer-threshold' type='number' step='any'></p><p class='big'>"
                     "<span id='explorer-keep'></span> of <span id='explorer-scored'></span> scored objects pass "
                     "(at the run's threshold: <span id='explorer-keep-run'></span>); "
                     "<span id='explorer-flip-count'></span> flip:</p><ul id='explorer-flips'></ul>"
                     "<p class='meta'>red dashed: the run's threshold; blue dotted: the explorer's</p></div>")
    parts += [_div(_gate_fig(g), f"plot-gate-{i}") for i, g in enumerate(gates)] or ["<p>no gate scores stored</p>"]
    parts.append("</section>")
    parts += ["<section id='licenses'><h2>Licenses</h2>", _div(_licenses_fig(lic), "plot-licenses"),
              _table(["license", "inputs", "accepted"], [[k, *v] for k, v in sorted(lic.items())]), "</section>"]
    data = json.dumps(gates, allow_nan=False).replace("</", "<\\/")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>Dataset report</title>"
            f"<style>{_CSS}</style><script>{get_plotlyjs()}</script></head><body>{''.join(parts)}"
            f"<script type='application/json' id='gate-data'>{data}</script><script>{_JS}</script></body></html>")


def _run_config(run, load_config):
    """The run's stored config; one on object storage is read through a local copy (the loader takes a path)."""
    if run.local:
        return load_config(run / "config.yaml")
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        local = Path(d) / "config.yaml"
        local.write_text(run.read_text(run / "config.yaml"))
        return load_config(local)


def write_html_report(run_dir: str, path: str, source_thumbnails: bool = True) -> Path:
    """Write :func:`build_html` of ``run_dir`` to ``path`` (a local path or an object-storage URL); returns it."""
    from curation.io import storage

    storage.write_file(path, build_html(run_dir, source_thumbnails=source_thumbnails).encode("utf-8"))
    return path if storage.is_remote(path) else Path(path)


_CSS = """body{font-family:system-ui,sans-serif;margin:24px auto;max-width:1100px;color:#222}
h2{border-bottom:1px solid #ccc;margin-top:32px}.meta{color:#555}table{border-collapse:collapse;margin:8px 0}
td,th{border:1px solid #ddd;padding:3px 8px;text-align:left;font-size:13px}.grid{display:flex;flex-wrap:wrap;gap:8px}
figure{margin:0;width:136px;text-align:center}figure img{width:128px;height:128px;background:#f3f3f3;
border:1px solid #ddd}.noimg{width:128px;height:128px;line-height:128px;background:#eee;color:#888;font-size:12px}
figcaption{font-size:11px;overflow-wrap:anywhere}.big{font-size:18px}#explorer-slider{width:320px;vertical-align:middle}
#explorer-flips{font-family:monospace;font-size:12px;max-height:160px;overflow:auto;margin:0}
#explorer{position:sticky;top:0;z-index:10;background:#fff;border-bottom:1px solid #ccc;padding:4px 0}"""

_JS = r"""
(function () {
  const gates = JSON.parse(document.getElementById('gate-data').textContent);
  if (!gates.length) return;
  const sel = document.getElementById('explorer-gate'), slider = document.getElementById('explorer-slider'),
        box = document.getElementById('explorer-threshold');
  const pass = (v, op, t) => v !== null && (op === '>=' ? v >= t : v <= t);
  function range(g) {
    const vals = g.objects.map(o => o[1]).filter(v => v !== null).concat([g.threshold]);
    const lo = Math.min(...vals), hi = Math.max(...vals);
    slider.min = lo; slider.max = hi; slider.step = (hi - lo) / 400 || 1;
  }
  function update(t) {
    const i = +sel.value, g = gates[i];
    let keep = 0, keepRun = 0;
    const flips = document.getElementById('explorer-flips');
    flips.replaceChildren();
    let nflip = 0;
    for (const [uid, v, status, reason] of g.objects) {
      const now = pass(v, g.op, t), was = pass(v, g.op, g.threshold);
      keep += now; keepRun += was;
      if (now !== was) {
        nflip += 1;
        const li = document.createElement('li');
        li.textContent = (now ? 'would pass: ' : 'would fail: ') + uid + '  ' + g.metric + '=' + v +
                         '  (run: ' + status + (reason ? ' ' + reason : '') + ')';
        flips.appendChild(li);
      }
    }
    document.getElementById('explorer-keep').textContent = keep;
    document.getElementById('explorer-keep-run').textContent = keepRun;
    document.getElementById('explorer-scored').textContent = g.objects.length;
    document.getElementById('explorer-flip-count').textContent = nflip;
    Plotly.relayout('plot-gate-' + i, {'shapes[1].x0': t, 'shapes[1].x1': t});
  }
  sel.addEventListener('change', () => { const g = gates[+sel.value]; range(g); slider.value = box.value = g.threshold;
                                         update(g.threshold); });
  slider.addEventListener('input', () => { box.value = slider.value; update(+slider.value); });
  box.addEventListener('input', () => { if (box.value !== '') { slider.value = box.value; update(+box.value); } });
  range(gates[0]); slider.value = box.value = gates[0].threshold; update(gates[0].threshold);
})();
"""
