"""LQR with integral action on height and yaw, on the reduced hover model (seed 000 Eq. 2, §1.11).

The gains come from the airframe's NOMINAL model at start-up: the 8-state reduced model of seed 000
Eq. 2 (NED, full inertia) augmented with ξ_z = ∫e_z and ξ_ψ = ∫e_ψ, discretized by ZOH at the
control rate and solved with ``control.dlqr`` (or ``control.lqr`` in continuous time when
``[lqr] discrete = false``). Weights by Bryson's rule, ``Q_ii = 1/x_i,max²`` and ``R_jj = 1/u_j,max²``,
with the input limits taken from the airframe's authority around hover (``limits.wrench_authority``).

Actuator lag (``[lqr] actuator_lag``, default on): the rotors' first-order lag (seed 000 §1.3; τ the
mean of the spin-up and spin-down constants, 21 ms for quad_x_450) is added to the design model as 4
states on the virtual input (``reduced_model.augment_actuator_lag``). They are not measured: the
controller propagates them from its own commands with the same ZOH recursion the design used. On the
truth-fed plant this is what lets the loop take 12 ms of extra delay with no overshoot on a 10° roll
step (20 ms: 6 %), where the same weights without it overshoot by 25 % at 12 ms.

The Riccati solve runs with BLAS limited to one thread (threadpoolctl): on a 2-core machine with
another process loading the second core, a multi-threaded OpenBLAS made the same solve go from
1.2 ms to 2.6-20 ms (measured on this project's machines). At runtime no python-control call is made.
"""

from __future__ import annotations

import math
from typing import Any

import control
import numpy as np
from threadpoolctl import threadpool_limits

from quadlink.control.base import Controller
from quadlink.control.config import ControllerConfig, load_config
from quadlink.control.reduced_model import IPSI, IZ, augment_integrators, augment_integrators_discrete, zoh
from sitl.airframe import Airframe


class Lqr(Controller):
    """``Lqr(airframe, config=None, rate_hz=250)``: u = -K·[e; w_act; ∫e_z; ∫e_ψ] with K from (d)lqr."""

    name = "lqr"
    integral_states = (IZ, IPSI)

    def weights(self) -> tuple[np.ndarray, np.ndarray]:
        """Bryson's-rule Q (10×10: 8 states, 2 integrals) and R (4×4) from ``[lqr]`` and the authority.

        With the actuator lag modelled, the design Q (``self.Q``) has 4 zero rows/columns for the lag
        states between the 8 states and the integrals.
        """
        c = self.config.lqr
        ang, rate = math.radians(c.max_angle_deg), math.radians(c.max_rate_deg_s)
        x_max = np.array([
            c.max_height_m, ang, ang, math.radians(c.max_yaw_deg),
            c.max_vz_m_s, rate, rate, math.radians(c.max_yaw_rate_deg_s),
            c.max_int_height_m_s, c.max_int_yaw_rad_s,
        ])
        u_max = self.authority * np.array([c.thrust_fraction, c.torque_fraction, c.torque_fraction,
                                           c.torque_fraction])
        if np.any(u_max <= 0):
            raise ValueError(f"airframe {self.airframe.name}: no control authority around hover ({self.authority})")
        return np.diag(1.0 / x_max**2), np.diag(1.0 / u_max**2)

    def __init__(
        self, airframe: Airframe, config: ControllerConfig | dict[str, Any] | None = None, rate_hz: float = 250.0
    ) -> None:
        cfg = config if isinstance(config, ControllerConfig) else load_config(config)
        c = cfg.lqr
        m = airframe.motor
        if c.actuator_lag:
            # spin-up and spin-down lags average over a differential (torque) change
            self.actuator_tau_s = (c.actuator_time_constant_s if c.actuator_time_constant_s > 0 else
                                   0.5 * (m.time_constant_s + m.time_constant_down_effective_s))
        super().__init__(airframe, config=cfg, rate_hz=rate_hz)

    def _design(self) -> np.ndarray:
        Q8, R = self.weights()
        na = self.n_actuator_states
        Q = np.zeros((10 + na, 10 + na))
        Q[:8, :8] = Q8[:8, :8]
        Q[8 + na:, 8 + na:] = Q8[8:, 8:]  # actuator states are not penalized themselves
        self.Q, self.R = Q, R
        A, B = self.design_model()
        with threadpool_limits(limits=1):
            if self.config.lqr.discrete:
                Ad, Bd = zoh(A, B, self.dt_s)
                Aa, Ba = augment_integrators_discrete(Ad, Bd, self.dt_s, self.integral_states)
                K, _S, _E = control.dlqr(Aa, Ba, Q, R)
            else:
                Aa, Ba = augment_integrators(A, B, self.integral_states)
                K, _S, _E = control.lqr(Aa, Ba, Q, R)
        return np.asarray(K, dtype=float)

    def _extra_gains(self) -> dict[str, Any]:
        return {
            "Q": self.Q.tolist(),
            "R": self.R.tolist(),
            "discrete": bool(self.config.lqr.discrete),
            "design": ("dlqr on the ZOH model at rate_hz" if self.config.lqr.discrete else "continuous lqr")
            + (f", rotor lag τ = {self.actuator_tau_s * 1e3:.1f} ms modelled" if self.actuator_tau_s > 0 else ""),
            "actuator_time_constant_s": self.actuator_tau_s,
        }
