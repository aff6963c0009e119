"""Compiled per-event kernels of the simulated sensors (numba).

The IMU samples at the highest rate of all sensors, so its per-event model (``sitl.sensors.imu``) runs as
one compiled call on one packed parameter/noise buffer; the arithmetic is the scalar form of the batch
path's, term for term in the same order as the Python version it replaces.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sitl.sensors._common import BLOCK_ROWS

# IMU packed buffer layout (float64): parameters, the bias state, then the pre-drawn blocks of the three streams
IMU_GAIN = 0  # 6 rows x 3: row i of (I + S)·Cᵀ restricted to its sensor's 3 axes (gyro rows 0-2, accel 3-5)
IMU_BIAS = 18  # 6: current bias [gyro rad/s ×3, accel m/s² ×3] (the random-walk state)
IMU_SIGMA = 24  # 6: white-noise σ per sample
IMU_WALK = 30  # 6: random-walk step σ_b·√Δt
IMU_RANGE = 36  # 6: full scale (saturation)
IMU_SPIKE = 42  # 6: spike magnitude per axis
IMU_HAS_WALK = 48  # 1.0 when any walk step > 0
IMU_SPIKE_PROB = 49
IMU_NOISE = 50  # BLOCK_ROWS x 6 white-noise draws
IMU_WALKS = IMU_NOISE + 6 * BLOCK_ROWS  # BLOCK_ROWS x 6 random-walk draws
IMU_EVENTS = IMU_WALKS + 6 * BLOCK_ROWS  # BLOCK_ROWS x 7 uniform fault draws
IMU_SIZE = IMU_EVENTS + 7 * BLOCK_ROWS
# cursor (int64): read position in each block (noise, walk, events)


@njit(cache=True)
def imu_measure(state: np.ndarray, sf: np.ndarray, pk: np.ndarray, cur: np.ndarray, out: np.ndarray) -> int:
    """One IMU sample (Beard §5.1-5.2, model in ``sitl.sensors.imu``) into ``out`` (12,): measured gyro,
    accel, then their truths [p, q, r, f_x, f_y, f_z].

    Returns 1 for a spike sample, 0 otherwise, or -1/-2/-3 (nothing changed) when the noise/walk/event block
    it needs is used up: the caller draws the next block and calls again.
    """
    blk = BLOCK_ROWS
    has_walk = pk[IMU_HAS_WALK] != 0.0
    sp = pk[IMU_SPIKE_PROB]
    i_n = cur[0]
    if i_n >= blk:
        return -1
    if has_walk and cur[1] >= blk:
        return -2
    if sp > 0 and cur[2] >= blk:
        return -3
    x0, x1, x2 = state[9], state[10], state[11]  # p, q, r
    x3, x4, x5 = sf[0], sf[1], sf[2]
    zo = IMU_NOISE + 6 * i_n
    for i in range(3):
        g = IMU_GAIN + 3 * i
        out[i] = pk[g] * x0 + pk[g + 1] * x1 + pk[g + 2] * x2 + pk[IMU_BIAS + i] + pk[IMU_SIGMA + i] * pk[zo + i]
    for i in range(3, 6):
        g = IMU_GAIN + 3 * i
        out[i] = pk[g] * x3 + pk[g + 1] * x4 + pk[g + 2] * x5 + pk[IMU_BIAS + i] + pk[IMU_SIGMA + i] * pk[zo + i]
    cur[0] = i_n + 1
    if has_walk:
        wo = IMU_WALKS + 6 * cur[1]
        for i in range(6):
            pk[IMU_BIAS + i] = pk[IMU_BIAS + i] + pk[IMU_WALK + i] * pk[wo + i]
        cur[1] += 1
    spike = 0
    if sp > 0:
        eo = IMU_EVENTS + 7 * cur[2]
        cur[2] += 1
        if pk[eo] < sp:
            spike = 1
            for i in range(6):
                if pk[eo + 1 + i] < 0.5:
                    out[i] = out[i] - pk[IMU_SPIKE + i]
                else:
                    out[i] = out[i] + pk[IMU_SPIKE + i]
    for i in range(6):
        lim = pk[IMU_RANGE + i]
        if out[i] > lim:
            out[i] = lim
        elif out[i] < -lim:
            out[i] = -lim  # NaN passes through, as in np.clip
    out[6] = x0
    out[7] = x1
    out[8] = x2
    out[9] = x3
    out[10] = x4
    out[11] = x5
    return spike


# magnetometer packed buffer: field NED (3), hard iron (3), σ (3), range, then the noise block (BLOCK_ROWS x 3)
MAG_FIELD = 0
MAG_HARD = 3
MAG_SIGMA = 6
MAG_RANGE = 9
MAG_NOISE = 10
MAG_SIZE = MAG_NOISE + 3 * BLOCK_ROWS


@njit(cache=True)
def mag_measure(quat: np.ndarray, pk: np.ndarray, cur: np.ndarray, out: np.ndarray) -> int:
    """One magnetometer sample (model in ``sitl.sensors.magnetometer``) into ``out`` (6,): measured, then truth
    Rᵀ·B_ned. Returns -1 (nothing changed) when the noise block is used up, else 0."""
    i_n = cur[0]
    if i_n >= BLOCK_ROWS:
        return -1
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    n2 = w * w + x * x + y * y + z * z
    k = 1.0 / math.sqrt(n2) if n2 > 0 else math.nan  # a zero or NaN quaternion gives NaN, not a crash
    w, x, y, z = w * k, x * k, y * k, z * k
    bn, be, bd = pk[MAG_FIELD], pk[MAG_FIELD + 1], pk[MAG_FIELD + 2]
    # columns of R_b^i (rows of Rᵀ), as in sitl.rotations.quat_to_dcm
    out[3] = (1 - 2 * (y * y + z * z)) * bn + 2 * (x * y + w * z) * be + 2 * (x * z - w * y) * bd
    out[4] = 2 * (x * y - w * z) * bn + (1 - 2 * (x * x + z * z)) * be + 2 * (y * z + w * x) * bd
    out[5] = 2 * (x * z + w * y) * bn + 2 * (y * z - w * x) * be + (1 - 2 * (x * x + y * y)) * bd
    r = pk[MAG_RANGE]
    zo = MAG_NOISE + 3 * i_n
    for i in range(3):
        v = out[3 + i] + pk[MAG_HARD + i] + pk[MAG_SIGMA + i] * pk[zo + i]
        if -r > v:  # min(max(v, -r), r) with Python's semantics (NaN passes through)
            v = -r
        if r < v:
            v = r
        out[i] = v
    cur[0] = i_n + 1
    return 0
