"""SensorSuite: configuration from the airframe + overrides, multi-rate schedule, batch = per-event, seeds."""

from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.airframe import airframe_from_dict, load_airframe, resolve_airframe_path
from sitl.config import ConfigError
from sitl.samples import BaroSample, GpsSample, ImuSample, MagSample, RangeSample
from sitl.sensors import SENSOR_NAMES, SensorSuite, synthetic_batch
from sitl.sensors._common import Stream

KINDS = {ImuSample: "imu", RangeSample: "rangefinder", BaroSample: "baro", MagSample: "magnetometer",
         GpsSample: "gps"}


def airframe_with_sensors(sensors: dict):
    with open(resolve_airframe_path("quad_x_450"), "rb") as fh:
        data = tomllib.load(fh)
    data["sensors"] = sensors
    return airframe_from_dict(data)


def moving_batch(seconds: float = 2.0, hz: float = 1000.0, t0: float = 0.0):
    t = t0 + np.arange(int(round(seconds * hz))) / hz
    return synthetic_batch(
        t, pos_ned_m=np.c_[np.sin(t), 0.5 * t, -1.0 - 0.5 * t], euler_rad=np.c_[0.2 * np.sin(3 * t), 0.1 * t, t],
        vel_ned_m_s=np.c_[np.cos(t), 0.5 + 0 * t, -0.5 + 0 * t], body_rates_frd_rad_s=np.c_[np.cos(t), t, 0 * t],
    )


def by_kind(samples) -> dict[str, list]:
    out = {n: [] for n in SENSOR_NAMES}
    for s in samples:
        out[KINDS[type(s)]].append(s)
    return out


def test_default_rates_and_schedule_in_closed_loop_stepping():
    suite = SensorSuite(load_airframe(), seed=1)
    assert suite.rates_hz == {"imu": 500.0, "rangefinder": 25.0, "baro": 50.0, "magnetometer": 50.0, "gps": 10.0}
    batch = moving_batch(1.0, hz=2000.0)
    got, t_index = [], 0
    # the closed loop steps the plant to next_time_s; here the "plant" is a 2 kHz record
    while suite.next_time_s < 1.0:
        t_index = int(np.searchsorted(batch.time_s, suite.next_time_s - 1e-12))
        got += suite.poll(batch.at(t_index))
    counts = {k: len(v) for k, v in by_kind(got).items()}
    assert counts == {"imu": 500, "rangefinder": 25, "baro": 50, "magnetometer": 50, "gps": 10}
    imu_t = np.array([s.time_s for s in by_kind(got)["imu"]])
    np.testing.assert_allclose(np.diff(imu_t), 0.002, atol=1e-12)


def test_poll_emits_at_most_one_sample_per_sensor_and_never_early():
    suite = SensorSuite(seed=0)
    batch = moving_batch(0.1)
    assert [type(s) for s in suite.poll(batch.at(0))] == [ImuSample, RangeSample, BaroSample, MagSample, GpsSample]
    assert suite.poll(batch.at(1)) == []  # 1 ms later: nothing due (IMU every 2 ms)
    assert suite.next_time_s == pytest.approx(0.002)
    late = suite.poll(batch.at(50))  # 50 ms: one of each due sensor, not a burst of missed ones
    assert sorted(KINDS[type(s)] for s in late) == ["baro", "imu", "magnetometer", "rangefinder"]


def test_batch_path_equals_per_event_path_for_all_sensors_with_faults_on():
    over = {"imu": {"spike_prob": 0.02}, "rangefinder": {"dropout_prob": 0.1, "outlier_prob": 0.1}}
    a, b = SensorSuite(seed=11, overrides=over), SensorSuite(seed=11, overrides=over)
    batch = moving_batch(3.0)
    arrs = a.sample_batch(batch)
    ev = by_kind(s for i in range(batch.time_s.size) for s in b.poll(batch.at(i)))
    for name in SENSOR_NAMES:
        objs, rows = ev[name], a.samples_from_batch(name, arrs[name])
        assert len(objs) == len(rows) == len(arrs[name]) > 0
        for x, y in zip(objs, rows, strict=True):
            for f in dataclasses.fields(x):
                u, v = getattr(x, f.name), getattr(y, f.name)
                if isinstance(u, (np.ndarray, float)):
                    np.testing.assert_allclose(u, v, rtol=0, atol=1e-9, equal_nan=True, err_msg=f"{name}.{f.name}")
                else:
                    assert u == v, (name, f.name)


def test_mixing_paths_continues_the_same_streams_and_schedule():
    batch = moving_batch(2.0)
    first, second = moving_batch(1.0), moving_batch(1.0, t0=1.0)
    whole = SensorSuite(seed=3).sample_batch(batch)
    mixed = SensorSuite(seed=3)
    ev = [s for i in range(first.time_s.size) for s in mixed.poll(first.at(i))]
    rest = mixed.sample_batch(second)
    n_imu = sum(isinstance(s, ImuSample) for s in ev)
    assert n_imu + len(rest["imu"]) == len(whole["imu"])
    np.testing.assert_allclose(rest["imu"]["gyro_frd_rad_s"], whole["imu"]["gyro_frd_rad_s"][n_imu:], atol=1e-9)
    np.testing.assert_allclose(rest["gps"]["lat_deg"], whole["gps"]["lat_deg"][-len(rest["gps"]):], atol=1e-12)


def test_seed_determinism_and_per_sensor_independence():
    batch = moving_batch(1.0)
    a, b, c = (SensorSuite(seed=s).sample_batch(batch) for s in (5, 5, 6))
    for n in SENSOR_NAMES:
        np.testing.assert_array_equal(a[n], b[n])
    assert not np.allclose(a["imu"]["gyro_frd_rad_s"], c["imu"]["gyro_frd_rad_s"])
    assert not np.allclose(a["baro"]["pressure_hpa"], c["baro"]["pressure_hpa"])
    # a suite without the other sensors gives the IMU exactly the same stream
    alone = SensorSuite(seed=5, enabled={"imu"}).sample_batch(batch)
    assert list(alone) == ["imu"]
    np.testing.assert_array_equal(alone["imu"], a["imu"])


def test_airframe_tables_merge_with_overrides_and_share_the_home():
    af = airframe_with_sensors({"imu": {"rate_hz": 250.0, "spike_prob": 0.5},
                                "gps": {"home_lat_deg": -33.9, "home_lon_deg": 18.4, "home_alt_m": 10.0}})
    suite = SensorSuite(af, overrides={"imu": {"spike_prob": 0.0}, "baro": {"drift_sigma_pa": 0.0}})
    assert suite["imu"].config.rate_hz == 250.0 and suite["imu"].config.spike_prob == 0.0
    assert suite["baro"].config.home_alt_m == 10.0 and suite["baro"].config.drift_sigma_pa == 0.0
    assert (suite["magnetometer"].config.lat_deg, suite["magnetometer"].config.lon_deg) == (-33.9, 18.4)
    assert suite["magnetometer"].field_ned_gauss[2] < 0  # southern hemisphere: the field points up
    own = SensorSuite(af, overrides={"baro": {"home_alt_m": 100.0}})
    assert own["baro"].config.home_alt_m == 100.0


def test_runtime_fault_configuration():
    suite = SensorSuite(seed=0, enabled={"imu", "rangefinder"})
    suite.set_faults(rangefinder={"dropout_prob": 1.0}, imu={"spike_prob": 1.0})
    batch = moving_batch(0.2)
    arrs = suite.sample_batch(batch)
    assert not arrs["rangefinder"]["valid"].any() and arrs["imu"]["truth_spike"].all()
    suite.configure("rangefinder", dropout_prob=0.0)
    assert suite["rangefinder"].config.dropout_prob == 0.0
    with pytest.raises(ConfigError, match=r"sensors\.rangefinder\.drop_prob"):
        suite.configure("rangefinder", drop_prob=0.1)
    with pytest.raises(ConfigError, match="no sensor 'gps'"):
        suite.configure("gps", fix_type=0)


def test_config_errors_name_the_sensor_and_key():
    with pytest.raises(ConfigError, match=r"sensors\.lidar"):
        SensorSuite(airframe_with_sensors({"lidar": {}}))
    with pytest.raises(ConfigError, match=r"sensors\.imu\.gyro_noise"):
        SensorSuite(airframe_with_sensors({"imu": {"gyro_noise": 1.0}}))
    with pytest.raises(ConfigError, match=r"sensors\.baro\.bogus"):
        SensorSuite(overrides={"baro": {"bogus": 1}})
    with pytest.raises(ConfigError, match=r"sensors\.gps\.bogus"):  # checked even when the sensor is off
        SensorSuite(overrides={"gps": {"bogus": 1}}, enabled={"imu"})
    with pytest.raises(ConfigError, match="sonar"):
        SensorSuite(enabled={"imu", "sonar"})


def test_with_the_real_plant_batch_and_closed_loop_stepping():
    plant_mod = pytest.importorskip("sitl.plant")
    af = load_airframe()
    hover_us = np.full(af.n_rotors, float(af.motor.inverse_us(af.hover_thrust_per_rotor_n * 1.05)))
    plant = plant_mod.Plant(af, physics_hz=1000.0, seed=0)
    batch = plant.simulate(2.0, hover_us, record_hz=1000.0)
    arrs = SensorSuite(af, seed=2).sample_batch(batch)
    assert len(arrs["imu"]) == 1000 and len(arrs["gps"]) == 20
    # the accelerometer measures the plant's specific force: about -g (plus climb) along body z
    assert np.all(np.abs(arrs["imu"]["truth_accel_frd_m_s2"][:, 2] + 9.8) < 3.0)
    climbed = arrs["rangefinder"]["truth_range_m"][-1]
    assert climbed > 0.1 and arrs["rangefinder"]["valid"][-1]
    assert arrs["rangefinder"]["range_m"][-1] == pytest.approx(climbed, abs=0.2)
    # closed-loop style: step the plant to the suite's next due time
    plant2 = plant_mod.Plant(af, physics_hz=1000.0, seed=0)
    plant2.set_command(hover_us)
    suite = SensorSuite(af, seed=2)
    got = []
    while suite.next_time_s < 0.5:
        plant2.advance_to(suite.next_time_s)
        got += suite.poll(plant2.truth())
    counts = {k: len(v) for k, v in by_kind(got).items()}
    assert counts == {"imu": 250, "rangefinder": 13, "baro": 25, "magnetometer": 25, "gps": 5}


@settings(max_examples=40, deadline=None)
@given(ops=st.lists(st.one_of(st.just(0), st.integers(1, 9000)), min_size=1, max_size=12))
def test_stream_serves_the_same_numbers_one_by_one_or_in_blocks(ops):
    a = Stream(np.random.Generator(np.random.SFC64(3)), 6, block=4096)
    got = []
    for k in ops:
        got.append(np.array(a.one())[None, :] if k == 0 else a.take(k))
    got = np.concatenate(got)
    ref = np.random.Generator(np.random.SFC64(3)).standard_normal(got.shape)
    np.testing.assert_array_equal(got, ref)  # the rows handed out are the generator's sequence, in order


def test_rate_change_at_run_time_keeps_the_schedule_continuous():
    suite = SensorSuite(seed=0, enabled={"imu"})
    batch = moving_batch(1.0)
    n1 = len(suite.sample_batch(synthetic_batch(batch.time_s[:500]))["imu"])
    assert n1 == 250
    suite.configure("imu", rate_hz=100.0)
    assert suite.next_time_s == pytest.approx(0.5)
    later = suite.sample_batch(synthetic_batch(batch.time_s[500:]))["imu"]
    assert len(later) == 50 and later["time_s"][0] == pytest.approx(0.5)


def test_nan_or_degenerate_truth_gives_nan_or_invalid_samples_never_an_exception():
    good = synthetic_batch([0.0], pos_ned_m=[0, 0, -2.0]).at(0)
    bad_state = good.state.copy()
    bad_state[[2, 9]] = np.nan
    bad = dataclasses.replace(good, state=bad_state, quat_wxyz=np.zeros(4), vel_ned_m_s=np.full(3, np.nan))
    samples = {KINDS[type(s)]: s for s in SensorSuite(seed=0).poll(bad)}
    assert len(samples) == 5
    assert np.isnan(samples["imu"].gyro_frd_rad_s[0])
    assert samples["rangefinder"].status == "out_of_range" and not samples["rangefinder"].valid
    assert np.isnan(samples["baro"].pressure_hpa) and np.isnan(samples["magnetometer"].mag_frd_gauss).all()
    assert np.isnan(samples["gps"].alt_m)
    rows = synthetic_batch([0.0, 0.1])
    rows.quat_wxyz[:] = 0.0
    rows.state[:, 2] = np.nan
    arrs = SensorSuite(seed=0).sample_batch(rows)
    assert not arrs["rangefinder"]["valid"].any() and np.isnan(arrs["magnetometer"]["mag_frd_gauss"]).all()


def test_config_dict_round_trips_through_overrides():
    a = SensorSuite(seed=0, overrides={"imu": {"rate_hz": 400.0, "misalignment_rad": [0.01, 0.0, 0.0]}})
    cfg = a.config_dict()
    assert cfg["imu"]["rate_hz"] == 400.0 and cfg["imu"]["misalignment_rad"] == [0.01, 0.0, 0.0]
    b = SensorSuite(seed=0, overrides=cfg)
    assert b.config_dict() == cfg
