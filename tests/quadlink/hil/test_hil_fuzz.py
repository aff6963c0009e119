"""≥ 100k frames of mixed valid / corrupted / random input at each HIL bridge's listening socket.

The bridges count and drop what they cannot use, keep stepping on what they can, and still answer a
valid peer afterwards. Real sockets on 127.0.0.1 (TCP for PX4 SITL, UDP for ArduPilot JSON).
"""

from __future__ import annotations

import os
import random
import socket
import struct
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as M

from quadlink.hil.ardupilot_json import MAGIC_16, MAGIC_32, ArduPilotJsonBackend
from quadlink.hil.px4_sitl import Px4SitlBackend
from quadlink.link.fuzz import fuzz_datagrams
from sitl.airframe import load_airframe

N = int(os.environ.get("QUADLINK_FUZZ_FRAMES", "100000"))


def _drain(sock: socket.socket, stop: threading.Event, got: list) -> None:
    sock.settimeout(0.05)
    while not stop.is_set():
        try:
            data = sock.recv(1 << 16)
        except (TimeoutError, BlockingIOError):
            continue
        except OSError:
            return
        if not data:
            return
        got.append(data)


@pytest.mark.slow
def test_px4_sitl_bridge_survives_fuzz_stream():
    af = load_airframe()
    be = Px4SitlBackend(af, connect="tcpin:127.0.0.1:0", realtime_factor=0.0)
    stop = threading.Event()
    th = threading.Thread(target=be.serve, kwargs={"idle_timeout_s": 120.0, "stop": stop}, daemon=True)
    th.start()
    cli = socket.create_connection(be.address, timeout=120.0)
    got: list[bytes] = []
    rx_stop = threading.Event()
    rx = threading.Thread(target=_drain, args=(cli, rx_stop, got), daemon=True)
    rx.start()
    gen = M.MAVLink(None, srcSystem=1, srcComponent=1)
    nan = float("nan")

    def valid(i):
        k = i % 25
        if k == 0:  # a lockstep tick (some with NaN/inf controls)
            c = [0.0] * 16
            if i % 100 == 0:
                c[0], c[1] = nan, float("inf")
            return gen.hil_actuator_controls_encode(i, c, 128 | 1, 1)
        if k == 1:
            return gen.command_long_encode(0, 0, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                           M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, nan, 0, 0, 0, 0, 0)
        return gen.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 4)

    try:
        cli.sendall(bytes(gen.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 4).pack(gen)))
        # on a TCP stream every garbage byte costs pymavlink's pure-Python resync a step, so the stream
        # carries one in ten of the generator's random-byte datagrams (the UDP tests carry them all)
        dgrams = [(k, d) for j, (k, d) in enumerate(fuzz_datagrams(gen, int(N * 1.1), valid, seed=3))
                  if k != "random" or j % 10 == 0][:N]
        frames = sum(3 if k == "multi" else 1 for k, _ in dgrams)
        assert frames >= 100_000 or N < 100_000
        blob = b"".join(d for _, d in dgrams)
        for i in range(0, len(blob), 1 << 15):
            cli.sendall(blob[i:i + (1 << 15)])
        # the bridge keeps its loop: a clean lockstep tick afterwards still steps the plant
        deadline = time.monotonic() + 90.0
        while be.link.stats.bytes_received < len(blob) and time.monotonic() < deadline:
            time.sleep(0.05)
        steps = be.stats.steps
        for j in range(5):
            c = [0.0] * 16
            cli.sendall(bytes(gen.hil_actuator_controls_encode(10_000_000 + j, c, 128 | 1, 1).pack(gen)))
        deadline = time.monotonic() + 30.0
        while be.stats.steps < steps + 5 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert th.is_alive()
        assert be.stats.steps >= steps + 5
        ls = be.link.stats
        assert ls.bad_crc + ls.bad_frames + ls.unknown_msgs > 1000  # damaged input was counted, not used
        assert be.stats.extra.get("bad_actuator_msgs", 0) > 0  # NaN controls dropped, tick honoured
        assert got  # it kept talking
    finally:
        stop.set()
        rx_stop.set()
        th.join(timeout=10)
        cli.close()
        rx.join(timeout=2)
        be.close()
    assert not th.is_alive()


def _servo(rng: random.Random, frame: int) -> tuple[str, bytes]:
    kind = rng.choices(("valid16", "valid32", "magic", "truncated", "random", "rate0", "long"),
                       (4, 1, 20, 20, 35, 10, 10))[0]
    pwm = [rng.randint(900, 2100) for _ in range(32)]
    if kind == "valid16":
        return kind, struct.pack("<HHI16H", MAGIC_16, 400, frame, *pwm[:16])
    if kind == "valid32":
        return kind, struct.pack("<HHI32H", MAGIC_32, 400, frame, *pwm)
    if kind == "magic":
        return kind, struct.pack("<HHI16H", rng.randint(0, 65535) | 1, 400, frame, *pwm[:16])
    if kind == "truncated":
        full = struct.pack("<HHI16H", MAGIC_16, 400, frame, *pwm[:16])
        return kind, full[: rng.randint(0, len(full) - 1)]
    if kind == "rate0":
        return kind, struct.pack("<HHI16H", MAGIC_16, 0, frame, *pwm[:16])
    if kind == "long":
        return kind, struct.pack("<HHI16H", MAGIC_16, 400, frame, *pwm[:16]) + bytes(rng.randint(1, 64))
    return kind, rng.randbytes(rng.randint(1, 120))


@pytest.mark.slow
def test_ardupilot_json_bridge_survives_fuzz_datagrams():
    af = load_airframe()
    be = ArduPilotJsonBackend(af, host="127.0.0.1", port=0)
    stop = threading.Event()
    th = threading.Thread(target=be.serve, kwargs={"idle_timeout_s": 30.0, "stop": stop}, daemon=True)
    th.start()
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    got: list[bytes] = []
    rx_stop = threading.Event()
    rx = threading.Thread(target=_drain, args=(cli, rx_stop, got), daemon=True)
    rng = random.Random(7)
    kinds: dict[str, int] = {}
    try:
        cli.sendto(struct.pack("<HHI16H", MAGIC_16, 400, 0, *([1000] * 16)), be.address)
        rx.start()
        for j in range(N):
            kind, data = _servo(rng, j + 1)
            kinds[kind] = kinds.get(kind, 0) + 1
            cli.sendto(data, be.address)
            if j % 500 == 499:  # let the bridge keep up so the kernel drops nothing
                seen = 1 + j + 1
                deadline = time.monotonic() + 5.0
                while be.stats.frames_in + be.stats.bad_frames < seen and time.monotonic() < deadline:
                    time.sleep(0.002)
        deadline = time.monotonic() + 20.0
        while be.stats.frames_in + be.stats.bad_frames < N + 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        st = be.stats
        assert th.is_alive()
        assert st.frames_in + st.bad_frames == N + 1
        # only intact packets of either format step the plant; everything else is a counted bad frame
        assert st.frames_in >= 1 + kinds["valid16"] + kinds["valid32"]
        assert st.bad_frames >= kinds["random"] // 2 and st.bad_frames >= kinds["truncated"]
        # still answers a valid peer afterwards
        before = len(got)
        cli.sendto(struct.pack("<HHI16H", MAGIC_16, 400, N + 10, *([1000] * 16)), be.address)
        deadline = time.monotonic() + 10.0
        while len(got) == before and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(got) > before and got[-1].startswith(b"\n{")
    finally:
        stop.set()
        rx_stop.set()
        th.join(timeout=10)
        cli.close()
        be.close()
    assert not th.is_alive()
