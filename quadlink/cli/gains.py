"""``quadlink gains``: the controller's gains K, weights Q, R and closed-loop poles for an airframe.

The same numbers the controller computes at start-up (from the airframe's nominal model and
``quadlink/config/controller.toml``) and writes into the log metadata.
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("gains", help="print the controller's K, Q, R and closed-loop poles for an airframe")
    p.add_argument("--airframe", default="quad_x_450", help="built-in airframe name or TOML path")
    p.add_argument("--controller", default="lqr", choices=("lqr", "pd", "pid"), help="controller (default lqr)")
    p.add_argument("--rate-hz", type=float, default=250.0, help="control rate [Hz] (default 250)")
    p.add_argument("--config", default=None, help="controller TOML overriding quadlink/config/controller.toml")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _matrix(name: str, m: list[list[float]] | None, rows: list[str], cols: list[str]) -> list[str]:
    if m is None:
        return [f"{name}: (none for this design)"]
    out = [f"{name}:", " " * 10 + "".join(f"{c:>11s}" for c in cols)]
    for r, row in zip(rows, m, strict=True):
        out.append(f"{r:>10s}" + "".join(f"{v:11.4g}" for v in row))
    return out


def run(args: argparse.Namespace) -> int:
    from quadlink.cli.main import UsageError
    from quadlink.control import make_controller
    from quadlink.control.config import load_table
    from sitl.airframe import AirframeError, load_airframe
    from sitl.config import ConfigError

    if not (args.rate_hz > 0 and np.isfinite(args.rate_hz)):
        raise UsageError(f"--rate-hz must be a positive number, got {args.rate_hz}")
    try:
        af = load_airframe(args.airframe)
        table = load_table(args.config) if args.config else None
        ctrl = make_controller(args.controller, af, config=table, rate_hz=args.rate_hz)
    except (AirframeError, ConfigError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    g = ctrl.gains()
    if args.json:
        print(json.dumps(g))
        return 0
    states, inputs = g["states"], g["inputs"]
    print(f"controller {g['controller']} for airframe {g['airframe']} at {g['rate_hz']:g} Hz "
          f"(nominal mass {g['mass_kg']:g} kg)")
    if "design" in g:
        print(f"design: {g['design']}")
    lines = _matrix("K (u = -K·x, x = the states below)", g["K"], inputs, states)
    q = g["Q"]
    lines += _matrix("Q diagonal", [np.diag(q).tolist()] if q is not None else None, ["diag"], states)
    r = g["R"]
    lines += _matrix("R diagonal", [np.diag(r).tolist()] if r is not None else None, ["diag"], inputs)
    for ch, d in g.get("channels", {}).items():
        lines.append(f"{ch:>8s}: " + ", ".join(f"{k}={v:.4g}" for k, v in d.items()))
    lines.append("closed-loop poles, continuous (s):")
    lines += [f"  {re:10.4f} {im:+10.4f}j" for re, im in g["poles_s"]]
    lines.append(f"closed-loop poles at {g['rate_hz']:g} Hz (z), max |z| = {g['max_abs_pole_z']:.6f}:")
    lines += [f"  {re:10.6f} {im:+10.6f}j" for re, im in g["poles_z"]]
    print("\n".join(lines))
    return 0
