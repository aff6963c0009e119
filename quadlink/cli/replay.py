"""``quadlink replay RUN.mcap [--check]``: feed a log's recorded inputs through the current estimator/controller."""

from __future__ import annotations

import argparse
import json

from quadlink.cli.main import json_safe


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="replay a log through the current estimator/controller (--check compares)",
                       description="Feeds /sensors/* (or a live run's inbound MAVLink) in log order through the "
                                   "current code; --check compares /estimate/state, /control/wrench, /motors/* with "
                                   "the recorded ones (exit 1 when they differ).")
    p.add_argument("log")
    p.add_argument("--check", action="store_true", help="compare recomputed outputs with the recorded ones")
    p.add_argument("--tolerance", type=float, default=1e-9,
                   help="largest allowed error, absolute below 1 and relative above (default 1e-9; 0 = bit-exact)")
    p.add_argument("--speed", type=float, default=None, help="pace at X times real time (default: as fast as possible)")
    p.add_argument("--out", metavar="CONN", help="re-stream the recorded raw MAVLink to a pymavlink connection "
                                                 "(e.g. udpout:127.0.0.1:14550), paced (--speed, default 1)")
    p.add_argument("--override", metavar="JSON", help='metadata overrides, e.g. \'{"controller_config": '
                                                      '{"lqr": {"max_height_m": 0.1}}}\'')
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from quadlink.cli.main import UsageError
    from quadlink.log.reader import LogError
    from quadlink.log.replay import replay_log

    overrides = None
    if args.override:
        try:
            overrides = json.loads(args.override)
        except ValueError as exc:
            raise UsageError(f"--override: not JSON: {exc}") from None
        if not isinstance(overrides, dict):
            raise UsageError("--override: must be a JSON object")
    if args.speed is not None and args.speed <= 0:
        raise UsageError("--speed must be > 0")
    if args.tolerance < 0:
        raise UsageError("--tolerance must be >= 0")
    from quadlink.gcs.progress import Busy

    try:
        with Busy(f"replay {args.log}"):
            rep = replay_log(args.log, check=args.check, tolerance=args.tolerance, speed=args.speed,
                             out_conn=args.out, overrides=overrides)
    except LogError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(json_safe(rep.to_dict())))
    else:
        n_in = sum(rep.inputs.values())
        sp = f"{rep.speed_x:.1f}x real time" if rep.speed_x else ""
        print(f"replayed {n_in} inputs from {rep.input_source} ({rep.log_duration_s:.2f} s of log in "
              f"{rep.wall_s:.2f} s, {sp})" + (f"; sent {rep.frames_sent} MAVLink frames" if args.out else ""))
        if args.check:
            for line in rep.summary_lines():
                print("  " + line)
            print("replay check: " + ("ok" if rep.ok else "FAILED (outputs differ from the recording)"))
    return 0 if (rep.ok or not args.check) else 1
