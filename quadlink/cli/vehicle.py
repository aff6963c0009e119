"""``quadlink vehicle``: run the built-in vehicle (a stand-in PX4 quadrotor, pass-through mixer).

    quadlink vehicle --connect udpin:0.0.0.0:14540                       # one link for bridge and GCS
    quadlink vehicle --connect udpin:0.0.0.0:14540 --sim udpin:0.0.0.0:14560   # separate bridge link

Exit codes: 0 normal end, 2 bad usage (connection string, port in use).
"""

from __future__ import annotations

import argparse
import json
import sys


def add_parser(sub: argparse._SubParsersAction) -> None:
    from quadlink.gcs.live import add_live_args
    from quadlink.log.runlog import add_log_args

    p = sub.add_parser("vehicle", help="run the built-in vehicle: a stand-in PX4 quadrotor over MAVLink")
    p.add_argument("--connect", action="append", required=True,
                   help="GCS/offboard-side connection (repeatable), e.g. udpin:0.0.0.0:14540")
    p.add_argument("--sim", default=None, help="bridge-side connection (default: the first --connect)")
    p.add_argument("--baud", type=int, default=None, help="serial baud rate")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    p.add_argument("--no-preflight", action="store_true", help="allow arming without HIL_SENSOR data")
    p.add_argument("--signing-key", default=None, help="key file, hex or passphrase (else $QUADLINK_SIGNING_KEY)")
    p.add_argument("--require-signing", action="store_true", help="drop unsigned frames")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    add_live_args(p)
    add_log_args(p)
    p.set_defaults(func=run)


def open_links(conns: list[str], args, source_system: int, source_component: int):
    """Open links for CLI use; bad strings / busy ports -> UsageError."""
    from quadlink.cli.main import UsageError
    from quadlink.link import load_signing_key, open_link

    try:
        key = load_signing_key(args.signing_key) if getattr(args, "signing_key", None) else None
    except (ValueError, OSError) as exc:
        raise UsageError(f"signing key: {exc}") from None
    links = []
    try:
        for c in conns:
            links.append(open_link(c, baud=args.baud, source_system=source_system, source_component=source_component,
                                   signing_key=key, require_signing=getattr(args, "require_signing", False)))
    except (ValueError, ConnectionError) as exc:
        for ln in links:
            ln.close()
        raise UsageError(str(exc)) from None
    return links


def run(args: argparse.Namespace) -> int:
    from quadlink.vehicle import BuiltinVehicle

    if not 1 <= args.sysid <= 255:
        from quadlink.cli.main import UsageError
        raise UsageError(f"--sysid must be 1..255, got {args.sysid}")
    conns = list(args.connect) + ([args.sim] if args.sim else [])
    links = open_links(conns, args, args.sysid, 1)
    gcs, sim = (links[:-1], links[-1]) if args.sim else (links, None)

    from quadlink.gcs.live import LiveSession
    from quadlink.log.runlog import open_run_logger

    logger = open_run_logger(args, "vehicle", links=links)
    live = LiveSession(args, f"quadlink vehicle sysid {args.sysid}", links, stream=sys.stderr if args.json else None)
    v = BuiltinVehicle(gcs, sim_link=sim, sysid=args.sysid, preflight_checks=not args.no_preflight,
                       on_event=live.on_event)
    print(f"built-in vehicle sysid {args.sysid} on {', '.join(ln.name for ln in links)}",
          file=sys.stderr if args.json else sys.stdout, flush=True)
    live.watch_vehicle(v)
    live.start()
    try:
        v.run(duration_s=args.duration, should_stop=live.poll)
    except KeyboardInterrupt:
        pass
    finally:
        live.close()
        for ln in links:
            ln.close()
        if logger is not None:
            logger.close()
    st = v.status()
    if args.json:
        print(json.dumps(st))
    else:
        for k in ("armed", "mode", "hil_sensor", "targets_accepted", "targets_rejected", "failsafes", "commands"):
            print(f"{k:18s} {st[k]}")
    return 0
