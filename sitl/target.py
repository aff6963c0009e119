"""Ground robot the quadrotor tracks (Beard §7.6), driving on the flat ground (pd = 0).

Motion model (Beard §7.6)::

    ṁ_n = V_t cos ψ_t,   ṁ_e = V_t sin ψ_t,   V̇_t = u_1,   ψ̇_t = u_2,

integrated with classical RK4 in substeps of at most ``max_step_s`` that end exactly on every input
change of a schedule (so piecewise-constant inputs are integrated without a switching error). Inputs are
a callable ``u(t) -> (u_1, u_2)`` or a schedule of ``(t, u_1, u_2)`` rows, each holding until the next.
The inertial acceleration, for feed-forward, is m̈ = u_1 (cos ψ_t, sin ψ_t) + V_t u_2 (-sin ψ_t, cos ψ_t).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

Inputs = Callable[[float], tuple[float, float]] | Sequence[tuple[float, float, float]]


@dataclass(frozen=True, slots=True)
class TargetState:
    """Target at ``time_s``: NED position (pd = 0), speed, heading, inputs and inertial velocity/acceleration."""

    time_s: float
    pos_ned_m: np.ndarray
    speed_m_s: float
    heading_rad: float
    u1_m_s2: float
    u2_rad_s: float
    vel_ned_m_s: np.ndarray
    accel_ned_m_s2: np.ndarray
    size_m: float


def _deriv(s: np.ndarray, u1: float, u2: float) -> np.ndarray:
    return np.array([s[2] * math.cos(s[3]), s[2] * math.sin(s[3]), u1, u2])


class GroundTarget:
    """The robot of Beard §7.6; ``advance_to(t)``, ``state()``; ``size_m`` is what the camera sees."""

    def __init__(self, inputs: Inputs | None = None, *, pos_ne_m: tuple[float, float] = (0.0, 0.0),
                 speed_m_s: float = 0.0, heading_rad: float = 0.0, size_m: float = 0.5,
                 max_step_s: float = 0.01, max_speed_m_s: float = 10.0) -> None:
        if not (size_m > 0 and math.isfinite(size_m)):
            raise ValueError(f"size_m must be positive, got {size_m}")
        if not (max_step_s > 0):
            raise ValueError(f"max_step_s must be positive, got {max_step_s}")
        self.size_m = float(size_m)
        self.max_step_s = float(max_step_s)
        self.max_speed_m_s = float(max_speed_m_s)
        self._fn: Callable[[float], tuple[float, float]] | None = None
        self._sched_t: list[float] = []
        self._sched_u: list[tuple[float, float]] = []
        if inputs is None:
            inputs = [(0.0, 0.0, 0.0)]
        if callable(inputs):
            self._fn = inputs
        else:
            rows = sorted((float(t), float(a), float(b)) for t, a, b in inputs)
            if not rows:
                raise ValueError("the input schedule is empty")
            for t, a, b in rows:
                if not all(math.isfinite(v) for v in (t, a, b)):
                    raise ValueError(f"non-finite input schedule row {(t, a, b)}")
            self._sched_t = [r[0] for r in rows]
            self._sched_u = [(r[1], r[2]) for r in rows]
        self.time_s = 0.0
        self._s = np.array([float(pos_ne_m[0]), float(pos_ne_m[1]), float(speed_m_s), float(heading_rad)])

    def inputs_at(self, t_s: float) -> tuple[float, float]:
        """(u_1, u_2) at ``t_s`` (schedule: the last row with t <= t_s; zero before the first)."""
        if self._fn is not None:
            u1, u2 = self._fn(t_s)
            return float(u1), float(u2)
        i = bisect.bisect_right(self._sched_t, t_s + 1e-12) - 1
        return self._sched_u[i] if i >= 0 else (0.0, 0.0)

    def _next_switch(self, t_s: float) -> float:
        if self._fn is not None:
            return math.inf
        i = bisect.bisect_right(self._sched_t, t_s + 1e-12)
        return self._sched_t[i] if i < len(self._sched_t) else math.inf

    def advance_to(self, t_s: float) -> None:
        """Integrate (RK4) to ``t_s``; the speed is kept in [0, max_speed]."""
        while self.time_s < t_s - 1e-12:
            t = self.time_s
            h = min(self.max_step_s, t_s - t, self._next_switch(t) - t)
            if self._fn is None:
                u1, u2 = self.inputs_at(t)
                ua = ub = uc = (u1, u2)
            else:
                ua, ub, uc = self.inputs_at(t), self.inputs_at(t + 0.5 * h), self.inputs_at(t + h)
            s = self._s
            k1 = _deriv(s, *ua)
            k2 = _deriv(s + 0.5 * h * k1, *ub)
            k3 = _deriv(s + 0.5 * h * k2, *ub)
            k4 = _deriv(s + h * k3, *uc)
            self._s = s + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            self._s[2] = min(max(self._s[2], 0.0), self.max_speed_m_s)
            self.time_s = t + h

    def state(self) -> TargetState:
        """The current state, with the inputs in force and the inertial velocity and acceleration."""
        n, e, v, psi = (float(x) for x in self._s)
        u1, u2 = self.inputs_at(self.time_s)
        if (v <= 0.0 and u1 < 0.0) or (v >= self.max_speed_m_s and u1 > 0.0):
            u1 = 0.0
        c, s = math.cos(psi), math.sin(psi)
        return TargetState(
            time_s=self.time_s,
            pos_ned_m=np.array([n, e, 0.0]),
            speed_m_s=v,
            heading_rad=psi,
            u1_m_s2=u1,
            u2_rad_s=u2,
            vel_ned_m_s=np.array([v * c, v * s, 0.0]),
            accel_ned_m_s2=np.array([u1 * c - v * u2 * s, u1 * s + v * u2 * c, 0.0]),
            size_m=self.size_m,
        )


def curve(start_s: float = 6.0, speed_m_s: float = 1.0, accel_time_s: float = 2.0, turn_rate_rad_s: float = 0.25,
          straight_s: float = 2.0, reverse_every_s: float | None = None, n_reversals: int = 0,
          size_m: float = 0.5) -> GroundTarget:
    """"Drive a curve at 1 m/s": still until ``start_s``, accelerate to ``speed_m_s`` in ``accel_time_s``,
    go straight ``straight_s``, then turn at ``turn_rate_rad_s`` (reversing the turn every
    ``reverse_every_s`` seconds, ``n_reversals`` times: an S-curve)."""
    t_acc_end = start_s + accel_time_s
    t_turn = t_acc_end + straight_s
    rows = [(0.0, 0.0, 0.0), (start_s, speed_m_s / accel_time_s, 0.0), (t_acc_end, 0.0, 0.0),
            (t_turn, 0.0, turn_rate_rad_s)]
    if reverse_every_s is not None:
        sign = 1.0
        for k in range(1, n_reversals + 1):
            sign = -sign
            rows.append((t_turn + k * reverse_every_s, 0.0, sign * turn_rate_rad_s))
    return GroundTarget(rows, size_m=size_m)
