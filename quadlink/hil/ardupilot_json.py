"""ArduPilot SITL's JSON physics interface: the built-in plant as ArduPilot's simulator (lockstep, UDP).

Protocol (ArduPilot ``libraries/SITL/SIM_JSON.cpp`` and ``libraries/SITL/examples/JSON/readme.md``):

- ArduPilot (``sim_vehicle.py -v ArduCopter --model JSON``) sends one binary servo packet per frame to
  UDP port 9002 of the physics backend: ``<HHI16H`` (magic 18458) or, with SERVO_32_ENABLE = 1,
  ``<HHI32H`` (magic 29569) = magic, frame_rate [Hz], frame_count, pwm [µs].
- The backend answers each packet, to the address it came from, with ONE JSON object preceded and
  terminated by "\\n": ``timestamp`` (physics time [s], absolute), ``imu.gyro`` [rad/s FRD],
  ``imu.accel_body`` [m/s² FRD, specific force], ``position`` [m NED], ``velocity`` [m/s NED],
  ``quaternion`` [w, x, y, z] body->NED; optional ``rng_1`` [m] (NaN = no data, which
  ``AP_RangeFinder_SITL`` reports as NoData).
- ArduPilot's parser is ``strstr`` + ``sscanf("[%f, %f, %f]")`` right after ``"key":`` — so the
  reply is written with no space after the colon and ", " between array items.

Lockstep: one plant step of 1/frame_rate per new frame; ArduPilot advances its clock by the
difference of our timestamps. frame_count semantics (readme): it increments per frame; the same count
again is a re-send (ArduPilot got no reply) -> we re-send the last reply without stepping; a count
lower than the last means SITL restarted -> the plant is reset to t = 0; a jump forward counts the
missed frames and steps one period (time stays consistent with what we report).

Motor order: ArduPilot's quad X (``AP_MotorsMatrix::setup_quad_matrix``, MOTOR_FRAME_TYPE_X) is
motor 1 front-right CCW (45°), 2 rear-left CCW (-135°), 3 front-left CW (-45°), 4 rear-right CW
(135°) — the same as PX4's and as quadlink's ``quad_x_450``; with the default SERVOn_FUNCTION =
Motor n, servo channel n drives rotor n. ``channel_map`` (1-based channels, one per airframe rotor)
says otherwise when the vehicle is wired differently. PWM goes to the plant in µs as is, so set
MOT_PWM_MIN/MOT_PWM_MAX to the airframe's ``pwm_min_us``/``pwm_max_us``. ArduPilot sends no armed
flag: "armed" time is time with any motor at or above the spin threshold.
"""

from __future__ import annotations

import json
import math
import socket
import struct
import threading
import time
from dataclasses import dataclass

import numpy as np

from quadlink.hil.bridge import BridgeStats, PeriodSamples, SimVehicle
from quadlink.hil.messages import resolve_channel_map
from sitl.airframe import Airframe
from sitl.samples import RangeSample

MAGIC_16 = 18458
MAGIC_32 = 29569
SERVO_16 = struct.Struct("<HHI16H")
SERVO_32 = struct.Struct("<HHI32H")
DEFAULT_PORT = 9002


class BadServoPacket(ValueError):
    """A datagram that is not an ArduPilot servo packet (size, magic, frame rate)."""


@dataclass(frozen=True)
class ServoPacket:
    magic: int
    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]


def parse_servo_packet(data: bytes) -> ServoPacket:
    """Decode a servo packet; raises BadServoPacket for a wrong size, magic or a zero frame rate."""
    if len(data) < 2:
        raise BadServoPacket(f"{len(data)} bytes: too short for a servo packet")
    (magic,) = struct.unpack_from("<H", data)
    if magic == MAGIC_16:
        fmt = SERVO_16
    elif magic == MAGIC_32:
        fmt = SERVO_32
    else:
        raise BadServoPacket(f"magic {magic}: expected {MAGIC_16} (16 channels) or {MAGIC_32} (32 channels)")
    if len(data) != fmt.size:
        raise BadServoPacket(f"magic {magic}: {len(data)} bytes, expected {fmt.size}")
    fields = fmt.unpack(data)
    if fields[1] == 0:
        raise BadServoPacket("frame_rate 0")
    return ServoPacket(fields[0], fields[1], fields[2], tuple(fields[3:]))


def _vec(v) -> list[float]:
    return [float(x) for x in v]


def json_frame(time_s: float, period: PeriodSamples, *, imu_source: str = "sensors",
               rng: RangeSample | None = None) -> bytes:
    """The reply line: "\\n" + JSON + "\\n", formatted for ArduPilot's sscanf-based parser.

    ``rng`` is the latest rangefinder sample (held between its 25 Hz updates): ``rng_1`` is in every
    line, because ArduPilot reprints its field list whenever the set of received keys changes.
    """
    truth = period.truth
    if imu_source == "sensors" and period.imu is not None and np.all(np.isfinite(period.imu.gyro_frd_rad_s)) \
            and np.all(np.isfinite(period.imu.accel_frd_m_s2)):
        gyro, accel = period.imu.gyro_frd_rad_s, period.imu.accel_frd_m_s2
    else:
        gyro, accel = truth.state[9:12], truth.specific_force_frd_m_s2
    obj = {
        "timestamp": float(time_s),
        "imu": {"gyro": _vec(gyro), "accel_body": _vec(accel)},
        "position": _vec(truth.state[0:3]),
        "velocity": _vec(truth.vel_ned_m_s),
        "quaternion": _vec(truth.quat_wxyz),
    }
    rng = period.range if rng is None else rng
    if rng is not None:
        if rng.valid and math.isfinite(rng.range_m):
            obj["rng_1"] = float(rng.range_m)
        elif rng.status == "out_of_range" and math.isfinite(rng.truth_range_m):
            obj["rng_1"] = float(rng.truth_range_m)  # the driver classifies it as out of range
        else:
            obj["rng_1"] = float("nan")  # NoData
    return ("\n" + json.dumps(obj, separators=(", ", ":")) + "\n").encode()


class ArduPilotJsonBackend:
    """Listen on UDP, answer every servo packet with one JSON state line (lockstep)."""

    name = "ardupilot-json"
    GUESS_FRAME_RATE_HZ = 400

    def __init__(
        self,
        airframe: Airframe,
        *,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        channel_map: tuple[int, ...] | None = None,
        physics_hz: float = 1000.0,
        seed: int = 0,
        sensor_overrides: dict | None = None,
        imu_source: str = "sensors",
    ) -> None:
        if imu_source not in ("sensors", "truth"):
            raise ValueError("imu_source must be 'sensors' or 'truth'")
        self.airframe = airframe
        self.channel_map = resolve_channel_map(channel_map, airframe.n_rotors, 32,
                                               "ArduPilot sends at most 32 channels")
        self._vehicle_args = {"physics_hz": physics_hz, "seed": seed, "sensor_overrides": sensor_overrides}
        # built now (loads the compiled kernels before ArduPilot waits on a reply), rebuilt on the first
        # packet if ArduPilot's frame rate is not the guess
        self.vehicle = SimVehicle(airframe, period_s=1.0 / self.GUESS_FRAME_RATE_HZ,
                                  imu_rate_hz=self.GUESS_FRAME_RATE_HZ, **self._vehicle_args)
        self.frame_rate_hz: int | None = None
        self.imu_source = imu_source
        self.sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise ConnectionError(f"ardupilot-json: cannot bind UDP {host}:{port}: {exc.strerror}") from None
        self.stats = BridgeStats(self.name)
        self.last_frame_count: int | None = None
        self.last_reply: bytes | None = None
        self.peer: tuple | None = None
        self.latest_range: RangeSample | None = None

    @property
    def address(self) -> tuple:
        return self.sock.getsockname()

    def close(self) -> None:
        self.sock.close()

    def _command_from(self, pkt: ServoPacket) -> np.ndarray:
        if max(self.channel_map) >= len(pkt.pwm_us):
            raise BadServoPacket(f"channel map needs channel {max(self.channel_map) + 1}, packet has {len(pkt.pwm_us)}")
        m = self.airframe.motor
        pwm = np.array([pkt.pwm_us[c] for c in self.channel_map], dtype=float)
        return np.where(pwm <= 0, m.pwm_min_us, pwm)  # 0 = output not yet driven

    def handle(self, data: bytes, addr: tuple) -> bytes | None:
        """One datagram in -> the reply to send (None when dropped). Updates the statistics."""
        st = self.stats
        try:
            pkt = parse_servo_packet(data)
            cmd = self._command_from(pkt)
        except BadServoPacket:
            st.bad_frames += 1
            return None
        st.frames_in += 1
        if addr != self.peer:
            if self.peer is not None:
                st.bump("peer_changes")
            self.peer = addr
        last = self.last_frame_count
        if last is not None and pkt.frame_count == last:
            st.bump("duplicates")
            return self.last_reply
        if last is not None and pkt.frame_count < last:
            st.bump("resets")
            self.latest_range = None
            self.vehicle.reset()
        elif last is not None and pkt.frame_count > last + 1:
            st.bump("missed_frames", pkt.frame_count - last - 1)
        self.last_frame_count = pkt.frame_count
        period_s = 1.0 / pkt.frame_rate_hz
        if self.frame_rate_hz is None:
            if pkt.frame_rate_hz != self.GUESS_FRAME_RATE_HZ:
                self.vehicle = SimVehicle(self.airframe, period_s=period_s, imu_rate_hz=pkt.frame_rate_hz,
                                          **self._vehicle_args)
            self.frame_rate_hz = pkt.frame_rate_hz
            st.extra["frame_rate_hz"] = pkt.frame_rate_hz
            st.extra["physics_hz"] = self.vehicle.physics_hz
        elif pkt.frame_rate_hz != self.frame_rate_hz:
            st.bump("frame_rate_changes")
            self.frame_rate_hz = pkt.frame_rate_hz
            self.vehicle.set_imu_rate(pkt.frame_rate_hz)
        self.vehicle.set_command(cmd)
        samples = self.vehicle.step(period_s)
        st.steps += 1
        if self.vehicle.motors_spinning():
            st.armed_time_s += period_s
        st.sim_time_s = self.vehicle.time_s
        if samples.range is not None:
            self.latest_range = samples.range
        self.last_reply = json_frame(self.vehicle.time_s, samples, imu_source=self.imu_source, rng=self.latest_range)
        return self.last_reply

    def serve(
        self,
        *,
        duration_s: float | None = None,
        max_frames: int | None = None,
        idle_timeout_s: float | None = None,
        connect_timeout_s: float | None = None,
        stop: threading.Event | None = None,
    ) -> BridgeStats:
        """Answer packets until ``duration_s`` of simulated time, ``max_frames`` packets, ``stop``, no first
        packet within ``connect_timeout_s``, or ``idle_timeout_s`` without a packet once ArduPilot is
        there. Returns the statistics."""
        self.sock.settimeout(0.05)
        st = self.stats
        wall0 = time.monotonic()
        last_rx = wall0
        while True:
            if stop is not None and stop.is_set():
                break
            if duration_s is not None and self.vehicle.time_s >= duration_s - 1e-9:
                break
            if max_frames is not None and st.frames_in >= max_frames:
                break
            now = time.monotonic()
            if self.peer is None:
                if connect_timeout_s is not None and now - wall0 > connect_timeout_s:
                    st.bump("connect_timeouts")
                    break
            elif idle_timeout_s is not None and now - last_rx > idle_timeout_s:
                st.bump("idle_timeouts")
                break
            try:
                data, addr = self.sock.recvfrom(2048)
            except (TimeoutError, BlockingIOError, InterruptedError):
                continue
            except OSError:
                st.bump("socket_errors")
                continue
            last_rx = time.monotonic()
            reply = self.handle(data, addr)
            if reply is not None:
                try:
                    self.sock.sendto(reply, addr)
                    st.frames_out += 1
                except OSError:
                    st.bump("send_failed")
        st.wall_time_s = time.monotonic() - wall0
        st.extra["plant_resets"] = self.vehicle.resets
        return st
