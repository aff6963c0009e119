"""Tyto Robotics / RCbenchmark CSV exports (Series 1580/1585/1780 thrust stands).

What real exports look like (see ``../shared/data/thrust``): a UTF-8 byte-order mark, optional lines
before the header (``Control protocol: Standard PWM at 50Hz``), a trailing empty column, empty cells
where a sensor had no new sample in that row, thrust in gf/kgf/N/lbf and torque in N·m (unit in the
header), the ESC command in µs (``ESC signal (µs)``) or, for DShot, as a bare ``ESC signal`` column, and
``#`` lines with the authors' own fits at the end. The command unit comes from the header, then the
protocol line, then (for a bare column) from the values; what cannot be decided is refused with a
message naming the column.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from calibration.readers import AuthorFit, RecordError, ThrustRecord, finalize_record
from calibration.readers._csv import numeric_column, parse_rows, read_lines
from calibration.units import UnitError, command_unit, force_factor, header_unit, torque_factor

_FIT_RE = re.compile(
    r"#\s*(\w+)\s*->\s*Type:\s*exp_(rise|decay)\s*(XX)?\s*Time-Constant:\s*([-+\d.eE]+)\s*Params:\s*\[([^\]]*)\]"
)
_SUMMARY_RE = re.compile(r"#\s*(Tau_c_\w+)\s*:\s*([-+\d.eE]+)")
_CMD_PREFIXES = ("esc signal", "esc", "throttle", "pwm")


def parse_author_fits(comment_lines: list[str]) -> tuple[list[AuthorFit], dict[str, float]]:
    """The authors' first-order fits from ``#`` lines (``# b-> Type: exp_rise  Time-Constant: 0.011 ...``)."""
    fits, summary = [], {}
    for line in comment_lines:
        m = _FIT_RE.search(line)
        if m:
            params = tuple(float(x) for x in m.group(5).split())
            fits.append(AuthorFit(m.group(1), m.group(2), float(m.group(4)), params, m.group(3) == "XX"))
            continue
        m = _SUMMARY_RE.search(line)
        if m:
            try:
                summary[m.group(1)] = float(m.group(2))
            except ValueError:
                continue  # '---' (not computed by the authors)
    return fits, summary


def _infer_command_unit(values: np.ndarray, column: str, protocol: str | None) -> str:
    if protocol:
        p = protocol.lower()
        if "dshot" in p:
            return "dshot"
        if "pwm" in p or "oneshot" in p or "multishot" in p:
            return "us"
    v = values[np.isfinite(values)]
    if v.size == 0:
        raise RecordError(f"column '{column}': no numeric ESC command values")
    lo, hi = float(v.min()), float(v.max())
    integer = bool(np.all(np.abs(v - np.round(v)) < 1e-6))
    if lo >= 700 and hi <= 2300:
        return "us"
    if integer and lo >= 0 and hi <= 2047 and hi > 100:
        return "dshot"
    raise RecordError(
        f"column '{column}': no unit in the header and values {lo:g}..{hi:g} could be percent, DShot or µs; "
        "pass --input-unit us|dshot|percent"
    )


def read_tyto(path: str | Path, input_unit: str | None = None, require_command: bool = True) -> ThrustRecord:
    """Read a Tyto/RCbenchmark CSV export into SI units (see the module docstring)."""
    src = str(path)
    name = Path(path).name
    lines = read_lines(path)
    comments = [ln for ln in lines if ln.lstrip().startswith("#")]
    header_i = None
    protocol = None
    for i, ln in enumerate(lines):
        s = ln.strip()
        if not s or s.startswith("#"):
            continue
        if s.lower().startswith("time (") or ",thrust" in s.lower():
            header_i = i
            break
        if s.lower().startswith("control protocol"):
            protocol = s.split(":", 1)[-1].strip()
    if header_i is None:
        raise RecordError(f"{name}: no header line with a 'Time (s)' column")
    header = [h.strip() for h in parse_rows([lines[header_i]])[0]]
    data_idx = [i for i in range(header_i + 1, len(lines))
                if lines[i].strip() and not lines[i].lstrip().startswith("#")]
    rows = parse_rows([lines[i] for i in data_idx])
    if not rows:
        raise RecordError(f"{name}: header but no data rows")
    first_line = data_idx[0] + 1

    def find(pred) -> int | None:
        for j, h in enumerate(header):
            if pred(h.lower(), h):
                return j
        return None

    it = find(lambda lo, h: lo.startswith("time"))
    if it is None:
        raise RecordError(f"{name}: no 'Time (s)' column")
    tunit = header_unit(header[it]) or "s"
    tscale = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6}.get(tunit.lower())
    if tscale is None:
        raise RecordError(f"{name}: column '{header[it]}': unknown time unit '{tunit}'")

    def is_thrust(lo: str, h: str) -> bool:
        u = header_unit(h)
        return lo.startswith("thrust") and "load cell" not in lo and (u is None or u.lower() != "mv")

    ith = find(is_thrust)
    if ith is None:
        raise RecordError(f"{name}: no thrust column (expected a header like 'Thrust (gf)')")
    thu = header_unit(header[ith])
    if thu is None:
        raise RecordError(f"{name}: column '{header[ith]}': no unit in the header (expected N, kgf, gf or lbf)")
    iq = find(lambda lo, h: lo.startswith("torque"))
    ic = find(lambda lo, h: lo.startswith(_CMD_PREFIXES))
    columns = {"time": header[it], "thrust": header[ith]}
    try:
        f_th = force_factor(thu, header[ith])
        t = numeric_column(rows, it, header[it], src, first_line) * tscale
        thrust = numeric_column(rows, ith, header[ith], src, first_line) * f_th
        torque = None
        if iq is not None:
            columns["torque"] = header[iq]
            qu = header_unit(header[iq])
            if qu is None:
                raise RecordError(f"{name}: column '{header[iq]}': no unit in the header (expected N·m)")
            torque = numeric_column(rows, iq, header[iq], src, first_line) * torque_factor(qu, header[iq])
        cmd = None
        unit = input_unit or "us"
        if ic is not None:
            columns["cmd"] = header[ic]
            cmd = numeric_column(rows, ic, header[ic], src, first_line)
            if input_unit is None:
                cu = header_unit(header[ic])
                unit = command_unit(cu, header[ic]) if cu else _infer_command_unit(cmd, header[ic], protocol)
        elif require_command:
            raise RecordError(f"{name}: no ESC command column (expected a header like 'ESC signal (µs)')")
    except UnitError as exc:
        raise RecordError(f"{name}: {exc}") from None
    except RecordError as exc:
        msg = str(exc)
        raise RecordError(msg if msg.startswith(name) else f"{name}: {msg}") from None
    fits, summary = parse_author_fits(comments)
    notes = []
    if protocol:
        notes.append(f"control protocol: {protocol}")
    return finalize_record(
        src, t, cmd, thrust, torque, unit, columns, "tyto", require_command=require_command,
        author_fits=fits, author_summary=summary, notes=notes,
    )
