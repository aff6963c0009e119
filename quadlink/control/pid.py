"""Beard's PID with successive loop closure (Beard §7.1-7.3, §7.5) for height, roll, pitch and yaw.

Per channel with inertia J (J_x, J_y, J_z, or the mass m for height, Beard eqs. 38-40 and 65):

    τ = k_p·(x_c - x) - k_d·ẋ + k_i·∫(x_c - x) dt          (derivative on the measurement)

* k_p = M/A: a step of A just saturates the actuator limit M (the airframe's torque or thrust
  authority around hover, times ``saturation_fraction``);
* k_d from s² + (k_d/J)·s + k_p/J for damping ratio ζ (``damping_ratio`` = 0.9): k_d = 2ζ·ω_n·J,
  ω_n = sqrt(k_p/J);
* k_i small so that ζ is not significantly changed: the PI zero k_i/k_p sits ``integral_zero_ratio``
  below ω_n, k_i = k_p·ω_n / ratio.

Height follows Beard eqs. 62/65-66: u_z = z̈ from the PID on pd, F = m·(g - u_z)/(cosφ·cosθ).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from quadlink.control.base import Controller
from quadlink.control.reduced_model import IP, IPHI, IPSI, IQ, IR, ITHETA, IVZ, IZ


def successive_loop_closure(limit: float, step: float, inertia: float, zeta: float, zero_ratio: float) -> dict:
    """Beard §7.2: k_p = M/A, k_d for ζ, k_i = k_p·ω_n/ratio; also ω_n and ζ."""
    kp = limit / step
    wn = math.sqrt(kp / inertia)
    kd = 2.0 * zeta * wn * inertia
    ki = kp * wn / zero_ratio
    return {"kp": kp, "ki": ki, "kd": kd, "wn_rad_s": wn, "zeta": zeta}


class Pid(Controller):
    """``Pid(airframe, config=None, rate_hz=250)``: Beard PID on height, roll, pitch, yaw (all integrated)."""

    name = "pid"
    integral_states = (IZ, IPHI, ITHETA, IPSI)

    def channel_gains(self) -> dict[str, dict[str, float]]:
        c = self.config.pid
        J = self.model.inertia_kg_m2
        frac = c.saturation_fraction
        att = math.radians(c.step_attitude_deg)
        spec = {
            "height": (frac * self.authority[0], c.step_height_m, self.mass_kg),
            "roll": (frac * self.authority[1], att, J[0, 0]),
            "pitch": (frac * self.authority[2], att, J[1, 1]),
            "yaw": (frac * self.authority[3], math.radians(c.step_yaw_deg), J[2, 2]),
        }
        return {ch: successive_loop_closure(float(m), a, float(j), c.damping_ratio, c.integral_zero_ratio)
                for ch, (m, a, j) in spec.items()}

    def _design(self) -> np.ndarray:
        g = self.channel_gains()
        K = np.zeros((4, 12))
        # Height: δT = kp·e_z + kd·e_ż + ki·ξ_z  (thrust up when below the setpoint; e = pd - pd_c).
        h = g["height"]
        K[0, [IZ, IVZ, 8]] = -h["kp"], -h["kd"], -h["ki"]
        for row, (ch, ia, ir, col) in enumerate(
            (("roll", IPHI, IP, 9), ("pitch", ITHETA, IQ, 10), ("yaw", IPSI, IR, 11)), start=1
        ):
            K[row, [ia, ir, col]] = g[ch]["kp"], g[ch]["kd"], g[ch]["ki"]
        return K

    def _extra_gains(self) -> dict[str, Any]:
        return {"channels": self.channel_gains()}
