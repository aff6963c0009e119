"""Environment: ISA atmosphere, earth magnetic field, wind (gusts, Dryden turbulence) as the plant sees it."""

import math

import numpy as np
import pytest

from sitl.airframe import load_airframe
from sitl.environment import (
    ZURICH,
    Gust,
    Turbulence,
    Wind,
    dipole_field_ned_gauss,
    earth_field_ned_gauss,
    field_elements,
    field_from_elements,
    isa,
    isa_altitude_m,
)
from sitl.plant import Plant


def test_isa_reference_values():
    p, t, rho = isa(0.0)
    assert (p, t) == (101325.0, 288.15) and rho == pytest.approx(1.225, abs=1e-4)
    p, t, rho = isa(1000.0)
    assert p == pytest.approx(89874.6, abs=1.0) and t == pytest.approx(281.65) and rho == pytest.approx(1.1117, 1e-3)
    p, t, _ = isa(11000.0)
    assert p == pytest.approx(22632.0, abs=2.0) and t == pytest.approx(216.65)
    p20, t20, _ = isa(20000.0)
    assert p20 == pytest.approx(5474.9, rel=2e-3) and t20 == pytest.approx(216.65)
    h = np.array([0.0, 500.0, 3000.0])
    ps, _, _ = isa(h)
    np.testing.assert_allclose(isa_altitude_m(ps), h, atol=1e-6)


def test_magnetic_field_zurich_and_elsewhere():
    f = earth_field_ned_gauss(47.4, 8.5)
    intensity, inc, dec = field_elements(f)
    assert intensity == pytest.approx(0.48, abs=1e-9)
    assert inc == pytest.approx(63.5, abs=1e-9) and dec == pytest.approx(3.0, abs=1e-9)
    np.testing.assert_allclose(f, field_from_elements(0.48, 63.5, 3.0), atol=1e-12)
    assert np.allclose(earth_field_ned_gauss(), f)
    # the dipole alone: right magnitude and dip, points north, field down in the northern hemisphere
    d = dipole_field_ned_gauss(ZURICH.lat_deg, ZURICH.lon_deg)
    assert 0.4 < np.linalg.norm(d) < 0.55 and d[0] > 0 and d[2] > 0
    south = earth_field_ned_gauss(-33.9, 18.4)  # Cape Town: field points up
    assert south[2] < 0
    equator = field_elements(dipole_field_ned_gauss(-9.3, -72.7))  # on the dipole equator: no dip
    assert abs(equator[1]) < 1.0


def test_gust_shape_in_the_plant():
    af = load_airframe()
    g = Gust(start_s=0.2, duration_s=0.4, amplitude_ned_m_s=(0.0, 4.0, -1.0))
    wind = Wind(constant_ned_m_s=(1.0, 0.0, 0.0), gusts=(g,))
    p = Plant(af, wind=wind)
    b = p.simulate(1.0, np.full(4, 1000.0), 100)
    expected = wind.mean_ned(b.time_s)
    np.testing.assert_allclose(b.wind_ned_m_s, expected, atol=1e-12)
    i_peak = np.argmin(np.abs(b.time_s - 0.4))
    np.testing.assert_allclose(b.wind_ned_m_s[i_peak], [1.0, 4.0, -1.0], atol=1e-9)
    np.testing.assert_allclose(b.wind_ned_m_s[b.time_s > 0.61], np.tile([1.0, 0, 0], (38, 1)), atol=1e-12)
    with pytest.raises(ValueError, match="duration"):
        Gust(0.0, 0.0, (1.0, 0.0, 0.0))


def test_dryden_turbulence_statistics():
    af = load_airframe()
    turb = Turbulence(sigma_h_m_s=1.2, sigma_v_m_s=0.6, length_h_m=5.0, length_v_m=2.0, airspeed_m_s=10.0)
    p = Plant(af, seed=1, wind=Wind(turbulence=turb))
    b = p.simulate(300.0, np.full(4, 1000.0), 50)
    w = b.wind_ned_m_s
    std = w.std(axis=0)
    assert std[0] == pytest.approx(1.2, rel=0.15)
    assert std[1] == pytest.approx(1.2, rel=0.15)
    assert std[2] == pytest.approx(0.6, rel=0.15)
    assert np.all(np.abs(w.mean(axis=0)) < 0.3)
    # correlation time of the longitudinal axis ~ L/V = 0.5 s: lag-1 (20 ms) correlation e^{-0.04}
    x = w[:, 0] - w[:, 0].mean()
    rho1 = np.dot(x[:-1], x[1:]) / np.dot(x, x)
    assert rho1 == pytest.approx(math.exp(-0.02 / 0.5), abs=0.02)
    # the vehicle sits on the ground in the gusty wind and does not move (friction)
    assert b.on_ground.all() and np.all(b.state[:, 0:2] == 0.0)


def test_wind_from_dict_and_set_wind():
    from sitl.config import ConfigError

    w = Wind.from_dict({"constant_ned_m_s": [0.0, 2.0, 0.0],
                        "gusts": [{"start_s": 0.1, "duration_s": 0.2, "amplitude_ned_m_s": [1.0, 0.0, 0.0]}],
                        "turbulence": {"sigma_h_m_s": 0.5}})
    assert w.gusts[0].amplitude_ned_m_s == (1.0, 0.0, 0.0) and w.turbulence.sigma_h_m_s == 0.5
    with pytest.raises(ConfigError, match="wind.gust"):
        Wind.from_dict({"gust": []})
    with pytest.raises(ConfigError, match="wind.turbulence.sigma"):
        Wind.from_dict({"turbulence": {"sigma": 1.0}})
    with pytest.raises(ConfigError, match="duration"):
        Wind.from_dict({"gusts": [{"start_s": 0.0, "duration_s": -1.0, "amplitude_ned_m_s": [1.0, 0.0, 0.0]}]})
    p = Plant(load_airframe())
    p.simulate(0.1, np.full(4, 1000.0), 100)
    p.set_wind(Wind(constant_ned_m_s=(0.0, 0.0, -1.0)))
    np.testing.assert_allclose(p.truth().wind_ned_m_s, [0.0, 0.0, -1.0])
