"""Simulated down-facing rangefinder (LiDAR / time-of-flight) over flat ground at pd = 0.

Geometry. The sensor sits at ``mount_offset_frd_m`` in the body and looks along body +z (down). With
R = R_b^i (Beard eq. 12) its height is h_s = -(pd + (R·r)_z) and the beam meets the ground after

    range = h_s / R₃₃ = h_s / (cos φ · cos θ)        (R₃₃ = cos φ cos θ, Beard eq. 12)

which is the altimeter of Beard eq. 54 (y = -p_z) corrected for tilt.

Reporting. Like a real part, the sensor reports "out of range" (valid False, range NaN, status
``"out_of_range"``) instead of a wrong number when the true range lies outside [min, max] or the
beam tilt exceeds ``max_tilt_rad``. A dropout (probability ``dropout_prob``) reports valid False,
status ``"dropout"``. An outlier (probability ``outlier_prob``) reports a spurious value uniform in
[min, max] as valid, as a real sensor would; only the truth side flags it (``truth_outlier``).
Otherwise range = truth + σ(r)·n with σ(r) = √(σ_abs² + (σ_rel·r)²), clipped to [min, max].

Defaults: the class of Benewake TFmini-S / ST VL53L1X parts (TFmini-S datasheet as I know it:
0.1-12 m, ±6 cm to 6 m then ±1 %); the defaults 0.05-8 m, σ 2 cm + 1 %, 45° beam-tilt limit and
25 Hz are round figures for that class, not one datasheet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.config import ConfigError
from sitl.samples import PD, RangeSample, TruthBatch, TruthState
from sitl.sensors import _kernels as K
from sitl.sensors._common import (
    BLOCK_ROWS,
    Sensor,
    SharedStream,
    check_nonnegative,
    check_positive,
    check_probability,
    slot_setters,
    vec3,
)

RANGE_STATUS = ("ok", "out_of_range", "dropout")  # index = RANGE_DTYPE "status_code"
STATUS_OK, STATUS_OUT_OF_RANGE, STATUS_DROPOUT = 0, 1, 2
_RANGE_SET = slot_setters(RangeSample)


@dataclass(frozen=True)
class RangefinderConfig:
    """``[sensors.rangefinder]``: rate, limits, noise, dropouts, outliers, mount offset."""

    rate_hz: float = 25.0
    min_range_m: float = 0.05
    max_range_m: float = 8.0
    max_tilt_rad: float = math.radians(45.0)
    noise_sigma_m: float = 0.02
    noise_sigma_rel: float = 0.01
    dropout_prob: float = 0.0
    outlier_prob: float = 0.0
    mount_offset_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


RANGE_DTYPE = np.dtype(
    [
        ("time_s", "f8"),
        ("range_m", "f8"),
        ("valid", "?"),
        ("status_code", "u1"),
        ("min_range_m", "f8"),
        ("max_range_m", "f8"),
        ("truth_range_m", "f8"),
        ("truth_outlier", "?"),
    ]
)


def true_range_m(height_m: np.ndarray | float, cos_tilt: np.ndarray | float) -> np.ndarray:
    """Slant range to flat ground h/(cos φ cos θ); NaN where the beam misses it (h <= 0 or cos_tilt <= 0)."""
    h, c = np.asarray(height_m, dtype=float), np.asarray(cos_tilt, dtype=float)
    ok = (h > 0) & (c > 0)
    return np.where(ok, h / np.where(ok, c, 1.0), np.nan)


class Rangefinder(Sensor[RangefinderConfig]):
    """Down-facing rangefinder; ``poll``/``measure`` give RangeSample, ``sample_batch`` a RANGE_DTYPE array."""

    config_cls = RangefinderConfig
    default_name = "rangefinder"
    dtype = RANGE_DTYPE

    def _validate(self, cfg: RangefinderConfig) -> None:
        w = self.where
        check_positive(cfg, w, ("rate_hz", "max_range_m", "max_tilt_rad"))
        check_nonnegative(cfg, w, ("min_range_m", "noise_sigma_m", "noise_sigma_rel"))
        check_probability(cfg, w, ("dropout_prob", "outlier_prob"))
        if cfg.min_range_m >= cfg.max_range_m:
            raise ConfigError(f"'{w}.min_range_m' must be below max_range_m ({cfg.min_range_m} >= {cfg.max_range_m})")
        if cfg.max_tilt_rad >= math.pi / 2:
            raise ConfigError(f"'{w}.max_tilt_rad' must be below pi/2, got {cfg.max_tilt_rad}")
        vec3(cfg, w, "mount_offset_frd_m")

    def _derive(self) -> None:
        c = self.config
        self._offset = vec3(c, self.where, "mount_offset_frd_m")
        self._offset_l = self._offset.tolist()
        self._cos_max_tilt = math.cos(c.max_tilt_rad)
        if not hasattr(self, "_pk"):  # packed parameters and draw blocks of the compiled per-event path
            self._pk = np.zeros(K.RNG_SIZE)
            self._cur = np.zeros(2, dtype=np.int64)
            self._out = np.empty(2)
        pk = self._pk
        pk[K.RNG_MIN], pk[K.RNG_MAX], pk[K.RNG_COS_TILT] = c.min_range_m, c.max_range_m, self._cos_max_tilt
        pk[K.RNG_SIG_ABS2], pk[K.RNG_SIG_REL], pk[K.RNG_TWO] = c.noise_sigma_m**2, c.noise_sigma_rel, 2.0
        pk[K.RNG_DROP], pk[K.RNG_OUTL] = c.dropout_prob, c.outlier_prob
        pk[K.RNG_OFF:K.RNG_OFF + 3] = self._offset
        # the compiled path returns the clip bounds as floats: with integer bounds in the config the plain-Python
        # path keeps returning those objects themselves
        self._compiled = type(c.min_range_m) is float and type(c.max_range_m) is float

    def _init_state(self) -> None:
        pk = self._pk
        self._noise = SharedStream(self._rngs[1], pk[K.RNG_NOISE:K.RNG_EVENTS].reshape(BLOCK_ROWS, 1), self._cur, 0)
        # dropout, outlier, outlier value
        self._events = SharedStream(self._rngs[3], pk[K.RNG_EVENTS:].reshape(BLOCK_ROWS, 3), self._cur, 1,
                                    kind="uniform")

    # ------------------------------------------------------------------------------- geometry
    def _height_cos(self, pd: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sensor height above ground and R₃₃ for rows of pd (n,) and quaternions (n, 4)."""
        with np.errstate(invalid="ignore", divide="ignore"):  # a zero quaternion gives NaN rows
            q = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
        w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
        r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        o = self._offset
        h = -(pd + r20 * o[0] + r21 * o[1] + r22 * o[2])
        return h, r22

    def _evaluate(self, truth_r: np.ndarray, cos_t: np.ndarray, z: np.ndarray, u: np.ndarray):
        """Measured range, valid, status code, outlier flag from truth and the draws (vectorized)."""
        c = self.config
        in_range = (cos_t >= self._cos_max_tilt) & (truth_r >= c.min_range_m) & (truth_r <= c.max_range_m)
        in_range &= np.isfinite(truth_r)
        dropout = in_range & (u[:, 0] < c.dropout_prob)
        outlier = in_range & ~dropout & (u[:, 1] < c.outlier_prob)
        sigma = np.sqrt(c.noise_sigma_m**2 + (c.noise_sigma_rel * np.nan_to_num(truth_r)) ** 2)
        meas = np.clip(truth_r + sigma * z, c.min_range_m, c.max_range_m)
        meas = np.where(outlier, c.min_range_m + u[:, 2] * (c.max_range_m - c.min_range_m), meas)
        valid = in_range & ~dropout
        meas = np.where(valid, meas, np.nan)
        status = np.where(in_range, np.where(dropout, STATUS_DROPOUT, STATUS_OK), STATUS_OUT_OF_RANGE)
        return meas, valid, status.astype(np.uint8), outlier

    # ------------------------------------------------------------------------------- per event
    def measure(self, truth: TruthState) -> RangeSample:
        """One RangeSample: one compiled call (``_kernels.range_measure``, the scalar formulas of ``_measure_py``)."""
        if not self._compiled:
            return self._measure_py(truth)
        out = self._out
        pd = truth.state.item(PD)
        code = K.range_measure(pd, truth.quat_wxyz, self._pk, self._cur, out)
        while code < 0:  # a draw block is used up: draw the next one and call again
            (self._noise, self._events)[-1 - code].refill()
            code = K.range_measure(pd, truth.quat_wxyz, self._pk, self._cur, out)
        c = self.config
        meas, truth_r = out.tolist()
        status = code & 3
        if _RANGE_SET is None:
            return RangeSample(truth.time_s, meas, status == STATUS_OK, RANGE_STATUS[status], c.min_range_m,
                               c.max_range_m, truth_r, code > 3)
        s_t, s_r, s_v, s_s, s_lo, s_hi, s_tr, s_o = _RANGE_SET
        smp = object.__new__(RangeSample)
        s_t(smp, truth.time_s)
        s_r(smp, meas)
        s_v(smp, status == STATUS_OK)
        s_s(smp, RANGE_STATUS[status])
        s_lo(smp, c.min_range_m)
        s_hi(smp, c.max_range_m)
        s_tr(smp, truth_r)
        s_o(smp, code > 3)
        return smp

    def _measure_py(self, truth: TruthState) -> RangeSample:
        """One RangeSample in plain Python floats (the reference form of the compiled path; same formulas as the
        batch path)."""
        c = self.config
        w, x, y, z = truth.quat_wxyz.tolist()
        n2 = w * w + x * x + y * y + z * z
        k = 1.0 / math.sqrt(n2) if n2 > 0 else math.nan  # a zero or NaN quaternion gives NaN, not a crash
        w, x, y, z = w * k, x * k, y * k, z * k
        r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        o = self._offset_l
        h = -(float(truth.state[PD]) + r20 * o[0] + r21 * o[1] + r22 * o[2])
        truth_r = h / r22 if (h > 0 and r22 > 0) else math.nan
        n, u = self._noise.row()[0], self._events.row()
        in_range = r22 >= self._cos_max_tilt and c.min_range_m <= truth_r <= c.max_range_m
        outlier = False
        if not in_range:
            meas, valid, status = math.nan, False, STATUS_OUT_OF_RANGE
        elif u[0] < c.dropout_prob:
            meas, valid, status = math.nan, False, STATUS_DROPOUT
        else:
            valid, status = True, STATUS_OK
            if u[1] < c.outlier_prob:
                outlier = True
                meas = c.min_range_m + u[2] * (c.max_range_m - c.min_range_m)
            else:
                sigma = math.sqrt(c.noise_sigma_m**2 + (c.noise_sigma_rel * truth_r) ** 2)
                meas = min(max(truth_r + sigma * n, c.min_range_m), c.max_range_m)
        return RangeSample(
            time_s=truth.time_s, range_m=meas, valid=valid, status=RANGE_STATUS[status],
            min_range_m=c.min_range_m, max_range_m=c.max_range_m, truth_range_m=truth_r, truth_outlier=outlier,
        )

    # ---------------------------------------------------------------------------------- batch
    def _measure_rows(self, batch: TruthBatch, idx: np.ndarray) -> np.ndarray:
        n = idx.size
        out = np.empty(n, dtype=RANGE_DTYPE)
        if n == 0:
            return out
        h, cos_t = self._height_cos(batch.state[idx, PD], batch.quat_wxyz[idx])
        truth_r = true_range_m(h, cos_t)
        meas, valid, status, outlier = self._evaluate(truth_r, cos_t, self._noise.take(n)[:, 0], self._events.take(n))
        out["time_s"] = batch.time_s[idx]
        out["range_m"] = meas
        out["valid"] = valid
        out["status_code"] = status
        out["min_range_m"] = self.config.min_range_m
        out["max_range_m"] = self.config.max_range_m
        out["truth_range_m"] = truth_r
        out["truth_outlier"] = outlier
        return out

    def to_samples(self, arr: np.ndarray) -> list[RangeSample]:
        return [
            RangeSample(
                time_s=float(r["time_s"]), range_m=float(r["range_m"]), valid=bool(r["valid"]),
                status=RANGE_STATUS[int(r["status_code"])], min_range_m=float(r["min_range_m"]),
                max_range_m=float(r["max_range_m"]), truth_range_m=float(r["truth_range_m"]),
                truth_outlier=bool(r["truth_outlier"]),
            )
            for r in arr
        ]
