"""``quadlink convert IN OUT``: autopilot logs (.ulg, DataFlash .bin, .tlog) -> quadlink MCAP, or MCAP -> .tlog."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("convert", help="import .ulg/.bin/.tlog as quadlink MCAP, or export MCAP MAVLink to .tlog",
                       description="IN.ulg|IN.bin|IN.tlog OUT.mcap: sensor topics as the live path logs them plus the "
                                   "autopilot's attitude as /reference/*; IN.mcap OUT.tlog: raw MAVLink channels "
                                   "to a classic telemetry log.")
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--link", help="MCAP -> tlog: only this link's frames (default all)")
    p.add_argument("--direction", choices=["in", "out", "both"], default="both", help="MCAP -> tlog: which direction")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from quadlink.cli.main import UsageError
    from quadlink.log.convert import LogImportError, convert_log, detect_format
    from quadlink.log.reader import LogError

    out = Path(args.output)
    try:
        fmt = detect_format(args.input)
        if out.suffix.lower() == ".tlog":
            if fmt != "mcap":
                raise UsageError(f"{args.input}: a .tlog output needs an MCAP input (got {fmt})")
            from quadlink.log.tlog import export_tlog

            dirs = ("in", "out") if args.direction == "both" else (args.direction,)
            r = export_tlog(args.input, out, link=args.link, directions=dirs)
            res = {"output": r.out, "format": "tlog", "frames": r.frames, "topics": r.topics,
                   "start_unix_s": r.start_unix_s}
            if args.json:
                print(json.dumps(res))
            else:
                print(f"wrote {r.frames} MAVLink frames from {', '.join(r.topics)} to {r.out}")
            return 0
        if out.suffix.lower() != ".mcap":
            raise UsageError(f"{out}: output must end in .mcap (import) or .tlog (export)")
        from quadlink.gcs.progress import Busy

        with Busy(f"convert {args.input}"):
            rep = convert_log(args.input, out, command_line=sys.argv)
    except (LogImportError, LogError) as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"{exc.filename or out}: {exc.strerror}") from None
    res = {"output": rep.out, "source": rep.source, "counts": rep.counts, "warnings": rep.warnings,
           "metadata": rep.metadata}
    if args.json:
        print(json.dumps(res, default=str))
        return 0
    print(f"converted {args.input} ({rep.source}) -> {rep.out}")
    for t, n in sorted(rep.counts.items()):
        print(f"  {t:40s} {n:8d}")
    for w in rep.warnings:
        print(f"warning: {w}")
    return 0
