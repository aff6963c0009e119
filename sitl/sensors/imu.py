"""Simulated 6-axis MEMS IMU: rate gyro and accelerometer, FRD body frame (Beard §5.1-5.2).

Model per axis (Beard §5.1 y = k·Ω + β + η, §5.2 for specific force), for x = [p, q, r, a_x, a_y, a_z]:

    y_k = sat( (I + S)·Cᵀ·x_k + b_k + σ·n_k ),     b_{k+1} = b_k + σ_b·√Δt·w_k,     n, w ~ N(0, 1)

with S = diag(scale error), C the small misalignment rotation (sensor -> body, ZYX Euler of
``misalignment_rad``), b the bias (constant initial value, given or drawn, plus a random walk), sat
the full-scale clip. The accelerometer measures specific force a = (F - F_gravity)/m (Beard §5.2),
which the plant supplies as ``TruthState.specific_force_frd_m_s2``.

Noise densities. White noise is given as a density N [unit/√Hz]; the per-sample standard deviation
at sample rate f_s is σ = N·√f_s (the discrete equivalent of continuous white noise of PSD N² held
over Δt = 1/f_s, the Kalibr / PX4 convention). The bias random walk is given as a density σ_b
[unit/s/√Hz]; its per-sample step is σ_b·√Δt.

Defaults: TDK InvenSense ICM-42688-P, from its datasheet as I know it: gyro noise 2.8 mdps/√Hz,
accelerometer noise 70 µg/√Hz (low-noise mode), ±2000 dps and ±16 g full scale, gyro zero-rate
offset ±0.5 dps (drawn here with σ = a third of it, the datasheet bound taken as 3σ; the EKF estimates
gyro bias), accelerometer zero-g offset ±20 mg — but the accelerometer of a flying vehicle is calibrated
first, so the default bias is the residual of a 6-point calibration, σ = 1.5 mg (set
``accel_bias_sigma_m_s2 = 0.0654`` for the raw part) — and sensitivity tolerance ±0.5 % (σ = 0.5 %/3).
The datasheet gives no bias random walk; the defaults (4e-5 rad/s/√s, 1e-3 m/s²/√s) are typical MEMS
figures of the kind PX4's and Kalibr's simulated IMUs use, not datasheet numbers.

Fault injection (scenario ``sensor-faults``, off by default): with probability ``spike_prob`` per
sample, every axis gets a spike of ±``spike_gyro_rad_s`` / ±``spike_accel_m_s2`` (random signs) before
saturation; such samples carry ``truth_spike = True``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sitl.airframe import GRAVITY_M_S2
from sitl.rotations import euler_to_dcm
from sitl.samples import ImuSample, P, R, TruthBatch, TruthState
from sitl.sensors import _kernels as K
from sitl.sensors._common import (
    BLOCK_ROWS,
    Sensor,
    SharedStream,
    check_nonnegative,
    check_positive,
    check_probability,
    field_block,
    rows_of,
    vec3,
)

_DEG = math.pi / 180.0
_UG = 1e-6 * GRAVITY_M_S2
_IMU_FIELDS = ("time_s", "gyro_frd_rad_s", "accel_frd_m_s2", "temperature_c", "truth_gyro_frd_rad_s",
               "truth_accel_frd_m_s2", "truth_spike")
# setting the slots of the frozen dataclass directly (what its __init__ does via object.__setattr__, at twice
# the cost); falls back to the constructor if ImuSample ever changes shape
_IMU_SET = (tuple(getattr(ImuSample, n).__set__ for n in _IMU_FIELDS)
            if getattr(ImuSample, "__slots__", None) == _IMU_FIELDS and not hasattr(ImuSample, "__post_init__")
            else None)


def _imu_sample(t: float, o: np.ndarray, temperature_c: float, spike: bool) -> ImuSample:
    """ImuSample whose four vectors are views of ``o`` (12,): gyro, accel, truth gyro, truth accel."""
    if _IMU_SET is None:
        return ImuSample(t, o[0:3], o[3:6], temperature_c, o[6:9], o[9:12], spike)
    s_t, s_g, s_a, s_temp, s_tg, s_ta, s_sp = _IMU_SET
    smp = object.__new__(ImuSample)
    s_t(smp, t)
    s_g(smp, o[0:3])
    s_a(smp, o[3:6])
    s_temp(smp, temperature_c)
    s_tg(smp, o[6:9])
    s_ta(smp, o[9:12])
    s_sp(smp, spike)
    return smp


@dataclass(frozen=True)
class ImuConfig:
    """``[sensors.imu]``: rate, noise densities, bias, random walk, scale error, range, misalignment, faults."""

    rate_hz: float = 500.0
    gyro_noise_density_rad_s_rthz: float = 2.8e-3 * _DEG  # 2.8 mdps/√Hz
    accel_noise_density_m_s2_rthz: float = 70.0 * _UG  # 70 µg/√Hz
    gyro_bias_rad_s: tuple[float, float, float] | None = None  # None: drawn with gyro_bias_sigma_rad_s
    accel_bias_m_s2: tuple[float, float, float] | None = None  # None: drawn with accel_bias_sigma_m_s2
    gyro_bias_sigma_rad_s: float = 0.5 * _DEG / 3.0
    # residual after a 6-point calibration (PX4/ArduPilot accel cal leaves ~1-2 mg), not the raw ±20 mg
    # datasheet offset: a multirotor EKF cannot tell an uncalibrated horizontal bias from tilt
    accel_bias_sigma_m_s2: float = 1.5e-3 * GRAVITY_M_S2
    gyro_bias_walk_rad_s2_rthz: float = 4e-5
    accel_bias_walk_m_s3_rthz: float = 1e-3
    gyro_scale_error: tuple[float, float, float] | None = None  # None: drawn with scale_error_sigma
    accel_scale_error: tuple[float, float, float] | None = None
    scale_error_sigma: float = 0.005 / 3.0
    gyro_range_rad_s: float = 2000.0 * _DEG
    accel_range_m_s2: float = 16.0 * GRAVITY_M_S2
    misalignment_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)  # ZYX Euler of sensor -> body
    temperature_c: float = 25.0
    spike_prob: float = 0.0
    spike_gyro_rad_s: float = 5.0
    spike_accel_m_s2: float = 30.0

    @property
    def gyro_sigma_rad_s(self) -> float:
        """Per-sample gyro white-noise σ = N·√f_s."""
        return self.gyro_noise_density_rad_s_rthz * math.sqrt(self.rate_hz)

    @property
    def accel_sigma_m_s2(self) -> float:
        """Per-sample accelerometer white-noise σ = N·√f_s."""
        return self.accel_noise_density_m_s2_rthz * math.sqrt(self.rate_hz)


IMU_DTYPE = np.dtype(
    [
        ("time_s", "f8"),
        ("gyro_frd_rad_s", "f8", (3,)),
        ("accel_frd_m_s2", "f8", (3,)),
        ("temperature_c", "f8"),
        ("truth_gyro_frd_rad_s", "f8", (3,)),
        ("truth_accel_frd_m_s2", "f8", (3,)),
        ("truth_spike", "?"),
    ],
    align=True,  # 8-byte aligned records (120 B): the float blocks are written in place
)


class Imu(Sensor[ImuConfig]):
    """Gyro + accelerometer; ``poll``/``measure`` give ImuSample, ``sample_batch`` an IMU_DTYPE array."""

    config_cls = ImuConfig
    default_name = "imu"
    dtype = IMU_DTYPE

    def _validate(self, cfg: ImuConfig) -> None:
        w = self.where
        check_positive(cfg, w, ("rate_hz", "gyro_range_rad_s", "accel_range_m_s2"))
        check_nonnegative(cfg, w, (
            "gyro_noise_density_rad_s_rthz", "accel_noise_density_m_s2_rthz", "gyro_bias_sigma_rad_s",
            "accel_bias_sigma_m_s2", "gyro_bias_walk_rad_s2_rthz", "accel_bias_walk_m_s3_rthz",
            "scale_error_sigma", "spike_gyro_rad_s", "spike_accel_m_s2",
        ))
        check_probability(cfg, w, ("spike_prob",))
        for k in ("gyro_bias_rad_s", "accel_bias_m_s2", "gyro_scale_error", "accel_scale_error", "misalignment_rad"):
            vec3(cfg, w, k)

    def _derive(self) -> None:
        c = self.config
        if not hasattr(self, "_pk"):  # packed parameters, bias state and noise blocks of the compiled per-event path
            self._pk = np.zeros(K.IMU_SIZE)
            self._cur = np.zeros(3, dtype=np.int64)
        pk = self._pk
        self._sigma = np.repeat([c.gyro_sigma_rad_s, c.accel_sigma_m_s2], 3)
        dt = 1.0 / c.rate_hz
        self._walk_step = np.repeat([c.gyro_bias_walk_rad_s2_rthz, c.accel_bias_walk_m_s3_rthz], 3) * math.sqrt(dt)
        self._has_walk = bool(np.any(self._walk_step > 0))
        self._range = np.repeat([c.gyro_range_rad_s, c.accel_range_m_s2], 3)
        self._spike = np.repeat([c.spike_gyro_rad_s, c.spike_accel_m_s2], 3)
        pk[K.IMU_SIGMA:K.IMU_SIGMA + 6] = self._sigma
        pk[K.IMU_WALK:K.IMU_WALK + 6] = self._walk_step
        pk[K.IMU_RANGE:K.IMU_RANGE + 6] = self._range
        pk[K.IMU_SPIKE:K.IMU_SPIKE + 6] = self._spike
        pk[K.IMU_HAS_WALK] = 1.0 if self._has_walk else 0.0
        pk[K.IMU_SPIKE_PROB] = c.spike_prob
        self._temperature_c = c.temperature_c
        self._misalign_t = euler_to_dcm(*vec3(c, self.where, "misalignment_rad")).T
        if hasattr(self, "_scale"):
            self._update_gain()

    def _init_state(self) -> None:
        c, rng = self.config, self._rngs[0]
        draws = rng.standard_normal(12)  # always 12 draws, so given values do not shift the others
        gb, ab = vec3(c, self.where, "gyro_bias_rad_s"), vec3(c, self.where, "accel_bias_m_s2")
        gs, as_ = vec3(c, self.where, "gyro_scale_error"), vec3(c, self.where, "accel_scale_error")
        self._pk[K.IMU_BIAS:K.IMU_BIAS + 6] = np.concatenate((
            gb if gb is not None else c.gyro_bias_sigma_rad_s * draws[0:3],
            ab if ab is not None else c.accel_bias_sigma_m_s2 * draws[3:6],
        ))
        self._scale = np.concatenate((
            gs if gs is not None else c.scale_error_sigma * draws[6:9],
            as_ if as_ is not None else c.scale_error_sigma * draws[9:12],
        ))
        pk, b = self._pk, BLOCK_ROWS
        self._noise = SharedStream(self._rngs[1], pk[K.IMU_NOISE:K.IMU_WALKS].reshape(b, 6), self._cur, 0)
        self._walk = SharedStream(self._rngs[2], pk[K.IMU_WALKS:K.IMU_EVENTS].reshape(b, 6), self._cur, 1)
        self._events = SharedStream(self._rngs[3], pk[K.IMU_EVENTS:K.IMU_SIZE].reshape(b, 7), self._cur, 2,
                                    kind="uniform")
        self._streams = (self._noise, self._walk, self._events)
        self._update_gain()

    def _update_gain(self) -> None:
        g = np.zeros((6, 6))
        g[:3, :3] = np.diag(1.0 + self._scale[:3]) @ self._misalign_t
        g[3:, 3:] = np.diag(1.0 + self._scale[3:]) @ self._misalign_t
        self._gain_t = np.ascontiguousarray(g.T)
        for i in range(6):
            self._pk[K.IMU_GAIN + 3 * i:K.IMU_GAIN + 3 * i + 3] = g[i, (i // 3) * 3 : (i // 3) * 3 + 3]

    def _on_configure(self, old: ImuConfig, changes: dict[str, Any]) -> None:
        c = self.config
        if "gyro_bias_rad_s" in changes and c.gyro_bias_rad_s is not None:
            self._pk[K.IMU_BIAS:K.IMU_BIAS + 3] = vec3(c, self.where, "gyro_bias_rad_s")
        if "accel_bias_m_s2" in changes and c.accel_bias_m_s2 is not None:
            self._pk[K.IMU_BIAS + 3:K.IMU_BIAS + 6] = vec3(c, self.where, "accel_bias_m_s2")
        if "gyro_scale_error" in changes and c.gyro_scale_error is not None:
            self._scale[:3] = vec3(c, self.where, "gyro_scale_error")
        if "accel_scale_error" in changes and c.accel_scale_error is not None:
            self._scale[3:] = vec3(c, self.where, "accel_scale_error")
        self._update_gain()

    @property
    def bias(self) -> np.ndarray:
        """Current bias [gyro rad/s ×3, accel m/s² ×3] (truth, for tests and evaluation)."""
        return self._pk[K.IMU_BIAS:K.IMU_BIAS + 6].copy()

    @property
    def scale_error(self) -> np.ndarray:
        return self._scale.copy()

    # ------------------------------------------------------------------------------- per event
    def measure(self, truth: TruthState) -> ImuSample:
        """One ImuSample: one compiled call (``sitl.sensors._kernels.imu_measure``) into one fresh array."""
        out = np.empty(12)
        code = K.imu_measure(truth.state, truth.specific_force_frd_m_s2, self._pk, self._cur, out)
        while code < 0:  # a pre-drawn block is used up: draw the next one and call again
            self._streams[-1 - code].refill()
            code = K.imu_measure(truth.state, truth.specific_force_frd_m_s2, self._pk, self._cur, out)
        if _IMU_SET is None:
            return _imu_sample(truth.time_s, out, self._temperature_c, code == 1)
        s_t, s_g, s_a, s_temp, s_tg, s_ta, s_sp = _IMU_SET  # _imu_sample, inlined (500 Hz path)
        smp = object.__new__(ImuSample)
        s_t(smp, truth.time_s)
        s_g(smp, out[0:3])
        s_a(smp, out[3:6])
        s_temp(smp, self._temperature_c)
        s_tg(smp, out[6:9])
        s_ta(smp, out[9:12])
        s_sp(smp, code == 1)
        return smp

    # ---------------------------------------------------------------------------------- batch
    def _measure_rows(self, batch: TruthBatch, idx: np.ndarray) -> np.ndarray:
        n = idx.size
        out = np.empty(n, dtype=IMU_DTYPE)
        if n == 0:
            return out
        # gyro+accel and their truths are adjacent fields: write them as (n, 6) blocks in place
        x, y = field_block(out, "truth_gyro_frd_rad_s", 6), field_block(out, "gyro_frd_rad_s", 6)
        x[:, :3] = rows_of(batch.state, idx)[:, P : R + 1]
        x[:, 3:] = rows_of(batch.specific_force_frd_m_s2, idx)
        y[...] = x @ self._gain_t
        if self._has_walk:
            steps = self._walk.take(n, lead=1)  # b_0, then the n steps: cumsum gives b_0 … b_n
            steps[1:] *= self._walk_step
            steps[0] = self._pk[K.IMU_BIAS:K.IMU_BIAS + 6]
            np.cumsum(steps, axis=0, out=steps)
            self._pk[K.IMU_BIAS:K.IMU_BIAS + 6] = steps[n]
            y += steps[:n]
        else:
            y += self._pk[K.IMU_BIAS:K.IMU_BIAS + 6]
        z = self._noise.take(n)
        z *= self._sigma
        y += z
        spike = False
        if self.config.spike_prob > 0:
            u = self._events.take(n)
            spike = u[:, 0] < self.config.spike_prob
            y[spike] += self._spike * np.where(u[spike, 1:] < 0.5, -1.0, 1.0)
        np.clip(y, -self._range, self._range, out=y)
        out["time_s"] = rows_of(batch.time_s, idx)
        out["temperature_c"] = self.config.temperature_c
        out["truth_spike"] = spike
        return out

    def to_samples(self, arr: np.ndarray) -> list[ImuSample]:
        return [
            ImuSample(
                time_s=float(r["time_s"]), gyro_frd_rad_s=r["gyro_frd_rad_s"].copy(),
                accel_frd_m_s2=r["accel_frd_m_s2"].copy(), temperature_c=float(r["temperature_c"]),
                truth_gyro_frd_rad_s=r["truth_gyro_frd_rad_s"].copy(),
                truth_accel_frd_m_s2=r["truth_accel_frd_m_s2"].copy(), truth_spike=bool(r["truth_spike"]),
            )
            for r in arr
        ]
