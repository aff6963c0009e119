"""Beard eqs. 60-68: the commanded attitude reproduces the commanded accelerations."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from quadlink.guidance import PositionLoop, PositionLoopGains
from quadlink.samples import Setpoint, StateEstimate

G = 9.80665


def _est(pos, vel=(0, 0, 0), psi=0.0):
    return StateEstimate(time_s=0.0, euler_rad=np.array([0.0, 0.0, psi]), rates_frd_rad_s=np.zeros(3),
                         pd_m=float(pos[2]), vd_m_s=float(vel[2]), pos_ned_m=np.array(pos, float),
                         vel_ned_m_s=np.array(vel, float))


@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi))
def test_commanded_attitude_reproduces_accelerations(ex, ey, ez, psi):
    gains = PositionLoopGains(ki_per_s=0.0, max_tilt_deg=89.0)
    loop = PositionLoop(gains)
    target = np.array([ex, ey, -1.0 + ez])
    sp = loop.update(_est([0.0, 0.0, -1.0], psi=psi), Setpoint(0.0, pd_m=-1.0, pos_ned_m=target))
    c, s = math.cos(psi), math.sin(psi)
    e_v1 = np.array([[c, s], [-s, c]]) @ target[:2]
    u_x, u_y = gains.kp * e_v1
    u_z = min(gains.kp_z * ez, 0.7 * G)
    f_m = loop.last_thrust_per_mass
    phi, theta = sp.roll_rad, sp.pitch_rad
    # eqs. 60-62 evaluated at the commanded attitude and thrust
    assert math.isclose(-math.cos(phi) * math.sin(theta) * f_m, u_x, rel_tol=1e-9, abs_tol=1e-9)
    assert math.isclose(math.sin(phi) * f_m, u_y, rel_tol=1e-9, abs_tol=1e-9)
    assert math.isclose(G - math.cos(phi) * math.cos(theta) * f_m, u_z, rel_tol=1e-9, abs_tol=1e-9)


def test_signs_north_error_pitches_nose_down_east_error_rolls_right():
    loop = PositionLoop()
    sp = loop.update(_est([0, 0, -1]), Setpoint(0.0, pd_m=-1.0, pos_ned_m=np.array([1.0, 0.0, -1.0])))
    assert sp.pitch_rad < 0 and abs(sp.roll_rad) < 1e-12
    loop.reset()
    sp = loop.update(_est([0, 0, -1]), Setpoint(0.0, pd_m=-1.0, pos_ned_m=np.array([0.0, 1.0, -1.0])))
    assert sp.roll_rad > 0


def test_passes_through_without_position():
    sp = Setpoint(0.0, pd_m=-1.0, roll_rad=0.1)
    est = StateEstimate(time_s=0.0, euler_rad=np.zeros(3), rates_frd_rad_s=np.zeros(3), pd_m=-1.0, vd_m_s=0.0)
    assert PositionLoop().update(est, sp) is sp


def test_tilt_is_limited():
    loop = PositionLoop(PositionLoopGains(max_tilt_deg=15.0))
    sp = loop.update(_est([0, 0, -1]), Setpoint(0.0, pd_m=-1.0, pos_ned_m=np.array([100.0, -100.0, -1.0])))
    assert abs(sp.pitch_rad) <= math.radians(15.0) + 1e-12 and abs(sp.roll_rad) <= math.radians(15.0) + 1e-12
