"""Position hold (Beard §7 eqs. 60-68 on top of the attitude/height loop) on mocap and on GPS, in closed loop."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from quadlink.cli.main import main
from quadlink.sim import ClosedLoop, make_scenario
from quadlink.sim.scenarios import Scenario
from sitl.airframe import load_airframe

AIRFRAME = load_airframe()


@pytest.fixture(scope="module")
def mocap_run():
    return ClosedLoop(AIRFRAME, make_scenario("position-hold"), seed=0).run()


def test_mocap_position_hold_rejects_the_gust(mocap_run):
    m = mocap_run.metrics
    assert not m["crashed"] and m["position_source"] == "mocap"
    assert m["horizontal_rms_error_m"] < 0.12, m
    assert m["gust_max_deviation_m"] < 0.35, m
    assert m["horizontal_max_error_m"] == pytest.approx(m["gust_max_deviation_m"])  # the gust is the worst part
    assert m["altitude_rms_error_m"] < 0.02
    # the estimator tracked the position (mm-level mocap): the loop flew on the estimate
    assert m["horizontal_estimate_rms_m"] < 0.01 and m["horizontal_estimate_valid_fraction"] == 1.0
    # back home after the gust
    t, x = mocap_run.series["time_s"], mocap_run.series["truth_state"]
    last = t > t[-1] - 1.0
    assert np.max(np.hypot(x[last, 0], x[last, 1])) < 0.05


def test_without_the_position_loop_the_gust_blows_it_away(mocap_run):
    """The same gust with attitude setpoints only (the plain ``gust`` scenario) drifts far further."""
    res = ClosedLoop(AIRFRAME, make_scenario("gust"), seed=0).run()
    m = res.metrics
    x = res.series["truth_state"]
    drift = float(np.max(np.hypot(x[:, 0], x[:, 1])))
    assert "horizontal_rms_error_m" not in m  # existing scenarios report no position metrics
    assert drift > 3 * mocap_run.metrics["gust_max_deviation_m"]


def test_gps_position_hold_works_with_a_looser_bound():
    m = ClosedLoop(AIRFRAME, make_scenario("position-hold-gps"), seed=1).run().metrics
    assert not m["crashed"] and m["position_source"] == "gps"
    # the GPS error (white 0.3 m + a 1.2 m slow wander, origin at the first noisy fix) dominates
    assert m["horizontal_rms_error_m"] < 2.0, m
    assert m["horizontal_estimate_valid_fraction"] == 1.0
    assert m["tilt_max_deg"] < 25.0


def test_mocap_outage_falls_back_to_attitude_hold_and_recovers():
    sc = dataclasses.replace(make_scenario("position-hold"), name="position-hold-outage", gusts=(),
                             mocap={"outages_s": [[6.0, 8.0]], "latency_s": 0.01, "dropout_prob": 0.1})
    res = ClosedLoop(AIRFRAME, sc, seed=2).run(14.0)
    m = res.metrics
    assert not m["crashed"]
    t = res.series["time_s"]
    est = res.series["est_pos_ne_m"]
    # pos_ned_m goes invalid 0.5 s after the last fix, and valid again with the first one
    assert np.all(np.isfinite(est[(t > 4.0) & (t < 6.4)]))
    assert np.all(np.isnan(est[(t > 6.6) & (t < 7.95)]))
    assert np.all(np.isfinite(est[t > 8.1]))
    x = res.series["truth_state"]
    assert np.max(np.hypot(x[t > 12.0, 0], x[t > 12.0, 1])) < 0.1
    assert m["horizontal_max_error_m"] < 1.0


def test_scenario_validation():
    with pytest.raises(ValueError, match="position_source"):
        Scenario("x", "bad", 1.0, position_source="laser")
    with pytest.raises(ValueError, match="position target"):
        Scenario("x", "no source", 1.0, hold_position_ned_m=(0.0, 0.0))
    with pytest.raises(ValueError, match="ekf"):
        ClosedLoop(AIRFRAME, make_scenario("position-hold"), estimator="tilt")


def test_cli_json_reports_horizontal_error(capsys):
    rc = main(["sim", "--scenario", "position-hold", "--duration", "9", "--json", "--no-log"])
    assert rc == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert m["scenario"] == "position-hold" and m["horizontal_rms_error_m"] < 0.2
    assert m["horizontal_max_error_m"] >= m["horizontal_rms_error_m"]


def test_mocap_run_replays_bit_exact(tmp_path, capsys):
    """The MCAP log of a mocap run (with latency and dropouts) replays through the same code exactly."""
    from argparse import Namespace

    from quadlink.log.session import open_sim_logger

    path = tmp_path / "ph.mcap"
    sc = dataclasses.replace(make_scenario("position-hold"), mocap={"latency_s": 0.013, "dropout_prob": 0.1})
    logger = open_sim_logger(path, airframe=AIRFRAME, args=Namespace(scenario="position-hold"), signals=False,
                             process=False)
    try:
        ClosedLoop(AIRFRAME, sc, seed=4, logger=logger).run(5.0)
    finally:
        logger.close()
    rc = main(["replay", "--check", "--json", str(path)])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["inputs"]["/sensors/mocap"] > 400 and "/sensors/gps" not in out["inputs"]
    assert rc == 0 and out["ok"], out
