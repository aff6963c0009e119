"""The compiled / cached per-event path of plant and sensors gives exactly what the plain Python forms give."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl import plant as plant_mod
from sitl.airframe import load_airframe
from sitl.environment import Gust, Turbulence, Wind
from sitl.samples import ImuSample, TruthState
from sitl.sensors import Imu, ImuConfig, SensorSuite, synthetic_batch
from sitl.sensors import _kernels as K
from sitl.sensors._common import BLOCK_ROWS, SharedStream, Stream
from sitl.sensors.imu import _imu_sample


def fields_equal(a, b) -> bool:
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if not (isinstance(y, np.ndarray) and x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True)):
                return False
        elif not (type(x) is type(y) and (x == y or (x != x and y != y))):
            return False
    return True


@pytest.fixture(scope="module")
def af():
    return load_airframe()


def test_fast_built_samples_equal_constructed_ones():
    o = np.arange(34.0)
    ts = plant_mod._truth_state(1.5, o, True)
    ref = TruthState(1.5, o[1:13], o[13:17], o[17:20], o[20:23], o[23:26], o[30:], o[26:29], True)
    assert fields_equal(ts, ref) and ts == ts and repr(ts) == repr(ref)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ts.time_s = 2.0  # type: ignore[misc]
    v = np.arange(12.0)
    smp = _imu_sample(0.25, v, 30.0, False)
    assert fields_equal(smp, ImuSample(0.25, v[0:3], v[3:6], 30.0, v[6:9], v[9:12], False))


def test_truth_is_fresh_and_matches_a_separately_computed_row(af):
    p = plant_mod.Plant(af, seed=3, wind=Wind(gusts=(Gust(0.0, 1.0, (1.0, 2.0, 0.0)),)))
    hover = af.motor.inverse_us(af.hover_thrust_per_rotor_n / af.thrust_scale)
    p.set_command(hover + 50.0)
    p.advance_to(0.3)
    a, b = p.truth(), p.truth()
    assert a.state is not b.state and fields_equal(a, b)
    p._row_ok = False  # force the separate compiled truth call
    c = p.truth()
    assert fields_equal(a, c) and c.time_s == p.time_s == pytest.approx(0.3)
    before = a.state.copy()
    p.step(5)
    np.testing.assert_array_equal(a.state, before)  # handed-out arrays are never overwritten
    p.set_wind(Wind(constant_ned_m_s=(4.0, 0.0, 0.0)))
    assert p.truth().wind_ned_m_s[0] == pytest.approx(4.0)  # a wind change is seen without stepping


def test_set_command_fast_and_checked_paths_agree(af):
    p, q = plant_mod.Plant(af, seed=1), plant_mod.Plant(af, seed=1)
    p.set_command(np.array([1500.0, 1510.0, 1490.0, 1500.0]))
    q.set_command([1500, 1510, 1490, 1500])  # list of ints: the checked path
    np.testing.assert_array_equal(p.command_us, q.command_us)
    with pytest.raises(ValueError, match="finite"):
        p.set_command(np.array([1500.0, np.nan, 1500.0, 1500.0]))
    np.testing.assert_array_equal(p.command_us, q.command_us)  # nothing written
    with pytest.raises(ValueError, match="shape"):
        p.set_command(np.array([1500.0, 1500.0]))


def test_plant_time_tracks_the_kernel_clock_through_all_paths(af):
    p = plant_mod.Plant(af, seed=0)
    p.step(7)
    p.advance_to(0.0125)
    p.simulate(0.01, np.full(4, 1100.0), 1000.0)
    assert p.time_s == float(p._st[0]) * p.dt_s == p.truth().time_s
    p.reset()
    assert p.time_s == 0.0 and p.truth().time_s == 0.0


@settings(max_examples=30, deadline=None)
@given(ops=st.lists(st.one_of(st.just(0), st.integers(1, 5000)), min_size=1, max_size=10),
       block=st.sampled_from([7, 64]))
def test_shared_stream_serves_the_same_numbers_as_a_stream(ops, block):
    cur = np.zeros(2, dtype=np.int64)
    a = SharedStream(np.random.Generator(np.random.SFC64(5)), np.empty((block, 3)), cur, 1)
    b = Stream(np.random.Generator(np.random.SFC64(5)), 3, block=block)
    for k in ops:
        if k == 0:
            assert a.one() == b.one()
        else:
            np.testing.assert_array_equal(a.take(k, lead=1)[1:], b.take(k, lead=1)[1:])


@pytest.mark.parametrize("spike_prob", [0.0, 0.3])
def test_imu_kernel_matches_the_scalar_model_across_block_refills(spike_prob):
    """The compiled IMU against a plain-Python transcription of the model (module docstring of sitl.sensors.imu)."""
    cfg = ImuConfig(spike_prob=spike_prob, gyro_range_rad_s=0.5, misalignment_rad=(0.01, -0.02, 0.03))
    imu, ref = Imu(cfg, seed=4), Imu(cfg, seed=4)
    n = BLOCK_ROWS + 300  # crosses a block boundary of every stream
    t = np.arange(n) / 500.0
    batch = synthetic_batch(t, body_rates_frd_rad_s=np.c_[0.6 * np.sin(t), 0 * t + 0.1, t * 0.0],
                            accel_ned_m_s2=np.c_[np.cos(t), 0 * t, 0 * t])
    gain = [ref._pk[K.IMU_GAIN + 3 * i:K.IMU_GAIN + 3 * i + 3].tolist() for i in range(6)]
    bias = ref.bias.tolist()
    # the blocks the sensor's streams will draw (noise, walk, events generators, in order)
    noise = [ref._rngs[1].standard_normal((BLOCK_ROWS, 6)) for _ in range(2)]
    walk = [ref._rngs[2].standard_normal((BLOCK_ROWS, 6)) for _ in range(2)]
    ev = [ref._rngs[3].random((BLOCK_ROWS, 7)) for _ in range(2)] if spike_prob else None
    sig, k, rng_, spk = ref._sigma, ref._walk_step, ref._range, ref._spike
    spikes = 0
    for i in range(n):
        tr = batch.at(i)
        got = imu.measure(tr)
        x = [*tr.state[9:12].tolist(), *tr.specific_force_frd_m_s2.tolist()]
        z = noise[i // BLOCK_ROWS][i % BLOCK_ROWS]
        y = [gain[j][0] * x[3 * (j // 3)] + gain[j][1] * x[3 * (j // 3) + 1] + gain[j][2] * x[3 * (j // 3) + 2]
             + bias[j] + sig[j] * z[j] for j in range(6)]
        w = walk[i // BLOCK_ROWS][i % BLOCK_ROWS]
        bias = [bias[j] + k[j] * w[j] for j in range(6)]
        spike = False
        if spike_prob:
            u = ev[i // BLOCK_ROWS][i % BLOCK_ROWS]
            if u[0] < spike_prob:
                spike = True
                y = [y[j] - spk[j] if u[j + 1] < 0.5 else y[j] + spk[j] for j in range(6)]
        y = [min(max(y[j], -rng_[j]), rng_[j]) for j in range(6)]
        assert got.truth_spike == spike
        spikes += spike
        assert np.concatenate([got.gyro_frd_rad_s, got.accel_frd_m_s2]).tolist() == y
        assert np.concatenate([got.truth_gyro_frd_rad_s, got.truth_accel_frd_m_s2]).tolist() == x
    assert imu.bias.tolist() == bias
    assert (spikes > 0) == (spike_prob > 0)


def test_suite_next_time_cache_follows_every_schedule_change(af):
    suite = SensorSuite(af, seed=0)

    def fresh():
        return min(s.next_time_s for s in suite.sensors.values())

    batch = synthetic_batch(np.arange(40) / 1000.0)
    for i in range(20):
        suite.poll(batch.at(i))
        assert suite.next_time_s == fresh()
    suite["baro"].poll(batch.at(25))  # a sensor polled on its own
    assert suite.next_time_s == fresh()
    suite.configure("imu", rate_hz=100.0)
    assert suite.next_time_s == fresh()
    suite["gps"].sample_batch(synthetic_batch(np.arange(50, 300) / 1000.0))
    suite.sample_batch(synthetic_batch(np.arange(300, 400) / 1000.0))
    assert suite.next_time_s == fresh()
    assert suite.poll(batch.at(0)) == []  # nothing due in the past


def test_closed_loop_style_run_is_deterministic_with_turbulence(af):
    def run():
        wind = Wind(constant_ned_m_s=(2.0, 0.0, 0.0), turbulence=Turbulence(sigma_h_m_s=1.0, sigma_v_m_s=0.5))
        p = plant_mod.Plant(af, seed=2, wind=wind)
        s = SensorSuite(af, seed=2, overrides={"imu": {"spike_prob": 0.1}})
        hover = af.motor.inverse_us(af.hover_thrust_per_rotor_n / af.thrust_scale)
        got = []
        while s.next_time_s < 0.4:
            p.advance_to(s.next_time_s)
            p.set_command(hover + 40.0)
            got += s.poll(p.truth())
        return got

    a, b = run(), run()
    assert len(a) == len(b) > 200 and all(fields_equal(x, y) for x, y in zip(a, b, strict=True))
