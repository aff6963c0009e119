"""The closed loop's high-rate topics go to CDR row channels and read back as their JSON dicts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from quadlink.log.reader import LogContents, load_rows, read_log
from quadlink.log.replay import replay_log
from quadlink.log.sample_rows import ROW_TOPICS
from quadlink.log.writer import McapLogger
from quadlink.sim.runner import ClosedLoop
from quadlink.sim.scenarios import make_scenario
from sitl.airframe import load_airframe


def test_sim_log_rows_decode_replay_and_match_the_loop(tmp_path: Path) -> None:
    af = load_airframe()
    path = tmp_path / "run.mcap"
    lg = McapLogger(path, metadata={"airframe": af.name, "estimator": "ekf", "controller": "lqr",
                                    "control_hz": 250.0, "arm_time_s": make_scenario("hover").arm_time_s})
    res = ClosedLoop(af, make_scenario("hover"), seed=3, logger=lg).run(1.5)
    lg.close()
    contents = LogContents()
    msgs = list(read_log(path, contents=contents, order="call"))
    enc = {ch.topic: (ch.message_encoding, contents.schemas[ch.schema_id].encoding)
           for ch in contents.channels.values()}
    for topic in ROW_TOPICS:
        assert enc[topic] == ("cdr", "ros2msg"), topic
    # the estimate row reads back as the StateEstimate dict of the JSON channel
    est = [m for tp, _t, m in msgs if tp == "/estimate/state"]
    assert len(est) == len(res.series["time_s"])
    assert {"euler_rad", "pd_m", "cov_diag", "nis", "rejected", "healthy"} <= set(est[-1])
    assert np.allclose([e["euler_rad"] for e in est], res.series["est_euler_rad"], rtol=0, atol=0)
    # IMU rows in bulk: strictly increasing sample times at 500 Hz
    t_log, cols = load_rows(path, "/sensors/imu")
    assert np.all(np.diff(cols["time_s"]) > 0) and abs(np.median(np.diff(cols["time_s"])) - 0.002) < 1e-12
    assert np.allclose(t_log, cols["time_s"], rtol=0, atol=1e-9)  # log time: the sample time in ns
    # commands logged per tick match the loop's recorded commands
    cmd = np.array([m["cmd_us"] for tp, _t, m in msgs if tp == "/motors/command"])
    assert np.array_equal(cmd, res.series["cmd_us"])
    # the call order is the loop's: every IMU sample before the estimate of its tick
    last_imu = -math.inf
    for tp, _t, m in msgs:
        if tp == "/sensors/imu":
            last_imu = m["time_s"]
        elif tp == "/estimate/state" and m["time_s"] > 0:
            assert last_imu == m["time_s"]  # the estimate of a tick follows the IMU sample at that time
    rep = replay_log(path)
    assert rep.ok and rep.topics["/estimate/state"].compared == len(est)


def test_sensor_rows_round_trip_through_cdr() -> None:
    """sensor_rows -> CDR -> decode -> sensor_samples gives the samples back (a None truth array as NaNs)."""
    from quadlink.log.sample_rows import sample_row_schema, sensor_rows, sensor_samples
    from quadlink.samples import BaroSample, GpsSample, MagSample, RangeSample

    cases = {
        "/sensors/baro": [BaroSample(0.02, 955.1, 12.5, 487.7, 955.0), BaroSample(0.04, math.nan, 12.5, math.nan)],
        "/sensors/mag": [MagSample(0.02, np.array([0.2, 0.01, 0.43]), np.array([0.21, 0.0, 0.42])),
                         MagSample(0.04, np.array([0.2, 0.02, 0.44]), None)],
        "/sensors/gps": [GpsSample(0.1, 47.39, 8.54, 484.8, np.array([0.1, -0.2, 0.0]), 3, 1.2, 2.0, 12,
                                   np.array([1.0, 2.0, -3.0]), np.array([0.1, -0.2, 0.0]))],
        "/sensors/range": [RangeSample(0.04, 1.02, True), RangeSample(0.08, math.nan, False, "dropout", 0.05, 8.0, 1.0),
                           RangeSample(0.12, 7.5, True, "ok", 0.05, 8.0, 1.0, True)],
    }
    for topic, samples in cases.items():
        schema = sample_row_schema(topic, 4)
        back = sensor_samples(topic, schema.decode(schema.encode(sensor_rows(topic, samples))))
        assert len(back) == len(samples)
        for a, b in zip(samples, back, strict=True):
            assert type(a) is type(b)
            for f in a.__dataclass_fields__:
                x, y = getattr(a, f), getattr(b, f)
                if x is None:
                    assert np.all(np.isnan(y)), (topic, f)
                else:
                    assert np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True) if not isinstance(x, str) \
                        else x == y, (topic, f, x, y)
