"""Vision-based outer loops of Beard §7.1, §7.4-7.6 on top of the attitude/height controller.

* ``VisionAltitudeHold`` — Beard eq. 72: a PID on the apparent size ε_s with fS folded into the gains
  (k̂ = f S k), using the vertical speed w for the ε̇_s² term of eq. 71 (fS ε̇_s/ε_s² = w, eq. 69). Its
  output u_z is the commanded down acceleration p̈_z (eq. 65). Beard's p_z there is the vehicle's down
  position relative to the target (height = -p_z), so eqs. 69-72 hold as printed with w = down velocity.
  Linearized, u_z ≈ k_ps (h - h_d) - k_ds ḣ... i.e. k_ps = ω_n² in metres: ``from_bandwidth`` picks the
  k̂ gains for a chosen ω_n, ζ (it needs fS only to choose numbers; the loop itself never uses f or S).
* ``LateralTracking`` — Beard §7.4 PID on the relative position, with p = target - vehicle (so the signs
  are + where Beard's vehicle-relative p has -): u_x = k_p p_x + k_d ṗ_x + k_i ∫p_x (and y), plus the
  §7.6 feed-forward m̈ (the target's inertial acceleration in vehicle-1, ``target_accel_v1``) when the
  target's motion is known: u = m̈ + PID, so that ë + k_d ė + k_p e = 0.
* ``attitude_from_accel`` — eqs. 67-68 (θᶜ = atan(u_x/(u_z - g)), φᶜ = atan(u_y cos θᶜ/(g - u_z)), the
  same choice of θ in eq. 67 as ``quadlink.guidance.position_loop``), tilt-limited.
* ``RelativeHeadingHold`` — Beard §7.5: ψ̃ → 0 realized through the inner loop's yaw PID by commanding
  ψᶜ = ψ̂ + ψ̃̂ (the target's heading); the feed-forward of §7.6 (u_ψ = ψ̈_t + PID) adds, for a target
  turning at u_2, the ramp lead u_2·k_dψ/k_pψ that cancels the inner loop's rate damping (a PD with rate
  feedback lags a ramp by ω·k_d/k_p).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadlink.guidance.position_loop import AxisPidGains

G = 9.80665


def attitude_from_accel(u_x: float, u_y: float, u_z: float, max_tilt_rad: float) -> tuple[float, float]:
    """(φᶜ, θᶜ) from the vehicle-1 accelerations (Beard eqs. 67-68), g - u_z kept > 0, tilt-limited."""
    u_z = min(u_z, 0.7 * G)
    theta_c = math.atan(u_x / (u_z - G))
    phi_c = math.atan(u_y * math.cos(theta_c) / (G - u_z))
    return (max(-max_tilt_rad, min(max_tilt_rad, phi_c)), max(-max_tilt_rad, min(max_tilt_rad, theta_c)))


@dataclass(frozen=True)
class AltitudeGains:
    """Beard eq. 72 gains k̂ = f S k [px·m/s², px·m/s, px·m/s³] and the desired apparent size ε_s^d [px]."""

    kp_hat: float
    kd_hat: float
    ki_hat: float
    eps_s_desired_px: float
    max_u_z_m_s2: float = 2.5
    max_integral_px_s: float = 50.0
    derivative_tau_s: float = 0.15

    @classmethod
    def from_bandwidth(cls, f_times_s_px_m: float, height_m: float, omega_n: float = 1.5, zeta: float = 0.9,
                       ki: float = 0.3) -> AltitudeGains:
        """Gains for a height loop of natural frequency ω_n, damping ζ, holding ``height_m`` above the target."""
        fs = f_times_s_px_m
        return cls(kp_hat=fs * omega_n**2, kd_hat=fs * 2.0 * zeta * omega_n, ki_hat=fs * ki,
                   eps_s_desired_px=fs / height_m)


class VisionAltitudeHold:
    """u_z from the apparent size ε_s (Beard eq. 72); ε̇_s by a band-limited derivative of the frames."""

    def __init__(self, gains: AltitudeGains) -> None:
        self.gains = gains
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self._eps_prev: float | None = None
        self._t_prev: float | None = None
        self.eps_dot = 0.0
        self.last_u_z = 0.0

    def update(self, time_s: float, eps_s_px: float, w_m_s: float) -> float:
        """u_z [m/s², down] from one frame's ε_s and the down velocity w (eq. 72)."""
        g = self.gains
        if not (math.isfinite(eps_s_px) and eps_s_px > 0 and math.isfinite(w_m_s)):
            return self.last_u_z
        if self._t_prev is not None and time_s > self._t_prev:
            dt = time_s - self._t_prev
            a = g.derivative_tau_s / (g.derivative_tau_s + dt)  # Beard's dirty derivative, discretized
            self.eps_dot = a * self.eps_dot + (1.0 - a) * (eps_s_px - self._eps_prev) / dt
            self.integral = max(-g.max_integral_px_s,
                                min(g.max_integral_px_s, self.integral + dt * (g.eps_s_desired_px - eps_s_px)))
        self._eps_prev, self._t_prev = eps_s_px, time_s
        e = eps_s_px
        e2 = e * e
        u_z = (g.kp_hat * (g.eps_s_desired_px - e) / e2
               - (g.kd_hat / e2 + 2.0 * w_m_s / e) * self.eps_dot
               + g.ki_hat / e2 * self.integral)
        self.last_u_z = max(-g.max_u_z_m_s2, min(g.max_u_z_m_s2, u_z))
        return self.last_u_z


@dataclass(frozen=True)
class LateralGains(AxisPidGains):
    """§7.4 PID on relative position (per axis): k_p = ω_n², k_d = 2ζω_n, k_i; limits."""

    omega_n_rad_s: float = 1.4
    ki_per_s: float = 0.15
    max_integral_m_s: float = 3.0


class LateralTracking:
    """u_x, u_y from the relative position/velocity (p = target - vehicle, vehicle-1), + optional m̈."""

    def __init__(self, gains: LateralGains | None = None) -> None:
        self.gains = gains or LateralGains()
        self.reset()

    def reset(self) -> None:
        self.integral = np.zeros(2)

    def update(self, dt_s: float, p_xy_m: np.ndarray, v_xy_m_s: np.ndarray,
               target_accel_xy_m_s2: np.ndarray | None = None) -> np.ndarray:
        """(u_x, u_y) [m/s²]: k_p p + k_d ṗ + k_i ∫p (+ m̈ feed-forward, Beard §7.6)."""
        g = self.gains
        p = np.asarray(p_xy_m, dtype=float)
        v = np.asarray(v_xy_m_s, dtype=float)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return np.zeros(2)
        lim = g.max_integral_m_s
        self.integral = np.clip(self.integral + dt_s * p, -lim, lim)
        u = g.kp * p + g.kd * v + g.ki_per_s * self.integral
        if target_accel_xy_m_s2 is not None:
            u = u + np.asarray(target_accel_xy_m_s2, dtype=float)
        return u


class RelativeHeadingHold:
    """ψᶜ = ψ̂ + ψ̃̂ (+ u_2·lead with feed-forward); ``lead_s`` = k_dψ/k_pψ of the inner yaw loop."""

    def __init__(self, lead_s: float = 0.0) -> None:
        self.lead_s = float(lead_s)

    @staticmethod
    def inner_loop_lead_s(controller) -> float:
        """k_dψ/k_pψ of a ``quadlink.control`` controller's yaw row (yaw-error and r columns of K)."""
        K = np.asarray(controller.K)
        kp, kd = float(K[3, 3]), float(K[3, 7])
        return kd / kp if kp > 0 else 0.0

    def update(self, psi_rad: float, rel_heading_rad: float, target_turn_rate_rad_s: float | None = None) -> float:
        """The yaw setpoint [rad]."""
        yaw = psi_rad + rel_heading_rad
        if target_turn_rate_rad_s is not None:
            yaw += self.lead_s * target_turn_rate_rad_s
        return (yaw + math.pi) % (2.0 * math.pi) - math.pi
