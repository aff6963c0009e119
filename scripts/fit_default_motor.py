"""Fit the default airframe's motor cubic from the SO V5 thrust-stand record and print the [motor] numbers.

The lead's one-off fit behind ``sitl/airframes/quad_x_450.toml``: tare = mean thrust at ESC 0, gf -> N
(9.80665e-3), DShot d -> µs u = 1000 + (d - 48)·1000/1999, least-squares cubic (seed 000 §1.3, ũ = p3·u³ +
p2·u² + p1·u + p0, K = 1) over ESC >= 200; gamma = slope of torque over thrust on the same points.

    python scripts/fit_default_motor.py [path/to/Motor_SO_V5__StepsTest_Collated.csv]

Prints a table and, as its last line, one JSON object with the numbers.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

GF_TO_N = 9.80665e-3
DEFAULT_CSV = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "thrust" / \
    "Motor_SO_V5__StepsTest_Collated.csv"


def dshot_to_us(d: np.ndarray) -> np.ndarray:
    """DShot throttle value (48..2047) -> equivalent PWM pulse width [µs]."""
    return 1000.0 + (np.asarray(d, dtype=float) - 48.0) * 1000.0 / 1999.0


def load(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(esc, thrust_gf, torque_nm) columns of a collated steps test."""
    esc, thrust, torque = [], [], []
    with open(path, newline="", encoding="utf-8-sig") as fh:
        for row in csv.DictReader(fh):
            try:
                e, f, m = float(row["ESC signal"]), float(row["Thrust (gf)"]), float(row["Torque (N·m)"])
            except (KeyError, TypeError, ValueError):
                continue
            esc.append(e)
            thrust.append(f)
            torque.append(m)
    if not esc:
        raise SystemExit(f"{path}: no rows with 'ESC signal', 'Thrust (gf)' and 'Torque (N·m)'")
    return np.array(esc), np.array(thrust), np.array(torque)


def fit(path: Path) -> dict:
    esc, thrust_gf, torque = load(path)
    tare_gf = float(np.mean(thrust_gf[esc == 0]))
    thrust_n = (thrust_gf - tare_gf) * GF_TO_N
    sel = esc >= 200
    u = dshot_to_us(esc[sel])
    poly = np.polyfit(u, thrust_n[sel], 3)
    gamma = float(np.polyfit(thrust_n[sel], torque[sel], 1)[0])
    resid = thrust_n[sel] - np.polyval(poly, u)
    return {"tare_gf": tare_gf, "poly": [float(p) for p in poly], "gamma_m": gamma,
            "rms_residual_n": float(np.sqrt(np.mean(resid**2))), "n_points": int(sel.sum()),
            "u_max_us": float(u.max())}


def main(argv: list[str]) -> int:
    path = Path(argv[1]) if len(argv) > 1 else DEFAULT_CSV
    if not path.exists():
        print(f"no such file: {path}", file=sys.stderr)
        return 2
    r = fit(path)
    print(f"record        {path.name}  ({r['n_points']} points, ESC >= 200, u <= {r['u_max_us']:.0f} us)")
    print(f"tare          {r['tare_gf']:.4f} gf")
    print(f"rms residual  {r['rms_residual_n']:.4f} N")
    print("[motor]")
    print(f"poly = [{', '.join(repr(p) for p in r['poly'])}]")
    print(f"gamma_m = {r['gamma_m']:.4f}")
    print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
