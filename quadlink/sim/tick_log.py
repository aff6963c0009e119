"""``TickLog``: the closed loop's MCAP log, written in batches after the fact instead of message by message.

The closed loop (``quadlink.sim.runner``) produces ~2,000 messages per simulated second: IMU, baro, mag, GPS
and range samples, and at every control tick the estimate, setpoint, wrench, motor thrusts, ESC command and
(at ``truth_log_hz``) the plant truth with its ``/tf``. Most of what they hold the loop already keeps — the
IMU segment rows, the recorder's estimate rows and setpoints, the control-chain rows — so logging them one
call at a time (~1.5-3 µs each) repeats work. Here the loop only notes what happened: the IMU segments are
written straight into this log's buffer, other sensors' samples are kept, and a tick appends its
control-chain row and (at truth rate) a copy of the plant's truth row. Every ``flush_ticks`` ticks
(``flush_ticks_for``: 4 simulated seconds), whenever the IMU buffer fills, and on the logger's ``close()``
(which a SIGINT/SIGTERM also runs) the window is written as one ``RowWriter.extend`` per topic.

Call order is kept exactly: every noted message gets a key from one counter in the order the per-call loop
logged it (sensors as they are taken; a tick reserves 7 keys: truth, /tf, estimate, setpoint, wrench,
thrusts, command); at a flush the window's keys are ranked and numbered from ``McapLogger.take_sequences``,
so the file's MCAP sequence numbers — the order ``quadlink replay`` feeds the inputs in — are the ones the
per-call logging gave, and the decoded message streams are identical.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from quadlink.control.chain import ROW_SATURATED
from quadlink.log.sample_rows import SENSOR_ROW_TOPICS, sample_row_schema, sensor_rows, truth_row_index
from quadlink.samples import ImuSample
from sitl.segment import IMU_ROW_WIDTH, imu_row

SEGMENT_ROWS = 64  # rows one IMU segment may write
_SLOTS = 7  # keys a control tick reserves: truth, /tf, estimate, setpoint, wrench, thrusts, command
_K_TRUTH, _K_TF, _K_EST, _K_SP, _K_W, _K_THR, _K_CMD = range(_SLOTS)


class TickLog:
    """Deferred row logging of one ``ClosedLoop.run`` (module doc).

    ``rec``: the run's ``_Recorder`` (tick times, estimate rows and armed flags are read from it at flush);
    ``estimate_rows``: the estimator has
    ``estimate_row`` (else estimates are logged as JSON objects, passed to ``tick``).
    """

    def __init__(self, logger: Any, rec: Any, n_rotors: int, *, estimate_rows: bool, truth_every: int,
                 truth_width: int, idle_cmd_us: np.ndarray, cmd_slice: slice, motor_slice: slice, flush_ticks: int,
                 imu_capacity: int | None = None) -> None:
        n = n_rotors
        rw = logger.row_writer
        self.logger = logger
        self.rec = rec
        self.n = n
        self._rw_est = rw("/estimate/state", sample_row_schema("/estimate/state", n)) if estimate_rows else None
        self._rw_imu = rw("/sensors/imu", sample_row_schema("/sensors/imu", n))
        self._rw_sp = rw("/control/setpoint", sample_row_schema("/control/setpoint", n))
        self._rw_w = rw("/control/wrench", sample_row_schema("/control/wrench", n))
        self._rw_thr = rw("/motors/thrust", sample_row_schema("/motors/thrust", n))
        self._rw_cmd = rw("/motors/command", sample_row_schema("/motors/command", n))
        self._rw_truth = rw("/truth/state", sample_row_schema("/truth/state", n))
        self._tidx = truth_row_index(n)
        self.truth_every = max(1, int(truth_every))
        self.flush_ticks = max(1, int(flush_ticks))
        self._idle = np.asarray(idle_cmd_us, dtype=float)
        self._cmd_slice = cmd_slice
        self._motor_slice = motor_slice
        cap = 4 * self.flush_ticks + 2 * SEGMENT_ROWS if imu_capacity is None else int(imu_capacity)  # 4 a tick
        self.imu_buf = np.empty((max(cap, 2 * SEGMENT_ROWS), IMU_ROW_WIDTH))
        self.k = 0  # IMU rows in the buffer
        self._imu_marks: list[tuple[int, int]] = []  # (first row, key of that row) per run of IMU rows
        self.key = 0  # the call-order counter
        self._i0 = 0  # first tick of the window
        self._tick_keys: list[int] = []
        self._ctrl: list[np.ndarray] = []  # control-chain rows of the armed ticks
        self._est_objs: list[Any] = []  # estimates of an estimator without rows
        cap = self.flush_ticks // self.truth_every + 2
        self._truth_buf = np.empty((cap, truth_width))
        self._truth_ticks: list[int] = []
        self._samples: list[tuple[str, Any, float, int]] = []  # other sensors (JSON): (topic, sample, t, key)
        self._rw_sens = {tp: rw(tp, sample_row_schema(tp, n)) for tp in SENSOR_ROW_TOPICS}
        self._sens: dict[str, tuple[list[Any], list[int]]] = {tp: ([], []) for tp in SENSOR_ROW_TOPICS}
        self._flushing = False
        self.flushes = 0
        logger.add_close_hook(self.flush)

    # ------------------------------------------------------------- noted by the loop
    def segment_rows(self) -> np.ndarray:
        """Where the next IMU segment writes its rows (up to ``SEGMENT_ROWS``); ``imu_added`` keeps them."""
        k = self.k
        if k + SEGMENT_ROWS > len(self.imu_buf):
            self.flush()
            k = 0
        return self.imu_buf[k:k + SEGMENT_ROWS]

    def imu_added(self, n: int) -> None:
        """The segment wrote ``n`` rows at ``segment_rows()``."""
        self._imu_marks.append((self.k, self.key))
        self.k += n
        self.key += n

    def imu_sample(self, s: ImuSample) -> None:
        """An IMU sample of the per-event path."""
        if self.k >= len(self.imu_buf):
            self.flush()
        self.imu_buf[self.k] = imu_row(s)
        self._imu_marks.append((self.k, self.key))
        self.k += 1
        self.key += 1

    def sample(self, topic: str, s: Any, log_time_s: float) -> None:
        """Another sensor's sample: a row of its topic (baro, mag, GPS, range, at its own time), else JSON."""
        rows = self._sens.get(topic)
        if rows is not None and log_time_s == s.time_s:
            rows[0].append(s)
            rows[1].append(self.key)
        else:
            self._samples.append((topic, s, log_time_s, self.key))
        self.key += 1

    def tick(self, i: int, plant: Any, ctrl_row: np.ndarray | None, est_obj: Any = None) -> None:
        """Control tick ``i`` done (after ``plant.set_command`` and the recorder's row ``i``): ``ctrl_row`` the
        control-chain row when armed (None: idle command), ``est_obj`` the estimate of a row-less estimator."""
        self._tick_keys.append(self.key)
        self.key += _SLOTS
        if ctrl_row is not None:
            self._ctrl.append(ctrl_row)
        if est_obj is not None:
            self._est_objs.append(est_obj)
        if i % self.truth_every == 0:
            self._truth_buf[len(self._truth_ticks)] = plant.truth_row()
            self._truth_ticks.append(i)
        if len(self._tick_keys) >= self.flush_ticks:
            self.flush()

    # ------------------------------------------------------------- writing
    def close(self) -> None:
        """Write what is pending and detach from the logger (the run is over)."""
        self.flush()
        self.logger.remove_close_hook(self.flush)

    def flush(self) -> None:
        """Write every noted message (the ticks done so far and the sensor samples after them)."""
        if self._flushing:
            return  # a signal's close() while a flush is under way: that flush is lost, the file is finished
        self._flushing = True
        try:
            self._flush()
        finally:
            self._flushing = False

    def _flush(self) -> None:
        lg, rec = self.logger, self.rec
        nt = len(self._tick_keys)
        k = self.k
        sens = [(tp, ss, ks) for tp, (ss, ks) in self._sens.items() if ss]
        if not nt and not k and not self._samples and not sens:
            return
        i0, i1 = self._i0, self._i0 + nt
        tk = np.array(self._tick_keys, dtype=np.int64)
        armed = rec.armed[i0:i1]
        # IMU row keys: each run of rows counts up from its mark
        if k:
            marks = np.array(self._imu_marks, dtype=np.int64)
            lens = np.diff(np.append(marks[:, 0], k))
            imu_keys = np.repeat(marks[:, 1] - marks[:, 0], lens) + np.arange(k)
        else:
            imu_keys = np.zeros(0, np.int64)
        # truth rows and the /tf they publish (the logger's tf rate limit, in tick order)
        j = np.array(self._truth_ticks, dtype=np.int64) - i0
        t_truth = rec.time_s[i0:i1][j]
        tf_mask = np.array(lg.tf_select(t_truth.tolist()), dtype=bool)
        groups = [imu_keys, tk[j] + _K_TRUTH, tk[j[tf_mask]] + _K_TF, tk + _K_SP, tk[armed] + _K_W,
                  tk[armed] + _K_THR, tk + _K_CMD, np.array([s[3] for s in self._samples], dtype=np.int64)]
        groups += [np.array(ks, dtype=np.int64) for _tp, _ss, ks in sens]
        if self._rw_est is not None or self._est_objs:
            groups.append(tk + _K_EST)
        keys = np.concatenate(groups)
        rank = np.empty(len(keys), dtype=np.int64)
        rank[np.argsort(keys, kind="stable")] = np.arange(len(keys))
        seq = lg.take_sequences(len(keys)) + rank
        bounds = np.cumsum([len(g) for g in groups])
        s_imu, s_truth, s_tf, s_sp, s_w, s_thr, s_cmd, s_samp, *rest = np.split(seq, bounds[:-1])
        s_est = rest[len(sens):]
        for (tp, ss, _ks), sq in zip(sens, rest, strict=False):
            rows = sensor_rows(tp, ss)
            self._rw_sens[tp].extend(rows[:, 0], rows, sq)
            ss.clear()
            _ks.clear()

        if k:
            rows = self.imu_buf[:k]
            self._rw_imu.extend(rows[:, 0], rows, s_imu)
        t_tick = rec.time_s[i0:i1]
        if len(j):
            tr = self._truth_buf[:len(j)][:, self._tidx]
            tr[:, 0] = t_truth  # the plant clock at the tick
            self._rw_truth.extend(t_truth, tr, s_truth)
            lg.log_tf_many(t_truth[tf_mask], tr[tf_mask, 1:4], tr[tf_mask, 13:17], s_tf)  # p_ned, q_wxyz
        if self._rw_est is not None:
            self._rw_est.extend(t_tick, rec.est_rows[i0:i1], s_est[0])
        else:
            for obj, t, sq in zip(self._est_objs, t_tick.tolist(), s_est[0].tolist(), strict=True):
                lg.log_sample("/estimate/state", obj, t, sq)
        if nt:
            self._rw_sp.extend(t_tick, self._setpoint_rows(i0, i1), s_sp)
            t_est = rec.est_rows[i0:i1, 0]  # the estimate's time stamps the controller outputs
            if self._ctrl:
                ctrl = np.array(self._ctrl)
                ta = t_tick[armed]
                te = t_est[armed][:, None]
                self._rw_w.extend(ta, np.hstack([te, ctrl[:, 0:4]]), s_w)  # ROW_THRUST, ROW_TORQUE
                sat = ctrl[:, ROW_SATURATED:ROW_SATURATED + 1]
                self._rw_thr.extend(ta, np.hstack([te, ctrl[:, self._motor_slice], sat]), s_thr)
            cmd = np.empty((nt, self.n + 1))
            cmd[:, 0] = np.where(armed, t_est, t_tick)  # idle commands are stamped with the tick time
            cmd[:, 1:] = self._idle
            if self._ctrl:
                cmd[armed, 1:] = ctrl[:, self._cmd_slice]
            self._rw_cmd.extend(t_tick, cmd, s_cmd)
        for (topic, s, t, _key), sq in zip(self._samples, s_samp.tolist(), strict=True):
            lg.log_sample(topic, s, t, sq)
        self.flushes += 1
        self._i0 = i1
        self.k = 0
        self._imu_marks = []
        self._tick_keys = []
        self._ctrl = []
        self._est_objs = []
        self._truth_ticks = []
        self._samples = []

    def _setpoint_rows(self, i0: int, i1: int) -> np.ndarray:
        """``/control/setpoint`` rows of ticks ``i0..i1`` from the recorder's setpoints (what the controller got):
        time, p_d, roll, pitch, yaw, position and velocity references (a shared array broadcast)."""
        sps = self.rec.sps[i0:i1]
        out = np.empty((len(sps), 11))
        out[:, 0:5] = [(s.time_s, s.pd_m, s.roll_rad, s.pitch_rad, s.yaw_rad) for s in sps]
        for col, name in ((5, "pos_ned_m"), (8, "vel_ned_m_s")):
            vals = [getattr(s, name) for s in sps]
            if len(set(map(id, vals))) == 1:  # one shared array (a scenario without position reference)
                out[:, col:col + 3] = vals[0]
            else:
                out[:, col:col + 3] = np.array(vals, dtype=float)
        return out


def flush_ticks_for(control_hz: float, realtime: bool) -> int:
    """Ticks per flush: 4 s of simulated time (~0.1 s of wall time at the loop's speed; a flush has a fixed
    cost of ~0.3 ms), 0.25 s when paced to the wall clock — so a SIGKILL loses about a second: this window
    plus the logger's ``flush_interval_s``."""
    return max(1, int(math.ceil(control_hz * (0.25 if realtime else 4.0))))
