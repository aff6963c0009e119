"""Vision controllers and the §7.6 feed-forward derivation (quadlink.vision)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadlink.control import make_controller
from quadlink.vision.controllers import (
    AltitudeGains,
    G,
    LateralTracking,
    RelativeHeadingHold,
    VisionAltitudeHold,
    attitude_from_accel,
)
from quadlink.vision.relative_ekf import TargetMotion, target_accel_v1, target_v1_rate
from sitl.airframe import load_airframe
from sitl.target import GroundTarget


def _rot_t(psi):
    """NED -> vehicle-1 (R(ψ)^T) for the horizontal components."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, s], [-s, c]])


def test_feedforward_derivation_by_finite_differences_of_the_target_trajectory():
    # target accelerating and turning; the vehicle yaws at its own rate
    u1, u2, v0 = 0.3, 0.4, 2.0
    psi_rate = -0.25
    h = 1e-3

    def at(t):
        tg = GroundTarget(lambda _t: (u1, u2), speed_m_s=v0, heading_rad=0.2, max_step_s=1e-3)
        tg.advance_to(t)
        return tg.state()

    t0 = 1.0
    psi = lambda t: 0.1 + psi_rate * t  # noqa: E731
    sm, s0, sp = at(t0 - h), at(t0), at(t0 + h)
    rel = s0.heading_rad - psi(t0)
    m = TargetMotion(s0.speed_m_s, u1, u2)
    # ṁ^{v1} = V_t (cos ψ̃, sin ψ̃) with ψ̃ = ψ_t - ψ
    np.testing.assert_allclose(_rot_t(psi(t0)) @ s0.vel_ned_m_s[:2], s0.speed_m_s * np.array([math.cos(rel),
                               math.sin(rel)]), atol=1e-12)
    # d/dt of the vehicle-1 components: (u1 cψ̃ - V sψ̃ ψ̃̇, u1 sψ̃ + V cψ̃ ψ̃̇), ψ̃̇ = u2 - ψ̇
    d_v1 = (_rot_t(psi(t0 + h)) @ sp.vel_ned_m_s[:2] - _rot_t(psi(t0 - h)) @ sm.vel_ned_m_s[:2]) / (2 * h)
    np.testing.assert_allclose(target_v1_rate(m, rel, psi_rate), d_v1, atol=1e-5)
    # the inertial acceleration resolved in vehicle-1 (what u_x, u_y of eqs. 60-61 are): second difference
    # of the position, then rotated
    acc_ned = (sp.pos_ned_m[:2] - 2 * s0.pos_ned_m[:2] + sm.pos_ned_m[:2]) / h**2
    np.testing.assert_allclose(target_accel_v1(m, rel), _rot_t(psi(t0)) @ acc_ned, atol=1e-4)
    # they differ by the frame-rotation term ψ̇ V (sin ψ̃, -cos ψ̃)
    np.testing.assert_allclose(target_v1_rate(m, rel, psi_rate) - target_accel_v1(m, rel),
                               psi_rate * s0.speed_m_s * np.array([math.sin(rel), -math.cos(rel)]), atol=1e-12)
    # Beard's printed form (his ψ̃' = ψ - ψ_t): [[c, s], [-s, c]] (u1, u2 - ψ̇) — no V_t on the turn term.
    c, s = math.cos(-rel), math.sin(-rel)
    beard = np.array([[c, s], [-s, c]]) @ np.array([u1, u2 - psi_rate])
    assert np.max(np.abs(beard - d_v1)) > 0.1  # wrong at V_t = 2.3 m/s ...
    m1 = TargetMotion(1.0, u1, u2)  # ... and right only at V_t = 1 m/s
    np.testing.assert_allclose(beard, target_v1_rate(m1, rel, psi_rate), atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.floats(-4, 4), st.floats(-4, 4), st.floats(-3, 3))
def test_eqs_67_68_reproduce_the_commanded_accelerations(u_x, u_y, u_z):
    phi, theta = attitude_from_accel(u_x, u_y, u_z, math.radians(60.0))
    f_m = (G - u_z) / (math.cos(phi) * math.cos(theta))  # eq. 66
    assert -math.cos(phi) * math.sin(theta) * f_m == pytest.approx(u_x, abs=1e-9)  # eq. 60
    assert math.sin(phi) * f_m == pytest.approx(u_y, abs=1e-9)  # eq. 61
    assert G - math.cos(phi) * math.cos(theta) * f_m == pytest.approx(u_z, abs=1e-9)  # eq. 62


def test_attitude_from_accel_is_tilt_limited():
    phi, theta = attitude_from_accel(50.0, -50.0, 0.0, math.radians(20.0))
    assert (phi, theta) == pytest.approx((math.radians(-20.0), math.radians(-20.0)))


def test_vision_altitude_hold_eq72():
    fs = 320.0 * 0.5
    g = AltitudeGains.from_bandwidth(fs, 2.0, omega_n=1.5, zeta=0.9, ki=0.0)
    assert g.eps_s_desired_px == pytest.approx(80.0)
    hold = VisionAltitudeHold(g)
    assert hold.update(0.0, 80.0, 0.0) == pytest.approx(0.0)
    # 10 cm too high (target smaller): push down (u_z > 0) by ≈ ω²·Δh
    hold.reset()
    u = hold.update(0.0, fs / 2.1, 0.0)
    assert u == pytest.approx(1.5**2 * 0.1, rel=0.06)
    # too low: pull up
    hold.reset()
    assert hold.update(0.0, fs / 1.9, 0.0) < 0.0
    # descending towards the target (ε_s growing at the rate eq. 69 gives for w): damped, u_z < 0
    hold.reset()
    w = 0.5
    for k in range(40):
        t = k / 30.0
        h = 2.0 - w * t
        u = hold.update(t, fs / h, w)
    h_lag = h + w * g.derivative_tau_s  # the band-limited derivative lags by about its time constant
    assert hold.eps_dot == pytest.approx((fs / h_lag) ** 2 * w / fs, rel=0.05)  # ε̇_s = ε_s² w / (fS), eq. 69
    assert u < -0.5
    # non-finite or non-positive size: the last command is held
    assert hold.update(5.0, math.nan, 0.0) == u
    assert hold.update(5.0, -1.0, 0.0) == u


def test_lateral_pid_signs_and_feedforward():
    lat = LateralTracking()
    g = lat.gains
    # target ahead (p_x > 0 for p = target - vehicle): accelerate forward
    u = lat.update(0.01, np.array([0.5, 0.0]), np.zeros(2))
    assert u[0] == pytest.approx(g.kp * 0.5 + g.ki_per_s * 0.005)
    assert u[1] == 0.0
    lat.reset()
    u_ff = lat.update(0.01, np.zeros(2), np.zeros(2), np.array([0.2, -0.3]))
    np.testing.assert_allclose(u_ff, [0.2, -0.3])
    lat.reset()
    assert np.all(lat.update(0.01, np.array([math.nan, 0.0]), np.zeros(2)) == 0.0)


def test_heading_hold_commands_target_heading_with_ramp_lead():
    ctrl = make_controller("lqr", load_airframe())
    lead = RelativeHeadingHold.inner_loop_lead_s(ctrl)
    assert 0.05 < lead < 5.0
    hh = RelativeHeadingHold(lead)
    assert hh.update(1.0, 0.2) == pytest.approx(1.2)
    assert hh.update(1.0, 0.2, 0.3) == pytest.approx(1.2 + 0.3 * lead)
    assert hh.update(3.0, 0.5) == pytest.approx(3.5 - 2 * math.pi)
