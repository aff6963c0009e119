"""EKF behaviour: accuracy on quadrotor-consistent streams, bias convergence, gating of outliers and IMU
spikes, NaN handling, configuration errors, GPS/baro/mag fusion."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from quadlink.estimation import make_estimator
from quadlink.estimation.config import load_config
from quadlink.estimation.synthetic import hover_stream, maneuver_stream, rms_attitude_deg, sustained_stream
from quadlink.samples import BaroSample, GpsSample, ImuSample, MagSample, RangeSample, StateEstimate
from sitl.config import ConfigError


def _run(est, samples, truth_times=None):
    """Feed samples; returns (times, euler) sampled at every IMU sample."""
    t, e = [], []
    for s in samples:
        est.update(s)
        if isinstance(s, ImuSample):
            t.append(s.time_s)
            e.append(est.estimate().euler_rad)
    return np.array(t), np.array(e)


@pytest.fixture(scope="module")
def maneuver():
    return maneuver_stream(30.0, seed=11)


@pytest.fixture(scope="module")
def hover():
    return hover_stream(30.0, seed=5)


def test_roll_pitch_rms_below_one_degree_on_maneuvers_with_defaults(maneuver):
    ekf = make_estimator("ekf")
    _, e = _run(ekf, maneuver.samples(range_=False, baro=False, mag=False))
    m = maneuver.time_s > 0.5
    r = rms_attitude_deg(e[m], maneuver.truth_euler_rad[m])
    assert r["roll_pitch"] < 1.0, r
    est = ekf.estimate()
    assert est.healthy and est.rejected["accel"] < 10
    assert isinstance(est, StateEstimate) and len(est.cov_diag) == len(est.state_names) == 16


def test_sustained_acceleration_drag_model_beats_gravity_model_and_tilt():
    s = sustained_stream(seed=2)
    m = s.time_s > 0.5
    res = {}
    for name, cfg in (("ekf", None), ("gravity", {"accel_model": "gravity"}), ("tilt", None)):
        est = make_estimator("tilt" if name == "tilt" else "ekf", config=cfg)
        _, e = _run(est, s.imu_samples())
        res[name] = rms_attitude_deg(e[m], s.truth_euler_rad[m])["roll_pitch"]
    # the accelerometer of an accelerating multirotor does not see gravity (Beard §5.2)
    assert res["ekf"] < 1.0 and res["gravity"] > 2 * res["ekf"] and res["tilt"] > 3.0, res


def test_full_sensor_set_height_and_heading(maneuver):
    ekf = make_estimator("ekf")
    hs = []
    for s in maneuver.samples():
        ekf.update(s)
        if isinstance(s, ImuSample):
            hs.append((ekf.estimate().pd_m, ekf.estimate().euler_rad[2]))
    hs = np.array(hs)
    m = maneuver.time_s > 1.0
    pd_rms = float(np.sqrt(np.mean((hs[m, 0] - maneuver.truth_pos_ned_m[m, 2]) ** 2)))
    yaw_err = (hs[m, 1] - maneuver.truth_euler_rad[m, 2] + np.pi) % (2 * np.pi) - np.pi
    est = ekf.estimate()
    assert pd_rms < 0.1, pd_rms
    assert math.degrees(float(np.sqrt(np.mean(yaw_err ** 2)))) < 3.0
    assert set(est.nis) >= {"accel", "range", "baro", "mag"}
    assert all(np.isfinite(v) for v in est.nis.values())
    # the baro offset state absorbed the 400 m home altitude
    assert abs(ekf.xs[14] - 400.0) < 1.0


def test_gyro_bias_converges_at_hover(hover):
    ekf = make_estimator("ekf")
    for s in hover.samples(range_=False, baro=False):
        ekf.update(s)
    err = ekf.estimate().gyro_bias_frd_rad_s - hover.gyro_bias_frd_rad_s
    # gyro noise 0.005 rad/s/√Hz over 30 s bounds the bias to ~0.001 rad/s (1σ)
    assert np.all(np.abs(err) < 0.004), err
    sd = np.sqrt(ekf.estimate().cov_diag[3:6])
    assert np.all(sd < 0.004)


def _settled(hover, seconds=5.0):
    ekf = make_estimator("ekf")
    samples = [s for s in hover.samples(baro=False, mag=False) if s.time_s <= seconds]
    for s in samples:
        ekf.update(s)
    return ekf, samples[-1].time_s


def test_range_outlier_rejected_and_counted(hover):
    ekf, t = _settled(hover)
    pd0 = ekf.estimate().pd_m
    before = ekf.estimate().rejected["range"]
    est = ekf.correct(RangeSample(t + 0.001, 0.4, True))  # truth 2.0 m
    assert est.rejected["range"] == before + 1
    assert abs(est.pd_m - pd0) < 1e-9
    assert est.nis["range"] > 100
    # a consistent sample afterwards is used
    est = ekf.correct(RangeSample(t + 0.002, 2.0, True))
    assert est.rejected["range"] == before + 1 and est.nis["range"] < 10


def test_persistent_range_step_is_accepted_after_reset_count(hover):
    ekf, t = _settled(hover)
    n = ekf.config.gate_reset_count
    for k in range(n + 3):
        ekf.correct(RangeSample(t + 0.001 * (k + 1), 3.0, True))  # e.g. flew off a ledge: new ground level
    est = ekf.estimate()
    assert est.rejected["range"] == n
    assert est.rejected["resets"] == 1 and est.pd_m == pytest.approx(-3.0, abs=0.05)


@pytest.mark.parametrize("which", ["gyro", "accel"])
def test_imu_spike_does_not_move_attitude(hover, which):
    ekf, t = _settled(hover)
    e0 = ekf.estimate().euler_rad.copy()
    spike = np.array([25.0, -25.0, 25.0])
    g, a = np.array([0.01, -0.01, 0.01]), np.array([0.0, 0.0, -9.80665])
    if which == "gyro":
        g = g + spike
    else:
        a = a + 4 * spike
    ekf.predict(ImuSample(t + 0.0025, g, a))
    ekf.predict(ImuSample(t + 0.005, np.array([0.01, -0.01, 0.01]), np.array([0.0, 0.0, -9.80665])))
    est = ekf.estimate()
    assert np.max(np.abs(np.degrees(est.euler_rad - e0))) < 0.1
    assert est.rejected[f"{which}_spike"] == 1


def test_nan_samples_dropped_counted_never_in_state(hover):
    ekf, t = _settled(hover)
    nan3 = np.full(3, np.nan)
    ekf.predict(ImuSample(t + 0.001, nan3, np.zeros(3)))
    ekf.predict(ImuSample(t + 0.002, np.zeros(3), np.array([0.0, np.nan, -9.8])))
    ekf.predict(ImuSample(float("nan"), np.zeros(3), np.zeros(3)))
    ekf.correct(RangeSample(t + 0.003, float("nan"), True))
    ekf.correct(RangeSample(t + 0.003, 1.0, False, status="dropout"))
    ekf.correct(BaroSample(t + 0.003, float("nan"), 15.0, float("nan")))
    ekf.correct(MagSample(t + 0.003, nan3))
    est = ekf.correct(GpsSample(t + 0.003, float("nan"), 8.5, 400.0, np.zeros(3)))
    r = est.rejected
    assert r["imu_nan"] == 2 and r["imu_time"] == 1 and r["range_invalid"] == 2
    assert r["baro_nan"] == 1 and r["mag_nan"] == 1 and r["gps_nan"] == 1
    assert np.all(np.isfinite(ekf.xs)) and np.all(np.isfinite(ekf.P)) and est.healthy
    # the filter goes on normally after the gap the NaN IMU samples left
    ekf.predict(ImuSample(t + 0.01, np.array([0.01, -0.01, 0.01]), np.array([0.0, 0.0, -9.80665])))
    assert ekf.estimate().healthy and ekf.estimate().time_s == pytest.approx(t + 0.01)


def test_malformed_samples_dropped_not_raised(hover):
    ekf, t = _settled(hover)
    ekf.predict(ImuSample(t + 0.001, np.zeros(2), np.zeros(3)))
    ekf.predict(ImuSample(t + 0.002, "x", np.zeros(3)))
    ekf.correct(MagSample(t + 0.003, np.zeros(2)))
    est = ekf.correct(GpsSample(t + 0.003, 47.4, 8.5, 400.0, np.zeros(2)))
    assert est.rejected["malformed"] == 4 and est.healthy and np.all(np.isfinite(ekf.xs))


def test_out_of_order_and_duplicate_imu_counted(hover):
    ekf, t = _settled(hover)
    s = ImuSample(t, np.zeros(3), np.array([0.0, 0.0, -9.8]))
    ekf.predict(s)
    ekf.predict(dataclasses.replace(s, time_s=t - 0.1))
    assert ekf.estimate().rejected["imu_time"] == 2


def _fly_with_gps(ekf, maneuver):
    """Feed the stream plus 10 Hz GPS from its truth; returns position/velocity errors after 5 s."""
    lat0, lon0, r_e = 47.4, 8.5, 6378137.0
    gps_every = 40  # 10 Hz
    errs = []
    for s in maneuver.samples(baro=False):
        ekf.update(s)
        if isinstance(s, ImuSample):
            k = int(round(s.time_s * 400)) - 1
            if k % gps_every == 0:
                p, v = maneuver.truth_pos_ned_m[k], maneuver.truth_vel_ned_m_s[k]
                lat = lat0 + math.degrees(p[0] / r_e)
                lon = lon0 + math.degrees(p[1] / (r_e * math.cos(math.radians(lat0))))
                est = ekf.correct(GpsSample(s.time_s, lat, lon, 400.0 - p[2], v.copy(), eph_m=0.5, epv_m=0.8))
                if s.time_s > 5.0:
                    errs.append(np.concatenate([est.pos_ned_m[:2] - (p[:2] - maneuver.truth_pos_ned_m[0, :2]),
                                                est.vel_ned_m_s - v]))
    return np.array(errs)


def test_gps_position_and_velocity(maneuver):
    errs = _fly_with_gps(make_estimator("ekf"), maneuver)
    assert np.all(np.isfinite(errs))
    assert np.sqrt(np.mean(errs[:, :2] ** 2)) < 0.5
    assert np.sqrt(np.mean(errs[:, 2:] ** 2)) < 0.3


def test_position_is_nan_without_gps(hover):
    ekf, _ = _settled(hover, 1.0)
    est = ekf.estimate()
    assert np.all(np.isnan(est.pos_ned_m[:2])) and np.isfinite(est.pd_m)


def test_config_is_strict():
    with pytest.raises(ConfigError, match="estimator.ekf.no_such_key"):
        make_estimator("ekf", config={"no_such_key": 1})
    with pytest.raises(ConfigError, match="accel_model"):
        make_estimator("ekf", config={"accel_model": "magic"})
    with pytest.raises(ConfigError, match="unknown estimator"):
        make_estimator("kalman9000")
    for name in ("ekf", "tilt", "complementary"):
        load_config(name)  # the shipped TOML is valid
    assert make_estimator("ekf", config={"ekf": {"range_sigma_m": 0.2}}).config.range_sigma_m == 0.2


def test_unknown_sample_type_is_a_type_error():
    ekf = make_estimator("ekf")
    ekf.predict(ImuSample(0.0, np.zeros(3), np.array([0.0, 0.0, -9.8])))
    with pytest.raises(TypeError):
        ekf.correct(object())


def test_wind_is_estimated_with_gps_and_keeps_attitude():
    wind = np.array([4.0, -3.0, 0.0])
    s = maneuver_stream(30.0, seed=12, wind_ned_m_s=wind)
    m = s.time_s > 0.5
    out = {}
    for est_wind in (True, False):
        ekf = make_estimator("ekf", config={"estimate_wind": est_wind})
        e = []
        orig = ekf.predict

        def predict(imu, ekf=ekf, orig=orig, e=e):
            orig(imu)
            e.append(ekf.estimate().euler_rad)

        ekf.predict = predict
        _fly_with_gps(ekf, s)
        out[est_wind] = (rms_attitude_deg(np.array(e)[m], s.truth_euler_rad[m])["roll_pitch"], ekf.wind_ned_m_s)
    assert np.allclose(out[True][1], wind, atol=0.5), out[True][1]
    assert out[True][0] < 1.0 and out[False][0] > 2 * out[True][0], out
