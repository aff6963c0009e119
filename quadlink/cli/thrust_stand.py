"""``quadlink thrust-stand plan|run``: excitation plans and stand runs (simulated, or real through MAVLink).

``plan`` writes a seeded ``time_s,pwm_us`` CSV within ``--pwm-min/--pwm-max/--max-step``. ``run --sim``
runs it against an airframe's motor model (``sitl.motors.MotorModel``) with load-cell noise, dead time
and tare, logging every command and sample to MCAP (``/thrust_stand/sample``, ``/thrust_stand/command``)
for ``quadlink identify``. ``run --connect CONN --motor N`` sends it to a real motor with
MAV_CMD_DO_MOTOR_TEST (``run_motor_test`` below; MAVLink lives in the quadlink layer, not in calibration).

Hardware run (``run_motor_test``): the plan is sent to one motor through MAVLink ``MAV_CMD_DO_MOTOR_TEST``.

COMMAND_LONG fields (common.xml, MAV_CMD 209): param1 motor instance (1-based), param2 throttle type
``MOTOR_TEST_THROTTLE_PWM`` (1), param3 the PWM value [µs], param4 timeout [s] (the autopilot stops the
motor when no new command arrives in time), param5 motor count (0/1 = this motor only), param6 test order
``MOTOR_TEST_ORDER_DEFAULT`` (0). The command is re-sent at ``resend_hz`` (and on every change) with a
short timeout, so a dead laptop stops the motor; a lost link (no message for ``link_timeout_s``), a
denied command or Ctrl-C ends the run with the motor commanded to ``pwm_min``. Every command sent is
logged to ``/thrust_stand/command`` of an MCAP file.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("thrust-stand", help="plan and run thrust-stand excitation (simulated or real)")
    ss = p.add_subparsers(dest="stand_cmd", metavar="plan|run")
    pl = ss.add_parser("plan", help="write an excitation plan CSV (time_s,pwm_us)")
    pl.add_argument("--kind", default="mixed", choices=["staircase", "random", "prbs", "mixed"])
    pl.add_argument("--pwm-min", type=float, default=1000.0)
    pl.add_argument("--pwm-max", type=float, default=1700.0)
    pl.add_argument("--max-step", type=float, default=400.0, help="largest command change between rows [µs]")
    pl.add_argument("--levels", type=int, default=8)
    pl.add_argument("--hold-s", type=float, default=1.5)
    pl.add_argument("--n-random", type=int, default=40)
    pl.add_argument("--prbs-center", type=float)
    pl.add_argument("--prbs-amplitude", type=float, default=100.0)
    pl.add_argument("--rate-hz", type=float, default=50.0)
    pl.add_argument("--seed", type=int, default=0)
    pl.add_argument("--out", type=Path, required=True)
    pl.add_argument("--json", action="store_true")
    pl.set_defaults(func=run_plan)
    rn = ss.add_parser("run", help="run a plan on the simulated stand (--sim) or a real motor (--connect)")
    rn.add_argument("plan", type=Path)
    g = rn.add_mutually_exclusive_group(required=True)
    g.add_argument("--sim", action="store_true", help="simulated stand (plant motor model + load-cell noise)")
    g.add_argument("--connect", metavar="CONN", help="pymavlink connection, e.g. udpout:127.0.0.1:14550, /dev/ttyACM0")
    rn.add_argument("--motor", type=int, default=1, help="motor instance (1-based) for --connect")
    rn.add_argument("--out", type=Path, required=True, help="MCAP log to write")
    rn.add_argument("--airframe", default="quad_x_450")
    rn.add_argument("--rate-hz", type=float, default=200.0, help="stand sample rate (--sim)")
    rn.add_argument("--noise-n", type=float, default=0.03, help="load-cell noise σ [N] (--sim)")
    rn.add_argument("--dead-time-s", type=float, help="command-to-load-cell latency (--sim; default airframe or 10 ms)")
    rn.add_argument("--tare-n", type=float, default=-0.26, help="load-cell tare offset [N] (--sim)")
    rn.add_argument("--jitter", type=float, default=0.0, help="sample-interval jitter, fraction of 1/rate (--sim)")
    rn.add_argument("--seed", type=int, default=0)
    rn.add_argument("--pwm-min", type=float, default=1000.0, help="command sent at the end / on abort")
    rn.add_argument("--timeout-s", type=float, default=1.0, help="motor-test timeout per command (--connect)")
    rn.add_argument("--link-timeout-s", type=float, default=2.0)
    rn.add_argument("--json", action="store_true")
    rn.set_defaults(func=run_run)
    p.set_defaults(func=lambda a: (p.print_help(), 0)[1])


def run_plan(args: argparse.Namespace) -> int:
    import numpy as np

    from calibration.excitation import PlanError, PlanSpec, make_plan, write_plan
    from quadlink.cli.main import UsageError

    spec = PlanSpec(kind=args.kind, pwm_min=args.pwm_min, pwm_max=args.pwm_max, max_step=args.max_step,
                    levels=args.levels, hold_s=args.hold_s, n_random=args.n_random, prbs_center=args.prbs_center,
                    prbs_amplitude=args.prbs_amplitude, rate_hz=args.rate_hz, seed=args.seed)
    try:
        t, u = make_plan(spec)
    except PlanError as exc:
        raise UsageError(str(exc)) from None
    write_plan(args.out, t, u)
    out = {"out": str(args.out), "kind": args.kind, "rows": int(t.size), "duration_s": float(t[-1]),
           "pwm_min": float(u.min()), "pwm_max": float(u.max()), "max_step": float(np.abs(np.diff(u)).max())}
    print(json.dumps(out) if args.json else f"wrote {args.out}: {out['rows']} rows, {out['duration_s']:.1f} s, "
          f"{out['pwm_min']:.0f}..{out['pwm_max']:.0f} µs, largest step {out['max_step']:.0f} µs")
    return 0


def run_run(args: argparse.Namespace) -> int:
    from calibration.excitation import PlanError, read_plan
    from quadlink.cli.main import UsageError

    try:
        t, u = read_plan(args.plan)
    except PlanError as exc:
        raise UsageError(str(exc)) from None
    if args.sim:
        return _run_sim(args, t, u)
    if args.motor < 1:
        raise UsageError("--motor is 1-based")
    try:
        res = run_motor_test(args.connect, args.motor, t, u, str(args.out), pwm_min=args.pwm_min,
                             timeout_s=args.timeout_s, link_timeout_s=args.link_timeout_s)
    except ConnectionError as exc:
        raise UsageError(str(exc)) from None
    out = {"out": str(args.out), "sent": res.sent, "acked": res.acked, "aborted": res.aborted,
           "duration_s": res.duration_s, "last_cmd_us": res.last_cmd_us}
    print(json.dumps(out) if args.json else f"motor {args.motor}: sent {res.sent}, acked {res.acked}, "
          f"{'completed' if not res.aborted else 'ABORTED: ' + res.aborted}; log {args.out}")
    return 0 if not res.aborted else 1


def _run_sim(args: argparse.Namespace, t, u) -> int:
    from dataclasses import replace

    import numpy as np

    from calibration.readers.mcap_log import ThrustStandMcapWriter
    from calibration.simulate import simulate_stand
    from quadlink.cli.main import UsageError
    from sitl.airframe import AirframeError, load_airframe

    try:
        af = load_airframe(args.airframe)
    except AirframeError as exc:
        raise UsageError(str(exc)) from None
    m = af.motor
    d = args.dead_time_s if args.dead_time_s is not None else (m.dead_time_s or 0.010)
    if d < 0 or args.noise_n < 0 or args.rate_hz <= 0 or not 0 <= args.jitter < 1:
        raise UsageError("--dead-time-s and --noise-n must be >= 0, --rate-hz > 0, --jitter in [0, 1)")
    m = replace(m, dead_time_s=float(d), _table=None)
    run = simulate_stand(m, t, u, rate_hz=args.rate_hz, noise_n=args.noise_n, tare_n=args.tare_n,
                         jitter=args.jitter, seed=args.seed)
    truth = {**m.to_dict(), "time_constant_s": m.time_constant_s, "tare_n": args.tare_n, "noise_n": args.noise_n}
    meta = {"mode": "sim", "airframe": af.name, "rate_hz": str(args.rate_hz), "seed": str(args.seed),
            "true_model": json.dumps(truth)}
    with ThrustStandMcapWriter(args.out, meta) as log:
        last = None
        for i in range(run.time_s.size):
            if run.cmd_us[i] != last:
                log.write_command(run.time_s[i], run.cmd_us[i])
                last = run.cmd_us[i]
            log.write_sample(run.time_s[i], run.cmd_us[i], run.thrust_n[i], run.torque_nm[i])
    out = {"out": str(args.out), "samples": int(run.time_s.size), "duration_s": float(run.time_s[-1] - run.time_s[0]),
           "airframe": af.name, "dead_time_s": d, "max_thrust_n": float(np.max(run.true_thrust_n))}
    print(json.dumps(out) if args.json else f"simulated {out['samples']} samples ({out['duration_s']:.1f} s) on "
          f"{af.name}'s motor model; wrote {args.out}")
    return 0


@dataclass
class MotorTestResult:
    sent: int = 0
    acked: int = 0
    aborted: str | None = None  # None: plan completed
    duration_s: float = 0.0
    last_cmd_us: float = float("nan")
    errors: list[str] = field(default_factory=list)


def run_motor_test(connection: str, motor: int, plan_t, plan_us, log_path: str,
                   pwm_min: float = 1000.0, motor_count: int = 0, timeout_s: float = 1.0, resend_hz: float = 10.0,
                   link_timeout_s: float = 2.0, heartbeat_wait_s: float = 10.0,
                   stop: threading.Event | None = None) -> MotorTestResult:
    """Send the plan to ``motor`` over ``connection`` (pymavlink URL). Raises ConnectionError without heartbeat."""
    import numpy as np
    from pymavlink import mavutil

    from calibration.readers.mcap_log import ThrustStandMcapWriter
    from calibration.simulate import plan_command_at

    plan_t, plan_us = np.asarray(plan_t, dtype=float), np.asarray(plan_us, dtype=float)
    mav = mavutil.mavlink_connection(connection, source_system=255, source_component=190, autoreconnect=False)
    ml = mavutil.mavlink
    res = MotorTestResult()
    try:
        t_wait = time.monotonic()
        hb = None
        while hb is None:
            mav.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = mav.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None and hb.get_srcSystem() == 255:
                hb = None
            if hb is None and time.monotonic() - t_wait > heartbeat_wait_s:
                raise ConnectionError(f"{connection}: no HEARTBEAT within {heartbeat_wait_s:g} s")
        tsys, tcomp = hb.get_srcSystem(), hb.get_srcComponent() or 1

        with ThrustStandMcapWriter(log_path, {"connection": connection, "motor": str(motor), "mode": "hardware"},
                                   wall_clock=True) as log:
            t0 = time.monotonic()

            def send(pwm: float, tout: float) -> None:
                now = time.monotonic() - t0
                mav.mav.command_long_send(tsys, tcomp, ml.MAV_CMD_DO_MOTOR_TEST, 0, float(motor),
                                          float(ml.MOTOR_TEST_THROTTLE_PWM), float(pwm), float(tout),
                                          float(motor_count), float(ml.MOTOR_TEST_ORDER_DEFAULT), 0.0)
                log.write_command(now, pwm)
                res.sent += 1
                res.last_cmd_us = float(pwm)

            last_u, last_send, last_rx, last_hb = None, -1e9, time.monotonic(), -1e9
            try:
                while True:
                    now = time.monotonic() - t0
                    if now > plan_t[-1] - plan_t[0]:
                        break
                    if stop is not None and stop.is_set():
                        res.aborted = "stopped"
                        break
                    u = float(plan_command_at(plan_t - plan_t[0], plan_us, np.array([now]))[0])
                    if u != last_u or now - last_send >= 1.0 / resend_hz:
                        send(u, timeout_s)
                        last_u, last_send = u, now
                    if now - last_hb >= 1.0:
                        mav.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                        last_hb = now
                    while True:
                        msg = mav.recv_match(blocking=False)
                        if msg is None:
                            break
                        if msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != tsys:
                            continue
                        last_rx = time.monotonic()
                        if msg.get_type() == "COMMAND_ACK" and msg.command == ml.MAV_CMD_DO_MOTOR_TEST:
                            if msg.result in (ml.MAV_RESULT_ACCEPTED, ml.MAV_RESULT_IN_PROGRESS):
                                res.acked += 1
                            else:
                                res.aborted = f"motor test denied (MAV_RESULT {msg.result})"
                    if res.aborted:
                        break
                    if time.monotonic() - last_rx > link_timeout_s:
                        res.aborted = f"lost link (nothing received for {link_timeout_s:g} s)"
                        break
                    time.sleep(0.005)
            except KeyboardInterrupt:
                res.aborted = "interrupted"
            finally:
                for _ in range(3):  # motor to minimum, whatever happened
                    try:
                        send(pwm_min, timeout_s)
                    except OSError as exc:
                        res.errors.append(str(exc))
                    time.sleep(0.02)
                res.duration_s = time.monotonic() - t0
    finally:
        mav.close()
    return res
