"""What the three controllers share: the error vector, gravity feed-forward, anti-windup, the output.

Every controller here is linear state feedback on the reduced model of seed 000 Eq. 2 (see
``reduced_model``), possibly augmented with integrators: ``u = -K·[e; ξ]`` with

    e = (z - z_ref, φ - φ_ref, θ - θ_ref, wrap(ψ - ψ_ref), ż - ż_ref, p, q, r),   ξ = ∫ e_i dt

and ``u = [δT, τx, τy, τz]``; only the design of K differs (LQR, seed 000 PD, Beard PID). The height
error is clamped to ``max_height_error_m`` (a big step becomes a bounded climb), roll/pitch setpoints
to ``max_tilt_deg``. ż_ref is the setpoint's ``vel_ned_m_s[2]`` when given (non-zero), else the rate
of a ramped height setpoint (finite difference, up to ``max_climb_rate_m_s``; faster jumps are steps
and get none), and the rate of ż_ref is a feed-forward z̈_ref, so a take-off ramp is followed
without lag and without integrator wind-up. The thrust is the gravity feed-forward with tilt
compensation (Beard eq. 66; seed 000's hover point F_0 = m·g/n)::

    T = (m·(g - z̈_ref) + δT) / max(cosφ·cosθ, cos(max_tilt))

clamped to the rotors' total range. Integrators run only when airborne (height above
``integrate_above_m``), with a healthy estimate, while their channel is not saturated and while the
error is not moving fast (|ż - ż_ref| or |p|, |q|, |r| below ``integrate_below_*``: a step's transient
does not wind them up, a steady offset does not move and is integrated away) — conditional
integration — and are clamped so that their contribution stays below ``integral_limit_fraction`` of
the hover thrust (height) or the torque authority (attitude, yaw).

``update`` costs ~10 µs: the gains are precomputed, the runtime is plain floats (K as sparse rows).
A non-finite estimate or setpoint is counted (``bad_inputs``) and the previous wrench is held.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from quadlink.control.config import ControllerConfig, load_config
from quadlink.control.limits import rotor_thrust_limits, wrench_authority
from quadlink.control.reduced_model import (
    INPUTS,
    IPHI,
    IPSI,
    ITHETA,
    IZ,
    STATES,
    augment_actuator_lag,
    augment_integrators,
    augment_integrators_discrete,
    reduced_model,
    zoh,
)
from quadlink.samples import Setpoint, StateEstimate, Wrench
from sitl.airframe import Airframe

_TWO_PI = 2.0 * math.pi
_MAX_FF_ACCEL = 0.5 * 9.80665  # largest climb acceleration feed-forward [m/s²]; more is a step
# Input channel that an integrator on a state acts through (for conditional integration).
_CHANNEL = {IZ: 0, IPHI: 1, ITHETA: 2, IPSI: 3}


class Controller:
    """Base class: ``update(est, sp) -> Wrench``, ``reset()``, ``gains()``. Subclasses set ``K`` in ``_design``."""

    name = "base"
    #: states (indices into ``reduced_model.STATES``) whose error is integrated
    integral_states: tuple[int, ...] = ()
    #: time constant of the modelled actuator lag on the virtual input (0: none; see ``Lqr``)
    actuator_tau_s: float = 0.0

    @property
    def n_actuator_states(self) -> int:
        return 4 if self.actuator_tau_s > 0 else 0

    def __init__(
        self,
        airframe: Airframe,
        config: ControllerConfig | dict[str, Any] | None = None,
        rate_hz: float = 250.0,
    ) -> None:
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        self.airframe = airframe
        self.config = config if isinstance(config, ControllerConfig) else load_config(config)
        self.rate_hz = float(rate_hz)
        self.dt_s = 1.0 / self.rate_hz
        common = self.config.common
        # Nominal model only: the controller never knows the true mass of a mismatched vehicle.
        self.mass_kg = float(airframe.mass_kg)
        self.hover_thrust_n = self.mass_kg * airframe.gravity_m_s2
        lo, hi = rotor_thrust_limits(airframe)
        self.thrust_min_n, self.thrust_max_n = float(lo.sum()), float(hi.sum())
        self.authority = wrench_authority(airframe)
        self.max_tilt_rad = math.radians(common.max_tilt_deg)
        self._cos_min = math.cos(self.max_tilt_rad)
        self._max_dz = common.max_height_error_m
        self._airborne_h = common.integrate_above_m
        self._max_climb = common.max_climb_rate_m_s
        rb = math.radians(common.integrate_below_rate_deg_s)
        self._rate_band = (common.integrate_below_vz_m_s, rb, rb, rb)
        self.model = reduced_model(airframe)
        self._act_a = math.exp(-self.dt_s / self.actuator_tau_s) if self.actuator_tau_s > 0 else 0.0
        K = np.array(self._design(), dtype=float)
        K[np.abs(K) < 1e-12 * np.abs(K).max()] = 0.0  # round-off of the Riccati solve on decoupled channels
        self.K = K
        n_aug = 8 + self.n_actuator_states + len(self.integral_states)
        if self.K.shape != (4, n_aug):
            raise RuntimeError(f"{type(self).__name__}: K has shape {self.K.shape}, expected (4, {n_aug})")
        # K as sparse rows of (column, gain) for a plain-float product at run time
        self._rows = [[(j, float(k)) for j, k in enumerate(row) if k != 0.0] for row in self.K]
        n0 = 8 + self.n_actuator_states
        self._int = [(n0 + i, s, _CHANNEL[s]) for i, s in enumerate(self.integral_states)]
        frac = common.integral_limit_fraction
        self._xi_max = []
        for col, _s, ch in self._int:
            lim = self.hover_thrust_n if ch == 0 else float(self.authority[ch])
            k = abs(float(self.K[ch, col]))
            self._xi_max.append(frac * lim / k if k > 1e-12 else 0.0)
        self.reset()

    # ------------------------------------------------------------------ design (subclasses)
    def _design(self) -> np.ndarray:
        raise NotImplementedError

    def _extra_gains(self) -> dict[str, Any]:
        return {}

    # ------------------------------------------------------------------ runtime
    def reset(self) -> None:
        """Zero the integrators and forget the last output (call on arming)."""
        self._xi = [0.0] * len(self.integral_states)
        self._wact = [0.0] * self.n_actuator_states
        self._last = Wrench(0.0, self.hover_thrust_n, np.zeros(3))
        self.bad_inputs = 0
        self.saturated = False
        self._pd_ref_prev: float | None = None
        self._vd_ref_prev: float | None = None

    def _climb_feedforward(self, pd_ref: float) -> float:
        """ż_ref from a ramped height setpoint (finite difference); a jump faster than the limit is a step: 0."""
        prev, self._pd_ref_prev = self._pd_ref_prev, pd_ref
        if prev is None or not math.isfinite(prev) or not math.isfinite(pd_ref):
            return 0.0
        rate = (pd_ref - prev) * self.rate_hz
        return rate if abs(rate) <= self._max_climb else 0.0

    def _accel_feedforward(self, vd_ref: float) -> float:
        """z̈_ref from the climb-rate reference (finite difference); faster than ``_MAX_FF_ACCEL`` is a step: 0."""
        prev, self._vd_ref_prev = self._vd_ref_prev, vd_ref
        if prev is None:
            return 0.0
        acc = (vd_ref - prev) * self.rate_hz
        return acc if abs(acc) <= _MAX_FF_ACCEL else 0.0

    @property
    def integrators(self) -> np.ndarray:
        """Current integrator states ξ (order of ``integral_states``)."""
        return np.array(self._xi)

    @property
    def actuator_states(self) -> np.ndarray:
        """The modelled lagged virtual input [δT, τx, τy, τz] (empty without an actuator model)."""
        return np.array(self._wact)

    def update(self, est: StateEstimate, sp: Setpoint) -> Wrench:
        """One control step at ``rate_hz``: estimate + setpoint -> thrust and body torque."""
        try:
            phi, theta, psi = _floats(est.euler_rad)
            p, q, r = _floats(est.rates_frd_rad_s)
            pd, vd = float(est.pd_m), float(est.vd_m_s)
            sp_pd, sp_roll = float(sp.pd_m), float(sp.roll_rad)
            sp_pitch, sp_yaw = float(sp.pitch_rad), float(sp.yaw_rad)
            vd_ref = float(sp.vel_ned_m_s[2])
        except (TypeError, ValueError, IndexError, AttributeError):
            return self._hold(est)
        if not math.isfinite(phi + theta + psi + p + q + r + pd + vd + sp_pd + sp_roll + sp_pitch + sp_yaw):
            return self._hold(est)
        if vd_ref == 0.0 or not math.isfinite(vd_ref):
            vd_ref = self._climb_feedforward(sp_pd)
        ad_ref = self._accel_feedforward(vd_ref)
        lim = self.max_tilt_rad
        roll_ref = min(max(sp_roll, -lim), lim)
        pitch_ref = min(max(sp_pitch, -lim), lim)
        ez = min(max(pd - sp_pd, -self._max_dz), self._max_dz)
        epsi = (psi - sp_yaw + math.pi) % _TWO_PI - math.pi
        e = [ez, phi - roll_ref, theta - pitch_ref, epsi, vd - vd_ref, p, q, r]
        x = e + self._wact + self._xi
        u = []
        for row in self._rows:
            acc = 0.0
            for j, k in row:
                acc += k * x[j]
            u.append(acc)
        c = math.cos(phi) * math.cos(theta)
        thrust = (self.hover_thrust_n - self.mass_kg * ad_ref - u[0]) / (c if c > self._cos_min else self._cos_min)
        sat = [False, False, False, False]
        if thrust > self.thrust_max_n:
            thrust, sat[0] = self.thrust_max_n, True
        elif thrust < self.thrust_min_n:
            thrust, sat[0] = self.thrust_min_n, True
        tau = [-u[1], -u[2], -u[3]]
        auth = self.authority
        for j in range(3):
            if abs(tau[j]) > auth[j + 1]:
                sat[j + 1] = True
        self.saturated = any(sat)
        if est.healthy and -pd > self._airborne_h:
            dt = self.dt_s
            rate_band = self._rate_band
            for i, (_col, s, ch) in enumerate(self._int):
                if not sat[ch] and abs(e[s + 4]) < rate_band[s]:
                    xm = self._xi_max[i]
                    x = self._xi[i] + dt * e[s]
                    self._xi[i] = xm if x > xm else (-xm if x < -xm else x)
        if self._wact:
            # the modelled lag state follows what is commanded (thrust after its clamp), exactly as in the
            # ZOH design model: w[k+1] = a·w[k] + (1 - a)·u[k]
            a = self._act_a
            cc = c if c > self._cos_min else self._cos_min
            applied = (thrust * cc - self.hover_thrust_n + self.mass_kg * ad_ref, tau[0], tau[1], tau[2])
            self._wact = [a * w + (1.0 - a) * v for w, v in zip(self._wact, applied, strict=True)]
        self._last = Wrench(est.time_s, thrust, np.array(tau))
        return self._last

    def _hold(self, est: StateEstimate) -> Wrench:
        """Bad input: count it and repeat the previous wrench (hover thrust before the first good one)."""
        self.bad_inputs += 1
        last = self._last
        t = getattr(est, "time_s", last.time_s)
        self._last = Wrench(t if isinstance(t, (int, float)) else last.time_s, last.thrust_n, last.torque_frd_nm)
        return self._last

    # ------------------------------------------------------------------ analysis
    def design_model(self) -> tuple[np.ndarray, np.ndarray]:
        """Continuous (A, B) the gains are designed on: the reduced model, plus the actuator lag if modelled."""
        A, B = self.model.A, self.model.B
        if self.actuator_tau_s > 0:
            A, B = augment_actuator_lag(A, B, self.actuator_tau_s)
        return A, B

    def closed_loop(self) -> tuple[np.ndarray, np.ndarray]:
        """(A_cl continuous, A_cl discrete at ``rate_hz``) of the design model under ``u = -K·[e; w_act; ξ]``."""
        A, B = self.design_model()
        Aa, Ba = augment_integrators(A, B, self.integral_states)
        Ad, Bd = zoh(A, B, self.dt_s)
        Ada, Bda = augment_integrators_discrete(Ad, Bd, self.dt_s, self.integral_states)
        return Aa - Ba @ self.K, Ada - Bda @ self.K

    def poles(self) -> tuple[np.ndarray, np.ndarray]:
        """Closed-loop poles: continuous (s-plane) and discrete at the control rate (z-plane)."""
        Ac, Ad = self.closed_loop()
        return np.linalg.eigvals(Ac), np.linalg.eigvals(Ad)

    def state_names(self) -> tuple[str, ...]:
        act = tuple(f"act_{u}" for u in INPUTS) if self.n_actuator_states else ()
        return STATES + act + tuple(f"int_{STATES[s]}" for s in self.integral_states)

    def gains(self) -> dict[str, Any]:
        """K, Q, R (None where the design has none) and the closed-loop poles, JSON-ready."""
        ps, pz = self.poles()
        out: dict[str, Any] = {
            "controller": self.name,
            "airframe": self.airframe.name,
            "rate_hz": self.rate_hz,
            "mass_kg": self.mass_kg,
            "states": list(self.state_names()),
            "inputs": list(INPUTS),
            "K": self.K.tolist(),
            "Q": None,
            "R": None,
            "poles_s": _pairs(ps),
            "poles_z": _pairs(pz),
            "max_real_pole_s": float(np.max(ps.real)),
            "max_abs_pole_z": float(np.max(np.abs(pz))),
            "authority": dict(zip(INPUTS, self.authority.tolist(), strict=True)),
        }
        out.update(self._extra_gains())
        return out


def _floats(v: Any) -> list[float]:
    return v.tolist() if type(v) is np.ndarray else [float(x) for x in v]


def _pairs(z: np.ndarray) -> list[list[float]]:
    """Poles as [re, im] pairs sorted by real part (JSON has no complex numbers)."""
    z = np.asarray(z)
    order = np.lexsort((z.imag, z.real))
    return [[float(z[i].real), float(z[i].imag)] for i in order]
