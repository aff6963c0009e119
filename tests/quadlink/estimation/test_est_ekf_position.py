"""EKF fusion of external NED position (PositionSample: mocap / vision), on the simulated hover."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlink.estimation.ekf import POSITION_TIMEOUT_S, Ekf
from quadlink.samples import ImuSample
from sitl.mocap import PositionSample

G = 9.80665


def imu(t: float) -> ImuSample:
    return ImuSample(t, np.zeros(3), np.array([0.0, 0.0, -G]))


def run(ekf: Ekf, t0: float, t1: float, pos=None, sigma=0.002, every=4):
    """IMU at 250 Hz from t0 to t1, a position fix every ``every`` IMU samples (None: no fixes)."""
    rng = np.random.default_rng(0)
    n = int(round((t1 - t0) * 250))
    for k in range(n):
        t = t0 + k / 250.0
        ekf.predict(imu(t))
        if pos is not None and k % every == 0:
            ekf.correct(PositionSample(t, np.asarray(pos) + sigma * rng.standard_normal(3), sigma))
    return t0 + n / 250.0


def test_first_fix_sets_position_and_estimate_reports_it():
    ekf = Ekf()
    t = run(ekf, 0.0, 0.5)
    assert np.all(np.isnan(ekf.estimate().pos_ned_m[:2]))
    t = run(ekf, t, 2.0, pos=(3.0, -1.0, -0.02))
    est = ekf.estimate()
    np.testing.assert_allclose(est.pos_ned_m, [3.0, -1.0, -0.02], atol=0.005)
    np.testing.assert_allclose(est.vel_ned_m_s[:2], 0.0, atol=0.05)
    assert est.nis["position"] < 20 and est.rejected["position"] == 0
    for name in ("pn", "pe", "pd"):
        assert est.cov_diag[est.state_names.index(name)] < 0.005**2
    assert est.cov_diag[est.state_names.index("wind_n")] > 0  # the wind states opened with the first fix
    # no fixes: the position stays valid for POSITION_TIMEOUT_S, then is reported NaN
    t = run(ekf, t, t + POSITION_TIMEOUT_S - 0.1)
    assert np.all(np.isfinite(ekf.estimate().pos_ned_m[:2]))
    run(ekf, t, t + 0.3)
    assert np.all(np.isnan(ekf.estimate().pos_ned_m[:2]))


def test_bad_position_samples_are_dropped_and_counted():
    ekf = Ekf()
    t = run(ekf, 0.0, 1.0, pos=(0.0, 0.0, 0.0))
    before = ekf.estimate().pos_ned_m.copy()
    for bad in (PositionSample(t, np.array([math.nan, 0, 0]), 0.002), PositionSample(t, np.zeros(3), math.nan),
                PositionSample(t, np.zeros(3), -1.0)):
        assert ekf.process(bad) is False
    assert ekf.process(PositionSample(t, np.zeros(2), 0.002)) is False  # wrong shape: malformed, not raised
    assert ekf.rejected["position_nan"] == 3 and ekf.rejected["malformed"] == 1
    np.testing.assert_array_equal(ekf.estimate().pos_ned_m, before)


def test_outlier_gated_then_persistent_jump_accepted():
    ekf = Ekf()
    t = run(ekf, 0.0, 1.0, pos=(0.0, 0.0, 0.0))
    assert ekf.process(PositionSample(t, np.array([1.0, 0.0, 0.0]), 0.002)) is False  # 1 m outlier: gated
    assert ekf.rejected["position"] == 1
    run(ekf, t, t + 1.0, pos=(1.0, 0.0, 0.0))  # the mocap origin really moved: reset after gate_reset_count
    assert ekf.estimate().pos_ned_m[0] == pytest.approx(1.0, abs=0.01)
