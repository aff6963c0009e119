"""Rigid-body physics of the plant: hover equilibrium, free fall, torque-free rotation, flips, the Euler form,
seed 000 / Beard §3 moments, rotor drag seen by the accelerometer, determinism."""

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.airframe import load_airframe
from sitl.environment import Gust, Turbulence, Wind
from sitl.plant import Plant
from sitl.rigid_body import (
    euler_state_derivative,
    quat_state_derivative,
    state12_to_y13,
    wrench_frd,
    y13_to_state12,
)
from sitl.rotations import quat_to_dcm, quat_to_euler


@pytest.fixture(scope="module")
def af():
    return load_airframe()


def no_drag(af):
    return replace(af, rotor_drag_n_s_m=0.0, frame_drag_n_s2_m2=np.zeros(3))


def air_state(pd=-10.0, **kw):
    x = np.zeros(12)
    x[2] = pd
    names = ("pn", "pe", "pd", "u", "v", "w", "phi", "theta", "psi", "p", "q", "r")
    for k, v in kw.items():
        x[names.index(k)] = v
    return x


def test_hover_equilibrium_holds(af):
    """Seed 000 Model Analysis: F_i = m·g/4 is an equilibrium (full J with Θ13, rotors above the CoM)."""
    p = Plant(af)
    hover_us = af.motor.inverse_us(af.hover_thrust_per_rotor_n / af.thrust_scale)
    p.reset(air_state(-10.0), cmd_us=hover_us)
    p.set_command(hover_us)
    p.step(2000)
    x = p.state
    assert p.time_s == pytest.approx(2.0)
    assert np.linalg.norm(x[0:3] - [0, 0, -10]) < 1e-3
    assert np.all(np.abs(x[6:12]) < 1e-6)
    np.testing.assert_allclose(p.truth().specific_force_frd_m_s2, [0, 0, -af.gravity_m_s2], atol=1e-6)


def test_free_fall_matches_half_g_t_squared(af):
    p = Plant(no_drag(af))
    p.reset(air_state(-100.0))
    b = p.simulate(2.0, np.full(4, 1000.0), 100)
    g = af.gravity_m_s2
    np.testing.assert_allclose(b.state[:, 2], -100.0 + 0.5 * g * b.time_s**2, atol=1e-9)
    np.testing.assert_allclose(b.specific_force_frd_m_s2, 0.0, atol=1e-12)  # an ideal accelerometer reads 0
    np.testing.assert_allclose(b.accel_ned_m_s2[:, 2], g, atol=1e-12)
    assert not b.on_ground.any()


def test_torque_free_rotation_conserves_momentum_and_energy(af):
    J = af.inertia_kg_m2
    assert J[0, 2] != 0.0
    p = Plant(no_drag(af))
    w0 = np.array([3.0, -2.0, 5.0])
    p.reset(air_state(-1e4, p=w0[0], q=w0[1], r=w0[2]))
    b = p.simulate(5.0, np.full(4, 1000.0), 100)
    w = b.state[:, 9:12]
    L = np.array([quat_to_dcm(q) @ (J @ wi) for q, wi in zip(b.quat_wxyz, w, strict=True)])
    E = 0.5 * np.einsum("ni,ij,nj->n", w, J, w)
    np.testing.assert_allclose(L, np.tile(L[0], (len(L), 1)), rtol=0, atol=1e-8 * np.linalg.norm(L[0]))
    np.testing.assert_allclose(E, E[0], rtol=1e-9)
    assert np.ptp(w[:, 0]) > 0.1  # the rates really do change (precession with the full J)


def test_flip_through_90_degrees_stays_finite_and_returns(af):
    p = Plant(no_drag(af))
    p.reset(air_state(-1e4, q=2 * math.pi))  # one pitch revolution per second
    b = p.simulate(1.0, np.full(4, 1000.0), 1000)
    assert np.all(np.isfinite(b.state))
    assert np.max(b.state[:, 7]) > math.radians(89.5) and np.min(b.state[:, 7]) < -math.radians(89.5)
    np.testing.assert_allclose(np.linalg.norm(b.quat_wxyz, axis=1), 1.0, atol=1e-12)
    # after one revolution the attitude is back to level
    q_end = p.quat_wxyz
    assert abs(abs(q_end[0]) - 1.0) < 1e-8
    np.testing.assert_allclose(p.state[6:9], 0.0, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-1.2, 1.2), min_size=3, max_size=3),
    st.lists(st.floats(-5, 5), min_size=6, max_size=6),
    st.lists(st.floats(0.0, 6.0), min_size=4, max_size=4),
    st.lists(st.floats(-4, 4), min_size=3, max_size=3),
)
def test_quaternion_form_equals_euler_form(att, vel_rates, thrust, wind):
    """The plant's quaternion derivatives equal Beard eqs. 16-19 (full J) at non-singular attitudes."""
    af = load_airframe()
    x = np.zeros(12)
    x[2] = -5.0
    x[6:9] = att
    x[3:6] = vel_rates[:3]
    x[9:12] = vel_rates[3:]
    F = np.array(thrust)
    dx = euler_state_derivative(af, x, F, np.array(wind))
    y = state12_to_y13(x)
    dy = quat_state_derivative(af, y, F, np.array(wind))
    np.testing.assert_allclose(dy[0:6], dx[0:6], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(dy[10:13], dx[9:12], rtol=1e-10, atol=1e-10)
    h = 1e-6
    e_plus = quat_to_euler(y[6:10] + h * dy[6:10])
    e_minus = quat_to_euler(y[6:10] - h * dy[6:10])
    np.testing.assert_allclose((e_plus - e_minus) / (2 * h), dx[6:9], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(y13_to_state12(y), x, atol=1e-12)


def test_plus_quad_moments_match_seed_000_and_beard(af):
    """seed 000: ΣM = (l(F2−F4), l(F3−F1), M1−M2+M3−M4) in its y-left/z-up frame -> FRD: pitch, yaw flip.
    Beard §3 𝓜 (order f, r, b, l = seed 1, 4, 3, 2; its printed τθ row has a sign typo vs its own text
    τθ = l(F_f − F_b))."""
    plus = load_airframe("quad_plus")
    l, gam = plus.arm_length_m, plus.motor.gamma_m
    rng = np.random.default_rng(7)
    for _ in range(20):
        F = rng.uniform(0.0, 6.0, 4)
        f, m = wrench_frd(plus, F)
        F1, F2, F3, F4 = F
        M = gam * F
        seed_frame = np.array([l * (F2 - F4), l * (F3 - F1), M[0] - M[1] + M[2] - M[3]])
        np.testing.assert_allclose(m, seed_frame * [1, -1, -1], atol=1e-12)
        Ff, Fr, Fb, Fl = F1, F4, F3, F2
        beard = np.array([l * (Fl - Fr), l * (Ff - Fb), gam * (Fr + Fl - Ff - Fb)])
        np.testing.assert_allclose(m, beard, atol=1e-12)
        np.testing.assert_allclose(f, [0, 0, -F.sum()], atol=1e-12)
        np.testing.assert_allclose(np.concatenate([[-f[2]], m]), plus.allocation_matrix() @ F, atol=1e-12)


def test_x_quad_moments_follow_allocation_matrix(af):
    rng = np.random.default_rng(3)
    for _ in range(10):
        F = rng.uniform(0.0, 6.0, 4)
        f, m = wrench_frd(af, F)
        np.testing.assert_allclose(np.concatenate([[-f[2]], m]), af.allocation_matrix() @ F, atol=1e-12)
    # PX4 quad X: motor 1 (front right) alone rolls left (-x) and pitches nose up (+y), CCW -> +z yaw
    f, m = wrench_frd(af, np.array([1.0, 0, 0, 0]))
    assert m[0] < 0 and m[1] > 0 and m[2] > 0


def _fly_pitched(af, theta_ref, seconds=10.0):
    """Hold roll 0 / pitch theta_ref / yaw rate 0 with a small PD + allocation inverse; thrust keeps altitude."""
    p = Plant(af)
    hover_us = af.motor.inverse_us(af.hover_thrust_per_rotor_n / af.thrust_scale)
    p.reset(air_state(-50.0), cmd_us=hover_us)
    Ainv = np.linalg.pinv(af.allocation_matrix())
    J, m, g = af.inertia_kg_m2, af.mass_kg, af.gravity_m_s2
    dt = 0.004
    for _ in range(int(seconds / dt)):
        x = p.state
        att_err = np.array([0.0 - x[6], theta_ref - x[7], 0.0])
        tau = J @ (60.0 * att_err - 15.0 * x[9:12])
        thrust = m * (g + 2.0 * (x[2] + 50.0) + 1.5 * x[5]) / (math.cos(x[6]) * math.cos(x[7]))
        F = Ainv @ np.array([thrust, *tau])
        p.set_command(af.motor.inverse_us(np.clip(F, 0.0, None) / af.thrust_scale))
        p.advance_to(p.time_s + dt)
    return p.truth()


def test_rotor_drag_lets_the_accelerometer_see_tilt(af):
    """Steady forward flight: with rotor drag the accelerometer x reads g·sinθ (Beard §5.2 without drag: 0)."""
    readings = {}
    for theta in (math.radians(-5), math.radians(-10)):
        t = _fly_pitched(af, theta)
        readings[theta] = t.specific_force_frd_m_s2[0]
        assert t.state[3] > 1.0  # really flying forward
        assert abs(t.accel_ned_m_s2[0]) < 0.05  # steady
        # steady: v̇ = f/m + R^T g − ω × v = 0 -> f_x/m = g·sinθ at the actual pitch (the PD leaves an offset
        # against the drag's pitch moment, the rotors sit 2 cm above the CoM)
        assert t.state[7] < math.radians(-2)
        assert readings[theta] == pytest.approx(af.gravity_m_s2 * math.sin(t.state[7]), rel=0.05)
    assert readings[math.radians(-10)] < readings[math.radians(-5)] < -0.3
    t0 = _fly_pitched(no_drag(af), math.radians(-10), seconds=2.0)
    assert abs(t0.specific_force_frd_m_s2[0]) < 1e-6  # thrust only: the accelerometer sees no tilt


def test_same_seed_same_run_and_seed_matters(af):
    wind = Wind(constant_ned_m_s=(2.0, -1.0, 0.0), gusts=(Gust(0.5, 1.0, (0.0, 3.0, 0.0)),),
                turbulence=Turbulence(sigma_h_m_s=1.5, sigma_v_m_s=0.5))
    hover_us = af.motor.inverse_us(af.hover_thrust_per_rotor_n / af.thrust_scale)
    runs = []
    for seed in (11, 11, 12):
        p = Plant(af, seed=seed, wind=wind)
        p.reset(air_state(-20.0), cmd_us=hover_us)
        runs.append(p.simulate(2.0, hover_us, 100))
    np.testing.assert_array_equal(runs[0].state, runs[1].state)
    np.testing.assert_array_equal(runs[0].wind_ned_m_s, runs[1].wind_ned_m_s)
    assert not np.array_equal(runs[0].wind_ned_m_s, runs[2].wind_ned_m_s)


def test_batch_and_per_event_paths_agree(af):
    cmd_rows = np.linspace(1300, 1450, 50)[:, None] * np.array([1.0, 1.01, 0.99, 1.0])[None, :]
    p1 = Plant(af, seed=5)
    b = p1.simulate(0.5, cmd_rows, 100)
    p2 = Plant(af, seed=5)
    for i in range(50):
        t = p2.truth()
        np.testing.assert_array_equal(t.state, b.state[i])
        np.testing.assert_array_equal(t.specific_force_frd_m_s2, b.specific_force_frd_m_s2[i])
        p2.set_command(cmd_rows[i])
        p2.step(10)
    np.testing.assert_array_equal(p1.state, p2.state)
    assert p1.events == p2.events and p1.events[0]["type"] == "liftoff"
    assert b.time_s[-1] == pytest.approx(0.49) and p1.time_s == pytest.approx(0.5)


def test_wind_pushes_a_hovering_vehicle_downwind(af):
    hover_us = af.motor.inverse_us(af.hover_thrust_per_rotor_n / af.thrust_scale)
    p = Plant(af, wind=Wind(constant_ned_m_s=(0.0, 3.0, 0.0)))
    p.reset(air_state(-20.0), cmd_us=hover_us)
    b = p.simulate(0.5, hover_us, 100)
    np.testing.assert_allclose(b.wind_ned_m_s, np.tile([0.0, 3.0, 0.0], (50, 1)))
    assert b.vel_ned_m_s[-1, 1] > 0.1  # rotor drag accelerates it east
    assert b.specific_force_frd_m_s2[5, 1] > 0.0  # and the accelerometer feels it


def test_input_errors(af):
    p = Plant(af)
    with pytest.raises(ValueError, match="shape"):
        p.set_command(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        p.set_command(np.array([1000.0, np.nan, 1000.0, 1000.0]))
    with pytest.raises(ValueError, match="divide"):
        p.simulate(1.0, np.full(4, 1000.0), 300.0)
    with pytest.raises(ValueError, match="12 finite"):
        p.reset(np.zeros(11))
