"""The compiled per-event paths of baro, rangefinder and GPS give exactly what their plain-Python forms give."""

from __future__ import annotations

import dataclasses
import gc

import numpy as np
import pytest

from sitl.samples import TruthState
from sitl.sensors import Baro, BaroConfig, Gps, GpsConfig, Rangefinder, RangefinderConfig, synthetic_batch
from sitl.sensors._common import BLOCK_ROWS

N = BLOCK_ROWS + 700  # crosses a block boundary of every stream


def same(a, b) -> bool:
    """Field by field, the same values, types and float bit patterns (NaN included)."""
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if not (isinstance(y, np.ndarray) and x.dtype == y.dtype and x.shape == y.shape
                    and x.tobytes() == y.tobytes()):
                return False
        elif type(x) is not type(y) or (x != y and not (x != x and y != y)):
            return False
        elif isinstance(x, float) and np.float64(x).tobytes() != np.float64(y).tobytes():
            return False
    return True


def tricky_truths(n: int, seed: int = 7) -> list[TruthState]:
    """Random attitudes and heights with zero/NaN/tiny quaternions, ground contact, NaN heights, 20 km altitude."""
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((n, 4))
    q[:, 0] += 4.0
    q[::97] = 0.0
    q[5::211] = np.nan
    q[7::53] *= 1e-200
    q[9::29, 0] = 0.1  # steep tilts
    pd = -np.abs(rng.standard_normal(n)) * 3.0
    pd[::13] = 0.5
    pd[3::41] = -20000.0
    pd[11::59] = np.nan
    pd[17::61] = -9.0
    pd[19::71] = -0.03
    vel = rng.standard_normal((n, 3))
    vel[23::89] = np.nan
    pos = rng.standard_normal((n, 3)) * 100.0
    out = []
    for i in range(n):
        st = np.zeros(12)
        st[0:2] = pos[i, :2]
        st[2] = pd[i]
        out.append(TruthState(i / 50.0, st, q[i].copy(), vel[i].copy(), np.zeros(3), np.zeros(3), np.zeros(4),
                              np.zeros(3), False))
    return out


TRUTHS = tricky_truths(N)


def compare(make, changes: dict[int, dict]) -> None:
    """``make()`` twice (same seed): one through ``measure``, one through ``_measure_py``; config changes at the
    given sample indices, then a batch and one more sample (the states carry over between the paths)."""
    fast, ref = make(), make()
    for i, tr in enumerate(TRUTHS):
        if i in changes:
            fast.configure(**changes[i])
            ref.configure(**changes[i])
        a, b = fast.measure(tr), ref._measure_py(tr)
        assert same(a, b), (i, a, b)
    batch = synthetic_batch(np.arange(300) / 50.0 + 1000.0)
    assert fast.sample_batch(batch).tobytes() == ref.sample_batch(batch).tobytes()
    assert same(fast.measure(TRUTHS[1]), ref._measure_py(TRUTHS[1]))


def test_baro_compiled_matches_python():
    compare(lambda: Baro(seed=3), {2000: {"rate_hz": 25.0, "pressure_noise_pa": 3.0, "home_alt_m": 12000}})


def test_baro_compiled_matches_python_with_negative_pressures():
    compare(lambda: Baro(BaroConfig(pressure_offset_pa=-101000.0, drift_sigma_pa=0.0, home_alt_m=0), seed=4), {})


@pytest.mark.parametrize("cfg", [
    RangefinderConfig(),
    RangefinderConfig(dropout_prob=0.2, outlier_prob=0.05, mount_offset_frd_m=(0.1, -0.05, 0.02)),
    RangefinderConfig(noise_sigma_m=0.0, noise_sigma_rel=0.0, max_tilt_rad=1.2),
    RangefinderConfig(min_range_m=0, max_range_m=8, noise_sigma_m=0.5),  # integer bounds: the Python path
])
def test_rangefinder_compiled_matches_python(cfg):
    compare(lambda: Rangefinder(cfg, seed=3), {2500: {"dropout_prob": 0.5, "outlier_prob": 0.3},
                                               4000: {"dropout_prob": 1, "outlier_prob": 0}})


def test_rangefinder_reports_every_status():
    r = Rangefinder(RangefinderConfig(dropout_prob=0.2, outlier_prob=0.1), seed=1)
    got = [r.measure(tr) for tr in TRUTHS[:2000]]
    assert {s.status for s in got} == {"ok", "out_of_range", "dropout"}
    assert any(s.truth_outlier and s.valid for s in got)
    assert all((s.range_m == s.range_m) == s.valid for s in got)


def test_gps_compiled_matches_python():
    compare(lambda: Gps(seed=3), {1000: {"fix_type": 1}, 1500: {"fix_type": 3, "drift_tau_s": 5.0},
                                  3000: {"home_alt_m": 100, "home_lat_deg": -33.9}})


def test_gps_int_config_matches_python():
    compare(lambda: Gps(GpsConfig(home_lat_deg=47, home_lon_deg=8, home_alt_m=400, pos_noise_h_m=1), seed=9), {})


@pytest.mark.parametrize("make", [lambda: Baro(seed=1), lambda: Rangefinder(seed=1), lambda: Gps(seed=1)])
def test_per_event_path_keeps_no_python_lists_of_its_blocks(make):
    """The compiled paths read the draw blocks in place: no 4096 small lists per block for the collector."""
    s = make()
    truths = TRUTHS[:50]
    enabled = gc.isenabled()
    gc.disable()
    try:
        before = gc.get_count()[0]
        for _ in range(100):  # 5000 samples: the first block and a refill on the way
            for tr in truths:
                s.measure(tr)
        grown = gc.get_count()[0] - before
    finally:
        if enabled:
            gc.enable()
    assert grown < 200  # the tolist of one block alone would be BLOCK_ROWS
