"""``WindowWriter``: a window of the closed loop's messages (``quadlink.sim.tick_log``) written to a logger.

A window holds, as arrays, everything a stretch of ticks logs: the IMU rows, the other sensors' rows, JSON
samples (motion capture), the ticks' times, armed flags, estimate rows, truth rows, setpoint rows and the
armed ticks' control-chain rows. ``WindowWriter(logger, ...).write(window)`` puts them in call order — sorted
by (log time [ns], rank at one instant, arrival), numbered from ``take_sequences`` — and writes one
``RowWriter.extend`` per topic plus the ``/tf`` and JSON messages. It runs next to the loop (``McapLogger``) or
in the writer process (``quadlink.log.procwriter``: the window is pickled there, the loop keeps only the
taking), with the same result.

Ranks at one instant (the per-call loop's order): the IMU sample, the other sensors in ``SENSOR_NAMES`` order
(one ``SensorSuite.poll``), motion capture (logged at its delivery time), then the tick's truth, ``/tf``,
estimate, setpoint, wrench, thrusts and command.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from quadlink.log.rows import RowSchema
from quadlink.log.sample_rows import ESTIMATE_ROW_TYPE, SENSOR_ROW_TOPICS, sample_row_schema, truth_row_index

RANK = {"/sensors/imu": 0, "/sensors/range": 1, "/sensors/baro": 2, "/sensors/mag": 3, "/sensors/gps": 4}
R_OTHER = 5  # JSON samples (motion capture): after the suite's sensors
R_TRUTH, R_TF, R_EST, R_SP, R_W, R_THR, R_CMD = range(10, 17)  # a control tick's messages


def control_rows(ctrl: np.ndarray, t_est: np.ndarray, armed: np.ndarray, t_idle: np.ndarray, idle_cmd_us: Any,
                 layout: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``/control/wrench`` and ``/motors/thrust`` rows of the armed ticks, ``/motors/command`` rows of every tick.

    ``ctrl``: the control-chain rows of the armed ticks (``ControlChain.row_layout`` in ``layout``), ``t_est``
    the time of the estimate each used (the stamp the three stages give their samples), ``armed`` (n,) which
    ticks, ``t_idle`` (n,) the stamp of an idle command before arming, ``idle_cmd_us`` that command [µs]."""
    te = np.asarray(t_est, dtype=float).reshape(-1, 1)
    sat = layout["saturated_col"]
    w = np.hstack([te, ctrl[:, layout["wrench_slice"]]])
    thr = np.hstack([te, ctrl[:, layout["motor_slice"]], ctrl[:, sat:sat + 1]])
    idle = np.asarray(idle_cmd_us, dtype=float)
    cmd = np.empty((len(armed), len(idle) + 1))
    cmd[:, 0] = t_idle
    cmd[:, 1:] = idle
    if len(ctrl):
        cmd[armed, 0] = te[:, 0]
        cmd[armed, 1:] = ctrl[:, layout["cmd_slice"]]
    return w, thr, cmd


def t_ns(t: np.ndarray) -> np.ndarray:
    """Log times [s] -> [ns] as the writer rounds them."""
    return np.where(t > 0, np.floor(t * 1e9 + 0.5), 0.0).astype(np.int64)


class WindowWriter:
    """The row channels of the closed loop on ``logger`` and ``write(window)`` (module doc).

    ``estimate_rows``: estimates come as rows (``Ekf.estimate_row``), else as JSON objects; ``idle_cmd_us`` the
    command before arming; ``chain_layout``: ``ControlChain.row_layout()``."""

    def __init__(self, logger: Any, *, n_rotors: int, estimate_rows: bool, idle_cmd_us: Any, chain_layout: dict,
                 estimate_fields: list[str] | None = None, truth_index: list[int] | None = None) -> None:
        n = n_rotors
        rw = logger.row_writer
        self.logger = logger
        self.n = n
        # the estimate row's field names and the truth row's columns can come with the configuration, so the
        # writer process need not import the estimator (numba kernels) or the plant
        est_schema = (RowSchema(ESTIMATE_ROW_TYPE, [(f, "float64", 1) for f in estimate_fields])
                      if estimate_fields is not None else sample_row_schema("/estimate/state", n))
        self._rw_est = rw("/estimate/state", est_schema) if estimate_rows else None
        self._rw_imu = rw("/sensors/imu", sample_row_schema("/sensors/imu", n))
        self._rw_sp = rw("/control/setpoint", sample_row_schema("/control/setpoint", n))
        self._rw_w = rw("/control/wrench", sample_row_schema("/control/wrench", n))
        self._rw_thr = rw("/motors/thrust", sample_row_schema("/motors/thrust", n))
        self._rw_cmd = rw("/motors/command", sample_row_schema("/motors/command", n))
        self._rw_truth = rw("/truth/state", sample_row_schema("/truth/state", n))
        self._rw_sens = {tp: rw(tp, sample_row_schema(tp, n)) for tp in SENSOR_ROW_TOPICS}
        self._tidx = np.asarray(truth_index, dtype=np.intp) if truth_index is not None else truth_row_index(n)
        self._idle = np.asarray(idle_cmd_us, dtype=float)
        self._layout = chain_layout

    def write(self, w: dict[str, Any]) -> None:
        """Write window ``w``: ``imu`` (k, 15), ``sens`` [(topic, rows)], ``samples`` [(topic, sample, log time)],
        ``est_objs`` [estimate], ``t`` (nt,) tick times, ``armed`` (nt,), ``est_rows`` (nt, 72) or None,
        ``truth_j`` (m,) ticks of the window with a truth row and ``truth`` (m, width) those rows, ``sp``
        (nt, 11), ``ctrl`` (armed ticks, chain row width)."""
        lg = self.logger
        imu, sens, samples, est_objs = w["imu"], w["sens"], w["samples"], w["est_objs"]
        t_tick, armed, j = w["t"], w["armed"], w["truth_j"]
        nt = len(t_tick)
        tk = t_ns(t_tick)
        t_truth = t_tick[j]
        tf_mask = np.array(lg.tf_select(t_truth.tolist()), dtype=bool)  # the logger's /tf rate limit, in order
        est_on = w["est_rows"] is not None or bool(est_objs)
        groups: list[tuple[np.ndarray, int]] = [
            (t_ns(imu[:, 0]), RANK["/sensors/imu"]), *((t_ns(r[:, 0]), RANK[tp]) for tp, r in sens),
            (t_ns(np.array([t for _tp, _s, t in samples], dtype=float)), R_OTHER),
            (tk[j], R_TRUTH), (tk[j[tf_mask]], R_TF), (tk if est_on else tk[:0], R_EST),
            (tk, R_SP), (tk[armed], R_W), (tk[armed], R_THR), (tk, R_CMD)]
        t_all = np.concatenate([g for g, _r in groups])
        if not len(t_all):
            return
        r_all = np.concatenate([np.full(len(g), r, dtype=np.int64) for g, r in groups])
        order = np.lexsort((np.arange(len(t_all)), r_all, t_all))  # time, then rank, then arrival
        rank = np.empty(len(t_all), dtype=np.int64)
        rank[order] = np.arange(len(t_all))
        seq = lg.take_sequences(len(t_all)) + rank
        s_imu, *rest = np.split(seq, np.cumsum([len(g) for g, _r in groups])[:-1])
        s_sens, (s_samp, s_truth, s_tf, s_est, s_sp, s_w, s_thr, s_cmd) = rest[:len(sens)], rest[len(sens):]

        if len(imu):
            self._rw_imu.extend(imu[:, 0], imu, s_imu)
        for (tp, rows), sq in zip(sens, s_sens, strict=True):
            self._rw_sens[tp].extend(rows[:, 0], rows, sq)
        for (topic, s, t), sq in zip(samples, s_samp.tolist(), strict=True):
            lg.log_sample(topic, s, t, sq)
        if len(j):
            tr = w["truth"][:, self._tidx]
            tr[:, 0] = t_truth  # the plant clock at the tick
            self._rw_truth.extend(t_truth, tr, s_truth)
            lg.log_tf_many(t_truth[tf_mask], tr[tf_mask, 1:4], tr[tf_mask, 13:17], s_tf)  # p_ned, q_wxyz
        if w["est_rows"] is not None and self._rw_est is not None:
            self._rw_est.extend(t_tick, w["est_rows"], s_est)
        else:
            for obj, t, sq in zip(est_objs, t_tick.tolist(), s_est.tolist(), strict=True):
                lg.log_sample("/estimate/state", obj, t, sq)
        if nt:
            self._rw_sp.extend(t_tick, w["sp"], s_sp)
            t_est = w["t_est"]  # the estimate's time stamps the controller outputs
            ctrl = w["ctrl"]
            wr, thr, cmd = control_rows(ctrl, t_est[armed], armed, t_tick, self._idle, self._layout)  # idle: tick time
            if len(ctrl):
                ta = t_tick[armed]
                self._rw_w.extend(ta, wr, s_w)
                self._rw_thr.extend(ta, thr, s_thr)
            self._rw_cmd.extend(t_tick, cmd, s_cmd)
