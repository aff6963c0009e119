"""Seed 000's PD controller (§1.10): four SISO double integrators, one real double pole each.

With the virtual inputs of seed 000 (z̈ = u1, and ṗ, q̇, ṙ = u2..u4 near hover) every channel is
ẍ_i = u_i; the PD law u_i = -k_p·x_i - k_d·ẋ_i gives s² + k_d·s + k_p = 0, and the choice
k_p = (k_d/2)² puts both poles at s = -k_d/2. The virtual inputs become the wrench through
diag(m, J) (seed 000: "ũ multiplied by the mass m and the inertia matrix Θ"; NED: δT = -m·u1,
τ = J·[u2, u3, u4] with the full inertia), and the wrench becomes rotor thrusts through the mixer,
which for a "+" quad is seed 000's Ê⁻¹ (``Mixer``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from quadlink.control.base import Controller
from quadlink.control.reduced_model import IP, IPHI, IPSI, IQ, IR, ITHETA, IVZ, IZ


def pd_gains(pole_rad_s: float) -> tuple[float, float]:
    """(k_p, k_d) for the double real pole s = -pole: k_d = 2·pole, k_p = (k_d/2)² (seed 000)."""
    kd = 2.0 * pole_rad_s
    return (kd / 2.0) ** 2, kd


class Pd(Controller):
    """``Pd(airframe, config=None, rate_hz=250)``: seed 000 PD, no integral action."""

    name = "pd"
    integral_states = ()

    def channel_gains(self) -> dict[str, dict[str, float]]:
        c = self.config.pd
        poles = {"height": c.pole_height_rad_s, "roll": c.pole_attitude_rad_s, "pitch": c.pole_attitude_rad_s,
                 "yaw": c.pole_yaw_rad_s}
        out = {}
        for ch, a in poles.items():
            kp, kd = pd_gains(a)
            out[ch] = {"kp": kp, "kd": kd, "pole_rad_s": -a}
        return out

    def _design(self) -> np.ndarray:
        g = self.channel_gains()
        K = np.zeros((4, 8))
        # z̈ = -δT/m: δT = m·(kp·e_z + kd·e_ż)  <=>  u = -K·e with K[0] = -m·(kp, kd).
        K[0, IZ] = -self.mass_kg * g["height"]["kp"]
        K[0, IVZ] = -self.mass_kg * g["height"]["kd"]
        kp = np.diag([g["roll"]["kp"], g["pitch"]["kp"], g["yaw"]["kp"]])
        kd = np.diag([g["roll"]["kd"], g["pitch"]["kd"], g["yaw"]["kd"]])
        J = self.model.inertia_kg_m2
        K[1:4, [IPHI, ITHETA, IPSI]] = J @ kp
        K[1:4, [IP, IQ, IR]] = J @ kd
        return K

    def _extra_gains(self) -> dict[str, Any]:
        return {"channels": self.channel_gains()}
