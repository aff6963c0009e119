"""The waypoint square: a moving reference at 1 m/s with velocity feed-forward, flown on mocap."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadlink.sim import ClosedLoop, make_scenario
from quadlink.sim.scenarios import _trapezoid, _trapezoid_time
from sitl.airframe import load_airframe

AIRFRAME = load_airframe()


def test_reference_moves_along_the_square_at_1_m_s():
    sc = make_scenario("waypoints")
    ts = np.arange(0.0, sc.default_duration_s, 0.004)
    ref = [sc.horizontal_reference(t) for t in ts]
    p = np.array([r[0] for r in ref])
    v = np.array([r[1] for r in ref])
    speed = np.hypot(v[:, 0], v[:, 1])
    assert speed.max() == pytest.approx(1.0) and np.all(speed <= 1.0 + 1e-12)
    # the feed-forward velocity is the derivative of the reference position
    np.testing.assert_allclose(np.gradient(p, ts, axis=0)[5:-5], v[5:-5], atol=0.01)
    # it stays on the square's edges, visits every corner at its corner time, and ends at the start
    on_edge = np.min(np.abs(np.stack([p[:, 0], p[:, 0] - 2, p[:, 1], p[:, 1] - 2])), axis=0)
    assert np.all(on_edge < 1e-9)
    for c, tc in zip(sc.waypoints[1:], sc.corner_times_s(), strict=True):
        np.testing.assert_allclose(sc.horizontal_reference(tc + 0.1)[0], c, atol=1e-12)
    assert sc.corner_times_s()[-1] < sc.default_duration_s - 3.0
    sp = sc.setpoint(10.0)
    assert np.all(np.isfinite(sp.pos_ned_m)) and sp.pos_ned_m[2] == sp.pd_m == -1.0


@settings(max_examples=60, deadline=None)
@given(length=st.floats(0.01, 20.0), v=st.floats(0.1, 5.0), a=st.floats(0.1, 5.0))
def test_trapezoid_profile_is_continuous_and_limited(length, v, a):
    T = _trapezoid_time(length, v, a)
    ts = np.linspace(0.0, T, 400)
    s = np.array([_trapezoid(t, length, v, a) for t in ts])
    assert s[0, 0] == 0.0 and s[-1, 0] == pytest.approx(length) and abs(s[-1, 1]) < 1e-6 * max(1.0, v)
    assert np.all(np.diff(s[:, 0]) >= -1e-12) and np.all(s[:, 1] <= v + 1e-9)
    dt = ts[1] - ts[0]
    assert np.all(np.abs(np.diff(s[:, 1])) <= a * dt * (1 + 1e-6) + 1e-12)  # acceleration limit, no jumps


def test_square_is_tracked_and_every_corner_reached():
    res = ClosedLoop(AIRFRAME, make_scenario("waypoints"), seed=0).run()
    m = res.metrics
    assert not m["crashed"]
    assert m["horizontal_rms_error_m"] < 0.2, m
    assert m["horizontal_max_error_m"] < 0.4, m
    assert m["corners_reached"] is True and len(m["corner_min_distance_m"]) == 4
    assert max(m["corner_min_distance_m"]) < 0.1
    assert m["altitude_rms_error_m"] < 0.02
    # it really flew the square (not just hovered at the start): the path spans ~2 m in north and east
    x = res.series["truth_state"]
    assert x[:, 0].max() > 1.9 and x[:, 1].max() > 1.9 and x[:, 0].min() > -0.3 and x[:, 1].min() > -0.3
    # at cruise the ground speed is the commanded 1 m/s
    t = res.series["time_s"]
    tc = make_scenario("waypoints").corner_times_s()[0]
    mid = (t > tc - 1.7) & (t < tc - 1.3)  # middle of the first leg
    speed = np.hypot(*[np.gradient(x[:, k], t)[mid] for k in (0, 1)])
    assert np.all(np.abs(speed - 1.0) < 0.15), speed
    assert math.isfinite(m["horizontal_estimate_rms_m"]) and m["horizontal_estimate_rms_m"] < 0.01
