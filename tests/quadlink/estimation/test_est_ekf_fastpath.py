"""EKF hot-path equivalence: the packed IMU kernel and ``estimate()``'s fast construction give the same
numbers as the plain kernels and the dataclass constructor, and handed-out dicts never change later."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from quadlink.estimation import _ekf_kernels as K
from quadlink.estimation import make_estimator
from quadlink.estimation.synthetic import hover_stream
from quadlink.samples import ImuSample, RangeSample, StateEstimate


@pytest.fixture(scope="module")
def settled():
    ekf = make_estimator("ekf")
    samples = [s for s in hover_stream(4.0, seed=3).samples(baro=False, mag=False)]
    for s in samples:
        ekf.update(s)
    return ekf, samples[-1].time_s


def test_packed_imu_step_matches_unpacked_kernel_bit_for_bit(settled):
    ekf, _ = settled
    rng = np.random.default_rng(1)
    xs, P = ekf.xs.copy(), ekf.P.copy()
    fb, ib = ekf._fbuf.copy(), ekf._ibuf.copy()
    x2, P2 = xs.copy(), P.copy()
    prm, aprm = fb[K.FB_PRM:K.FB_APRM].copy(), fb[K.FB_APRM:K.FB_MEM].copy()
    mem, cnt = fb[K.FB_MEM:K.FB_OUT].copy(), ib[:K.NCNT].copy()
    out, work = np.zeros(K.NOUT), np.zeros((4, K.NE, K.NE))
    H, Rm, iw = np.zeros((6, K.NE)), np.zeros((6, 6)), np.zeros((2, K.NE * K.NE), np.int64)
    for _ in range(40):  # several accelerometer corrections, a spike, a NaN
        g = rng.normal(0.0, 0.05, 3)
        a = np.array([0.0, 0.0, -9.80665]) + rng.normal(0.0, 0.2, 3)
        if _ == 10:
            g[1] += 5.0
        if _ == 20:
            a[0] = np.nan
        s1 = K.imu_step_packed(xs, P, g, a, 0.002, fb, ib)
        s2 = K.imu_step(x2, P2, g, a, 0.002, prm, aprm, mem, cnt, out, work, H, Rm, iw)
        assert s1 == s2
        assert xs.tobytes() == x2.tobytes() and P.tobytes() == P2.tobytes()
        assert fb[K.FB_MEM:K.FB_OUT].tobytes() == mem.tobytes() and list(ib[:K.NCNT]) == list(cnt)
        assert fb[K.FB_OUT:K.FB_OUT + 2].tobytes() == out[:2].tobytes()


def test_estimate_equals_constructor_built_estimate(settled):
    ekf, _ = settled
    est = ekf.estimate()
    assert type(est) is StateEstimate and dataclasses.is_dataclass(est)
    pack = np.zeros(6 + K.NE)
    assert K.pack_output(ekf.xs, ekf.P, ekf._mem, pack)  # the plain output kernel
    assert est.euler_rad.tobytes() == pack[0:3].tobytes() and est.rates_frd_rad_s.tobytes() == pack[3:6].tobytes()
    assert est.cov_diag.tobytes() == pack[6:].tobytes()
    assert est.vd_m_s == float(ekf.xs[K.XV + 2]) and est.accel_bias_z_m_s2 == float(ekf.xs[K.XBAZ])
    np.testing.assert_array_equal(est.gyro_bias_frd_rad_s, ekf.xs[K.XBG:K.XBG + 3])
    assert est.state_names == K.ERR_NAMES and est.time_s == ekf._t
    assert np.isnan(est.pos_ned_m[0]) and np.isnan(est.pos_ned_m[1])  # no GPS: N/E unknown
    assert est.cov_diag.shape == (K.NE,) and est.healthy
    assert est.pd_m == float(ekf.xs[K.XP + 2]) and type(est.pd_m) is float
    np.testing.assert_array_equal(est.quat_wxyz, ekf.xs[K.XQ:K.XQ + 4])
    np.testing.assert_array_equal(est.cov_diag, np.diag(ekf.P))


def test_handed_out_dicts_are_never_mutated_and_follow_changes(settled):
    ekf, t = settled
    e1 = ekf.estimate()
    e2 = ekf.estimate()
    snap = (dict(e1.nis), dict(e1.innovations), dict(e1.rejected))
    assert e2.rejected == e1.rejected
    r = ekf.rejected
    r["range"] = -5  # the property returns a fresh dict: mutating it changes nothing
    assert ekf.estimate().rejected["range"] == snap[2]["range"]
    e3 = ekf.correct(RangeSample(t + 0.001, 0.3, True))  # an outlier: gated and counted
    assert e3.rejected["range"] == snap[2]["range"] + 1 and e3.nis["range"] > 100
    ekf.predict(ImuSample(t + 0.002, np.array([np.nan, 0.0, 0.0]), np.array([0.0, 0.0, -9.8])))
    e4 = ekf.estimate()
    assert e4.rejected["imu_nan"] == e3.rejected["imu_nan"] + 1
    assert (dict(e1.nis), dict(e1.innovations), dict(e1.rejected)) == snap  # old estimates unchanged
