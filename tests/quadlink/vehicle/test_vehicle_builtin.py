"""The built-in vehicle over real UDP sockets, with a controllable clock for the timing rules."""

import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from quadlink.link import convert, open_link, px4
from quadlink.link.params import decode_param_value, encode_param_value
from quadlink.vehicle import BuiltinVehicle
from sitl.samples import ImuSample, RangeSample


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture
def rig():
    clock = Clock()
    vl = open_link("udpin:127.0.0.1:0")
    v = BuiltinVehicle(vl, clock=clock)
    g = open_link(f"udpout:127.0.0.1:{vl.local_address[1]}", source_system=255, source_component=190)
    yield v, g, clock
    vl.close()
    g.close()


def pump(v, g, rounds=5):
    """Let the vehicle read and answer; return what the GCS got."""
    out = []
    for _ in range(rounds):
        v.step(timeout_s=0.02)
        out += g.recv(0.01)
    return out


def cmd(g, command, *p, target=(1, 1)):
    p = list(p) + [0.0] * (7 - len(p))
    g.send(g.mav.command_long_encode(*target, command, 0, *p))


def acks(msgs, command=None):
    return [m.result for m in msgs if m.get_type() == "COMMAND_ACK" and (command is None or m.command == command)]


def feed_imu(g, n=1, t0=0.0):
    for i in range(n):
        imu = ImuSample(t0 + 0.004 * i, np.zeros(3), np.array([0.0, 0.0, -9.80665]))
        g.send(convert.hil_sensor_from_samples(g.mav, imu))


def arm_offboard(v, g, clock):
    feed_imu(g, 3)
    pump(v, g)
    g.send(convert.set_actuator_control_target(g.mav, 0, [0, 0, 0, 0], 1))
    cmd(g, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.MAIN_OFFBOARD)
    cmd(g, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    out = pump(v, g)
    assert acks(out) == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED]
    assert v.armed and v.offboard


def test_heartbeat_identifies_as_px4_quad(rig):
    v, g, clock = rig
    g.heartbeat()  # a udpin vehicle answers the last peer it heard
    out = pump(v, g)
    hb = [m for m in out if m.get_type() == "HEARTBEAT"][0]
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert px4.main_mode_of(hb.custom_mode) == px4.MAIN_MANUAL
    assert g.vehicles[1].autopilot == M.MAV_AUTOPILOT_PX4


def test_arming_needs_sensors_unless_forced(rig):
    v, g, clock = rig
    cmd(g, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    out = pump(v, g)
    assert acks(out) == [M.MAV_RESULT_DENIED] and not v.armed
    assert any(m.get_type() == "STATUSTEXT" and b"Arming denied" in m.text.encode() for m in out)
    cmd(g, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
    assert acks(pump(v, g)) == [M.MAV_RESULT_ACCEPTED] and v.armed
    cmd(g, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert acks(pump(v, g)) == [M.MAV_RESULT_ACCEPTED] and not v.armed
    feed_imu(g, 2)
    cmd(g, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    out = pump(v, g)
    assert acks(out) == [M.MAV_RESULT_ACCEPTED] and v.armed
    clock.t += 1.1
    hb = [m for m in pump(v, g) if m.get_type() == "HEARTBEAT"][-1]
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_offboard_gates_targets(rig):
    v, g, clock = rig
    feed_imu(g, 2)
    cmd(g, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 99)
    assert acks(pump(v, g)) == [M.MAV_RESULT_DENIED] and not v.offboard  # no such PX4 main mode
    g.send(convert.set_actuator_control_target(g.mav, 0, [0.7] * 4, 1))  # disarmed, not offboard: rejected
    pump(v, g)
    assert v.counters["targets_rejected"] == 1 and np.all(v.motors == 0)
    cmd(g, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.MAIN_OFFBOARD)
    assert acks(pump(v, g)) == [M.MAV_RESULT_ACCEPTED] and v.offboard
    g.send(convert.set_actuator_control_target(g.mav, 0, [0.7] * 4, 1))  # offboard but disarmed: rejected
    pump(v, g)
    assert v.counters["targets_rejected"] == 2
    cmd(g, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    pump(v, g)
    g.send(convert.set_actuator_control_target(g.mav, 0, [0.1, 0.2, 0.3, 0.4], 1))
    pump(v, g)
    assert v.counters["targets_accepted"] == 1 and v.motors == pytest.approx([0.1, 0.2, 0.3, 0.4])
    feed_imu(g, 1, t0=1.0)
    out = pump(v, g)
    hac = [m for m in out if m.get_type() == "HIL_ACTUATOR_CONTROLS"][-1]
    assert hac.controls[:4] == pytest.approx([0.1, 0.2, 0.3, 0.4])
    assert hac.mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hac.flags & M.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
    # leaving offboard: motors idle, targets rejected again
    cmd(g, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.MAIN_STABILIZED)
    pump(v, g)
    g.send(convert.set_actuator_control_target(g.mav, 0, [0.9] * 4, 1))
    pump(v, g)
    assert np.all(v.motors == 0) and v.counters["targets_rejected"] == 3


def test_failsafe_after_half_a_second(rig):
    v, g, clock = rig
    arm_offboard(v, g, clock)
    g.send(convert.set_actuator_control_target(g.mav, 0, [0.5] * 4, 1))
    pump(v, g)
    assert v.motors == pytest.approx([0.5] * 4)
    clock.t += 0.45
    pump(v, g)
    assert not v.failsafe and v.motors == pytest.approx([0.5] * 4)
    clock.t += 0.1
    out = pump(v, g)
    assert v.failsafe and np.all(v.motors == 0) and v.armed
    assert any(m.get_type() == "STATUSTEXT" and "Offboard lost" in m.text for m in out)
    assert [e[1] for e in v.events][-1] == "offboard_lost"
    g.send(convert.set_actuator_control_target(g.mav, 0, [0.3] * 4, 1))
    pump(v, g)
    assert not v.failsafe and v.motors == pytest.approx([0.3] * 4)
    assert v.events[-1][1] == "offboard_regained"


def test_failsafe_timeout_follows_param(rig):
    v, g, clock = rig
    g.send(g.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 2.0, M.MAV_PARAM_TYPE_REAL32))
    pump(v, g)
    arm_offboard(v, g, clock)
    clock.t += 1.0
    pump(v, g)
    assert not v.failsafe
    clock.t += 1.1
    pump(v, g)
    assert v.failsafe


def test_wrong_target_ignored(rig):
    v, g, clock = rig
    cmd(g, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196, target=(7, 1))
    cmd(g, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196, target=(1, 99))
    g.send(convert.set_actuator_control_target(g.mav, 0, [0.5] * 4, 3))
    out = pump(v, g)
    assert acks(out) == [] and not v.armed and v.counters["wrong_target"] == 3
    cmd(g, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196, target=(0, 0))  # broadcast is for everyone
    assert acks(pump(v, g)) == [M.MAV_RESULT_ACCEPTED]


def test_message_interval_and_request_message(rig):
    v, g, clock = rig
    cmd(g, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIGHRES_IMU, 4000)
    cmd(g, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_DISTANCE_SENSOR, 50000)
    cmd(g, M.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 1000)
    out = pump(v, g)
    assert acks(out) == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_UNSUPPORTED]
    assert v.intervals[M.MAVLINK_MSG_ID_HIGHRES_IMU] == pytest.approx(0.004)
    got = []
    for i in range(20):  # 250 Hz sensor clock: every sample is published once
        clock.t += 0.004
        feed_imu(g, 1, t0=i * 0.004)
        g.send(convert.distance_sensor_from_range(g.mav, RangeSample(i * 0.004, 1.5, True)))
        got += pump(v, g, rounds=2)
    imu = [m for m in got if m.get_type() == "HIGHRES_IMU"]
    rng = [m for m in got if m.get_type() == "DISTANCE_SENSOR"]
    assert len(imu) == 20
    assert 1 <= len(rng) <= 3  # 20 Hz over 80 ms
    assert rng[0].current_distance == 150
    cmd(g, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIGHRES_IMU, -1)
    pump(v, g)
    clock.t += 0.004
    feed_imu(g, 1, t0=1.0)
    assert not [m for m in pump(v, g) if m.get_type() == "HIGHRES_IMU"]
    cmd(g, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    out = pump(v, g)
    av = [m for m in out if m.get_type() == "AUTOPILOT_VERSION"][0]
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert acks(out, M.MAV_CMD_REQUEST_MESSAGE) == [M.MAV_RESULT_ACCEPTED]
    cmd(g, 31999)  # unknown command
    assert acks(pump(v, g)) == [M.MAV_RESULT_UNSUPPORTED]


def test_attitude_from_sensors(rig):
    v, g, clock = rig
    roll = 0.3
    f = 9.80665 * np.array([0.0, -np.sin(roll), -np.cos(roll)])
    for i in range(50):
        g.send(convert.hil_sensor_from_samples(g.mav, ImuSample(i * 0.004, np.zeros(3), f)))
    clock.t += 0.1
    out = pump(v, g)
    att = [m for m in out if m.get_type() == "ATTITUDE"][-1]
    assert att.roll == pytest.approx(roll, abs=1e-3) and att.pitch == pytest.approx(0, abs=1e-3)
    assert v.counters["hil_sensor"] == 50 and v.counters["actuator_controls_sent"] == 50


def test_param_protocol(rig):
    v, g, clock = rig
    g.send(g.mav.param_request_list_encode(1, 1))
    out = pump(v, g)
    vals = {m.param_id: m for m in out if m.get_type() == "PARAM_VALUE"}
    assert len(vals) == len(v.params) and {"SYS_HITL", "MAV_SYS_ID", "COM_OF_LOSS_T", "PWM_MAIN_MIN",
                                           "PWM_MAIN_MAX", "HIL_ACT_FUNC4"} <= set(vals)
    p = vals["PWM_MAIN_MIN"]
    assert decode_param_value(p.param_value, p.param_type) == 1000 and p.param_count == len(v.params)
    g.send(g.mav.param_set_encode(1, 1, b"PWM_MAIN_MIN", encode_param_value(1100, M.MAV_PARAM_TYPE_INT32),
                                  M.MAV_PARAM_TYPE_INT32))
    echo = [m for m in pump(v, g) if m.get_type() == "PARAM_VALUE"]
    assert len(echo) == 1 and decode_param_value(echo[0].param_value, echo[0].param_type) == 1100
    g.send(g.mav.param_request_read_encode(1, 1, b"PWM_MAIN_MIN", -1))
    g.send(g.mav.param_request_read_encode(1, 1, b"", 0))
    got = [m for m in pump(v, g) if m.get_type() == "PARAM_VALUE"]
    assert [m.param_id for m in got] == ["PWM_MAIN_MIN", v.params.at(0).name]
    g.send(g.mav.param_set_encode(1, 1, b"NO_SUCH", 1.0, M.MAV_PARAM_TYPE_REAL32))
    g.send(g.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", float("nan"), M.MAV_PARAM_TYPE_REAL32))
    out = pump(v, g)
    assert v.counters["param_unknown"] == 1 and v.counters["non_finite"] == 1
    assert v.params.value("COM_OF_LOSS_T") == 0.5


def test_two_links_bridge_and_gcs():
    sim = open_link("udpin:127.0.0.1:0")
    gcs = open_link("udpin:127.0.0.1:0")
    v = BuiltinVehicle([gcs], sim_link=sim)
    bridge = open_link(f"udpout:127.0.0.1:{sim.local_address[1]}", source_system=1, source_component=51)
    gc = open_link(f"udpout:127.0.0.1:{gcs.local_address[1]}")
    try:
        gc.heartbeat()
        feed_imu(bridge, 3)
        cmd(gc, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIGHRES_IMU, 1000)
        deadline = time.monotonic() + 1
        b_got, g_got = [], []
        while time.monotonic() < deadline and (not b_got or not g_got):
            v.step(timeout_s=0.01)
            b_got += bridge.recv(0.0)
            g_got += gc.recv(0.0)
        feed_imu(bridge, 1, t0=0.5)
        for _ in range(5):
            v.step(timeout_s=0.01)
            b_got += bridge.recv(0.01)
            g_got += gc.recv(0.01)
        assert any(m.get_type() == "HIL_ACTUATOR_CONTROLS" for m in b_got)
        assert not any(m.get_type() == "HIL_ACTUATOR_CONTROLS" for m in g_got)
        assert any(m.get_type() == "HIGHRES_IMU" for m in g_got)
        assert not any(m.get_type() == "HIGHRES_IMU" for m in b_got)
    finally:
        for ln in (sim, gcs, bridge, gc):
            ln.close()
