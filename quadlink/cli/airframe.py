"""``quadlink airframe [NAME|FILE]``: validate an airframe file and print its derived figures."""

from __future__ import annotations

import argparse
import json

from sitl.airframe import AirframeError, builtin_airframes, load_airframe


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("airframe", help="validate an airframe TOML and print mass, inertia, hover thrust")
    p.add_argument("airframe", nargs="?", default="quad_x_450", help="built-in name or path to a TOML file")
    p.add_argument("--list", action="store_true", help="list the built-in airframes")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from quadlink.cli.main import UsageError

    if args.list:
        print("\n".join(builtin_airframes()))
        return 0
    try:
        af = load_airframe(args.airframe)
    except AirframeError as exc:
        raise UsageError(str(exc)) from None
    hover_us = float(af.motor.inverse_us(af.hover_thrust_per_rotor_n))
    out = {
        "name": af.name,
        "source": af.source,
        "mass_kg": af.mass_kg,
        "rotors": af.n_rotors,
        "hover_thrust_per_rotor_n": af.hover_thrust_per_rotor_n,
        "max_total_thrust_n": af.max_total_thrust_n,
        "thrust_to_weight": af.max_total_thrust_n / (af.mass_kg * af.gravity_m_s2),
        "hover_command_us": hover_us,
        "time_constant_s": af.motor.time_constant_s,
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:26s} {v:.4g}" if isinstance(v, float) else f"{k:26s} {v}")
    return 0
