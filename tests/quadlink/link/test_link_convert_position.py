"""VISION_POSITION_ESTIMATE / ODOMETRY -> PositionSample, through real pymavlink packing and decoding."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from quadlink.link import convert
from sitl.mocap import PositionSample
from sitl.rotations import euler_to_quat, quat_to_dcm, quat_to_euler

mav = M.MAVLink(None, srcSystem=2, srcComponent=197)
NAN21 = [float("nan")] + [0.0] * 20


def wire(msg):
    return mav.decode(bytearray(msg.pack(mav)))


def cov(sx: float, sy: float, sz: float) -> list[float]:
    c = [0.0] * 21
    c[0], c[6], c[11] = sx * sx, sy * sy, sz * sz
    return c


def odom(frame=M.MAV_FRAME_LOCAL_NED, child=M.MAV_FRAME_LOCAL_NED, pos=(1.0, 2.0, -3.0), q=(1.0, 0, 0, 0),
         vel=(0.5, -0.25, 0.1), pose_cov=NAN21, quality=100, t_us=2_500_000):
    return wire(mav.odometry_encode(t_us, frame, child, *pos, list(q), *vel, 0.0, 0.0, 0.0, pose_cov, NAN21, 0, 0,
                                    quality))


f = st.floats(-100, 100, allow_nan=False, width=32)
ang = st.floats(-1.375, 1.375, width=32)


@settings(max_examples=40, deadline=None)
@given(p=st.tuples(f, f, f), e=st.tuples(ang, ang, ang), sigma=st.floats(0.0001220703125, 1.0, width=32))
def test_vision_position_round_trip(p, e, sigma):
    s = PositionSample(12.345, np.array(p), sigma, quat_wxyz=euler_to_quat(*e))
    back = convert.vision_position_from_mavlink(wire(convert.vision_position_from_sample(mav, s)))
    assert back.time_s == pytest.approx(12.345, abs=1e-6)
    np.testing.assert_allclose(back.pos_ned_m, p, rtol=1e-6, atol=1e-5)
    assert back.sigma_m == pytest.approx(sigma, rel=1e-5)
    np.testing.assert_allclose(quat_to_euler(back.quat_wxyz), e, atol=1e-5)
    assert back.source == "vision"


def test_vision_unknown_covariance_and_nan():
    m = wire(mav.vision_position_estimate_encode(1000, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, NAN21))
    assert convert.vision_position_from_mavlink(m).sigma_m == convert.DEFAULT_POSITION_SIGMA_M
    assert convert.vision_position_from_mavlink(m, default_sigma_m=0.05).sigma_m == 0.05
    bad = wire(mav.vision_position_estimate_encode(1000, float("nan"), 2.0, 3.0, 0.0, 0.0, 0.0, NAN21))
    assert convert.vision_position_from_mavlink(bad) is None
    with pytest.raises(ValueError):
        convert.vision_position_from_mavlink(odom())


def test_odometry_ned_with_covariance_and_world_velocity():
    s = convert.odometry_from_mavlink(odom(pose_cov=cov(0.002, 0.003, 0.001)))
    assert s.time_s == pytest.approx(2.5)
    np.testing.assert_allclose(s.pos_ned_m, [1.0, 2.0, -3.0])
    np.testing.assert_allclose(s.vel_ned_m_s, [0.5, -0.25, 0.1], rtol=1e-6)
    assert s.sigma_m == pytest.approx(0.003, rel=1e-5)
    assert s.source == "odometry"


def test_odometry_body_velocity_is_rotated_to_ned():
    q = euler_to_quat(0.0, 0.0, math.pi / 2)  # facing east: body forward = east
    s = convert.odometry_from_mavlink(odom(child=M.MAV_FRAME_BODY_FRD, q=q, vel=(1.0, 0.0, 0.0)))
    np.testing.assert_allclose(s.vel_ned_m_s, [0.0, 1.0, 0.0], atol=1e-6)


def test_odometry_flu_is_converted_to_ned_frd():
    # ENU/FLU-style local frame: x forward, y left, z up; a vehicle 2 m up, yawed +30 deg (to the left)
    yaw = math.radians(30.0)
    q_flu = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    s = convert.odometry_from_mavlink(odom(frame=M.MAV_FRAME_LOCAL_FLU, child=M.MAV_FRAME_LOCAL_FLU,
                                           pos=(1.0, 0.5, 2.0), q=q_flu, vel=(0.0, 1.0, 0.5)))
    np.testing.assert_allclose(s.pos_ned_m, [1.0, -0.5, -2.0], atol=1e-6)
    np.testing.assert_allclose(s.vel_ned_m_s, [0.0, -1.0, -0.5], atol=1e-6)
    np.testing.assert_allclose(quat_to_euler(s.quat_wxyz), [0.0, 0.0, -yaw], atol=1e-6)  # NED yaw is clockwise
    # the body FRD x axis still points forward (the FLU x axis, in NED)
    np.testing.assert_allclose(quat_to_dcm(s.quat_wxyz)[:, 0], [math.cos(yaw), -math.sin(yaw), 0.0], atol=1e-6)


def test_odometry_rejects_invalid_quality_unknown_frame_and_nan():
    assert convert.odometry_from_mavlink(odom(quality=-1)) is None
    assert convert.odometry_from_mavlink(odom(frame=M.MAV_FRAME_GLOBAL)) is None
    assert convert.odometry_from_mavlink(odom(pos=(float("nan"), 0.0, 0.0))) is None
    s = convert.odometry_from_mavlink(odom(q=(float("nan"),) * 4, vel=(float("nan"),) * 3))
    assert s is not None and s.quat_wxyz is None and s.vel_ned_m_s is None
