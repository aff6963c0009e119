"""The ESC + motor + propeller unit as the Hammerstein model of seed 000 §1.3.

Static nonlinearity (ESC command u in µs -> "virtual input" ũ)::

    ũ = p3·u³ + p2·u² + p1·u + p0

followed by first-order linear dynamics identified at the sample time Ts::

    F = b0 / (a0 - a1·z⁻¹) · ũ        (a0·F[k] = a1·F[k-1] + b0·ũ[k])

with static gain K = b0/(a0 - a1) (seed 000, after Ê⁻¹) and the equivalent continuous time
constant τ = -Ts / ln(a1/a0). The yaw reaction torque is M = γ·F (seed 000).

Normalisation used throughout quadlink: a0 = 1 and K = 1, so the polynomial *is* the steady-state
thrust [N] over the command range, and ``b0 = 1 - a1``.

Gap in the seed, and our choice: the seed's difference equation has direct feed-through (F[k] depends
on ũ[k]), which is not the sampled response of any continuous first-order lag; the sampled (ZOH)
response of τ·Ḟ = K·ũ - F has F[k] depend on ũ[k-1]. The plant therefore simulates the continuous
lag exactly at any physics rate (F += (1 - e^{-dt/τ})·(K·ũ - F)), and the one-sample difference is
absorbed into the separately identified dead time. Thrust is never negative and is zero below the
spin threshold. Extensions beyond the seed (reported separately by the identification): a slower
spin-down time constant and a dead time.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np


class MotorModelError(ValueError):
    """A motor model that cannot be used (named parameter, reason)."""


@dataclass(frozen=True)
class MotorModel:
    """Hammerstein ESC+motor model (seed 000 §1.3), normalized a0 = 1, K = 1 unless given otherwise.

    ``poly`` is ``[p3, p2, p1, p0]`` (highest power first) with u in µs and ũ in N.
    """

    poly: tuple[float, float, float, float]
    a1: float
    b0: float
    sample_time_s: float
    a0: float = 1.0
    pwm_min_us: float = 1000.0
    pwm_max_us: float = 2000.0
    spin_threshold_us: float = 1000.0
    gamma_m: float = 0.0
    time_constant_down_s: float | None = None
    dead_time_s: float = 0.0
    _table: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False, compare=False)

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_continuous(
        cls,
        poly: tuple[float, float, float, float],
        time_constant_s: float,
        sample_time_s: float,
        static_gain: float = 1.0,
        **kwargs: float | None,
    ) -> MotorModel:
        """Discretize τ·Ḟ = K·ũ - F at Ts: a0 = 1, a1 = e^{-Ts/τ}, b0 = K·(1 - a1)."""
        if time_constant_s <= 0 or sample_time_s <= 0:
            raise MotorModelError("time_constant_s and sample_time_s must be > 0")
        a1 = math.exp(-sample_time_s / time_constant_s)
        return cls(poly=tuple(float(p) for p in poly), a1=a1, b0=static_gain * (1.0 - a1),
                   sample_time_s=sample_time_s, **kwargs)  # type: ignore[arg-type]

    @classmethod
    def from_dict(cls, d: dict) -> MotorModel:
        """Build from the ``[motor]`` table of an airframe or ``motor.toml`` (keys as the fields)."""
        d = dict(d)
        if "time_constant_s" in d:
            tau = float(d.pop("time_constant_s"))
            ts = float(d.pop("sample_time_s", 0.01))
            gain = float(d.pop("static_gain", 1.0))
            return cls.from_continuous(tuple(d.pop("poly")), tau, ts, gain, **d)
        d["poly"] = tuple(float(p) for p in d["poly"])
        return cls(**d)

    def to_dict(self) -> dict:
        """The fields as plain Python values (for TOML/JSON export)."""
        d = asdict(self)
        d.pop("_table", None)
        d["poly"] = list(self.poly)
        if d["time_constant_down_s"] is None:
            d.pop("time_constant_down_s")
        return d

    # ----------------------------------------------------------------- derived constants
    @property
    def static_gain(self) -> float:
        """K = b0 / (a0 - a1) (seed 000)."""
        return self.b0 / (self.a0 - self.a1)

    @property
    def time_constant_s(self) -> float:
        """Continuous spin-up time constant τ = -Ts / ln(a1/a0)."""
        return -self.sample_time_s / math.log(self.a1 / self.a0)

    @property
    def time_constant_down_effective_s(self) -> float:
        """Spin-down time constant (equals τ when no separate one was identified)."""
        return self.time_constant_down_s if self.time_constant_down_s else self.time_constant_s

    @property
    def max_thrust_n(self) -> float:
        """Steady-state thrust at ``pwm_max_us`` [N]."""
        return float(self.static_thrust_n(self.pwm_max_us))

    def alpha(self, dt_s: float, down: bool = False) -> float:
        """Exact per-step blending factor 1 - e^{-dt/τ} of the first-order lag at step ``dt_s``."""
        tau = self.time_constant_down_effective_s if down else self.time_constant_s
        return 1.0 - math.exp(-dt_s / tau)

    # ----------------------------------------------------------------- static curve and inverse
    def virtual_input(self, cmd_us: np.ndarray | float) -> np.ndarray:
        """ũ = p3·u³ + p2·u² + p1·u + p0 on the clamped command (no threshold, may be < 0)."""
        u = np.clip(np.asarray(cmd_us, dtype=float), self.pwm_min_us, self.pwm_max_us)
        p3, p2, p1, p0 = self.poly
        return ((p3 * u + p2) * u + p1) * u + p0

    def static_thrust_n(self, cmd_us: np.ndarray | float) -> np.ndarray:
        """Steady-state thrust K·ũ(u) [N]: clamped to [pwm_min, pwm_max], ≥ 0, zero below threshold."""
        u = np.asarray(cmd_us, dtype=float)
        f = self.static_gain * self.virtual_input(u)
        f = np.where(np.clip(u, self.pwm_min_us, self.pwm_max_us) < self.spin_threshold_us, 0.0, f)
        return np.maximum(f, 0.0)

    def _inverse_table(self) -> tuple[np.ndarray, np.ndarray]:
        if self._table is None:
            u = np.linspace(self.spin_threshold_us, self.pwm_max_us, 4001)
            f = np.maximum.accumulate(self.static_thrust_n(u))
            object.__setattr__(self, "_table", (f, u))
        return self._table  # type: ignore[return-value]

    def inverse_us(self, thrust_n: np.ndarray | float) -> np.ndarray:
        """ESC command [µs] whose steady-state thrust is ``thrust_n``: the monotonic root on the valid range.

        Thrust ≤ 0 maps to ``pwm_min_us`` (motor idle/off); thrust above the maximum to ``pwm_max_us``.
        A table lookup followed by Newton polishing on the cubic.
        """
        f_tab, u_tab = self._inverse_table()
        f = np.asarray(thrust_n, dtype=float)
        u = np.interp(f, f_tab, u_tab)
        p3, p2, p1, _ = self.poly
        k = self.static_gain
        for _ in range(2):
            resid = k * self.virtual_input(u) - f
            slope = k * ((3 * p3 * u + 2 * p2) * u + p1)
            step = np.where(slope > 1e-12, resid / np.where(slope > 1e-12, slope, 1.0), 0.0)
            u = np.clip(u - step, self.spin_threshold_us, self.pwm_max_us)
        u = np.where(f <= 0.0, self.pwm_min_us, u)
        return np.where(f >= f_tab[-1], self.pwm_max_us, u)

    def check(self) -> list[str]:
        """Problems that make the model unusable, each naming the parameter (empty when fine)."""
        problems = []
        if not (self.pwm_min_us < self.pwm_max_us):
            problems.append("pwm_min_us must be below pwm_max_us")
        if not (self.pwm_min_us <= self.spin_threshold_us < self.pwm_max_us):
            problems.append("spin_threshold_us must lie in [pwm_min_us, pwm_max_us)")
        if not (0.0 < self.a1 < self.a0):
            problems.append("a1 must satisfy 0 < a1 < a0 (a stable first-order lag)")
        if self.b0 <= 0:
            problems.append("b0 must be > 0")
        if self.sample_time_s <= 0:
            problems.append("sample_time_s must be > 0")
        if self.gamma_m < 0:
            problems.append("gamma_m must be >= 0 (the spin direction gives the sign)")
        if self.dead_time_s < 0:
            problems.append("dead_time_s must be >= 0")
        if self.time_constant_down_s is not None and self.time_constant_down_s <= 0:
            problems.append("time_constant_down_s must be > 0")
        if not problems:
            u = np.linspace(self.spin_threshold_us, self.pwm_max_us, 512)
            f = self.static_gain * self.virtual_input(u)
            if np.any(np.diff(f) < -1e-9) or f[-1] <= 0:
                problems.append("poly: thrust curve is not monotonic increasing over [spin_threshold_us, pwm_max_us]")
        return problems
