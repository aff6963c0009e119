"""``quadlink report``: a real sim log (plus raw MAVLink frames with a sequence gap) -> HTML and PNG."""

import base64
import json
import re
import struct
import zlib

import pytest
from pymavlink.dialects.v20 import common as M

from quadlink.cli.main import UsageError, main
from quadlink.gcs.report import load_run, summary, write_report
from quadlink.log.writer import McapLogger

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _png_size(data: bytes) -> tuple[int, int]:
    assert data.startswith(PNG_MAGIC)
    return struct.unpack(">II", data[16:24])


def _png_not_blank(data: bytes) -> bool:
    """The image has more than one colour (a plot was drawn): inflate the IDAT stream and compare rows."""
    idat = b"".join(data[m.start() + 4: m.start() + 4 + struct.unpack(">I", data[m.start() - 4: m.start()])[0]]
                    for m in re.finditer(b"IDAT", data))
    raw = zlib.decompress(idat)
    return len(set(raw[i:i + 64] for i in range(0, len(raw), 4096))) > 10


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    from quadlink.sim.runner import ClosedLoop
    from quadlink.sim.scenarios import make_scenario
    from sitl.airframe import load_airframe

    path = tmp_path_factory.mktemp("rep") / "run.mcap"
    lg = McapLogger(path, metadata={"airframe": "quad_x_450", "scenario": "sensor-faults", "seed": 3})
    ClosedLoop(load_airframe("quad_x_450"), make_scenario("sensor-faults"), seed=3, logger=lg).run(3.0)
    # a MAVLink link: 30 ATTITUDE frames from sys 1 with sequence numbers 0..29 except 10..12 (3 lost)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    for seq in range(30):
        mav.seq = seq
        m = mav.attitude_encode(seq, 0.1, 0.0, 0.0, 0, 0, 0)
        raw = m.pack(mav)
        if 10 <= seq <= 12:
            continue
        lg.log_mavlink("udp0", "in", 0.1 * seq, raw, m)
    lg.close()
    return path


def test_summary_numbers(run_log):
    d = load_run(run_log)
    s = summary(d)
    assert s["airframe"] == "quad_x_450" and s["scenario"] == "sensor-faults"
    assert 2.9 < s["duration_s"] < 3.1
    assert 0.0 <= s["height_estimate_rms_m"] < 0.2 and s["max_tilt_deg"] < 10
    assert s["mavlink_lost"] == 3 and s["mavlink_frames"] == {"/mavlink/udp0/in": 27}
    assert s["mavlink_loss_pct"] == pytest.approx(100 * 3 / 30)
    assert set(s["nis_mean"]) >= {"range", "accel"}
    assert s["rejected"].get("range_invalid", 0) > 0  # the rangefinder dropouts of the scenario are counted
    assert d.mav_type_t["ATTITUDE"][0] == 0.0 and len(d.mav_type_t["ATTITUDE"]) == 27


def test_html_is_self_contained(run_log, tmp_path):
    out = tmp_path / "r.html"
    s = write_report(run_log, out)
    text = out.read_text()
    assert text.startswith("<!DOCTYPE html>") and "</html>" in text
    assert "src=\"http" not in text and "<script" not in text  # nothing loaded from elsewhere
    imgs = re.findall(r'<img alt="([a-z]+)" src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert [n for n, _ in imgs] == ["height", "attitude", "motors", "estimator", "link"]
    for _, b64 in imgs:
        png = base64.b64decode(b64)
        w, h = _png_size(png)
        assert w >= 600 and h >= 200 and _png_not_blank(png)
    assert "<th>mavlink_lost</th><td>3</td>" in text and "/estimate/state" in text
    assert s["out"] == str(out)


def test_png_and_cli(run_log, tmp_path, capsys):
    out = tmp_path / "r.png"
    assert main(["report", str(run_log), "--out", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert res["out"] == str(out) and res["mavlink_lost"] == 3
    data = out.read_bytes()
    w, h = _png_size(data)
    assert w == 900 and h > 1500 and len(data) > 50_000 and _png_not_blank(data)


def test_bad_input(tmp_path):
    import argparse

    from quadlink.cli import report

    with pytest.raises(UsageError, match="must end in"):
        p = argparse.ArgumentParser()
        report.add_parser(p.add_subparsers())
        a = p.parse_args(["report", "x.mcap", "--out", "x.txt"])
        a.func(a)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    assert main(["report", str(bad)]) == 2
    assert main(["report", str(tmp_path / "missing.mcap")]) == 2
