"""MAVLink runs (vehicle, offboard, hil) write an MCAP log of every frame unless --no-log."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

from pymavlink.dialects.v20 import common as M

from quadlink.log.reader import read_log


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_vehicle_run_logs_raw_and_decoded_frames(tmp_path):
    port = _free_udp_port()
    log = tmp_path / "vehicle.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "quadlink.cli.main", "vehicle", "--connect", f"udpin:127.0.0.1:{port}",
         "--duration", "4", "--no-tui", "--log", str(log)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )
    try:
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        hb = bytes(mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4).pack(mav))
        end = time.monotonic() + 30.0  # until the vehicle's 4 s are over (its start-up takes 1-4 s)
        n = 0
        while time.monotonic() < end and proc.poll() is None:
            gcs.sendto(hb, ("127.0.0.1", port))
            n += 1
            if n % 10 == 0:
                gcs.sendto(b"\xfd\x09garbage-that-is-no-frame", ("127.0.0.1", port))
            time.sleep(0.2)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err.decode()
    topics: dict[str, int] = {}
    for topic, _t, _obj in read_log(log):
        topics[topic] = topics.get(topic, 0) + 1
    inbound = [t for t in topics if t.startswith("/mavlink/") and t.endswith("/in")]
    outbound = [t for t in topics if t.startswith("/mavlink/") and t.endswith("/out")]
    assert inbound and outbound, topics
    assert any(t.endswith("/decoded/HEARTBEAT") for t in topics)  # what the GCS sent, decoded
    assert any(t.endswith("/decoded_out/HEARTBEAT") for t in topics)  # the vehicle's own heartbeats


def test_no_log_writes_nothing(tmp_path):
    port = _free_udp_port()
    r = subprocess.run(
        [sys.executable, "-m", "quadlink.cli.main", "vehicle", "--connect", f"udpin:127.0.0.1:{port}",
         "--duration", "0.5", "--no-tui", "--no-log"],
        cwd=tmp_path, capture_output=True, timeout=60,
    )
    assert r.returncode == 0, r.stderr.decode()
    assert not (tmp_path / "runs").exists()
