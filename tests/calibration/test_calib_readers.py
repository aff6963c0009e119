"""Readers and units: every thrust unit (N, kgf, gf, lbf), every command unit (µs, DShot, %), Tyto quirks,
bad files -> exit 2 with a one-line reason naming the column."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.readers import RecordError, read_log
from calibration.units import command_to_us, dshot_to_us, us_to_dshot
from quadlink.cli.main import main

G = 9.80665


def _tyto(path, thrust_unit: str, cmd_header: str, cmds, thrust_n, bom=True, protocol=None):
    factor = {"N": 1.0, "kgf": G, "gf": G / 1000, "lbf": 4.4482216152605}[thrust_unit]
    lines = []
    if protocol:
        lines.append(f"Control protocol: {protocol}")
    lines.append(f"Time (s),{cmd_header},Torque (N·m),Thrust ({thrust_unit}),Voltage (V),")
    for i, (c, f) in enumerate(zip(cmds, thrust_n, strict=True)):
        th = "" if i % 3 == 2 else f"{f / factor:.9g}"  # empty cells: no new sample
        lines.append(f"{0.01 * i:.4f},{c:g},{0.011 * f:.6g},{th},25.0,")
    lines += ["", "# a-> Type: exp_rise       Time-Constant: 0.011    Params: [1.0 0.011 0.5]",
              "# Tau_c_Rise_mean: 0.011", "# Tau_c_Rise_std: ---"]
    path.write_text(("\ufeff" if bom else "") + "\n".join(lines) + "\n", encoding="utf-8")
    return path


@pytest.mark.parametrize("unit", ["N", "kgf", "gf", "lbf"])
def test_thrust_units(tmp_path, unit):
    f = np.linspace(0, 8, 30)
    p = _tyto(tmp_path / "t.csv", unit, "ESC signal (µs)", np.linspace(1000, 1700, 30), f)
    rec = read_log(p)
    ok = np.isfinite(rec.thrust_n)
    np.testing.assert_allclose(rec.thrust_n[ok], f[ok], rtol=1e-7, atol=1e-9)
    assert rec.input_unit == "us" and rec.torque_nm is not None
    assert rec.author_summary == {"Tau_c_Rise_mean": 0.011} and rec.author_fits[0].kind == "rise"


def test_dshot_and_percent_and_us(tmp_path):
    d = np.arange(0, 2000, 100)
    rec = read_log(_tyto(tmp_path / "d.csv", "gf", "ESC signal", d, d * 0.005))
    assert rec.input_unit == "dshot"
    np.testing.assert_allclose(rec.cmd_us, dshot_to_us(d))
    assert dshot_to_us(48) == 1000 and dshot_to_us(2047) == pytest.approx(2000) and dshot_to_us(0) == 1000
    assert us_to_dshot(1500.0) == pytest.approx(48 + 500 * 1999 / 1000)
    rec = read_log(_tyto(tmp_path / "p.csv", "N", "Throttle (%)", np.arange(0, 100, 5), np.arange(20) * 0.3))
    assert rec.input_unit == "percent"
    np.testing.assert_allclose(rec.cmd_us, 1000 + 10 * np.arange(0, 100, 5))
    rec = read_log(_tyto(tmp_path / "u.csv", "N", "ESC signal", np.arange(0, 20) * 30 + 1100, np.arange(20) * 0.3,
                         protocol="Standard PWM at 50Hz"))
    assert rec.input_unit == "us"
    assert command_to_us(50, "percent") == 1500


def test_plain_csv_units(tmp_path):
    p = tmp_path / "plain.csv"
    p.write_text("# a comment\ntime_s,dshot,thrust_gf,torque_nm\n0,48,0,0\n0.01,1048,500,0.05\n")
    rec = read_log(p)
    assert rec.fmt == "plain" and rec.input_unit == "dshot"
    np.testing.assert_allclose(rec.thrust_n, [0, 0.5 * G])
    np.testing.assert_allclose(rec.cmd_us, [1000, 1000 + 1000 * 1000 / 1999])


def test_ambiguous_command_unit_refused(tmp_path):
    p = _tyto(tmp_path / "a.csv", "N", "ESC signal", np.arange(0, 60, 3), np.arange(20) * 0.1)
    with pytest.raises(RecordError, match="ESC signal"):
        read_log(p)
    assert read_log(p, input_unit="percent").input_unit == "percent"


def _cli(capsys, *argv) -> tuple[int, str]:
    rc = main(["identify", *map(str, argv)])
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("content,column", [
    ("", "empty"),
    ("time_s,pwm_us,voltage\n0,1000,25\n", "thrust"),
    ("time_s,pwm_us,thrust_n\n" + "".join(f"{i * 0.01},1500,{5 + 0.01 * (i % 3)}\n" for i in range(300)), "pwm_us"),
    ("time_s,pwm_us,thrust_n\n" + "".join(f"{i * 0.01},{1000 + 100 * (i // 50)},nan\n" for i in range(300)),
     "thrust_n"),
    ("time_s,pwm_us,thrust_n\n0,1000,abc\n", "thrust_n"),
    ("Time (s),ESC signal (µs),Thrust (mN)\n0,1000,1\n", "Thrust (mN)"),
])
def test_bad_files_exit_2_naming_the_column(tmp_path, capsys, content, column):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    rc, err = _cli(capsys, p)
    assert rc == 2
    assert err.count("\n") == 1 and column in err


def test_missing_file_exit_2(tmp_path, capsys):
    rc, err = _cli(capsys, tmp_path / "nope.csv")
    assert rc == 2 and "no such file" in err


def test_nan_time_column_refused(tmp_path, capsys):
    p = tmp_path / "t.csv"
    p.write_text("time_s,pwm_us,thrust_n\n0,1000,0\n,1100,1\n0.02,1200,2\n")
    rc, err = _cli(capsys, p)
    assert rc == 2 and "time_s" in err


def test_non_monotonic_curve_warns_and_is_not_written(tmp_path, capsys):
    """A curve that falls at the top: warning, and --out refuses (exit 1) since the inverse is ambiguous."""
    rows = ["time_s,pwm_us,thrust_n"]
    levels = [1000, 1100, 1200, 1300, 1400, 1500, 1600, 1700]
    thrust = [0.0, 1.0, 3.0, 5.0, 6.0, 6.2, 5.5, 4.0]
    t = 0.0
    for _rep in range(2):
        for u, f in zip(levels + levels[::-1], thrust + thrust[::-1], strict=True):
            for _ in range(100):
                rows.append(f"{t:.3f},{u},{f}")
                t += 0.01
    p = tmp_path / "nm.csv"
    p.write_text("\n".join(rows) + "\n")
    out = tmp_path / "m.toml"
    rc = main(["identify", str(p), "--json", "--out", str(out), "--validate-fraction", "0"])
    rep = __import__("json").loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert any("not monotonic" in w for w in rep["warnings"])
    assert rc == 1 and not out.exists()
