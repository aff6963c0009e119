"""Excitation plans for a thrust stand: staircase up-and-down, random steps with random holds, PRBS around
an operating point, or a mix (staircase then random steps). Every plan starts with a rest at ``pwm_min``
(the load-cell tare), a slow sweep up through the lowest 30 % of the range and back (it crosses the spin
threshold slowly, which locates it), and ends with a slow ramp to ``pwm_min``. A plan never leaves
[pwm_min, pwm_max] and no two consecutive rows differ by more than ``max_step`` µs (checked, not
assumed). Rows are a zero-order-hold sequence at ``rate_hz``; seeded."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

KINDS = ("staircase", "random", "prbs", "mixed")


class PlanError(ValueError):
    """A plan that cannot be made within the given limits."""


@dataclass(frozen=True)
class PlanSpec:
    kind: str = "mixed"
    pwm_min: float = 1000.0
    pwm_max: float = 1700.0
    max_step: float = 700.0
    levels: int = 8
    hold_s: float = 1.5
    hold_min_s: float = 0.4
    hold_max_s: float = 1.5
    n_random: int = 40
    prbs_center: float | None = None
    prbs_amplitude: float = 100.0
    prbs_bit_s: float = 0.1
    prbs_bits: int = 127
    ramp_s: float = 2.0
    rest_s: float = 2.0  # hold at pwm_min at the start: the load-cell tare
    rate_hz: float = 50.0
    seed: int = 0


def _hold(seq: list[tuple[float, float]], value: float, duration: float) -> None:
    seq.append((value, duration))


def make_plan(spec: PlanSpec) -> tuple[np.ndarray, np.ndarray]:
    """(time_s, pwm_us) rows of the plan described by ``spec``."""
    if spec.kind not in KINDS:
        raise PlanError(f"unknown plan kind {spec.kind!r} (use {', '.join(KINDS)})")
    lo, hi, ms = float(spec.pwm_min), float(spec.pwm_max), float(spec.max_step)
    if not lo < hi:
        raise PlanError("--pwm-min must be below --pwm-max")
    if ms <= 0:
        raise PlanError("--max-step must be > 0")
    rng = np.random.default_rng(spec.seed)
    segs: list[tuple[float, float]] = []  # (level, hold)
    start_level = lo
    if spec.kind in ("staircase", "mixed"):
        n = max(int(spec.levels), 2)
        n = max(n, int(np.ceil((hi - lo) / ms)) + 1)
        up = np.linspace(lo, hi, n)
        for v in np.r_[up, up[-2::-1]]:
            _hold(segs, float(v), spec.hold_s)
    if spec.kind in ("random", "mixed"):
        cur = segs[-1][0] if segs else lo
        for _ in range(int(spec.n_random)):
            nxt = float(np.clip(rng.uniform(lo, hi), cur - ms, cur + ms))
            _hold(segs, nxt, float(rng.uniform(spec.hold_min_s, spec.hold_max_s)))
            cur = nxt
    if spec.kind == "prbs":
        c = spec.prbs_center if spec.prbs_center is not None else 0.5 * (lo + hi)
        amp = min(spec.prbs_amplitude, 0.5 * ms)
        if c - amp < lo or c + amp > hi:
            raise PlanError(f"PRBS {c:.0f} ± {amp:.0f} µs leaves [{lo:.0f}, {hi:.0f}]")
        # maximal-length 7-bit LFSR (x^7 + x^6 + 1)
        reg = int(rng.integers(1, 127))
        bits = []
        for _ in range(int(spec.prbs_bits)):
            b = ((reg >> 6) ^ (reg >> 5)) & 1
            reg = ((reg << 1) | b) & 0x7F
            bits.append(b)
        _hold(segs, c, 2.0)
        for b in bits:
            _hold(segs, c + amp if b else c - amp, spec.prbs_bit_s)
        _hold(segs, c, 2.0)
        start_level = c
    dt = 1.0 / spec.rate_hz
    rows: list[float] = []
    # slow ramps at both ends: pwm_min up to 30 % of the range and down to the first level (this sweep
    # crosses the spin threshold slowly, which locates it), and from the last level back to pwm_min
    first, last = (segs[0][0] if segs else start_level), (segs[-1][0] if segs else start_level)
    n_ramp = max(int(round(spec.ramp_s * spec.rate_hz)), 1)
    sweep = max(lo + 0.3 * (hi - lo), first)
    rows += [lo] * max(int(round(spec.rest_s * spec.rate_hz)), 1)
    rows += list(np.linspace(lo, sweep, n_ramp + 1)) + list(np.linspace(sweep, first, n_ramp + 1))[1:]
    for v, h in segs:
        rows += [v] * max(int(round(h * spec.rate_hz)), 1)
    rows += list(np.linspace(last, lo, n_ramp + 1))
    rows += [lo] * max(int(round(0.5 * spec.rate_hz)), 1)
    u = np.asarray(rows, dtype=float)
    t = np.round(dt * np.arange(u.size), 6)
    check_plan(t, u, lo, hi, ms)
    return t, u


def check_plan(t: np.ndarray, u: np.ndarray, lo: float, hi: float, max_step: float) -> None:
    """Raise PlanError if the plan leaves the limits, steps too far, or time does not increase."""
    if t.size < 2 or np.any(np.diff(t) <= 0):
        raise PlanError("plan time must increase")
    if np.any(u < lo - 1e-6) or np.any(u > hi + 1e-6):
        raise PlanError(f"plan leaves [{lo:.0f}, {hi:.0f}] µs")
    if np.any(np.abs(np.diff(u)) > max_step + 0.05 + 1e-9):
        raise PlanError(f"plan has a step larger than {max_step:.0f} µs")


def write_plan(path: str | Path, t: np.ndarray, u: np.ndarray) -> None:
    with open(path, "w") as fh:
        fh.write("time_s,pwm_us\n")
        for a, b in zip(t, u, strict=True):
            fh.write(f"{a:.6f},{b:.3f}\n")


def read_plan(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(time_s, pwm_us) of a plan CSV; PlanError naming the column on bad content."""
    p = Path(path)
    try:
        lines = [ln for ln in p.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    except OSError as exc:
        raise PlanError(f"{p}: cannot read: {exc.strerror}") from None
    if not lines or [h.strip() for h in lines[0].split(",")][:2] != ["time_s", "pwm_us"]:
        raise PlanError(f"{p.name}: expected a 'time_s,pwm_us' header")
    t, u = [], []
    for i, ln in enumerate(lines[1:], start=2):
        parts = ln.split(",")
        try:
            t.append(float(parts[0]))
            u.append(float(parts[1]))
        except (ValueError, IndexError):
            raise PlanError(f"{p.name}: line {i}: column 'time_s'/'pwm_us' not a number") from None
    t, u = np.array(t), np.array(u)
    if t.size < 2 or not np.all(np.isfinite(t)) or not np.all(np.isfinite(u)) or np.any(np.diff(t) <= 0):
        raise PlanError(f"{p.name}: column 'time_s' must increase and 'pwm_us' be finite")
    return t, u
