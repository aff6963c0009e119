"""Deterministic replay: --check passes on the unchanged pipeline, fails with a diff when a gain changes."""

from __future__ import annotations

import dataclasses
import json
import socket
from pathlib import Path

import numpy as np
import pytest
from test_log_recover import _run_cli

from quadlink import samples as qs
from quadlink.log.reader import read_contents
from quadlink.log.replay import StagePipeline, replay_log
from quadlink.log.writer import McapLogger

REPO = Path(__file__).resolve().parents[3]
GOLDEN = sorted((REPO / "tests" / "data").glob("*.mcap"))


def _metadata() -> dict:
    from quadlink.control import load_config

    return {"airframe": "quad_x_450", "estimator": "ekf", "controller": "lqr", "control_hz": 250.0,
            "controller_config": dataclasses.asdict(load_config()), "arm_time_s": 0.5, "seed": 7}


def _pipeline(meta: dict) -> StagePipeline:
    from quadlink.log.reader import LogContents
    from quadlink.log.replay import pipeline_from_metadata

    return pipeline_from_metadata(json.loads(json.dumps(meta)), LogContents())


def make_synthetic_log(path: Path, duration_s: float = 2.0, via_mavlink: bool = False) -> None:
    """Sensors at rest (seeded noise) -> the real EKF + LQR + mixer + inverse, every stage logged.

    ``via_mavlink``: the sensors are logged only as inbound HIGHRES_IMU/DISTANCE_SENSOR frames (a live run).
    """
    from pymavlink.dialects.v20 import ardupilotmega as m

    meta = _metadata()
    pipe = _pipeline(meta)
    rng = np.random.default_rng(7)
    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    with McapLogger(path, metadata=meta) as lg:
        for k in range(int(duration_s * 500)):
            t = k / 500.0
            gyro = rng.normal(0, 0.002, 3)
            acc = np.array([0.0, 0.0, -9.80665]) + rng.normal(0, 0.05, 3)
            samples: list[tuple[str, object]] = []
            if via_mavlink:
                us = int(round(t * 1e6))
                msg = m.MAVLink_highres_imu_message(us, *acc, *gyro, 0.21, 0.0, 0.42, 1013.0, 0.0, 0.0, 25.0, 0x3F, 0)
                raw = msg.pack(mav)
                lg.log_mavlink("fc", "in", t, raw, msg)
                msg = m.MAVLink(None).decode(bytearray(raw))  # what the receiver sees: float32 fields
                from quadlink.log.convert.tlog_in import message_time_s, samples_from_mavlink
                samples += samples_from_mavlink(msg, message_time_s(msg, t)[0], "HIGHRES_IMU")
                if k % 20 == 0:
                    cm = 3 + int(rng.integers(0, 2))
                    d = m.MAVLink_distance_sensor_message(int(t * 1000), 5, 800, cm, 0, 0, 25, 0)
                    lg.log_mavlink("fc", "in", t, d.pack(mav), d)
                    samples += samples_from_mavlink(d, message_time_s(d, t)[0], "HIGHRES_IMU")
            else:
                samples.append(("/sensors/imu", qs.ImuSample(t, gyro, acc)))
                if k % 20 == 0:
                    samples.append(("/sensors/range", qs.RangeSample(t, 0.03 + rng.normal(0, 0.005), True)))
                if k % 10 == 0:
                    samples.append(("/sensors/baro", qs.BaroSample(t, 1013.0 + rng.normal(0, 0.01), 15.0, 110.0)))
                    mag = np.array([0.21, 0.0, 0.42]) + rng.normal(0, 0.002, 3)
                    samples.append(("/sensors/mag", qs.MagSample(t, mag)))
            for topic, s in samples:
                pipe.feed(topic, s, t)
                if not via_mavlink:
                    lg.log_sample(topic, s, t)
            if k % 2 == 0:  # 250 Hz control tick: estimate, setpoint, outputs — the ClosedLoop schedule
                for tp, out in pipe.feed("/estimate/state", None, t):
                    lg.log_sample(tp, out, t)
                sp = qs.Setpoint(t, -1.0 if t > 1.0 else -0.5)
                lg.log_sample("/control/setpoint", sp, t)
                for tp, out in pipe.feed("/control/setpoint", sp, t):
                    lg.log_sample(tp, out, t)


@pytest.fixture(scope="module")
def synthetic_log(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("replay") / "synthetic.mcap"
    make_synthetic_log(p)
    return p


def test_replay_check_passes_bit_identical(synthetic_log):
    rc, out, err = _run_cli("replay", ["replay", str(synthetic_log), "--check", "--tolerance", "0", "--json"])
    assert rc == 0, out + err
    rep = json.loads(out.strip().splitlines()[-1])
    assert rep["ok"] and rep["input_source"] == "/sensors/*"
    for topic in ("/estimate/state", "/control/wrench", "/motors/thrust", "/motors/command"):
        c = rep["topics"][topic]
        assert c["recorded"] == c["replayed"] == c["compared"] > 0 and c["max_error"] == 0.0


def test_replay_check_fails_with_a_diff_when_a_gain_changes(synthetic_log):
    override = json.dumps({"controller_config": {"lqr": {"max_height_m": 0.2}}})
    rc, out, _ = _run_cli("replay", ["replay", str(synthetic_log), "--check", "--override", override])
    assert rc == 1
    assert "FAILED" in out and "/control/wrench" in out and "first divergence t=" in out
    rep = replay_log(synthetic_log, overrides={"controller_config": {"lqr": {"max_height_m": 0.2}}})
    w = rep.topics["/control/wrench"]
    assert not rep.ok and w.first_divergence_s is not None and w.first_divergence_s >= 0.5  # armed at 0.5 s
    assert w.max_error > 1e-6 and "thrust_n" in w.first_divergence_field + w.max_error_field
    assert rep.topics["/estimate/state"].first_divergence_s is None  # the estimator did not change


def test_replay_is_deterministic(synthetic_log):
    a = replay_log(synthetic_log, tolerance=0.0)
    b = replay_log(synthetic_log, tolerance=0.0)
    assert a.ok and b.ok
    da = {k: dataclasses.asdict(v) for k, v in a.topics.items()}
    assert da == {k: dataclasses.asdict(v) for k, v in b.topics.items()}


def test_replay_from_inbound_mavlink_of_a_live_run(tmp_path):
    p = tmp_path / "live.mcap"
    make_synthetic_log(p, duration_s=1.0, via_mavlink=True)
    _c, counts = read_contents(p)
    assert not any(t.startswith("/sensors/") for t in counts)
    rep = replay_log(p, tolerance=0.0)
    assert rep.ok and rep.input_source == "inbound MAVLink", rep.summary_lines()
    assert rep.topics["/control/wrench"].compared > 0


def test_replay_out_restreams_raw_mavlink_over_udp(tmp_path):
    p = tmp_path / "live.mcap"
    make_synthetic_log(p, duration_s=0.3, via_mavlink=True)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    port = rx.getsockname()[1]
    try:
        rc, out, err = _run_cli("replay", ["replay", str(p), "--out", f"udpout:127.0.0.1:{port}", "--speed", "20",
                                           "--json"])
        assert rc == 0, err
        sent = json.loads(out.strip().splitlines()[-1])["frames_sent"]
        got = b""
        rx.settimeout(0.5)
        try:
            while True:
                got += rx.recv(65536)
        except TimeoutError:
            pass
    finally:
        rx.close()
    from quadlink.log.reader import read_log

    raw = b"".join(m["raw"] for _t, _tt, m in ((tp, t, m) for tp, t, m in read_log(p, ["/mavlink/fc/in"])))
    assert sent == counts_in(p) and got == raw


def counts_in(p: Path) -> int:
    return read_contents(p)[1]["/mavlink/fc/in"]


def test_replay_of_bad_logs_is_a_usage_error(tmp_path):
    p = tmp_path / "empty.mcap"
    McapLogger(p, metadata={}).close()
    rc, _o, err = _run_cli("replay", ["replay", str(p), "--check"])
    assert rc == 2 and len(err.strip().splitlines()) == 1
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 5)
    rc, _o, err = _run_cli("replay", ["replay", str(bad), "--check"])
    assert rc == 2 and "truncated" in err


def test_replay_of_a_closed_loop_sim_run(tmp_path):
    """The lead's runner (quadlink.sim) logged through open_sim_logger replays bit-identically."""
    try:
        from quadlink.sim.runner import ClosedLoop
        from quadlink.sim.scenarios import make_scenario
    except ImportError as exc:
        pytest.skip(f"quadlink.sim not importable: {exc}")
    import argparse

    from quadlink.log.session import open_sim_logger
    from sitl.airframe import load_airframe

    af = load_airframe("quad_x_450")
    args = argparse.Namespace(estimator="ekf", controller="lqr", seed=1, control_hz=250.0, physics_hz=1000.0,
                              scenario="hover")
    p = tmp_path / "sim.mcap"
    lg = open_sim_logger(p, airframe=af, args=args, signals=False)
    try:
        ClosedLoop(af, make_scenario("hover"), seed=1, logger=lg).run(1.5)
    finally:
        lg.close()
    rep = replay_log(p, tolerance=0.0)
    assert rep.ok, rep.summary_lines()
    assert rep.topics["/control/wrench"].compared > 200
    bad = replay_log(p, overrides={"controller_config": {"lqr": {"max_angle_deg": 3.0}}})
    assert not bad.ok and bad.topics["/control/wrench"].first_divergence_s is not None


@pytest.mark.skipif(not GOLDEN, reason="no golden logs in tests/data/*.mcap yet (scripts/refresh_golden_logs.sh)")
@pytest.mark.parametrize("golden", GOLDEN, ids=[g.name for g in GOLDEN])
def test_golden_logs_replay_check(golden):
    rc, out, err = _run_cli("replay", ["replay", str(golden), "--check"])
    assert rc == 0, out + err
    assert "replay check: ok" in out


def test_bulk_replay_equals_per_message_replay(tmp_path):
    """replay_rows (arrays, predict_batch / estimate_row / ControlChain) and the per-message StagePipeline give
    the same report on a sim row log: same inputs, same comparisons, error 0, and the same first divergence
    when a gain changes."""
    import argparse

    from quadlink.log.session import open_sim_logger
    from quadlink.sim.runner import ClosedLoop
    from quadlink.sim.scenarios import make_scenario
    from sitl.airframe import load_airframe

    af = load_airframe("quad_x_450")
    args = argparse.Namespace(estimator="ekf", controller="pid", seed=4, control_hz=250.0, physics_hz=1000.0,
                              scenario="sensor-faults")
    p = tmp_path / "faults.mcap"
    lg = open_sim_logger(p, airframe=af, args=args, signals=False)
    ClosedLoop(af, make_scenario("sensor-faults"), seed=4, controller="pid", logger=lg).run(3.0)
    lg.close()
    bulk, msgs = replay_log(p, tolerance=0.0, bulk=True), replay_log(p, tolerance=0.0, bulk=False)
    assert bulk.input_source.endswith("(rows)") and msgs.input_source == "/sensors/*"
    assert bulk.ok and msgs.ok, bulk.summary_lines() + msgs.summary_lines()
    assert bulk.inputs == msgs.inputs
    assert set(bulk.inputs) >= {"/sensors/imu", "/sensors/baro", "/sensors/mag", "/sensors/range", "/sensors/gps"}
    for tp, c in msgs.topics.items():
        b = bulk.topics[tp]
        assert (b.recorded, b.replayed, b.compared, b.max_error) == (c.recorded, c.replayed, c.compared, 0.0), tp
    over = {"controller_config": {"pid": {"damping_ratio": 0.6}}}
    bad_bulk, bad_msgs = replay_log(p, overrides=over, bulk=True), replay_log(p, overrides=over, bulk=False)
    assert not bad_bulk.ok and not bad_msgs.ok
    for tp in ("/control/wrench", "/motors/command"):
        assert bad_bulk.topics[tp].first_divergence_s == pytest.approx(bad_msgs.topics[tp].first_divergence_s, abs=1e-9)
        assert bad_bulk.topics[tp].max_error > 1e-6


def test_bulk_replay_needs_a_row_log(synthetic_log):
    from quadlink.log.reader import LogError

    with pytest.raises(LogError, match="not a row log"):
        replay_log(synthetic_log, bulk=True)
    assert replay_log(synthetic_log).ok  # the default falls back to the per-message path
