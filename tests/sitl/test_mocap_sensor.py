"""The simulated motion-capture sensor: schedule, noise, latency, dropouts, seeding (sitl.mocap)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.config import ConfigError
from sitl.mocap import Mocap, MocapConfig, PositionSample
from sitl.rotations import euler_to_quat, quat_to_euler
from sitl.samples import TruthState


def truth(t: float, pos=(1.0, -2.0, -1.5), euler=(0.1, -0.2, 0.3)) -> TruthState:
    state = np.zeros(12)
    state[0:3] = pos
    state[6:9] = euler
    z = np.zeros(3)
    return TruthState(t, state, euler_to_quat(*euler), z, z, z, np.zeros(4), z)


def run(m: Mocap, duration_s: float, dt_s: float = 0.001) -> list[tuple[float, PositionSample]]:
    """Poll at every physics step; (delivery time, sample)."""
    out = []
    for k in range(int(round(duration_s / dt_s)) + 1):
        t = k * dt_s
        out += [(t, s) for s in m.poll(truth(t))]
    return out


def test_rate_noise_and_truth():
    got = run(Mocap(MocapConfig(rate_hz=100.0, pos_noise_m=0.0015), seed=3), 20.0)
    assert len(got) == 2001  # t = 0, 0.01, ..., 20.0
    times = np.array([s.time_s for _, s in got])
    np.testing.assert_allclose(np.diff(times), 0.01, atol=1e-9)
    err = np.array([s.pos_ned_m - s.truth_pos_ned_m for _, s in got])
    np.testing.assert_allclose(got[0][1].truth_pos_ned_m, [1.0, -2.0, -1.5])
    assert np.all(np.abs(err.mean(axis=0)) < 3 * 0.0015 / np.sqrt(len(got)) + 1e-6)
    np.testing.assert_allclose(err.std(axis=0), 0.0015, rtol=0.08)
    assert abs(np.corrcoef(err[:-1, 0], err[1:, 0])[0, 1]) < 0.1  # white
    assert all(s.sigma_m == 0.0015 and s.source == "mocap" and s.quat_wxyz is None for _, s in got)


def test_latency_delays_delivery_not_the_timestamp():
    got = run(Mocap(MocapConfig(latency_s=0.025), seed=0), 1.0)
    assert got[0][1].time_s == 0.0
    for t_rx, s in got:
        assert t_rx == pytest.approx(s.time_s + 0.025, abs=1.1e-3)
    m = Mocap(MocapConfig(latency_s=0.025), seed=0)
    m.poll(truth(0.0))
    assert m.next_time_s == pytest.approx(0.01)  # the next grid sample comes before the first delivery


def test_dropouts_and_outages_do_not_shift_the_noise():
    clean = {s.time_s: s.pos_ned_m for _, s in run(Mocap(seed=7), 10.0)}
    m = Mocap(MocapConfig(dropout_prob=0.3, outages_s=((2.0, 4.0),)), seed=7)
    lossy = run(m, 10.0)
    kept = {s.time_s: s.pos_ned_m for _, s in lossy}
    assert not any(2.0 <= t < 4.0 for t in kept)
    frac = len(kept) / (len(clean) - 200)
    assert 0.62 < frac < 0.78
    assert m.dropped == len(clean) - len(kept) and m.emitted == len(kept)
    for t, p in kept.items():
        np.testing.assert_array_equal(p, clean[t])


def test_seeded_and_independent_per_seed():
    a = [s.pos_ned_m for _, s in run(Mocap(seed=1), 0.5)]
    b = [s.pos_ned_m for _, s in run(Mocap(seed=1), 0.5)]
    c = [s.pos_ned_m for _, s in run(Mocap(seed=2), 0.5)]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_attitude_option_is_close_to_truth():
    got = run(Mocap(MocapConfig(attitude=True, att_noise_rad=0.002), seed=4), 2.0)
    e = np.array([quat_to_euler(s.quat_wxyz) for _, s in got])
    np.testing.assert_allclose(np.linalg.norm([s.quat_wxyz for _, s in got], axis=1), 1.0, atol=1e-12)
    d = e - np.array([0.1, -0.2, 0.3])
    assert np.all(np.abs(d) < 0.01) and 0.0005 < d.std() < 0.004


@pytest.mark.parametrize("bad", [{"rate_hz": 0.0}, {"pos_noise_m": -1.0}, {"dropout_prob": 1.5},
                                 {"latency_s": float("nan")}, {"outages_s": ((3.0, 1.0),)}])
def test_bad_config_raises(bad):
    with pytest.raises(ConfigError):
        MocapConfig(**bad)


def test_from_table_rejects_unknown_keys():
    m = Mocap.from_table({"rate_hz": 50, "outages_s": [[1, 2]]})
    assert m.config.rate_hz == 50.0 and m.config.outages_s == ((1.0, 2.0),)
    with pytest.raises(ConfigError, match="mocap.frobnicate"):
        Mocap.from_table({"frobnicate": 1})


@settings(max_examples=30, deadline=None)
@given(rate=st.floats(5.0, 400.0), latency=st.floats(0.0, 0.1))
def test_every_grid_sample_delivered_once_in_order(rate, latency):
    m = Mocap(MocapConfig(rate_hz=rate, latency_s=latency), seed=0)
    t, out = 0.0, []
    while t < 1.0:  # event-driven, as the closed loop steps it
        out += m.poll(truth(t))
        t = m.next_time_s
    times = [s.time_s for s in out]
    assert times == sorted(times) and len(set(times)) == len(times)
    n_grid = int(np.floor((1.0 - latency) * rate + 1e-9)) + 1 if latency < 1.0 else 0
    assert abs(len(times) - n_grid) <= 1
