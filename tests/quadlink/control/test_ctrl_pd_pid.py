"""Seed 000's PD (double real pole) and Beard's PID (successive loop closure, ζ = 0.9)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlink.control import Pd, Pid, make_controller
from quadlink.control.pd import pd_gains
from quadlink.control.pid import successive_loop_closure
from quadlink.control.reduced_model import IPHI, IPSI, IVZ, IZ
from sitl.airframe import load_airframe

AF = load_airframe("quad_x_450")


@pytest.mark.parametrize("pole", [2.0, 7.5, 25.0])
def test_pd_gains_give_a_double_real_pole(pole):
    kp, kd = pd_gains(pole)
    assert kp == pytest.approx((kd / 2) ** 2)
    roots = np.roots([1.0, kd, kp])
    np.testing.assert_allclose(roots, [-pole, -pole], atol=1e-6 * pole)


def test_pd_closed_loop_poles_are_the_configured_double_poles():
    cfg = {"pd": {"pole_height_rad_s": 3.0, "pole_attitude_rad_s": 12.0, "pole_yaw_rad_s": 5.0}}
    ctrl = Pd(AF, config=cfg)
    ps, pz = ctrl.poles()
    # Θ13 ≠ 0 couples roll and yaw through J⁻¹, but τ = J·u undoes it exactly: the poles are the seed's
    expected = np.array([-3.0, -3.0, -12.0, -12.0, -12.0, -12.0, -5.0, -5.0])
    np.testing.assert_allclose(np.sort(ps.real), np.sort(expected), atol=1e-4)
    np.testing.assert_allclose(ps.imag, 0.0, atol=1e-3)
    assert np.all(np.abs(pz) < 1)
    # the wrench is diag(m, J)·(virtual inputs): seed 000 "ũ multiplied by m and Θ"
    ch = ctrl.channel_gains()
    assert ctrl.K[0, IZ] == pytest.approx(-AF.mass_kg * ch["height"]["kp"])
    assert ctrl.K[0, IVZ] == pytest.approx(-AF.mass_kg * ch["height"]["kd"])
    np.testing.assert_allclose(ctrl.K[1:4, IPHI:IPSI + 1], AF.inertia_kg_m2 @ np.diag([144.0, 144.0, 25.0]))


def test_successive_loop_closure_formulas():
    g = successive_loop_closure(limit=1.8, step=math.radians(20), inertia=0.011, zeta=0.9, zero_ratio=10.0)
    assert g["kp"] == pytest.approx(1.8 / math.radians(20))  # k_p = M/A: a step of A just saturates
    wn = math.sqrt(g["kp"] / 0.011)
    assert g["wn_rad_s"] == pytest.approx(wn)
    # s² + (k_d/J)s + k_p/J has ζ = 0.9
    zeta = (g["kd"] / 0.011) / (2 * wn)
    assert zeta == pytest.approx(0.9)
    assert g["ki"] == pytest.approx(g["kp"] * wn / 10.0)


@pytest.mark.parametrize("channel, inertia", [("roll", (0, 0)), ("pitch", (1, 1)), ("yaw", (2, 2))])
def test_pid_attitude_damping_ratio(channel, inertia):
    ctrl = Pid(AF)
    g = ctrl.channel_gains()[channel]
    J = AF.inertia_kg_m2[inertia]
    # PD part (k_i = 0): ζ = 0.9 exactly
    roots = np.roots([J, g["kd"], g["kp"]])
    zeta = -roots.real / np.abs(roots)
    np.testing.assert_allclose(zeta, 0.9, rtol=1e-9)
    # with the small k_i the dominant pair keeps its damping (Beard: "not significantly changed")
    roots3 = np.roots([J, g["kd"], g["kp"], g["ki"]])
    pair = roots3[np.abs(roots3.imag) > 1e-9]
    zeta3 = -pair.real / np.abs(pair)
    assert np.all(np.abs(zeta3 - 0.9) < 0.1)
    assert np.min(np.abs(roots3.real)) < 0.2 * g["wn_rad_s"]  # the integrator pole is slow


def test_pid_kp_from_actuator_saturation():
    ctrl = Pid(AF)
    cfg = ctrl.config.pid
    g = ctrl.channel_gains()
    assert g["roll"]["kp"] * math.radians(cfg.step_attitude_deg) == pytest.approx(ctrl.authority[1])
    assert g["yaw"]["kp"] * math.radians(cfg.step_yaw_deg) == pytest.approx(ctrl.authority[3])
    assert g["height"]["kp"] * cfg.step_height_m == pytest.approx(ctrl.authority[0])
    # the closed loop on the reduced model matches the per-channel design (roll and pitch ignore Θ13)
    ps, _ = ctrl.poles()
    roll = np.roots([AF.inertia_kg_m2[1, 1], g["pitch"]["kd"], g["pitch"]["kp"], g["pitch"]["ki"]])
    for r in roll:
        assert np.min(np.abs(ps - r)) < 1e-6 * abs(r)


def test_pd_and_pid_share_the_interface():
    for name in ("pd", "pid"):
        ctrl = make_controller(name, AF, rate_hz=500.0)
        g = ctrl.gains()
        assert g["controller"] == name and g["rate_hz"] == 500.0
        assert set(g["channels"]) == {"height", "roll", "pitch", "yaw"}
        assert g["Q"] is None and g["R"] is None
        ctrl.reset()
