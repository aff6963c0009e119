"""McapLogger: round trip of every sample type, schemas, Foxglove /tf frames, raw + decoded MAVLink, signals."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadlink import samples as qs
from quadlink.log import schemas as S
from quadlink.log.reader import LogContents, LogTruncatedError, load_arrays, load_topic, read_contents, read_log
from quadlink.log.replay import TOPIC_TYPES, sample_from_dict, sample_to_dict
from quadlink.log.writer import McapLogger, ned_to_enu_pose
from sitl.rotations import euler_to_quat, quat_to_dcm

REPO = Path(__file__).resolve().parents[3]
JS = Path(__file__).resolve().parent / "js" / "read_mcap.js"


def every_sample(t: float) -> dict[str, object]:
    v = np.array([0.1, -0.2, np.nan])
    return {
        "/truth/state": qs.TruthState(t, np.arange(12.0), euler_to_quat(0.1, -0.2, 0.3), np.ones(3), np.zeros(3),
                                      np.array([0, 0, -9.8]), np.full(4, 2.9), np.zeros(3), False),
        "/sensors/imu": qs.ImuSample(t, v.copy(), np.array([0.0, 0.0, -9.81]), 30.0, np.zeros(3), None),
        "/sensors/range": qs.RangeSample(t, math.nan, False, "dropout"),
        "/sensors/baro": qs.BaroSample(t, 1001.2, 14.0, 104.5),
        "/sensors/mag": qs.MagSample(t, np.array([0.2, 0.0, 0.4])),
        "/sensors/gps": qs.GpsSample(t, 47.4, 8.5, 500.0, np.array([1.0, 0.0, -0.1])),
        "/estimate/state": qs.StateEstimate(t, np.array([0.01, 0.02, 0.03]), np.zeros(3), -1.5, 0.1,
                                            cov_diag=np.ones(15) * 1e-3, state_names=tuple(f"x{i}" for i in range(15)),
                                            innovations={"range": 0.2, "baro": math.nan}, nis={"range": 1.1},
                                            rejected={"range": 2}),
        "/control/setpoint": qs.Setpoint(t, -1.0, yaw_rad=0.5),
        "/control/wrench": qs.Wrench(t, 11.8, np.array([0.01, -0.02, 0.0])),
        "/motors/thrust": qs.MotorThrusts(t, np.full(4, 2.95), True),
        "/motors/command": qs.EscCommand(t, np.array([1500.0, 1501.0, 1502.0, 1503.0])),
    }


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a, float), np.asarray(b, float), equal_nan=True)
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return a == b


def test_round_trip_every_sample_type(tmp_path):
    path = tmp_path / "all.mcap"
    with McapLogger(path, metadata={"airframe": "quad_x_450", "seed": 3, "gains": {"kp": 1.5}},
                    attachments={"airframe.toml": b"name = 'x'\n"}) as lg:
        for i in range(50):
            for topic, s in every_sample(i * 0.004).items():
                lg.log_sample(topic, s, i * 0.004)
        lg.log_event({"time_s": 0.1, "kind": "armed"})
        lg.log_text("hello", level=3, time_s=0.15)
    contents = LogContents()
    got: dict[str, list] = {}
    for topic, t, msg in read_log(path, contents=contents):
        got.setdefault(topic, []).append((t, msg))
    assert contents.complete
    assert json.loads(contents.metadata["quadlink"]["gains"]) == {"kp": 1.5}
    assert contents.metadata["quadlink"]["seed"] == "3"
    assert contents.attachments["airframe.toml"] == b"name = 'x'\n"
    for topic, s in every_sample(49 * 0.004).items():
        assert len(got[topic]) == 50
        t, msg = got[topic][-1]
        assert t == pytest.approx(49 * 0.004, abs=1e-9)
        back = sample_from_dict(topic, msg)
        for f in type(s).__dataclass_fields__:
            assert _same(getattr(back, f), getattr(s, f)), (topic, f)
        name = f"quadlink.{type(s).__name__}"
        schema = json.loads(next(sc.data for sc in contents.schemas.values() if sc.name == name))
        jsonschema.validate(msg, schema)
    assert got["/events"][0][1]["kind"] == "armed"
    log_msg = [m for _t, m in got["/log"] if m["message"] == "hello"][0]
    jsonschema.validate(log_msg, S.FOXGLOVE_LOG)
    assert log_msg["level"] == 3 and log_msg["timestamp"] == {"sec": 0, "nsec": 150_000_000}
    # NaN is written as JSON null
    assert got["/sensors/imu"][0][1]["gyro_frd_rad_s"][2] is None
    arr = load_arrays(path, "/sensors/imu")
    assert arr["gyro_frd_rad_s"].shape == (50, 3) and np.isnan(arr["gyro_frd_rad_s"][:, 2]).all()
    assert len(load_topic(path, "/motors/command")) == 50


def test_every_topic_type_has_a_schema_the_messages_validate_against():
    for cls in S.sample_classes():
        sch = S.dataclass_schema(cls)
        jsonschema.Draft202012Validator.check_schema(sch)
    for topic, s in every_sample(1.0).items():
        assert TOPIC_TYPES[topic] is type(s)
        jsonschema.validate(sample_to_dict(s), S.dataclass_schema(type(s)))


@settings(max_examples=60, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1),
       st.lists(st.floats(-100, 100), min_size=3, max_size=3))
def test_tf_is_the_ned_pose_seen_in_enu_flu(phi, theta, psi, pos):
    """R_enu<-flu = M·R_ned<-frd·F with M = NED->ENU and F = FLU->FRD; translation (pe, pn, -pd)."""
    q = euler_to_quat(phi, theta, psi)
    p_enu, q_enu = ned_to_enu_pose(np.array(pos), q)
    M = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])
    F = np.diag([1.0, -1.0, -1.0])
    np.testing.assert_allclose(quat_to_dcm(q_enu), M @ quat_to_dcm(q) @ F, atol=1e-9)
    np.testing.assert_allclose(p_enu, [pos[1], pos[0], -pos[2]])


def test_truth_publishes_tf_for_foxglove(tmp_path):
    path = tmp_path / "tf.mcap"
    with McapLogger(path, metadata={}) as lg:
        lg.log_sample("/truth/state", every_sample(0.5)["/truth/state"], 0.5)
    tf = load_topic(path, "/tf")
    assert len(tf) == 1
    jsonschema.validate({k: v for k, v in tf[0].items() if k != "log_time_s"}, S.FOXGLOVE_FRAME_TRANSFORM)
    assert tf[0]["parent_frame_id"] == "world" and tf[0]["child_frame_id"] == "base_link"
    assert tf[0]["translation"] == {"x": 1.0, "y": 0.0, "z": -2.0}


def test_mavlink_raw_is_lossless_and_decoded_has_a_schema(tmp_path):
    from pymavlink.dialects.v20 import ardupilotmega as m

    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = []
    path = tmp_path / "mav.mcap"
    with McapLogger(path, metadata={}) as lg:
        for i in range(20):
            msg = m.MAVLink_highres_imu_message(i * 1000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4,
                                                1000.0, 0.0, 100.0, 25.0, 0x1FFF, 0)
            raw = msg.pack(mav)
            frames.append(raw)
            lg.log_mavlink("fc", "in", i * 0.001, raw, msg)
            lg.log_mavlink("fc", "out", i * 0.001, b"\xfe\x09garbage-but-kept")
    c, counts = read_contents(path)
    assert counts["/mavlink/fc/in"] == 20 and counts["/mavlink/fc/out"] == 20
    raw_in = [msg["raw"] for _t, _tp, msg in ((t, tp, m_) for tp, t, m_ in read_log(path, ["/mavlink/fc/in"]))]
    assert raw_in == frames
    ch = next(ch for ch in c.channels.values() if ch.topic == "/mavlink/fc/in")
    assert ch.message_encoding == "mavlink" and ch.metadata["dialect"] and ch.metadata["mavlink_version"]
    dec = load_topic(path, "/mavlink/fc/decoded/HIGHRES_IMU")
    assert len(dec) == 20 and dec[3]["time_usec"] == 3000
    sch = json.loads(next(s.data for s in c.schemas.values() if s.name == "mavlink.HIGHRES_IMU"))
    jsonschema.validate({k: v for k, v in dec[3].items() if k != "log_time_s"}, sch)


def test_truncated_file_reports_clearly(tmp_path):
    path = tmp_path / "t.mcap"
    with McapLogger(path, metadata={}, chunk_size=4096) as lg:
        for i in range(2000):
            lg.log_sample("/sensors/imu", every_sample(i * 0.002)["/sensors/imu"], i * 0.002)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogTruncatedError, match="recover"):
        list(read_log(cut))
    n = sum(1 for _ in read_log(cut, allow_truncated=True))
    assert 0 < n < 2001


def _node_reader() -> tuple[str, dict] | None:
    node = shutil.which("node")
    if node is None:
        return None
    for base in (os.environ.get("QUADLINK_NODE_PATH"), "/tmp/ql_log_npm/node_modules", str(REPO / "node_modules")):
        if base and (Path(base) / "@mcap" / "core").is_dir() and (Path(base) / "@foxglove" / "wasm-lz4").is_dir():
            return node, {**os.environ, "NODE_PATH": base}
    return None


@pytest.mark.peer
def test_independent_reader_mcap_core_counts_match(tmp_path):
    found = _node_reader()
    if found is None:
        pytest.skip("node or @mcap/core + @foxglove/wasm-lz4 absent "
                    "(npm install them in a temp dir and set QUADLINK_NODE_PATH)")
    node, env = found
    path = tmp_path / "n.mcap"
    with McapLogger(path, metadata={"seed": 1}, chunk_size=8192) as lg:
        for i in range(300):
            for topic, s in every_sample(i * 0.004).items():
                lg.log_sample(topic, s, i * 0.004)
    out = subprocess.run([node, str(JS), str(path)], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    _c, counts = read_contents(path)
    assert res["stream"] == counts and res["indexed"] == counts
    assert res["statistics_messages"] == sum(counts.values()) and res["footer"]
    assert res["metadata"] == 1 and res["attachments"] == 1


@pytest.mark.peer
def test_independent_reader_pymcap_doctor_finds_no_errors(tmp_path):
    exe = shutil.which("pymcap-cli") or str(Path(sys.executable).parent / "pymcap-cli")
    if not Path(exe).exists():
        pytest.skip("pymcap-cli not installed (pip install pymcap-cli)")
    path = tmp_path / "d.mcap"
    with McapLogger(path, metadata={}, chunk_size=8192) as lg:
        for i in range(300):
            for topic, s in every_sample(i * 0.004).items():
                lg.log_sample(topic, s, i * 0.004)
    out = subprocess.run([exe, "doctor", str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert " 0 errors" in out.stdout or "passed" in out.stdout


def test_mcap_python_reader_agrees(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "p.mcap"
    with McapLogger(path, metadata={}, chunk_size=8192, compression="zstd") as lg:
        for i in range(200):
            for topic, s in every_sample(i * 0.004).items():
                lg.log_sample(topic, s, i * 0.004)
    with open(path, "rb") as fh:
        r = make_reader(fh)
        summ = r.get_summary()
        n = sum(1 for _ in r.iter_messages())
    _c, counts = read_contents(path)
    assert n == summ.statistics.message_count == sum(counts.values())


def test_batched_logging_keeps_the_values_at_log_time(tmp_path):
    """Samples are encoded in batches: a container an estimator keeps mutating is copied at log time."""
    rejected = {"range": 0}
    path = tmp_path / "b.mcap"
    with McapLogger(path, metadata={}, batch=1000) as lg:
        for i in range(5):
            rejected["range"] = i
            est = qs.StateEstimate(i * 0.1, np.zeros(3), np.zeros(3), -1.0, 0.0, rejected=rejected,
                                   pos_ned_m=np.array([np.nan, 1.0, np.inf]))
            lg.log_sample("/estimate/state", est, i * 0.1)
            lg.log_event({"time_s": i * 0.1, "kind": f"e{i}"})
    msgs = load_topic(path, "/estimate/state")
    assert [m["rejected"]["range"] for m in msgs] == [0, 1, 2, 3, 4]
    assert msgs[0]["pos_ned_m"] == [None, 1.0, None]
    # file order = call order across deferred samples and immediate dicts
    order = [tp for tp, _t, _m in read_log(path, ["/estimate/state", "/events"])]
    assert order == ["/estimate/state", "/events"] * 5


_DISK_FULL = """
import resource, signal, sys
import numpy as np
from quadlink.log.rows import RowSchema
from quadlink.log.writer import LoggerError, McapLogger
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG instead
lg = McapLogger(sys.argv[1], metadata={}, chunk_size=4096, start_message=False)
resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, resource.RLIM_INFINITY))  # the disk is full at 100 kB
rw = lg.row_writer("/rows", RowSchema("quadlink_msgs/msg/T", [("time_s", "float64", 1), ("v", "float64", 8)]))
row = np.arange(9.0)
for i in range(5000):  # ~400 kB of rows: chunks past 100 kB fail in the writer thread, not here
    rw.append(i * 1e-3, row)
print("loop done", flush=True)
try:
    lg.close()
except LoggerError as exc:
    print("close:", exc)
"""


@pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_FSIZE / SIGXFSZ semantics of Linux")
def test_disk_full_is_reported_by_close_not_raised_in_the_loop(tmp_path):
    """Chunks are written by the logger's writer thread: a failing write (the file size limit standing in for
    a full disk) does not raise in the producer's loop; close() reports it as a LoggerError naming the file."""
    path = tmp_path / "full.mcap"
    r = subprocess.run([sys.executable, "-c", _DISK_FULL, str(path)], capture_output=True, text=True, timeout=60)
    assert "loop done" in r.stdout, r.stderr
    assert "close: cannot write" in r.stdout and str(path) in r.stdout, r.stdout + r.stderr
    if os.path.exists("/dev/full"):  # a disk full from the first chunk: the logger cannot be created
        from quadlink.log.writer import LoggerError

        with pytest.raises(LoggerError, match="cannot write /dev/full"):
            McapLogger("/dev/full", metadata={}, attachments={"big.bin": bytes(100_000)})


def test_tf_many_equals_tf_one_by_one(tmp_path):
    """log_tf_many (one encoder call for a batch) writes what log_tf writes, NaN poses included."""
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0, 5, 40))
    p = rng.normal(size=(40, 3))
    q = rng.normal(size=(40, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    p[5, 1] = np.nan
    q[7] = np.nan
    out = {}
    for mode in ("one", "many"):
        path = tmp_path / f"{mode}.mcap"
        lg = McapLogger(path, metadata={}, start_message=False)
        if mode == "one":
            for i in range(40):
                lg.log_tf(float(t[i]), p[i], q[i])
        else:
            lg.log_tf_many(t, p, q, lg.take_sequences(40) + np.arange(40))
        lg.close()
        out[mode] = [(tp, tt, m) for tp, tt, m in read_log(path, order="call") if tp == "/tf"]
    assert len(out["one"]) == 40 and out["one"] == out["many"]
