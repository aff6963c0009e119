"""``TickLog``: the closed loop's MCAP log, written in batches after the fact instead of message by message.

The closed loop (``quadlink.sim.runner``) produces ~2,000 messages per simulated second: IMU, baro, mag, GPS
and range samples, and at every control tick the estimate, setpoint, wrench, motor thrusts, ESC command and
(at ``truth_log_hz``) the plant truth with its ``/tf``. Everything a tick's messages hold the loop keeps
anyway in its recorder (tick time, truth row, estimate row, setpoint, control-chain row), so logging them one
call at a time (~1.5-3 µs each) repeats work. Here the loop adds nothing per tick: the IMU segments write
straight into this log's buffer, other sensors' samples are kept in lists, and every ``flush_ticks`` ticks
(``flush_ticks_for``: 4 simulated seconds), whenever the IMU buffer fills, and on the logger's ``close()``
(which a SIGINT/SIGTERM also runs) the window is written from the recorder as one ``RowWriter.extend`` per
topic.

Call order is kept exactly, and needs no bookkeeping: the per-call loop logs in order of the plant clock, and
at one instant in a fixed order — the IMU sample, the other sensors in ``SENSOR_NAMES`` order (one
``SensorSuite.poll``), motion capture (logged at its delivery time), then the tick's truth, ``/tf``, estimate,
setpoint, wrench, thrusts and command. Samples are stamped with the plant clock of their event, the tick with
the same clock, so sorting the window by (log time [ns], that rank, order of arrival) gives the call order; the
sorted messages are numbered from ``McapLogger.take_sequences``. The file's MCAP sequence numbers — the order
``quadlink replay`` feeds the inputs in — are those the per-call logging gave, and the decoded message streams
are identical (``tests/quadlink/sim/test_sim_tick_log.py`` compares both).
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
# rank of a message among those logged at one instant (the per-call loop's order)
_RANK = {"/sensors/imu": 0, "/sensors/range": 1, "/sensors/baro": 2, "/sensors/mag": 3, "/sensors/gps": 4}
_R_OTHER = 5  # JSON samples (motion capture): after the suite's sensors
_R_TRUTH, _R_TF, _R_EST, _R_SP, _R_W, _R_THR, _R_CMD = range(10, 17)  # a control tick's messages


def _t_ns(t: np.ndarray) -> np.ndarray:
    """Log times [s] -> [ns] as the writer rounds them."""
    return np.where(t > 0, np.floor(t * 1e9 + 0.5), 0.0).astype(np.int64)


class TickLog:
    """Deferred row logging of one ``ClosedLoop.run`` (module doc).

    ``rec``: the run's ``_Recorder``; ticks ``[0, len(rec.sps))`` are done. Per tick it holds the time, the
    plant's truth row, the estimate row, the setpoint, the control-chain row (None before arming) and the armed
    flag. ``estimate_rows``: the estimator has ``estimate_row`` (else its estimates are logged as JSON objects,
    handed over with ``estimate``). The loop writes IMU rows into ``imu_buf[k:]`` and advances ``k``.
    """

    def __init__(self, logger: Any, rec: Any, n_rotors: int, *, estimate_rows: bool, truth_every: int,
                 idle_cmd_us: np.ndarray, cmd_slice: slice, motor_slice: slice, flush_ticks: int,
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
        self._rw_sens = {tp: rw(tp, sample_row_schema(tp, n)) for tp in SENSOR_ROW_TOPICS}
        self._tidx = truth_row_index(n)
        self.truth_every = max(1, int(truth_every))
        self.flush_ticks = max(1, int(flush_ticks))
        self._idle = np.asarray(idle_cmd_us, dtype=float)
        self._cmd_slice = cmd_slice
        self._motor_slice = motor_slice
        cap = 4 * self.flush_ticks + 2 * SEGMENT_ROWS if imu_capacity is None else int(imu_capacity)  # 4 a tick
        self.imu_buf = np.empty((max(cap, 2 * SEGMENT_ROWS), IMU_ROW_WIDTH))
        self.imu_limit = len(self.imu_buf) - SEGMENT_ROWS  # flush before a segment could overrun the buffer
        self.k = 0  # IMU rows in the buffer
        self._i0 = 0  # first tick of the window
        self._sens: dict[str, list[Any]] = {tp: [] for tp in SENSOR_ROW_TOPICS}
        self._samples: list[tuple[str, Any, float]] = []  # other samples (JSON): (topic, sample, log time)
        self._est_objs: list[Any] = []  # estimates of an estimator without rows, one per tick
        self._flushing = False
        self.flushes = 0
        logger.add_close_hook(self.flush)

    # ------------------------------------------------------------- noted by the loop
    def segment_rows(self) -> np.ndarray:
        """Where the next IMU segment writes its rows (up to ``SEGMENT_ROWS``); the caller then adds to ``k``."""
        if self.k > self.imu_limit:
            self.flush()
        return self.imu_buf[self.k:self.k + SEGMENT_ROWS]

    def imu_sample(self, s: ImuSample) -> None:
        """An IMU sample of the per-event path."""
        if self.k >= len(self.imu_buf):
            self.flush()
        self.imu_buf[self.k] = imu_row(s)
        self.k += 1

    def sample(self, topic: str, s: Any, log_time_s: float) -> None:
        """Another sensor's sample: a row of its topic (baro, mag, GPS, range, at its own time), else JSON."""
        rows = self._sens.get(topic)
        if rows is not None and log_time_s == s.time_s:
            rows.append(s)
        else:
            self._samples.append((topic, s, log_time_s))

    def estimate(self, est: Any) -> None:
        """This tick's estimate, for an estimator without ``estimate_row`` (logged as JSON)."""
        self._est_objs.append(est)

    # ------------------------------------------------------------- writing
    def close(self) -> None:
        """Write what is pending and detach from the logger (the run is over)."""
        self.flush()
        self.logger.remove_close_hook(self.flush)

    def flush(self) -> None:
        """Write every noted message: the ticks done so far and the samples after them."""
        if self._flushing:
            return  # a signal's close() while a flush is under way: that flush is lost, the file is finished
        self._flushing = True
        try:
            self._flush()
        finally:
            self._flushing = False

    def _flush(self) -> None:
        lg, rec = self.logger, self.rec
        i0 = self._i0
        i1 = len(rec.sps)
        nt = i1 - i0
        k = self.k
        sens = [(tp, ss) for tp, ss in self._sens.items() if ss]
        if not nt and not k and not self._samples and not sens:
            return
        t_tick = rec.time_s[i0:i1]
        armed = rec.armed[i0:i1]
        tk_ns = _t_ns(t_tick)
        # truth rows (every truth_every-th tick) and the /tf they publish (the logger's rate limit, in order)
        j = np.arange((-i0) % self.truth_every, nt, self.truth_every)
        t_truth = t_tick[j]
        tf_mask = np.array(lg.tf_select(t_truth.tolist()), dtype=bool)
        imu = self.imu_buf[:k]
        sens_rows = [(tp, sensor_rows(tp, ss)) for tp, ss in sens]
        est_rows = self._rw_est is not None or self._est_objs
        # (log time, rank, arrival) of every message of the window -> its place in call order
        groups: list[tuple[np.ndarray, int]] = [
            (_t_ns(imu[:, 0]), _RANK["/sensors/imu"]), *((_t_ns(r[:, 0]), _RANK[tp]) for tp, r in sens_rows),
            (_t_ns(np.array([t for _tp, _s, t in self._samples])), _R_OTHER),
            (tk_ns[j], _R_TRUTH), (tk_ns[j[tf_mask]], _R_TF), (tk_ns if est_rows else tk_ns[:0], _R_EST),
            (tk_ns, _R_SP), (tk_ns[armed], _R_W), (tk_ns[armed], _R_THR), (tk_ns, _R_CMD)]
        t_all = np.concatenate([g for g, _r in groups])
        r_all = np.concatenate([np.full(len(g), r, dtype=np.int64) for g, r in groups])
        order = np.lexsort((np.arange(len(t_all)), r_all, t_all))
        rank = np.empty(len(t_all), dtype=np.int64)
        rank[order] = np.arange(len(t_all))
        seq = lg.take_sequences(len(t_all)) + rank
        s_imu, *rest = np.split(seq, np.cumsum([len(g) for g, _r in groups])[:-1])
        s_sens, (s_samp, s_truth, s_tf, s_est, s_sp, s_w, s_thr, s_cmd) = rest[:len(sens_rows)], rest[len(sens_rows):]

        if k:
            self._rw_imu.extend(imu[:, 0], imu, s_imu)
        for (tp, rows), sq in zip(sens_rows, s_sens, strict=True):
            self._rw_sens[tp].extend(rows[:, 0], rows, sq)
        for (topic, s, t), sq in zip(self._samples, s_samp.tolist(), strict=True):
            lg.log_sample(topic, s, t, sq)
        if len(j):
            tr = rec.truth[i0:i1][j][:, self._tidx]
            tr[:, 0] = t_truth  # the plant clock at the tick
            self._rw_truth.extend(t_truth, tr, s_truth)
            lg.log_tf_many(t_truth[tf_mask], tr[tf_mask, 1:4], tr[tf_mask, 13:17], s_tf)  # p_ned, q_wxyz
        if self._rw_est is not None:
            self._rw_est.extend(t_tick, rec.est_rows[i0:i1], s_est)
        else:
            for obj, t, sq in zip(self._est_objs, t_tick.tolist(), s_est.tolist(), strict=True):
                lg.log_sample("/estimate/state", obj, t, sq)
        if nt:
            self._rw_sp.extend(t_tick, self._setpoint_rows(i0, i1), s_sp)
            t_est = rec.est_rows[i0:i1, 0]  # the estimate's time stamps the controller outputs
            cmd = np.empty((nt, self.n + 1))
            cmd[:, 0] = np.where(armed, t_est, t_tick)  # idle commands are stamped with the tick time
            cmd[:, 1:] = self._idle
            if armed.any():
                ctrl = np.array([r for r in rec.ctrl[i0:i1] if r is not None])
                ta = t_tick[armed]
                te = t_est[armed][:, None]
                self._rw_w.extend(ta, np.hstack([te, ctrl[:, 0:4]]), s_w)  # ROW_THRUST, ROW_TORQUE
                sat = ctrl[:, ROW_SATURATED:ROW_SATURATED + 1]
                self._rw_thr.extend(ta, np.hstack([te, ctrl[:, self._motor_slice], sat]), s_thr)
                cmd[armed, 1:] = ctrl[:, self._cmd_slice]
            self._rw_cmd.extend(t_tick, cmd, s_cmd)
        self.flushes += 1
        self._i0 = i1
        self.k = 0
        for ss in self._sens.values():
            ss.clear()
        self._samples = []
        self._est_objs = []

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
