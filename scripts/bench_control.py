"""Benchmark of the closed loop (issue #3): hover, step, mass-mismatch and a crash table per controller.

Prints a table, then as its last line one JSON object. Targets: hover height RMS <= 2 cm with default
sensor noise; 10 deg attitude step settles to 2 % in <= 0.5 s with <= 5 % overshoot; mass-mismatch final
height error <= 1 cm; no scenario crashes with any controller; hover at 1 kHz physics >= 50x real time.

    .venv/bin/python scripts/bench_control.py [--seeds 3] [--hover-duration 60]
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from quadlink.sim import SCENARIOS, ClosedLoop, make_scenario  # noqa: E402
from sitl.airframe import load_airframe  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--hover-duration", type=float, default=60.0)
    args = ap.parse_args()
    af = load_airframe()
    rows = []
    summary: dict = {}
    for ctrl in ("lqr", "pd", "pid"):
        per: dict = {"crashes": 0}
        for name in SCENARIOS:
            sc = make_scenario(name)
            ms = [ClosedLoop(af, sc, controller=ctrl, seed=s).run().metrics for s in range(args.seeds)]
            per["crashes"] += sum(m["crashed"] for m in ms)
            def mean(k, ms=ms):
                vals = [m[k] for m in ms if m.get(k) is not None]
                return float(np.mean(vals)) if vals else None
            row = {
                "controller": ctrl, "scenario": name,
                "crashed": sum(m["crashed"] for m in ms),
                "alt_rms_m": mean("altitude_rms_error_m"),
                "alt_final_m": mean("altitude_final_error_m"),
                "tilt_max_deg": mean("tilt_max_deg"),
                "att_est_rms_deg": float(np.mean([max(m["attitude_estimate_rms_deg"]["roll"],
                                                      m["attitude_estimate_rms_deg"]["pitch"]) for m in ms])),
                "settle_s": mean("settling_time_s"),
                "overshoot_pct": mean("overshoot_pct"),
                "sat_frac": mean("saturation_fraction"),
                "rtf": mean("realtime_factor"),
            }
            rows.append(row)
            per[name] = row
        summary[ctrl] = per
    hover = ClosedLoop(af, make_scenario("hover"), seed=0).run(args.hover_duration).metrics

    def fmt(v):
        return "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))

    cols = list(rows[0])
    print(" ".join(f"{c:>14s}" for c in cols))
    for r in rows:
        print(" ".join(f"{fmt(r[c]):>14s}" for c in cols))
    lqr = summary["lqr"]
    out = {
        "hover_altitude_rms_m": lqr["hover"]["alt_rms_m"],
        "step_settling_time_s": lqr["step"]["settle_s"],
        "step_overshoot_pct": lqr["step"]["overshoot_pct"],
        "mass_mismatch_final_error_m": lqr["mass-mismatch"]["alt_final_m"],
        "crashes": {c: summary[c]["crashes"] for c in summary},
        "per_controller": {c: {k: v for k, v in summary[c].items() if k != "crashes"} for c in summary},
        "hover_60s_realtime_factor": hover["realtime_factor"],
        "hover_60s_altitude_rms_m": hover["altitude_rms_error_m"],
    }
    print(json.dumps(out, default=float))


if __name__ == "__main__":
    main()
