"""PX4 SITL backend against a peer emulator that behaves like PX4's ``simulator_mavlink``.

The emulator connects as a TCP client to the bridge (PX4 is the client, the simulator listens), sends
HEARTBEAT and SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION, 5000 µs) as PX4 does on connect, and then
answers every HIL_SENSOR with one HIL_ACTUATOR_CONTROLS carrying the lockstep flag.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from quadlink.hil import messages as M
from quadlink.hil.px4_sitl import Px4SitlBackend
from quadlink.link import open_link
from sitl.airframe import load_airframe

PERIOD_US = 4000


class Px4Emulator:
    """PX4 SITL's side of the simulator protocol, over a real TCP connection."""

    def __init__(self, port: int):
        self.link = open_link(f"tcp:127.0.0.1:{port}", source_system=1, source_component=1, name="px4-emu")
        self.sensors: list = []
        self.by_type: dict[str, list] = {}
        self.actuators_sent = 0

    def hello(self):
        self.link.send(self.link.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0))
        self.link.send(self.link.mav.command_long_encode(
            0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 5000,
            0, 0, 0, 0, 0))

    def pump(self, timeout_s: float) -> list:
        got = self.link.recv(timeout_s)
        for m in got:
            self.by_type.setdefault(m.get_type(), []).append(m)
            if m.get_type() == "HIL_SENSOR":
                self.sensors.append(m)
        return got

    def pump_until(self, cond, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                return False
            self.pump(0.05)
        return True

    def actuate(self, time_usec: int, controls, armed=True, lockstep=True):
        c = list(controls) + [0.0] * (16 - len(controls))
        self.link.send(self.link.mav.hil_actuator_controls_encode(
            time_usec, c, (128 if armed else 0) | 1, 1 if lockstep else 0))
        self.actuators_sent += 1

    def close(self):
        self.link.close()


@pytest.fixture
def sitl():
    af = load_airframe("quad_x_450")
    be = Px4SitlBackend(af, connect="tcpin:127.0.0.1:0", sensor_rate_hz=250.0, realtime_factor=0.0)
    stop = threading.Event()
    result = {}
    th = threading.Thread(target=lambda: result.setdefault("stats", be.serve(idle_timeout_s=20.0, stop=stop)),
                          daemon=True)
    th.start()
    emu = Px4Emulator(be.address[1])
    yield af, be, emu, stop, th, result
    stop.set()
    th.join(timeout=5)
    emu.close()
    be.close()
    assert not th.is_alive()


def hover_controls(af, factor):
    us = float(af.motor.inverse_us(factor * af.hover_thrust_per_rotor_n))
    c = (us - af.motor.pwm_min_us) / (af.motor.pwm_max_us - af.motor.pwm_min_us)
    return [c] * 4


def test_px4_sitl_lockstep_session(sitl):
    af, be, emu, stop, th, result = sitl
    emu.hello()
    # PX4 boots on free-running HIL_SENSOR before its mixer publishes anything
    deadline = time.monotonic() + 15.0
    while len(emu.sensors) < 3 and time.monotonic() < deadline:
        emu.pump(0.1)
    assert len(emu.sensors) >= 3
    assert "HEARTBEAT" in emu.by_type  # the simulator answered PX4's heartbeat
    assert not be.lockstep

    # lockstep: one HIL_ACTUATOR_CONTROLS per HIL_SENSOR, armed, 1.3 x hover thrust -> climbs
    climb = hover_controls(af, 1.3)
    n_ticks = 300
    emu.actuate(emu.sensors[-1].time_usec, climb)
    while emu.actuators_sent < n_ticks and time.monotonic() < deadline + 30.0:
        before = len(emu.sensors)
        emu.pump(1.0)
        for m in emu.sensors[before:]:
            if emu.actuators_sent < n_ticks:
                emu.actuate(m.time_usec, climb)
    lock_from_us = round(be.stats.extra["lockstep_from_s"] * 1e6)
    n_lock = lambda: sum(1 for m in emu.sensors if m.time_usec > lock_from_us)  # noqa: E731
    # exactly one HIL_SENSOR per actuator message, none without one
    assert emu.pump_until(lambda: n_lock() >= emu.actuators_sent, 5.0)
    assert n_lock() == emu.actuators_sent >= n_ticks
    lock = [m for m in emu.sensors if m.time_usec > lock_from_us]
    emu.pump_until(lambda: False, 0.3)  # silence from the "PX4" side: the plant must not move on
    assert n_lock() == emu.actuators_sent

    t = np.array([m.time_usec for m in emu.sensors], dtype=np.int64)
    assert np.all(np.diff(t) > 0) and t[0] <= 10 * PERIOD_US  # PX4's clock: strictly increasing from ~0
    assert np.all(np.diff(t) == PERIOD_US)  # exactly one period per step (free-run and lockstep)
    for m in emu.sensors:
        assert m.id == 0
        assert m.fields_updated & (M.ACCEL_BITS | M.GYRO_BITS) == M.ACCEL_BITS | M.GYRO_BITS
        for g in (M.MAG_BITS, M.BARO_BITS):
            assert m.fields_updated & g in (0, g)  # a group is all or nothing
    n_mag = sum(1 for m in lock if m.fields_updated & M.MAG_BITS)
    assert 0.15 < n_mag / len(lock) < 0.25  # 50 Hz magnetometer in a 250 Hz stream

    sim_s = (t[-1] - t[0]) * 1e-6
    n_state = len(emu.by_type.get("HIL_STATE_QUATERNION", []))
    assert n_state == pytest.approx(sim_s * 200, rel=0.1)  # the 5000 µs PX4 asked for
    gps = emu.by_type["HIL_GPS"]
    assert len(gps) == pytest.approx(sim_s * 10, abs=2)
    assert abs(gps[-1].time_usec - time.time() * 1e6) < 60e6  # UNIX µs
    acks = emu.by_type.get("COMMAND_ACK", [])
    assert acks and acks[0].result == mavlink.MAV_RESULT_ACCEPTED

    truth = be.vehicle.plant.truth()
    assert truth.state[2] < -0.3  # lifted off: up is negative down
    assert be.stats.armed_time_s == pytest.approx(emu.actuators_sent * PERIOD_US * 1e-6, rel=0.02)


def test_px4_sitl_bad_input_keeps_running(sitl):
    af, be, emu, stop, th, result = sitl
    emu.hello()
    deadline = time.monotonic() + 15.0
    while not emu.sensors and time.monotonic() < deadline:
        emu.pump(0.1)
    assert emu.sensors
    emu.actuate(emu.sensors[-1].time_usec, [0.0] * 4, armed=False)
    n0 = len(emu.sensors)
    assert emu.pump_until(lambda: be.lockstep and len(emu.sensors) > n0, 5.0)
    n0 = len(emu.sensors)
    emu.link.transport.write(b"garbage that is not a frame\x00\x01" * 3)  # raw junk between frames
    bad = bytearray(emu.link.mav.heartbeat_encode(6, 8, 0, 0, 0).pack(emu.link.mav))
    bad[-1] ^= 0xFF  # a whole frame with a wrong CRC
    emu.link.transport.write(bytes(bad))
    emu.actuate(emu.sensors[-1].time_usec, [0.5, math.nan, 0.5, 0.5])  # NaN control: dropped, tick kept
    assert emu.pump_until(lambda: len(emu.sensors) > n0, 5.0)  # lockstep went on
    n1 = len(emu.sensors)
    emu.actuate(emu.sensors[-1].time_usec, [0.0] * 4, armed=False)
    assert emu.pump_until(lambda: len(emu.sensors) > n1, 5.0)
    stop.set()
    th.join(timeout=5)
    st = result["stats"]
    assert st.extra["bad_actuator_msgs"] == 1
    assert st.extra["link"]["bad_crc"] == 1 and st.extra["link"]["bad_prefix_bytes"] > 0
    assert st.bad_frames == 2  # the NaN message and the bad-CRC frame
    assert np.all(be.vehicle.cmd_us == af.motor.pwm_min_us)  # the NaN command never reached the plant


def test_px4_restart_resets_plant_and_clock(sitl):
    af, be, emu, stop, th, result = sitl
    emu.hello()
    assert emu.pump_until(lambda: len(emu.sensors) >= 2, 15.0)
    emu.actuate(emu.sensors[-1].time_usec, hover_controls(af, 1.3))
    n0 = len(emu.sensors)
    assert emu.pump_until(lambda: len(emu.sensors) > n0 and be.lockstep, 5.0)
    first_run_end = emu.sensors[-1].time_usec
    emu.close()  # PX4 exits ...
    emu2 = Px4Emulator(be.address[1])  # ... and a new PX4 connects
    try:
        emu2.hello()
        assert emu2.pump_until(lambda: len(emu2.sensors) >= 2, 10.0)
        assert emu2.sensors[0].time_usec == PERIOD_US < first_run_end  # PX4's new clock starts over
        assert be.stats.extra["reconnects"] == 1 and not be.lockstep  # free-runs again until PX4's mixer runs
        assert be.vehicle.resets == 1
    finally:
        emu2.close()
