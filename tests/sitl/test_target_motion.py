"""Ground robot (sitl.target): Beard §7.6 motion model, RK4 integration, schedules and presets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.target import GroundTarget, curve


def test_straight_line_at_constant_speed():
    t = GroundTarget(speed_m_s=1.5, heading_rad=math.radians(30.0))
    t.advance_to(4.0)
    s = t.state()
    assert s.time_s == pytest.approx(4.0)
    np.testing.assert_allclose(s.pos_ned_m, [6.0 * math.cos(math.radians(30)), 6.0 * math.sin(math.radians(30)), 0],
                               atol=1e-12)
    np.testing.assert_allclose(s.accel_ned_m_s2, 0.0, atol=1e-15)


@settings(max_examples=8, deadline=None)
@given(st.floats(0.3, 3.0), st.floats(0.1, 1.0).map(lambda w: w * (1 if w > 0.5 else -1)))
def test_circle_of_radius_v_over_omega(v, w):
    t = GroundTarget([(0.0, 0.0, w)], speed_m_s=v)
    r = v / abs(w)
    centre = np.array([0.0, math.copysign(r, w)])  # heading north, turning right (w > 0) -> centre to the east
    for tt in np.linspace(0.5, 2 * math.pi / abs(w), 7):
        t.advance_to(float(tt))
        s = t.state()
        assert np.hypot(*(s.pos_ned_m[:2] - centre)) == pytest.approx(r, rel=1e-7)
        assert s.heading_rad == pytest.approx(w * tt, abs=1e-9)
    s = t.state()
    np.testing.assert_allclose(s.pos_ned_m[:2], [0.0, 0.0], atol=1e-6 * r)  # back after one full turn
    # centripetal acceleration V²/r = V·|ω|, pointing to the centre
    assert np.linalg.norm(s.accel_ned_m_s2) == pytest.approx(v * abs(w))


def test_speed_ramp_and_schedule_switch_exact():
    t = GroundTarget([(0.0, 0.0, 0.0), (1.0, 0.5, 0.0), (3.0, 0.0, 0.0)])
    t.advance_to(5.0)
    s = t.state()
    assert s.speed_m_s == pytest.approx(1.0)
    # distance: 0.5·0.5·2² during the ramp (1 m) + 1 m/s · 2 s
    assert s.pos_ned_m[0] == pytest.approx(3.0, abs=1e-12)


def test_callable_inputs_and_speed_kept_non_negative():
    t = GroundTarget(lambda tt: (-1.0, 0.0), speed_m_s=1.0)
    t.advance_to(3.0)
    s = t.state()
    assert s.speed_m_s == 0.0
    assert s.u1_m_s2 == 0.0  # stopped: no more deceleration reported
    assert s.pos_ned_m[0] == pytest.approx(0.5, abs=0.02)


def test_curve_preset_drives_at_one_metre_per_second_and_turns():
    t = curve(start_s=2.0, speed_m_s=1.0, accel_time_s=2.0, turn_rate_rad_s=0.25, straight_s=1.0)
    t.advance_to(1.9)
    assert t.state().speed_m_s == 0.0
    t.advance_to(10.0)
    s = t.state()
    assert s.speed_m_s == pytest.approx(1.0)
    assert s.u2_rad_s == pytest.approx(0.25)
    assert s.heading_rad == pytest.approx(0.25 * (10.0 - 5.0))
    sc = curve(start_s=0.0, turn_rate_rad_s=0.3, straight_s=0.0, reverse_every_s=2.0, n_reversals=2)
    assert [sc.inputs_at(t)[1] for t in (1.0, 3.0, 4.5, 6.5)] == pytest.approx([0.0, 0.3, -0.3, 0.3])


def test_bad_inputs_raise():
    with pytest.raises(ValueError):
        GroundTarget([(0.0, math.nan, 0.0)])
    with pytest.raises(ValueError):
        GroundTarget([])
    with pytest.raises(ValueError):
        GroundTarget(size_m=0.0)
