"""``quadlink hil``: the built-in plant as the simulator of a PX4 or ArduPilot vehicle (see docs/hil.md).

    quadlink hil --peer px4-sitl                                   # PX4 SITL: listen on TCP 4560, lockstep
    quadlink hil --peer ardupilot-json                             # ArduPilot SITL --model JSON: UDP 9002
    quadlink hil --peer px4-hitl --connect /dev/ttyACM0 --baud 921600   # real flight controller, SYS_HITL=1

Exit codes: 0 the run ended normally with the peer connected; 1 the peer never showed up (no frame
received); 2 bad usage or input (connection string, airframe, line rate, port in use).
"""

from __future__ import annotations

import argparse
import json
import signal
import threading

PEERS = ("px4-hitl", "px4-sitl", "ardupilot-json")
DEFAULT_CONNECT = {"px4-sitl": "tcpin:127.0.0.1:4560", "ardupilot-json": "udpin:127.0.0.1:9002"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    from quadlink.gcs.live import add_live_args
    from quadlink.log.runlog import add_log_args

    p = sub.add_parser("hil", help="fly the built-in plant as the simulator of PX4 HITL, PX4 SITL or ArduPilot SITL")
    p.add_argument("--peer", required=True, choices=PEERS, help="what is on the other side")
    p.add_argument("--connect", default=None,
                   help="connection: px4-sitl tcpin:HOST:PORT (default tcpin:127.0.0.1:4560); ardupilot-json "
                        "udpin:HOST:PORT (default udpin:127.0.0.1:9002); px4-hitl a serial device "
                        "(/dev/ttyACM0) or udpin:/udpout: (required)")
    p.add_argument("--baud", type=int, default=None, help="serial baud rate (px4-hitl; 921600 recommended)")
    p.add_argument("--airframe", default="quad_x_450", help="built-in airframe name or TOML file")
    p.add_argument("--sensor-rate", type=float, default=250.0, help="HIL_SENSOR rate = lockstep rate [Hz] (PX4)")
    p.add_argument("--gps-rate", type=float, default=10.0, help="HIL_GPS rate [Hz] (PX4)")
    p.add_argument("--duration", type=float, default=None, help="stop after this much simulated time [s]")
    p.add_argument("--channel-map", default=None,
                   help="1-based output channel driving each airframe rotor, e.g. 1,2,3,4 (default: channel i "
                        "-> rotor i; PX4 and ArduPilot quad X use quadlink's rotor order)")
    p.add_argument("--realtime-factor", type=float, default=1.0,
                   help="px4-sitl lockstep pacing: 1 = real time, 0 = as fast as PX4 runs")
    p.add_argument("--state-rate", type=float, default=0.0,
                   help="px4-hitl: also send HIL_STATE_QUATERNION at this rate [Hz] (replaces PX4's estimate!)")
    p.add_argument("--gcs", default=None,
                   help="px4-hitl: forward the board's MAVLink to a ground station and back, e.g. "
                        "udpout:127.0.0.1:14550 (QGroundControl)")
    p.add_argument("--idle-timeout", type=float, default=30.0,
                   help="stop when the peer has been silent this long [s] (px4-sitl, ardupilot-json)")
    p.add_argument("--connect-timeout", type=float, default=None,
                   help="give up when the peer has not shown up after this long [s] (default: wait)")
    p.add_argument("--seed", type=int, default=0, help="sensor noise seed")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    add_live_args(p)
    add_log_args(p)
    p.set_defaults(func=run)


def _human(stats: dict) -> str:
    keys = ("backend", "steps", "frames_in", "frames_out", "bad_frames", "late_steps", "max_lag_s", "armed_time_s",
            "sim_time_s", "wall_time_s", "realtime_factor")
    lines = []
    for k in keys:
        v = stats.get(k)
        lines.append(f"{k:18s} {v:.4g}" if isinstance(v, float) else f"{k:18s} {v}")
    for k, v in sorted(stats.get("extra", {}).items()):
        lines.append(f"{k:18s} {v}")
    return "\n".join(lines)


def build_backend(args: argparse.Namespace):
    """The backend object for parsed arguments; raises UsageError for bad input."""
    from quadlink.cli.main import UsageError
    from quadlink.hil import ArduPilotJsonBackend, Px4HitlBackend, Px4SitlBackend, parse_channel_map
    from quadlink.link import LineRateError, parse_connection
    from sitl.airframe import AirframeError, load_airframe

    try:
        af = load_airframe(args.airframe)
    except AirframeError as exc:
        raise UsageError(str(exc)) from None
    conn = args.connect or DEFAULT_CONNECT.get(args.peer)
    if conn is None:
        raise UsageError("--peer px4-hitl needs --connect (a serial device such as /dev/ttyACM0, or udpin:/udpout:)")
    if args.gcs is not None and args.peer != "px4-hitl":
        raise UsageError("--gcs is for --peer px4-hitl (PX4 and ArduPilot SITL talk to the ground station themselves)")
    n_channels = 32 if args.peer == "ardupilot-json" else 16
    try:
        cmap = parse_channel_map(args.channel_map, af.n_rotors, n_channels)
        spec = parse_connection(conn, baud=args.baud)
        if args.peer == "px4-sitl":
            if spec.kind != "tcpin":
                raise ValueError(f"px4-sitl: PX4 connects to the simulator, so listen with tcpin:HOST:PORT, not {conn}")
            return Px4SitlBackend(af, connect=conn, sensor_rate_hz=args.sensor_rate, gps_rate_hz=args.gps_rate,
                                  channel_map=cmap, seed=args.seed, realtime_factor=args.realtime_factor)
        if args.peer == "ardupilot-json":
            if spec.kind != "udpin":
                raise ValueError(f"ardupilot-json: ArduPilot sends servo packets to us, listen with udpin:HOST:PORT, "
                                 f"not {conn}")
            return ArduPilotJsonBackend(af, host=spec.host, port=spec.port, channel_map=cmap, seed=args.seed)
        return Px4HitlBackend(af, connect=conn, baud=args.baud, sensor_rate_hz=args.sensor_rate,
                              gps_rate_hz=args.gps_rate, state_rate_hz=args.state_rate, channel_map=cmap,
                              seed=args.seed, gcs=args.gcs)
    except (ValueError, LineRateError, ConnectionError) as exc:
        raise UsageError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    from quadlink.cli.main import UsageError

    if args.duration is not None and args.duration <= 0:
        raise UsageError("--duration must be > 0")
    from quadlink.gcs.live import LiveSession
    from quadlink.log.runlog import open_run_logger

    backend = build_backend(args)
    links = [backend.link] if getattr(backend, "link", None) is not None else []  # ArduPilot JSON: no MAVLink
    logger = open_run_logger(args, f"hil-{args.peer}", links=links, airframe=backend.airframe)
    stop = threading.Event()
    stats = None
    live = LiveSession(args, f"quadlink hil {backend.name}", [backend.link] if hasattr(backend, "link") else [])
    live.watch_hil(backend)
    old = signal.signal(signal.SIGINT, lambda *_: stop.set()) if threading.current_thread() is threading.main_thread() \
        else None
    try:
        if not args.json:
            print(f"quadlink hil: {backend.name} on {backend.address}, airframe {backend.airframe.name}; Ctrl-C stops")
        live.start(stop=stop)
        if args.peer == "px4-hitl":
            stats = backend.serve(duration_s=args.duration, stop=stop)
        else:
            stats = backend.serve(duration_s=args.duration, idle_timeout_s=args.idle_timeout,
                                  connect_timeout_s=args.connect_timeout, stop=stop)
    finally:
        live.close()
        backend.close()
        if logger is not None:
            if stats is not None:
                logger.add_metadata("hil_stats", {"stats": stats.as_dict()})
            logger.close()
        if old is not None:
            signal.signal(signal.SIGINT, old)
    out = stats.as_dict()
    out["ok"] = stats.frames_in > 0
    print(_human(out))
    if args.json:
        print(json.dumps(out, default=float))
    return 0 if out["ok"] else 1
