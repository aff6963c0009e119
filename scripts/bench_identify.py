"""Benchmark of the thrust-stand identification (calibration.fit) on synthetic logs in the model class.

1. 200 Hz stand, load-cell noise σ 0.03 N, tare -0.26 N, dead time 15 ms, staircase + random steps
   (quad_x_450's motor model as the truth): steady-state thrust error (max over the command range, % of
   max thrust), time constant errors, γ error.
2. One hour of 1 kHz data (same model, random steps): wall time of ``identify`` (the CLI's default
   options, including the seed-core comparison fit).
Prints a table; the LAST line is one JSON object.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import replace

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from calibration.excitation import PlanSpec, make_plan  # noqa: E402
from calibration.fit import FitOptions, identify  # noqa: E402
from calibration.readers import ThrustRecord  # noqa: E402
from calibration.simulate import simulate_lag, simulate_stand  # noqa: E402
from sitl.airframe import load_airframe  # noqa: E402


def run_case(truth, spec: PlanSpec, rate_hz: float, seed: int):
    t, u = make_plan(spec)
    run = simulate_stand(truth, t, u, rate_hz=rate_hz, noise_n=0.03, tare_n=-0.26, seed=seed)
    rec = ThrustRecord(time_s=run.time_s, cmd=run.cmd_us, thrust_n=run.thrust_n, input_unit="us",
                       torque_nm=run.torque_nm)
    t0, c0 = time.perf_counter(), time.process_time()
    ident = identify(rec, FitOptions())
    return ident, time.perf_counter() - t0, time.process_time() - c0, run.time_s.size


def main() -> None:
    truth = replace(load_airframe("quad_x_450").motor, dead_time_s=0.015, _table=None)
    fmax = truth.max_thrust_n
    simulate_lag(np.array([0.0, 1.0]), np.array([0.0, 1.0]), np.linspace(0, 2, 10), 0.01, 0.02)  # numba warm-up
    spec = PlanSpec(kind="mixed", pwm_min=1000, pwm_max=1700, max_step=400, levels=12, n_random=60, seed=1)
    ident, t_fit, _, n = run_case(truth, spec, 200.0, seed=2)
    # the static curve jumps at the spin threshold (0 -> ũ(u_spin)), so any threshold error gives the full
    # jump right there: the error is taken outside ±2 µs of the true threshold, and the threshold error apart
    u_all = np.linspace(truth.pwm_min_us, truth.pwm_max_us, 1401)
    u_all = u_all[np.abs(u_all - truth.spin_threshold_us) > 2.0]
    err_all = 100 * np.max(np.abs(ident.static_thrust_n(u_all) - truth.static_thrust_n(u_all))) / fmax
    thr_err = abs(ident.spin_threshold_us - truth.spin_threshold_us)
    tau_err = 100 * abs(ident.time_constant_s / truth.time_constant_s - 1)
    tau_dn_err = 100 * abs(ident.time_constant_down_s / truth.time_constant_down_s - 1)
    gamma_err = 100 * abs(ident.gamma / truth.gamma_m - 1)
    dead_err_ms = 1e3 * abs(ident.dead_time_s - truth.dead_time_s)

    spec_h = PlanSpec(kind="mixed", pwm_min=1000, pwm_max=1700, max_step=400, levels=12, n_random=3700, seed=7)
    ident_h, t_hour, cpu_hour, n_h = run_case(truth, spec_h, 1000.0, seed=8)
    dur_h = n_h / 1000.0
    tau_err_h = 100 * abs(ident_h.time_constant_s / truth.time_constant_s - 1)

    rows = [
        ("steady-state error, max over 1000..1700 µs*", f"{err_all:.3f} % of max", "≤ 1 %"),
        ("spin threshold error", f"{thr_err:.2f} µs", ""),
        ("τ_up error (200 Hz record)", f"{tau_err:.2f} %", "≤ 5 %"),
        ("τ_down error", f"{tau_dn_err:.2f} %", "≤ 5 %"),
        ("dead time error", f"{dead_err_ms:.2f} ms", ""),
        ("γ error", f"{gamma_err:.2f} %", "≤ 5 %"),
        (f"200 Hz record: {n} samples, fit time", f"{t_fit:.2f} s", ""),
        (f"{dur_h / 3600:.2f} h at 1 kHz ({n_h} samples): fit time", f"{t_hour:.2f} s", "≤ 10 s"),
        ("  its CPU time (this process)", f"{cpu_hour:.2f} s", ""),
        ("  its τ_up error / residuals / nfev", f"{tau_err_h:.2f} % / {ident_h.n_residuals} / {ident_h.nfev}", ""),
    ]
    for name, val, target in rows:
        print(f"{name:48s} {val:>24s}  {target}")
    print("* outside ±2 µs of the true spin threshold, where the curve jumps from 0")
    print(json.dumps({
        "steady_state_error_max_pct": round(err_all, 4), "spin_threshold_error_us": round(thr_err, 3),
        "time_constant_error_pct": round(tau_err, 3), "time_constant_down_error_pct": round(tau_dn_err, 3),
        "dead_time_error_ms": round(dead_err_ms, 3), "gamma_error_pct": round(gamma_err, 3),
        "fit_time_200hz_s": round(t_fit, 3), "hour_1khz_samples": n_h, "hour_1khz_duration_s": round(dur_h, 1),
        "hour_1khz_fit_time_s": round(t_hour, 3), "hour_1khz_fit_cpu_s": round(cpu_hour, 3),
        "hour_1khz_time_constant_error_pct": round(tau_err_h, 3),
    }))


if __name__ == "__main__":
    main()
