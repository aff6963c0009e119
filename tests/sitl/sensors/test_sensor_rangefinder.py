"""Rangefinder: slant range at tilt, limits and beam tilt -> out_of_range, dropouts, outliers, noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.config import ConfigError
from sitl.sensors import RANGE_STATUS, Rangefinder, RangefinderConfig, synthetic_batch, synthetic_truth

EXACT = dict(noise_sigma_m=0.0, noise_sigma_rel=0.0)


def rf(seed: int = 0, **kw) -> Rangefinder:
    return Rangefinder.from_table(kw, seed=seed)


def at(height_m: float, phi: float = 0.0, theta: float = 0.0, psi: float = 0.0):
    return synthetic_truth(0.0, pos_ned_m=[1.0, 2.0, -height_m], euler_rad=[phi, theta, psi])


@settings(max_examples=60, deadline=None)
@given(
    h=st.floats(0.2, 5.0),
    phi=st.floats(-0.5, 0.5),
    theta=st.floats(-0.5, 0.5),
    psi=st.floats(-math.pi, math.pi),
)
def test_range_is_height_over_cos_phi_cos_theta(h, phi, theta, psi):
    s = rf(**EXACT).measure(at(h, phi, theta, psi))
    expected = h / (math.cos(phi) * math.cos(theta))
    assert s.truth_range_m == pytest.approx(expected, rel=1e-12)
    assert s.valid and s.status == "ok" and s.range_m == pytest.approx(expected, rel=1e-12)


def test_tilt_beyond_beam_limit_is_out_of_range_not_a_number():
    s = rf(**EXACT).measure(at(2.0, phi=math.radians(50)))
    assert not s.valid and s.status == "out_of_range" and math.isnan(s.range_m)
    assert s.truth_range_m == pytest.approx(2.0 / math.cos(math.radians(50)))  # truth still recorded
    ok = rf(**EXACT).measure(at(2.0, phi=math.radians(40)))
    assert ok.valid


@pytest.mark.parametrize("h", [0.0, 0.03, 8.5, 30.0])
def test_outside_min_max_is_out_of_range(h):
    s = rf(**EXACT).measure(at(h))
    assert (s.valid, s.status) == (False, "out_of_range") and math.isnan(s.range_m)
    assert (s.min_range_m, s.max_range_m) == (0.05, 8.0)


def test_noise_sigma_absolute_plus_proportional_and_clipped_to_limits():
    s = rf(seed=2, rate_hz=100.0)
    batch = synthetic_batch(np.arange(40000) / 1000.0, pos_ned_m=[0, 0, -5.0])
    arr = s.sample_batch(batch)
    assert len(arr) == 4000 and arr["valid"].all()
    c = RangefinderConfig()
    np.testing.assert_allclose((arr["range_m"] - 5.0).std(), math.hypot(c.noise_sigma_m, c.noise_sigma_rel * 5.0),
                               rtol=0.06)
    near_max = rf(seed=3).sample_batch(synthetic_batch(np.arange(4000) / 100.0, pos_ned_m=[0, 0, -7.99]))
    assert np.nanmax(near_max["range_m"]) <= 8.0


def test_dropouts_at_configured_probability_report_status():
    s = rf(seed=1, dropout_prob=0.3)
    arr = s.sample_batch(synthetic_batch(np.arange(100000) / 1000.0, pos_ned_m=[0, 0, -2.0]))
    drop = arr["status_code"] == RANGE_STATUS.index("dropout")
    assert 0.27 < drop.mean() < 0.33
    assert np.all(np.isnan(arr["range_m"][drop])) and not arr["valid"][drop].any()
    assert arr["valid"][~drop].all()
    samples = s.to_samples(arr[drop][:2])
    assert samples[0].status == "dropout" and not samples[0].valid


def test_outliers_are_valid_looking_values_flagged_only_on_the_truth_side():
    s = rf(seed=1, outlier_prob=0.2, **EXACT)
    arr = s.sample_batch(synthetic_batch(np.arange(100000) / 1000.0, pos_ned_m=[0, 0, -2.0]))
    out = arr["truth_outlier"]
    assert 0.18 < out.mean() < 0.22
    assert arr["valid"].all() and (arr["status_code"] == 0).all()
    assert np.all((arr["range_m"][out] >= 0.05) & (arr["range_m"][out] <= 8.0))
    np.testing.assert_allclose(arr["range_m"][~out], 2.0)
    assert np.abs(arr["range_m"][out] - 2.0).mean() > 1.0


def test_runtime_fault_configuration():
    s = rf(seed=0, **EXACT)
    assert s.measure(at(2.0)).valid
    s.configure(dropout_prob=1.0)
    assert s.measure(at(2.0)).status == "dropout"
    s.configure(dropout_prob=0.0, outlier_prob=1.0)
    assert s.measure(at(2.0)).truth_outlier


def test_mount_offset_below_the_centre_of_mass_shortens_the_range():
    s = rf(mount_offset_frd_m=[0.0, 0.0, 0.1], **EXACT)
    assert s.measure(at(2.0)).range_m == pytest.approx(1.9)
    # pitched: the offset along body z projects as 0.1·cosθ on the vertical, range = (h - 0.1 cosθ)/cosθ
    th = 0.3
    assert s.measure(at(2.0, theta=th)).range_m == pytest.approx((2.0 - 0.1 * math.cos(th)) / math.cos(th))


def test_batch_and_event_paths_agree():
    t = np.arange(4000) / 1000.0
    batch = synthetic_batch(t, pos_ned_m=np.c_[0 * t, 0 * t, -(0.5 + 4 * t)],
                            euler_rad=np.c_[0.3 * np.sin(t), 0 * t, t])
    a, b = rf(seed=7, dropout_prob=0.1, outlier_prob=0.1), rf(seed=7, dropout_prob=0.1, outlier_prob=0.1)
    arr = a.sample_batch(batch)
    ev = [x for x in (b.poll(batch.at(i)) for i in range(t.size)) if x is not None]
    assert len(ev) == len(arr) == 100
    np.testing.assert_allclose([x.range_m for x in ev], arr["range_m"], rtol=0, atol=1e-12)
    assert [x.status for x in ev] == [RANGE_STATUS[k] for k in arr["status_code"]]
    assert [x.truth_outlier for x in ev] == arr["truth_outlier"].tolist()
    assert {"ok", "out_of_range", "dropout"} <= {x.status for x in ev}


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"sensors\.rangefinder\.max_rang\b"):
        rf(max_rang=3.0)
    with pytest.raises(ConfigError, match=r"sensors\.rangefinder\.min_range_m"):
        rf(min_range_m=9.0)
    with pytest.raises(ConfigError, match=r"sensors\.rangefinder\.dropout_prob"):
        rf(dropout_prob=-0.1)
