"""``quadlink offboard``: EKF + controller on the laptop, per-motor commands to the vehicle over MAVLink.

    quadlink offboard --connect udpout:127.0.0.1:14540 --height 1.0          # waits for the operator to arm
    quadlink offboard --connect udpin:0.0.0.0:14540 --arm --max-pwm 1600     # arms the vehicle itself

Never spins motors of a vehicle that was not armed (by the operator, or by ``--arm``). Ctrl-C: motors to
minimum and disarm. Exit codes: 0 ran and stopped normally, 1 the run was cut (tilt, estimator, link
loss) or never reached control, 2 bad usage.
"""

from __future__ import annotations

import argparse
import json
import sys


def add_parser(sub: argparse._SubParsersAction) -> None:
    from quadlink.gcs.live import add_live_args
    from quadlink.log.runlog import add_log_args

    p = sub.add_parser("offboard", help="offboard EKF + LQR over MAVLink: IMU/rangefinder in, motor commands out")
    p.add_argument("--connect", required=True, help="connection to the vehicle, e.g. udpin:0.0.0.0:14540")
    p.add_argument("--baud", type=int, default=None, help="serial baud rate")
    p.add_argument("--airframe", default="quad_x_450", help="built-in airframe name or TOML file")
    p.add_argument("--estimator", default="ekf", help="ekf | tilt | complementary")
    p.add_argument("--controller", default="lqr", help="lqr | pd | pid")
    p.add_argument("--rate", type=float, default=250.0, help="control rate [Hz]")
    p.add_argument("--imu-rate", type=float, default=250.0, help="IMU stream rate requested [Hz]")
    p.add_argument("--range-rate", type=float, default=20.0, help="DISTANCE_SENSOR rate requested [Hz]")
    p.add_argument("--imu-message", default="HIGHRES_IMU", choices=("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU"))
    p.add_argument("--height", type=float, default=1.0, help="hover height setpoint [m]")
    p.add_argument("--output", default="actuator", choices=("actuator", "attitude-target"),
                   help="SET_ACTUATOR_CONTROL_TARGET (default) or SET_ATTITUDE_TARGET (PX4 >= 1.14, ArduPilot)")
    p.add_argument("--arm", action="store_true", help="switch to OFFBOARD and arm the vehicle (else wait)")
    p.add_argument("--max-pwm", type=float, default=None, help="clamp every ESC command to this [µs]")
    p.add_argument("--target-system", type=int, default=None, help="vehicle sysid (default: the first seen)")
    p.add_argument("--sysid", type=int, default=255, help="our MAVLink system id")
    p.add_argument("--signing-key", default=None, help="key file, hex or passphrase (else $QUADLINK_SIGNING_KEY)")
    p.add_argument("--require-signing", action="store_true", help="drop unsigned frames")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    add_live_args(p)
    add_log_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from quadlink.cli.main import UsageError
    from quadlink.cli.vehicle import open_links
    from quadlink.offboard import CONTROL, OffboardRunner
    from quadlink.samples import Setpoint
    from sitl.airframe import AirframeError, load_airframe

    try:
        af = load_airframe(args.airframe)
    except AirframeError as exc:
        raise UsageError(str(exc)) from None
    if args.max_pwm is not None and not af.motor.pwm_min_us <= args.max_pwm:
        raise UsageError(f"--max-pwm {args.max_pwm} is below the airframe's pwm_min {af.motor.pwm_min_us}")
    from quadlink.link import LineRateError, check_line_rate, parse_connection

    try:
        spec = parse_connection(args.connect, baud=args.baud)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if spec.kind == "serial":  # HIGHRES_IMU is 75 bytes on the wire, DISTANCE_SENSOR 51 (full frames)
        try:
            check_line_rate(spec.baud, 75, args.imu_rate + args.range_rate * 51 / 75)
        except LineRateError as exc:
            raise UsageError(f"{args.connect}: {exc}") from None
    (link,) = open_links([args.connect], args, args.sysid, 191)
    from quadlink.gcs.live import LiveSession
    from quadlink.log.runlog import open_run_logger

    logger = open_run_logger(args, "offboard", links=[link], airframe=af)
    live = LiveSession(args, "quadlink offboard", [link], stream=sys.stderr if args.json else sys.stdout)
    on_event, on_stage = live.on_event, None
    if logger is not None:
        topics = {"estimate": "/estimate/state", "setpoint": "/control/setpoint", "wrench": "/control/wrench",
                  "thrusts": "/motors/thrust", "esc": "/motors/command"}

        def on_event(t: float, name: str, detail: str = "") -> None:
            live.on_event(t, name, detail)
            logger.log_event({"time_s": t, "type": name, "detail": str(detail)}, t)

        def on_stage(stage: str, sample) -> None:
            logger.log_sample(topics.get(stage, f"/offboard/{stage}"), sample, getattr(sample, "time_s", 0.0))

    try:
        runner = OffboardRunner(link, af, estimator=args.estimator, controller=args.controller, rate_hz=args.rate,
                                imu_rate_hz=args.imu_rate, range_rate_hz=args.range_rate,
                                imu_message=args.imu_message, setpoint=Setpoint(time_s=0.0, pd_m=-args.height),
                                output=args.output, arm=args.arm, target_system=args.target_system,
                                max_pwm_us=args.max_pwm, on_event=on_event, on_stage=on_stage)
    except ValueError as exc:
        link.close()
        if logger is not None:
            logger.close()
        raise UsageError(str(exc)) from None
    reached_control = False

    def watch():
        nonlocal reached_control
        reached_control = reached_control or runner.state == CONTROL
        return live.poll()

    live.watch_offboard(runner)
    live.start()
    try:
        summary = runner.run(duration_s=args.duration, should_stop=watch)
    except KeyboardInterrupt:
        summary = runner.summary()
    finally:
        live.close()
        link.close()
        if logger is not None:
            logger.close()
    reached_control = reached_control or any(e[1] == "state" and e[2] == CONTROL for e in runner.events)
    summary["reached_control"] = reached_control
    if args.json:
        print(json.dumps(summary))
    else:
        for k in ("state", "stop_reason", "target_system", "imu", "range", "control_steps", "targets_sent"):
            print(f"{k:16s} {summary[k]}")
    cut = summary["stop_reason"].startswith(("cut", "link lost"))
    return 1 if cut or not reached_control else 0
