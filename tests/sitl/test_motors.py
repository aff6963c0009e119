"""Hammerstein motor model (seed 000 §1.3) and the plant's motors: discretization, step response, gain, inverse."""

import importlib.util
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.airframe import load_airframe
from sitl.motors import MotorModel
from sitl.plant import Plant


@pytest.fixture(scope="module")
def af():
    return load_airframe()


@settings(max_examples=100, deadline=None)
@given(st.floats(0.002, 0.2), st.floats(0.0005, 0.05), st.floats(0.5, 2.0))
def test_discrete_continuous_round_trip(tau, ts, gain):
    m = MotorModel.from_continuous((0.0, 0.0, 0.01, -10.0), tau, ts, static_gain=gain)
    assert math.isclose(m.a1, math.exp(-ts / tau), rel_tol=1e-12)
    assert math.isclose(m.time_constant_s, tau, rel_tol=1e-9)
    assert math.isclose(m.static_gain, gain, rel_tol=1e-9)
    # the discrete recursion a0 F[k] = a1 F[k-1] + b0 u reaches K·u
    f = 0.0
    for _ in range(int(50 * tau / ts) + 10):
        f = (m.a1 * f + m.b0 * 1.0) / m.a0
    assert math.isclose(f, gain, rel_tol=1e-6)


def test_static_curve_clamp_threshold_nonnegative(af):
    m = af.motor
    assert m.static_thrust_n(900.0) == 0.0  # below pwm_min -> clamped -> below threshold
    assert m.static_thrust_n(m.spin_threshold_us - 1) == 0.0
    assert m.static_thrust_n(2500.0) == m.static_thrust_n(m.pwm_max_us)
    u = np.linspace(m.pwm_min_us, m.pwm_max_us, 301)
    f = m.static_thrust_n(u)
    assert np.all(f >= 0) and np.all(np.diff(f[u >= m.spin_threshold_us]) >= -1e-12)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.01, 0.999))
def test_inverse_round_trip(frac):
    m = load_airframe().motor
    f_min = float(m.static_thrust_n(m.spin_threshold_us))  # the least thrust of a spinning motor
    f = f_min + frac * (m.max_thrust_n - f_min)
    u = m.inverse_us(f)
    assert m.spin_threshold_us <= u <= m.pwm_max_us
    assert abs(m.static_thrust_n(u) - f) < 1e-9 * max(1.0, f)


@pytest.mark.parametrize("physics_hz", [250.0, 400.0, 1000.0, 2000.0])
def test_plant_step_response_is_exact_first_order(af, physics_hz):
    af = replace(af, motor=replace(af.motor, dead_time_s=0.0))
    p = Plant(af, physics_hz=physics_hz)
    x0 = np.zeros(12)
    x0[2] = -50.0
    p.reset(x0)
    cmd = np.full(4, 1500.0)
    batch = p.simulate(0.1, cmd, record_hz=physics_hz / (2 if physics_hz >= 400 else 1))
    fss = af.thrust_scale * af.motor.static_thrust_n(cmd)
    tau = af.motor.time_constant_s
    expected = fss[None, :] * (1.0 - np.exp(-batch.time_s[:, None] / tau))
    np.testing.assert_allclose(batch.motor_thrust_n, expected, rtol=0, atol=1e-12 * fss.max())
    assert batch.motor_thrust_n[-1, 0] == pytest.approx(fss[0], rel=1e-3)  # static gain K = 1


def test_spin_down_uses_time_constant_down(af):
    p = Plant(af)
    x0 = np.zeros(12)
    x0[2] = -50.0
    cmd = np.full(4, 1500.0)
    p.reset(x0, cmd_us=cmd)
    f0 = p.motor_thrust_n
    b = p.simulate(0.1, np.full(4, 1000.0), 1000)
    tau_d = af.motor.time_constant_down_effective_s
    assert tau_d > af.motor.time_constant_s
    np.testing.assert_allclose(b.motor_thrust_n, f0[None, :] * np.exp(-b.time_s[:, None] / tau_d), atol=1e-12)


def test_dead_time_delays_the_response(af):
    dead = 0.02
    afd = replace(af, motor=replace(af.motor, dead_time_s=dead))
    p = Plant(afd)
    x0 = np.zeros(12)
    x0[2] = -50.0
    p.reset(x0)
    b = p.simulate(0.1, np.full(4, 1500.0), 1000)
    k = int(round(dead * 1000))
    assert np.all(b.motor_thrust_n[: k + 1] == 0.0)
    fss = afd.motor.static_thrust_n(1500.0)
    t = b.time_s[k:] - dead
    np.testing.assert_allclose(b.motor_thrust_n[k:, 0], fss * (1 - np.exp(-t / afd.motor.time_constant_s)),
                               atol=1e-12)


def test_thrust_scale_spreads_motors(af):
    af2 = replace(af, thrust_scale=np.array([1.0, 1.1, 0.9, 1.05]))
    p = Plant(af2)
    x0 = np.zeros(12)
    x0[2] = -50.0
    p.reset(x0, cmd_us=np.full(4, 1500.0))
    f = p.motor_thrust_n
    np.testing.assert_allclose(f / f[0], [1.0, 1.1, 0.9, 1.05], rtol=1e-12)


SHARED = Path(__file__).resolve().parents[2] / ".." / "shared"
THRUST_CSV = SHARED / "data" / "thrust" / "Motor_SO_V5__StepsTest_Collated.csv"


@pytest.mark.skipif(not THRUST_CSV.exists(), reason=f"thrust-stand data not found at {THRUST_CSV}")
def test_fit_script_reproduces_the_default_motor(af):
    spec = importlib.util.spec_from_file_location(
        "fit_default_motor", Path(__file__).resolve().parents[2] / "scripts" / "fit_default_motor.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    r = mod.fit(THRUST_CSV)
    np.testing.assert_allclose(r["poly"], af.motor.poly, rtol=1e-9)
    assert round(r["gamma_m"], 4) == af.motor.gamma_m
    assert r["u_max_us"] > af.motor.pwm_max_us  # the ESC range never extrapolates the cubic
