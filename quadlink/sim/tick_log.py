"""``TickLog``: the closed loop's MCAP log, written in batches after the fact instead of message by message.

The closed loop (``quadlink.sim.runner``) produces ~2,000 messages per simulated second: IMU, baro, mag, GPS
and range samples, and at every control tick the estimate, setpoint, wrench, motor thrusts, ESC command and
(at ``truth_log_hz``) the plant truth with its ``/tf``. Everything a tick's messages hold the loop keeps
anyway in its recorder (tick time, truth row, estimate row, setpoint, control-chain row), so logging them one
call at a time (~1.5-3 µs each) repeats work. Here the loop adds nothing per tick: the IMU segments write
straight into this log's buffer, other sensors' samples are kept in lists, and a window is written from the
recorder as one ``RowWriter.extend`` per topic: after ``flush_ticks`` ticks (``flush_ticks_for``: 8 simulated
seconds) or ``flush_wall_s`` of wall time (0.25 s; the loop asks ``maybe_flush`` once per simulated second),
whenever the IMU buffer fills, and on the logger's ``close()`` (which a SIGINT/SIGTERM also runs).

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

import itertools
import math
import operator
import time
from typing import Any

import numpy as np

from quadlink.log.sample_rows import SENSOR_ROW_TOPICS, sensor_rows, truth_row_index
from quadlink.samples import BaroSample, GpsSample, ImuSample, MagSample, RangeSample
from sitl.segment import IMU_ROW_WIDTH, imu_row

SEGMENT_ROWS = 64  # rows one IMU segment may write
_ROW_CLASSES = {BaroSample: "/sensors/baro", MagSample: "/sensors/mag", GpsSample: "/sensors/gps",
                RangeSample: "/sensors/range"}
_SP_SCALARS = operator.attrgetter("time_s", "pd_m", "roll_rad", "pitch_rad", "yaw_rad")
_SP_POS, _SP_VEL = operator.attrgetter("pos_ned_m"), operator.attrgetter("vel_ned_m_s")


class TickLog:
    """Deferred logging of one ``ClosedLoop.run`` (module doc): takes windows, ``logger.window_writer`` writes them.

    ``rec``: the run's ``_Recorder``; ticks ``[0, len(rec.sps))`` are done. Per tick it holds the time, the
    plant's truth row, the estimate row, the setpoint, the control-chain row (None before arming) and the armed
    flag. ``estimate_rows``: the estimator has ``estimate_row`` (else its estimates are logged as JSON objects,
    handed over with ``estimate``). The loop writes IMU rows into ``imu_buf[k:]`` and advances ``k`` (flushing
    first once ``k > imu_limit``), and appends baro, mag, GPS and range samples (logged at their own time) to
    ``sensor_lists[type(sample)]``.
    """

    def __init__(self, logger: Any, rec: Any, n_rotors: int, *, estimate_rows: bool, truth_every: int,
                 idle_cmd_us: np.ndarray, chain_layout: dict[str, Any], flush_ticks: int,
                 check_ticks: int | None = None, flush_wall_s: float = 0.25, imu_capacity: int | None = None) -> None:
        self.logger = logger
        self.rec = rec
        from quadlink.estimation.estimate_row import ROW_NAMES

        self._write = logger.window_writer({
            "n_rotors": int(n_rotors), "estimate_rows": bool(estimate_rows),
            "idle_cmd_us": np.asarray(idle_cmd_us, dtype=float).tolist(), "chain_layout": chain_layout,
            "estimate_fields": list(ROW_NAMES),
            "truth_index": truth_row_index(n_rotors).tolist()})
        self._estimate_rows = bool(estimate_rows)
        self.truth_every = max(1, int(truth_every))
        self.flush_ticks = max(1, int(flush_ticks))
        self.check_ticks = min(self.flush_ticks, max(1, int(check_ticks or self.flush_ticks)))
        self.flush_wall_s = float(flush_wall_s)
        self._t_flush = time.perf_counter()
        cap = 4 * self.flush_ticks + 2 * SEGMENT_ROWS if imu_capacity is None else int(imu_capacity)  # 4 a tick
        self.imu_buf = np.empty((max(cap, 2 * SEGMENT_ROWS), IMU_ROW_WIDTH))
        self.imu_limit = len(self.imu_buf) - SEGMENT_ROWS  # flush before a segment could overrun the buffer
        self.k = 0  # IMU rows in the buffer
        self._i0 = 0  # first tick of the window
        self._sens: dict[str, list[Any]] = {tp: [] for tp in SENSOR_ROW_TOPICS}
        self.sensor_lists: dict[type, list[Any]] = {cls: self._sens[tp] for cls, tp in _ROW_CLASSES.items()}
        self._samples: list[tuple[str, Any, float]] = []  # other samples (JSON): (topic, sample, log time)
        self._est_objs: list[Any] = []  # estimates of an estimator without rows, one per tick
        self._flushing = False
        logger.add_close_hook(self.flush)

    # ------------------------------------------------------------- noted by the loop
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

    def maybe_flush(self) -> None:
        """``flush()`` once the window has ``flush_ticks`` ticks or is ``flush_wall_s`` old (the loop calls this
        every ``check_ticks`` ticks): few windows at the loop's full speed (each costs the loop ~1.5 ms, and
        wakes the writer process), never more than about a quarter of a second of wall time unwritten."""
        if len(self.rec.sps) - self._i0 >= self.flush_ticks or time.perf_counter() - self._t_flush >= self.flush_wall_s:
            self.flush()

    def flush(self) -> None:
        """Write every noted message: the ticks done so far and the samples after them."""
        if self._flushing:
            return  # a signal's close() while a flush is under way: that flush is lost, the file is finished
        self._flushing = True
        try:
            w = self._take()
            if w is not None:
                self._write(w)
        finally:
            self._flushing = False
            self._t_flush = time.perf_counter()

    def _take(self) -> dict[str, Any] | None:
        """The window since the last flush (``quadlink.log.window.WindowWriter.write`` layout), and reset."""
        rec = self.rec
        i0, i1 = self._i0, len(rec.sps)
        nt = i1 - i0
        k = self.k
        sens = [(tp, sensor_rows(tp, ss)) for tp, ss in self._sens.items() if ss]
        if not nt and not k and not self._samples and not sens:
            return None
        j = np.arange((-i0) % self.truth_every, nt, self.truth_every)  # ticks with i % truth_every == 0
        ctrl = [r for r in rec.ctrl[i0:i1] if r is not None]  # rows of one length: concatenated, then shaped
        # views: the writer is done with them before the loop goes on (it writes or pickles them at once)
        w = {"imu": self.imu_buf[:k], "sens": sens, "samples": self._samples, "est_objs": self._est_objs,
             "t": rec.time_s[i0:i1], "armed": rec.armed[i0:i1], "t_est": rec.est_rows[i0:i1, 0],
             "est_rows": rec.est_rows[i0:i1] if self._estimate_rows else None,
             "truth_j": j, "truth": rec.truth[i0:i1][j], "sp": self._setpoint_rows(i0, i1),
             "ctrl": np.concatenate(ctrl).reshape(len(ctrl), -1) if ctrl else np.zeros((0, 1))}
        self._i0 = i1
        self.k = 0
        for ss in self._sens.values():
            ss.clear()
        self._samples = []
        self._est_objs = []
        return w

    def _setpoint_rows(self, i0: int, i1: int) -> np.ndarray:
        """``/control/setpoint`` rows of ticks ``i0..i1`` from the recorder's setpoints (what the controller got):
        time, p_d, roll, pitch, yaw, position and velocity references (a shared array broadcast)."""
        sps = self.rec.sps[i0:i1]
        n = len(sps)
        out = np.empty((n, 11))
        if not n:
            return out
        # the five scalars flattened straight into floats (np.array of n tuples is ~2x slower)
        out[:, 0:5] = np.fromiter(itertools.chain.from_iterable(map(_SP_SCALARS, sps)), float, 5 * n).reshape(n, 5)
        for col, get in ((5, _SP_POS), (8, _SP_VEL)):
            vals = list(map(get, sps))
            v0 = vals[0]
            if all(v is v0 for v in vals):  # one shared array (a scenario without position reference)
                out[:, col:col + 3] = v0
            else:
                out[:, col:col + 3] = np.array(vals, dtype=float)
        return out


def flush_ticks_for(control_hz: float, realtime: bool) -> int:
    """Most ticks in a window: 8 s of simulated time (~0.13 s of wall time at the loop's 60x; ``maybe_flush``
    closes it earlier after 0.25 s of wall time on a slower machine), 0.25 s when paced to the wall clock — so a
    SIGKILL loses about a second: this window plus the logger's ``flush_interval_s``.

    Longer windows cost the loop less (scripts/bench_log.py, 2-vCPU VM, 60 s hover, loop + close, medians of
    10: +11.3 % with 4 s windows, +9.2 % with 8 s, +9.1 % with 16 s)."""
    return max(1, int(math.ceil(control_hz * (0.25 if realtime else 8.0))))
