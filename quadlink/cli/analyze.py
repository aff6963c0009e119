"""``quadlink analyze``: the linear model at hover, its ranks, subsystems and scaling (seed 000 §1.2-1.9)."""

from __future__ import annotations

import argparse
import json

import numpy as np


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("analyze", help="linearize at hover; eigenvalues, controllability, observability")
    p.add_argument("--airframe", default="quad_x_450")
    p.add_argument("--sensors", default="imu,rangefinder",
                   help="comma list of imu, rangefinder, baro, mag, gps (default imu,rangefinder)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def _mat(name: str, M: np.ndarray, names: list[str]) -> str:
    lines = [f"{name}:"]
    for i, r in enumerate(M):
        lines.append(f"  {names[i]:>6s} " + " ".join(f"{v:9.3g}" if v else f"{'0':>9s}" for v in r))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from quadlink.analysis import analyze_model
    from quadlink.cli.main import UsageError
    from sitl.airframe import AirframeError, load_airframe

    try:
        af = load_airframe(args.airframe)
    except AirframeError as exc:
        raise UsageError(str(exc)) from None
    sensors = tuple(s.strip() for s in args.sensors.split(",") if s.strip())
    try:
        res = analyze_model(af, sensors)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(res))
        return 0
    names = res["state_names"]
    print(f"quadlink analyze: airframe {res['airframe']} at hover (F_i = m g / n)")
    print(_mat("A (numerical)", np.array(res["A"]), names))
    print(_mat("B (numerical, per rotor thrust)", np.array(res["B"]), names))
    d = res["seed_max_abs_diff"]
    print(f"max |numerical (drag off) - seed closed form| (NED-corrected): A {d['A']:.2e}, B {d['B']:.2e}")
    if res["drag_terms"]:
        print("entries rotor/frame drag adds (not in the seed): "
              + ", ".join(f"d{e['row']}/d{e['col']} {e['value']:.3g}" for e in res["drag_terms"]))
    ev = ", ".join(f"{r:.3g}{i:+.3g}j" for r, i in res["eigenvalues"])
    print(f"eigenvalues: {ev}")
    print(f"controllability rank: full {res['controllability_rank_full']}/12, "
          f"reduced {res['controllability_rank_reduced']}/8 ({', '.join(res['reduced_states'])})")
    print(f"observability rank with {'+'.join(res['sensors'])}: {res['observability_rank']}/12")
    if res["unobservable_states"]:
        print(f"  not observable: {', '.join(res['unobservable_states'])}")
        for dvec in res["unobservable_directions"]:
            print("    direction " + " ".join(f"{e['state']}:{e['weight']:+.2f}" for e in dvec[:4]))
    print("decoupled subsystems (closed under the dynamics):")
    for s in res["decoupled_subsystems"]:
        print(f"  {{{', '.join(s)}}}")
    for st in ("pn", "pe"):
        print(f"  {st} needs: {', '.join(res['dependencies'][st])}")
    sc = res["scaling"]
    print(f"scaled reduced B: singular values {', '.join(f'{v:.3g}' for v in sc['reduced_B_scaled_singular_values'])}"
          f" (condition {sc['reduced_B_scaled_condition']:.3g})")
    return 0
