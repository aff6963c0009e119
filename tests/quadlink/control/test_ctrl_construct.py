"""fast_constructor builds the same frozen sample objects as their dataclass __init__."""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from quadlink.control._construct import fast_constructor
from quadlink.samples import EscCommand, MotorThrusts, Setpoint, Wrench
from sitl.samples import BaroSample, RangeSample

_F = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(st.lists(_F, min_size=5, max_size=5), st.lists(_F, min_size=6, max_size=6))
def test_setpoint_equals_init(vals, vec):
    pos, vel = np.array(vec[:3]), np.array(vec[3:])
    a, b = fast_constructor(Setpoint)(*vals, pos, vel), Setpoint(*vals, pos, vel)
    assert type(a) is Setpoint
    for f in dataclasses.fields(Setpoint):
        assert getattr(a, f.name) is getattr(b, f.name) or getattr(a, f.name) == getattr(b, f.name)


def test_every_field_positional_and_frozen():
    w = fast_constructor(Wrench)(1.0, 2.0, np.zeros(3))
    assert (w.time_s, w.thrust_n) == (1.0, 2.0) and w == Wrench(1.0, 2.0, w.torque_frd_nm)
    assert fast_constructor(EscCommand)(0.5, w.torque_frd_nm).time_s == 0.5
    assert fast_constructor(MotorThrusts)(0.1, np.ones(4), True).saturated is True
    r = fast_constructor(RangeSample)(0.0, 1.0, True, "ok", 0.05, 8.0, 1.0, False)
    assert r == RangeSample(0.0, 1.0, True, "ok", 0.05, 8.0, 1.0, False)
    baro = (0.0, 1000.0, 15.0, 110.0, 1000.0)
    assert fast_constructor(BaroSample)(*baro) == BaroSample(*baro)
    try:
        w.time_s = 2.0
    except dataclasses.FrozenInstanceError:
        pass
    else:  # pragma: no cover
        raise AssertionError("a fast-constructed sample must stay frozen")


def test_not_eligible_gets_the_class():
    @dataclasses.dataclass
    class Plain:  # no __slots__
        a: float

    assert fast_constructor(Plain) is Plain
    assert fast_constructor(int) is int
