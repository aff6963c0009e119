"""Round trip: simulate a known Hammerstein model (seed 000 §1.3) on the stand with noise, identify it back."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.excitation import PlanSpec, make_plan
from calibration.export import autopilot_params, export_model, motor_toml, report_dict
from calibration.fit import FitOptions, identify
from calibration.poly import affine_poly_matrix, polyval_high_first
from calibration.readers import ThrustRecord
from calibration.simulate import command_segments, simulate_model, simulate_stand
from calibration.units import command_to_us, us_to_command
from calibration.validate import validate
from sitl.airframe import airframe_from_dict, load_airframe
from sitl.motors import MotorModel


@pytest.fixture(scope="module")
def truth() -> MotorModel:
    m = load_airframe("quad_x_450").motor
    return replace(m, dead_time_s=0.015, gamma_m=0.0114, _table=None)


@pytest.fixture(scope="module")
def ident(truth):
    t, u = make_plan(PlanSpec(kind="mixed", pwm_min=1000, pwm_max=1700, max_step=400, levels=12, n_random=50,
                              seed=3))
    run = simulate_stand(truth, t, u, rate_hz=200, noise_n=0.03, tare_n=-0.26, jitter=0.2, seed=4)
    rec = ThrustRecord(time_s=run.time_s, cmd=run.cmd_us, thrust_n=run.thrust_n, input_unit="us",
                       torque_nm=run.torque_nm)
    return identify(rec, FitOptions(validate_fraction=0.2))


def test_seed_difference_equation_matches_exact_lag(truth):
    """On a uniform grid with d = 0 the exact lag is F[k] = a1·F[k-1] + b0·ũ[k-1] (seed 000, ZOH form)."""
    m = replace(truth, dead_time_s=0.0, time_constant_down_s=None, _table=None)
    ts = m.sample_time_s
    t = np.arange(0, 2.0, ts)
    u = np.where(t < 0.5, 1000.0, np.where(t < 1.2, 1600.0, 1300.0))
    ct, cu, _ = command_segments(t, u)
    f = simulate_model(m, ct, cu, t)
    ut = m.static_thrust_n(u)
    ref = np.zeros_like(f)
    for k in range(1, t.size):
        ref[k] = m.a1 * ref[k - 1] + m.b0 * ut[k - 1]
    np.testing.assert_allclose(f, ref, atol=1e-9)


def test_parameters_recovered(ident, truth):
    u = np.linspace(truth.spin_threshold_us + 5, truth.pwm_max_us, 400)
    err = np.abs(ident.static_thrust_n(u) - truth.static_thrust_n(u))
    assert err.max() < 0.01 * truth.max_thrust_n
    assert ident.time_constant_s == pytest.approx(truth.time_constant_s, rel=0.05)
    assert ident.time_constant_down_s == pytest.approx(truth.time_constant_down_s, rel=0.05)
    assert ident.dead_time_s == pytest.approx(truth.dead_time_s, abs=0.001)
    assert ident.thrust_offset_n == pytest.approx(-0.26, abs=0.01)
    assert ident.gamma == pytest.approx(truth.gamma_m, rel=0.05)
    assert abs(ident.spin_threshold_us - truth.spin_threshold_us) < 60
    # the 95 % interval of τ covers the truth (noise is white here)
    se = ident.se["time_constant_s"]
    assert se is not None and abs(ident.time_constant_s - truth.time_constant_s) < 4 * se + 1e-4
    assert not any("not identifiable" in w for w in ident.warnings)


def test_validation_and_core_comparison(ident):
    val = validate(ident)
    assert val.validation_nrmse is not None and val.validation_nrmse < 0.01
    assert val.validation_r2 > 0.999
    assert val.max_plateau_error_pct < 1.5
    assert val.core_nrmse > val.nrmse  # the extensions (τ_down, dead time) explain real structure


def test_motor_toml_loads_into_model_and_airframe(ident, tmp_path):
    model = export_model(ident)
    text = motor_toml(model, "sim")
    tab = tomllib.loads(text)["motor"]
    m2 = MotorModel.from_dict(tab)
    assert m2.check() == []
    assert m2.time_constant_s == pytest.approx(ident.time_constant_s, rel=1e-9)
    base = tomllib.loads(Path(load_airframe().source).read_text())
    base["motor"] = tab
    af = airframe_from_dict(base, "test")
    assert af.motor.max_thrust_n == pytest.approx(model.max_thrust_n)


def test_exports_sane(ident):
    model = export_model(ident)
    ap = autopilot_params(model, mass_kg=1.2, rotors=4)
    assert 0.0 <= ap["THR_MDL_FAC"] <= 1.0 and ap["THR_MDL_FAC"] == ap["MOT_THST_EXPO"]
    assert ap["MOT_PWM_MIN"] == 1000 and ap["MOT_PWM_MAX"] == 1700
    assert 0.0 < ap["MOT_SPIN_MIN"] < 0.3
    h = ap["hover"]
    assert h["reachable"] and model.static_thrust_n(h["cmd_us"]) == pytest.approx(1.2 * 9.80665 / 4, rel=1e-3)
    assert h["cmd_normalized"] == pytest.approx((h["cmd_us"] - 1000) / 700)
    rep = report_dict(ident, validate(ident), 1.2, 4)
    for k in ("input_unit", "poly", "a0", "a1", "b0", "sample_time_s", "time_constant_s", "time_constant_down_s",
              "dead_time_s", "gamma", "thrust_offset_n", "fit", "warnings", "se", "exports"):
        assert k in rep
    assert rep["b0"] == pytest.approx(1 - rep["a1"])


def test_no_steps_warns_and_clipping_warns(truth):
    # slow ramp only: no steps
    t = np.arange(0, 30, 0.005)
    u = np.round(1000 + 700 * np.clip(t / 25, 0, 1), -1)
    ct, cu, _ = command_segments(t, u)
    y = simulate_model(truth, ct, cu, t) + np.random.default_rng(0).normal(0, 0.02, t.size)
    idn = identify(ThrustRecord(time_s=t, cmd=u, thrust_n=y, input_unit="us"))
    assert any("no steps" in w for w in idn.warnings)
    # clipped load cell
    tp, up = make_plan(PlanSpec(kind="staircase", levels=6, hold_s=1.0))
    run = simulate_stand(truth, tp, up, noise_n=0.02, clip_n=6.0, seed=1)
    idn = identify(ThrustRecord(time_s=run.time_s, cmd=run.cmd_us, thrust_n=run.thrust_n, input_unit="us"))
    assert any("clipped" in w for w in idn.warnings)


def test_too_few_levels_and_low_rate_warn(truth):
    t = np.arange(0, 12, 0.02)  # 50 Hz for τ = 11 ms
    u = np.select([t < 2, t < 4, t < 6, t < 8, t < 10], [1000, 1400, 1000, 1600, 1000], 1400).astype(float)
    ct, cu, _ = command_segments(t, u)
    y = simulate_model(truth, ct, cu, t) + np.random.default_rng(0).normal(0, 0.02, t.size)
    idn = identify(ThrustRecord(time_s=t, cmd=u, thrust_n=y, input_unit="us"), FitOptions(validate_fraction=0.0))
    assert any("too few" in w for w in idn.warnings)
    assert any("too long for the time constants" in w for w in idn.warnings)



@settings(max_examples=50, deadline=None)
@given(c=st.lists(st.floats(-5, 5), min_size=4, max_size=4), a=st.floats(0.1, 10), b=st.floats(-3, 3),
       v=st.floats(-2, 2))
def test_affine_poly_matrix_is_composition(c, a, b, v):
    raw = affine_poly_matrix(a, b) @ np.array(c)
    assert polyval_high_first(raw, v) == pytest.approx(polyval_high_first(np.array(c), a * v + b), rel=1e-9,
                                                       abs=1e-7)


@settings(max_examples=50, deadline=None)
@given(us=st.floats(1000, 2000), unit=st.sampled_from(["us", "dshot", "percent"]))
def test_command_unit_round_trip(us, unit):
    assert command_to_us(us_to_command(us, unit), unit) == pytest.approx(us, abs=1e-9)
