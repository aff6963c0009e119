"""``quadlink report RUN.mcap [--out report.html|report.png]``: the plots of a run without Foxglove.

Height and attitude (truth, estimate, setpoint), motors, estimator health (NIS, rejected samples) and,
when the log has MAVLink channels, link statistics. HTML: one self-contained file (embedded PNGs and
a summary table). Default output: RUN.html next to the log.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="plots of a run (height, attitude, motors, estimator, link) to HTML or PNG")
    p.add_argument("log", help="a quadlink MCAP log")
    p.add_argument("--out", default=None, help="report.html or report.png (default: LOG.html)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object (last line)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from quadlink.cli.main import UsageError
    from quadlink.gcs.progress import Busy
    from quadlink.gcs.report import write_report
    from quadlink.log.reader import LogError

    out = Path(args.out) if args.out else Path(args.log).with_suffix(".html")
    if out.suffix.lower() not in (".html", ".htm", ".png"):
        raise UsageError(f"--out {out}: must end in .html or .png")
    try:
        with Busy(f"report {args.log}"):
            s = write_report(args.log, out)
    except (LogError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"{exc.filename or out}: {exc.strerror}") from None
    if args.json:
        print(json.dumps(s, default=float))
    else:
        print(f"wrote {out}")
        for k, v in s.items():
            if k != "out":
                print(f"  {k:30s} {v}")
    return 0
