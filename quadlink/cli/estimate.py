"""``quadlink estimate LOG``: quadlink's EKF on a log's IMU/range/baro/mag, scored against the log's references."""

from __future__ import annotations

import argparse
import json

from quadlink.cli.main import json_safe


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("estimate", help="run quadlink's estimator on a .ulg/.bin/.tlog/.mcap and compare with "
                                        "the autopilot's attitude (and truth)")
    p.add_argument("log")
    p.add_argument("--estimator", default="ekf", help="ekf (default), tilt or complementary")
    p.add_argument("--airframe", default="quad_x_450", help="airframe the estimator assumes (gravity, drag)")
    p.add_argument("--settle", type=float, default=2.0, help="seconds after initialization not scored (default 2)")
    p.add_argument("--csv", metavar="OUT", help="write time_s,roll_rad,pitch_rad,yaw_rad,z_m,vz_m_s")
    p.add_argument("--plot", metavar="PNG", help="plot attitude and height against the references")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _f(v, unit: str) -> str:
    return "n/a" if v is None else f"{v:.3f} {unit}"


def run(args: argparse.Namespace) -> int:
    from quadlink.cli.main import UsageError
    from quadlink.log.convert import LogImportError
    from quadlink.log.estimate import estimate_log, plot, write_csv
    from quadlink.log.reader import LogError
    from sitl.airframe import AirframeError
    from sitl.config import ConfigError

    try:
        res = estimate_log(args.log, estimator=args.estimator, airframe=args.airframe, settle_s=args.settle)
    except (LogImportError, LogError, AirframeError, ConfigError) as exc:
        raise UsageError(str(exc)) from None
    out = res.to_dict()
    if args.csv:
        try:
            write_csv(res, args.csv)
        except OSError as exc:
            raise UsageError(f"--csv {args.csv}: {exc.strerror}") from None
        out["csv"] = args.csv
    if args.plot:
        plot(res, args.plot)
        out["plot"] = args.plot
    if args.json:
        print(json.dumps(json_safe(out)))
        return 0
    ins = ", ".join(f"{k.split('/')[-1]} {v}" for k, v in res.inputs.items())
    print(f"quadlink estimate: {args.log} ({res.source}), estimator {res.estimator}, inputs {ins}")
    if not res.references:
        print("no reference in this log to compare with")
    for src, b in res.references.items():
        star = " (primary)" if src == res.primary else ""
        if not b.get("samples"):
            print(f"  vs {src}{star}: {b.get('note', 'no samples')}")
            continue
        print(f"  vs {src}{star} [{b['source']}], {b['samples']} samples {b['from_s']:.1f}..{b['to_s']:.1f} s: "
              f"roll {_f(b['roll_rms_deg'], 'deg')}, pitch {_f(b['pitch_rms_deg'], 'deg')}, "
              f"yaw {_f(b['yaw_rms_deg'], 'deg')} RMS; height {_f(b['height_rms_m'], 'm')} RMS "
              f"(offset {_f(b['height_offset_m'], 'm')} removed)")
    for w in res.warnings:
        print(f"warning: {w}")
    return 0
