"""The closed loop flies every scenario with every controller, from the estimator (never from truth)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from quadlink.cli.main import main
from quadlink.sim import SCENARIOS, ClosedLoop, make_scenario
from sitl.airframe import load_airframe

AIRFRAME = load_airframe()


@pytest.mark.parametrize("controller", ["lqr", "pd", "pid"])
@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_every_scenario_flies_without_crash(scenario: str, controller: str):
    sc = make_scenario(scenario)
    duration = min(sc.default_duration_s, 12.0) if scenario != "step" else 13.0
    res = ClosedLoop(AIRFRAME, sc, controller=controller, seed=1).run(duration)
    m = res.metrics
    assert not m["crashed"], m
    assert m["tilt_max_deg"] < 45.0
    # it really took off and holds a height near the setpoint (the step scenario's 1 -> 2 m setpoint step
    # is a jump, so its RMS includes the climb transient)
    limit = 0.4 if scenario == "step" else 0.25
    assert m["altitude_rms_error_m"] is not None and m["altitude_rms_error_m"] < limit, m
    if not (controller == "pd" and scenario == "mass-mismatch"):  # seed 000's PD has no integral action
        assert m["altitude_final_error_m"] < 0.1, m


def test_hover_holds_height_and_estimates_attitude():
    res = ClosedLoop(AIRFRAME, make_scenario("hover"), seed=3).run(10.0)
    m = res.metrics
    assert m["altitude_rms_error_m"] < 0.05
    assert max(m["attitude_estimate_rms_deg"]["roll"], m["attitude_estimate_rms_deg"]["pitch"]) < 2.0
    assert m["altitude_estimate_rms_m"] < 0.1
    # before arming the vehicle sits on the ground
    t = res.series["time_s"]
    assert np.all(np.abs(res.series["truth_state"][t < 0.4, 2]) < 0.01)


def test_mass_mismatch_integral_action_removes_height_error():
    res = ClosedLoop(AIRFRAME, make_scenario("mass-mismatch"), seed=2).run(14.0)
    assert res.metrics["altitude_final_error_m"] < 0.03, res.metrics


def test_same_seed_same_run_different_seed_differs():
    a = ClosedLoop(AIRFRAME, make_scenario("hover"), seed=5).run(3.0).series["truth_state"]
    b = ClosedLoop(AIRFRAME, make_scenario("hover"), seed=5).run(3.0).series["truth_state"]
    c = ClosedLoop(AIRFRAME, make_scenario("hover"), seed=6).run(3.0).series["truth_state"]
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_cli_sim_json_and_plot(tmp_path, capsys):
    png = tmp_path / "run.png"
    rc = main(["sim", "--scenario", "step", "--duration", "12", "--json", "--no-log", "--plot", str(png)])
    out = capsys.readouterr().out.strip().splitlines()[-1]
    m = json.loads(out)
    assert rc == 0
    for key in (
        "scenario", "controller", "duration_s", "crashed", "altitude_rms_error_m", "altitude_final_error_m",
        "tilt_max_deg", "attitude_estimate_rms_deg", "altitude_estimate_rms_m", "settling_time_s",
        "overshoot_pct", "saturation_fraction", "realtime_factor",
    ):
        assert key in m
    assert set(m["attitude_estimate_rms_deg"]) == {"roll", "pitch", "yaw"}
    assert m["scenario"] == "step" and m["settling_time_s"] is not None
    assert png.stat().st_size > 10_000


def test_cli_sim_bad_input_exit_2(capsys):
    assert main(["sim", "--airframe", "no_such_airframe", "--no-log"]) == 2
    assert "no_such_airframe" in capsys.readouterr().err


def test_step_response_metrics_follow_stepinfo():
    from quadlink.sim.runner import step_response

    t = np.arange(0.0, 2.0, 0.004)
    y = 10.2 * (1 - np.exp(-t / 0.05))  # final value 10.2 (a 0.2 offset), first order: no overshoot
    settle, over, offset = step_response(t, y, 0.0, 2.0, 0.0, 10.0)
    assert abs(settle - 0.05 * np.log(50.0)) < 0.01 and over == 0.0 and abs(offset - 0.2) < 1e-6
    y2 = 10.0 * (1 - np.exp(-t / 0.05) * np.cos(20 * t))  # underdamped: overshoots
    _, over2, _ = step_response(t, y2, 0.0, 2.0, 0.0, 10.0)
    assert over2 > 1.0


def test_cli_track_target_reports_both_runs(capsys):
    assert main(["sim", "--scenario", "track-target", "--duration", "5", "--json", "--no-log"]) == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert m["scenario"] == "track-target" and not m["crashed"]
    assert set(m["tracking_rms_error_m"]) == {"feedforward", "no_feedforward"}
    assert "feedforward_gain_pct" in m
