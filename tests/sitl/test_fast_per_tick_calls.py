"""Per-tick calls of the closed loop with cached/fast forms: ``Scenario.setpoint`` and ``Plant.state_row``.

(The setpoint test lives here with the plant-side fast paths it was made with; it checks the quadlink scenario
schedule against a plain transcription of its documented formula.)
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from quadlink.samples import Setpoint
from quadlink.sim.scenarios import DEG, SCENARIOS, Scenario, Step
from sitl.airframe import load_airframe
from sitl.environment import Wind
from sitl.plant import Plant


def reference_setpoint(sc: Scenario, t_s: float) -> Setpoint:
    """The schedule as documented: smoothstep take-off ramp, then the steps in order (later ones win)."""
    t0 = sc.arm_time_s
    if t_s <= t0:
        h = 0.0
    elif t_s < t0 + sc.takeoff_duration_s:
        x = (t_s - t0) / sc.takeoff_duration_s
        h = sc.takeoff_height_m * (3 * x * x - 2 * x * x * x)
    else:
        h = sc.takeoff_height_m
    roll = pitch = yaw = 0.0
    for s in sc.steps:
        if t_s >= s.time_s:
            h = s.height_m if s.height_m is not None else h
            roll = s.roll_deg * DEG if s.roll_deg is not None else roll
            pitch = s.pitch_deg * DEG if s.pitch_deg is not None else pitch
            yaw = s.yaw_deg * DEG if s.yaw_deg is not None else yaw
    if not sc.has_position_target:
        return Setpoint(t_s, -h, roll, pitch, yaw, np.full(3, np.nan), np.zeros(3))
    (pn, pe), (vn, ve) = sc.horizontal_reference(t_s)
    return Setpoint(t_s, -h, roll, pitch, yaw, np.array([pn, pe, -h]), np.array([vn, ve, 0.0]))


def same(a: Setpoint, b: Setpoint) -> bool:
    for f in dataclasses.fields(Setpoint):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if not (x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()):
                return False
        elif type(x) is not type(y) or np.float64(x).tobytes() != np.float64(y).tobytes():
            return False
    return True


UNORDERED = Scenario("unordered", "steps out of time order, overlapping keys", 10.0,
                     steps=(Step(5.0, roll_deg=3.0, height_m=1.5), Step(2.0, roll_deg=-7.0, yaw_deg=10.0),
                            Step(5.0, pitch_deg=1.0, height_m=2)))


@pytest.mark.parametrize("sc", [*SCENARIOS.values(), UNORDERED], ids=lambda s: s.name)
def test_setpoint_matches_the_documented_schedule(sc):
    times = [*np.arange(0.0, sc.default_duration_s + 1.0, 0.004).tolist(), *(s.time_s for s in sc.steps),
             sc.arm_time_s, sc.arm_time_s + sc.takeoff_duration_s, -1.0, math.nan]
    for t in times:
        got = sc.setpoint(t)
        assert type(got) is Setpoint
        assert same(got, reference_setpoint(sc, t)), t


def test_setpoint_cache_is_not_part_of_the_scenario_value():
    a = SCENARIOS["step"]
    b = dataclasses.replace(a)
    assert a == b and repr(a) == repr(b) and "_steps_rad" not in repr(a)
    c = dataclasses.replace(a, steps=(Step(1.0, roll_deg=20.0),))
    assert c.setpoint(2.0).roll_rad == 20.0 * DEG  # the cache follows the new steps
    assert a.setpoint(2.0).roll_rad == 0.0


def test_state_row_follows_every_change_of_the_plant():
    af = load_airframe()
    p = Plant(af, seed=1)
    hover = af.motor.inverse_us(af.hover_thrust_per_rotor_n / af.thrust_scale)
    p.set_command(np.full(4, hover + 60.0))
    p.advance_to(0.4)
    np.testing.assert_array_equal(p.state_row(), p.truth().state)
    p.step(3)
    np.testing.assert_array_equal(p.state_row(), p.truth().state)
    p.set_wind(Wind(constant_ned_m_s=(3.0, 0.0, 0.0)))  # no step: the row is recomputed
    np.testing.assert_array_equal(p.state_row(), p.truth().state)
    p.reset(np.r_[0.0, 0.0, -2.0, np.zeros(9)])
    assert p.state_row()[2] == -2.0
    np.testing.assert_array_equal(p.state_row(), p.state)
