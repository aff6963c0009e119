"""``quadlink sim --transport mavlink``: three real processes on 127.0.0.1 (UDP, and a real pty pair),
the lockstep vehicle on real UDP sockets, leftovers, and bad usage."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from quadlink.cli.main import main
from quadlink.link import convert, open_link, px4
from quadlink.sim.mavlink_transport import LockstepVehicle
from sitl.samples import ImuSample

REPO = Path(__file__).resolve().parents[3]
G = 9.80665


def _marked_processes(marker: str) -> list[int]:
    """Pids of live processes (ours) whose environment carries ``marker``."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            env = (d / "environ").read_bytes()
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            continue
        if marker.encode() in env and state != "Z":
            pids.append(int(d.name))
    return pids


def _start_cli(*extra: str) -> tuple[subprocess.Popen, str]:
    marker = uuid.uuid4().hex
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", QUADLINK_SIM_TEST=marker)
    cmd = [sys.executable, "-m", "quadlink.cli.main", "sim", "--transport", "mavlink", "--scenario", "hover",
           "--duration", "6", "--json", "--no-log", *extra]
    p = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return p, f"QUADLINK_SIM_TEST={marker}"


def _finish_cli(p: subprocess.Popen, marker: str) -> tuple[int, dict, str]:
    try:
        out, err = p.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
    deadline = time.monotonic() + 5.0
    left = _marked_processes(marker)
    while left and time.monotonic() < deadline:
        time.sleep(0.1)
        left = _marked_processes(marker)
    assert not left, f"processes left behind: {left}"
    last = out.strip().splitlines()[-1] if out.strip() else "{}"
    return p.returncode, json.loads(last), err


@pytest.fixture(scope="module")
def runs():
    """Both runs at once (the machine is shared anyway): wall timing differs, simulated time must not."""
    started = {"udp": _start_cli(), "pty": _start_cli("--serial-pty")}
    return {k: _finish_cli(*v) for k, v in started.items()}


def _check_flight(rc: int, m: dict, err: str, kind: str) -> None:
    assert rc == 0, err
    assert m["transport"] == "mavlink" and m["crashed"] is False
    assert m["duration_s"] == pytest.approx(6.0)
    # took off: 1 m hover after the take-off ramp, estimator tracking
    assert m["altitude_rms_error_m"] is not None and m["altitude_rms_error_m"] < 0.1
    assert m["altitude_final_error_m"] < 0.1 and m["tilt_max_deg"] < 10.0
    assert m["altitude_estimate_rms_m"] < 0.1
    lk = m["link"]
    assert lk["kind"] == kind and lk["processes"] == 3 and lk["lockstep"] is True
    assert lk["steps"] == 1500  # 6 s at 250 Hz: one plant step per HIL_ACTUATOR_CONTROLS
    assert lk["lockstep_replies"] == lk["steps"]  # every answer carried the offboard side's command
    assert lk["loop_rate_hz"] > 0 and lk["latency_ms"]["p50"] > 0
    assert lk["latency_ms"]["p99"] >= lk["latency_ms"]["p50"]
    assert lk["frames_dropped"] == 0 and lk["bad_frames"] == 0
    assert lk["offboard_state"] == "control"
    assert set(lk["links"]) == {"bridge", "vehicle-sim", "vehicle-gcs", "offboard"}
    assert all(v["packets_received"] > 1000 for v in lk["links"].values())
    assert all(v > 0 for v in lk["cpu_s"].values())


def test_hover_over_udp_flies(runs):
    rc, m, err = runs["udp"]
    _check_flight(rc, m, err, "udp")
    assert m["link"]["baud"] is None


def test_hover_over_serial_pty_flies(runs):
    rc, m, err = runs["pty"]
    _check_flight(rc, m, err, "serial-pty")
    assert m["link"]["baud"] == 921600 and 0 < m["link"]["line_utilization"] < 1


def test_lockstep_is_deterministic_in_simulated_time(runs):
    """The same scenario and seed fly the same over UDP and over the pty (wall timing differs)."""
    a, b = runs["udp"][1], runs["pty"][1]
    for key in ("altitude_rms_error_m", "altitude_final_error_m", "tilt_max_deg", "altitude_estimate_rms_m"):
        assert a[key] == b[key], key
    assert a["attitude_estimate_rms_deg"] == b["attitude_estimate_rms_deg"]


@pytest.mark.parametrize("argv", [
    ["sim", "--serial-pty", "--no-log"],
    ["sim", "--transport", "mavlink", "--log", "x.mcap"],
    ["sim", "--transport", "mavlink", "--no-log", "--realtime"],
    ["sim", "--transport", "mavlink", "--no-log", "--estimator", "no_such_estimator"],
    ["sim", "--transport", "mavlink", "--no-log", "--duration", "-1"],
])
def test_bad_usage_exits_2(argv, capsys):
    assert main(argv) == 2
    assert "quadlink sim" in capsys.readouterr().err


def test_unknown_transport_exits_2():
    with pytest.raises(SystemExit) as exc:
        main(["sim", "--transport", "carrier-pigeon"])
    assert exc.value.code == 2


# ------------------------------------------------------------------ the lockstep vehicle on real sockets
class Rig:
    def __init__(self, reply_timeout_s: float = 2.0):
        self.sim = open_link("udpin:127.0.0.1:0")
        self.gcs = open_link("udpin:127.0.0.1:0")
        self.vehicle = LockstepVehicle([self.gcs], sim_link=self.sim, reply_timeout_s=reply_timeout_s)
        self.bridge = open_link(f"udpout:127.0.0.1:{self.sim.local_address[1]}", source_system=1,
                                source_component=200)
        self.off = open_link(f"udpout:127.0.0.1:{self.gcs.local_address[1]}", source_system=255,
                             source_component=191)

    def pump(self, wall_s: float, want: str, link) -> list:
        got, end = [], time.monotonic() + wall_s
        while time.monotonic() < end:
            self.vehicle.step(timeout_s=0.005)
            got += [m for m in link.recv(0.0) if m.get_type() == want]
        return got

    def sensor(self, t: float) -> None:
        self.bridge.send(convert.hil_sensor_from_samples(
            self.bridge.mav, ImuSample(t, np.zeros(3), np.array([0.0, 0.0, -G]))))

    def command(self, cmd: int, *p: float) -> None:
        p = list(p) + [0.0] * (7 - len(p))
        self.off.send(self.off.mav.command_long_encode(1, 1, cmd, 0, *p))
        assert self.pump(0.2, "COMMAND_ACK", self.off)

    def target(self, t: float, motors) -> None:
        self.off.send(convert.set_actuator_control_target(self.off.mav, t, np.asarray(motors, float), 1, 1))

    def close(self):
        for ln in (self.sim, self.gcs, self.bridge, self.off):
            ln.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_vehicle_answers_at_once_until_the_offboard_side_subscribes(rig):
    rig.sensor(0.004)
    (reply,) = rig.pump(0.2, "HIL_ACTUATOR_CONTROLS", rig.bridge)
    assert reply.time_usec == 4000 and rig.vehicle.counters["immediate_replies"] == 1


def test_vehicle_holds_the_answer_for_the_offboard_command_of_that_sample(rig):
    rig.off.heartbeat()
    rig.sensor(0.004)
    rig.pump(0.1, "HIL_ACTUATOR_CONTROLS", rig.bridge)
    rig.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.MAIN_OFFBOARD)
    rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # within 0.5 s of a HIL_SENSOR (preflight check)
    assert rig.vehicle.armed and rig.vehicle.offboard
    rig.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIGHRES_IMU, 4000)
    rig.sensor(0.008)
    imu = rig.pump(0.2, "HIGHRES_IMU", rig.off)
    assert [m.time_usec for m in imu] == [8000]
    assert rig.pump(0.1, "HIL_ACTUATOR_CONTROLS", rig.bridge) == []  # held
    rig.target(0.007999, [0.9] * 4)  # an older sample's command does not release it
    assert rig.pump(0.1, "HIL_ACTUATOR_CONTROLS", rig.bridge) == []
    rig.target(0.008, [0.5, 0.6, 0.7, 0.8])
    (reply,) = rig.pump(0.2, "HIL_ACTUATOR_CONTROLS", rig.bridge)
    assert reply.time_usec == 8000 and reply.mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert list(reply.controls[:4]) == pytest.approx([0.5, 0.6, 0.7, 0.8])
    assert rig.vehicle.counters["lockstep_replies"] == 1


def test_vehicle_answers_after_the_reply_timeout_when_the_offboard_side_is_silent():
    r = Rig(reply_timeout_s=0.2)
    try:
        r.off.heartbeat()
        r.sensor(0.004)
        r.pump(0.1, "HIL_ACTUATOR_CONTROLS", r.bridge)
        r.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIGHRES_IMU, 4000)
        r.sensor(0.008)
        assert r.pump(0.1, "HIL_ACTUATOR_CONTROLS", r.bridge) == []
        (reply,) = r.pump(0.4, "HIL_ACTUATOR_CONTROLS", r.bridge)
        assert reply.time_usec == 8000 and not reply.mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert r.vehicle.counters["lockstep_timeouts"] == 1
    finally:
        r.close()


def test_a_failing_process_is_reported_and_all_processes_end():
    """The offboard process cannot build its estimator: a clear error, and no process survives."""
    from quadlink.sim.mavlink_transport import MavlinkSimConfig, MavlinkSimError, run_mavlink_sim

    pids = {}
    with pytest.raises(MavlinkSimError, match="offboard process failed"):
        run_mavlink_sim(MavlinkSimConfig(estimator="no_such_estimator", duration_s=1.0, wall_timeout_s=60.0),
                        on_pids=pids.update)
    assert set(pids) == {"bridge", "vehicle", "offboard"}
    for pid in pids.values():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
