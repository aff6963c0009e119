"""Ground contact at pd = 0: resting, take-off, touchdown, hard landings, friction, levelling, tip-over."""

import math

import numpy as np
import pytest

from sitl.airframe import load_airframe
from sitl.plant import Plant


@pytest.fixture(scope="module")
def af():
    return load_airframe()


def drop_state(height_m, **kw):
    x = np.zeros(12)
    x[2] = -height_m
    names = ("pn", "pe", "pd", "u", "v", "w", "phi", "theta", "psi", "p", "q", "r")
    for k, v in kw.items():
        x[names.index(k)] = v
    return x


OFF = np.full(4, 1000.0)


def test_default_start_rests_on_the_ground_motors_off(af):
    p = Plant(af)
    assert p.on_ground and p.time_s == 0.0
    np.testing.assert_array_equal(p.state, np.zeros(12))
    b = p.simulate(5.0, OFF, 100)
    assert np.all(b.state == 0.0)  # no sinking, no jitter, no drift: exactly still
    assert b.on_ground.all()
    np.testing.assert_allclose(b.specific_force_frd_m_s2, np.tile([0, 0, -af.gravity_m_s2], (500, 1)), atol=1e-12)
    np.testing.assert_array_equal(b.accel_ned_m_s2, 0.0)
    assert p.events == [] and not p.crashed


def test_thrust_below_weight_stays_on_the_ground(af):
    p = Plant(af)
    cmd = af.motor.inverse_us(0.9 * af.hover_thrust_per_rotor_n / af.thrust_scale)
    b = p.simulate(2.0, cmd, 100)
    assert b.on_ground.all() and np.all(b.state[:, 2] == 0.0)
    assert b.motor_thrust_n[-1].sum() == pytest.approx(0.9 * af.mass_kg * af.gravity_m_s2, rel=1e-3)
    # ground reaction + thrust = weight: the accelerometer still reads -g
    np.testing.assert_allclose(b.specific_force_frd_m_s2[-1], [0, 0, -af.gravity_m_s2], atol=1e-9)
    assert p.events == []


def test_takeoff_reports_liftoff(af):
    p = Plant(af)
    cmd = af.motor.inverse_us(1.3 * af.hover_thrust_per_rotor_n / af.thrust_scale)
    b = p.simulate(1.0, cmd, 100)
    assert [e["type"] for e in p.events] == ["liftoff"]
    assert b.state[-1, 2] < -0.5 and not b.on_ground[-1]
    assert p.events[0]["time_s"] < 0.05  # as soon as thrust exceeds weight (τ = 11 ms spin-up)


def test_hard_landing_is_reported_and_never_sinks(af):
    p = Plant(af)
    p.reset(drop_state(0.5))
    b = p.simulate(2.0, OFF, 1000)
    types = [e["type"] for e in p.events]
    assert types == ["touchdown", "hard_landing"]
    speed = p.events[1]["speed_m_s"]
    assert speed == pytest.approx(math.sqrt(2 * af.gravity_m_s2 * 0.5), rel=0.02)
    assert p.crashed and p.crash_reason == "hard_landing"
    assert np.max(b.state[:, 2]) <= 0.0  # never below the ground
    assert np.all(b.state[-500:] == 0.0) and p.on_ground


def test_gentle_landing_is_not_a_crash(af):
    p = Plant(af)
    p.reset(drop_state(0.05))
    p.simulate(1.0, OFF, 100)
    assert [e["type"] for e in p.events] == ["touchdown"]
    assert p.events[0]["speed_m_s"] < af.ground.hard_landing_speed_m_s
    assert not p.crashed
    np.testing.assert_array_equal(p.state, np.zeros(12))


def test_friction_stops_a_sliding_landing(af):
    p = Plant(af)
    p.reset(drop_state(0.01, u=2.0))
    p.simulate(2.0, OFF, 100)
    x = p.state
    mu, g = af.ground.friction, af.gravity_m_s2
    # slide distance v²/(2µg) after the touchdown (flight of 45 ms at ~2 m/s before)
    t_fall = math.sqrt(2 * 0.01 / g)
    assert x[0] == pytest.approx(2.0 * t_fall + 4.0 / (2 * mu * g), rel=0.05)
    np.testing.assert_array_equal(x[3:6], 0.0)
    b = p.simulate(1.0, OFF, 100)
    assert np.all(b.state[:, 0] == x[0])  # and it stays put


def test_tilted_touchdown_settles_level(af):
    p = Plant(af)
    p.reset(drop_state(0.05, phi=0.3, theta=-0.2, psi=1.0))
    p.simulate(2.0, OFF, 100)
    x = p.state
    np.testing.assert_array_equal(x[6:8], 0.0)
    assert x[8] == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_array_equal(x[9:12], 0.0)
    assert not p.crashed


def test_upside_down_touchdown_tips_over(af):
    p = Plant(af)
    p.reset(drop_state(0.05, phi=3.0))
    p.simulate(0.5, OFF, 100)
    assert [e["type"] for e in p.events] == ["touchdown", "tip_over"]
    p.simulate(1.0, np.full(4, 1600.0), 100)  # motors running: a tipped-over vehicle stays down
    assert len(p.events) == 2
    assert p.crashed and p.crash_reason == "tip_over"
    assert p.state[2] == 0.0 and p.on_ground


def test_cutting_motors_in_hover_falls_and_crashes(af):
    p = Plant(af)
    hover_us = af.motor.inverse_us(af.hover_thrust_per_rotor_n / af.thrust_scale)
    p.reset(drop_state(10.0), cmd_us=hover_us)
    p.simulate(1.0, hover_us, 100)
    assert p.events == []
    p.simulate(3.0, OFF, 100)
    assert "hard_landing" in [e["type"] for e in p.events] and p.crashed
    assert p.state[2] == 0.0


def test_takeoff_hover_land_cycle_events(af):
    p = Plant(af)
    up = af.motor.inverse_us(1.2 * af.hover_thrust_per_rotor_n / af.thrust_scale)
    down = af.motor.inverse_us(0.8 * af.hover_thrust_per_rotor_n / af.thrust_scale)
    p.simulate(1.0, up, 100)
    p.simulate(6.0, down, 100)
    types = [e["type"] for e in p.events]
    assert types[0] == "liftoff" and types[-1] in ("touchdown", "hard_landing")
    assert p.on_ground
