"""Simulated motion-capture system: NED position (and optionally attitude) of the vehicle's marker body.

A camera-based tracker (Vicon/OptiTrack class) reports the rigid body's pose at ``rate_hz`` on the grid
t_k = k/f (the same schedule rule as ``sitl.sensors``). The measured position is truth + σ·n_k (white,
per axis; σ ≈ 1-2 mm for a room-scale system); the optional attitude is truth rotated by a small random
rotation of σ_att per axis. Each sample is delivered ``latency_s`` after the instant it describes
(``time_s`` is that instant, as in a timestamped mocap stream), and may be lost: independently with
``dropout_prob`` or during the occlusion windows ``outages_s`` ((start_s, end_s), ...).

Randomness from its own generators, derived from the run seed and the name "mocap" like every sitl
sensor (``sensor_seed_sequence``): noise and dropouts are separate child streams, so turning dropouts
on does not shift the noise. This module is physics-side: it never imports quadlink or MAVLink.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from sitl.config import ConfigError, from_table
from sitl.samples import TruthState
from sitl.sensors._common import EPS_S, sensor_seed_sequence


@dataclass(frozen=True, slots=True)
class PositionSample:
    """An external NED position fix [m] (motion capture, or VISION_POSITION_ESTIMATE / ODOMETRY).

    ``sigma_m`` is the 1σ per-axis position error the source claims; ``quat_wxyz`` (body -> NED) when the
    source also reports attitude; ``time_s`` the instant the fix describes.
    """

    time_s: float
    pos_ned_m: np.ndarray
    sigma_m: float
    source: str = "mocap"
    quat_wxyz: np.ndarray | None = None
    vel_ned_m_s: np.ndarray | None = None
    truth_pos_ned_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))


@dataclass(frozen=True)
class MocapConfig:
    """Rate, noise, latency and losses of the tracker (defaults: a small room system at 100 Hz, 1.5 mm)."""

    rate_hz: float = 100.0
    pos_noise_m: float = 0.0015
    attitude: bool = False
    att_noise_rad: float = 0.002
    latency_s: float = 0.0
    dropout_prob: float = 0.0
    outages_s: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        for k in ("rate_hz", "pos_noise_m", "att_noise_rad", "latency_s", "dropout_prob"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"'mocap.{k}' must be a finite number >= 0, got {v!r}")
        if self.rate_hz <= 0:
            raise ConfigError(f"'mocap.rate_hz' must be > 0, got {self.rate_hz!r}")
        if self.dropout_prob > 1:
            raise ConfigError(f"'mocap.dropout_prob' must lie in [0, 1], got {self.dropout_prob!r}")
        for w in self.outages_s:
            if len(w) != 2 or not (math.isfinite(w[0]) and math.isfinite(w[1]) and w[0] <= w[1]):
                raise ConfigError(f"'mocap.outages_s' entries must be (start_s, end_s) with start <= end, got {w!r}")


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of [w, x, y, z] quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


class Mocap:
    """``next_time_s`` (earliest grid time or delivery due) and ``poll(truth) -> list[PositionSample]``."""

    def __init__(self, config: MocapConfig | None = None, seed: int = 0, name: str = "mocap") -> None:
        self.config = config or MocapConfig()
        noise_ss, drop_ss = sensor_seed_sequence(seed, name).spawn(2)
        self._noise = np.random.Generator(np.random.SFC64(noise_ss))
        self._drop = np.random.Generator(np.random.SFC64(drop_ss))
        self._rate = float(self.config.rate_hz)
        self._k_next = 0
        self._queue: deque[tuple[float, PositionSample]] = deque()
        self.dropped = 0
        self.emitted = 0

    @classmethod
    def from_table(cls, table: dict, seed: int = 0) -> Mocap:
        """From a ``[sensors.mocap]``-style table (unknown keys raise ConfigError)."""
        t = dict(table)
        if "outages_s" in t:
            t["outages_s"] = tuple(tuple(float(x) for x in w) for w in t["outages_s"])
        return cls(from_table(MocapConfig, t, "mocap"), seed=seed)

    @property
    def next_time_s(self) -> float:
        t_grid = self._k_next / self._rate
        return min(t_grid, self._queue[0][0]) if self._queue else t_grid

    def _measure(self, truth: TruthState) -> PositionSample | None:
        c = self.config
        t = truth.time_s
        n = self._noise.standard_normal(6)  # drawn for every grid sample: losses never shift the noise
        lost = self._drop.random() < c.dropout_prob or any(a <= t < b for a, b in c.outages_s)
        if lost:
            self.dropped += 1
            return None
        p_true = np.array(truth.state[0:3], dtype=float)
        q = None
        if c.attitude:
            h = 0.5 * c.att_noise_rad * n[3:6]
            dq = np.array([1.0, h[0], h[1], h[2]])
            q = _quat_mul(np.asarray(truth.quat_wxyz, dtype=float), dq / np.linalg.norm(dq))
        return PositionSample(time_s=t, pos_ned_m=p_true + c.pos_noise_m * n[0:3], sigma_m=float(c.pos_noise_m),
                              source="mocap", quat_wxyz=q, truth_pos_ned_m=p_true)

    def poll(self, truth: TruthState) -> list[PositionSample]:
        """Samples delivered by ``truth.time_s`` (a grid sample due now is measured from this truth)."""
        t = truth.time_s
        g = (t + EPS_S) * self._rate
        if g >= self._k_next:
            self._k_next = math.floor(g) + 1
            s = self._measure(truth)
            if s is not None:
                self._queue.append((t + self.config.latency_s, s))
        out = []
        while self._queue and self._queue[0][0] <= t + EPS_S:
            out.append(self._queue.popleft()[1])
        self.emitted += len(out)
        return out
