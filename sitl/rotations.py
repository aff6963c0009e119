"""Rotations between the NED world frame and the FRD body frame.

ZYX Euler angles (roll phi, pitch theta, yaw psi) as in Beard §1 and seed 000 App. B.
``R`` below always maps body (FRD) vectors to the world (NED): v_ned = R @ v_frd, which is Beard
eq. 12's matrix (with the third row of eq. 12 written for pd = -h) and seed 000 Eq. 8 (T_b^i).
Quaternions are ``[w, x, y, z]`` and rotate body -> NED.
"""

from __future__ import annotations

import numpy as np


def euler_to_dcm(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_b^i (body FRD -> NED) from ZYX Euler angles [rad]; seed 000 Eq. 8, Beard eq. 12."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.array(
        [
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


def dcm_to_euler(R: np.ndarray) -> np.ndarray:
    """ZYX Euler angles [phi, theta, psi] [rad] from R_b^i; theta is clipped to [-pi/2, pi/2].

    At gimbal lock (theta = ±pi/2, where only phi ∓ psi is defined) phi = 0 and psi carries the rotation.
    """
    theta = -np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
    if np.hypot(R[2, 1], R[2, 2]) < 1e-9:
        return np.array([0.0, theta, np.arctan2(-R[0, 1], R[1, 1])])
    phi = np.arctan2(R[2, 1], R[2, 2])
    psi = np.arctan2(R[1, 0], R[0, 0])
    return np.array([phi, theta, psi])


def euler_to_quat(phi: float, theta: float, psi: float) -> np.ndarray:
    """Quaternion [w, x, y, z] (body -> NED) from ZYX Euler angles [rad]."""
    cf, sf = np.cos(phi / 2), np.sin(phi / 2)
    ct, st = np.cos(theta / 2), np.sin(theta / 2)
    cp, sp = np.cos(psi / 2), np.sin(psi / 2)
    return np.array(
        [
            cf * ct * cp + sf * st * sp,
            sf * ct * cp - cf * st * sp,
            cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp,
        ]
    )


def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """R_b^i from a unit quaternion [w, x, y, z] (normalized here)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """ZYX Euler angles [phi, theta, psi] [rad] from a quaternion [w, x, y, z]."""
    return dcm_to_euler(quat_to_dcm(q))


def euler_rate_matrix(phi: float, theta: float) -> np.ndarray:
    """Matrix mapping body rates [p, q, r] to Euler rates; Beard eq. 14 / seed 000 Eq. 13 (V_b^i)."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, tt = np.cos(theta), np.tan(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def wrap_pi(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi
