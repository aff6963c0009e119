"""Unit conversions at the edge of the identification: every non-SI unit a stand log may carry, in one place.

Inside ``calibration`` thrust is in N, torque in N·m, time in s and the ESC command in µs. A record keeps
its original command unit (``input_unit``) so that the report can give the polynomial in that unit too.

ESC command mappings (stated, not guessed):

- ``us``: PWM pulse width in µs, used as is.
- ``dshot``: DShot value d in 0..2047; 0 is "motor stop" and 1..47 are special commands, so d < 48 maps
  to 1000 µs (idle); d ≥ 48 maps linearly ``µs = 1000 + (d - 48)·1000/1999`` (48 -> 1000 µs, 2047 -> 2000 µs).
- ``percent``: throttle in % of the PWM range, ``µs = 1000 + 10·p``.
"""

from __future__ import annotations

import re

import numpy as np

GRAVITY_M_S2 = 9.80665
LBF_N = 4.4482216152605
OZF_N = LBF_N / 16.0

# force unit -> N per unit
FORCE_UNITS: dict[str, float] = {
    "n": 1.0,
    "kgf": GRAVITY_M_S2,
    "kg": GRAVITY_M_S2,
    "gf": GRAVITY_M_S2 / 1000.0,
    "g": GRAVITY_M_S2 / 1000.0,
    "lbf": LBF_N,
    "lb": LBF_N,
    "ozf": OZF_N,
    "oz": OZF_N,
}

# torque unit -> N·m per unit
TORQUE_UNITS: dict[str, float] = {
    "nm": 1.0,
    "nmm": 1e-3,
    "kgfcm": GRAVITY_M_S2 / 100.0,
    "gfcm": GRAVITY_M_S2 / 1e5,
    "lbfin": LBF_N * 0.0254,
    "lbfft": LBF_N * 0.3048,
    "ozfin": OZF_N * 0.0254,
}

COMMAND_UNITS = ("us", "dshot", "percent")

DSHOT_MIN = 48
DSHOT_MAX = 2047
_DSHOT_SCALE_US = 1000.0 / (DSHOT_MAX - DSHOT_MIN)


class UnitError(ValueError):
    """A unit that cannot be interpreted (the message names the column)."""


def _norm(unit: str) -> str:
    """'N·m' / 'N.m' / 'N m' / 'Nm' -> 'nm'; 'µs' -> 'us'; lower case, no separators."""
    u = unit.strip().lower().replace("µ", "u").replace("μ", "u")
    return re.sub(r"[\s·.*⋅\-_]", "", u)


def header_unit(header: str) -> str | None:
    """The unit in parentheses or brackets at the end of a column header, e.g. ``Thrust (gf)`` -> ``gf``."""
    m = re.search(r"[(\[]([^()\[\]]*)[)\]]\s*$", header.strip())
    return m.group(1).strip() if m else None


def force_factor(unit: str, column: str) -> float:
    """N per unit of a thrust column; raises UnitError naming the column."""
    key = _norm(unit)
    if key not in FORCE_UNITS:
        raise UnitError(f"column '{column}': unknown thrust unit '{unit}' (known: N, kgf, gf, g, lbf, ozf)")
    return FORCE_UNITS[key]


def torque_factor(unit: str, column: str) -> float:
    """N·m per unit of a torque column; raises UnitError naming the column."""
    key = _norm(unit)
    if key not in TORQUE_UNITS:
        raise UnitError(f"column '{column}': unknown torque unit '{unit}' (known: N·m, N·mm, kgf·cm, lbf·in, ozf·in)")
    return TORQUE_UNITS[key]


def command_unit(unit: str, column: str) -> str:
    """Canonical command unit ('us', 'dshot', 'percent') of a header unit string."""
    key = _norm(unit)
    if key in ("us", "usec", "microseconds", "pwm"):
        return "us"
    if key in ("dshot",):
        return "dshot"
    if key in ("%", "percent", "pct"):
        return "percent"
    raise UnitError(f"column '{column}': unknown ESC command unit '{unit}' (known: µs, DShot, %)")


def dshot_to_us(d: np.ndarray | float) -> np.ndarray:
    """DShot value -> equivalent PWM µs (d < 48 is stop/special -> 1000 µs)."""
    d = np.asarray(d, dtype=float)
    return np.where(d < DSHOT_MIN, 1000.0, 1000.0 + (d - DSHOT_MIN) * _DSHOT_SCALE_US)


def us_to_dshot(us: np.ndarray | float) -> np.ndarray:
    """Inverse of ``dshot_to_us`` on the throttle range (1000 µs -> 48)."""
    return DSHOT_MIN + (np.asarray(us, dtype=float) - 1000.0) / _DSHOT_SCALE_US


def command_to_us(cmd: np.ndarray | float, unit: str) -> np.ndarray:
    """ESC command in ``unit`` -> µs."""
    c = np.asarray(cmd, dtype=float)
    if unit == "us":
        return c.copy()
    if unit == "dshot":
        return dshot_to_us(c)
    if unit == "percent":
        return 1000.0 + 10.0 * c
    raise UnitError(f"unknown command unit {unit!r} (use one of {COMMAND_UNITS})")


def affine_to_us(unit: str) -> tuple[float, float]:
    """(a, b) with µs = a·v + b on the throttle range of ``unit`` (DShot: for d ≥ 48)."""
    if unit == "us":
        return 1.0, 0.0
    if unit == "dshot":
        return _DSHOT_SCALE_US, 1000.0 - DSHOT_MIN * _DSHOT_SCALE_US
    if unit == "percent":
        return 10.0, 1000.0
    raise UnitError(f"unknown command unit {unit!r} (use one of {COMMAND_UNITS})")


def us_to_command(us: np.ndarray | float, unit: str) -> np.ndarray:
    """µs -> ESC command in ``unit`` (throttle range)."""
    a, b = affine_to_us(unit)
    return (np.asarray(us, dtype=float) - b) / a
