"""The compiled hot paths of ``Ekf`` equal the Python code they replace, bit for bit.

* ``process`` (and ``correct``) run the plain range/baro/mag/GPS fusions in one kernel (``K.*_fuse``); every
  other case (NaN, invalid, initialization, reset, other field types) takes the Python ``correct_*`` methods.
  A filter fed through ``process`` and one fed through the Python methods only (``_correct``) must agree in
  state, P, counters, NIS/innovations and estimate rows after every sample of a faulty stream.
* ``estimate_row`` is one kernel (``K.row_into``) over mirrored state; it must equal the ``estimate()`` dicts.
* ``K.joseph_update1`` (m = 1, no allocations) equals ``K.joseph_update``; ``K.heading_from_mag_c`` equals
  ``tilt.heading_from_mag``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlink.estimation import _ekf_kernels as K
from quadlink.estimation import make_estimator
from quadlink.estimation.ekf import Ekf
from quadlink.estimation.estimate_row import ROW_COUNT, ROW_COUNTERS, ROW_INNOV, ROW_NIS, ROW_SENSORS
from quadlink.estimation.synthetic import maneuver_stream
from quadlink.estimation.tilt import heading_from_mag
from quadlink.samples import BaroSample, GpsSample, ImuSample, MagSample, RangeSample
from sitl.mocap import PositionSample

R_EARTH = 6378137.0
LAT0, LON0, ALT0 = 47.4, 8.5, 400.0


class CountingEkf(Ekf):
    """Counts the samples that reach the Python correction methods (the rest went through a kernel)."""

    def __init__(self, *a, **kw) -> None:
        self.python_calls = 0
        super().__init__(*a, **kw)

    def _correct(self, sample):
        if not isinstance(sample, ImuSample):
            self.python_calls += 1
        return super()._correct(sample)


def _faulty_stream(duration_s: float = 9.0, seed: int = 4) -> list:
    """A maneuver with range/baro/mag, 10 Hz GPS and 20 Hz position, and faults of every kind: NaN, invalid,
    outliers, persistent steps (gated, then reset), other field types, malformed fields."""
    ms = maneuver_stream(duration_s, seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    k = 0
    for s in ms.samples():
        u = rng.random()
        if isinstance(s, ImuSample):
            k += 1
            out.append(s)
            t = s.time_s
            if k % 40 == 0 and t > 1.0:
                p, v = ms.truth_pos_ned_m[k - 1], ms.truth_vel_ned_m_s[k - 1].copy()
                lat = LAT0 + math.degrees(p[0] / R_EARTH)
                lon = LON0 + math.degrees(p[1] / (R_EARTH * math.cos(math.radians(LAT0))))
                fix, eph = 3, 0.5
                if u < 0.05:
                    lat = float("nan")
                elif u < 0.1:
                    fix = 2
                elif u < 0.2:
                    v[1] = np.nan  # position rows only
                elif u < 0.25:
                    eph = 0.0  # floored σ
                elif u < 0.3:
                    v = v.astype(np.float32)  # another dtype: the Python path
                if 5.0 < t < 7.0:
                    lat += 3e-4  # a 33 m step: gated, then reset
                out.append(GpsSample(t, lat, lon, ALT0 - p[2], v, fix_type=fix, eph_m=eph, epv_m=0.8))
            if k % 20 == 0 and 2.0 < t < 4.0:
                out.append(PositionSample(t, ms.truth_pos_ned_m[k - 1].copy(), 0.02))
        elif isinstance(s, RangeSample):
            r = s.range_m
            if 3.0 < s.time_s < 4.5:
                r += 0.7  # persistent step
            if u < 0.05:
                out.append(RangeSample(s.time_s, float("nan"), True))
            elif u < 0.1:
                out.append(RangeSample(s.time_s, r, False, status="dropout"))
            elif u < 0.15:
                out.append(RangeSample(s.time_s, 3.0 * r + 0.3, True))  # outlier
            elif u < 0.18:
                out.append(RangeSample(s.time_s, np.float64(r), True))  # numpy scalar: the Python path
            else:
                out.append(RangeSample(s.time_s, r, True))
        elif isinstance(s, BaroSample):
            alt = s.pressure_altitude_m + (6.0 if 6.0 < s.time_s < 8.0 else 0.0)
            if u < 0.05:
                alt = float("nan")
            elif u < 0.08:
                alt += 40.0
            out.append(BaroSample(s.time_s, s.pressure_hpa, s.temperature_c, alt))
        else:
            m = s.mag_frd_gauss
            if 7.0 < s.time_s < 8.5:
                m = np.array([-m[1], m[0], m[2]])  # 90° heading step: gated, then reset
            if u < 0.04:
                m = np.array([np.nan, 0.0, 0.0])
            elif u < 0.06:
                m = np.array([0.0, 0.0, 0.4])  # no horizontal component
            elif u < 0.08:
                m = np.zeros(2)  # malformed
            elif u < 0.1:
                m = m.tolist()  # a list: the Python path
            elif u < 0.12:
                m = -m
            out.append(MagSample(s.time_s, m))
    return out


def _state(ekf: Ekf) -> tuple:
    return (ekf.xs.tobytes(), ekf.P.tobytes(), ekf._ibuf[:K.IB_IWORK].tobytes(), repr(ekf._nis),
            repr(ekf._innovations), repr(ekf.rejected), ekf._t_gps, ekf._t_pos, ekf._wind_on, ekf._gps_origin,
            ekf._height_init, ekf._baro_init, ekf._yaw_from_mag)


@pytest.mark.parametrize("config", [None, {"accel_model": "gravity", "rate_lpf_cutoff_hz": 15.0}])
def test_compiled_corrections_match_the_python_methods(config):
    stream = _faulty_stream()
    fast = CountingEkf(make_estimator("ekf", config=config).config)
    ref = Ekf(fast.config)
    n_corr = 0
    for i, s in enumerate(stream):
        if isinstance(s, ImuSample):
            fast.process(s)
            ref.predict(s)
        else:
            n_corr += 1
            assert fast.process(s) == ref._correct(s)  # the Python methods only
        assert _state(fast) == _state(ref), (i, s)
        if i % 5 == 0:
            assert fast.estimate_row().tobytes() == ref.estimate_row().tobytes(), (i, s)
    r = fast.rejected
    assert r["resets"] >= 3 and r["range"] > 0 and r["baro"] > 0 and r["mag"] > 0 and r["gps"] > 0
    assert r["range_invalid"] > 0 and r["baro_nan"] > 0 and r["mag_nan"] > 0 and r["gps_nan"] > 0
    assert r["malformed"] > 0 and "position" in r
    assert 0 < fast.python_calls < 0.4 * n_corr  # most corrections went through the kernels


def test_correct_uses_the_same_paths_and_returns_the_estimate():
    stream = _faulty_stream(4.0, seed=1)
    a, b = make_estimator("ekf"), make_estimator("ekf")
    for s in stream:
        e = a.correct(s) if not isinstance(s, ImuSample) else a.update(s)
        b.process(s)
        if e is not None:
            assert e.quat_wxyz.tobytes() == b.xs[:4].tobytes() and e.rejected == b.rejected
    assert _state(a) == _state(b)


def test_estimate_row_tail_equals_the_estimate_dicts():
    stream = _faulty_stream(5.0, seed=2)
    ekf = make_estimator("ekf")
    for i, s in enumerate(stream):
        ekf.process(s)
        if i % 37 == 0:
            row = ekf.estimate_row()
            est = ekf.estimate()
            for j, k in enumerate(ROW_SENSORS):
                for col, d in ((ROW_NIS, est.nis), (ROW_INNOV, est.innovations)):
                    v = row[col + j]
                    assert (k not in d and math.isnan(v)) or (k in d and np.float64(d[k]).tobytes() == v.tobytes())
            for j, k in enumerate(ROW_COUNTERS):
                v = row[ROW_COUNT + j]
                assert (k not in est.rejected and math.isnan(v)) or v == est.rejected[k]
    assert "position" in ekf.rejected and ekf.estimate_row()[ROW_COUNT + ROW_COUNTERS.index("position")] >= 0


def test_estimate_row_rejects_a_short_output_array():
    ekf = make_estimator("ekf")
    with pytest.raises(ValueError):
        ekf.estimate_row(np.zeros(10))


def test_joseph_update1_equals_the_general_update():
    rng = np.random.default_rng(3)
    n = K.NE
    cases = 0
    for trial in range(400):
        A = rng.normal(size=(n, n)) * rng.uniform(0.01, 1.0)
        P = A @ A.T + np.eye(n) * 1e-6
        xs = np.zeros(K.NX)
        xs[K.XQ:K.XQ + 4] = rng.normal(size=4)
        xs[K.XQ:K.XQ + 4] /= np.linalg.norm(xs[K.XQ:K.XQ + 4])
        H = np.zeros((1, n))
        for k in rng.choice(n, size=int(rng.integers(1, 4)), replace=False):
            H[0, k] = rng.normal()
        innov = np.array([rng.normal() * (10.0 if trial % 3 == 0 else 0.1)])
        if trial % 50 == 7:
            innov[0] = np.nan
        if trial % 50 == 11:
            P[2, 5] = P[5, 2] = np.inf
        Rm = np.array([[rng.uniform(1e-4, 1.0)]])
        gate = 10.83
        x1, P1, d1 = xs.copy(), P.copy(), np.zeros(n)
        x2, P2, d2 = xs.copy(), P.copy(), np.zeros(n)
        nis1 = K.joseph_update(x1, P1, innov, H, Rm, gate, False, 1e-12, d1, np.zeros((n, n)), np.zeros((n, n)))
        nis2 = K.joseph_update1(x2, P2, innov, H, Rm, gate, 1e-12, d2, np.zeros((n, n)), np.zeros((n, n)),
                                np.zeros((3, n)), np.zeros(n, np.int64))
        assert np.float64(nis1).tobytes() == np.float64(nis2).tobytes()
        assert x1.tobytes() == x2.tobytes() and P1.tobytes() == P2.tobytes()
        if nis1 == nis1 and nis1 <= gate:
            assert d1.tobytes() == d2.tobytes()
            cases += 1
    assert cases > 100


def test_compiled_heading_equals_heading_from_mag():
    rng = np.random.default_rng(5)
    mags = rng.normal(size=(20000, 3)) * rng.uniform(1e-6, 1.0, size=(20000, 1))
    ang = rng.uniform(-math.pi, math.pi, size=(20000, 2))
    special = [(np.zeros(3), 0.1, 0.2), (np.array([0.0, 0.0, 0.5]), 0.0, 0.0), (np.array([np.nan, 0, 0]), 0.1, 0.0),
               (np.array([np.inf, 0.1, 0.0]), 0.0, 0.0), (np.array([0.2, 0.0, 0.4]), 0.0, math.pi / 2),
               (np.array([-0.2, 0.0, 0.4]), 0.0, 0.0), (np.array([-0.2, -0.0, 0.4]), 0.0, 0.0)]
    cases = [(mags[i], ang[i, 0], ang[i, 1]) for i in range(mags.shape[0])] + special
    for m, phi, theta in cases:
        for decl in (0.0, 0.05236, -3.0):
            a = heading_from_mag(m, phi, theta, decl)
            b = K.heading_from_mag_c(m, phi, theta, decl)
            assert np.float64(a).tobytes() == np.float64(b).tobytes() or (math.isnan(a) and math.isnan(b))


def test_range_noise_is_numpy_power_not_a_product():
    """R = (σ·cosφcosθ) ** 2 as the Python method computes it (libm pow, which differs from x·x now and then)."""
    ekf = make_estimator("ekf")
    for s in _faulty_stream(1.0, seed=0):
        if isinstance(s, ImuSample):
            ekf.predict(s)
    assert ekf._height_init is False
    ekf._height_init = True
    rng = np.random.default_rng(8)
    xs0, P0, fb0, ib0 = ekf.xs.copy(), ekf.P.copy(), ekf._fbuf.copy(), ekf._ibuf.copy()
    differs = 0
    for _ in range(3000):
        q = np.array([1.0, *rng.normal(0.0, 0.1, 3)])
        xs0[K.XQ:K.XQ + 4] = q / np.linalg.norm(q)
        ekf.xs[:] = xs0
        c22 = ekf._r22()
        want = (ekf.config.range_sigma_m * c22) ** 2
        xs, P, fb, ib = xs0.copy(), P0.copy(), fb0.copy(), ib0.copy()
        nis = K.range_fuse(xs, P, fb, ib, 1.0, True, 0.05, 8.0)
        if c22 < math.cos(ekf.config.range_max_tilt_rad):
            assert nis == K.NOT_HANDLED and xs.tobytes() == xs0.tobytes()
            continue
        assert nis >= 0.0
        assert np.float64(fb[K.FB_RM]).tobytes() == np.float64(want).tobytes()
        differs += float(want) != float(ekf.config.range_sigma_m * c22) * float(ekf.config.range_sigma_m * c22)
    assert differs > 0  # the case this test is about occurred
