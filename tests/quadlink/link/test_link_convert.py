"""MAVLink <-> samples conversions, checked through real pymavlink packing and decoding."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from quadlink.link import convert
from quadlink.link.params import INT32, REAL32, decode_param_value, encode_param_value
from sitl.samples import BaroSample, GpsSample, ImuSample, MagSample, RangeSample

mav = M.MAVLink(None, srcSystem=1, srcComponent=1)


def wire(msg):
    """Pack and decode again, as a receiver would."""
    return mav.decode(bytearray(msg.pack(mav)))


f = st.floats(-50, 50, allow_nan=False, width=32)


@settings(max_examples=50, deadline=None)
@given(g=st.tuples(f, f, f), a=st.tuples(f, f, f), t=st.floats(0, 1e5))
def test_hil_sensor_and_highres_round_trip(g, a, t):
    imu = ImuSample(t, np.array(g), np.array(a), temperature_c=31.0)
    for enc in (convert.hil_sensor_from_samples, convert.highres_imu_from_samples):
        back = convert.imu_from_mavlink(wire(enc(mav, imu)))
        assert back.time_s == pytest.approx(t, abs=1e-6)
        np.testing.assert_allclose(back.gyro_frd_rad_s, g, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(back.accel_frd_m_s2, a, rtol=1e-6, atol=1e-6)
        assert back.temperature_c == pytest.approx(31.0)


def test_mag_baro_flags():
    imu = ImuSample(1.0, np.zeros(3), np.array([0, 0, -9.8]))
    m = wire(convert.hil_sensor_from_samples(mav, imu, mag=MagSample(1.0, np.array([0.2, 0.0, 0.4])),
                                             baro=BaroSample(1.0, 1000.5, 20.0, 110.0)))
    assert convert.mag_from_mavlink(m).mag_frd_gauss == pytest.approx([0.2, 0.0, 0.4])
    b = convert.baro_from_mavlink(m)
    assert b.pressure_hpa == pytest.approx(1000.5) and b.pressure_altitude_m == pytest.approx(110.0)
    plain = wire(convert.hil_sensor_from_samples(mav, imu))
    assert convert.mag_from_mavlink(plain) is None and convert.baro_from_mavlink(plain) is None


def test_scaled_and_raw_imu_units():
    m = wire(mav.scaled_imu_encode(1500, 0, 0, -1000, 100, -200, 0, 300, 0, 0, 2500))
    s = convert.imu_from_mavlink(m)
    assert s.accel_frd_m_s2 == pytest.approx([0, 0, -9.80665])  # 1000 mG = 1 g
    assert s.gyro_frd_rad_s == pytest.approx([0.1, -0.2, 0.0])  # mrad/s
    assert s.time_s == pytest.approx(1.5) and s.temperature_c == pytest.approx(25.0)
    r = wire(mav.raw_imu_encode(2_000_000, 0, 0, -4096, 10, 0, 0, 0, 0, 0, 0, 0))
    sc = convert.RawImuScale(accel_m_s2_per_lsb=9.80665 / 4096, gyro_rad_s_per_lsb=0.001)
    s2 = convert.imu_from_mavlink(r, raw_scale=sc)
    assert s2.accel_frd_m_s2[2] == pytest.approx(-9.80665) and s2.gyro_frd_rad_s[0] == pytest.approx(0.01)


def test_non_finite_imu_is_none():
    m = wire(mav.highres_imu_encode(1, float("nan"), 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert convert.imu_from_mavlink(m) is None
    m = wire(mav.hil_sensor_encode(1, 0, 0, 0, float("inf"), 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert convert.imu_from_mavlink(m) is None


@given(r=st.floats(0.05, 8.0))
def test_distance_sensor_round_trip(r):
    back = convert.range_from_distance_sensor(wire(convert.distance_sensor_from_range(mav, RangeSample(3.0, r, True))))
    assert back.valid and back.range_m == pytest.approx(r, abs=0.005 + 1e-9)
    assert back.min_range_m == pytest.approx(0.05) and back.max_range_m == pytest.approx(8.0)


def test_distance_sensor_invalid_and_out_of_range():
    inv = wire(convert.distance_sensor_from_range(mav, RangeSample(1.0, float("nan"), False, status="dropout")))
    assert inv.signal_quality == 1 and inv.orientation == M.MAV_SENSOR_ROTATION_PITCH_270
    back = convert.range_from_distance_sensor(inv)
    assert not back.valid and math.isnan(back.range_m)
    far = wire(mav.distance_sensor_encode(10, 5, 800, 1200, 0, 0, 25, 0))
    assert convert.range_from_distance_sensor(far).status == "out_of_range"


def test_hil_gps_round_trip():
    g = GpsSample(2.0, 47.3977, 8.5456, 488.5, np.array([1.0, -2.0, 0.5]))
    back = convert.gps_from_hil_gps(wire(convert.hil_gps_from_sample(mav, g)))
    assert back.lat_deg == pytest.approx(47.3977, abs=1e-7) and back.alt_m == pytest.approx(488.5)
    assert back.vel_ned_m_s == pytest.approx([1.0, -2.0, 0.5]) and back.fix_type == 3


def test_actuator_messages():
    m = wire(convert.hil_actuator_controls(mav, 1.25, np.array([0.1, 0.2, 0.3, 0.4]), armed=True))
    assert m.mode & M.MAV_MODE_FLAG_SAFETY_ARMED and m.flags == M.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
    assert convert.motors_from_actuator_controls(m) == pytest.approx([0.1, 0.2, 0.3, 0.4])
    assert m.time_usec == 1_250_000
    t = wire(convert.set_actuator_control_target(mav, 0.5, [1.2, 0.5, -0.1, 0.25], 1))
    assert t.group_mlx == 0 and t.target_system == 1 and t.target_component == 1
    assert convert.motors_from_actuator_controls(t) == pytest.approx([1.0, 0.5, 0.0, 0.25])
    nan = wire(convert.set_actuator_control_target(mav, 0.5, [float("nan"), 0, 0, 0], 1))
    assert convert.motors_from_actuator_controls(nan) is None


def test_us_normalized():
    x = convert.normalized_from_us(np.array([900, 1000, 1350, 1700, 1800]), 1000, 1700)
    assert x == pytest.approx([0, 0, 0.5, 1, 1])
    assert convert.us_from_normalized(x[1:4], 1000, 1700) == pytest.approx([1000, 1350, 1700])


@given(v=st.integers(-2**22, 2**30))
def test_param_int_bytewise_round_trip(v):
    # Outside this range some int32 bit patterns are signalling NaNs as float32, which CPython's float
    # conversion may quieten; no PX4 parameter lives there.
    assert decode_param_value(encode_param_value(v, INT32, bytewise=True), INT32, bytewise=True) == v


def test_param_encodings():
    assert encode_param_value(1000, INT32, bytewise=False) == 1000.0
    assert decode_param_value(0.5, REAL32) == 0.5
    m = wire(mav.param_value_encode(b"PWM_MAIN_MIN", encode_param_value(1000, INT32), INT32, 10, 3))
    assert decode_param_value(m.param_value, m.param_type) == 1000
