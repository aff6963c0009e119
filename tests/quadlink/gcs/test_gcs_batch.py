"""``quadlink batch``: reproducible randomized airframes, the plant/controller split, a 2-job summary."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadlink.cli.main import main
from quadlink.gcs.batch import Perturbation, RunSpec, draw_specs, perturb_airframe, summarize
from sitl.airframe import load_airframe


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 20), seed=st.integers(0, 2**31), pct=st.floats(0, 50), noise=st.floats(0.1, 5))
def test_specs_reproducible_and_bounded(n, seed, pct, noise):
    pert = Perturbation(pct, pct, pct, noise)
    a, b = draw_specs(n, 4, pert, seed), draw_specs(n, 4, pert, seed)
    assert a == b and [s.index for s in a] == list(range(n))
    for s in a:
        assert abs(s.mass_factor - 1) <= pct / 100 + 1e-12
        assert all(abs(f - 1) <= pct / 100 + 1e-12 for f in s.inertia_factors + s.thrust_factors)
        assert len(s.thrust_factors) == 4 and min(1, noise) - 1e-12 <= s.noise_scale <= max(1, noise) + 1e-12


def test_perturbed_airframe():
    af = load_airframe("quad_x_450")
    j0, ts0 = af.inertia_kg_m2.copy(), af.thrust_scale.copy()
    spec = RunSpec(0, 1, 1.1, (0.9, 1.0, 1.2), (1.0, 0.95, 1.05, 1.0), 2.0)
    p = perturb_airframe(af, spec, base_mass_factor=1.2)
    assert p.mass_kg == pytest.approx(af.mass_kg * 1.2 * 1.1)
    assert np.allclose(np.diag(p.inertia_kg_m2), np.diag(j0) * [0.9, 1.0, 1.2])
    assert np.allclose(p.inertia_kg_m2, p.inertia_kg_m2.T) and np.all(np.linalg.eigvalsh(p.inertia_kg_m2) > 0)
    assert np.allclose(p.thrust_scale, ts0 * [1.0, 0.95, 1.05, 1.0])
    from sitl.sensors.imu import ImuConfig

    assert p.sensors["imu"]["gyro_noise_density_rad_s_rthz"] == pytest.approx(
        2 * af.sensors.get("imu", {}).get("gyro_noise_density_rad_s_rthz", ImuConfig().gyro_noise_density_rad_s_rthz))
    # the loaded airframe is untouched
    assert np.array_equal(af.inertia_kg_m2, j0) and np.array_equal(af.thrust_scale, ts0)
    assert "gyro_noise_density_rad_s_rthz" not in af.sensors.get("imu", {})
    with pytest.raises(ValueError, match="mass_pct"):
        Perturbation(mass_pct=150)


def test_plant_flies_perturbed_controller_nominal():
    from quadlink.sim.runner import ClosedLoop
    from quadlink.sim.scenarios import make_scenario

    af = load_airframe("quad_x_450")
    heavy = perturb_airframe(af, RunSpec(0, 0, 1.3, (1, 1, 1), (1, 1, 1, 1), 1.0))
    loop = ClosedLoop(af, make_scenario("hover"), true_airframe=heavy)
    assert loop.true_airframe is heavy and loop.airframe is af
    assert loop.plant.airframe.mass_kg == pytest.approx(1.3 * af.mass_kg)


def test_summary_statistics():
    rs = [{"crashed": False, "tilt_max_deg": float(v), "attitude_estimate_rms_deg": {"roll": v / 10},
           "settling_time_s": None, "spec": {"index": i}} for i, v in enumerate([1, 2, 3, 10])]
    rs.append({"crashed": True, "tilt_max_deg": 90.0, "spec": {"index": 4}})
    s = summarize(rs)
    t = s["metrics"]["tilt_max_deg"]
    assert t["worst"] == 90 and t["worst_run"] == 4 and t["n"] == 5 and t["mean"] == pytest.approx(106 / 5)
    assert t["p95"] == pytest.approx(np.percentile([1, 2, 3, 10, 90], 95))
    assert s["metrics"]["attitude_estimate_rms_deg.roll"]["worst"] == 1.0
    assert s["crashes"] == 1 and s["crashed_runs"] == [4] and "settling_time_s" not in s["metrics"]


def test_batch_cli_two_jobs(tmp_path, capsys):
    runs = tmp_path / "runs.jsonl"
    rc = main(["batch", "--runs", "3", "--jobs", "2", "--duration", "4", "--mass-pct", "15", "--noise-scale", "2",
               "--seed", "5", "--runs-out", str(runs), "--json"])
    out = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert rc == 0 and out["runs"] == 3 and out["crashes"] == 0 and out["errors"] == 0
    m = out["metrics"]["altitude_estimate_rms_m"]
    assert m["n"] == 3 and m["mean"] <= m["p95"] <= m["worst"]
    lines = [json.loads(x) for x in runs.read_text().splitlines()]
    specs = draw_specs(3, 4, Perturbation(15, 10, 5, 2.0), 5)
    assert [r["spec"]["seed"] for r in lines] == [s.seed for s in specs]  # in spec order, reproducible
    assert len({r["altitude_estimate_rms_m"] for r in lines}) == 3  # different airframes/seeds -> different runs
    assert main(["batch", "--runs", "0"]) == 2
