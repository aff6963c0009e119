"""IMU segments: the plant stepped from IMU sample to IMU sample in one compiled call.

Between two control ticks the closed loop (``quadlink.sim.runner``) has nothing to do but step the plant to
the next IMU time, take the IMU sample and hand it to the estimator — 500 times per simulated second. Done
one event at a time from Python (``Plant.advance_to`` → ``Plant.truth`` → ``SensorSuite.poll``) that is
~20 µs of interpreter work per sample. ``advance_imu`` runs a whole run of such events in one compiled call
and returns the samples as rows of an array.

It is the per-event path, not an approximation of it: the same physics steps per event (``advance_to``'s
``floor((t - t_plant)·f + 1e-6)``), the same truth row, the same IMU kernel on the same pre-drawn noise, the
same schedule arithmetic as ``SensorSuite.poll``. It stops *before* any event that does not start with an IMU
sample — another sensor due first, the caller's next control tick or ``t_stop`` (a motion-capture sample)
first, a noise block used up — and *after* an IMU sample that shares its time with another sensor, the
control tick or ``t_stop`` (the per-event loop takes the IMU first in that iteration: ``SensorSuite.poll``
measures in ``SENSOR_NAMES`` order, sensors before motion capture before control), so the caller's per-event
loop handles everything else as before and the results are bit-identical (``tests/sitl/test_segment.py``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sitl import _kernels as PK
from sitl.plant import Plant
from sitl.samples import ImuSample
from sitl.sensors import _kernels as SK
from sitl.sensors._common import BLOCK_ROWS
from sitl.sensors.imu import Imu
from sitl.sensors.suite import SensorSuite

# IMU row layout of ``advance_imu``'s output
IMU_ROW_T = 0  # time_s
IMU_ROW_GYRO = 1  # 3: measured gyro [rad/s] FRD
IMU_ROW_ACCEL = 4  # 3: measured specific force [m/s²] FRD
IMU_ROW_TEMP = 7  # temperature [°C]
IMU_ROW_TRUTH_GYRO = 8  # 3
IMU_ROW_TRUTH_ACCEL = 11  # 3
IMU_ROW_SPIKE = 14  # 1.0 when an injected spike is in the sample
IMU_ROW_WIDTH = 15  # the ImuSample fields in order (``imu_samples``)

# literals inside the kernel: 1e-6 s (another event this close to an IMU time is left to the per-event loop),
# 1e-9 s (``sitl.sensors._common.EPS_S`` and the per-event loop's "due now" tolerance)


@njit(cache=True)
def _advance_imu(buf, lay, rng, row, nstep, dt_s, physics_hz, k_next, rate_hz, t_lim, t_ctrl, pk, cur, temp_c,
                 rows, r0):
    """Compiled loop of ``advance_imu``, writing ``rows[r0:]``. Returns (status, n_rows, nstep, k_next, events):

    status 0 stopped before a non-IMU event, 1 stopped after the IMU sample at the control tick, 2 rows
    full, 3 plant events to drain (after the row that caused them; nothing else stops there), 4 stopped
    after an IMU sample that shares its time with another sensor's (or the caller's ``t_lim`` event),
    -1/-2/-3 a noise block (noise/walk/events) is used up before the next sample (refill and call again);
    ``events`` True when the plant wrote events the caller must drain (with status 1, 3 or 4).
    """
    st, bp, mp, rot, cmdbuf, wconst, gusts, ttab, ev, wk, R = PK.unpack(buf, lay)
    blk = BLOCK_ROWS
    has_walk = pk[SK.IMU_HAS_WALK] != 0.0
    sp = pk[SK.IMU_SPIKE_PROB]
    t = nstep * dt_s
    n_rows = 0
    out = np.empty(12)
    cap = rows.shape[0] - r0
    while n_rows < cap:
        t_imu = k_next / rate_hz
        if t_imu > t_lim + 1e-6:  # another sensor (or the caller's event) comes first
            return 0, n_rows, nstep, k_next, False
        shared = not t_imu < t_lim - 1e-6  # another sensor is due at this IMU time: the IMU goes first
        if t_ctrl < t_imu - 1e-6:  # the control tick comes first
            return 0, n_rows, nstep, k_next, False
        if cur[0] >= blk:
            return -1, n_rows, nstep, k_next, False
        if has_walk and cur[1] >= blk:
            return -2, n_rows, nstep, k_next, False
        if sp > 0 and cur[2] >= blk:
            return -3, n_rows, nstep, k_next, False
        # Plant.advance_to(t_imu)
        n = math.floor((t_imu - t) * physics_hz + 1e-6)
        if n > 0:
            for _ in range(n):
                PK.step_once(st, bp, mp, rot, cmdbuf, wconst, gusts, ttab, rng, ev, wk, R)
            PK.truth_row(st, bp, mp, rot, wconst, gusts, ttab, wk, R, row, 0)
            nstep += n
            t = nstep * dt_s
        # SensorSuite.poll: the IMU is due when (t + EPS)·f >= k_next
        g = (t + 1e-9) * rate_hz  # EPS_S
        if not g >= k_next:  # the plant cannot reach the IMU time (off the physics grid): per-event loop
            return 0, n_rows, nstep, k_next, False
        k_next = math.floor(g) + 1
        code = SK.imu_measure(row[0, PK.R_X:PK.R_Q], row[0, PK.R_SF:PK.R_SF + 3], pk, cur, out)
        r = rows[r0 + n_rows]
        r[IMU_ROW_T] = t
        for i in range(3):
            r[IMU_ROW_GYRO + i] = out[i]
            r[IMU_ROW_ACCEL + i] = out[3 + i]
            r[IMU_ROW_TRUTH_GYRO + i] = out[6 + i]
            r[IMU_ROW_TRUTH_ACCEL + i] = out[9 + i]
        r[IMU_ROW_TEMP] = temp_c
        r[IMU_ROW_SPIKE] = 1.0 if code == 1 else 0.0
        n_rows += 1
        events = st[PK.ST_NEV] > 0
        if shared:  # the other sensors of this time (and the control tick, if due) are the caller's
            return 4, n_rows, nstep, k_next, events
        if t_ctrl <= t + 1e-9:  # the control tick is due now, after this sample
            return 1, n_rows, nstep, k_next, events
        if events:
            return 3, n_rows, nstep, k_next, True
    return 2, n_rows, nstep, k_next, False


def imu_of(suite: SensorSuite) -> tuple[Imu, int] | None:
    """The suite's IMU and its index in the suite's schedule, or None if it has none."""
    for i, s in enumerate(suite._list):
        if isinstance(s, Imu):
            return s, i
    return None


class ImuSegments:
    """``advance`` for one plant and suite (their arrays and the IMU looked up once)."""

    def __init__(self, plant: Plant, suite: SensorSuite) -> None:
        found = imu_of(suite)
        if found is None:
            raise ValueError("the sensor suite has no IMU")
        self.plant, self.suite = plant, suite
        self.imu, self.idx = found
        self._others = [i for i in range(len(suite._nt)) if i != self.idx]

    def advance(self, t_stop_s: float, t_ctrl_s: float, rows: np.ndarray, start: int = 0) -> tuple[int, bool]:
        """Step the plant through its IMU-only events before ``t_stop_s``, the samples into ``rows[start:]``.

        ``rows`` (N, IMU_ROW_WIDTH) float64 receives up to N - ``start`` samples in the ``IMU_ROW_*`` layout, from
        row ``start`` on (a log's buffer is filled in place, no view per call).
        ``t_stop_s``: the earliest event of the caller that is not in the suite (e.g. a motion-capture
        sample); ``t_ctrl_s``: the caller's next control tick — an IMU sample at that time is taken, then
        it stops. Other sensors of the suite due before an IMU time stop it too. Plant and suite are left
        exactly as the per-event path (``advance_to`` + ``truth`` + ``poll``) leaves them after the same
        samples. Returns (samples written, True if it stopped at the control tick: the tick is due now
        and no other event is).
        """
        plant, suite, imu = self.plant, self.suite, self.imu
        nt = suite._nt
        t_lim = t_stop_s
        for i in self._others:
            v = nt[i]
            if v < t_lim:
                t_lim = v
        plant._ensure_row()  # the kernel measures on the current row when the first sample needs no step
        total = 0
        cap = rows.shape[0] - start
        status = 0
        while total < cap:
            status, n, nstep, k_next, events = _advance_imu(
                plant._buf, plant._lay, plant._rng, plant._row2, plant._nstep, plant.dt_s, plant.physics_hz,
                imu._k_next, imu._rate, t_lim, t_ctrl_s, imu._pk, imu._cur, imu._temperature_c, rows, start + total)
            if nstep != plant._nstep:
                plant._nstep = nstep
                plant._t = nstep * plant.dt_s
                plant._row_ok = True
                plant._row_gnd = bool(plant._st[PK.ST_MODE] != 0.0)
            if n:
                imu._k_next = k_next
                imu._t_last = rows.item(start + total + n - 1, IMU_ROW_T)
                nt[self.idx] = k_next / imu._rate
                suite._next = min(nt)
                total += n
            if events:
                plant._drain_events()
            if status < 0:
                imu._streams[-1 - status].refill()
            elif status != 3:
                break
        return total, status == 1


def advance_imu(plant: Plant, suite: SensorSuite, t_stop_s: float, t_ctrl_s: float, rows: np.ndarray) -> int:
    """``ImuSegments(plant, suite).advance(...)``'s sample count (0 for a suite without an IMU)."""
    if imu_of(suite) is None:
        return 0
    return ImuSegments(plant, suite).advance(t_stop_s, t_ctrl_s, rows)[0]


def imu_row(s: ImuSample) -> np.ndarray:
    """One ImuSample as an ``IMU_ROW_*`` row (NaN truths when the sample has none): ``imu_samples``' inverse."""
    nan3 = (math.nan,) * 3
    tg = s.truth_gyro_frd_rad_s if s.truth_gyro_frd_rad_s is not None else nan3
    ta = s.truth_accel_frd_m_s2 if s.truth_accel_frd_m_s2 is not None else nan3
    return np.r_[s.time_s, s.gyro_frd_rad_s, s.accel_frd_m_s2, s.temperature_c, tg, ta, 1.0 if s.truth_spike else 0.0]


def imu_samples(rows: np.ndarray) -> list[ImuSample]:
    """Rows of ``advance_imu`` as ImuSample objects (what ``SensorSuite.poll`` returns for them)."""
    out = []
    for r in rows:
        o = r.copy()
        out.append(ImuSample(float(o[0]), o[1:4], o[4:7], float(o[7]), o[8:11], o[11:14], bool(o[14] != 0.0)))
    return out

