"""ControlChain: one compiled call per tick, bit-identical to controller.update + mixer.allocate + inverse.command.

Every test runs a chain and an independent set of the three stage objects (the reference, per-object path)
on the same inputs and compares every output field bitwise (NaN-aware), the sample objects field by field
(types too), and the stages' state and counters after every tick.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from ctrl_airframes import AF_HEXA, AF_PLUS, AF_X
from hypothesis import given, settings
from hypothesis import strategies as st

from quadlink.control import ControlChain, Mixer, MotorInverse, make_control_chain, make_controller
from quadlink.control.chain import (
    ROW_CTRL_SATURATED,
    ROW_MOTOR,
    ROW_RP_SCALE,
    ROW_SATURATED,
    ROW_SHIFT,
    ROW_STATUS,
    ROW_THRUST,
    ROW_TORQUE,
    ROW_YAW_SCALE,
    S_CTRL_HELD,
    S_ESC_HELD,
    S_MIX_BAD,
    S_MIX_SAT,
)
from quadlink.samples import EscCommand, MotorThrusts, Setpoint, StateEstimate, Wrench

CONTROLLERS = ("lqr", "pd", "pid")


def bits_equal(a, b) -> bool:
    """Same shape and the same float64 bits everywhere, NaN matching NaN (-0.0 is not 0.0)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        return False
    na, nb = np.isnan(a), np.isnan(b)
    return bool(np.array_equal(na, nb) and np.array_equal(a[~na].view(np.int64), b[~nb].view(np.int64)))


class Pair:
    """A chain and a reference (controller, mixer, inverse) built alike; ``tick`` runs both and compares."""

    def __init__(self, name: str, airframe=AF_X, lag_compensation: bool = False, config=None) -> None:
        self.chain = make_control_chain(name, airframe, config=config, lag_compensation=lag_compensation)
        self.ctrl = make_controller(name, airframe, config=config)
        self.mixer = Mixer(airframe)
        self.inverse = MotorInverse(airframe, lag_compensation=lag_compensation)
        self.codes = 0
        self.ticks = 0
        self.saturated_ticks = 0

    def reset(self) -> None:
        self.chain.reset()
        self.ctrl.reset()

    def tick(self, est, sp) -> np.ndarray:
        w0 = self.ctrl.update(est, sp)
        t0 = self.mixer.allocate(w0)
        c0 = self.inverse.command(t0)
        row = self.chain.step(est, sp)
        self.ticks += 1
        self.codes |= int(row[ROW_STATUS])
        self.saturated_ticks += bool(row[ROW_SATURATED])
        assert row.dtype == np.float64 and row.shape == (self.chain.row_size,)
        # the row, field by field
        assert bits_equal(row[ROW_THRUST], w0.thrust_n)
        assert bits_equal(row[ROW_TORQUE:ROW_TORQUE + 3], w0.torque_frd_nm)
        assert bits_equal(row[self.chain.motor_slice], t0.thrust_n)
        assert row[ROW_SATURATED] == float(t0.saturated)
        assert bits_equal(row[self.chain.cmd_slice], c0.cmd_us)
        assert row[ROW_CTRL_SATURATED] == float(self.ctrl.saturated)
        rep = self.mixer.last_report
        assert bits_equal(row[[ROW_RP_SCALE, ROW_YAW_SCALE, ROW_SHIFT]],
                          [rep["rp_scale"], rep["yaw_scale"], rep["thrust_shift_n"]])
        # the sample objects, as the three calls build them
        w1, t1, c1 = self.chain.samples(row, getattr(est, "time_s", 0.0))
        for a, b in ((w0, w1), (t0, t1), (c0, c1)):
            assert type(a) is type(b)
        assert type(w1.thrust_n) is type(w0.thrust_n) and w1.time_s == w0.time_s
        assert bits_equal(w1.thrust_n, w0.thrust_n) and bits_equal(w1.torque_frd_nm, w0.torque_frd_nm)
        assert w1.torque_frd_nm.dtype == w0.torque_frd_nm.dtype
        assert t1.time_s == t0.time_s and t1.saturated is t0.saturated and bits_equal(t1.thrust_n, t0.thrust_n)
        assert c1.time_s == c0.time_s and bits_equal(c1.cmd_us, c0.cmd_us) and c1.cmd_us.dtype == c0.cmd_us.dtype
        # the stages' state and counters
        ch = self.chain
        assert bits_equal(ch.controller._ws, self.ctrl._ws)
        assert bits_equal(ch.controller.integrators, self.ctrl.integrators)
        assert bits_equal(ch.controller.actuator_states, self.ctrl.actuator_states)
        assert ch.controller.bad_inputs == self.ctrl.bad_inputs
        assert ch.controller.saturated is self.ctrl.saturated
        assert ch.mixer.saturation_count == self.mixer.saturation_count
        assert bits_equal(list(ch.mixer.last_report.values()), list(rep.values()))
        assert list(ch.mixer.last_report) == list(rep)
        assert ch.inverse.bad_inputs == self.inverse.bad_inputs
        assert bits_equal(ch.inverse._hold_us, self.inverse._hold_us)
        return row


def est_sp(t, eu, om, pd, vd, healthy, sp_pd, roll, pitch, yaw, vz):
    est = StateEstimate(time_s=t, euler_rad=np.array(eu, dtype=float), rates_frd_rad_s=np.array(om, dtype=float),
                        pd_m=float(pd), vd_m_s=float(vd), healthy=bool(healthy))
    sp = Setpoint(time_s=t, pd_m=float(sp_pd), roll_rad=float(roll), pitch_rad=float(pitch), yaw_rad=float(yaw),
                  vel_ned_m_s=np.array([0.0, 0.0, vz]))
    return est, sp


def flight(rng: np.random.Generator, n: int, wild: bool, windup: tuple[int, int] = (300, 1400),
           overflow: tuple[int, int] = (1600, 1900)):
    """A random-walk flight around hover: height ramps and steps, attitude setpoints (past the tilt limit
    sometimes), yaw errors across ±π (the wrap), and from ``windup[0]`` to ``windup[1]`` a steady offset on
    every channel that winds the integrators up to their clamps; ``wild`` adds non-finite inputs, and
    overflowing ones between ``overflow[0]`` and ``overflow[1]``. A third to a half of the ticks saturate the
    mixer."""
    eu = np.zeros(3)
    om = np.zeros(3)
    pd, vd, sp_pd, yaw_sp, yaw_off = -1.0, 0.0, -1.0, 0.0, 0.0
    roll = pitch = 0.0
    for i in range(n):
        t = i / 250.0
        if rng.random() < 0.005:
            sp_pd = rng.uniform(-6.0, 0.5)  # a step (beyond the height-error clamp, sometimes)
        elif rng.random() < 0.3:
            sp_pd += rng.choice([0.004, -0.004, 0.02, -0.05])  # a ramp (climb-rate feed-forward) or a fast one
        if rng.random() < 0.01:
            roll, pitch = rng.normal(0.0, 0.3, 2) * (rng.random() < 0.6)  # past max_tilt sometimes
        if rng.random() < 0.005:
            yaw_sp = rng.uniform(-4 * math.pi, 4 * math.pi)
        yaw_off = 0.97 * yaw_off + rng.normal(0.0, 0.01)
        if rng.random() < 0.005:
            yaw_off = rng.choice([-1.0, 1.0]) * rng.uniform(3.0, 3.3)  # an error across the ±π wrap
        pd = 0.98 * pd + 0.02 * sp_pd + rng.normal(0.0, 0.005)
        vd = 0.9 * vd + rng.normal(0.0, 0.02)
        eu = 0.9 * eu + np.array([0.1 * roll, 0.1 * pitch, 0.0]) + rng.normal(0.0, 0.003, 3)
        eu[2] = yaw_sp + yaw_off
        om = 0.8 * om + rng.normal(0.0, 0.02, 3)
        vz = 0.0 if rng.random() < 0.8 else rng.choice([rng.normal(0.0, 1.0), math.nan, math.inf])
        e, o = eu.copy(), om.copy()
        if windup[0] <= i < windup[1]:  # hovering 0.4 m low, tilted and turned, steadily
            sp_pd, vz = -2.0, 0.0
            pd, vd = -1.6, rng.normal(0.0, 0.01)
            e = np.array([roll + 0.04, pitch - 0.04, yaw_sp + 0.3]) + rng.normal(0.0, 0.001, 3)
            o = rng.normal(0.0, 0.01, 3)
        if wild and rng.random() < 0.02:
            e[rng.integers(3)] = rng.choice([math.nan, math.inf, -math.inf])
        if wild and overflow[0] <= i < overflow[1] and rng.random() < 0.1:  # finite, and the wrench or the mixer
            # overflow (the actuator-lag states of the lqr stay huge for thousands of ticks after)
            big = rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(305.0, 308.25)
            if rng.random() < 0.5:
                o[rng.integers(3)] = big
            else:
                e[rng.integers(2)] = big
        healthy = rng.random() < 0.97
        yield est_sp(t, e, o, pd, vd, healthy, sp_pd, roll, pitch, yaw_sp, vz)


@pytest.mark.parametrize("name", CONTROLLERS)
@pytest.mark.parametrize("wild", [False, True])
def test_chain_is_bit_identical_over_long_flights(name, wild):
    pair = Pair(name)
    hit_clamp = False
    for seed in range(3):
        rng = np.random.default_rng(1000 * seed + wild)
        for k, (est, sp) in enumerate(flight(rng, 2000, wild)):
            if k == 1900:
                pair.reset()  # re-arming mid-flight
            pair.tick(est, sp)
            xi, xm = pair.ctrl.integrators, pair.ctrl._xi_max
            hit_clamp |= bool(len(xi) and np.any(np.abs(xi) == np.asarray(xm)))
    assert pair.chain.slow_ticks == 0  # all of it on the compiled path
    assert 0.1 < pair.saturated_ticks / pair.ticks < 0.97  # the runs saturate the mixer, not always ...
    if name != "pd":
        assert hit_clamp  # ... and wind an integrator up to its anti-windup clamp
    if wild:  # held inputs, a non-finite wrench, and (pd, pid: their gains let it overflow) a NaN demand held
        assert pair.codes & S_CTRL_HELD and pair.codes & S_MIX_BAD
        assert name == "lqr" or pair.codes & S_ESC_HELD


@pytest.mark.parametrize("airframe", [AF_PLUS, AF_HEXA], ids=["plus", "hexa"])
@pytest.mark.parametrize("name", CONTROLLERS)
def test_chain_other_airframes(name, airframe):
    pair = Pair(name, airframe=airframe)
    assert pair.chain.row_size == ROW_MOTOR + 2 * airframe.n_rotors
    for est, sp in flight(np.random.default_rng(7), 2000, wild=True):
        pair.tick(est, sp)
    assert pair.chain.slow_ticks == 0 and pair.codes & S_MIX_SAT


_ang = st.floats(-4.0, 4.0)
_special = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0, -0.0])
_val = st.one_of(st.floats(-3.0, 3.0), st.floats(-50.0, 50.0), _special)
_tick = st.tuples(
    st.tuples(_ang, _ang, st.floats(-20.0, 20.0)),  # euler (yaw far beyond ±π)
    st.tuples(_val, st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)),  # rates
    st.one_of(st.floats(-5.0, 0.5), _special),  # pd
    st.floats(-3.0, 3.0),  # vd
    st.booleans(),  # healthy
    st.one_of(st.floats(-5.0, 0.5), st.just(-1.0), _special),  # sp pd
    st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-20.0, 20.0),  # sp roll, pitch, yaw
    st.one_of(st.just(0.0), st.floats(-3.0, 3.0), _special),  # sp vel_ned[2]
)


@pytest.mark.parametrize("name", CONTROLLERS)
@settings(max_examples=40, deadline=None)
@given(ticks=st.lists(_tick, min_size=1, max_size=60), reset_at=st.integers(0, 60))
def test_chain_matches_three_calls_on_any_sequence(name, ticks, reset_at):
    pair = Pair(name)
    for i, (eu, om, pd, vd, healthy, sp_pd, roll, pitch, yaw, vz) in enumerate(ticks):
        if i == reset_at:
            pair.reset()
        pair.tick(*est_sp(i * 0.004, eu, om, pd, vd, healthy, sp_pd, roll, pitch, yaw, vz))


@pytest.mark.parametrize("name", CONTROLLERS)
def test_lag_compensation_and_malformed_inputs_take_the_three_calls(name):
    pair = Pair(name, lag_compensation=True)
    for est, sp in flight(np.random.default_rng(3), 300, wild=True):
        pair.tick(est, sp)
    assert pair.chain.slow_ticks == 300
    pair = Pair(name)
    good = StateEstimate(time_s=0.0, euler_rad=np.array([0.01, 0, 0]), rates_frd_rad_s=np.zeros(3), pd_m=-1.0,
                         vd_m_s=0.0)
    pair.tick(good, Setpoint(0.0, pd_m=-1.0))
    odd = [
        StateEstimate(time_s=0.004, euler_rad=np.zeros(2), rates_frd_rad_s=np.zeros(3), pd_m=-1.0, vd_m_s=0.0),
        StateEstimate(time_s=0.008, euler_rad=[0.0, 0.0, 0.0], rates_frd_rad_s=(0.0, 0.0, 0.0), pd_m="x",
                      vd_m_s=0.0),
        StateEstimate(time_s=0.012, euler_rad=[0.02, 0.0, 0.1], rates_frd_rad_s=(0.0, 0.1, 0.0), pd_m=-1,
                      vd_m_s=0),  # plain sequences and ints: fine, compiled
        StateEstimate(time_s=0.016, euler_rad=np.array([0.0, 0.0, 0.0], dtype=np.float32),
                      rates_frd_rad_s=np.zeros(3), pd_m=np.float64(-1.0), vd_m_s=0.0),
    ]
    for est in odd:
        pair.tick(est, Setpoint(est.time_s, pd_m=-1.0))
    pair.tick(good, Setpoint(0.02, pd_m=-1.0, vel_ned_m_s=[0.0, 0.0, 0.3]))
    assert pair.chain.slow_ticks == 2 and pair.ctrl.bad_inputs == 2


def test_chain_and_per_object_calls_share_state():
    """Ticks alternate between the chain and its own stage objects: the state carries across both ways."""
    pair = Pair("pid")
    ch = pair.chain
    for k, (est, sp) in enumerate(flight(np.random.default_rng(11), 800, wild=True)):
        if k % 3 == 2:
            w0 = pair.ctrl.update(est, sp)
            c0 = pair.inverse.command(pair.mixer.allocate(w0))
            w1 = ch.controller.update(est, sp)
            c1 = ch.inverse.command(ch.mixer.allocate(w1))
            assert bits_equal(w0.thrust_n, w1.thrust_n) and bits_equal(w0.torque_frd_nm, w1.torque_frd_nm)
            assert bits_equal(c0.cmd_us, c1.cmd_us)
        else:
            pair.tick(est, sp)
    assert pair.codes & S_CTRL_HELD


def test_samples_and_layout():
    chain = make_control_chain("lqr", AF_X)
    assert isinstance(chain, ControlChain)
    est, sp = est_sp(2.5, [0.05, -0.02, 0.3], [0.1, 0.0, -0.1], -1.0, 0.1, True, -1.2, 0.0, 0.0, 0.0, 0.0)
    row = chain.step(est, sp)
    n = AF_X.n_rotors
    assert chain.motor_slice == slice(ROW_MOTOR, ROW_MOTOR + n)
    assert chain.cmd_slice == slice(ROW_MOTOR + n, ROW_MOTOR + 2 * n)
    w, t, c = chain.samples(row, est.time_s)
    assert isinstance(w, Wrench) and isinstance(t, MotorThrusts) and isinstance(c, EscCommand)
    assert w.time_s == t.time_s == c.time_s == 2.5
    assert type(w.thrust_n) is float and type(t.saturated) is bool
    # the samples' arrays are not the row's: changing one changes neither the row nor the other samples
    cmd = c.cmd_us.copy()
    row_before = row.copy()
    t.thrust_n[:] = -1.0
    w.torque_frd_nm[:] = -1.0
    assert bits_equal(row, row_before) and bits_equal(c.cmd_us, cmd)
    assert not np.shares_memory(c.cmd_us, row) and not np.shares_memory(t.thrust_n, row)
    # a fresh row each step, also across the blocks rows are handed out from
    rows = [chain.step(est, sp) for _ in range(600)]
    first = rows[0].copy()
    assert not any(np.shares_memory(a, b) for a, b in zip(rows, rows[1:], strict=False))
    assert bits_equal(rows[0], first)


def test_chain_rejects_mismatched_stages():
    with pytest.raises(ValueError, match="rotors"):
        ControlChain(make_controller("lqr", AF_X), Mixer(AF_X), MotorInverse(AF_HEXA))


def test_chain_reset_is_controller_reset():
    pair = Pair("lqr")
    for est, sp in flight(np.random.default_rng(5), 400, wild=False):
        pair.tick(est, sp)
    assert np.any(pair.chain.controller.integrators != 0.0)
    pair.chain.reset()
    assert np.all(pair.chain.controller.integrators == 0.0) and pair.chain.controller.bad_inputs == 0
    pair.ctrl.reset()
    for est, sp in flight(np.random.default_rng(6), 200, wild=True):
        pair.tick(est, sp)


def test_stages_that_override_their_method_take_the_three_calls():
    class Loud(Mixer):
        def allocate(self, w):
            out = super().allocate(w)
            self.calls = getattr(self, "calls", 0) + 1
            return out

    chain = ControlChain(make_controller("pd", AF_X), Loud(AF_X), MotorInverse(AF_X))
    ref = Pair("pd")
    for est, sp in flight(np.random.default_rng(9), 50, wild=False):
        row, ref_row = chain.step(est, sp), ref.tick(est, sp)
        assert bits_equal(row[:ROW_STATUS], ref_row[:ROW_STATUS]) and bits_equal(row[ROW_MOTOR:], ref_row[ROW_MOTOR:])
    assert chain.slow_ticks == 50 and chain.mixer.calls == 50 and ref.chain.slow_ticks == 0


@pytest.mark.parametrize("name", CONTROLLERS)
def test_step_values_is_step_on_the_same_estimate(name):
    """``step_values`` (the estimate as its values, what the closed loop passes from an estimate row) gives
    ``step``'s row bit for bit, with the same stage state, over a wild flight."""
    a, b = make_control_chain(name, AF_X), make_control_chain(name, AF_X)
    rng = np.random.default_rng(7)
    for est, sp in flight(rng, 1500, True):
        ra = a.step(est, sp)
        (phi, theta, psi), (p, q, r) = est.euler_rad.tolist(), est.rates_frd_rad_s.tolist()
        rb = b.step_values(phi, theta, psi, p, q, r, est.pd_m, est.vd_m_s, est.healthy, sp)
        assert bits_equal(ra, rb)
        assert bits_equal(a.controller._ws, b.controller._ws) and a.controller.bad_inputs == b.controller.bad_inputs
        assert a.mixer.saturation_count == b.mixer.saturation_count


def test_row_layout_reads_what_samples_build():
    """``row_layout`` (what the log writer and the bulk replay read rows with) picks the values ``samples``
    gives the Wrench, MotorThrusts and EscCommand."""
    chain = make_control_chain("lqr", AF_HEXA)
    est = StateEstimate(0.3, np.array([0.05, -0.02, 0.1]), np.array([0.1, 0.0, -0.2]), -1.0, 0.1)
    row = chain.step(est, Setpoint(0.3, -1.2, 0.1, 0.0, 0.2))
    w, thr, cmd = chain.samples(row, 0.3)
    lay = chain.row_layout()
    assert row[lay["wrench_slice"]].tolist() == [w.thrust_n, *w.torque_frd_nm.tolist()]
    assert row[lay["motor_slice"]].tolist() == thr.thrust_n.tolist()
    assert bool(row[lay["saturated_col"]]) is bool(thr.saturated)
    assert row[lay["cmd_slice"]].tolist() == cmd.cmd_us.tolist()
