"""First-order low-pass filter with the exact discretization (Beard §6.1, eqs. 44-45).

ẏ = -a·y + a·u (eq. 44) with u held between samples gives y(t+T) = e^{-aT}·y(t) + (1 - e^{-aT})·u(t)
(eq. 45), exact for any (variable) sample interval T. Beard eqs. 46-48 apply it to the gyro rates.
"""

from __future__ import annotations

import math

import numpy as np


class LowPassFilter:
    """Vector LPF ``y ← e^{-aT} y + (1 - e^{-aT}) u`` with a = 2π·cutoff_hz and T from the timestamps.

    The first sample initializes y = u. Non-finite inputs are ignored (y and the clock keep their values).
    ``cutoff_hz <= 0`` passes the input through.
    """

    def __init__(self, cutoff_hz: float, size: int = 3) -> None:
        self.a_rad_s = 2.0 * math.pi * float(cutoff_hz)
        self.y = np.zeros(size)
        self.t_s: float | None = None
        self.dropped = 0

    def reset(self) -> None:
        self.t_s = None
        self.y[:] = 0.0

    def update(self, u: np.ndarray | float, time_s: float) -> np.ndarray:
        """Filter one sample taken at ``time_s``; returns the filtered value (a view, copy to keep)."""
        u = np.asarray(u, dtype=float)
        if not np.all(np.isfinite(u)) or not math.isfinite(time_s):
            self.dropped += 1
            return self.y
        if self.t_s is None or self.a_rad_s <= 0.0:
            self.y[:] = u
            self.t_s = time_s
            return self.y
        T = time_s - self.t_s
        if T < 0.0:  # out of order: ignore the sample
            self.dropped += 1
            return self.y
        alpha = math.exp(-self.a_rad_s * T)  # Beard eq. 45
        self.y *= alpha
        self.y += (1.0 - alpha) * u
        self.t_s = time_s
        return self.y
