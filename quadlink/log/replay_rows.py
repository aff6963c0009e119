"""Replay of a row log (``quadlink sim --log``) in bulk: the same schedule and numbers as ``replay.StagePipeline``,
without a Python object per message.

A closed-loop log holds its inputs (``/sensors/*``), its ticks (``/estimate/state``, ``/control/setpoint``) and
its checked outputs as CDR row channels. Here they are read as arrays (``reader.load_rows_many``), merged in
call order (the writer's MCAP sequence: ``quadlink.sim.tick_log``) and fed to the current code through its bulk
entries, each bit-identical to the per-message calls the general replay makes (tests compare both):

* a run of IMU rows -> ``Ekf.predict_batch`` (= ``predict`` per sample);
* a baro / mag / GPS / range row -> its sample dataclass -> ``Ekf.process`` (= ``update``);
* ``/estimate/state`` -> ``Ekf.estimate_row`` (the row the run logged: ``estimate()`` as one flat row);
* ``/control/setpoint`` -> arming as ``StagePipeline`` -> ``ControlChain.step_values`` (= controller update,
  mixer allocate, motor inverse command), giving ``/control/wrench``, ``/motors/thrust``, ``/motors/command``.

``--check`` compares the recomputed rows with the recorded ones column by column (scaled error
``|a - b| / max(1, |a|)``, NaN equal to NaN, as the general path's JSON comparison). ``replay_rows`` returns None
when the log is not such a log (JSON inputs such as motion capture, MAVLink inputs, an estimator or controller
without the bulk entries): the caller then takes the general path.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from quadlink.log.reader import LogContents, LogError, load_rows_many
from quadlink.log.sample_rows import RANGE_ROW_TYPE, sample_row_schema, sensor_samples
from quadlink.log.window import control_rows
from quadlink.samples import Setpoint

INPUTS = ("/sensors/imu", "/sensors/baro", "/sensors/mag", "/sensors/gps", "/sensors/range")
TICKS = ("/estimate/state", "/control/setpoint")
OUTPUTS = ("/estimate/state", "/control/wrench", "/motors/thrust", "/motors/command")
_K_IMU, _K_BARO, _K_MAG, _K_GPS, _K_RANGE, _K_EST, _K_SP = range(7)


def replay_rows(path: str | Path, *, check: bool, tolerance: float, overrides: dict | None, report_cls: Any,
                check_cls: Any, meta_of: Any, pipeline_of: Any) -> Any | None:
    """Replay ``path`` in bulk (module doc) into a ``report_cls`` report; None if the log is not a row log.

    ``meta_of(contents)`` gives the decoded ``quadlink`` metadata, ``pipeline_of(meta, contents, arm)`` the
    ``StagePipeline`` the general path would build (so both run the very same stages)."""
    contents = LogContents()
    try:
        tabs = load_rows_many(path, [*INPUTS, *TICKS, *OUTPUTS[1:]], contents=contents)
    except LogError:
        return None  # one of them is not a row channel (e.g. JSON sensors of a writer-process log)
    topics = {ch.topic for ch in contents.channels.values()}
    sensors = [tp for tp in INPUTS if tp in tabs]
    if any(tp not in tabs for tp in ("/sensors/imu", *TICKS)) \
            or any(tp.startswith("/sensors/") and tp not in INPUTS for tp in topics):
        return None  # no row ticks, or another input (motion capture, JSON)
    if "/sensors/range" in tabs and tabs["/sensors/range"].schema.name != RANGE_ROW_TYPE:
        return None
    meta = meta_of(contents)
    first_wrench = float(tabs["/control/wrench"].log_time_s[0]) if "/control/wrench" in tabs and \
        len(tabs["/control/wrench"].log_time_s) else None
    pipe = pipeline_of(meta, contents, first_wrench)
    est = pipe.estimator
    if not (hasattr(est, "predict_batch") and hasattr(est, "estimate_row")):
        return None
    from quadlink.control import ControlChain
    from quadlink.control._construct import fast_constructor
    from quadlink.estimation._ekf_kernels import XP, XV
    from quadlink.estimation.estimate_row import ROW_EULER, ROW_HEALTHY, ROW_NAMES, ROW_SIZE, ROW_X

    n = pipe.n_rotors
    est_schema = sample_row_schema("/estimate/state", n)
    if tabs["/estimate/state"].schema != est_schema:
        return None  # another estimator's row layout: the general path compares what it can
    chain = ControlChain(pipe.controller, pipe.mixer, pipe.inverse)
    i_pd, i_vd = ROW_X + XP + 2, ROW_X + XV + 2

    # -------------------------------------------------------------- the schedule, in call order
    kinds = {"/sensors/imu": _K_IMU, "/sensors/baro": _K_BARO, "/sensors/mag": _K_MAG, "/sensors/gps": _K_GPS,
             "/sensors/range": _K_RANGE, "/estimate/state": _K_EST, "/control/setpoint": _K_SP}
    seqs, ks, idx = [], [], []
    for tp in (*sensors, *TICKS):
        tab = tabs[tp]
        m = len(tab.sequence)
        seqs.append(tab.sequence)
        ks.append(np.full(m, kinds[tp], dtype=np.int8))
        idx.append(np.arange(m))
    seq = np.concatenate(seqs)
    order = np.argsort(seq, kind="stable")
    kind = np.concatenate(ks)[order]
    local = np.concatenate(idx)[order]
    # runs: a maximal stretch of IMU rows is one batch, every other event one step
    change = np.flatnonzero((kind[1:] != kind[:-1]) | (kind[1:] != _K_IMU)) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(kind)]])
    first, last = local[starts], local[ends - 1] + 1
    if np.any((last - first != ends - starts) & (kind[starts] == _K_IMU)):
        return None  # IMU rows interleaved out of table order: not a quadlink sim log
    events = list(zip(kind[starts].tolist(), first.tolist(), last.tolist(), strict=True))

    imu = tabs["/sensors/imu"].columns
    imu_rows = np.column_stack([imu["time_s"], imu["gyro_frd_rad_s"], imu["accel_frd_m_s2"]])  # [t, g, a]
    objs = {k: sensor_samples(tp, tabs[tp].columns) for tp, k in kinds.items() if tp in sensors and k != _K_IMU}
    sp = tabs["/control/setpoint"]
    spc = sp.columns
    new_sp = fast_constructor(Setpoint)
    sp_vals = np.column_stack([spc["time_s"], spc["pd_m"], spc["roll_rad"], spc["pitch_rad"], spc["yaw_rad"]]).tolist()
    sp_pos, sp_vel = list(spc["pos_ned_m"]), list(spc["vel_ned_m_s"])
    sp_t = sp.log_time_s.tolist()
    n_est, n_sp = len(tabs["/estimate/state"].sequence), len(sp_t)
    est_out = np.empty((n_est, ROW_SIZE))
    scratch = np.empty(ROW_SIZE)
    eul = slice(ROW_EULER, ROW_EULER + 6)

    def run(evs: list, est: Any, chain: Any, est_views: list, ctrl: list, ctrl_t: list, armed_at: np.ndarray) -> None:
        """Feed the events ``evs`` through ``est`` and ``chain`` (``StagePipeline.feed``'s schedule)."""
        armed = False
        arm_t = pipe.arm_time_s
        current: np.ndarray | None = None  # the estimate row since the last input (estimate() is a pure read)
        predict_batch, process, estimate_row, step = est.predict_batch, est.process, est.estimate_row, chain.step_values
        for k, i0, i1 in evs:
            if k == _K_IMU:
                predict_batch(imu_rows[i0:i1])
                current = None
            elif k == _K_EST:
                current = estimate_row(est_views[i0])
            elif k == _K_SP:
                row = current if current is not None else estimate_row(scratch)
                current = row
                healthy = row.item(ROW_HEALTHY) != 0.0
                if not armed and sp_t[i0] >= arm_t - 1e-12 and healthy:
                    armed = True
                    chain.reset()
                if armed:
                    tj, pd, roll, pitch, yaw = sp_vals[i0]
                    phi, theta, psi, p, q, r = row[eul].tolist()
                    ctrl.append(step(phi, theta, psi, p, q, r, row.item(i_pd), row.item(i_vd), healthy,
                                     new_sp(tj, pd, roll, pitch, yaw, sp_pos[i0], sp_vel[i0])))
                    ctrl_t.append(row.item(0))  # ROW_TIME: the three stages stamp their samples with it
                    armed_at[i0] = True
            else:
                process(objs[k][i0])
                current = None

    # warm-up on a throwaway copy of the stages (the numba kernels of every path load on their first call, ~0.3 s
    # once per process), so the timed loop measures the replay: the events up to 1 s after arming
    t_warm = (pipe.arm_time_s if math.isfinite(pipe.arm_time_s) else 0.0) + 1.0
    n_warm = next((m for m, (k, i0, _i1) in enumerate(events) if k == _K_SP and sp_t[i0] > t_warm), len(events))
    w = pipeline_of(meta, contents, first_wrench)
    run(events[:n_warm], w.estimator, ControlChain(w.controller, w.mixer, w.inverse), list(np.empty((n_est, ROW_SIZE))),
        [], [], np.zeros(n_sp, dtype=bool))
    ctrl: list[np.ndarray] = []  # control-chain rows of the armed setpoints
    ctrl_t: list[float] = []  # their estimates' time stamps
    armed_at = np.zeros(n_sp, dtype=bool)
    wall0 = time.perf_counter()
    run(events, est, chain, list(est_out), ctrl, ctrl_t, armed_at)
    wall = time.perf_counter() - wall0
    # the outputs as rows of their topics (idle commands before arming, stamped with the setpoint's time)
    out = np.array(ctrl) if ctrl else np.zeros((0, chain.row_size))
    w_out, thr_out, cmd_out = control_rows(out, np.array(ctrl_t), armed_at, spc["time_s"], np.full(n, pipe.idle_us),
                                           chain.row_layout())

    rep = report_cls(str(path), True, check, tolerance)
    rep.input_source = "/sensors/* (rows)"
    for tp in sensors:
        rep.inputs[tp] = len(tabs[tp].sequence)
    rep.inputs["/estimate/state"] = n_est
    rep.inputs["/control/setpoint"] = n_sp
    t_all = np.concatenate([tabs[tp].log_time_s for tp in tabs])
    rep.log_duration_s = float(t_all.max() - t_all.min()) if len(t_all) else 0.0
    rep.wall_s = wall
    if not check:
        return rep
    est_t = tabs["/estimate/state"].log_time_s
    sp_ta = np.asarray(sp_t)
    replayed = {"/estimate/state": (est_t, est_out, list(ROW_NAMES)),
                "/control/wrench": (sp_ta[armed_at], w_out, _names(sample_row_schema("/control/wrench", n))),
                "/motors/thrust": (sp_ta[armed_at], thr_out, _names(sample_row_schema("/motors/thrust", n))),
                "/motors/command": (sp_ta, cmd_out, _names(sample_row_schema("/motors/command", n)))}
    for tp, (t_rep, v_rep, names) in replayed.items():
        tab = tabs.get(tp)
        if tab is None:
            t_rec, v_rec = np.zeros(0), np.zeros((0, v_rep.shape[1]))
        else:
            t_rec, v_rec = tab.log_time_s, tab.schema.to_rows(tab.columns)
        c = check_cls(recorded=len(t_rec), replayed=len(t_rep))
        if not c.recorded and not c.replayed:
            continue
        _compare(c, t_rec, v_rec, t_rep, v_rep, names, tolerance)
        rep.topics[tp] = c
        if c.first_divergence_s is not None or c.missing or c.extra:
            rep.ok = False
    return rep


def _names(schema: Any) -> list[str]:
    out = []
    for f, _t, c in schema.fields:
        out += [f] if c == 1 else [f"{f}[{i}]" for i in range(c)]
    return out


def _compare(c: Any, t_rec: np.ndarray, v_rec: np.ndarray, t_rep: np.ndarray, v_rep: np.ndarray, names: list[str],
             tol: float) -> None:
    """Fill ``TopicCheck`` ``c``: messages matched by log time [ns] (in order within one time), scaled errors."""
    k_rec, k_rep = np.rint(t_rec * 1e9).astype(np.int64), np.rint(t_rep * 1e9).astype(np.int64)
    if len(k_rec) == len(k_rep) and np.array_equal(k_rec, k_rep):
        a, b, tk = v_rec, v_rep, k_rec
    else:  # counts differ somewhere: match the common (time, n-th at that time) keys, count the rest
        def keyed(k):
            occ = np.zeros(len(k), dtype=np.int64)
            if len(k):
                first = np.r_[0, np.flatnonzero(np.diff(k)) + 1]
                occ = np.arange(len(k)) - np.repeat(first, np.diff(np.r_[first, len(k)]))
            return k * 64 + np.minimum(occ, 63)
        ka, kb = keyed(k_rec), keyed(k_rep)
        common, ia, ib = np.intersect1d(ka, kb, assume_unique=True, return_indices=True)
        c.missing, c.extra = len(ka) - len(common), len(kb) - len(common)
        odd = np.setxor1d(ka, kb)
        if len(odd):
            c.first_divergence_s, c.first_divergence_field = float(odd.min() // 64) * 1e-9, "(message count)"
        a, b, tk = v_rec[ia], v_rep[ib], common // 64
    c.compared = len(tk)
    if not len(tk):
        return
    nan_a, nan_b = np.isnan(a), np.isnan(b)
    with np.errstate(invalid="ignore"):
        err = np.abs(a - b) / np.maximum(1.0, np.abs(a))
    err = np.where(nan_a & nan_b, 0.0, np.where(nan_a | nan_b, math.inf, err))
    err = np.where(np.isnan(err), math.inf, err)  # inf - inf
    per_msg = err.max(axis=1)
    i = int(np.argmax(per_msg))
    if per_msg[i] > 0:
        col = int(np.argmax(err[i]))
        c.max_error, c.max_error_field, c.max_error_time_s = float(per_msg[i]), names[col], float(tk[i]) * 1e-9
    bad = np.flatnonzero(per_msg > tol)
    if len(bad):
        j = int(bad[0])
        t_bad = float(tk[j]) * 1e-9
        if c.first_divergence_s is None or t_bad < c.first_divergence_s:
            c.first_divergence_s = t_bad
            c.first_divergence_field = names[int(np.argmax(err[j] > tol))]
