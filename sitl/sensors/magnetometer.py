"""Simulated 3-axis magnetometer: the earth field rotated into the body frame [gauss], FRD.

Earth field B_ned, in order of precedence: ``field_ned_gauss`` given directly; or the elements
``intensity_gauss``, ``inclination_deg`` (down +), ``declination_deg`` (east +) all given
(``sitl.environment.field_from_elements``); or the environment's model at ``lat_deg``/``lon_deg``
(``sitl.environment.earth_field_ned_gauss``: tilted dipole anchored to Zurich). The default location
is PX4 SITL's default home (Zurich); the suite takes it from the GPS home unless set here.

Measurement: m = sat(Rᵀ·B_ned + b_hard + σ·n), R = R_b^i from ``quat_wxyz`` (Beard eq. 12), b_hard an
optional hard-iron offset in the body frame. Defaults for noise and range: ST LIS3MDL as I know its
datasheet (RMS noise 3.2 mgauss on X/Y, 4.1 mgauss on Z in ultra-high-performance mode, ±4 gauss).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitl.config import ConfigError
from sitl.environment import earth_field_ned_gauss, field_from_elements
from sitl.samples import MagSample, TruthBatch, TruthState
from sitl.sensors import _kernels as K
from sitl.sensors._common import (
    BLOCK_ROWS,
    Sensor,
    SharedStream,
    check_finite,
    check_nonnegative,
    check_positive,
    dcm_batch,
    vec3,
)

_ELEMENTS = ("intensity_gauss", "inclination_deg", "declination_deg")
# the frozen dataclass' slots set directly (what its __init__ does via object.__setattr__, at half the cost)
_MAG_SET = (tuple(getattr(MagSample, n).__set__ for n in ("time_s", "mag_frd_gauss", "truth_mag_frd_gauss"))
            if getattr(MagSample, "__slots__", None) == ("time_s", "mag_frd_gauss", "truth_mag_frd_gauss")
            and not hasattr(MagSample, "__post_init__") else None)


@dataclass(frozen=True)
class MagnetometerConfig:
    """``[sensors.magnetometer]``: rate, local earth field, noise, hard-iron offset, range."""

    rate_hz: float = 50.0
    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    intensity_gauss: float | None = None  # the three elements override the location model when all given
    inclination_deg: float | None = None
    declination_deg: float | None = None
    field_ned_gauss: tuple[float, float, float] | None = None  # overrides everything above when given
    noise_sigma_gauss: tuple[float, float, float] = (0.0032, 0.0032, 0.0041)
    hard_iron_frd_gauss: tuple[float, float, float] = (0.0, 0.0, 0.0)
    range_gauss: float = 4.0


MAG_DTYPE = np.dtype(
    [("time_s", "f8"), ("mag_frd_gauss", "f8", (3,)), ("truth_mag_frd_gauss", "f8", (3,))]
)


class Magnetometer(Sensor[MagnetometerConfig]):
    """Magnetometer; ``poll``/``measure`` give MagSample, ``sample_batch`` a MAG_DTYPE array."""

    config_cls = MagnetometerConfig
    default_name = "magnetometer"
    dtype = MAG_DTYPE

    def _validate(self, cfg: MagnetometerConfig) -> None:
        w = self.where
        check_positive(cfg, w, ("rate_hz", "range_gauss"))
        check_finite(cfg, w, ("lat_deg", "lon_deg"))
        given = [k for k in _ELEMENTS if getattr(cfg, k) is not None]
        if given:
            if len(given) < 3:
                missing = next(k for k in _ELEMENTS if k not in given)
                raise ConfigError(f"'{w}.{missing}' is needed too: give all of {', '.join(_ELEMENTS)} or none")
            check_finite(cfg, w, _ELEMENTS)
            check_nonnegative(cfg, w, ("intensity_gauss",))
        vec3(cfg, w, "field_ned_gauss")
        vec3(cfg, w, "noise_sigma_gauss", nonnegative=True)
        vec3(cfg, w, "hard_iron_frd_gauss")

    def _derive(self) -> None:
        c = self.config
        given = vec3(c, self.where, "field_ned_gauss")
        if given is not None:
            self.field_ned_gauss = given
        elif c.intensity_gauss is not None:
            self.field_ned_gauss = field_from_elements(c.intensity_gauss, c.inclination_deg, c.declination_deg)
        else:
            self.field_ned_gauss = np.asarray(earth_field_ned_gauss(c.lat_deg, c.lon_deg), dtype=float)
        self._sigma = vec3(c, self.where, "noise_sigma_gauss")
        self._hard = vec3(c, self.where, "hard_iron_frd_gauss")
        if not hasattr(self, "_pk"):  # packed parameters + noise block of the compiled per-event path
            self._pk = np.zeros(K.MAG_SIZE)
            self._cur = np.zeros(1, dtype=np.int64)
        pk = self._pk
        pk[K.MAG_FIELD:K.MAG_FIELD + 3] = self.field_ned_gauss
        pk[K.MAG_HARD:K.MAG_HARD + 3] = self._hard
        pk[K.MAG_SIGMA:K.MAG_SIGMA + 3] = self._sigma
        pk[K.MAG_RANGE] = c.range_gauss

    def _init_state(self) -> None:
        self._noise = SharedStream(self._rngs[1], self._pk[K.MAG_NOISE:].reshape(BLOCK_ROWS, 3), self._cur, 0)

    def measure(self, truth: TruthState) -> MagSample:
        """One MagSample: Rᵀ·B_ned with R from the quaternion (one compiled call, ``_kernels.mag_measure``)."""
        out = np.empty(6)
        if K.mag_measure(truth.quat_wxyz, self._pk, self._cur, out) < 0:  # noise block used up: draw the next
            self._noise.refill()
            K.mag_measure(truth.quat_wxyz, self._pk, self._cur, out)
        if _MAG_SET is None:
            return MagSample(truth.time_s, out[0:3], out[3:6])
        s_t, s_m, s_b = _MAG_SET
        smp = object.__new__(MagSample)
        s_t(smp, truth.time_s)
        s_m(smp, out[0:3])
        s_b(smp, out[3:6])
        return smp

    def _measure_rows(self, batch: TruthBatch, idx: np.ndarray) -> np.ndarray:
        n = idx.size
        out = np.empty(n, dtype=MAG_DTYPE)
        if n == 0:
            return out
        b = np.einsum("nji,j->ni", dcm_batch(batch.quat_wxyz[idx]), self.field_ned_gauss)
        r = self.config.range_gauss
        out["time_s"] = batch.time_s[idx]
        out["mag_frd_gauss"] = np.clip(b + self._hard + self._sigma * self._noise.take(n), -r, r)
        out["truth_mag_frd_gauss"] = b
        return out

    def to_samples(self, arr: np.ndarray) -> list[MagSample]:
        return [
            MagSample(time_s=float(r["time_s"]), mag_frd_gauss=r["mag_frd_gauss"].copy(),
                      truth_mag_frd_gauss=r["truth_mag_frd_gauss"].copy())
            for r in arr
        ]
