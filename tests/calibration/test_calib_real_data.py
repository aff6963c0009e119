"""The real Tyto exports in ../shared/data/thrust (MIT, BioRob-InFl Lab, bhabas/sar_simulation)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from calibration.fit import identify, step_summary
from calibration.readers import read_log
from quadlink.cli.main import main

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "thrust"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"real thrust-stand data not found at {DATA}")

TC = ["Motor_SO_V5__TimeConstant_Test_2023-12-13_130935.csv", "Motor_SO_V5__TimeConstant_Test_2023-12-16_130840.csv"]


@pytest.mark.parametrize("name", TC)
def test_time_constant_tests_match_the_authors(name):
    rec = read_log(DATA / name)
    assert rec.input_unit == "dshot"
    fits = [f for f in rec.author_fits if not f.rejected]
    assert len(fits) >= 8
    rise = np.median([f.time_constant_s for f in fits if f.kind == "rise"])
    decay = np.median([f.time_constant_s for f in fits if f.kind == "decay"])
    assert 0.005 < rise < 0.03 and 0.02 < decay < 0.045  # the authors' own numbers
    idn = identify(rec)
    sa = step_summary(idn.steps)
    # model-free step analysis: within ±50 % of the authors' medians (1 sample ≈ 8-15 ms here)
    assert sa["time_constant_up_s"] == pytest.approx(rise, rel=0.5)
    assert sa["time_constant_down_s"] == pytest.approx(decay, rel=0.5)
    # the fitted model: the stand's large latency (~110 ms spin-up) is found in both records
    assert 0.09 < idn.dead_time_s < 0.14
    assert any("too long for the time constants" in w for w in idn.warnings)
    if "16_130840" in name:  # 12 up / 9 down steps at ~70 Hz: time constants in the authors' range
        assert 0.005 < idn.time_constant_s < 0.027 and 0.015 < idn.time_constant_down_s < 0.05
        assert idn.dead_time_down_s == pytest.approx(sa["dead_time_down_s"], abs=0.02)
    else:  # 7 up / 3 down steps, ~16 ms between thrust samples and logger stalls: τ_up not determined — said so
        assert idn.time_constant_s < 0.027
        assert any("not determined" in w for w in idn.warnings)
    if "13_130935" in name:  # tared at rest to about -27 gf
        assert idn.thrust_offset_n == pytest.approx(-27 * 9.80665e-3, abs=0.05)


def test_steps_test_static_curve_and_gamma(capsys):
    rc = main(["identify", str(DATA / "Motor_SO_V5__StepsTest_Collated.csv"), "--json", "--mass-kg", "1.2"])
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0
    assert rep["input_unit"] == "dshot" and rep["time_constant_s"] is None
    assert rep["gamma"] == pytest.approx(0.0114, rel=0.03)
    assert any("not identifiable" in w for w in rep["warnings"])
    assert rep["fit"]["r2"] > 0.995
    # steady thrust at DShot 1500 about 0.93-0.98 kgf
    p = np.array(rep["poly"])
    assert np.polyval(p, 1500) == pytest.approx(0.95 * 9.80665, rel=0.05)
    assert rep["exports"] is None  # no time constant: no model to export without --tau-s


def test_steps_test_export_with_given_tau(tmp_path, capsys):
    out = tmp_path / "motor.toml"
    rc = main(["identify", str(DATA / "Motor_SO_V5__StepsTestV2_2023-12-14_111824.csv"), "--out", str(out),
               "--tau-s", "0.011", "--tau-down-s", "0.031"])
    assert rc == 0 and "[motor]" in out.read_text()


def test_manual_log_in_us(capsys):
    rc = main(["identify", str(DATA / "Motor_SO_V5__Log_2023-12-11_143735.csv"), "--json"])
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and rep["input_unit"] == "us"
    assert any("no steps" in w for w in rep["warnings"])
