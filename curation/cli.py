"""The ``curate`` command: synth, run, one, config, inspect, report, export, card.

``curate run`` starts a local Ray unless a cluster address is known (under
``ray job submit`` Ray sets ``RAY_ADDRESS``, and the run joins that cluster).
Exit status: 0 when every input has exactly one ledger row, 1 otherwise, 2 for
a usage or configuration error (raised before any work starts).
"""

import argparse
import json
import sys
from pathlib import Path

from curation.errors import ConfigError
from curation.io.storage import StorageError


def _config(args):
    from curation.config import load_config

    overrides = list(args.set or [])
    if getattr(args, "in_process", False):
        overrides.append("engine.in_process=true")
    return load_config(args.config, overrides)


def cmd_config(args) -> int:
    from curation.config import dump_yaml, fingerprint

    cfg = _config(args)
    print(f"# fingerprint: {fingerprint(cfg)}")
    print(dump_yaml(cfg), end="")
    return 0


def cmd_synth(args) -> int:
    from curation.tools.synth import write_sample_corpus

    items = write_sample_corpus(args.output, seed=args.seed)
    print(f"wrote {len(items)} objects to {args.output} (manifest: {Path(args.output) / 'manifest.jsonl'})")
    return 0


def _read_uids(path: str | None) -> list[str] | None:
    """The ids of a ``--uids`` file: one a line; blank lines and lines starting with ``#`` skipped."""
    if path is None:
        return None
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"--uids {path!r}: cannot read it ({e})") from None
    uids = [s for s in (line.strip() for line in text.splitlines()) if s and not s.startswith("#")]
    if not uids:
        raise ConfigError(f"--uids {path!r} lists no id; give one uid per line")
    return uids


def _command_line(args) -> str:
    """This ``curate`` invocation as one shell line (recorded in the run folder's commands.log)."""
    import shlex

    return shlex.join(["curate", *(args.argv or [])])


def cmd_run(args) -> int:
    from curation.engine import driver as engine
    from curation.engine.ledger import read_ledger
    from curation.outputs.report import FUNNEL_COLUMNS, format_funnel, funnel

    if args.limit is not None and args.limit < 1:
        raise ConfigError(f"--limit {args.limit}: give a positive number of inputs")
    cfg = _config(args)
    check = engine.run(cfg, args.input, args.output, uids=_read_uids(args.uids), limit=args.limit,
                       command=_command_line(args))
    print()
    print(format_funnel(funnel(read_ledger(args.output, columns=FUNNEL_COLUMNS))))
    ok = not (check["missing"] or check["duplicated"] or check["shard_duplicates"] or check["accepted_not_in_shards"]
              or check["engine_error"])
    print()
    print(f"wall seconds: {check['seconds']:.1f}   ledger complete: {'yes' if ok else 'NO'} "
          f"({check['inputs']} inputs, {len(check['missing'])} missing, {len(check['duplicated'])} duplicated, "
          f"{check['shard_duplicates']} duplicate shard rows)")
    if check["engine_error"]:
        print(f"the run stopped early: {check['engine_error']}; rerun the same command to retry the lost objects")
    return 0 if ok else 1


def cmd_one(args) -> int:
    from curation.engine.driver import run_one

    rec = run_one(_config(args), args.path, isolate=not args.no_isolate)
    summary = {"source_uri": rec.source_uri, "uid": rec.uid, "status": rec.status, "reason": rec.reason,
               "message": rec.message, "seconds": rec.seconds, "metrics": rec.metrics,
               "info": {k: v for k, v in rec.info.items() if not isinstance(v, bytes)},
               "peak_rss_mb": rec.peak_rss_mb}
    print(json.dumps(summary, indent=2, default=str))
    return 0


def cmd_inspect(args) -> int:
    from curation.outputs.inspect import inspect_path

    print(inspect_path(args.path, png=args.png, uid=args.uid))
    return 0


def cmd_report(args) -> int:
    from curation.engine.ledger import read_ledger
    from curation.outputs.report import FUNNEL_COLUMNS, as_json, format_funnel, funnel

    f = funnel(read_ledger(args.output, columns=FUNNEL_COLUMNS))
    print(as_json(f) if args.json else format_funnel(f))
    if args.html:
        from curation.outputs.html import write_html_report

        path = write_html_report(args.output, args.html, source_thumbnails=not args.no_source_thumbnails)
        print(f"wrote {path}", file=sys.stderr)
    return 0


def cmd_export(args) -> int:
    from curation.outputs.export import export_hunyuan21, export_ultrashape

    command = ["curate", "export", args.output, "--to", args.to, "--format", args.format,
               "--val-fraction", str(args.val_fraction)]
    if args.format == "ultrashape":
        command += ["--seed", str(args.seed)] + ["--resample-with-replacement"] * args.resample_with_replacement
        command += ["--no-renders"] * args.no_renders
    else:
        command += ["--clip", str(args.clip)]
    if args.format == "ultrashape":
        if args.clip:
            raise ConfigError("--clip is for --format hunyuan21; the UltraShape loaders clip to tsdf_threshold")
        n = export_ultrashape(args.output, args.to, val_fraction=args.val_fraction, seed=args.seed,
                              resample=args.resample_with_replacement, renders=not args.no_renders,
                              command=command)
    else:
        n = export_hunyuan21(args.output, args.to, clip=args.clip, val_fraction=args.val_fraction, command=command)
    print(f"exported {n} objects to {args.to} ({args.format} layout)")
    return 0


def cmd_card(args) -> int:
    from curation.outputs.card import dataset_card

    text = dataset_card(args.output)
    if args.to:
        from curation.io.storage import write_file

        write_file(args.to, text.encode())    # a local path or an s3:// gs:// hf:// URL
    else:
        print(text, end="")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="curate", description="UltraShape-style 3D data curation")
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("synth", help="write a generated sample corpus (closed, holes, sheets, parts, ...)")
    s.add_argument("--output", required=True)
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(fn=cmd_synth)

    for name, fn, hlp in (("run", cmd_run, "run the funnel over a folder or manifest"),
                          ("one", cmd_one, "run one file through the funnel (no Ray) and print its record")):
        r = sub.add_parser(name, help=hlp)
        if name == "run":
            r.add_argument("--input", required=True, help="a folder of meshes, or a manifest (.parquet/.csv/.jsonl)")
            r.add_argument("--output", required=True)
            r.add_argument("--in-process", action="store_true", help="run without Ray (debugging)")
            r.add_argument("--uids", metavar="FILE", help="run only the inputs whose uid (or uri, or manifest "
                           "sha256) is listed in FILE, one a line (lines starting with '#' are skipped)")
            r.add_argument("--limit", type=int, metavar="N", help="run at most the first N (selected) inputs")
        else:
            r.add_argument("path")
            r.add_argument("--no-isolate", action="store_true", help="run in this process (for a debugger)")
        r.add_argument("--config", help="a YAML run config (default: built-in defaults, see configs/default.yaml)")
        r.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key (repeatable)")
        r.set_defaults(fn=fn)

    c = sub.add_parser("config", help="print the resolved run config (defaults + --config + --set)")
    c.add_argument("--config")
    c.add_argument("--set", action="append", metavar="KEY=VALUE")
    c.set_defaults(fn=cmd_config)

    i = sub.add_parser("inspect", help="describe a shard or an output folder; --png draws one object")
    i.add_argument("path")
    i.add_argument("--png", help="write a picture of one object's surface points and SDF slice")
    i.add_argument("--uid", help="which object to draw (default: the first)")
    i.set_defaults(fn=cmd_inspect)

    rp = sub.add_parser("report", help="the funnel table of an output folder")
    rp.add_argument("output")
    rp.add_argument("--json", action="store_true")
    rp.add_argument("--html", metavar="FILE", help="also write a self-contained HTML report (plots, thumbnails, "
                    "threshold explorer)")
    rp.add_argument("--no-source-thumbnails", action="store_true",
                    help="do not render rejected objects' sources for the HTML thumbnails")
    rp.set_defaults(fn=cmd_report)

    e = sub.add_parser("export", help="write the layout a public trainer reads (UltraShape-1.0 or Hunyuan3D-2.1)")
    e.add_argument("output", help="a curate run output folder")
    e.add_argument("--to", required=True)
    e.add_argument("--format", choices=("ultrashape", "hunyuan21"), default="ultrashape")
    e.add_argument("--clip", type=float, default=0.0,
                   help="hunyuan21: clip the (negated) SDF to +-CLIP (0 = no clip)")
    e.add_argument("--val-fraction", type=float, default=0.0)
    e.add_argument("--resample-with-replacement", action="store_true",
                   help="ultrashape: draw sets shorter than the loaders need with replacement (in export.json)")
    e.add_argument("--seed", type=int, default=0, help="ultrashape: seed of --resample-with-replacement")
    e.add_argument("--no-renders", action="store_true", help="ultrashape: no render.json or views (VAE training only)")
    e.set_defaults(fn=cmd_export)

    cd = sub.add_parser("card", help="a Markdown dataset card of an output folder")
    cd.add_argument("output")
    cd.add_argument("--to", metavar="FILE", help="write the card here (default: print it)")
    cd.set_defaults(fn=cmd_card)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return args.fn(args)
    except ConfigError as e:
        print(f"curate: {e}", file=sys.stderr)
        return 2
    except StorageError as e:   # the output's object storage kept failing: nothing is lost, rerun to resume
        print(f"curate: storage error: {e}; rerun the same command to resume", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
