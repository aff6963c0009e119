"""ArduPilot SITL JSON backend against a peer emulator: a UDP client sending servo packets like SIM_JSON.

The emulator parses replies twice: with ``json.loads`` and the way ArduPilot's ``JSON::parse_sensors``
does (``strstr`` for the key, then ``sscanf("[%f, %f, %f]")`` right after ``"key":``).
"""

from __future__ import annotations

import json
import re
import socket
import struct
import threading

import numpy as np
import pytest

from quadlink.hil.ardupilot_json import MAGIC_16, MAGIC_32, ArduPilotJsonBackend, parse_servo_packet
from sitl.airframe import load_airframe

RATE = 400


def servo16(frame_count, pwm, rate=RATE, magic=MAGIC_16):
    pwm = list(pwm) + [0] * (16 - len(pwm))
    return struct.pack("<HHI16H", magic, rate, frame_count, *pwm)


def servo32(frame_count, pwm, rate=RATE):
    pwm = list(pwm) + [0] * (32 - len(pwm))
    return struct.pack("<HHI32H", MAGIC_32, rate, frame_count, *pwm)


def ardupilot_parse(line: str) -> dict:
    """Mimic SIM_JSON's strstr/sscanf parser: a reply it cannot read fails here too."""
    out = {}
    for section, key, n in (("", "timestamp", 1), ("imu", "gyro", 3), ("imu", "accel_body", 3),
                            ("", "position", 3), ("", "velocity", 3), ("", "quaternion", 4)):
        p = line.find(section) + len(section) + 1 if section else 1
        assert p >= 1
        k = line.find(key, p)
        assert k >= 0, f"missing {key}"
        rest = line[k + len(key) + 2:]
        if n == 1:
            out[key] = float(re.match(r"[-+0-9.eEnaNinf]+", rest).group(0))
        else:
            m = re.match(r"\[" + r",\s*".join([r"([-+0-9.eEnaNinf]+)"] * n) + r"\]", rest)
            assert m, f"sscanf would fail on {key}: {rest[:40]!r}"
            out[key] = [float(x) for x in m.groups()]
    return out


@pytest.fixture
def bridge():
    af = load_airframe("quad_x_450")
    be = ArduPilotJsonBackend(af, host="127.0.0.1", port=0, channel_map=None)
    stop = threading.Event()
    th = threading.Thread(target=be.serve, kwargs={"idle_timeout_s": 20.0, "stop": stop}, daemon=True)
    th.start()
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.settimeout(10.0)  # first packet may wait for the plant's compiled kernels

    def exchange(data: bytes, expect_reply: bool = True):
        cli.sendto(data, be.address)
        if not expect_reply:
            cli.settimeout(0.15)
            with pytest.raises(TimeoutError):
                cli.recv(65536)
            cli.settimeout(10.0)
            return None
        return cli.recv(65536)

    yield af, be, exchange
    stop.set()
    th.join(timeout=5)
    cli.close()
    be.close()
    assert not th.is_alive()


def decode(reply: bytes) -> dict:
    assert reply.startswith(b"\n") and reply.endswith(b"\n") and reply.count(b"\n") == 2
    line = reply.decode().strip()
    obj = json.loads(line)
    assert ardupilot_parse(line)["timestamp"] == pytest.approx(obj["timestamp"])
    return obj


def test_parse_servo_packet_both_formats():
    p = parse_servo_packet(servo16(7, [1100, 1200, 1300, 1400]))
    assert (p.magic, p.frame_rate_hz, p.frame_count, p.pwm_us[:4]) == (MAGIC_16, RATE, 7, (1100, 1200, 1300, 1400))
    p = parse_servo_packet(servo32(9, [1500] * 32))
    assert len(p.pwm_us) == 32 and p.frame_count == 9


def test_lockstep_timestamps_duplicates_missed_and_reset(bridge):
    af, be, exchange = bridge
    idle = [1000] * 4
    times = [decode(exchange(servo16(k, idle)))["timestamp"] for k in range(5)]
    # one plant step of exactly 1/frame_rate per new frame
    assert np.allclose(np.diff(times), 1.0 / RATE, atol=1e-9) and times[0] == pytest.approx(1.0 / RATE)
    first = exchange(servo16(5, idle))
    again = exchange(servo16(5, idle))  # ArduPilot re-sends the same frame: same answer, no step
    assert again == first
    t5 = decode(first)["timestamp"]
    t8 = decode(exchange(servo16(8, idle)))["timestamp"]  # frames 6, 7 missed: still one step
    assert t8 - t5 == pytest.approx(1.0 / RATE, abs=1e-9)
    t_reset = decode(exchange(servo16(0, idle)))["timestamp"]  # SITL restarted: plant back to t = 0
    assert t_reset == pytest.approx(1.0 / RATE, abs=1e-9)
    st = be.stats
    assert st.extra["duplicates"] == 1 and st.extra["missed_frames"] == 2 and st.extra["resets"] == 1
    assert st.steps == 8 and st.frames_in == 9


def test_reply_contents_at_rest(bridge):
    af, be, exchange = bridge
    for k in range(40):
        obj = decode(exchange(servo16(k, [1000] * 4)))
    q = np.array(obj["quaternion"])
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-6)
    assert obj["position"] == pytest.approx([0, 0, 0], abs=1e-6)
    assert obj["imu"]["accel_body"][2] == pytest.approx(-9.8, abs=0.5)  # specific force FRD at rest: -g
    assert "rng_1" in obj


def test_bad_input_counted_and_dropped(bridge):
    af, be, exchange = bridge
    exchange(b"\x00\x01garbage-bytes-here", expect_reply=False)
    exchange(servo16(0, [1000] * 4)[:20], expect_reply=False)  # truncated
    exchange(struct.pack("<HHI16H", 1234, RATE, 0, *([1000] * 16)), expect_reply=False)  # wrong magic
    exchange(servo16(0, [1000] * 4, rate=0), expect_reply=False)  # frame_rate 0: no step size
    assert be.stats.bad_frames == 4 and be.stats.steps == 0
    assert decode(exchange(servo16(0, [1000] * 4)))["timestamp"] == pytest.approx(1.0 / RATE)


def test_32_channels_with_channel_map_lift_off():
    af = load_airframe("quad_x_450")
    be = ArduPilotJsonBackend(af, host="127.0.0.1", port=0, channel_map=(4, 5, 6, 7))  # motors on servos 5-8
    stop = threading.Event()
    th = threading.Thread(target=be.serve, kwargs={"idle_timeout_s": 20.0, "stop": stop}, daemon=True)
    th.start()
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.settimeout(10.0)
    climb_us = int(af.motor.inverse_us(1.3 * af.hover_thrust_per_rotor_n))
    try:
        for k in range(RATE):  # 1 s: channels 1-4 idle, 5-8 at 1.3 x hover thrust
            cli.sendto(servo32(k, [1000] * 4 + [climb_us] * 4), be.address)
            obj = json.loads(cli.recv(65536))
    finally:
        stop.set()
        th.join(timeout=5)
        cli.close()
        be.close()
    assert obj["timestamp"] == pytest.approx(1.0)
    assert obj["position"][2] < -0.3 and obj["velocity"][2] < -0.3  # climbing (NED: up is negative)
    assert be.stats.armed_time_s > 0.9 and be.stats.extra["frame_rate_hz"] == RATE
    assert be.vehicle.physics_hz == pytest.approx(1200.0)  # whole physics steps per 2.5 ms frame
