"""Thrust-stand log readers: one module per format, all returning a :class:`ThrustRecord`.

Formats: ``tyto`` (Tyto Robotics / RCbenchmark CSV export), ``plain`` (``time_s, pwm_us, thrust_n[,
torque_nm]`` CSV), ``mcap`` (quadlink's own thrust-stand MCAP, channel ``/thrust_stand/sample``).
``read_log(path, fmt="auto")`` picks the reader. Units are converted to SI at this edge
(``calibration.units``); the original command unit stays in ``input_unit``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calibration.units import COMMAND_UNITS, command_to_us


class RecordError(ValueError):
    """A log that cannot be interpreted; the message names the file and the column."""


@dataclass(frozen=True)
class AuthorFit:
    """A time-constant fit found in the ``#`` lines of a Tyto export (the authors' own, for comparison)."""

    label: str
    kind: str  # "rise" or "decay"
    time_constant_s: float
    params: tuple[float, ...]
    rejected: bool  # marked "XX" by the authors


@dataclass
class ThrustRecord:
    """A thrust-stand log in SI units. Rows are stand samples; NaN marks "no new sample in this row"."""

    time_s: np.ndarray
    cmd: np.ndarray  # ESC command in input_unit (finite on every row)
    thrust_n: np.ndarray
    input_unit: str
    torque_nm: np.ndarray | None = None
    source: str = "<memory>"
    fmt: str = "memory"
    columns: dict[str, str] = field(default_factory=dict)  # role -> column/field name, for messages
    notes: list[str] = field(default_factory=list)
    author_fits: list[AuthorFit] = field(default_factory=list)
    author_summary: dict[str, float] = field(default_factory=dict)
    meta: dict[str, str] = field(default_factory=dict)

    @property
    def cmd_us(self) -> np.ndarray:
        return command_to_us(self.cmd, self.input_unit)

    def col(self, role: str) -> str:
        return self.columns.get(role, role)

    def __len__(self) -> int:
        return int(self.time_s.size)


def finalize_record(
    source: str,
    time_s: np.ndarray,
    cmd: np.ndarray | None,
    thrust_n: np.ndarray,
    torque_nm: np.ndarray | None,
    input_unit: str,
    columns: dict[str, str],
    fmt: str,
    require_command: bool = True,
    **kw,
) -> ThrustRecord:
    """Common checks and cleaning: finite times, command gaps filled inside the record (ZOH) and
    rows before the first / after the last command value dropped (the stand sent nothing there)."""
    name = Path(source).name
    t = np.asarray(time_s, dtype=float)
    if t.size == 0:
        raise RecordError(f"{name}: no data rows")
    if not np.all(np.isfinite(t)):
        raise RecordError(f"{name}: column '{columns.get('time', 'time')}' has empty or non-numeric values")
    notes = list(kw.pop("notes", []))
    if cmd is None:
        if require_command:
            raise RecordError(f"{name}: no ESC command column")
        cmd = np.full(t.size, np.nan)
    else:
        cmd = np.asarray(cmd, dtype=float)
        ok = np.isfinite(cmd)
        if require_command:
            if not ok.any():
                raise RecordError(f"{name}: column '{columns.get('cmd', 'cmd')}' has no numeric values")
            first, last = int(np.argmax(ok)), int(ok.size - 1 - np.argmax(ok[::-1]))
            dropped = first + (ok.size - 1 - last)
            if dropped:
                notes.append(f"dropped {dropped} rows without an ESC command before/after the test")
            sl = slice(first, last + 1)
            t, cmd, thrust_n = t[sl], cmd[sl], np.asarray(thrust_n, dtype=float)[sl]
            torque_nm = None if torque_nm is None else np.asarray(torque_nm, dtype=float)[sl]
            ok = np.isfinite(cmd)
            if not ok.all():  # zero-order hold over interior gaps
                idx = np.where(ok, np.arange(ok.size), 0)
                np.maximum.accumulate(idx, out=idx)
                cmd = cmd[idx]
    if input_unit not in COMMAND_UNITS:
        raise RecordError(f"{name}: unknown command unit {input_unit!r}")
    thrust_n = np.asarray(thrust_n, dtype=float)
    if not np.isfinite(thrust_n).any():
        raise RecordError(f"{name}: column '{columns.get('thrust', 'thrust')}' has no numeric values")
    if torque_nm is not None:
        torque_nm = np.asarray(torque_nm, dtype=float)
        if not np.isfinite(torque_nm).any():
            torque_nm = None
            notes.append(f"column '{columns.get('torque', 'torque')}' is empty: no torque")
    return ThrustRecord(
        time_s=t, cmd=cmd, thrust_n=thrust_n, input_unit=input_unit, torque_nm=torque_nm, source=str(source),
        fmt=fmt, columns=columns, notes=notes, **kw,
    )


def detect_format(path: str | Path) -> str:
    """'mcap', 'plain' or 'tyto' from the file's magic bytes / header line."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            head = fh.read(4096)
    except OSError as exc:
        raise RecordError(f"{p}: cannot read: {exc.strerror}") from None
    if head.startswith(b"\x89MCAP"):
        return "mcap"
    if not head.strip():
        raise RecordError(f"{p.name}: empty file")
    text = head.decode("utf-8-sig", errors="replace")
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        cols = [c.strip().lower() for c in s.split(",")]
        if "time_s" in cols:
            return "plain"
        if any(c.startswith("time (") for c in cols):
            return "tyto"
    raise RecordError(
        f"{p.name}: not a recognized thrust-stand log (no 'time_s' or 'Time (s)' column header); "
        "use --format to choose a reader"
    )


def read_log(path: str | Path, fmt: str = "auto", input_unit: str | None = None,
             require_command: bool = True) -> ThrustRecord:
    """Read a thrust-stand log (``fmt``: auto | tyto | plain | mcap)."""
    if fmt == "auto":
        fmt = detect_format(path)
    if fmt == "tyto":
        from calibration.readers.tyto import read_tyto

        return read_tyto(path, input_unit=input_unit, require_command=require_command)
    if fmt == "plain":
        from calibration.readers.plain import read_plain

        return read_plain(path, input_unit=input_unit, require_command=require_command)
    if fmt == "mcap":
        from calibration.readers.mcap_log import read_mcap

        return read_mcap(path)
    raise RecordError(f"unknown format {fmt!r} (use auto, tyto, plain or mcap)")
