"""Mixer: inverse of the allocation, seed 000's Ê⁻¹ for "+", rotor limits, PX4-like saturation priorities."""

from __future__ import annotations

import numpy as np
import pytest
from ctrl_airframes import AF_HEXA, AF_PLUS, AF_X
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from quadlink.control import Mixer
from quadlink.control.limits import rotor_thrust_limits
from quadlink.samples import MotorThrusts, Wrench

AIRFRAMES = {"x": AF_X, "plus": AF_PLUS, "hexa": AF_HEXA}


def test_plus_quad_reduces_to_seed_e_hat_inverse():
    """M = Ê⁻¹·diag(1, 1/l, -1/l, -1/γ): seed 000's y-left/z-up frame flips its pitch and yaw rows."""
    e_hat_inv = 0.25 * np.array([[1, 0, -2, 1], [1, 2, 0, -1], [1, 0, 2, 1], [1, -2, 0, -1]], dtype=float)
    e_hat = np.array([[1, 1, 1, 1], [0, 1, 0, -1], [-1, 0, 1, 0], [1, -1, 1, -1]], dtype=float)
    np.testing.assert_allclose(np.linalg.inv(e_hat), e_hat_inv, atol=1e-15)  # the seed's inverse is right
    l_arm, gamma = 0.225, AF_PLUS.motor.gamma_m
    mix = Mixer(AF_PLUS)
    np.testing.assert_allclose(mix.matrix, e_hat_inv @ np.diag([1.0, 1 / l_arm, -1 / l_arm, -1 / gamma]),
                               rtol=1e-12)
    # pure roll right (+τx in FRD) speeds up the left rotor (2) and slows the right one (4)
    f = mix.allocate(Wrench(0.0, 12.0, np.array([0.2, 0.0, 0.0]))).thrust_n
    assert f[1] > f[3] and f[0] == pytest.approx(f[2])


def test_x_quad_matrix_is_the_allocation_inverse():
    mix = Mixer(AF_X)
    np.testing.assert_allclose(mix.matrix @ AF_X.allocation_matrix(), np.eye(4), atol=1e-12)


def test_hexa_uses_the_pseudo_inverse():
    mix = Mixer(AF_HEXA)
    assert mix.matrix.shape == (6, 4)
    np.testing.assert_allclose(AF_HEXA.allocation_matrix() @ mix.matrix, np.eye(4), atol=1e-12)
    lo, hi = rotor_thrust_limits(AF_HEXA)
    assert hi[2] == pytest.approx(0.9 * AF_HEXA.motor.max_thrust_n) and lo[2] == pytest.approx(0.9 * lo[0])


def _wrench(thrust, tx, ty, tz):
    return Wrench(0.0, thrust, np.array([tx, ty, tz]))


wrenches = st.tuples(
    st.floats(0.0, 40.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-0.3, 0.3)
)


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(sorted(AIRFRAMES)), u=st.tuples(st.floats(0.0, 1.0), st.floats(-1, 1),
                                                           st.floats(-1, 1), st.floats(-1, 1)))
def test_unsaturated_wrench_is_reproduced(name, u):
    af = AIRFRAMES[name]
    mix = Mixer(af)
    lo, hi = rotor_thrust_limits(af)
    # a wrench built from rotor thrusts strictly inside the limits is inside the feasible set
    f_in = lo + (hi - lo) * (0.05 + 0.9 * np.array([u[0], (u[1] + 1) / 2, (u[2] + 1) / 2, (u[3] + 1) / 2]
                                                   + [0.5] * (af.n_rotors - 4)))
    w = af.allocation_matrix() @ f_in
    if af.n_rotors != 4:  # the minimum-norm solution need not be the feasible f_in: only test where it fits
        f_pinv = mix.matrix @ w
        assume(np.all(f_pinv >= lo) and np.all(f_pinv <= hi))
    out = mix.allocate(_wrench(*w))
    assert not out.saturated
    np.testing.assert_allclose(af.allocation_matrix() @ out.thrust_n, w, rtol=1e-9, atol=1e-9)
    assert mix.last_report == {"rp_scale": 1.0, "yaw_scale": 1.0, "thrust_shift_n": 0.0}


@settings(max_examples=400, deadline=None)
@given(name=st.sampled_from(sorted(AIRFRAMES)), w=wrenches)
def test_rotor_thrusts_never_leave_their_limits(name, w):
    af = AIRFRAMES[name]
    mix = Mixer(af)
    lo, hi = rotor_thrust_limits(af)
    out = mix.allocate(_wrench(*w))
    assert isinstance(out, MotorThrusts) and out.thrust_n.shape == (af.n_rotors,)
    assert np.all(out.thrust_n >= lo - 1e-12) and np.all(out.thrust_n <= hi + 1e-12)
    achieved = af.allocation_matrix() @ out.thrust_n
    if not out.saturated:
        np.testing.assert_allclose(achieved, w, rtol=1e-9, atol=1e-9)
    else:
        # roll/pitch keep their direction (scaled together), yaw never reverses
        rp, rp_cmd = achieved[1:3], np.array(w[1:3])
        if np.linalg.norm(rp_cmd) > 1e-6:
            assert rp @ rp_cmd >= -1e-9
            cross = rp[0] * rp_cmd[1] - rp[1] * rp_cmd[0]
            assert abs(cross) <= 1e-6 * max(1.0, np.linalg.norm(rp_cmd) ** 2)
        assert achieved[3] * w[3] >= -1e-12


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(["x", "plus"]), thrust=st.floats(4.0, 30.0), tx=st.floats(-0.5, 0.5),
       ty=st.floats(-0.5, 0.5), tz=st.floats(-1.0, 1.0))
def test_yaw_is_sacrificed_first(name, thrust, tx, ty, tz):
    """When thrust and roll/pitch alone fit, they are delivered exactly and only yaw is cut."""
    af = AIRFRAMES[name]
    mix = Mixer(af)
    lo, hi = rotor_thrust_limits(af)
    f_no_yaw = mix.matrix @ np.array([thrust, tx, ty, 0.0])
    if not (np.all(f_no_yaw >= lo) and np.all(f_no_yaw <= hi)):
        return
    out = mix.allocate(_wrench(thrust, tx, ty, tz))
    achieved = af.allocation_matrix() @ out.thrust_n
    np.testing.assert_allclose(achieved[:3], [thrust, tx, ty], rtol=1e-9, atol=1e-9)
    assert abs(achieved[3]) <= abs(tz) + 1e-12 and achieved[3] * tz >= -1e-15
    if out.saturated:
        assert mix.last_report["rp_scale"] == 1.0 and mix.last_report["thrust_shift_n"] == 0.0
        assert mix.last_report["yaw_scale"] < 1.0
        # yaw is cut only as far as needed: some rotor sits on a limit
        assert np.any(np.isclose(out.thrust_n, lo, atol=1e-9) | np.isclose(out.thrust_n, hi, atol=1e-9))


def test_attitude_before_thrust_and_thrust_before_more_roll():
    mix = Mixer(AF_X)
    lo, hi = rotor_thrust_limits(AF_X)
    # near full thrust a roll demand is met by lowering the collective (attitude over thrust)
    out = mix.allocate(_wrench(34.0, 0.6, 0.0, 0.0))
    achieved = AF_X.allocation_matrix() @ out.thrust_n
    assert out.saturated and achieved[1] == pytest.approx(0.6) and achieved[0] < 34.0
    assert mix.last_report["rp_scale"] == 1.0 and mix.last_report["thrust_shift_n"] < 0
    # a roll demand beyond the rotor range is scaled, and the collective stays feasible
    out = mix.allocate(_wrench(11.77, 5.0, 2.0, 0.0))
    achieved = AF_X.allocation_matrix() @ out.thrust_n
    assert out.saturated and 0 < mix.last_report["rp_scale"] < 1
    assert achieved[1] / achieved[2] == pytest.approx(2.5)
    assert np.all(out.thrust_n >= lo - 1e-12) and np.all(out.thrust_n <= hi + 1e-12)
    # near idle, the collective may rise by at most the boost to keep roll (then roll is scaled)
    mix = Mixer(AF_X, max_thrust_boost=0.1)
    out = mix.allocate(_wrench(4.0, 1.0, 0.0, 0.0))
    achieved = AF_X.allocation_matrix() @ out.thrust_n
    assert achieved[0] <= 4.0 * 1.1 + 1e-9 and mix.last_report["rp_scale"] < 1


def test_non_finite_wrench_gives_hover_thrusts_and_saturated():
    mix = Mixer(AF_X)
    out = mix.allocate(_wrench(float("nan"), 0.0, 0.0, 0.0))
    assert out.saturated
    np.testing.assert_allclose(out.thrust_n, AF_X.hover_thrust_per_rotor_n)
    assert mix.saturation_count == 1
    with pytest.raises(ValueError):
        Mixer(AF_X, max_thrust_boost=2.0)
