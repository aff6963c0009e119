"""``quadlink`` entry point: one command, subcommands in their own modules.

Each subcommand module ``quadlink/cli/<name>.py`` defines ``add_parser(subparsers)`` (which registers
its parser and sets ``func``) and the function it sets, ``run(args) -> int``. Modules load lazily, so a
subcommand's heavy imports cost nothing to the others.

Exit codes (DESIGN.md): 0 success, 1 a failed check, 2 bad usage or bad input (one-line reason on
stderr). ``--json`` prints one JSON object as the last line of stdout.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys

from quadlink import __version__

# Subcommand -> module. A module that is not present (yet) is simply not offered.
SUBCOMMANDS: dict[str, str] = {
    "sim": "quadlink.cli.sim",
    "gains": "quadlink.cli.gains",
    "analyze": "quadlink.cli.analyze",
    "hil": "quadlink.cli.hil",
    "vehicle": "quadlink.cli.vehicle",
    "offboard": "quadlink.cli.offboard",
    "status": "quadlink.cli.status",
    "params": "quadlink.cli.params",
    "identify": "quadlink.cli.identify",
    "thrust-stand": "quadlink.cli.thrust_stand",
    "replay": "quadlink.cli.replay",
    "convert": "quadlink.cli.convert",
    "estimate": "quadlink.cli.estimate",
    "log": "quadlink.cli.log",
    "report": "quadlink.cli.report",
    "batch": "quadlink.cli.batch",
    "airframe": "quadlink.cli.airframe",
}


class UsageError(Exception):
    """Bad usage or bad input: exit code 2 with a one-line reason."""


def json_safe(o):
    """``o`` with NaN/inf floats replaced by None (JSON has neither), recursively through dicts and lists."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: json_safe(v) for k, v in o.items()}
    if isinstance(o, list):
        return [json_safe(v) for v in o]
    return o


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="quadlink",
        description="Quadrotor HIL bridge, offboard EKF + LQR, and thrust-stand identification.",
    )
    parser.add_argument("--version", action="version", version=f"quadlink {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for modname in SUBCOMMANDS.values():
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name == modname:
                continue
            raise
        mod.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"quadlink {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"quadlink {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
