"""Seed 000 accelerometer tilt, EKF initialization from it, Beard eq. 45 LPF, tilt/complementary estimators."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadlink.estimation import LowPassFilter, make_estimator, tilt_from_accel
from quadlink.estimation.synthetic import rms_attitude_deg, static_stream
from quadlink.samples import ImuSample, RangeSample
from sitl.rotations import euler_to_dcm

G = 9.80665
angles = st.floats(-math.radians(179.0), math.radians(179.0))
pitches = st.floats(-math.radians(89.0), math.radians(89.0))


@given(phi=angles, theta=pitches, psi=angles)
def test_tilt_from_accel_inverts_specific_force_at_rest(phi, theta, psi):
    # NED/FRD at rest: f = -Rᵀ(0, 0, g) = (g sθ, -g cθ sφ, -g cθ cφ)
    f = -euler_to_dcm(phi, theta, psi).T @ np.array([0.0, 0.0, G])
    assert np.allclose(f, G * np.array([math.sin(theta), -math.cos(theta) * math.sin(phi),
                                        -math.cos(theta) * math.cos(phi)]), atol=1e-9)
    phi_e, theta_e = tilt_from_accel(f)
    assert math.isclose(phi_e, phi, abs_tol=1e-7) or abs(abs(phi_e - phi) - 2 * math.pi) < 1e-7
    assert math.isclose(theta_e, theta, abs_tol=1e-7)


@given(phi=st.floats(-1.4, 1.4), theta=st.floats(-1.4, 1.4))
def test_tilt_matches_seed000_tangent_formulas(phi, theta):
    # seed 000: tan Φ = v̇/ẇ, tan Θ = u̇/√(v̇² + ẇ²) with (u̇, v̇, ẇ) = g(sΘ, -sΦcΘ, -cΦcΘ) — the same
    # components as the FRD specific force, so the literal formulas hold for |Φ| < 90°.
    f = G * np.array([math.sin(theta), -math.sin(phi) * math.cos(theta), -math.cos(phi) * math.cos(theta)])
    phi_e, theta_e = tilt_from_accel(f)
    assert math.isclose(math.tan(phi_e), f[1] / f[2], rel_tol=1e-9, abs_tol=1e-9)
    assert math.isclose(math.tan(theta_e), f[0] / math.hypot(f[1], f[2]), rel_tol=1e-9, abs_tol=1e-9)


@settings(max_examples=15, deadline=None)
@given(phi=st.floats(-0.6, 0.6), theta=st.floats(-0.6, 0.6))
def test_ekf_initializes_on_the_ground_from_accelerometer_window(phi, theta):
    s = static_stream(phi, theta, 0.3, duration_s=0.5, seed=3)
    ekf = make_estimator("ekf")
    assert not ekf.estimate().healthy
    for smp in s.imu_samples():
        ekf.predict(smp)
    est = ekf.estimate()
    assert est.healthy
    # mean of 60 samples of 0.05 m/s² noise: ~0.0006 rad; allow for the gyro noise after init
    assert abs(est.euler_rad[0] - phi) < math.radians(0.5)
    assert abs(est.euler_rad[1] - theta) < math.radians(0.5)


@settings(max_examples=25, deadline=None)
@given(cutoff=st.floats(0.5, 50.0), dts=st.lists(st.floats(1e-4, 0.05), min_size=5, max_size=60))
def test_lpf_step_response_is_exact_for_variable_dt(cutoff, dts):
    lpf = LowPassFilter(cutoff, 1)
    lpf.update(0.0, 0.0)  # y(0) = 0
    t = 0.0
    a = 2 * math.pi * cutoff
    for dt in dts:
        t += dt
        y = lpf.update(1.0, t)[0]
        assert math.isclose(y, 1.0 - math.exp(-a * t), rel_tol=1e-9, abs_tol=1e-12)


def test_lpf_ignores_nan_and_out_of_order_samples():
    lpf = LowPassFilter(5.0, 3)
    lpf.update(np.ones(3), 0.0)
    lpf.update(np.full(3, np.nan), 0.01)
    lpf.update(np.zeros(3), -1.0)
    assert lpf.dropped == 2 and np.all(lpf.y == 1.0)
    # the zeroth-order approximation (1 - aT) of Beard §6.1 is not what we implement
    y = lpf.update(np.zeros(3), 0.1)[0]
    assert math.isclose(y, math.exp(-2 * math.pi * 5.0 * 0.1))


@pytest.mark.parametrize("phi,theta", [(0.0, 0.0), (0.3, -0.2), (-0.5, 0.4)])
def test_tilt_estimator_exact_at_rest(phi, theta):
    s = static_stream(phi, theta, 0.0, duration_s=1.0, gyro_noise_density_rad_s_rthz=0.0, accel_sigma_m_s2=0.0,
                      gyro_bias_frd_rad_s=(0.0, 0.0, 0.0))
    est = make_estimator("tilt")
    for smp in s.imu_samples():
        est.predict(smp)
    r = 1.5 / (math.cos(phi) * math.cos(theta))
    out = est.correct(RangeSample(1.0, r, True))
    assert np.allclose(out.euler_rad[:2], [phi, theta], atol=1e-12)
    assert math.isclose(out.pd_m, -1.5, rel_tol=1e-12)
    assert out.healthy


def test_complementary_filter_converges_to_static_tilt():
    s = static_stream(0.2, -0.1, 0.0, duration_s=40.0, seed=1)
    est = make_estimator("complementary")
    imus = s.imu_samples()
    est.predict(ImuSample(0.0, np.zeros(3), np.array([0.0, 0.0, -G])))  # starts level
    e = []
    for smp in imus:
        est.predict(smp)
        e.append(est.estimate().euler_rad)
    r = rms_attitude_deg(np.array(e)[-2000:], s.truth_euler_rad[-2000:])
    assert r["roll_pitch"] < 0.5
