"""Exports of an identification: the JSON report, ``motor.toml`` (a ``[motor]`` table for
``sitl.motors.MotorModel.from_dict`` and airframe files), and the autopilot equivalents.

Autopilot parameters (normalized command x = (u - PWM_min)/(PWM_max - PWM_min) ∈ [0, 1], normalized
thrust t = F/F(PWM_max)):

- PX4 ``THR_MDL_FAC`` f: rel_thrust = f·x² + (1 - f)·x (PX4 motor_params.c).
- ArduPilot ``MOT_THST_EXPO`` e: thrust = (1 - e)·x + e·x² (ArduPilot wiki "Motor Thrust Scaling", the
  normalized quadratic over the PWM range). Both are one least-squares coefficient on the identified
  static curve sampled from the spin threshold to PWM max, clipped to [0, 1].
- ``MOT_PWM_MIN/MAX`` (ArduPilot), ``PWM_MAIN_MIN/MAX`` (PX4): the command range of the record.
- ``MOT_SPIN_MIN``: the spin threshold as normalized command.
- Hover: the command whose steady thrust is m·g/N per rotor (µs and normalized).
"""

from __future__ import annotations

import math

import numpy as np

from calibration.fit import Z95, Identification, step_summary
from calibration.units import GRAVITY_M_S2, us_to_command
from calibration.validate import Validation
from sitl.motors import MotorModel


def _quad_coef(x: np.ndarray, t: np.ndarray) -> float:
    """LS e in t = (1 - e)·x + e·x²."""
    g = x**2 - x
    den = float(g @ g)
    return float(g @ (t - x) / den) if den > 0 else 0.0


def export_model(ident: Identification, tau_s: float | None = None, tau_down_s: float | None = None) -> MotorModel:
    """The MotorModel to export (time constants from the fit, or given when not identifiable)."""
    from dataclasses import replace

    m = ident.model
    if tau_s is not None or m is None:
        if tau_s is None:
            raise ValueError("time constant not identifiable from this record; give it (--tau-s)")
        return MotorModel.from_continuous(tuple(float(p) for p in ident.poly_us), tau_s, ident.sample_time_s,
                                          pwm_min_us=ident.pwm_min_us, pwm_max_us=ident.pwm_max_us,
                                          spin_threshold_us=ident.spin_threshold_us,
                                          time_constant_down_s=tau_down_s or (m.time_constant_down_s if m else None),
                                          dead_time_s=m.dead_time_s if m else 0.0, gamma_m=ident.gamma or 0.0)
    m = replace(m, gamma_m=ident.gamma or 0.0, _table=None)
    if tau_down_s is not None:
        m = replace(m, time_constant_down_s=tau_down_s)
    return m


def autopilot_params(model: MotorModel, mass_kg: float | None = None, rotors: int = 4) -> dict:
    """PX4/ArduPilot equivalents of a motor model (see the module docstring)."""
    lo, hi = model.pwm_min_us, model.pwm_max_us
    fmax = model.max_thrust_n
    u = np.linspace(model.spin_threshold_us, hi, 200)
    x = (u - lo) / (hi - lo)
    t = model.static_thrust_n(u) / fmax if fmax > 0 else np.zeros_like(u)
    e_raw = _quad_coef(x, t)
    e = float(np.clip(e_raw, 0.0, 1.0))
    fit_rms = float(np.sqrt(np.mean(((1 - e) * x + e * x**2 - t) ** 2)))
    out = {
        "THR_MDL_FAC": round(e, 3), "MOT_THST_EXPO": round(e, 3), "thrust_expo_unclipped": e_raw,
        "thrust_expo_fit_rms": fit_rms,
        "MOT_PWM_MIN": int(round(lo)), "MOT_PWM_MAX": int(round(hi)),
        "PWM_MAIN_MIN": int(round(lo)), "PWM_MAIN_MAX": int(round(hi)),
        "MOT_SPIN_MIN": round(float((model.spin_threshold_us - lo) / (hi - lo)), 3),
        "max_thrust_n": fmax,
        "hover": None,
    }
    if mass_kg is not None:
        f_hover = mass_kg * GRAVITY_M_S2 / rotors
        cmd = float(model.inverse_us(f_hover))
        out["hover"] = {"mass_kg": mass_kg, "rotors": rotors, "thrust_per_rotor_n": f_hover,
                        "cmd_us": cmd, "cmd_normalized": (cmd - lo) / (hi - lo),
                        "reachable": bool(f_hover < fmax), "thrust_fraction": f_hover / fmax if fmax else None}
    return out


def _f(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def report_dict(ident: Identification, val: Validation, mass_kg: float | None = None, rotors: int = 4,
                tau_s: float | None = None, tau_down_s: float | None = None) -> dict:
    """The ``--json`` object (see the brief of ``quadlink identify``)."""
    se_in = np.sqrt(np.maximum(np.diag(ident.poly_cov_input), 0.0))
    se_us = np.sqrt(np.maximum(np.diag(ident.poly_cov_us), 0.0))
    tau = ident.time_constant_s
    a1 = math.exp(-ident.sample_time_s / tau) if tau else None
    try:
        model = export_model(ident, tau_s, tau_down_s)
    except ValueError:
        model = None
    se = dict(ident.se)
    rec = ident.record

    def ci(v, s):
        return None if v is None or s is None else [v - Z95 * s, v + Z95 * s]

    return {
        "source": rec.source, "format": rec.fmt, "input_unit": rec.input_unit,
        "rows": len(rec), "thrust_samples": int(np.isfinite(rec.thrust_n).sum()),
        "poly": [float(p) for p in ident.poly_input], "poly_se": [float(s) for s in se_in],
        "poly_us": [float(p) for p in ident.poly_us], "poly_us_se": [float(s) for s in se_us],
        "a0": 1.0, "a1": _f(a1), "b0": _f(None if a1 is None else 1.0 - a1), "static_gain": 1.0,
        "sample_time_s": ident.sample_time_s,
        "time_constant_s": _f(tau), "time_constant_down_s": _f(ident.time_constant_down_s),
        "dead_time_s": _f(ident.dead_time_s), "dead_time_down_s": _f(ident.dead_time_down_s),
        "gamma": _f(ident.gamma), "torque_sign": ident.torque_sign,
        "thrust_offset_n": ident.thrust_offset_n,
        "spin_threshold_us": ident.spin_threshold_us,
        "spin_threshold": float(us_to_command(ident.spin_threshold_us, rec.input_unit)),
        "pwm_min_us": ident.pwm_min_us, "pwm_max_us": ident.pwm_max_us,
        "se": {**{k: _f(v) for k, v in se.items()}, "gamma": _f(ident.gamma_se)},
        "ci95": {"time_constant_s": ci(tau, se.get("time_constant_s")),
                 "time_constant_down_s": ci(ident.time_constant_down_s, se.get("time_constant_down_s")),
                 "dead_time_s": ci(ident.dead_time_s, se.get("dead_time_s")),
                 "dead_time_down_s": ci(ident.dead_time_down_s, se.get("dead_time_down_s")),
                 "gamma": ci(ident.gamma, ident.gamma_se),
                 "thrust_offset_n": ci(ident.thrust_offset_n, ident.thrust_offset_se_n)},
        "core": {"poly_us": [float(p) for p in ident.poly_us], "a0": 1.0, "a1": _f(a1),
                 "b0": _f(None if a1 is None else 1.0 - a1), "sample_time_s": ident.sample_time_s,
                 "time_constant_s": _f(tau), "gamma": _f(ident.gamma)},
        "extensions": {"time_constant_down_s": _f(ident.time_constant_down_s), "dead_time_s": _f(ident.dead_time_s),
                       "dead_time_down_s": _f(ident.dead_time_down_s),
                       "thrust_offset_n": ident.thrust_offset_n, "spin_threshold_us": ident.spin_threshold_us,
                       "thrust_sign": ident.thrust_sign,
                       "core_only_fit": None if ident.core is None else {
                           "time_constant_s": ident.core["time_constant_s"], "nrmse": _f(val.core_nrmse),
                           "validation_nrmse": _f(val.core_validation_nrmse)}},
        "fit": {"nrmse": _f(val.nrmse), "r2": _f(val.r2), "validation_nrmse": _f(val.validation_nrmse),
                "validation_r2": _f(val.validation_r2), "max_plateau_error_pct_of_max": _f(val.max_plateau_error_pct),
                "fit_samples": ident.n_fit_samples, "residuals": ident.n_residuals, "nfev": ident.nfev},
        "step_analysis": step_summary(ident.steps),
        "plateaus": [{k: (_f(v) if isinstance(v, float) else v) for k, v in e.items()} for e in val.plateau_errors],
        "author_fits": {"summary": rec.author_summary,
                        "fits": [{"label": f.label, "kind": f.kind, "time_constant_s": f.time_constant_s,
                                  "rejected": f.rejected} for f in rec.author_fits]},
        "exports": None if model is None else {"motor": model.to_dict(), **autopilot_params(model, mass_kg, rotors)},
        "warnings": list(ident.warnings),
        "notes": list(rec.notes),
    }


def motor_toml(model: MotorModel, source: str = "", comment: str = "") -> str:
    """A ``[motor]`` table (poly in µs) that ``MotorModel.from_dict`` and airframe TOMLs accept."""
    d = model.to_dict()
    lines = [f"# Motor model identified by quadlink from {source}" if source else "# Motor model (quadlink)",
             "# Hammerstein ESC+motor model, seed 000 §1.3, normalized a0 = 1, K = b0/(a0 - a1) = 1: the poly",
             "# [p3, p2, p1, p0] (u in µs) is the steady-state thrust in N. "
             f"time constant {model.time_constant_s * 1e3:.2f} ms",
             ]
    if comment:
        lines += [f"# {c}" for c in comment.splitlines()]
    lines.append("[motor]")
    order = ["poly", "a0", "a1", "b0", "sample_time_s", "pwm_min_us", "pwm_max_us", "spin_threshold_us", "gamma_m",
             "time_constant_down_s", "dead_time_s"]
    for k in order:
        if k not in d or d[k] is None:
            continue
        v = d[k]
        lines.append(f"{k} = [{', '.join(repr(float(p)) for p in v)}]" if k == "poly" else f"{k} = {float(v)!r}")
    return "\n".join(lines) + "\n"
