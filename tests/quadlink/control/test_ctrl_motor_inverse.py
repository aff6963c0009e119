"""Motor-model inverse: thrust -> µs round-trips with the plant's Hammerstein model; lag compensation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadlink.control import MotorInverse
from quadlink.control.limits import rotor_thrust_limits
from quadlink.samples import EscCommand, MotorThrusts
from sitl.airframe import airframe_from_dict, load_airframe

AF = load_airframe("quad_x_450")
LO, HI = rotor_thrust_limits(AF)


def _scaled_airframe():
    rotors = [{"position_frd_m": list(p), "spin": "ccw" if s > 0 else "cw", "thrust_scale": sc}
              for p, s, sc in zip(AF.rotor_positions_frd_m, AF.rotor_spin, (1.0, 0.9, 1.1, 1.0), strict=True)]
    return airframe_from_dict({"name": "scaled", "body": {"mass_kg": 1.2, "inertia_kg_m2": [0.011, 0.0115, 0.021]},
                               "motor": AF.motor.to_dict(), "rotor": rotors})


@settings(max_examples=300, deadline=None)
@given(frac=st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))
def test_round_trip_with_the_plant_motor_model(frac):
    inv = MotorInverse(AF)
    f = LO + (HI - LO) * np.array(frac)
    cmd = inv.command(MotorThrusts(1.0, f))
    assert isinstance(cmd, EscCommand) and cmd.time_s == 1.0
    assert np.all(cmd.cmd_us >= AF.motor.spin_threshold_us) and np.all(cmd.cmd_us <= AF.motor.pwm_max_us)
    np.testing.assert_allclose(AF.motor.static_thrust_n(cmd.cmd_us), f, atol=1e-5)
    # the table agrees with the motor model's own Newton-polished inverse
    np.testing.assert_allclose(cmd.cmd_us, AF.motor.inverse_us(f), atol=1e-3)


@settings(max_examples=200, deadline=None)
@given(frac=st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))
def test_round_trip_with_thrust_scale(frac):
    af = _scaled_airframe()
    lo, hi = rotor_thrust_limits(af)
    f = lo + (hi - lo) * np.array(frac)
    cmd = MotorInverse(af).command(MotorThrusts(0.0, f))
    np.testing.assert_allclose(af.thrust_scale * af.motor.static_thrust_n(cmd.cmd_us), f, atol=1e-5)


def test_edges_off_idle_and_full():
    inv = MotorInverse(AF)
    cmd = inv.command(MotorThrusts(0.0, np.array([0.0, -1.0, 0.5 * LO[0], 2 * HI[0]]))).cmd_us
    assert cmd[0] == AF.motor.pwm_min_us and cmd[1] == AF.motor.pwm_min_us  # motor off
    assert cmd[2] == pytest.approx(AF.motor.spin_threshold_us)  # below idle: idle
    assert cmd[3] == AF.motor.pwm_max_us


def test_non_finite_or_wrong_length_holds_the_last_command():
    inv = MotorInverse(AF)
    good = inv.command(MotorThrusts(0.0, np.full(4, 3.0))).cmd_us.copy()
    held = inv.command(MotorThrusts(0.004, np.array([3.0, np.nan, 3.0, 3.0]))).cmd_us
    np.testing.assert_array_equal(held, good)
    held = inv.command(MotorThrusts(0.008, np.full(3, 3.0))).cmd_us
    np.testing.assert_array_equal(held, good)
    assert inv.bad_inputs == 2


def _lagged_response(inv, demand, dt, n_sub=4):
    """Plant-style first-order lag (τ up/down) driven by the inverse's commands; thrust per control step."""
    m = AF.motor
    f = np.full(4, demand[0])
    out = []
    for k, d in enumerate(demand):
        cmd = inv.command(MotorThrusts(k * dt, np.full(4, d))).cmd_us
        f_ss = m.static_thrust_n(cmd)
        for _ in range(n_sub):
            a = np.where(f_ss > f, m.alpha(dt / n_sub), m.alpha(dt / n_sub, down=True))
            f = f + a * (f_ss - f)
        out.append(f[0])
    return np.array(out)


def test_lag_compensation_speeds_up_the_response_and_is_bounded():
    dt = 1 / 250
    t = np.arange(100) * dt
    demand = 3.0 + 1.0 * np.sin(2 * np.pi * 4.0 * t)  # 4 Hz, within the lag's corner
    plain = _lagged_response(MotorInverse(AF), demand, dt)
    comp = _lagged_response(MotorInverse(AF, lag_compensation=True), demand, dt)
    err_plain = np.sqrt(np.mean((plain[25:] - demand[25:]) ** 2))
    err_comp = np.sqrt(np.mean((comp[25:] - demand[25:]) ** 2))
    assert err_comp < 0.5 * err_plain
    # a step gets a lead no larger than the bound, and the command stays in range
    inv = MotorInverse(AF, lag_compensation=True, max_lead_fraction=0.1)
    inv.command(MotorThrusts(0.0, np.full(4, 2.0)))
    cmd = inv.command(MotorThrusts(dt, np.full(4, 5.0))).cmd_us
    assert np.all(AF.motor.static_thrust_n(cmd) <= 5.0 + 0.1 * HI + 1e-6)
    assert np.all(AF.motor.static_thrust_n(cmd) > 5.0)
    cmd = inv.command(MotorThrusts(2 * dt, np.full(4, 0.2))).cmd_us  # falling fast: never below idle
    assert np.all(cmd >= AF.motor.spin_threshold_us)
    inv.reset()
    cmd = inv.command(MotorThrusts(3 * dt, np.full(4, 5.0))).cmd_us  # no lead right after reset
    np.testing.assert_allclose(AF.motor.static_thrust_n(cmd), 5.0, atol=1e-5)
