"""PX4 HITL backend against a flight-controller emulator over a real pty pair (921600 baud) and UDP.

The emulator behaves like PX4 with SYS_HITL = 1: it reads HIL_SENSOR / HIL_GPS / DISTANCE_SENSOR and
streams HIL_ACTUATOR_CONTROLS on its own clock (every 4 ms), armed, ``flags`` = bitmask of the motor
outputs (HIL_ACT_FUNC1..4 = Motor1..4), never the lockstep flag.
"""

from __future__ import annotations

import os
import pty
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from quadlink.hil import messages as M
from quadlink.hil.px4_hitl import Px4HitlBackend
from quadlink.link import LineRateError
from sitl.airframe import load_airframe

RUN_S = 1.5


def climb_controls(af, factor=1.4):
    us = float(af.motor.inverse_us(factor * af.hover_thrust_per_rotor_n))
    return [(us - af.motor.pwm_min_us) / (af.motor.pwm_max_us - af.motor.pwm_min_us)] * 4 + [0.0] * 12


class FcEmulator:
    """Reads the bridge's stream from ``read()`` bytes, answers with HIL_ACTUATOR_CONTROLS via ``write``."""

    def __init__(self, af, read, write):
        self.af, self.read, self.write = af, read, write
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.got: dict[str, list] = {}
        self.sensor_wall: list[float] = []

    def run(self, duration_s: float):
        controls = climb_controls(self.af)
        t_end = time.monotonic() + duration_s
        next_act = time.monotonic()
        next_hb = 0.0
        while time.monotonic() < t_end:
            now = time.monotonic()
            if now >= next_hb:
                self.write(self.mav.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                    mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_HIL_ENABLED, 0, 4).pack(self.mav))
                next_hb = now + 1.0
            if now >= next_act:
                msg = self.mav.hil_actuator_controls_encode(int(now * 1e6), controls, 128 | 1, 0b1111)
                self.write(msg.pack(self.mav))
                next_act += 0.004
            data = self.read()
            if data:
                for m in self.parser.parse_buffer(data) or []:
                    self.got.setdefault(m.get_type(), []).append(m)
                    if m.get_type() == "HIL_SENSOR":
                        self.sensor_wall.append(time.monotonic())
            else:
                time.sleep(0.0005)


def run_bridge(be, duration_s):
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("stats", be.serve(duration_s=duration_s)), daemon=True)
    th.start()
    return th, out


def check_session(af, be, emu, stats):
    sensors = emu.got["HIL_SENSOR"]
    # HIL_SENSOR rate achieved (wall clock, measured loosely: a loaded CI machine may lag)
    span = emu.sensor_wall[-1] - emu.sensor_wall[0]
    rate = (len(sensors) - 1) / span
    assert 0.6 * 250 < rate < 1.4 * 250, rate
    assert 0.8 < stats.sim_time_s / stats.wall_time_s < 1.2  # the plant is tied to the wall clock
    assert stats.steps == len(sensors) or stats.steps - len(sensors) <= 3  # a few may still be in flight
    assert all(m.fields_updated & (M.ACCEL_BITS | M.GYRO_BITS) == M.ACCEL_BITS | M.GYRO_BITS for m in sensors)
    t_us = np.array([m.time_usec for m in sensors])
    assert np.all(np.diff(t_us) == 4000)
    gps = emu.got["HIL_GPS"]
    assert len(gps) == pytest.approx(stats.sim_time_s * 10, abs=2)
    assert abs(gps[-1].time_usec - time.time() * 1e6) < 30e6  # UNIX epoch µs, not time since boot
    assert gps[-1].fix_type == 3 and abs(gps[-1].lat - 473977420) < 1000
    dist = emu.got["DISTANCE_SENSOR"]
    assert all(d.orientation == 25 for d in dist)
    assert dist[-1].max_distance == round(be.vehicle.sensors["rangefinder"].config.max_range_m * 100)
    h_m = -be.vehicle.plant.truth().state[2]
    valid = [d for d in dist if d.current_distance != 65535]
    assert valid and abs(valid[-1].current_distance / 100.0 - h_m) < 0.5  # cm, close to the true height
    # the flight controller's motor outputs fly the plant: armed, 1.4 x hover -> climbing
    assert h_m > 0.2 and be.vehicle.plant.truth().vel_ned_m_s[2] < -0.2
    assert stats.armed_time_s > 0.5 and stats.extra["motor_output_mask"] == 0b1111
    assert stats.extra["fc_hil_enabled"] is True
    assert isinstance(stats.late_steps, int) and stats.max_lag_s >= 0.0


def test_hitl_over_pty_at_921600():
    af = load_airframe("quad_x_450")
    master, slave = pty.openpty()
    try:
        os.set_blocking(master, False)
        be = Px4HitlBackend(af, connect=os.ttyname(slave), baud=921600, sensor_rate_hz=250.0)
        assert be.budget.utilization < 0.5

        def read():
            try:
                return os.read(master, 65536)
            except BlockingIOError:
                return b""

        emu = FcEmulator(af, read, lambda b: os.write(master, b))
        th, out = run_bridge(be, RUN_S)
        emu.run(RUN_S + 0.3)
        th.join(timeout=10)
        assert not th.is_alive()
        be.close()
        check_session(af, be, emu, out["stats"])
    finally:
        os.close(master)
        os.close(slave)


def test_hitl_over_udp_with_ground_station_gateway():
    af = load_airframe("quad_x_450")
    fc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fc.bind(("127.0.0.1", 0))
    fc.setblocking(False)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    be = Px4HitlBackend(af, connect=f"udpout:127.0.0.1:{fc.getsockname()[1]}", sensor_rate_hz=250.0,
                        gcs=f"udpout:127.0.0.1:{gcs.getsockname()[1]}")
    peer = {}

    def read():
        try:
            data, peer["addr"] = fc.recvfrom(65536)  # answer where the bridge sends from, as a real FC does
            return data
        except BlockingIOError:
            return b""

    def write(b):
        if "addr" in peer:
            fc.sendto(b, peer["addr"])

    emu = FcEmulator(af, read, write)
    gcs_got = []

    def ground_station():  # QGroundControl's side: hear the board's heartbeat, send it a command
        parser = mavlink.MAVLink(None)
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        t_end = time.monotonic() + RUN_S
        sent = False
        while time.monotonic() < t_end:
            try:
                data, addr = gcs.recvfrom(65536)
            except TimeoutError:
                continue
            gcs_got.extend(parser.parse_buffer(data) or [])
            if not sent and any(m.get_type() == "HEARTBEAT" for m in gcs_got):
                gcs.sendto(mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
                           .pack(mav), addr)
                sent = True

    gs = threading.Thread(target=ground_station, daemon=True)
    gs.start()
    th, out = run_bridge(be, RUN_S)
    emu.run(RUN_S + 0.3)
    th.join(timeout=10)
    gs.join(timeout=10)
    be.close()
    fc.close()
    gcs.close()
    assert not th.is_alive()
    check_session(af, be, emu, out["stats"])
    hb = [m for m in gcs_got if m.get_type() == "HEARTBEAT"]
    assert hb and hb[0].autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb[0].get_srcSystem() == 1  # unchanged
    assert [m.command for m in emu.got.get("COMMAND_LONG", [])] == [mavlink.MAV_CMD_REQUEST_MESSAGE]
    assert out["stats"].extra["gcs_forwarded_up"] == 1


def test_hitl_refuses_what_the_line_cannot_carry():
    af = load_airframe("quad_x_450")
    with pytest.raises(LineRateError, match="baud"):
        Px4HitlBackend(af, connect="/dev/quadlink-no-such-port", baud=115200, sensor_rate_hz=250.0)
    with pytest.raises(LineRateError):  # 1200 x 77 B > 92160 B/s
        Px4HitlBackend(af, connect="/dev/quadlink-no-such-port", baud=921600, sensor_rate_hz=1200.0)


def test_hitl_nan_actuator_dropped_over_udp():
    af = load_airframe("quad_x_450")
    fc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fc.bind(("127.0.0.1", 0))
    be = Px4HitlBackend(af, connect=f"udpout:127.0.0.1:{fc.getsockname()[1]}")
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    th, out = run_bridge(be, 0.3)
    fc.settimeout(5.0)
    _, addr = fc.recvfrom(65536)  # the bridge's first frame tells us where it is
    fc.sendto(mav.hil_actuator_controls_encode(1, [float("nan")] * 16, 129, 15).pack(mav), addr)
    fc.sendto(b"\x00garbage\x01" * 4, addr)
    fc.sendto(mav.heartbeat_encode(2, 12, 0, 0, 0).pack(mav)[:12], addr)  # a frame cut short
    th.join(timeout=10)
    be.close()
    fc.close()
    st = out["stats"]
    assert st.extra["bad_actuator_msgs"] == 1 and st.steps > 0
    assert st.extra["link"]["truncated"] == 1 and st.extra["link"]["bad_prefix_bytes"] > 0
    assert st.bad_frames == 2  # the NaN message and the truncated frame
    assert np.all(be.vehicle.cmd_us == af.motor.pwm_min_us)
