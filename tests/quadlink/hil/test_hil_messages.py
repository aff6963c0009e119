"""HIL message encoding against pymavlink's definitions: pack, decode with a fresh parser, check units."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from quadlink.hil import messages as M
from sitl.samples import BaroSample, GpsSample, ImuSample, MagSample, RangeSample, TruthState


def roundtrip(msg):
    """Pack with one MAVLink object, parse with another (what the peer does)."""
    tx = M.encoder(1, 200)
    buf = msg.pack(tx)
    rx = mavlink.MAVLink(None)
    out = rx.parse_buffer(buf)
    assert out is not None and len(out) == 1, out
    return out[0]


def imu(t=0.004):
    return ImuSample(t, np.array([0.01, -0.02, 0.03]), np.array([0.1, -0.2, -9.81]), temperature_c=31.5)


def truth(pos=(1.0, 2.0, -3.0)):
    s = np.zeros(12)
    s[0:3] = pos
    s[9:12] = [0.1, 0.2, 0.3]
    return TruthState(0.5, s, np.array([1.0, 0.0, 0.0, 0.0]), np.array([1.0, -2.0, 0.5]), np.zeros(3),
                      np.array([0.0, 0.0, -9.80665]), np.zeros(4), np.zeros(3))


def test_frame_sizes_match_the_wire():
    assert M.HIL_SENSOR_FRAME_BYTES == 77  # 65-byte payload (with the id extension) + 12
    assert M.HEARTBEAT_FRAME_BYTES == 21


def test_hil_sensor_all_groups_units_and_bits():
    mag = MagSample(0.004, np.array([0.21, 0.01, 0.42]))
    baro = BaroSample(0.004, 955.3, 21.0, 491.2)
    m = roundtrip(M.hil_sensor(M.encoder(), 4000, imu(), mag, baro))
    assert m.get_type() == "HIL_SENSOR" and m.id == 0 and m.time_usec == 4000
    assert (m.xacc, m.yacc) == pytest.approx((0.1, -0.2)) and m.zacc == pytest.approx(-9.81, abs=1e-5)
    assert (m.xgyro, m.ygyro, m.zgyro) == pytest.approx((0.01, -0.02, 0.03))
    assert (m.xmag, m.ymag, m.zmag) == pytest.approx((0.21, 0.01, 0.42))  # gauss, unchanged
    assert m.abs_pressure == pytest.approx(955.3, abs=1e-3)  # hPa, unchanged
    assert m.pressure_alt == pytest.approx(491.2, abs=1e-3) and m.temperature == pytest.approx(21.0)
    # PX4 uses a group only when all its bits are set; diff pressure (1024) is not simulated
    for bits in (M.ACCEL_BITS, M.GYRO_BITS, M.MAG_BITS, M.BARO_BITS):
        assert m.fields_updated & bits == bits
    assert m.fields_updated & M.DIFF_PRESSURE_BITS == 0
    assert M.BARO_BITS == 512 | 2048 | 4096 and M.MAG_BITS == 64 | 128 | 256


def test_hil_sensor_without_new_mag_baro_sets_only_imu_bits():
    m = roundtrip(M.hil_sensor(M.encoder(), 8000, imu()))
    assert m.fields_updated == M.ACCEL_BITS | M.GYRO_BITS
    assert m.temperature == pytest.approx(31.5)  # IMU temperature when no baro sample


def test_hil_sensor_drops_nan_groups():
    bad_imu = ImuSample(0.0, np.array([np.nan, 0, 0]), np.array([0.0, 0.0, -9.8]))
    bad_mag = MagSample(0.0, np.array([0.2, np.inf, 0.4]))
    m = roundtrip(M.hil_sensor(M.encoder(), 1, bad_imu, bad_mag, BaroSample(0.0, np.nan, 20.0, 0.0)))
    assert m.fields_updated == M.ACCEL_BITS  # gyro, mag and baro left out, nothing NaN on the wire
    assert all(math.isfinite(v) for v in (m.xgyro, m.xmag, m.ymag, m.abs_pressure))


def test_hil_gps_units():
    g = GpsSample(1.0, 47.3977421, 8.5455938, 490.25, np.array([3.0, 4.0, -0.5]), eph_m=0.8, epv_m=1.2,
                  satellites=14)
    m = roundtrip(M.hil_gps(M.encoder(), g, 1_765_000_000_123_456))
    assert m.time_usec == 1_765_000_000_123_456
    assert m.lat == 473977421 and m.lon == 85455938 and m.alt == 490250  # degE7, mm
    assert (m.eph, m.epv) == (80, 120)  # cm, as PX4 reads them
    assert m.vel == 500 and (m.vn, m.ve, m.vd) == (300, 400, -50)  # cm/s
    assert m.cog == round(math.degrees(math.atan2(4, 3)) * 100)  # cdeg
    assert m.fix_type == 3 and m.satellites_visible == 14


def test_hil_gps_course_unknown_at_rest_and_nan_fix_not_sent():
    g = GpsSample(1.0, 47.0, 8.0, 400.0, np.zeros(3))
    assert roundtrip(M.hil_gps(M.encoder(), g, 1)).cog == 65535
    assert M.hil_gps(M.encoder(), GpsSample(1.0, np.nan, 8.0, 400.0, np.zeros(3)), 1) is None


def test_distance_sensor_down_facing_cm():
    r = RangeSample(0.04, 1.234, True, min_range_m=0.05, max_range_m=8.0)
    m = roundtrip(M.distance_sensor(M.encoder(), r, 40))
    assert m.orientation == 25 == mavlink.MAV_SENSOR_ROTATION_PITCH_270
    assert (m.current_distance, m.min_distance, m.max_distance) == (123, 5, 800)
    assert m.time_boot_ms == 40 and m.signal_quality == 100


def test_distance_sensor_invalid_and_dropout():
    out = RangeSample(0.04, float("nan"), False, status="out_of_range")
    m = roundtrip(M.distance_sensor(M.encoder(), out, 40))
    assert m.current_distance == 65535 and m.signal_quality == 1
    assert M.distance_sensor(M.encoder(), RangeSample(0.0, float("nan"), False, status="dropout"), 0) is None


def test_hil_state_quaternion_units():
    home = M.Home(47.0, 8.0, 500.0)
    m = roundtrip(M.hil_state_quaternion(M.encoder(), truth(), 500000, home))
    assert list(m.attitude_quaternion) == pytest.approx([1, 0, 0, 0])
    assert (m.rollspeed, m.pitchspeed, m.yawspeed) == pytest.approx((0.1, 0.2, 0.3))
    assert m.alt == 503000  # mm, 3 m above home
    assert m.lat > 470000000 and m.lon > 80000000  # 1 m north, 2 m east of home
    assert (m.vx, m.vy, m.vz) == (100, -200, 50)  # cm/s
    assert m.zacc == -1000  # specific force -1 g along z FRD, in mG


def hac(controls, mode=128 | 1, flags=1):
    c = list(controls) + [0.0] * (16 - len(controls))
    return roundtrip(M.encoder().hil_actuator_controls_encode(123, c, mode, flags))


def test_decode_actuator_controls_armed_lockstep():
    f = M.decode_actuator_controls(hac([0.0, 0.5, 1.0, 0.25]), (0, 1, 2, 3), 1000.0, 1700.0)
    assert f.armed and f.lockstep
    assert f.cmd_us == pytest.approx([1000, 1350, 1700, 1175])


def test_decode_actuator_controls_disarmed_and_channel_map():
    f = M.decode_actuator_controls(hac([0.9, 0.9, 0.9, 0.9], mode=1, flags=0), (0, 1, 2, 3), 1000.0, 1700.0)
    assert not f.armed and not f.lockstep and np.all(f.cmd_us == 1000.0)
    f = M.decode_actuator_controls(hac([0.0, 0.1, 0.2, 0.3, 0.4, 0.5]), (5, 4, 3, 2), 1000.0, 2000.0)
    assert f.cmd_us == pytest.approx([1500, 1400, 1300, 1200])


def test_decode_actuator_controls_rejects_nan():
    with pytest.raises(M.BadActuatorMessage):
        M.decode_actuator_controls(hac([0.5, float("nan"), 0.5, 0.5]), (0, 1, 2, 3), 1000.0, 1700.0)
    with pytest.raises(M.BadActuatorMessage):
        M.decode_actuator_controls(hac([0.5, 7.0, 0.5, 0.5]), (0, 1, 2, 3), 1000.0, 1700.0)


@given(st.floats(1000.0, 1700.0))
def test_controls_to_us_inverts_px4_pwmsim_scaling(pwm):
    # PX4 PWMSim: output = (pwm - PWM_MIN) / (PWM_MAX - PWM_MIN) for non-reversible motors
    c = (pwm - 1000.0) / (1700.0 - 1000.0)
    assert float(M.controls_to_us(np.array([c]), 1000.0, 1700.0)[0]) == pytest.approx(pwm, abs=1e-9)


def test_parse_channel_map():
    assert M.parse_channel_map(None, 4, 16) == (0, 1, 2, 3)
    assert M.parse_channel_map("4,3,2,1", 4, 16) == (3, 2, 1, 0)
    for bad in ("1,2,3", "1,1,2,3", "0,1,2,3", "1,2,3,17", "a,b,c,d"):
        with pytest.raises(ValueError):
            M.parse_channel_map(bad, 4, 16)


def test_line_budget_921600_fits_115200_does_not():
    ok = M.line_budget(250, 10, 25, baud=921600)
    assert ok.utilization < 0.3
    assert M.line_budget(250, 10, 25, baud=115200).utilization > 1.0  # 250 x 77 B > 11520 B/s
    assert M.line_budget(1000, 10, 25, baud=None).utilization == 0.0  # UDP: no line limit
