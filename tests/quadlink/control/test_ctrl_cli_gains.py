"""``quadlink gains``: K, Q, R and closed-loop poles, human-readable and ``--json``."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from quadlink.cli.main import main


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def test_gains_json_lqr(capsys):
    assert main(["gains", "--json"]) == 0
    g = _last_json(capsys.readouterr().out)
    assert g["controller"] == "lqr" and g["airframe"] == "quad_x_450"
    K, Q, R = np.array(g["K"]), np.array(g["Q"]), np.array(g["R"])
    n = len(g["states"])
    assert K.shape == (4, n) and Q.shape == (n, n) and R.shape == (4, 4)
    poles = np.array(g["poles_z"])
    assert poles.shape == (n, 2) and np.all(np.hypot(poles[:, 0], poles[:, 1]) < 1)
    assert np.all(np.array(g["poles_s"])[:, 0] < 0)


@pytest.mark.parametrize("name", ["pd", "pid"])
def test_gains_json_pd_pid_plus_airframe(capsys, name):
    assert main(["gains", "--controller", name, "--airframe", "quad_plus", "--rate-hz", "500", "--json"]) == 0
    g = _last_json(capsys.readouterr().out)
    assert g["controller"] == name and g["airframe"] == "quad_plus" and g["rate_hz"] == 500.0
    assert g["Q"] is None and "channels" in g


def test_gains_human_readable(capsys):
    assert main(["gains"]) == 0
    out = capsys.readouterr().out
    assert "K (u = -K·x" in out and "Q diagonal" in out and "R diagonal" in out and "poles" in out


def test_gains_bad_input_exits_2(capsys, tmp_path):
    assert main(["gains", "--airframe", "no_such_frame"]) == 2
    bad = tmp_path / "c.toml"
    bad.write_text("[lqr]\nmax_hight_m = 0.1\n")
    assert main(["gains", "--config", str(bad)]) == 2
    assert "max_hight_m" in capsys.readouterr().err
    assert main(["gains", "--config", str(tmp_path / "missing.toml")]) == 2
    assert main(["gains", "--rate-hz", "-5"]) == 2
    good = tmp_path / "ok.toml"
    good.write_text("[lqr]\nmax_height_m = 0.2\n")
    assert main(["gains", "--config", str(good), "--json"]) == 0
    assert _last_json(capsys.readouterr().out)["Q"][0][0] == pytest.approx(25.0)


def test_gains_entry_point_subprocess():
    proc = subprocess.run([sys.executable, "-m", "quadlink.cli.main", "gains", "--json"], capture_output=True,
                          text=True, timeout=120, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr
    assert "K" in _last_json(proc.stdout)
