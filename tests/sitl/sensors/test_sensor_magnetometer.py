"""Magnetometer: earth field rotated into the body frame, yaw, hard iron, noise, range."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.config import ConfigError
from sitl.environment import earth_field_ned_gauss, field_elements
from sitl.rotations import euler_to_dcm
from sitl.sensors import Magnetometer, MagnetometerConfig, synthetic_batch, synthetic_truth

EXACT = dict(noise_sigma_gauss=[0.0, 0.0, 0.0])


def mag(seed: int = 0, **kw) -> Magnetometer:
    return Magnetometer.from_table(kw, seed=seed)


def test_default_field_is_the_environment_model_at_px4_home():
    b = Magnetometer().field_ned_gauss
    np.testing.assert_allclose(b, earth_field_ned_gauss(47.397742, 8.545594))
    intensity, inclination, declination = field_elements(b)
    assert intensity == pytest.approx(0.48, abs=0.005)
    assert inclination == pytest.approx(63.5, abs=0.2) and declination == pytest.approx(3.0, abs=0.2)


def test_field_from_elements_or_explicit_vector():
    s = mag(intensity_gauss=0.5, inclination_deg=0.0, declination_deg=90.0)
    np.testing.assert_allclose(s.field_ned_gauss, [0.0, 0.5, 0.0], atol=1e-12)
    with pytest.raises(ConfigError, match=r"sensors\.magnetometer\.declination_deg"):
        mag(intensity_gauss=0.5, inclination_deg=60.0)
    s = mag(field_ned_gauss=[0.1, 0.2, 0.3], intensity_gauss=0.5, inclination_deg=0.0, declination_deg=90.0)
    np.testing.assert_allclose(s.field_ned_gauss, [0.1, 0.2, 0.3])


def test_level_north_reads_the_ned_field_and_yaw_rotates_it():
    s = mag(field_ned_gauss=[0.2, 0.0, 0.4], **EXACT)
    np.testing.assert_allclose(s.measure(synthetic_truth()).mag_frd_gauss, [0.2, 0.0, 0.4], atol=1e-12)
    east = s.measure(synthetic_truth(euler_rad=[0, 0, math.pi / 2])).mag_frd_gauss
    np.testing.assert_allclose(east, [0.0, -0.2, 0.4], atol=1e-12)  # nose east: north is to the left (-y)
    for psi in np.linspace(-3, 3, 7):
        m = s.measure(synthetic_truth(euler_rad=[0, 0, psi])).mag_frd_gauss
        assert math.atan2(-m[1], m[0]) == pytest.approx(psi, abs=1e-12)  # heading from the body field


@settings(max_examples=50, deadline=None)
@given(phi=st.floats(-3.0, 3.0), theta=st.floats(-1.5, 1.5), psi=st.floats(-3.1, 3.1))
def test_body_field_is_rotation_transpose_times_ned_field(phi, theta, psi):
    s = mag(**EXACT)
    m = s.measure(synthetic_truth(euler_rad=[phi, theta, psi]))
    np.testing.assert_allclose(m.mag_frd_gauss, euler_to_dcm(phi, theta, psi).T @ s.field_ned_gauss, atol=1e-12)
    assert np.linalg.norm(m.mag_frd_gauss) == pytest.approx(np.linalg.norm(s.field_ned_gauss))


def test_hard_iron_offset_noise_and_range():
    s = mag(seed=1, hard_iron_frd_gauss=[0.05, -0.1, 0.02])
    arr = s.sample_batch(synthetic_batch(np.arange(20000) / 50.0))
    err = arr["mag_frd_gauss"] - arr["truth_mag_frd_gauss"]
    np.testing.assert_allclose(err.mean(axis=0), [0.05, -0.1, 0.02], atol=2e-4)
    np.testing.assert_allclose(err.std(axis=0), MagnetometerConfig().noise_sigma_gauss, rtol=0.05)
    sat = mag(field_ned_gauss=[5.0, 0.0, 0.0], **EXACT).measure(synthetic_truth())
    assert sat.mag_frd_gauss[0] == 4.0


def test_batch_and_event_paths_agree():
    t = np.arange(3000) / 1000.0
    batch = synthetic_batch(t, euler_rad=np.c_[0.2 * np.sin(t), 0.1 * t, 2 * t])
    a, b = mag(seed=4), mag(seed=4)
    arr = a.sample_batch(batch)
    ev = [x for x in (b.poll(batch.at(i)) for i in range(t.size)) if x is not None]
    assert len(ev) == len(arr) == 150
    np.testing.assert_allclose([x.mag_frd_gauss for x in ev], arr["mag_frd_gauss"], rtol=0, atol=1e-12)
    np.testing.assert_allclose([x.truth_mag_frd_gauss for x in ev], arr["truth_mag_frd_gauss"], rtol=0, atol=1e-12)


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"sensors\.magnetometer\.hard_iron\b"):
        mag(hard_iron=[0, 0, 0])
    with pytest.raises(ConfigError, match=r"sensors\.magnetometer\.noise_sigma_gauss"):
        mag(noise_sigma_gauss=[0.1, -0.1, 0.1])
