"""``quadlink analyze`` reports the known ranks and subsystems of the seed's models."""

from __future__ import annotations

import json

from quadlink.analysis import analyze_model
from quadlink.cli.main import main
from sitl.airframe import load_airframe


def test_ranks_and_subsystems_of_the_seed_models():
    res = analyze_model(load_airframe("quad_plus"), ("imu", "rangefinder"))
    assert res["controllability_rank_full"] == 12
    assert res["controllability_rank_reduced"] == 8
    # IMU + rangefinder cannot observe horizontal position nor yaw
    assert {"pn", "pe", "psi"} <= set(res["unobservable_states"])
    assert res["observability_rank"] < 12
    subs = [set(s) for s in res["decoupled_subsystems"]]
    # height and yaw are decoupled; x is coupled to pitch, y to roll (seed 000 Model Analysis)
    for group in ({"pd", "w"}, {"psi", "r"}, {"pn", "u", "theta", "q"}, {"pe", "v", "phi", "p"}):
        assert group in subs
    assert set(res["dependencies"]["phi"]) == {"phi", "p"} and set(res["dependencies"]["theta"]) == {"theta", "q"}
    assert set(res["dependencies"]["pd"]) == {"pd", "w"}
    assert "theta" in res["dependencies"]["pn"] and "phi" in res["dependencies"]["pe"]
    assert res["seed_max_abs_diff"]["A"] < 1e-5 and res["seed_max_abs_diff"]["B"] < 1e-4


def test_gps_and_mag_make_everything_observable():
    res = analyze_model(load_airframe(), ("imu", "rangefinder", "mag", "gps"))
    assert res["observability_rank"] == 12 and res["unobservable_states"] == []


def test_cli_json_and_bad_sensor(capsys):
    assert main(["analyze", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["controllability_rank_reduced"] == 8
    assert main(["analyze", "--sensors", "sonar"]) == 2
