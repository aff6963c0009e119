"""``sitl.segment.advance_imu`` is the per-event path (advance_to + truth + poll), bit for bit."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sitl.airframe import load_airframe
from sitl.plant import Plant
from sitl.samples import ImuSample
from sitl.segment import IMU_ROW_WIDTH, ImuSegments, advance_imu, imu_samples
from sitl.sensors import SensorSuite


def _pair(seed: int, overrides: dict | None = None) -> tuple[tuple[Plant, SensorSuite], tuple[Plant, SensorSuite]]:
    af = load_airframe()
    return tuple((Plant(af, seed=seed), SensorSuite(af, seed=seed, overrides=overrides)) for _ in range(2))


def _run(plant: Plant, suite: SensorSuite, t_end: float, ctrl_dt: float, cmd_of, n_rows: int | None = None) -> list:
    """The closed loop's event loop with a command schedule: every sample, in order; with ``n_rows``, the
    IMU-only events first through ``advance_imu`` in blocks of at most ``n_rows`` (as the runner does)."""
    out = []
    rows = np.empty((n_rows, IMU_ROW_WIDTH)) if n_rows else None
    tick, next_ctrl = 0, 0.0
    while next_ctrl < t_end:
        if rows is not None:
            n = advance_imu(plant, suite, math.inf, next_ctrl, rows)
            out.extend(imu_samples(rows[:n]))
        t_sens = suite.next_time_s
        plant.advance_to(min(t_sens, next_ctrl))
        now = plant.time_s
        if t_sens <= now + 1e-9:
            out.extend(suite.poll(plant.truth()))
        if next_ctrl <= now + 1e-9:
            plant.set_command(cmd_of(now))
            out.append(("tick", now, plant.truth().state.copy()))
            tick += 1
            next_ctrl = tick * ctrl_dt
    return out


def _same(a: list, b: list) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        if isinstance(x, tuple):
            assert x[0] == y[0] and x[1] == y[1] and np.array_equal(x[2], y[2])
            continue
        assert type(x) is type(y)
        for f in dataclasses.fields(x):
            u, v = getattr(x, f.name), getattr(y, f.name)
            if isinstance(u, np.ndarray):
                assert np.array_equal(u, v, equal_nan=True), f.name
            elif isinstance(u, float) and math.isnan(u):
                assert math.isnan(v), f.name
            else:
                assert u == v, f.name


def _hover_then_drop(plant: Plant):
    hover = float(plant.airframe.motor.inverse_us(plant.airframe.hover_thrust_per_rotor_n))
    lo, hi = plant.airframe.motor.pwm_min_us, plant.airframe.motor.pwm_max_us

    def cmd(t: float) -> np.ndarray:
        if t < 0.3:
            return np.full(plant.n_rotors, hi)  # climb
        if t < 1.5:
            return np.full(plant.n_rotors, lo)  # fall: touchdown events
        return np.full(plant.n_rotors, hover)
    return cmd


@pytest.mark.parametrize("ctrl_hz", [250.0, 500.0, 100.0])  # on the 1 kHz physics grid
def test_segments_equal_per_event(ctrl_hz: float) -> None:
    (pa, sa), (pb, sb) = _pair(7)
    a = _run(pa, sa, 2.0, 1.0 / ctrl_hz, _hover_then_drop(pa))
    b = _run(pb, sb, 2.0, 1.0 / ctrl_hz, _hover_then_drop(pb), 64)
    _same(a, b)
    assert pa.events == pb.events and any(e["type"] == "touchdown" for e in pa.events)
    assert np.array_equal(pa._buf, pb._buf)


def test_segments_with_faults_block_refills_and_small_row_buffer() -> None:
    ov = {"imu": {"spike_prob": 0.05}, "rangefinder": {"dropout_prob": 0.3}}
    (pa, sa), (pb, sb) = _pair(3, ov)
    a = _run(pa, sa, 9.5, 1.0 / 250.0, _hover_then_drop(pa))  # > 4096 IMU samples: noise blocks refill
    b = _run(pb, sb, 9.5, 1.0 / 250.0, _hover_then_drop(pb), 1)  # one row at a time: "rows full" path
    _same(a, b)
    assert any(isinstance(s, ImuSample) and s.truth_spike for s in a)


def test_segment_stops_before_other_sensors_and_t_stop() -> None:
    (p, s), _ = _pair(1)
    rows = np.empty((1000, IMU_ROW_WIDTH))
    assert advance_imu(p, s, math.inf, math.inf, rows) == 1  # every sensor is due at t = 0: the IMU first,
    assert len(s.poll(p.truth())) == len(s.names) - 1  # then the others per event
    n = advance_imu(p, s, math.inf, math.inf, rows)  # baro/mag at 50 Hz, range at 20-50 Hz, GPS at 10 Hz
    others = [v for i, v in enumerate(s._nt) if i != 0]
    assert n >= 1 and abs(rows[n - 1, 0] - min(others)) < 1e-9  # the IMU sample shared with the next sensor
    due = s.poll(p.truth())  # ... leaves that sensor (not the IMU) due now
    assert due and not any(isinstance(x, ImuSample) for x in due)
    t_stop = p.time_s + 0.0045
    n2 = advance_imu(p, s, t_stop, math.inf, rows)
    assert n2 >= 1 and rows[n2 - 1, 0] < t_stop


def test_segments_into_one_buffer_from_an_offset() -> None:
    """``advance(..., rows, start)`` writes rows[start:] (what the deferred log's IMU buffer takes): the same
    samples as a fresh block each segment, rows before ``start`` untouched, and it stops when the buffer is full."""
    (pa, sa), (pb, sb) = _pair(5)
    seg_a, seg_b = ImuSegments(pa, sa), ImuSegments(pb, sb)
    buf = np.full((40, IMU_ROW_WIDTH), -7.0)
    k = 3
    got, want = [], []
    for tick in range(1, 60):
        t_ctrl = tick / 250.0
        blk = np.empty((64, IMU_ROW_WIDTH))
        n_a, at_a = seg_a.advance(math.inf, t_ctrl, blk)
        want.append(blk[:n_a].copy())
        if k + n_a > len(buf):  # the buffer would be full: the segment stops there (rows full), as the log flushes
            n_b, at_b = seg_b.advance(math.inf, t_ctrl, buf, k)
            assert n_b == len(buf) - k
            break
        n_b, at_b = seg_b.advance(math.inf, t_ctrl, buf, k)
        assert (n_b, at_b) == (n_a, at_a)
        got.append(buf[k:k + n_b].copy())
        k += n_b
        for plant, suite in ((pa, sa), (pb, sb)):  # the per-event rest up to the tick, identical on both sides
            t_sens = suite.next_time_s
            plant.advance_to(min(t_sens, t_ctrl))
            if t_sens <= plant.time_s + 1e-9:
                suite.poll(plant.truth())
    assert np.array_equal(buf[:3], np.full((3, IMU_ROW_WIDTH), -7.0))
    assert len(got) > 5 and all(np.array_equal(g, w) for g, w in zip(got, want, strict=False))
