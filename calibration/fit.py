"""Identification of the Hammerstein ESC+motor model (seed 000 §1.3) from a thrust-stand record.

Model (normalized a0 = 1, K = b0/(a0 - a1) = 1, so the polynomial is the steady-state thrust in N)::

    y(t) = F(t) + c_tare + noise,   τ·Ḟ = ũ(u(t - d)) - F,   ũ = p3·u³ + p2·u² + p1·u + p0 (0 below u_spin)

The seed's core is the cubic and one first-order lag (a1 = e^{-Ts/τ}, b0 = 1 - a1); reported extensions
are the separate spin-down time constant τ_down, the dead time d, the load-cell tare c_tare, the spin
threshold u_spin and the torque ratio γ (seed 000: M = γ·F).

Method:

1. Constant-command segments; the mean of the second half of each is a settled plateau (static point).
2. Rest plateaus (idle command, or ~zero thrust) give the tare and bracket the spin threshold; a weighted
   cubic through the spinning plateaus starts the polynomial; 10 %/63 % crossing times of the step
   responses start τ_up, τ_down and d.
3. Output-error least squares (``scipy.optimize.least_squares``) on the whole fit part of the record, the
   model simulated exactly at every sample time (``calibration.simulate``, numba). Samples where the
   model is settled (constant) are merged into one residual √n·mean(r) per plateau, which has the same
   minimizer as the full sum (Σ(yᵢ - m)² = Σ(yᵢ - ȳ)² + n(ȳ - m)²) and makes an hour at 1 kHz cheap.
4. Parameter covariance s²·(JᵀJ)⁻¹ from the Jacobian at the optimum (s² from the full residual), 95 %
   intervals ±1.96σ; the held-out last part of the record is only simulated, never fitted
   (``calibration.validate``).

A record of settled points only (sample interval > 0.5 s, e.g. Tyto "steps test" exports) gets the
static part only: the time constants are then not identifiable and reported as such.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from calibration.poly import affine_poly_matrix, poly_derivative, polyval_high_first
from calibration.readers import RecordError, ThrustRecord
from calibration.simulate import command_segments, simulate_lag
from calibration.units import affine_to_us
from sitl.motors import MotorModel

STATIC_POINTS_DT_S = 0.5  # median sample interval above which rows are settled points, not a time series
Z95 = 1.959963984540054


@dataclass
class Plateau:
    """A settled constant-command level: mean thrust (raw, tare included) over its second half."""

    cmd: float
    cmd_us: float
    t_start_s: float
    t_end_s: float
    mean_n: float
    std_n: float
    n: int
    torque_nm: float = math.nan
    part: str = "fit"
    spinning: bool = True


@dataclass
class Step:
    """A command step between two plateaus, with its 10 %/63 % crossing estimates."""

    t_s: float
    from_us: float
    to_us: float
    delta_n: float
    tau_s: float
    dead_time_s: float

    @property
    def up(self) -> bool:
        return self.delta_n > 0


@dataclass
class FitOptions:
    validate_fraction: float = 0.2
    pwm_min_us: float | None = None  # default: 1000 µs, or the lowest command if below
    pwm_max_us: float | None = None  # default: the highest command of the record (no extrapolation)
    max_dead_time_samples: float = 12.0  # upper bound of the dead time: this many samples or
    max_dead_time_s: float = 0.25  # this long, whichever is larger (real Tyto logs show ~110 ms)
    separate_down_dead_time: bool = True  # extension: spin-down commands may act with another latency
    compare_core: bool = True  # also fit the seed's core (τ_down = τ, d = 0) to show what extensions buy


@dataclass
class Identification:
    """Result of ``identify``: the model, its uncertainty, the data it came from, and the warnings."""

    record: ThrustRecord
    model: MotorModel | None  # None when the dynamics are not identifiable (static points only)
    poly_us: np.ndarray
    poly_cov_us: np.ndarray
    poly_input: np.ndarray
    poly_cov_input: np.ndarray
    thrust_offset_n: float
    thrust_offset_se_n: float | None
    spin_threshold_us: float
    pwm_min_us: float
    pwm_max_us: float
    sample_time_s: float
    time_constant_s: float | None
    time_constant_down_s: float | None
    dead_time_s: float | None
    dead_time_down_s: float | None
    se: dict[str, float | None]
    gamma: float | None
    gamma_se: float | None
    torque_sign: int
    torque_offset_nm: float | None
    plateaus: list[Plateau]
    steps: list[Step]
    t_split_s: float
    dynamic: bool
    thrust_sign: int
    warnings: list[str] = field(default_factory=list)
    core: dict | None = None  # seed-core-only fit (τ_down = τ, d = 0): time constant and nrmse
    measured_n: np.ndarray | None = None  # thrust as fitted (sign-corrected, tare included)
    n_fit_samples: int = 0
    n_residuals: int = 0
    nfev: int = 0

    def static_thrust_n(self, cmd_us: np.ndarray | float) -> np.ndarray:
        """Identified steady-state thrust (tare removed) [N]."""
        return static_model(self).static_thrust_n(cmd_us)

    def static_band_n(self, cmd_us: np.ndarray) -> np.ndarray:
        """95 % half-width of the static curve from the polynomial covariance."""
        u = np.asarray(cmd_us, dtype=float)
        g = np.vstack([u**3, u**2, u, np.ones_like(u)])
        var = np.einsum("in,ij,jn->n", g, self.poly_cov_us, g)
        return Z95 * np.sqrt(np.maximum(var, 0.0))


def step_summary(steps: list[Step]) -> dict:
    """Medians of the per-step 10 %/63 % estimates (model-free, like the authors' own exponential fits)."""
    ups = [s for s in steps if s.up]
    dns = [s for s in steps if not s.up]

    def med(v):
        return float(np.median(v)) if v else None

    return {"n_up": len(ups), "n_down": len(dns),
            "time_constant_up_s": med([s.tau_s for s in ups]), "time_constant_down_s": med([s.tau_s for s in dns]),
            "dead_time_up_s": med([s.dead_time_s for s in ups]), "dead_time_down_s": med([s.dead_time_s for s in dns])}


def static_model(ident: Identification) -> MotorModel:
    """The identified model, or (static-only records) a MotorModel carrying only the static part."""
    if ident.model is not None:
        return ident.model
    return MotorModel.from_continuous(tuple(ident.poly_us), 0.02, ident.sample_time_s,
                                      pwm_min_us=ident.pwm_min_us, pwm_max_us=ident.pwm_max_us,
                                      spin_threshold_us=ident.spin_threshold_us)


# --------------------------------------------------------------------------------------------- plateaus
def find_plateaus(rec: ThrustRecord, t_split: float, dynamic: bool, thrust: np.ndarray) -> list[Plateau]:
    """Settled levels: per constant-command segment the second half's mean (time series), or every row
    (settled points)."""
    t, cmd_us = rec.time_s, rec.cmd_us
    tq = rec.torque_nm
    ok = np.isfinite(thrust)
    out: list[Plateau] = []
    if not dynamic:
        for i in np.flatnonzero(ok):
            part = "fit" if i < t_split else "validation"  # t_split is a row index for static records
            q = float(tq[i]) if tq is not None and np.isfinite(tq[i]) else math.nan
            out.append(Plateau(float(rec.cmd[i]), float(cmd_us[i]), float(t[i]), float(t[i]), float(thrust[i]),
                               math.nan, 1, q, part))
        return out
    _, _, starts = command_segments(t, cmd_us)
    ends = np.r_[starts[1:], t.size]
    for a, b in zip(starts, ends, strict=True):
        t0 = float(t[a])
        t1 = float(t[b]) if b < t.size else float(t[-1])
        if t1 - t0 < 0.08:
            continue
        tm = t0 + 0.5 * (t1 - t0)
        sel = slice(a, b)
        m = ok[sel] & (t[sel] >= tm)
        if m.sum() < 3:
            continue
        y = thrust[sel][m]
        q = math.nan
        if tq is not None:
            qq = tq[sel][m & np.isfinite(tq[sel])]
            q = float(qq.mean()) if qq.size else math.nan
        part = "fit" if t1 <= t_split + 1e-9 else ("validation" if tm >= t_split else "straddle")
        if part == "straddle":
            continue
        out.append(Plateau(float(rec.cmd[a]), float(cmd_us[a]), t0, t1, float(y.mean()), float(y.std(ddof=1)),
                           int(y.size), q, part))
    return out


def _levels(plats: list[Plateau]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distinct commands with the sample-weighted mean thrust and total count."""
    u = np.array([p.cmd_us for p in plats])
    y = np.array([p.mean_n for p in plats])
    w = np.array([p.n for p in plats], dtype=float)
    keys = np.round(u, 6)
    lv = np.unique(keys)
    mean = np.array([np.average(y[keys == k], weights=w[keys == k]) for k in lv])
    cnt = np.array([w[keys == k].sum() for k in lv])
    return lv, mean, cnt


def find_steps(rec: ThrustRecord, thrust: np.ndarray, plats: list[Plateau], min_delta: float) -> list[Step]:
    """Step responses between consecutive plateaus: τ ≈ (t63 - t10)/0.895, d ≈ t63 - τ."""
    t = rec.time_s
    ok = np.isfinite(thrust)
    steps = []
    by_start = {p.t_start_s: p for p in plats}
    seg_t, seg_u, seg_i = command_segments(t, rec.cmd_us)
    for k in range(1, seg_t.size):
        prev, cur = by_start.get(float(seg_t[k - 1])), by_start.get(float(seg_t[k]))
        if prev is None or cur is None:
            continue
        delta = cur.mean_n - prev.mean_n
        if abs(delta) < min_delta:
            continue
        a = seg_i[k]
        b = seg_i[k + 1] if k + 1 < seg_i.size else t.size
        m = ok[a:b]
        tt = t[a:b][m] - seg_t[k]
        z = (thrust[a:b][m] - prev.mean_n) / delta
        crossings = []
        for level in (0.1, 0.632):
            idx = np.flatnonzero(z >= level)
            if idx.size == 0:
                break
            j = idx[0]
            if j == 0:
                crossings.append(tt[0])
            else:
                z0, z1 = z[j - 1], z[j]
                crossings.append(tt[j - 1] + (level - z0) / (z1 - z0) * (tt[j] - tt[j - 1]))
        if len(crossings) < 2:
            continue
        tau = (crossings[1] - crossings[0]) / (1.0 - 0.1054)
        tau = max(tau, 1e-4)
        d = max(crossings[1] - tau, 0.0)
        steps.append(Step(float(seg_t[k]), float(seg_u[k - 1]), float(seg_u[k]), float(delta), float(tau), float(d)))
    return steps


# --------------------------------------------------------------------------------------------- helpers
def _wls_poly(x: np.ndarray, y: np.ndarray, w: np.ndarray, deg: int) -> tuple[np.ndarray, np.ndarray]:
    """Weighted LS polynomial in x (coefficients [c3..c0], zeros above ``deg``) and its covariance."""
    X = np.vstack([x**k for k in range(deg, -1, -1)]).T
    sw = np.sqrt(w)
    coef, *_ = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)
    resid = (y - X @ coef) * sw
    dof = max(len(y) - (deg + 1), 1)
    s2 = float(resid @ resid) / dof if len(y) > deg + 1 else 0.0
    cov = s2 * np.linalg.pinv((X * w[:, None]).T @ X)
    c = np.zeros(4)
    c[3 - deg:] = coef
    C = np.zeros((4, 4))
    C[3 - deg:, 3 - deg:] = cov
    return c, C


def _detect_clipping(y: np.ndarray) -> bool:
    v = y[np.isfinite(y)]
    if v.size < 20:
        return False
    top = v.max()
    span = top - v.min()
    at_top = np.count_nonzero(v >= top - 1e-9 * max(abs(top), 1.0))
    near = np.count_nonzero(v >= top - 1e-4 * span)
    return at_top >= 5 and near >= 5 and at_top >= 0.002 * v.size


def _settle_groups(t: np.ndarray, change_t: np.ndarray, settle_s: float,
                   max_transient: int = 150_000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual groups: (sample indices used, group starts into them, counts).

    Settled runs inside one segment are merged (the model is constant there), transient samples stay
    alone. Very long records keep the transients of an evenly spread subset of the steps only (at most
    ``max_transient`` samples); every settled plateau still enters.
    """
    seg = np.searchsorted(change_t, t, side="right") - 1
    since = t - change_t[np.clip(seg, 0, None)]
    settled = (since > settle_s) | (seg <= 0)
    n_tr = int(np.count_nonzero(~settled))
    use = np.ones(t.size, dtype=bool)
    if n_tr > max_transient:
        keep_every = int(math.ceil(n_tr / max_transient))
        keep_seg = (np.arange(change_t.size) % keep_every) == 0
        use = settled | keep_seg[np.clip(seg, 0, None)]
    idx = np.flatnonzero(use)
    s_u, g_u = settled[idx], seg[idx]
    n = idx.size
    new = np.ones(n, dtype=bool)
    if n > 1:
        new[1:] = ~s_u[1:] | ~s_u[:-1] | (g_u[1:] != g_u[:-1])
    starts = np.flatnonzero(new)
    counts = np.diff(np.r_[starts, n])
    return idx, starts, counts


# --------------------------------------------------------------------------------------------- main entry
def identify(rec: ThrustRecord, opts: FitOptions | None = None) -> Identification:
    """Identify the model from ``rec`` (see the module docstring). Raises RecordError on unusable data."""
    opts = opts or FitOptions()
    warnings: list[str] = []
    name = rec.source.rsplit("/", 1)[-1]
    t = rec.time_s
    cmd_us = rec.cmd_us
    thrust = rec.thrust_n.copy()
    finite = np.isfinite(thrust)
    if finite.sum() < 4:
        raise RecordError(f"{name}: column '{rec.col('thrust')}' has fewer than 4 numeric values")
    if np.ptp(cmd_us) == 0:
        raise RecordError(f"{name}: column '{rec.col('cmd')}' is constant ({rec.cmd[0]:g}): nothing to identify")
    ts_all = np.diff(t[finite])
    median_dt = float(np.median(ts_all)) if ts_all.size else math.inf
    dynamic = median_dt <= STATIC_POINTS_DT_S
    if dynamic and np.any(np.diff(t) < 0):
        i = int(np.flatnonzero(np.diff(t) < 0)[0]) + 1
        raise RecordError(f"{name}: column '{rec.col('time')}' goes backwards at data row {i + 1}")
    if not 0.0 <= opts.validate_fraction < 0.9:
        raise RecordError(f"validate fraction {opts.validate_fraction} must lie in [0, 0.9)")

    # split: last fraction of the record (time for series, rows for settled points)
    if dynamic:
        t_split = float(t[0] + (1.0 - opts.validate_fraction) * (t[-1] - t[0])) if opts.validate_fraction else math.inf
        fit_mask = finite & (t < t_split)
    else:
        idx = np.flatnonzero(finite)
        n_val = int(round(opts.validate_fraction * idx.size))
        t_split = float(idx[-n_val]) if n_val else math.inf
        fit_mask = finite & (np.arange(t.size) < t_split)

    # orientation: thrust must rise with the command
    plats = find_plateaus(rec, t_split, dynamic, thrust)
    fit_plats = [p for p in plats if p.part == "fit"]
    if len({round(p.cmd_us, 6) for p in fit_plats}) < 2:
        raise RecordError(
            f"{name}: column '{rec.col('cmd')}': fewer than 2 settled command levels in the fit part "
            "(hold each level long enough, or lower --validate-fraction)"
        )
    lv, lm, lc = _levels(fit_plats)
    thrust_sign = 1
    if np.corrcoef(lv, lm)[0, 1] < 0:
        thrust_sign = -1
        thrust = -thrust
        for p in plats:
            p.mean_n = -p.mean_n
        lm = -lm
        warnings.append(f"column '{rec.col('thrust')}': thrust falls with the command; sign flipped (pusher mount?)")
    if _detect_clipping(thrust):
        warnings.append(f"column '{rec.col('thrust')}': readings stick at their maximum "
                        f"({np.nanmax(thrust):.3g} N): load cell clipped/saturated?")

    # noise level from plateau scatter
    stds = np.array([p.std_n for p in fit_plats if np.isfinite(p.std_n)])
    sigma = float(np.median(stds)) if stds.size else 0.0

    # rest level (tare) and spin threshold bracket
    span0 = float(lm.max() - lm.min())
    has_rest = bool(lv[0] <= 1000.0 + 1.0 or abs(lm[0]) < 0.01 * span0)
    offset0 = float(lm[0]) if has_rest else 0.0
    if not has_rest:
        warnings.append("no plateau at rest (idle command): the load-cell tare is not identifiable, assumed 0")
    level_thr = max(0.01 * (lm.max() - offset0), 4.0 * sigma)
    rest = np.zeros(lv.size, dtype=bool)
    if has_rest:
        for i in range(lv.size):
            if lm[i] - offset0 <= level_thr:
                rest[i] = True
            else:
                break
    spin = ~rest
    if spin.sum() < 2:
        raise RecordError(f"{name}: column '{rec.col('thrust')}': fewer than 2 command levels with thrust")
    for p in plats:
        p.spinning = bool(p.cmd_us > lv[rest].max()) if rest.any() else True

    # command range
    pwm_min = opts.pwm_min_us if opts.pwm_min_us is not None else min(1000.0, float(np.min(cmd_us)))
    pwm_max = opts.pwm_max_us if opts.pwm_max_us is not None else float(np.max(cmd_us))
    u_lo, u_hi = float(lv[spin].min()), float(lv[spin].max())
    uc, us = 0.5 * (u_lo + u_hi), max(0.5 * (u_hi - u_lo), 1e-6)
    a_in, b_in = affine_to_us(rec.input_unit)
    m_us = affine_poly_matrix(1.0 / us, -uc / us)  # c -> raw µs coefficients
    m_in = affine_poly_matrix(a_in / us, (b_in - uc) / us)  # c -> raw input-unit coefficients

    n_lv = int(spin.sum())
    deg = min(3, n_lv - 1)
    if n_lv < 5:
        warnings.append(f"only {n_lv} spinning command levels: too few for a well-determined cubic"
                        + (f" (degree reduced to {deg})" if deg < 3 else ""))
    c0, c_cov = _wls_poly((lv[spin] - uc) / us, lm[spin] - offset0, lc[spin], deg)

    def threshold_for(c: np.ndarray) -> float:
        if not rest.any():
            return max(pwm_min, u_lo - 1e-6)
        lo = float(lv[rest].max())
        p_lo = polyval_high_first(c, (lo - uc) / us)
        p_hi = polyval_high_first(c, (u_lo - uc) / us)
        if p_lo >= 0:
            return lo
        if p_hi <= 0:
            return u_lo - 1e-6
        grid = np.linspace(lo, u_lo, 401)
        vals = polyval_high_first(c, (grid - uc) / us)
        j = int(np.argmax(vals > 0))
        return float(grid[max(j - 1, 0)])

    thr = min(max(threshold_for(c0), pwm_min), pwm_max - 1e-6)
    if not rest.any():
        warnings.append("no idle plateau: spin threshold set to the lowest measured command with thrust")

    # dynamics
    steps: list[Step] = []
    tau_up = tau_dn = dead = dead_dn = None
    se: dict[str, float | None] = {"time_constant_s": None, "time_constant_down_s": None, "dead_time_s": None,
                                   "dead_time_down_s": None, "thrust_offset_n": None, "a1": None, "b0": None}
    core = None
    n_res = 0
    nfev = 0
    ts = median_dt if dynamic else math.nan
    offset = offset0
    offset_se = None
    c_fit, C_fit = c0, c_cov
    thr_searched = None
    if dynamic:
        min_delta = max(0.1 * (lm.max() - offset0), 8.0 * sigma)
        steps = find_steps(rec, thrust, [p for p in fit_plats], min_delta)
        ups = [s for s in steps if s.up]
        dns = [s for s in steps if not s.up]
        if not steps:
            warnings.append("no steps between settled levels: time constants and dead time are not identifiable "
                            "(their values below come from ramps only)")
        elif not ups or not dns:
            warnings.append(f"no steps {'up' if not ups else 'down'}: the "
                            f"{'spin-up' if not ups else 'spin-down'} time constant is poorly determined")
        dynamic_ok = True
        two_d = bool(ups and dns and opts.separate_down_dead_time)
        if dynamic_ok:
            d_max = max(opts.max_dead_time_samples * ts, opts.max_dead_time_s)
            tau_all = [s.tau_s for s in steps] or [3.0 * ts]
            tau_up0 = float(np.median([s.tau_s for s in ups] or tau_all))
            tau_dn0 = float(np.median([s.tau_s for s in dns] or tau_all))
            d0 = float(np.clip(np.median([s.dead_time_s for s in ups] or [s.dead_time_s for s in steps] or [ts]),
                               0.0, d_max))
            d_dn0 = float(np.clip(np.median([s.dead_time_s for s in dns] or [d0]), 0.0, d_max))
            change_t, seg_u, _ = command_segments(t, cmd_us)
            tf = t[fit_mask]
            yf = thrust[fit_mask]
            free = list(range(3 - deg, 4))

            # θ = [free poly coefficients..., τ_up, τ_down, d, tare, d_down]
            def unpack(th: np.ndarray) -> tuple[np.ndarray, float, float, float, float, float]:
                c = np.zeros(4)
                c[free] = th[: len(free)]
                k = len(free)
                off = th[k + 3] if has_rest else 0.0
                d_dn = th[k + 4] if two_d else th[k + 2]
                return c, th[k], th[k + 1], th[k + 2], off, d_dn

            base_fixed = {}

            thr_cell = [thr]

            def targets(c: np.ndarray) -> np.ndarray:
                mm = MotorModel(poly=tuple(m_us @ c), a1=0.5, b0=0.5, sample_time_s=ts, pwm_min_us=pwm_min,
                                pwm_max_us=pwm_max, spin_threshold_us=thr_cell[0])
                return mm.static_thrust_n(seg_u)

            group_cache: dict[tuple[float, int], tuple] = {}

            def groups(settle_s: float, max_tr: int):
                key = (round(settle_s, 9), max_tr)
                if key not in group_cache:
                    group_cache[key] = _settle_groups(tf, change_t, settle_s, max_tr)
                return group_cache[key]

            def run_ls(th0, lo, hi, fixed: dict[int, float], settle_s: float, max_tr: int = 60_000):
                use, starts, counts = groups(settle_s, max_tr)
                sq = np.sqrt(counts)
                rep_t = tf[use][starts]  # one simulated value per group (constant within a settled group)
                ybar = np.add.reduceat(yf[use], starts) / counts
                idx_free = [i for i in range(len(th0)) if i not in fixed]

                def full(thf):
                    th = np.array(th0, dtype=float)
                    for i, v in fixed.items():
                        th[i] = v
                    th[idx_free] = thf
                    return th

                def resid_full(th):
                    c, tu, tdn, d, off, ddn = unpack(th)
                    return yf - off - simulate_lag(change_t, targets(c), tf, tu, tdn, d, dead_time_down_s=ddn)

                def fun(thf):
                    c, tu, tdn, d, off, ddn = unpack(full(thf))
                    return sq * (ybar - off - simulate_lag(change_t, targets(c), rep_t, tu, tdn, d,
                                                           dead_time_down_s=ddn))

                r = least_squares(fun, np.asarray(th0)[idx_free], bounds=(np.asarray(lo)[idx_free],
                                                                           np.asarray(hi)[idx_free]),
                                  x_scale="jac", method="trf", max_nfev=60 * (len(idx_free) + 1))
                return full(r.x), r, idx_free, resid_full(full(r.x)), starts.size

            k = len(free)
            if not has_rest:
                base_fixed[k + 3] = 0.0
            if not two_d:
                base_fixed[k + 4] = 0.0  # unused: d_down follows d
            th0 = list(c0[free]) + [tau_up0, tau_dn0, d0, offset0, d_dn0]
            lo = [-np.inf] * k + [1e-4, 1e-4, 0.0, -np.inf, 0.0]
            hi = [np.inf] * k + [5.0, 5.0, d_max, np.inf, d_max]
            th0 = np.clip(np.array(th0), np.array(lo) + 1e-12, np.array(hi) - 1e-12)
            best = None
            starts_d = [(d0, d_dn0), (0.0, 0.0), (0.5 * d_max, 0.5 * d_max)]
            for d_start, ddn_start in starts_d:
                th_s = th0.copy()
                th_s[k + 2] = min(max(d_start, 0.0), d_max)
                th_s[k + 4] = min(max(ddn_start, 0.0), d_max)
                settle = d_max + 8.0 * 1.5 * max(tau_up0, tau_dn0)
                cand = run_ls(th_s, lo, hi, base_fixed, settle, 20_000)  # starts on a lighter subset
                if best is None or cand[1].cost < best[1].cost:
                    best = cand
            th, res, idx_free, rfull, n_res = best
            nfev = int(res.nfev)
            settle = max(th[k + 2], th[k + 4] if two_d else 0.0) + 8.0 * max(th[k], th[k + 1]) + 2 * ts
            if rest.any():
                # spin threshold: 1-D search of the output error over the gap between the highest rest level
                # and the lowest spinning level (the ramps and steps crossing it locate the thrust onset)
                use, starts, counts = groups(settle, 20_000)
                rep_t, sq = tf[use][starts], np.sqrt(counts)
                ybar = np.add.reduceat(yf[use], starts) / counts
                c_, tu_, td_, d_, off_, ddn_ = unpack(th)
                cands = np.unique(np.r_[np.linspace(float(lv[rest].max()), u_lo, 61), thr])
                costs = []
                for cand in cands:
                    thr_cell[0] = float(min(max(cand, pwm_min), pwm_max - 1e-6))
                    r_ = sq * (ybar - off_ - simulate_lag(change_t, targets(c_), rep_t, tu_, td_, d_,
                                                          dead_time_down_s=ddn_))
                    costs.append(float(r_ @ r_))
                costs = np.array(costs)
                if costs.max() - costs.min() > 1e-9 * costs.min():  # no command in the gap: nothing to learn
                    best_i = np.flatnonzero(costs <= costs.min() * (1 + 1e-9))
                    thr_cell[0] = float(min(max(np.median(cands[best_i]), pwm_min), pwm_max - 1e-6))
                    thr_searched = thr_cell[0]
                else:
                    thr_cell[0] = thr
            # second pass with the grouping from the fitted time constants (and the searched threshold)
            th, res, idx_free, rfull, n_res = run_ls(th, lo, hi, base_fixed, settle)
            nfev += int(res.nfev)
            c_fit, tau_up, tau_dn, dead, offset, dead_dn = unpack(th)
            # covariance
            J = res.jac
            p = J.shape[1]
            s2 = float(rfull @ rfull) / max(rfull.size - p, 1)
            cov_free = s2 * np.linalg.pinv(J.T @ J)
            cov = np.zeros((len(th), len(th)))
            cov[np.ix_(idx_free, idx_free)] = cov_free
            C_fit = np.zeros((4, 4))
            C_fit[np.ix_(free, free)] = cov[:k, :k]
            sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
            se["time_constant_s"], se["time_constant_down_s"], se["dead_time_s"] = (float(sd[k]), float(sd[k + 1]),
                                                                                    float(sd[k + 2]))
            if has_rest:
                offset_se = float(sd[k + 3])
                se["thrust_offset_n"] = offset_se
            se["dead_time_down_s"] = float(sd[k + 4]) if two_d else se["dead_time_s"]
            if two_d and abs(dead_dn - dead) > 2.0 * ts:
                warnings.append(f"spin-down responses start {dead_dn * 1e3:.0f} ms after the command, spin-up ones "
                                f"{dead * 1e3:.0f} ms: reported as dead_time_down_s; MotorModel and motor.toml carry "
                                "one dead time (the spin-up one)")
            a1 = math.exp(-ts / tau_up)
            se["a1"] = a1 * ts / tau_up**2 * se["time_constant_s"]
            se["b0"] = se["a1"]
            if dead >= 0.98 * d_max:
                warnings.append(f"dead time {dead * 1e3:.1f} ms is at its upper bound "
                                f"({d_max * 1e3:.0f} ms): check the logging latency")
            for nm, v, e in (("spin-up time constant", tau_up, se["time_constant_s"]),
                             ("spin-down time constant", tau_dn, se["time_constant_down_s"])):
                if e is not None and e > 0.5 * v:
                    warnings.append(f"{nm} {v * 1e3:.2f} ms ± {e * 1e3:.2f} ms (1σ) is not determined by this record")
            if tau_up < 2.0 * ts or tau_dn < 2.0 * ts:
                warnings.append(f"sample interval {ts * 1e3:.1f} ms is too long for the time constants "
                                f"(τ_up {tau_up * 1e3:.1f} ms, τ_down {tau_dn * 1e3:.1f} ms; want ≥ 2 samples per τ, "
                                "better ≥ 5): log faster")
            if opts.compare_core:  # the seed's core alone: τ_down tied to τ_up, d = 0
                th_core = th.copy()
                th_core[k + 2] = 0.0
                th_core[k + 4] = 0.0
                idx_core = [i for i in range(len(th)) if i not in (k + 1, k + 2, k + 4) and i not in base_fixed]
                use, starts, counts = groups(settle, 20_000)
                sq = np.sqrt(counts)
                rep_t = tf[use][starts]
                ybar = np.add.reduceat(yf[use], starts) / counts

                def fun_core(x):
                    thc = th_core.copy()
                    thc[idx_core] = x
                    thc[k + 1] = thc[k]
                    thc[k + 2] = 0.0
                    c, tu, _tdn, _d, off, _ddn = unpack(thc)
                    return sq * (ybar - off - simulate_lag(change_t, targets(c), rep_t, tu, tu, 0.0))

                rc = least_squares(fun_core, th_core[idx_core],
                                   bounds=(np.asarray(lo)[idx_core], np.asarray(hi)[idx_core]),
                                   x_scale="jac", method="trf", max_nfev=40 * (len(idx_core) + 1))
                thc = th_core.copy()
                thc[idx_core] = rc.x
                cc, tuc, _, _, offc, _ = unpack(thc)
                core = {"poly_c": cc, "time_constant_s": float(tuc), "thrust_offset_n": float(offc)}

    poly_us = m_us @ c_fit
    cov_us = m_us @ C_fit @ m_us.T
    poly_in = m_in @ c_fit
    cov_in = m_in @ C_fit @ m_in.T
    thr = thr_searched if thr_searched is not None else min(max(threshold_for(c_fit), pwm_min), pwm_max - 1e-6)
    if not dynamic:
        ts = 0.01
        warnings.append(f"settled points only (median interval {median_dt:.2g} s between samples): time constants "
                        "and dead time are not identifiable; pass them (--tau-s, --tau-down-s) to export a model")
    # monotonic check over the range
    grid = np.linspace(thr, pwm_max, 512)
    if np.any(poly_derivative(poly_us, grid) < 0):
        warnings.append(f"fitted curve is not monotonic over {thr:.0f}..{pwm_max:.0f} µs: "
                        "the inverse (thrust -> command) is ambiguous there")

    model = None
    if tau_up is not None:
        model = MotorModel.from_continuous(tuple(float(p) for p in poly_us), float(tau_up), float(ts),
                                           pwm_min_us=float(pwm_min), pwm_max_us=float(pwm_max),
                                           spin_threshold_us=float(thr), time_constant_down_s=float(tau_dn),
                                           dead_time_s=float(dead))

    # torque ratio γ from the spinning plateaus (seed 000: M = γ·F)
    gamma = gamma_se = q0 = None
    torque_sign = 1
    tp = [p for p in fit_plats if p.spinning and np.isfinite(p.torque_nm)]
    rest_q = [p.torque_nm for p in fit_plats if has_rest and abs(p.cmd_us - lv[0]) < 1e-6 and np.isfinite(p.torque_nm)]
    if len(tp) >= 2:
        f = np.array([p.mean_n - offset for p in tp])
        q = np.array([p.torque_nm for p in tp])
        if rest_q:  # torque tare from the rest level, then M = γ·F through the origin (seed 000)
            q0 = float(np.mean(rest_q))
            g = float(f @ (q - q0) / (f @ f))
            r = q - q0 - g * f
            g_se = math.sqrt(float(r @ r) / max(len(q) - 1, 1) / float(f @ f))
        else:  # no rest level: torque tare as an intercept
            X = np.vstack([f, np.ones_like(f)]).T
            coef, *_ = np.linalg.lstsq(X, q, rcond=None)
            r = q - X @ coef
            cov = float(r @ r) / max(len(q) - 2, 1) * np.linalg.pinv(X.T @ X)
            g, q0, g_se = float(coef[0]), float(coef[1]), float(math.sqrt(max(cov[0, 0], 0.0)))
        torque_sign = 1 if g >= 0 else -1
        gamma, gamma_se = abs(g), g_se

    if core is not None:
        core["poly_us"] = m_us @ core.pop("poly_c")

    ident = Identification(
        record=rec, model=model, poly_us=poly_us, poly_cov_us=cov_us, poly_input=poly_in, poly_cov_input=cov_in,
        thrust_offset_n=float(offset), thrust_offset_se_n=offset_se, spin_threshold_us=float(thr),
        pwm_min_us=float(pwm_min), pwm_max_us=float(pwm_max), sample_time_s=float(ts),
        time_constant_s=None if tau_up is None else float(tau_up),
        time_constant_down_s=None if tau_dn is None else float(tau_dn),
        dead_time_s=None if dead is None else float(dead),
        dead_time_down_s=None if dead_dn is None else float(dead_dn), se=se, gamma=gamma, gamma_se=gamma_se,
        torque_sign=torque_sign, torque_offset_nm=q0, plateaus=plats, steps=steps, t_split_s=t_split,
        dynamic=dynamic and tau_up is not None, thrust_sign=thrust_sign, warnings=warnings, core=core,
        measured_n=thrust, n_fit_samples=int(fit_mask.sum()), n_residuals=int(n_res), nfev=nfev,
    )
    return ident
