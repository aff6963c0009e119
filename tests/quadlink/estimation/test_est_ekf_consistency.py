"""EKF consistency: NEES Monte Carlo on the linear vertical channel, agreement with filterpy (KalmanFilter on
the same linear model and measurement sequence; ExtendedKalmanFilter for single correction steps), and
the analytic Jacobians against finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter
from scipy.stats import chi2

from quadlink.estimation import _ekf_kernels as K
from quadlink.estimation import make_estimator
from quadlink.estimation.synthetic import maneuver_stream
from quadlink.samples import ImuSample, RangeSample

G = 9.80665
HZ = 200.0
DT = 1.0 / HZ
NA = 0.05  # accel noise density on f_z [m/s²/√Hz]
NB = 2e-3  # accel bias random walk
SR = 0.03  # range noise [m]
# vertical channel only: no accelerometer correction, level, no gyro input
LIN_CFG = {"accel_every": 0, "accel_noise_density_m_s2_rthz": NA, "accel_bias_rw_m_s3_rthz": NB,
           "range_sigma_m": SR, "gate_probability": 0.999999999, "rest_detection": False}
P0 = np.array([0.3, 0.2, 0.1]) ** 2  # pd, vd, b_az
IDX = [K.EP + 2, K.EV + 2, K.EBAZ]


def _vertical_run(seed: int, n_steps: int, range_every: int = 5, filterpy_ref: bool = False):
    """Truth that follows the filter's own model; returns errors and covariances of (pd, vd, b_az)."""
    rng = np.random.default_rng(seed)
    ekf = make_estimator("ekf", config=LIN_CFG)
    ekf.initialize(0.0, np.array([1.0, 0, 0, 0]), np.zeros(3), pd_m=-4.0, vd_m_s=0.0)
    ekf.P[np.ix_(IDX, IDX)] = np.diag(P0)
    x = np.array([-4.0, 0.0, 0.0]) + np.sqrt(P0) * rng.standard_normal(3)  # truth pd, vd, b_az
    kf = None
    if filterpy_ref:
        kf = KalmanFilter(dim_x=3, dim_z=1, dim_u=1)
        kf.x = np.array([-4.0, 0.0, 0.0])
        kf.P = np.diag(P0)
        kf.F = np.array([[1.0, DT, -0.5 * DT * DT], [0.0, 1.0, -DT], [0.0, 0.0, 1.0]])
        kf.B = np.array([[0.5 * DT * DT], [DT], [0.0]])
        kf.Q = np.diag([0.0, NA * NA * DT, NB * NB * DT])
        kf.H = np.array([[-1.0, 0.0, 0.0]])
        kf.R = np.array([[SR * SR]])
    errs, covs, diffs = [], [], []
    for k in range(1, n_steps + 1):
        t = k * DT
        f_true = -G + 0.5 * math.cos(2.0 * t)  # vertical maneuvering (zero-mean velocity)
        f_meas = f_true + x[2] + NA * math.sqrt(HZ) * rng.standard_normal()
        a = f_true + G
        x[0] += x[1] * DT + 0.5 * a * DT * DT
        x[1] += a * DT
        x[2] += NB * math.sqrt(DT) * rng.standard_normal()
        ekf.predict(ImuSample(t, np.zeros(3), np.array([0.0, 0.0, f_meas])))
        if kf is not None:
            kf.predict(u=np.array([f_meas + G]))
        if k % range_every == 0:
            r = -x[0] + SR * rng.standard_normal()
            ekf.correct(RangeSample(t, r, True))
            if kf is not None:
                kf.update(np.array([r]))
        est = np.array([ekf.xs[K.XP + 2], ekf.xs[K.XV + 2], ekf.xs[K.XBAZ]])
        errs.append(x - est)
        covs.append(ekf.P[np.ix_(IDX, IDX)].copy())
        if kf is not None:
            diffs.append((np.abs(kf.x - est).max(), np.abs(kf.P - covs[-1]).max()))
    return np.array(errs), np.array(covs), diffs


def test_nees_within_chi2_bounds_monte_carlo():
    runs, n_steps = 40, 1000
    checkpoints = [100, 400, 700, 999]
    nees = np.zeros((runs, len(checkpoints)))
    for i in range(runs):
        e, P, _ = _vertical_run(100 + i, n_steps)
        for j, c in enumerate(checkpoints):
            nees[i, j] = e[c] @ np.linalg.solve(P[c], e[c])
    anees = nees.mean(axis=0)
    lo, hi = chi2.ppf([0.0005, 0.9995], 3 * runs) / runs
    assert np.all((anees > lo) & (anees < hi)), (anees, lo, hi)


def test_vertical_channel_agrees_with_filterpy_kalmanfilter():
    _, _, diffs = _vertical_run(7, 600, filterpy_ref=True)
    dx = max(d[0] for d in diffs)
    dp = max(d[1] for d in diffs)
    assert dx < 1e-9 and dp < 1e-12, (dx, dp)


@pytest.fixture(scope="module")
def midflight_ekf():
    """An EKF part-way through the maneuver stream (non-trivial state and covariance)."""
    s = maneuver_stream(12.0, seed=4)
    ekf = make_estimator("ekf")
    for smp in s.samples(mag=False, baro=False):
        ekf.update(smp)
    return ekf


def _filterpy_step(P, innov, H, Rm):
    fk = ExtendedKalmanFilter(dim_x=K.NE, dim_z=innov.size)
    fk.x = np.zeros(K.NE)  # error state
    fk.P = P.copy()
    fk.update(innov, HJacobian=lambda x: H, Hx=lambda x: H @ x, R=Rm)
    return fk.x, fk.P


@pytest.mark.parametrize("model", ["drag", "gravity", "heading", "range"])
def test_single_correction_matches_filterpy_ekf(midflight_ekf, model):
    ekf = midflight_ekf
    xs, P = ekf.xs.copy(), ekf.P.copy()
    innov, H, Rm = np.zeros(3), np.zeros((3, K.NE)), np.zeros((3, 3))
    f = np.array([0.3, -0.2, -10.1])
    if model in ("drag", "gravity"):
        m = K.accel_model(xs, ekf._prm, model == "drag", f, 4.0, 0.1, 0.1, 0.5, 3.0, innov, H, Rm)
    elif model == "heading":
        m = K.heading_model(xs, 0.4, 0.05, innov, H, Rm)
    else:
        m = 1
        innov[0], H[0, K.EP + 2], Rm[0, 0] = 0.07, -1.0, 0.05 ** 2
    innov, H, Rm = innov[:m].copy(), H[:m].copy(), Rm[:m, :m].copy()
    dx = np.zeros(K.NE)
    P1 = P.copy()
    nis = K.joseph_update(xs.copy(), P1, innov, H, Rm, 1e9, False, 0.0, dx, np.zeros_like(P), np.zeros_like(P))
    ref_dx, ref_P = _filterpy_step(P, innov, H, Rm)
    S = H @ P @ H.T + Rm
    assert math.isclose(nis, float(innov @ np.linalg.solve(S, innov)), rel_tol=1e-9)
    assert np.allclose(dx, ref_dx, rtol=1e-8, atol=1e-12)
    assert np.allclose(P1, ref_P, rtol=1e-8, atol=1e-14)
    d = 1.0 / np.sqrt(np.diag(P1))
    assert np.allclose(P1, P1.T) and np.all(np.linalg.eigvalsh(P1 * np.outer(d, d)) > 0)  # correlation PD


def _boxminus(xa, xb):
    """Error-state difference xa ⊟ xb (body-frame rotation vector for the attitude)."""
    from sitl.rotations import quat_to_dcm
    Ra, Rb = quat_to_dcm(xa[0:4]), quat_to_dcm(xb[0:4])
    Rd = Rb.T @ Ra
    ang = math.acos(np.clip((np.trace(Rd) - 1) / 2, -1, 1))
    w = np.array([Rd[2, 1] - Rd[1, 2], Rd[0, 2] - Rd[2, 0], Rd[1, 0] - Rd[0, 1]])
    rot = w * (0.5 if ang < 1e-9 else ang / (2 * math.sin(ang)))
    return np.concatenate([rot, xa[K.XBG:K.NX] - xb[K.XBG:K.NX]])


def _perturbed(xs, i, eps):
    x = xs.copy()
    d = np.zeros(K.NE)
    d[i] = eps
    K.inject(x, d)
    return x


@pytest.mark.parametrize("drag", [True, False])
def test_transition_matrix_matches_finite_differences(midflight_ekf, drag):
    ekf = midflight_ekf
    xs0 = ekf.xs.copy()
    xs0[K.XV:K.XV + 3] = [4.0, -2.0, 0.5]  # make the drag terms matter
    prm = ekf._prm.copy()
    prm[K.PMODE] = 1.0 if drag else 0.0
    gyro, acc, dt = np.array([0.3, -0.5, 0.8]), np.array([-1.0, 0.6, -10.5]), 0.004

    def run(xs):
        x, P = xs.copy(), np.eye(K.NE)
        mem = np.zeros(K.NMEM)
        mem[K.MGPREV:K.MGPREV + 3], mem[K.MAPREV:K.MAPREV + 3] = gyro, acc
        F = np.zeros((K.NE, K.NE))
        K.predict(x, P, gyro, acc, dt, prm, mem, np.zeros(K.NCNT, np.int64), F, np.zeros_like(F), np.zeros((3, 3)))
        return x, F

    x1, Phi = run(xs0)
    eps = 1e-6
    num = np.zeros((K.NE, K.NE))
    for i in range(K.NE):
        xp, _ = run(_perturbed(xs0, i, eps))
        xm, _ = run(_perturbed(xs0, i, -eps))
        num[:, i] = (_boxminus(xp, x1) - _boxminus(xm, x1)) / (2 * eps)
    # first-order Φ = I + F·dt: agreement to O(dt²)
    assert np.allclose(Phi, num, atol=2e-4), np.abs(Phi - num).max()


@pytest.mark.parametrize("model", ["drag", "gravity", "heading"])
def test_measurement_jacobians_match_finite_differences(midflight_ekf, model):
    xs0 = midflight_ekf.xs.copy()
    xs0[K.XV:K.XV + 3] = [4.0, -2.0, 0.5]
    prm = midflight_ekf._prm
    f = np.array([0.3, -0.2, -10.1])

    def h(xs):
        innov, H, Rm = np.zeros(3), np.zeros((3, K.NE)), np.zeros((3, 3))
        if model == "heading":
            m = K.heading_model(xs, 0.0, 0.05, innov, H, Rm)
            return -innov[:m], H[:m]  # innov = wrap(0 - ψ)
        m = K.accel_model(xs, prm, model == "drag", f, 1.0, 0.1, 0.1, 0.5, 0.0, innov, H, Rm)
        return f[:m] - innov[:m], H[:m]  # h(x) = y - innovation

    _, H = h(xs0)
    eps = 1e-6
    num = np.column_stack([(h(_perturbed(xs0, i, eps))[0] - h(_perturbed(xs0, i, -eps))[0]) / (2 * eps)
                           for i in range(K.NE)])
    assert np.allclose(H, num, atol=1e-6), np.abs(H - num).max()
