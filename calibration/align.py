"""Align an externally recorded stand log (its own clock) to a command log (``/thrust_stand/command`` of a
``thrust-stand run`` MCAP) by cross-correlating the command's steps with the thrust's steps.

Both are put on one uniform grid, differenced (steps become spikes), and the lag of the correlation
peak, refined to a fraction of a grid step by a parabola through the peak, gives the clock offset
``o``: stand time t corresponds to command-log time t + o. The motor's own latency moves the peak, so
after alignment the thrust onset sits on the command step: a dead time identified afterwards is only
what remains of it (small), not the stand's full latency.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.signal import correlate, correlation_lags

from calibration.readers import RecordError, ThrustRecord
from calibration.readers.mcap_log import read_command_log
from calibration.simulate import plan_command_at


def estimate_offset(stand_t: np.ndarray, thrust: np.ndarray, cmd_t: np.ndarray, cmd_us: np.ndarray,
                    grid_s: float | None = None) -> float:
    """Clock offset o [s] with command-log time = stand time + o."""
    ok = np.isfinite(thrust)
    st, th = stand_t[ok], thrust[ok]
    if st.size < 10 or cmd_t.size < 2:
        raise RecordError("too few samples to align")
    h = grid_s or max(float(np.median(np.diff(st))), 1e-3)
    gs = np.arange(st[0], st[-1], h)
    x = np.diff(np.interp(gs, st, th))
    gl = np.arange(cmd_t[0], cmd_t[-1] + 1.0, h)
    y = np.diff(plan_command_at(cmd_t, cmd_us, gl))
    if not np.any(y) or np.std(x) == 0:
        raise RecordError("command log without steps or constant thrust: cannot align")
    c = correlate(x - x.mean(), y - y.mean(), mode="full", method="fft")
    lags = correlation_lags(x.size, y.size, mode="full")
    i = int(np.argmax(c))
    frac = 0.0
    if 0 < i < c.size - 1:
        den = c[i - 1] - 2 * c[i] + c[i + 1]
        if den < 0:
            frac = 0.5 * (c[i - 1] - c[i + 1]) / den
    m = lags[i] + frac
    return float(gl[0] - gs[0] - m * h)


def align_record(rec: ThrustRecord, command_log: str | Path) -> tuple[ThrustRecord, float]:
    """The stand record on the command log's clock, with the logged commands (µs) as its command column."""
    cmd_t, cmd_us = read_command_log(command_log)
    o = estimate_offset(rec.time_s, rec.thrust_n, cmd_t, cmd_us)
    t = rec.time_s + o
    keep = (t >= cmd_t[0]) & (t <= cmd_t[-1] + 1.0)
    if keep.sum() < 10:
        raise RecordError(f"{Path(command_log).name}: the aligned stand log does not overlap the command log")
    cmd = plan_command_at(cmd_t, cmd_us, t[keep])
    out = replace(rec, time_s=t[keep], cmd=cmd, thrust_n=rec.thrust_n[keep], input_unit="us",
                  torque_nm=None if rec.torque_nm is None else rec.torque_nm[keep],
                  columns={**rec.columns, "cmd": f"{Path(command_log).name}:/thrust_stand/command.cmd_us"},
                  notes=list(rec.notes))
    return out, o
