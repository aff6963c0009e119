"""IMU model: noise density -> per-sample σ, bias, random walk, scale error, saturation, misalignment, spikes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.config import ConfigError
from sitl.rotations import euler_to_dcm
from sitl.sensors import Imu, ImuConfig, synthetic_batch, synthetic_truth

QUIET = dict(gyro_bias_sigma_rad_s=0.0, accel_bias_sigma_m_s2=0.0, gyro_bias_walk_rad_s2_rthz=0.0,
             accel_bias_walk_m_s3_rthz=0.0, scale_error_sigma=0.0)


def imu(seed: int = 0, **kw) -> Imu:
    return Imu.from_table(kw, seed=seed)


def static_batch(seconds: float, hz: float = 1000.0, **kw):
    return synthetic_batch(np.arange(int(round(seconds * hz))) / hz, **kw)


def poll_all(sensor, batch) -> list:
    out = []
    for i in range(batch.time_s.size):
        s = sensor.poll(batch.at(i))
        if s is not None:
            out.append(s)
    return out


def test_defaults_are_the_icm42688p_datasheet_figures():
    c = ImuConfig()
    assert c.rate_hz == 500.0
    assert c.gyro_noise_density_rad_s_rthz == pytest.approx(math.radians(2.8e-3))  # 2.8 mdps/√Hz
    assert c.accel_noise_density_m_s2_rthz == pytest.approx(70e-6 * 9.80665)  # 70 µg/√Hz
    assert c.gyro_range_rad_s == pytest.approx(math.radians(2000.0))
    assert c.accel_range_m_s2 == pytest.approx(16 * 9.80665)
    assert c.gyro_sigma_rad_s == pytest.approx(c.gyro_noise_density_rad_s_rthz * math.sqrt(500.0))


@pytest.mark.parametrize("rate_hz", [250.0, 1000.0])
def test_white_noise_sigma_is_density_times_sqrt_rate_batch_path(rate_hz):
    s = imu(rate_hz=rate_hz, **QUIET)
    arr = s.sample_batch(static_batch(20.0))
    assert len(arr) == int(20 * rate_hz)
    err_g = arr["gyro_frd_rad_s"] - arr["truth_gyro_frd_rad_s"]
    err_a = arr["accel_frd_m_s2"] - arr["truth_accel_frd_m_s2"]
    sg = ImuConfig().gyro_noise_density_rad_s_rthz * math.sqrt(rate_hz)
    sa = ImuConfig().accel_noise_density_m_s2_rthz * math.sqrt(rate_hz)
    np.testing.assert_allclose(err_g.std(axis=0), sg, rtol=0.05)
    np.testing.assert_allclose(err_a.std(axis=0), sa, rtol=0.05)
    np.testing.assert_allclose(err_g.mean(axis=0), 0.0, atol=5 * sg / math.sqrt(len(arr)))


def test_white_noise_sigma_per_event_path():
    s = imu(seed=4, **QUIET)
    samples = poll_all(s, static_batch(6.0, accel_ned_m_s2=[0.5, 0.0, 0.0]))
    assert len(samples) == 3000
    err = np.array([np.r_[x.gyro_frd_rad_s - x.truth_gyro_frd_rad_s, x.accel_frd_m_s2 - x.truth_accel_frd_m_s2]
                    for x in samples])
    c = ImuConfig()
    np.testing.assert_allclose(err.std(axis=0), np.repeat([c.gyro_sigma_rad_s, c.accel_sigma_m_s2], 3), rtol=0.08)


def test_truth_fields_are_rates_and_specific_force():
    tr = synthetic_truth(0.0, euler_rad=[0.1, -0.2, 0.3], body_rates_frd_rad_s=[0.4, -0.5, 0.6])
    s = imu(**QUIET).measure(tr)
    np.testing.assert_allclose(s.truth_gyro_frd_rad_s, [0.4, -0.5, 0.6])
    R = euler_to_dcm(0.1, -0.2, 0.3)
    np.testing.assert_allclose(s.truth_accel_frd_m_s2, R.T @ [0, 0, -9.80665], atol=1e-12)  # hover: f = -Rᵀg


def test_given_constant_bias_shows_as_mean_error():
    b = [0.01, -0.02, 0.005, 0.1, -0.2, 0.3]
    s = imu(gyro_bias_rad_s=b[:3], accel_bias_m_s2=b[3:], **{**QUIET})
    arr = s.sample_batch(static_batch(10.0))
    err = np.c_[arr["gyro_frd_rad_s"] - arr["truth_gyro_frd_rad_s"],
                arr["accel_frd_m_s2"] - arr["truth_accel_frd_m_s2"]]
    c = ImuConfig()
    tol = 5 * np.repeat([c.gyro_sigma_rad_s, c.accel_sigma_m_s2], 3) / math.sqrt(len(arr))
    assert np.all(np.abs(err.mean(axis=0) - b) < tol)
    np.testing.assert_allclose(s.bias, b)  # no walk: the bias stays


def test_drawn_bias_has_configured_spread_and_is_per_seed():
    biases = np.array([Imu(ImuConfig(), seed=k).bias for k in range(400)])
    c = ImuConfig()
    np.testing.assert_allclose(biases[:, :3].std(), c.gyro_bias_sigma_rad_s, rtol=0.1)
    np.testing.assert_allclose(biases[:, 3:].std(), c.accel_bias_sigma_m_s2, rtol=0.1)
    assert not np.allclose(biases[0], biases[1])


@pytest.mark.parametrize("path", ["batch", "event"])
def test_bias_random_walk_increment_variance(path):
    kg, ka = 2e-3, 5e-2
    s = imu(**{**QUIET, "gyro_noise_density_rad_s_rthz": 0.0, "accel_noise_density_m_s2_rthz": 0.0,
               "gyro_bias_walk_rad_s2_rthz": kg, "accel_bias_walk_m_s3_rthz": ka})
    n_s = 40.0 if path == "batch" else 8.0
    batch = static_batch(n_s)
    if path == "batch":
        arr = s.sample_batch(batch)
        g, a = arr["gyro_frd_rad_s"] - arr["truth_gyro_frd_rad_s"], arr["accel_frd_m_s2"] - arr["truth_accel_frd_m_s2"]
    else:
        smp = poll_all(s, batch)
        g = np.array([x.gyro_frd_rad_s - x.truth_gyro_frd_rad_s for x in smp])
        a = np.array([x.accel_frd_m_s2 - x.truth_accel_frd_m_s2 for x in smp])
    dt = 1 / 500.0
    np.testing.assert_allclose(g[0], 0.0, atol=1e-15)  # starts at the (zero) initial bias
    rtol = 0.05 if path == "batch" else 0.1
    np.testing.assert_allclose(np.diff(g, axis=0).std(axis=0), kg * math.sqrt(dt), rtol=rtol)
    np.testing.assert_allclose(np.diff(a, axis=0).std(axis=0), ka * math.sqrt(dt), rtol=rtol)
    # a random walk: increments over k steps have k times the variance of one step
    k = 50
    np.testing.assert_allclose((g[k:] - g[:-k]).std() / (np.diff(g, axis=0).std() * math.sqrt(k)), 1.0, rtol=0.3)


def test_scale_error_and_saturation():
    s = imu(gyro_scale_error=[0.01, -0.02, 0.0], accel_scale_error=[0.0, 0.0, 0.05],
            **{**QUIET, "gyro_noise_density_rad_s_rthz": 0.0, "accel_noise_density_m_s2_rthz": 0.0})
    x = s.measure(synthetic_truth(body_rates_frd_rad_s=[1.0, 1.0, 1.0]))
    np.testing.assert_allclose(x.gyro_frd_rad_s, [1.01, 0.98, 1.0], atol=1e-12)
    np.testing.assert_allclose(x.accel_frd_m_s2, [0, 0, -9.80665 * 1.05], atol=1e-12)
    big = s.measure(synthetic_truth(body_rates_frd_rad_s=[100.0, -100.0, 1.0], accel_ned_m_s2=[0, 0, -300.0]))
    lim_g, lim_a = ImuConfig().gyro_range_rad_s, ImuConfig().accel_range_m_s2
    np.testing.assert_allclose(big.gyro_frd_rad_s, [lim_g, -lim_g, 1.0], atol=1e-12)
    assert big.accel_frd_m_s2[2] == pytest.approx(-lim_a)
    arr = s.sample_batch(synthetic_batch([0.0], body_rates_frd_rad_s=[100.0, -100.0, 1.0]))
    np.testing.assert_allclose(arr["gyro_frd_rad_s"][0], [lim_g, -lim_g, 1.0], atol=1e-12)


def test_misalignment_rotates_the_measured_vector():
    yaw = 0.02
    s = imu(misalignment_rad=[0.0, 0.0, yaw],
            **{**QUIET, "gyro_noise_density_rad_s_rthz": 0.0, "accel_noise_density_m_s2_rthz": 0.0})
    x = s.measure(synthetic_truth(body_rates_frd_rad_s=[1.0, 0.0, 0.0]))
    # the sensor frame is yawed by +yaw relative to the body: it sees body x at -yaw
    np.testing.assert_allclose(x.gyro_frd_rad_s, [math.cos(yaw), -math.sin(yaw), 0.0], atol=1e-12)
    assert np.linalg.norm(x.gyro_frd_rad_s) == pytest.approx(1.0)


def test_spikes_off_by_default_and_at_configured_rate_when_on():
    batch = static_batch(10.0)
    assert not imu().sample_batch(batch)["truth_spike"].any()
    s = imu(spike_prob=0.05, spike_gyro_rad_s=3.0, spike_accel_m_s2=20.0, **QUIET)
    arr = s.sample_batch(batch)
    frac = arr["truth_spike"].mean()
    assert 0.04 < frac < 0.06
    dev = np.abs(arr["gyro_frd_rad_s"] - arr["truth_gyro_frd_rad_s"])
    assert np.all(dev[arr["truth_spike"]] > 2.9) and np.all(dev[~arr["truth_spike"]] < 0.1)
    # switched on at run time for the sensor-faults scenario
    s2 = imu(**QUIET)
    s2.configure(spike_prob=1.0)
    assert s2.measure(synthetic_truth()).truth_spike


def test_batch_and_event_paths_agree_sample_for_sample():
    rates = np.random.default_rng(1).normal(size=(3000, 3))
    batch = synthetic_batch(np.arange(3000) / 1000.0, body_rates_frd_rad_s=rates, euler_rad=[0.1, 0.2, 0.3])
    a, b = imu(seed=9, spike_prob=0.02), imu(seed=9, spike_prob=0.02)
    arr = a.sample_batch(batch)
    ev = poll_all(b, batch)
    assert len(ev) == len(arr) == 1500
    np.testing.assert_allclose(np.array([x.gyro_frd_rad_s for x in ev]), arr["gyro_frd_rad_s"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array([x.accel_frd_m_s2 for x in ev]), arr["accel_frd_m_s2"], rtol=0, atol=1e-12)
    assert [x.truth_spike for x in ev] == arr["truth_spike"].tolist()
    np.testing.assert_allclose(a.bias, b.bias, rtol=0, atol=1e-15)
    back = a.to_samples(arr[:3])
    np.testing.assert_array_equal(back[2].gyro_frd_rad_s, arr["gyro_frd_rad_s"][2])


def test_same_seed_same_samples_different_seed_different():
    batch = static_batch(1.0)
    a, b, c = imu(seed=5).sample_batch(batch), imu(seed=5).sample_batch(batch), imu(seed=6).sample_batch(batch)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a["gyro_frd_rad_s"], c["gyro_frd_rad_s"])


def test_nan_truth_gives_nan_not_a_clipped_number():
    tr = synthetic_truth(body_rates_frd_rad_s=[math.nan, 0.0, 0.0])
    assert math.isnan(imu().measure(tr).gyro_frd_rad_s[0])


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"sensors\.imu\.gyro_noise"):
        imu(gyro_noise=1.0)
    with pytest.raises(ConfigError, match=r"sensors\.imu\.spike_prob"):
        imu(spike_prob=1.5)
    with pytest.raises(ConfigError, match=r"sensors\.imu\.gyro_bias_rad_s"):
        imu(gyro_bias_rad_s=[0.1, 0.2])
    with pytest.raises(ConfigError, match=r"sensors\.imu\.rate_hz"):
        imu(rate_hz=0)
    with pytest.raises(ConfigError, match=r"sensors\.imu\.bogus"):
        imu().configure(bogus=1)
