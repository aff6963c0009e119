"""Plain CSV: ``time_s, pwm_us, thrust_n[, torque_nm]`` (header required, ``#`` comment lines allowed).

The unit is the column-name suffix, converted at this edge: command ``pwm_us``/``cmd_us`` (µs),
``dshot``, ``throttle_pct``/``percent``; thrust ``thrust_n``, ``thrust_gf``/``thrust_g``, ``thrust_kgf``,
``thrust_lbf``; torque ``torque_nm``.
"""

from __future__ import annotations

from pathlib import Path

from calibration.readers import RecordError, ThrustRecord, finalize_record
from calibration.readers._csv import numeric_column, parse_rows, read_lines
from calibration.units import FORCE_UNITS

_CMD_COLUMNS = {"pwm_us": "us", "cmd_us": "us", "esc_us": "us", "dshot": "dshot", "cmd_dshot": "dshot",
                "throttle_pct": "percent", "percent": "percent", "cmd_pct": "percent"}


def read_plain(path: str | Path, input_unit: str | None = None, require_command: bool = True) -> ThrustRecord:
    """Read a plain ``time_s, pwm_us, thrust_n[, torque_nm]`` CSV."""
    src, name = str(path), Path(path).name
    lines = read_lines(path)
    idx = [i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not idx:
        raise RecordError(f"{name}: no header line")
    header = [h.strip().lower() for h in parse_rows([lines[idx[0]]])[0]]
    rows = parse_rows([lines[i] for i in idx[1:]])
    if not rows:
        raise RecordError(f"{name}: header but no data rows")
    first = idx[1] + 1 if len(idx) > 1 else 2
    if "time_s" not in header:
        raise RecordError(f"{name}: no 'time_s' column")
    cmd_col = next((h for h in header if h in _CMD_COLUMNS), None)
    thrust_col = next((h for h in header if h.startswith("thrust_")), None)
    if thrust_col is None:
        raise RecordError(f"{name}: no thrust column (expected 'thrust_n')")
    unit_key = thrust_col.split("_", 1)[1]
    if unit_key not in FORCE_UNITS:
        raise RecordError(f"{name}: column '{thrust_col}': unknown thrust unit '{unit_key}' (use thrust_n)")
    t = numeric_column(rows, header.index("time_s"), "time_s", src, first)
    thrust = numeric_column(rows, header.index(thrust_col), thrust_col, src, first) * FORCE_UNITS[unit_key]
    torque = None
    if "torque_nm" in header:
        torque = numeric_column(rows, header.index("torque_nm"), "torque_nm", src, first)
    cmd, unit = None, input_unit or "us"
    columns = {"time": "time_s", "thrust": thrust_col, "torque": "torque_nm"}
    if cmd_col is not None:
        cmd = numeric_column(rows, header.index(cmd_col), cmd_col, src, first)
        unit = input_unit or _CMD_COLUMNS[cmd_col]
        columns["cmd"] = cmd_col
    elif require_command:
        raise RecordError(f"{name}: no ESC command column (expected 'pwm_us')")
    return finalize_record(src, t, cmd, thrust, torque, unit, columns, "plain", require_command=require_command)
