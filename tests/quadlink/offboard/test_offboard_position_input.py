"""The offboard runner fuses VISION_POSITION_ESTIMATE / ODOMETRY arriving over a real UDP link."""

from __future__ import annotations

import time

import numpy as np
from pymavlink.dialects.v20 import common as M

from quadlink.link import convert, open_link
from quadlink.offboard import OffboardRunner
from quadlink.samples import Setpoint
from sitl.airframe import load_airframe
from sitl.mocap import PositionSample
from sitl.samples import ImuSample, RangeSample

AF = load_airframe("quad_x_450")
NAN21 = [float("nan")] + [0.0] * 20


def _links():
    rx = open_link("udpin:127.0.0.1:0")
    port = rx.local_address[1]
    vehicle = open_link(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    mocap = open_link(f"udpout:127.0.0.1:{port}", source_system=2, source_component=197)
    return rx, vehicle, mocap


def _pump(runner, vehicle, mocap, seconds: float, pos=(0.4, -0.3, -0.5), send_bad=False):
    t = 0.0
    end = time.monotonic() + seconds
    i = 0
    while time.monotonic() < end:
        t += 0.004
        at_rest = ImuSample(t, np.zeros(3), np.array([0, 0, -9.80665]))
        vehicle.send(convert.highres_imu_from_samples(vehicle.mav, at_rest))
        if i % 10 == 0:
            vehicle.send(convert.distance_sensor_from_range(vehicle.mav, RangeSample(t, 0.5, True)))
            s = PositionSample(t, np.array(pos) + 0.001 * np.random.default_rng(i).standard_normal(3), 0.002)
            mocap.send(convert.vision_position_from_sample(mocap.mav, s))
            # the vehicle's own ODOMETRY (its estimate) must not be fused: it says somewhere else
            vehicle.send(vehicle.mav.odometry_encode(int(t * 1e6), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED,
                                                     9.0, 9.0, -9.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, NAN21, NAN21))
            if send_bad:
                mocap.send(mocap.mav.odometry_encode(int(t * 1e6), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED,
                                                     float("nan"), 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, NAN21, NAN21))
        runner.step(timeout_s=0.001)
        i += 1


def test_vision_position_over_udp_reaches_the_estimate():
    rx, vehicle, mocap = _links()
    try:
        runner = OffboardRunner(rx, AF)
        _pump(runner, vehicle, mocap, 1.5, send_bad=True)
        est = runner.last_estimate
        assert runner.stats.position > 10
        assert runner.stats.non_finite > 0  # the NaN ODOMETRY was counted and dropped
        np.testing.assert_allclose(est.pos_ned_m[:2], [0.4, -0.3], atol=0.02)
        assert np.all(np.isfinite(est.vel_ned_m_s[:2]))
        assert runner.summary()["position"] == runner.stats.position
        assert runner.estimator.rejected["position_nan"] == 0  # NaN never got past the converter
    finally:
        for ln in (rx, vehicle, mocap):
            ln.close()


def test_position_sysids_filter_and_position_loop_on_the_setpoint():
    rx, vehicle, mocap = _links()
    try:
        runner = OffboardRunner(rx, AF, position_sysids={7})  # only system 7 is a position source
        _pump(runner, vehicle, mocap, 0.8)
        assert runner.stats.position == 0 and np.all(np.isnan(runner.last_estimate.pos_ned_m[:2]))
        # the runner's outer loop turns a position error into a tilt towards the target (Beard eqs. 60-68)
        est = runner.last_estimate
        est = type(est)(**{**{f: getattr(est, f) for f in est.__slots__}, "pos_ned_m": np.array([0.0, 0.0, -0.5]),
                           "vel_ned_m_s": np.zeros(3)})
        sp = runner.position_loop.update(est, Setpoint(0.0, -0.5, pos_ned_m=np.array([1.0, 0.0, -0.5])))
        assert sp.pitch_rad < -0.05 and abs(sp.roll_rad) < 1e-9  # nose down to fly north
    finally:
        for ln in (rx, vehicle, mocap):
            ln.close()
