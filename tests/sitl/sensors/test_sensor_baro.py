"""Barometer: ISA figures, pressure altitude, white noise, Gauss-Markov drift, batch = per-event."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.config import ConfigError
from sitl.sensors import Baro, BaroConfig, synthetic_batch, synthetic_truth

EXACT = dict(pressure_noise_pa=0.0, temperature_noise_k=0.0, drift_sigma_pa=0.0)


def baro(seed: int = 0, **kw) -> Baro:
    return Baro.from_table(kw, seed=seed)


@pytest.mark.parametrize(
    "alt_m, p_hpa, t_c",
    [(0.0, 1013.25, 15.0), (500.0, 954.61, 11.75), (1000.0, 898.75, 8.5), (5000.0, 540.20, -17.5)],
)
def test_pressure_and_temperature_match_standard_atmosphere_tables(alt_m, p_hpa, t_c):
    s = baro(home_alt_m=0.0, **EXACT).measure(synthetic_truth(pos_ned_m=[0, 0, -alt_m]))
    assert s.pressure_hpa == pytest.approx(p_hpa, abs=0.02)
    assert s.temperature_c == pytest.approx(t_c, abs=1e-6)
    assert s.pressure_altitude_m == pytest.approx(alt_m, abs=1e-6)  # ISA inverse of the reading


def test_exact_sensor_reports_isa_at_home_altitude_minus_pd():
    s = baro(home_alt_m=0.0, **EXACT).measure(synthetic_truth(pos_ned_m=[0, 0, 0.0]))
    assert s.pressure_hpa == pytest.approx(1013.25) and s.temperature_c == pytest.approx(15.0)
    s = baro(**EXACT).measure(synthetic_truth(pos_ned_m=[0, 0, -512.0]))  # default home 488 m AMSL
    assert s.pressure_hpa == pytest.approx(898.746, abs=0.01)
    assert s.pressure_altitude_m == pytest.approx(1000.0, abs=1e-6)
    assert s.truth_pressure_hpa == s.pressure_hpa


def test_white_noise_sigma_and_altitude_scatter():
    s = baro(seed=3, drift_sigma_pa=0.0)
    arr = s.sample_batch(synthetic_batch(np.arange(20000) / 50.0, pos_ned_m=[0, 0, -10.0]))
    c = BaroConfig()
    err_pa = (arr["pressure_hpa"] - arr["truth_pressure_hpa"]) * 100
    assert err_pa.std() == pytest.approx(c.pressure_noise_pa, rel=0.05)
    assert abs(err_pa.mean()) < 5 * c.pressure_noise_pa / math.sqrt(len(arr))
    # ~0.1 m of altitude per 1.2 Pa near 500 m
    assert arr["pressure_altitude_m"].std() == pytest.approx(c.pressure_noise_pa / (1.2 * 9.80665 * 0.95), rel=0.1)


def test_drift_is_first_order_gauss_markov():
    tau, sig = 2.0, 4.0
    s = baro(seed=1, pressure_noise_pa=0.0, drift_sigma_pa=sig, drift_tau_s=tau, rate_hz=50.0)
    arr = s.sample_batch(synthetic_batch(np.arange(100000) / 50.0))
    d = (arr["pressure_hpa"] - arr["truth_pressure_hpa"]) * 100
    assert d.std() == pytest.approx(sig, rel=0.12)
    lag = int(tau * 50)
    rho = np.corrcoef(d[:-lag], d[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.08)
    rho1 = np.corrcoef(d[:-1], d[1:])[0, 1]
    assert rho1 == pytest.approx(math.exp(-1 / (50 * tau)), abs=0.005)


def test_batch_and_event_paths_agree_and_seed_determinism():
    t = np.arange(5000) / 1000.0
    batch = synthetic_batch(t, pos_ned_m=np.c_[0 * t, 0 * t, -3 * t])
    a, b = baro(seed=2), baro(seed=2)
    arr = a.sample_batch(batch)
    ev = [x for x in (b.poll(batch.at(i)) for i in range(t.size)) if x is not None]
    assert len(ev) == len(arr) == 250
    np.testing.assert_allclose([x.pressure_hpa for x in ev], arr["pressure_hpa"], rtol=0, atol=1e-10)
    np.testing.assert_allclose([x.pressure_altitude_m for x in ev], arr["pressure_altitude_m"], rtol=0, atol=1e-8)
    np.testing.assert_allclose([x.temperature_c for x in ev], arr["temperature_c"], rtol=0, atol=1e-12)
    assert a.drift_pa == pytest.approx(b.drift_pa, abs=1e-12)
    assert not np.allclose(baro(seed=3).sample_batch(batch)["pressure_hpa"], arr["pressure_hpa"])
    assert a.to_samples(arr[:1])[0].pressure_hpa == arr["pressure_hpa"][0]


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"sensors\.baro\.home_altitude"):
        baro(home_altitude=3.0)
    with pytest.raises(ConfigError, match=r"sensors\.baro\.drift_tau_s"):
        baro(drift_tau_s=0.0)


def test_scalar_fast_path_equals_the_environment_isa():
    from sitl.environment import isa, isa_altitude_m
    from sitl.sensors.baro import _isa_scalar, _pressure_altitude_scalar

    for h in (-400.0, 0.0, 488.0, 3000.0, 10999.0, 15000.0):
        p, t = _isa_scalar(h)
        assert (p, t) == pytest.approx(isa(h)[:2], rel=1e-14)
        assert _pressure_altitude_scalar(p) == pytest.approx(isa_altitude_m(p), rel=1e-13, abs=1e-9)
    assert math.isnan(_pressure_altitude_scalar(0.0)) and math.isnan(_isa_scalar(math.nan)[0])
