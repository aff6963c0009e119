"""``quadlink sim``: the closed loop in process (default: hover scenario, LQR + EKF, 1 kHz physics)."""

from __future__ import annotations

import argparse
import json
import os
import sys


def add_parser(sub: argparse._SubParsersAction) -> None:
    from quadlink.sim.scenarios import SCENARIOS

    p = sub.add_parser(
        "sim",
        help="fly the built-in plant in closed loop (EKF + controller) in process",
        description="Fly the built-in quadrotor from noisy sensors with quadlink's estimator and controller.",
    )
    p.add_argument("--scenario", default="hover", choices=sorted(SCENARIOS) + ["track-target"],
                   help="what to fly (default hover); track-target: follow a ground robot with the camera "
                        "(Beard §7.4-7.6), with and without feedforward")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default: per scenario)")
    p.add_argument("--seed", type=int, default=0, help="random seed of sensors and turbulence")
    p.add_argument("--controller", default="lqr", choices=["lqr", "pd", "pid"])
    p.add_argument("--estimator", default="ekf", help="ekf (default) or tilt")
    p.add_argument("--airframe", default="quad_x_450", help="built-in airframe name or TOML path")
    p.add_argument("--physics-hz", type=float, default=1000.0)
    p.add_argument("--control-hz", type=float, default=250.0)
    p.add_argument("--realtime", action="store_true", help="pace to the wall clock")
    p.add_argument("--plot", metavar="PNG", help="draw height, attitude, motors and innovations to a PNG")
    p.add_argument("--log", metavar="MCAP", help="write an MCAP log here (default runs/sim-<scenario>-<time>.mcap)")
    p.add_argument("--no-log", action="store_true", help="do not write an MCAP log")
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve the log topics live on ws://127.0.0.1:PORT (default 8765; implies --realtime)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object (last line)")
    p.add_argument("--transport", choices=["inprocess", "mavlink"], default="inprocess",
                   help="inprocess (default) or mavlink: bridge, vehicle and offboard as three processes on 127.0.0.1")
    p.add_argument("--serial-pty", action="store_true",
                   help="with --transport mavlink: bridge <-> vehicle over a pseudo-terminal pair at 921600 baud")
    p.set_defaults(func=run)


def _default_log_path(scenario: str) -> str:
    import time

    os.makedirs("runs", exist_ok=True)
    return os.path.join("runs", f"sim-{scenario}-{time.strftime('%Y%m%d-%H%M%S')}.mcap")


def _format(metrics: dict) -> str:
    lines = []
    for k, v in metrics.items():
        if isinstance(v, dict):
            v = ", ".join(f"{kk} {vv:.3f}" if isinstance(vv, float) else f"{kk} {vv}" for kk, vv in v.items())
        elif isinstance(v, float):
            v = f"{v:.4g}"
        lines.append(f"  {k:30s} {v}")
    return "\n".join(lines)


def _track_target(args: argparse.Namespace) -> int:
    """The camera target-tracking scenario: two runs on the same seed, with and without feedforward."""
    from quadlink.cli.main import UsageError
    from quadlink.vision import track_target_json

    if args.transport != "inprocess" or args.log or args.plot or args.foxglove is not None:
        raise UsageError("track-target runs in process only, without --log/--plot/--foxglove")
    m = track_target_json(seed=args.seed, duration_s=args.duration)
    m = {"scenario": "track-target", **m}
    if args.json:
        print(json.dumps(m, default=float))
    else:
        print("quadlink sim: scenario track-target (follow a ground robot on a curve at 1 m/s, camera + relative EKF)")
        print(_format(m))
    return 1 if m.get("crashed") else 0


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from quadlink.cli.main import UsageError
    from quadlink.sim.runner import ClosedLoop
    from quadlink.sim.scenarios import make_scenario
    from sitl.airframe import AirframeError, load_airframe

    try:
        airframe = load_airframe(args.airframe)
    except AirframeError as exc:
        raise UsageError(str(exc)) from None
    if args.duration is not None and args.duration <= 0:
        raise UsageError("--duration must be > 0")
    if args.scenario == "track-target":
        return _track_target(args)
    scenario = make_scenario(args.scenario)
    if args.transport == "mavlink":
        from quadlink.sim.mavlink_transport import run_cli

        return run_cli(args, airframe, scenario, _format)
    if args.serial_pty:
        raise UsageError("--serial-pty needs --transport mavlink")
    logger = None
    log_path = None
    if not args.no_log:
        try:
            from quadlink.log.session import open_sim_logger
        except ImportError:
            open_sim_logger = None
        if open_sim_logger is not None:
            log_path = args.log or _default_log_path(scenario.name)
            logger = open_sim_logger(log_path, airframe=airframe, args=args)
        elif args.log:
            raise UsageError("MCAP logging is not available in this build")
    if args.foxglove is not None:
        from quadlink.gcs.foxglove_live import open_live_logger

        logger = open_live_logger(args.foxglove, logger)
        args.realtime = True
    loop = ClosedLoop(
        airframe, scenario, controller=args.controller, estimator=args.estimator, seed=args.seed,
        physics_hz=args.physics_hz, control_hz=args.control_hz, logger=logger,
    )
    try:
        result = loop.run(args.duration, realtime=args.realtime)
    finally:
        if logger is not None:
            logger.close()
    m = result.metrics
    if log_path:
        m["log"] = log_path
    if args.plot:
        from quadlink.sim.plot import plot_run

        plot_run(result.series, args.plot, title=f"{scenario.name} / {args.controller}")
        m["plot"] = args.plot
    if not args.json:
        print(f"quadlink sim: scenario {scenario.name} ({scenario.description}), controller {args.controller}")
        print(_format(m))
        verdict = "CRASHED" if m["crashed"] else "ok"
        print(f"result: {verdict}")
    else:
        print(json.dumps(m, default=float))
    sys.stdout.flush()
    return 1 if m["crashed"] else 0
