"""GPS: flat-earth lat/lon from NED, velocity, white + correlated position error, fix quality."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.config import ConfigError
from sitl.sensors import Gps, GpsConfig, geodetic_to_ned, ned_to_geodetic, synthetic_batch, synthetic_truth

EXACT = dict(pos_noise_h_m=0.0, pos_noise_v_m=0.0, drift_h_m=0.0, drift_v_m=0.0, vel_noise_h_m_s=0.0,
             vel_noise_v_m_s=0.0)


def gps(seed: int = 0, **kw) -> Gps:
    return Gps.from_table(kw, seed=seed)


def test_home_and_offsets_against_known_degree_lengths():
    s = gps(**EXACT)
    c = GpsConfig()
    home = s.measure(synthetic_truth())
    assert (home.lat_deg, home.lon_deg, home.alt_m) == (c.home_lat_deg, c.home_lon_deg, c.home_alt_m)
    # degree lengths from the standard WGS84 series (m per degree), raised to the home altitude
    phi = math.radians(c.home_lat_deg)
    lat_len = (111132.954 - 559.822 * math.cos(2 * phi) + 1.175 * math.cos(4 * phi)) * (1 + c.home_alt_m / 6.370e6)
    lon_len = (111412.84 * math.cos(phi) - 93.5 * math.cos(3 * phi) + 0.118 * math.cos(5 * phi)) * (
        1 + c.home_alt_m / 6.390e6)
    north = s.measure(synthetic_truth(pos_ned_m=[1000.0, 0.0, -20.0]))
    assert 1000.0 / (north.lat_deg - c.home_lat_deg) == pytest.approx(lat_len, rel=5e-5)
    assert north.lon_deg == pytest.approx(c.home_lon_deg, abs=1e-12) and north.alt_m == pytest.approx(508.0)
    east = s.measure(synthetic_truth(pos_ned_m=[0.0, 1000.0, 0.0]))
    assert 1000.0 / (east.lon_deg - c.home_lon_deg) == pytest.approx(lon_len, rel=5e-5)


@settings(max_examples=60, deadline=None)
@given(n=st.floats(-5000, 5000), e=st.floats(-5000, 5000), d=st.floats(-500, 50), lat0=st.floats(-80, 80))
def test_geodetic_round_trip(n, e, d, lat0):
    lat, lon, alt = ned_to_geodetic(np.array([n, e, d]), lat0, 10.0, 300.0)
    np.testing.assert_allclose(geodetic_to_ned(lat, lon, alt, lat0, 10.0, 300.0), [n, e, d], atol=1e-6)


def test_velocity_is_truth_plus_noise():
    s = gps(seed=2, **{**EXACT, "vel_noise_h_m_s": 0.05, "vel_noise_v_m_s": 0.1})
    arr = s.sample_batch(synthetic_batch(np.arange(5000) / 10.0, vel_ned_m_s=[1.0, -2.0, 0.5]))
    np.testing.assert_allclose(arr["vel_ned_m_s"].mean(axis=0), [1.0, -2.0, 0.5], atol=0.01)
    np.testing.assert_allclose(arr["vel_ned_m_s"].std(axis=0), [0.05, 0.05, 0.1], rtol=0.06)
    np.testing.assert_allclose(arr["truth_vel_ned_m_s"], np.tile([1.0, -2.0, 0.5], (5000, 1)))


def test_white_and_correlated_position_error():
    c = dict(EXACT, pos_noise_h_m=0.3, pos_noise_v_m=0.5)
    white = gps(seed=1, **c).sample_batch(synthetic_batch(np.arange(20000) / 10.0))
    ned = geodetic_to_ned(white["lat_deg"], white["lon_deg"], white["alt_m"], 47.397742, 8.545594, 488.0)
    np.testing.assert_allclose(ned.std(axis=0), [0.3, 0.3, 0.5], rtol=0.05)
    tau = 5.0
    s = gps(seed=1, **dict(EXACT, drift_h_m=1.2, drift_v_m=2.0, drift_tau_s=tau))
    arr = s.sample_batch(synthetic_batch(np.arange(200000) / 10.0))
    d = geodetic_to_ned(arr["lat_deg"], arr["lon_deg"], arr["alt_m"], 47.397742, 8.545594, 488.0)
    np.testing.assert_allclose(d.std(axis=0), [1.2, 1.2, 2.0], rtol=0.1)
    lag = int(tau * 10)
    assert np.corrcoef(d[:-lag, 0], d[lag:, 0])[0, 1] == pytest.approx(math.exp(-1), abs=0.06)
    assert s.eph_m == pytest.approx(1.2) and s.epv_m == pytest.approx(2.0)
    assert arr["eph_m"][0] == pytest.approx(1.2)


def test_no_fix_reports_nan_and_fix_type():
    s = gps(seed=0)
    s.configure(fix_type=0, satellites=3)
    x = s.measure(synthetic_truth(pos_ned_m=[1, 2, 3]))
    assert x.fix_type == 0 and x.satellites == 3 and math.isnan(x.lat_deg) and np.isnan(x.vel_ned_m_s).all()
    np.testing.assert_allclose(x.truth_pos_ned_m, [1, 2, 3])
    arr = s.sample_batch(synthetic_batch([0.5, 0.6]))
    assert np.isnan(arr["lat_deg"]).all() and (arr["fix_type"] == 0).all()


def test_batch_and_event_paths_agree():
    t = np.arange(3000) / 1000.0
    batch = synthetic_batch(t, pos_ned_m=np.c_[3 * t, -t, -2 * t], vel_ned_m_s=[3.0, -1.0, -2.0])
    a, b = gps(seed=8), gps(seed=8)
    arr = a.sample_batch(batch)
    ev = [x for x in (b.poll(batch.at(i)) for i in range(t.size)) if x is not None]
    assert len(ev) == len(arr) == 30
    np.testing.assert_allclose([x.lat_deg for x in ev], arr["lat_deg"], rtol=0, atol=1e-13)
    np.testing.assert_allclose([x.lon_deg for x in ev], arr["lon_deg"], rtol=0, atol=1e-13)
    np.testing.assert_allclose([x.alt_m for x in ev], arr["alt_m"], rtol=0, atol=1e-9)
    np.testing.assert_allclose([x.vel_ned_m_s for x in ev], arr["vel_ned_m_s"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.drift_ned_m, b.drift_ned_m, rtol=0, atol=1e-12)
    assert a.to_samples(arr[:1])[0].lat_deg == arr["lat_deg"][0]


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"sensors\.gps\.home_lat\b"):
        gps(home_lat=3.0)
    with pytest.raises(ConfigError, match=r"sensors\.gps\.fix_type"):
        gps(fix_type=2.5)
