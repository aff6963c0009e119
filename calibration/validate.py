"""Validation of an identification: simulate the identified model over the whole record and compare.

NRMSE = RMSE / (max - min of the measured thrust in that part); R² = 1 - SSR/SST. The fit part is what
the least squares saw, the validation part (the last ``validate_fraction`` of the record) only the
simulation. Steady-state error per plateau: identified static thrust at the plateau command minus the
settled mean (tare removed), in N and in % of the maximum thrust.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calibration.fit import Identification, Plateau
from calibration.simulate import command_segments, simulate_lag


@dataclass
class Validation:
    nrmse: float | None
    r2: float | None
    validation_nrmse: float | None
    validation_r2: float | None
    core_nrmse: float | None  # the seed's core alone (τ_down = τ, d = 0) on the fit part
    core_validation_nrmse: float | None
    plateau_errors: list[dict]
    max_plateau_error_pct: float | None
    simulated_n: np.ndarray | None  # model output (tare included) at every row, NaN where no thrust sample
    residual_n: np.ndarray | None


def _metrics(y: np.ndarray, yhat: np.ndarray) -> tuple[float | None, float | None]:
    ok = np.isfinite(y) & np.isfinite(yhat)
    if ok.sum() < 3:
        return None, None
    y, yhat = y[ok], yhat[ok]
    r = y - yhat
    rng = float(np.ptp(y))
    sst = float(np.sum((y - y.mean()) ** 2))
    nrmse = float(math.sqrt(np.mean(r**2)) / rng) if rng > 0 else None
    r2 = float(1.0 - np.sum(r**2) / sst) if sst > 0 else None
    return nrmse, r2


def simulate_identified(ident: Identification, poly_us: np.ndarray | None = None, tau_up: float | None = None,
                        tau_down: float | None = None, dead: float | None = None,
                        offset: float | None = None) -> np.ndarray:
    """The identified model (tare included) at every row of the record (NaN where no thrust sample)."""
    rec = ident.record
    m = ident.model
    t = rec.time_s
    y = ident.measured_n
    ok = np.isfinite(y)
    change_t, seg_u, _ = command_segments(t, rec.cmd_us)
    if poly_us is not None:
        from dataclasses import replace

        m = replace(m, poly=tuple(float(p) for p in poly_us), _table=None)
    targets = m.static_thrust_n(seg_u)
    out = np.full(t.size, np.nan)
    d_up = m.dead_time_s if dead is None else dead
    d_dn = (ident.dead_time_down_s if ident.dead_time_down_s is not None else d_up) if dead is None else dead
    out[ok] = simulate_lag(change_t, targets, t[ok], tau_up or m.time_constant_s,
                           tau_down or m.time_constant_down_effective_s, d_up,
                           dead_time_down_s=d_dn) + (ident.thrust_offset_n if offset is None else offset)
    return out


def plateau_errors(ident: Identification) -> list[dict]:
    fmax = float(ident.static_thrust_n(ident.pwm_max_us))
    out = []
    for p in ident.plateaus:
        p: Plateau
        model = float(ident.static_thrust_n(p.cmd_us))
        meas = p.mean_n - ident.thrust_offset_n
        err = model - meas
        out.append({"cmd": p.cmd, "cmd_us": p.cmd_us, "t_start_s": p.t_start_s, "part": p.part, "n": p.n,
                    "measured_n": meas, "model_n": model, "error_n": err,
                    "error_pct_of_max": 100.0 * err / fmax if fmax > 0 else None})
    return out


def validate(ident: Identification) -> Validation:
    """Fit and validation metrics, the seed-core comparison, and the per-plateau steady-state errors."""
    rec = ident.record
    y = ident.measured_n
    pe = plateau_errors(ident)
    errs = [abs(e["error_pct_of_max"]) for e in pe if e["error_pct_of_max"] is not None]
    max_pe = max(errs) if errs else None
    if not ident.dynamic:
        # settled points: the static curve is the whole model
        yhat = ident.static_thrust_n(rec.cmd_us) + ident.thrust_offset_n
        rows = np.arange(y.size)
        fit = rows < ident.t_split_s
        n1, r1 = _metrics(y[fit], yhat[fit])
        n2, r2 = _metrics(y[~fit], yhat[~fit]) if (~fit).any() else (None, None)
        return Validation(n1, r1, n2, r2, None, None, pe, max_pe, np.where(np.isfinite(y), yhat, np.nan),
                          y - yhat)
    sim = simulate_identified(ident)
    fit = rec.time_s < ident.t_split_s
    n1, r1 = _metrics(y[fit], sim[fit])
    n2, r2 = _metrics(y[~fit], sim[~fit]) if (~fit).any() else (None, None)
    c1 = c2 = None
    if ident.core is not None:
        core = ident.core
        simc = simulate_identified(ident, poly_us=core["poly_us"], tau_up=core["time_constant_s"],
                                   tau_down=core["time_constant_s"], dead=0.0, offset=core["thrust_offset_n"])
        c1, _ = _metrics(y[fit], simc[fit])
        c2, _ = _metrics(y[~fit], simc[~fit]) if (~fit).any() else (None, None)
    return Validation(n1, r1, n2, r2, c1, c2, pe, max_pe, sim, y - sim)
