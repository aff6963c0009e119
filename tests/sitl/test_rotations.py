"""Rotation helpers: orthonormality and Euler <-> DCM <-> quaternion round trips (sitl.rotations and the
compiled versions in sitl.rigid_body)."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.rigid_body import dcm_euler, euler_to_dcm_into, euler_to_quat_s, quat_to_dcm_s
from sitl.rotations import dcm_to_euler, euler_rate_matrix, euler_to_dcm, euler_to_quat, quat_to_dcm, quat_to_euler

phi_s = st.floats(-math.pi + 1e-3, math.pi - 1e-3)
theta_s = st.floats(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)
psi_s = st.floats(-math.pi + 1e-3, math.pi - 1e-3)
quat_s = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1)


@settings(max_examples=200, deadline=None)
@given(phi_s, theta_s, psi_s)
def test_dcm_orthonormal_and_euler_round_trip(phi, theta, psi):
    R = euler_to_dcm(phi, theta, psi)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(R) - 1) < 1e-12
    np.testing.assert_allclose(dcm_to_euler(R), [phi, theta, psi], atol=1e-8)
    q = euler_to_quat(phi, theta, psi)
    assert abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(quat_to_dcm(q), R, atol=1e-12)
    np.testing.assert_allclose(quat_to_euler(q), [phi, theta, psi], atol=1e-8)


@settings(max_examples=200, deadline=None)
@given(quat_s)
def test_quat_dcm_quat_consistent(q):
    q = np.asarray(q) / np.linalg.norm(q)
    R = quat_to_dcm(q)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(R) - 1) < 1e-12
    # Euler from the DCM rebuilds the same rotation (q and -q alike); near gimbal lock theta = -asin(R[2, 0]) carries
    # the rounding of R[2, 0] (a few eps) amplified by 1/cos(theta) (= 1/hypot(R[2, 1], R[2, 2])), e.g.
    # q = [1e-9, 1, 0, 1]: cos(theta) = 1.4e-9, error 4.4e-7
    e = dcm_to_euler(R)
    cos_theta = max(float(np.hypot(R[2, 1], R[2, 2])), 1e-9)
    np.testing.assert_allclose(euler_to_dcm(*e), R, atol=1e-7 + 1e-15 / cos_theta)
    q2 = euler_to_quat(*e)
    assert abs(abs(np.dot(q, q2)) - 1) < 1e-7


@settings(max_examples=100, deadline=None)
@given(phi_s, theta_s, psi_s)
def test_compiled_helpers_match_reference(phi, theta, psi):
    R = np.empty((3, 3))
    euler_to_dcm_into(phi, theta, psi, R)
    np.testing.assert_allclose(R, euler_to_dcm(phi, theta, psi), atol=1e-14)
    q = np.array(euler_to_quat_s(phi, theta, psi))
    np.testing.assert_allclose(q, euler_to_quat(phi, theta, psi), atol=1e-14)
    R2 = np.empty((3, 3))
    quat_to_dcm_s(q[0], q[1], q[2], q[3], R2)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(dcm_euler(R2), [phi, theta, psi], atol=1e-8)


def test_body_z_points_down_at_level_and_up_when_inverted():
    assert np.allclose(euler_to_dcm(0, 0, 0) @ [0, 0, 1], [0, 0, 1])
    assert np.allclose(euler_to_dcm(math.pi, 0, 0) @ [0, 0, 1], [0, 0, -1])
    # Beard eq. 14: at level attitude Euler rates equal body rates
    assert np.allclose(euler_rate_matrix(0.0, 0.0), np.eye(3))
