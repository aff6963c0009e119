"""Hand-made, kinematically consistent truth (TruthState / TruthBatch) for driving sensors without a plant.

For tests and tools that need sensor samples of a prescribed motion. From NED position, ZYX Euler
angles, NED velocity and acceleration, and body rates it fills the rest consistently: the quaternion
(``sitl.rotations.euler_to_quat``), body velocity v_b = Rᵀ·v_ned, and the specific force the
accelerometer measures, f_b = Rᵀ·(a_ned - g_ned) with g_ned = (0, 0, g) (Beard §5.2: (F - F_grav)/m).
"""

from __future__ import annotations

import numpy as np

from sitl.airframe import GRAVITY_M_S2
from sitl.samples import TruthBatch, TruthState
from sitl.sensors._common import dcm_batch


def _rows(a, n: int, width: int) -> np.ndarray:
    if a is None:
        return np.zeros((n, width))
    a = np.asarray(a, dtype=float)
    return np.broadcast_to(a, (n, width)).copy()


def _euler_to_quat_batch(e: np.ndarray) -> np.ndarray:
    """Vectorized ``sitl.rotations.euler_to_quat`` for (n, 3) ZYX Euler angles."""
    cf, sf = np.cos(e[:, 0] / 2), np.sin(e[:, 0] / 2)
    ct, st = np.cos(e[:, 1] / 2), np.sin(e[:, 1] / 2)
    cp, sp = np.cos(e[:, 2] / 2), np.sin(e[:, 2] / 2)
    return np.stack(
        [
            cf * ct * cp + sf * st * sp, sf * ct * cp - cf * st * sp,
            cf * st * cp + sf * ct * sp, cf * ct * sp - sf * st * cp,
        ],
        axis=1,
    )


def synthetic_batch(
    time_s: np.ndarray,
    pos_ned_m=None,
    euler_rad=None,
    vel_ned_m_s=None,
    accel_ned_m_s2=None,
    body_rates_frd_rad_s=None,
    n_rotors: int = 4,
    gravity_m_s2: float = GRAVITY_M_S2,
) -> TruthBatch:
    """A TruthBatch with one row per ``time_s``; each input is (n, 3), one 3-vector (held), or None (zeros)."""
    t = np.asarray(time_s, dtype=float).reshape(-1)
    n = t.size
    pos, eul = _rows(pos_ned_m, n, 3), _rows(euler_rad, n, 3)
    vel, acc, pqr = _rows(vel_ned_m_s, n, 3), _rows(accel_ned_m_s2, n, 3), _rows(body_rates_frd_rad_s, n, 3)
    quat = _euler_to_quat_batch(eul)
    R = dcm_batch(quat)
    state = np.empty((n, 12))
    state[:, 0:3] = pos
    state[:, 3:6] = np.einsum("nji,nj->ni", R, vel)
    state[:, 6:9] = eul
    state[:, 9:12] = pqr
    sf = np.einsum("nji,nj->ni", R, acc - np.array([0.0, 0.0, gravity_m_s2]))
    return TruthBatch(
        time_s=t, state=state, quat_wxyz=quat, vel_ned_m_s=vel, accel_ned_m_s2=acc, specific_force_frd_m_s2=sf,
        motor_thrust_n=np.zeros((n, n_rotors)), wind_ned_m_s=np.zeros((n, 3)), on_ground=np.zeros(n, dtype=bool),
    )


def synthetic_truth(time_s: float = 0.0, pos_ned_m=None, euler_rad=None, vel_ned_m_s=None, accel_ned_m_s2=None,
                    body_rates_frd_rad_s=None) -> TruthState:
    """One consistent TruthState (see ``synthetic_batch``)."""
    return synthetic_batch(np.array([time_s]), pos_ned_m, euler_rad, vel_ned_m_s, accel_ned_m_s2,
                           body_rates_frd_rad_s).at(0)
