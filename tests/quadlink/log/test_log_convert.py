"""Import (.ulg, DataFlash .bin, .tlog) -> quadlink MCAP, MCAP -> .tlog export, and `quadlink estimate`."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from test_log_recover import _run_cli

from quadlink.log.reader import LogContents, load_topic, read_contents, read_log
from quadlink.log.replay import sample_from_dict

REPO = Path(__file__).resolve().parents[3]
SHARED = REPO / ".." / "shared" / "data"
ULG_BENCH = SHARED / "ulog" / "pyulog_sample.ulg"
ULG_SITL = SHARED / "ulog" / "pyulog_sample_px4_events.ulg"
BIN = SHARED / "dataflash" / "pymavlink_test.BIN"
need_shared = pytest.mark.skipif(not SHARED.is_dir(), reason=f"shared data folder {SHARED} absent")


@need_shared
def test_convert_ulog_bench_log_to_live_topics(tmp_path):
    out = tmp_path / "bench.mcap"
    rc, so, _ = _run_cli("convert", ["convert", str(ULG_BENCH), str(out), "--json"])
    assert rc == 0
    rep = json.loads(so.strip().splitlines()[-1])
    assert rep["counts"]["/sensors/imu"] == 17070  # sensor_combined at 248 Hz
    assert rep["counts"]["/reference/px4/attitude"] == 6461
    assert any("rangefinder" in w for w in rep["warnings"])
    imu = load_topic(out, "/sensors/imu")
    s = sample_from_dict("/sensors/imu", imu[0])
    assert s.gyro_frd_rad_s.shape == (3,)
    # time base: PX4 boot time in seconds (the log starts 112.5 s after boot), not wall clock
    assert 112.0 < imu[0]["log_time_s"] < 113.0 and imu[0]["time_s"] == pytest.approx(imu[0]["log_time_s"], abs=1e-6)
    acc = np.array([m["accel_frd_m_s2"] for m in imu])
    assert np.median(np.linalg.norm(acc, axis=1)) == pytest.approx(9.81, abs=0.3)  # m/s², at rest
    mag = np.array([m["mag_frd_gauss"] for m in load_topic(out, "/sensors/mag")])
    assert 0.2 < np.median(np.linalg.norm(mag, axis=1)) < 0.7  # gauss


@need_shared
def test_convert_dataflash_of_a_plane_warns_and_converts_units(tmp_path):
    out = tmp_path / "df.mcap"
    rc, so, _ = _run_cli("convert", ["convert", str(BIN), str(out), "--json"])
    assert rc == 0
    rep = json.loads(so.strip().splitlines()[-1])
    assert any("not a multicopter" in w for w in rep["warnings"])
    assert rep["counts"]["/sensors/imu"] == 45 and rep["counts"]["/sensors/baro"] == 8
    mag = load_topic(out, "/sensors/mag")[0]["mag_frd_gauss"]
    assert mag == pytest.approx([0.219, 0.179, -0.517])  # MAG MagX.. 219 mGauss -> 0.219 gauss
    baro = load_topic(out, "/sensors/baro")[0]
    assert baro["pressure_hpa"] == pytest.approx(941.44234375)  # BARO.Press 94144 Pa
    att = load_topic(out, "/reference/ardupilot/attitude")[0]
    assert att["roll_rad"] == pytest.approx(math.radians(-7.18))
    assert load_topic(out, "/sensors/imu")[0]["log_time_s"] == pytest.approx(81.794643)


@need_shared
@pytest.mark.parametrize("log, max_tilt_rms_deg", [(ULG_SITL, 2.0), (ULG_BENCH, 5.0)])
def test_estimate_on_real_ulogs(tmp_path, log, max_tilt_rms_deg):
    csv = tmp_path / "e.csv"
    rc, so, _ = _run_cli("estimate", ["estimate", str(log), "--json", "--csv", str(csv)])
    assert rc == 0
    res = json.loads(so.strip().splitlines()[-1])
    assert res["reference"] == "px4" and res["samples"] > 300
    assert res["roll_rms_deg"] < max_tilt_rms_deg and res["pitch_rms_deg"] < max_tilt_rms_deg
    head = csv.read_text().splitlines()
    assert head[0] == "time_s,roll_rad,pitch_rad,yaw_rad,z_m,vz_m_s"
    assert len(head) > 1000
    if log == ULG_SITL:
        assert res["height_rms_m"] is not None and res["height_rms_m"] < 0.5
    else:
        assert res["height_rms_m"] is None  # no baro/range in the bench log: height unobserved
        assert any("height is unobserved" in w for w in res["warnings"])


@need_shared
def test_estimate_on_dataflash_and_plot(tmp_path):
    png = tmp_path / "e.png"
    rc, so, _ = _run_cli("estimate", ["estimate", str(BIN), "--json", "--plot", str(png)])
    assert rc == 0 and png.stat().st_size > 1000
    res = json.loads(so.strip().splitlines()[-1])
    assert res["reference"] == "ardupilot" and res["samples"] > 0 and math.isfinite(res["roll_rms_deg"])


# ------------------------------------------------------------------ tlog in/out (made with real pymavlink)
def _write_tlog(path: Path, broken_wall_clock: bool) -> list[bytes]:
    from pymavlink.dialects.v20 import ardupilotmega as m

    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = []
    with open(path, "wb") as fh:
        for i in range(400):
            t_ms = 5000 + i * 5  # 200 Hz, starting 5 s after boot
            msgs = [m.MAVLink_highres_imu_message(t_ms * 1000, 0.0, 0.0, -9.80665, 0.01, -0.02, 0.0, 0.21, 0.0, 0.42,
                                                  1000.0, 0.0, 111.0, 20.0, 0x1FFF, 0)]
            if i % 4 == 0:
                msgs.append(m.MAVLink_attitude_message(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
                msgs.append(m.MAVLink_distance_sensor_message(t_ms, 10, 800, 150, 0, 0, 25, 0))
                msgs.append(m.MAVLink_local_position_ned_message(t_ms, 0.0, 0.0, -1.5, 0.0, 0.0, 0.0))
                msgs.append(m.MAVLink_simstate_message(0.0, 0.0, 0.1, 0, 0, 0, 0, 0, 0, 0, 0))
            for msg in msgs:
                raw = msg.pack(mav)
                frames.append(raw)
                wall = (12345 - i * 1000) if broken_wall_clock else int(1.7e15 + t_ms * 1000)
                fh.write(struct.pack(">Q", wall & 0xFFFFFFFFFFFFFFFF) + raw)
    return frames


def test_tlog_with_broken_wall_clock_uses_message_boot_time(tmp_path):
    tl = tmp_path / "broken.tlog"
    _write_tlog(tl, broken_wall_clock=True)
    out = tmp_path / "t.mcap"
    rc, so, err = _run_cli("convert", ["convert", str(tl), str(out), "--json"])
    assert rc == 0, err
    rep = json.loads(so.strip().splitlines()[-1])
    assert any("wall-clock" in w for w in rep["warnings"])
    imu = load_topic(out, "/sensors/imu")
    assert len(imu) == 400
    assert [m["log_time_s"] for m in imu[:3]] == pytest.approx([5.0, 5.005, 5.01])
    rng = load_topic(out, "/sensors/range")
    assert len(rng) == 100 and rng[0]["range_m"] == pytest.approx(1.5)  # 150 cm
    baro = load_topic(out, "/sensors/baro")[0]
    assert baro["pressure_hpa"] == pytest.approx(1000.0)
    truth = load_topic(out, "/reference/truth/attitude")
    assert truth and truth[0]["yaw_rad"] == pytest.approx(0.1, abs=1e-6)
    ref = load_topic(out, "/reference/mavlink/attitude")
    # height: sample-and-hold of LOCAL_POSITION_NED (logged after the first ATTITUDE)
    assert ref[0]["height_m"] is None and ref[1]["height_m"] == pytest.approx(1.5)
    _c, counts = read_contents(out)
    assert counts["/mavlink/tlog/in"] == 400 + 4 * 100


def test_mcap_to_tlog_export_reads_back_with_pymavlink(tmp_path):
    from pymavlink import mavutil

    tl = tmp_path / "in.tlog"
    frames = _write_tlog(tl, broken_wall_clock=False)
    mc = tmp_path / "t.mcap"
    assert _run_cli("convert", ["convert", str(tl), str(mc)])[0] == 0
    back = tmp_path / "back.tlog"
    rc, so, err = _run_cli("convert", ["convert", str(mc), str(back), "--json"])
    assert rc == 0, err
    assert json.loads(so.strip().splitlines()[-1])["frames"] == len(frames)
    conn = mavutil.mavlink_connection(str(back))
    got, stamps = [], []
    while (msg := conn.recv_msg()) is not None:
        got.append(bytes(msg.get_msgbuf()))
        stamps.append(msg._timestamp)
    assert got == frames
    meta_start = float(LogContents and read_contents(mc)[0].metadata["quadlink"]["start_unix_s"])
    assert stamps[0] == pytest.approx(meta_start + 5.0, abs=1e-3)
    assert all(b >= a for a, b in zip(stamps, stamps[1:], strict=False))


def test_export_of_log_without_mavlink_is_a_usage_error(tmp_path):
    from quadlink.log.writer import McapLogger

    p = tmp_path / "x.mcap"
    McapLogger(p, metadata={}).close()
    rc, _o, err = _run_cli("convert", ["convert", str(p), str(tmp_path / "x.tlog")])
    assert rc == 2 and "no raw MAVLink" in err


def test_bad_inputs_are_one_line_errors(tmp_path):
    from quadlink.log.writer import McapLogger
    from quadlink.samples import MagSample

    no_imu = tmp_path / "noimu.mcap"
    with McapLogger(no_imu, metadata={}) as lg:
        lg.log_sample("/sensors/mag", MagSample(0.0, np.ones(3)), 0.0)
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(no_imu.read_bytes()[:60] + b"\xff" * 200)
    junk = tmp_path / "junk.dat"
    junk.write_bytes(b"hello world, not a log")
    cases = [
        ("estimate", ["estimate", str(no_imu)], "no IMU"),
        ("estimate", ["estimate", str(corrupt)], ""),
        ("convert", ["convert", str(junk), str(tmp_path / "o.mcap")], "unknown log format"),
        ("convert", ["convert", str(tmp_path / "missing.ulg"), str(tmp_path / "o.mcap")], "no such file"),
        ("estimate", ["estimate", str(junk)], "unknown log format"),
    ]
    for mod, argv, text in cases:
        rc, _o, err = _run_cli(mod, argv)
        assert rc == 2, (argv, err)
        assert len(err.strip().splitlines()) == 1 and text in err and "Traceback" not in err


def test_imported_mcap_round_trips_into_estimate(tmp_path):
    tl = tmp_path / "a.tlog"
    _write_tlog(tl, broken_wall_clock=False)
    mc = tmp_path / "a.mcap"
    assert _run_cli("convert", ["convert", str(tl), str(mc)])[0] == 0
    rc, so, _ = _run_cli("estimate", ["estimate", str(mc), "--json", "--settle", "0.2"])
    assert rc == 0
    res = json.loads(so.strip().splitlines()[-1])
    assert set(res["references"]) >= {"mavlink", "truth"} and res["reference"] == "truth"
    assert res["roll_rms_deg"] < 3.0
    assert sum(1 for _ in read_log(mc, ["/reference/*"])) > 0
