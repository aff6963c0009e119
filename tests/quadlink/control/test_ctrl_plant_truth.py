"""Each controller flies the real plant (``sitl.plant.Plant``) FROM TRUTH: take-off, hover, 10° roll step.

A test harness only (the product flies from the estimator; ``quadlink.sim`` wires that loop). The
figures here must clearly beat issue #3's targets for the full loop (hover height RMS <= 2 cm, 10° step
settling to 2 % in <= 0.5 s with <= 5 % overshoot, mass-mismatch final height error <= 1 cm), since the
estimator adds noise and delay.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlink.control import Mixer, MotorInverse, make_controller
from quadlink.samples import Setpoint, StateEstimate
from sitl.airframe import load_airframe

plant_mod = pytest.importorskip("sitl.plant", reason="sitl.plant not available")

AF = load_airframe("quad_x_450")
RATE_HZ = 250.0
ROLL_STEP_S = 5.0


def _setpoint(t: float, roll_step: bool) -> Setpoint:
    x = min(max((t - 0.5) / 2.5, 0.0), 1.0)
    h = 3 * x * x - 2 * x**3  # smoothstep take-off to 1 m
    roll = math.radians(10.0) if roll_step and ROLL_STEP_S <= t < ROLL_STEP_S + 1.5 else 0.0
    return Setpoint(t, pd_m=-h, roll_rad=roll)


def fly(name: str, duration_s: float, mass_factor: float = 1.0, roll_step: bool = True, delay_ticks: int = 0,
        config: dict | None = None):
    plant = plant_mod.Plant(AF.with_mass(AF.mass_kg * mass_factor), physics_hz=1000, seed=0)
    ctrl = make_controller(name, AF, config=config, rate_hz=RATE_HZ)  # nominal airframe only
    mixer, inverse = Mixer(AF), MotorInverse(AF)
    n = int(duration_s * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    x = np.zeros((n, 12))
    queue = [np.full(AF.n_rotors, AF.motor.pwm_min_us)] * delay_ticks  # extra link/estimator delay
    for k in range(n):
        plant.advance_to(t[k])
        truth = plant.truth()
        x[k] = truth.state
        est = StateEstimate(time_s=t[k], euler_rad=truth.state[6:9].copy(), rates_frd_rad_s=truth.state[9:12].copy(),
                            pd_m=float(truth.state[2]), vd_m_s=float(truth.vel_ned_m_s[2]))
        queue.append(inverse.command(mixer.allocate(ctrl.update(est, _setpoint(t[k], roll_step)))).cmd_us)
        plant.set_command(queue.pop(0))
    assert not plant.crashed
    return t, x


def roll_step_metrics(t, roll, target):
    m = (t >= ROLL_STEP_S) & (t < ROLL_STEP_S + 1.5)
    tt, y = t[m] - ROLL_STEP_S, roll[m] / target
    overshoot = max(0.0, (y.max() - 1.0) * 100)
    outside = np.nonzero(np.abs(y - 1.0) > 0.02)[0]
    settle = tt[outside[-1] + 1] if len(outside) else 0.0
    return settle, overshoot


@pytest.mark.parametrize("name", ["lqr", "pd", "pid"])
def test_takeoff_hover_and_roll_step_from_truth(name):
    t, x = fly(name, ROLL_STEP_S + 1.5)
    h = -x[:, 2]
    hover = (t >= 4.0) & (t < ROLL_STEP_S)
    h_rms = float(np.sqrt(np.mean((h[hover] - 1.0) ** 2)))
    assert h_rms < 0.01, h_rms
    assert np.max(np.abs(h[t >= 3.0] - 1.0)) < 0.03  # within a few cm, also through the roll step
    settle, overshoot = roll_step_metrics(t, x[:, 6], math.radians(10.0))
    assert settle < 0.4, settle
    assert overshoot < 3.0, overshoot
    # nothing else moved much: pitch and yaw stay near zero
    assert np.max(np.abs(x[t >= 1.0, 7])) < math.radians(1.0)
    assert np.max(np.abs(x[t >= 1.0, 8])) < math.radians(2.0)


def test_lqr_mass_mismatch_has_no_final_height_error():
    """The vehicle is 20 % heavier than the controller believes: integral action removes the error."""
    t, x = fly("lqr", 7.0, mass_factor=1.2, roll_step=False)
    h = -x[:, 2]
    final = t >= 6.0
    assert abs(float(np.mean(h[final])) - 1.0) < 0.002
    assert np.max(np.abs(h[t >= 3.5] - 1.0)) < 0.02


def test_lqr_with_actuator_model_tolerates_extra_delay():
    """12 ms of extra delay (3 control ticks): the modelled rotor lag keeps the roll step clean."""
    t, x = fly("lqr", ROLL_STEP_S + 1.5, delay_ticks=3)
    settle, overshoot = roll_step_metrics(t, x[:, 6], math.radians(10.0))
    assert overshoot < 2.0 and settle < 0.4
    t, x = fly("lqr", ROLL_STEP_S + 1.5, delay_ticks=3, config={"lqr": {"actuator_lag": False}})
    _, overshoot_without = roll_step_metrics(t, x[:, 6], math.radians(10.0))
    assert overshoot_without > 10.0  # what the actuator model buys
