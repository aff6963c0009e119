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
def _unit_quat(quat: np.ndarray) -> tuple[float, float, float, float]:
    """``quat`` (w, x, y, z) scaled to unit norm; a zero or NaN quaternion gives NaNs, not a crash."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    n2 = w * w + x * x + y * y + z * z
    k = 1.0 / math.sqrt(n2) if n2 > 0 else math.nan
    return w * k, x * k, y * k, z * k


@njit(cache=True)
def mag_measure(quat: np.ndarray, pk: np.ndarray, cur: np.ndarray, out: np.ndarray) -> int:
    """One magnetometer sample (model in ``sitl.sensors.magnetometer``) into ``out`` (6,): measured, then truth
    Rᵀ·B_ned. Returns -1 (nothing changed) when the noise block is used up, else 0."""
    i_n = cur[0]
    if i_n >= BLOCK_ROWS:
        return -1
    w, x, y, z = _unit_quat(quat)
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


# barometer packed buffer: parameters, the drift state, then the noise block (BLOCK_ROWS x 3: pressure, temperature,
# drift innovation). ISA constants and exponents are read from the buffer, not folded in as compile-time constants,
# so every pow is the C library's pow of the same operands as the Python form's ``**``.
BARO_A = 0  # drift: a = exp(-Δt/τ)
BARO_Q = 1  # drift innovation gain σ_d·√(1 - a²)
BARO_HOME = 2  # home altitude AMSL [m]
BARO_POFF = 3
BARO_PSIG = 4
BARO_TOFF = 5
BARO_TSIG = 6
BARO_T0 = 7  # ISA T0 [K]
BARO_L = 8  # ISA lapse rate [K/m]
BARO_P0 = 9  # ISA p0 [Pa]
BARO_EXP = 10  # g·M/(R·L)
BARO_INV_EXP = 11  # its inverse, as computed in sitl.sensors.baro
BARO_TROP = 12  # tropopause [m]: above it (or NaN) the Python path computes the sample
BARO_DRIFT = 13  # drift state [Pa]
BARO_NOISE = 14
BARO_SIZE = BARO_NOISE + 3 * BLOCK_ROWS


@njit(cache=True)
def baro_measure(pd: float, pk: np.ndarray, cur: np.ndarray, out: np.ndarray) -> int:
    """One barometer sample (model in ``sitl.sensors.baro``) into ``out`` (4,): pressure [hPa], temperature [°C],
    pressure altitude [m], truth pressure [hPa]; advances the drift. Returns 0, or (nothing changed) -1 when the
    noise block is used up, -2 when the altitude is not within the troposphere (the Python path's case)."""
    i_n = cur[0]
    if i_n >= BLOCK_ROWS:
        return -1
    alt = pk[BARO_HOME] - pd
    if not alt <= pk[BARO_TROP]:
        return -2
    zo = BARO_NOISE + 3 * i_n
    drift = pk[BARO_A] * pk[BARO_DRIFT] + pk[BARO_Q] * pk[zo + 2]
    t0 = pk[BARO_T0]
    t = t0 - pk[BARO_L] * alt
    p = pk[BARO_P0] * math.pow(t / t0, pk[BARO_EXP])
    pm = p + pk[BARO_POFF] + drift + pk[BARO_PSIG] * pk[zo]
    tm = t + pk[BARO_TOFF] + pk[BARO_TSIG] * pk[zo + 1] - 273.15
    if pm > 0:
        alt_m = t0 / pk[BARO_L] * (1.0 - math.pow(pm / pk[BARO_P0], pk[BARO_INV_EXP]))
    else:
        alt_m = math.nan
    pk[BARO_DRIFT] = drift
    cur[0] = i_n + 1
    out[0] = pm / 100.0
    out[1] = tm
    out[2] = alt_m
    out[3] = p / 100.0
    return 0


# rangefinder packed buffer: parameters, then the noise block (BLOCK_ROWS x 1) and the event block (BLOCK_ROWS x 3
# uniform: dropout, outlier, outlier value); cursor: noise, events
RNG_MIN = 0
RNG_MAX = 1
RNG_COS_TILT = 2  # cos(max_tilt_rad)
RNG_SIG_ABS2 = 3  # noise_sigma_m**2 (computed in Python)
RNG_SIG_REL = 4
RNG_TWO = 5  # 2.0, the exponent of (σ_rel·r)**2, read at run time: pow of the C library as in Python
RNG_DROP = 6
RNG_OUTL = 7
RNG_OFF = 8  # 3: mount offset FRD [m]
RNG_NOISE = 11
RNG_EVENTS = RNG_NOISE + BLOCK_ROWS
RNG_SIZE = RNG_EVENTS + 3 * BLOCK_ROWS


@njit(cache=True)
def range_measure(pd: float, quat: np.ndarray, pk: np.ndarray, cur: np.ndarray, out: np.ndarray) -> int:
    """One rangefinder sample (model in ``sitl.sensors.rangefinder``) into ``out`` (2,): range [m] (NaN when not
    valid), truth range [m]. Returns the status code (0 ok, 1 out of range, 2 dropout) + 4 for an outlier, or
    (nothing changed) -1/-2 when the noise/event block is used up."""
    i_n, i_e = cur[0], cur[1]
    if i_n >= BLOCK_ROWS:
        return -1
    if i_e >= BLOCK_ROWS:
        return -2
    w, x, y, z = _unit_quat(quat)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    h = -(pd + r20 * pk[RNG_OFF] + r21 * pk[RNG_OFF + 1] + r22 * pk[RNG_OFF + 2])
    truth_r = h / r22 if (h > 0 and r22 > 0) else math.nan
    n = pk[RNG_NOISE + i_n]
    eo = RNG_EVENTS + 3 * i_e
    cur[0] = i_n + 1
    cur[1] = i_e + 1
    lo, hi = pk[RNG_MIN], pk[RNG_MAX]
    code = 0
    if not (r22 >= pk[RNG_COS_TILT] and lo <= truth_r <= hi):
        meas, code = math.nan, 1
    elif pk[eo] < pk[RNG_DROP]:
        meas, code = math.nan, 2
    elif pk[eo + 1] < pk[RNG_OUTL]:
        meas, code = lo + pk[eo + 2] * (hi - lo), 4
    else:
        sigma = math.sqrt(pk[RNG_SIG_ABS2] + math.pow(pk[RNG_SIG_REL] * truth_r, pk[RNG_TWO]))
        meas = truth_r + sigma * n
        if lo > meas:  # min(max(v, lo), hi) with Python's semantics
            meas = lo
        if hi < meas:
            meas = hi
    out[0] = meas
    out[1] = truth_r
    return code


# GPS packed buffer: parameters, the drift state, then the noise block (BLOCK_ROWS x 9: position white x3,
# velocity x3, drift innovation x3)
GPS_A = 0
GPS_Q = 1  # 3
GPS_PSIG = 4  # 3
GPS_VSIG = 7  # 3
GPS_LAT0 = 10
GPS_LON0 = 11
GPS_ALT0 = 12
GPS_M = 13  # M + h0
GPS_NCOS = 14  # (N + h0)·cos lat0
GPS_FIX = 15  # 1.0 when fix_type >= 2
GPS_DRIFT = 16  # 3: correlated position error state [m]
GPS_NOISE = 19
GPS_SIZE = GPS_NOISE + 9 * BLOCK_ROWS


@njit(cache=True)
def gps_measure(state: np.ndarray, vel: np.ndarray, pk: np.ndarray, cur: np.ndarray, out: np.ndarray) -> int:
    """One GPS sample (model in ``sitl.sensors.gps``) into ``out`` (12,): lat [deg], lon [deg], alt [m], measured
    NED velocity (3), truth NED position (3), truth NED velocity (3); advances the drift. Returns 0, or -1 (nothing
    changed) when the noise block is used up."""
    i_n = cur[0]
    if i_n >= BLOCK_ROWS:
        return -1
    zo = GPS_NOISE + 9 * i_n
    a = pk[GPS_A]
    for i in range(3):
        pk[GPS_DRIFT + i] = a * pk[GPS_DRIFT + i] + pk[GPS_Q + i] * pk[zo + 6 + i]
    cur[0] = i_n + 1
    for i in range(3):
        out[6 + i] = state[i]
        out[9 + i] = vel[i]
    if pk[GPS_FIX] != 0.0:
        pm0 = state[0] + pk[GPS_DRIFT] + pk[GPS_PSIG] * pk[zo]
        pm1 = state[1] + pk[GPS_DRIFT + 1] + pk[GPS_PSIG + 1] * pk[zo + 1]
        pm2 = state[2] + pk[GPS_DRIFT + 2] + pk[GPS_PSIG + 2] * pk[zo + 2]
        out[0] = pk[GPS_LAT0] + math.degrees(pm0 / pk[GPS_M])
        out[1] = pk[GPS_LON0] + math.degrees(pm1 / pk[GPS_NCOS])
        out[2] = pk[GPS_ALT0] - pm2
        for i in range(3):
            out[3 + i] = vel[i] + pk[GPS_VSIG + i] * pk[zo + 3 + i]
    else:
        for i in range(6):
            out[i] = math.nan
    return 0
