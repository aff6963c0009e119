"""The EKF estimate as one flat float64 row (``Ekf.estimate_row``) and back (``state_estimate_from_row``).

Layout (``ROW_*`` offsets, column names ``ROW_NAMES``): time_s, the ``_ekf_kernels.estimate_into`` block,
healthy, the last NIS and innovation per ``ROW_SENSORS`` entry, the counters of ``ROW_COUNTERS``.
"""

from __future__ import annotations

import numpy as np

from quadlink.estimation import _ekf_kernels as K
from quadlink.samples import StateEstimate

ERR_NAMES = K.ERR_NAMES

# ``Ekf.estimate_row`` layout (float64): time_s, the ``estimate_into`` block (nominal state x̂ with p_n/p_e and
# v_n/v_e NaN when ``estimate()`` reports them NaN, Euler, rates — the LPF output when ``rate_lpf_cutoff_hz`` > 0 —
# and diag(P)), healthy (0/1), the last NIS then the last innovation of each ``ROW_SENSORS`` entry (NaN: none
# yet), then the counters of ``ROW_COUNTERS`` (NaN: key absent — the "position" keys appear with the first
# ``PositionSample``).
ROW_SENSORS = K.ROW_SENSORS  # ("accel", "range", "baro", "mag", "gps", "position")
ROW_COUNTERS = K.ROW_COUNTERS  # the ``Ekf.rejected`` keys in order
ROW_TIME = K.ROW_TIME
ROW_EST = K.ROW_EST  # start of the ``estimate_into`` block (K.NEO values, offsets K.EO_*)
ROW_X = ROW_EST + K.EO_X
ROW_EULER = ROW_EST + K.EO_EUL
ROW_RATES = ROW_EST + K.EO_RATES
ROW_COV = ROW_EST + K.EO_COV
ROW_HEALTHY = K.ROW_HEALTHY
ROW_NIS = K.ROW_NIS
ROW_INNOV = K.ROW_INNOV
ROW_COUNT = K.ROW_COUNT
ROW_SIZE = K.ROW_SIZE
_X_NAMES = ("qw", "qx", "qy", "qz", "bg_x", "bg_y", "bg_z", "pn", "pe", "pd", "vn", "ve", "vd", "ba_z",
            "baro_offset", "wind_n", "wind_e")
ROW_NAMES = (("time_s",) + _X_NAMES + ("phi", "theta", "psi", "p", "q", "r") + tuple(f"var_{n}" for n in ERR_NAMES)
             + ("healthy",) + tuple(f"nis_{s}" for s in ROW_SENSORS) + tuple(f"innov_{s}" for s in ROW_SENSORS)
             + tuple(f"n_{k}" for k in ROW_COUNTERS))
assert len(ROW_NAMES) == ROW_SIZE and len(_X_NAMES) == K.NX
assert ROW_HEALTHY == ROW_EST + K.NEO and ROW_INNOV == ROW_NIS + len(ROW_SENSORS) and ROW_SIZE == ROW_COUNT + len(
    ROW_COUNTERS)


def state_estimate_from_row(row: np.ndarray) -> StateEstimate:
    """The ``StateEstimate`` that an ``Ekf.estimate_row`` row was made from (``estimate()`` at that time): the same
    values field by field (arrays are fresh copies; dicts in the ``ROW_SENSORS``/``ROW_COUNTERS`` order)."""
    r = np.asarray(row, dtype=float)
    if r.shape != (ROW_SIZE,):
        raise ValueError(f"an estimate row has {ROW_SIZE} values, got shape {r.shape}")
    x = r[ROW_X:ROW_X + K.NX]
    nis = {k: float(v) for k, v in zip(ROW_SENSORS, r[ROW_NIS:ROW_INNOV].tolist(), strict=True) if v == v}
    inn = {k: float(v) for k, v in zip(ROW_SENSORS, r[ROW_INNOV:ROW_COUNT].tolist(), strict=True) if v == v}
    rej = {k: int(v) for k, v in zip(ROW_COUNTERS, r[ROW_COUNT:ROW_SIZE].tolist(), strict=True) if v == v}
    return StateEstimate(
        time_s=float(r[ROW_TIME]), euler_rad=r[ROW_EULER:ROW_EULER + 3].copy(),
        rates_frd_rad_s=r[ROW_RATES:ROW_RATES + 3].copy(), pd_m=float(x[K.XP + 2]), vd_m_s=float(x[K.XV + 2]),
        quat_wxyz=x[K.XQ:K.XQ + 4].copy(), pos_ned_m=x[K.XP:K.XP + 3].copy(), vel_ned_m_s=x[K.XV:K.XV + 3].copy(),
        gyro_bias_frd_rad_s=x[K.XBG:K.XBG + 3].copy(), accel_bias_z_m_s2=float(x[K.XBAZ]),
        cov_diag=r[ROW_COV:ROW_HEALTHY].copy(), state_names=ERR_NAMES, innovations=inn, nis=nis, rejected=rej,
        healthy=bool(r[ROW_HEALTHY] > 0.5))
