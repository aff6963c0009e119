"""Simulated GNSS receiver: WGS84 latitude/longitude, altitude AMSL, NED velocity, fix quality.

Position. The plant's NED origin is the home point (``home_lat_deg``, ``home_lon_deg``, ``home_alt_m``).
NED offsets convert to geodetic coordinates with the flat-earth (local tangent plane) approximation
using the WGS84 radii of curvature at home, M (meridian) and N (prime vertical):

    lat = lat0 + pn/(M + h0),   lon = lon0 + pe/((N + h0)·cos lat0),   alt = h0 - pd

(``ned_to_geodetic`` / ``geodetic_to_ned``; good to centimetres over a few kilometres).
The measured NED position is truth + e_k + σ·n_k, with e a slow first-order Gauss-Markov error per
axis (the multipath/atmosphere wander of a real fix, σ_e, τ, started from its stationary
distribution) and white noise; velocity is truth ``vel_ned_m_s`` + white noise.

Reported quality: ``eph_m`` / ``epv_m`` are the 1σ per-axis horizontal / vertical position errors
the model has, √(σ_white² + σ_e²); ``fix_type`` and ``satellites`` come from the config. With
``fix_type`` < 2 (no fix, settable at run time with ``configure``) position and velocity are NaN.

Defaults: a u-blox NEO-M9N class receiver as I know its datasheet (1.5 m CEP ≈ 1.27 m per-axis σ,
velocity 0.05 m/s, up to 25 Hz), here at 10 Hz; vertical figures about 1.7× horizontal (typical,
not a datasheet number). Home is PX4 SITL's default (Zurich, 47.397742° N, 8.545594° E, 488 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.config import ConfigError
from sitl.samples import PN, GpsSample, TruthBatch, TruthState
from sitl.sensors import _kernels as K
from sitl.sensors._common import (
    BLOCK_ROWS,
    Sensor,
    SharedStream,
    check_finite,
    check_nonnegative,
    check_positive,
    slot_setters,
)

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
_GPS_SET = slot_setters(GpsSample)


def _radii(lat_deg: float, alt_m: float) -> tuple[float, float]:
    """(M + h, N + h): meridian and prime-vertical radii of curvature [m] at latitude, raised to altitude."""
    s2 = math.sin(math.radians(lat_deg)) ** 2
    w = math.sqrt(1.0 - WGS84_E2 * s2)
    return WGS84_A_M * (1.0 - WGS84_E2) / w**3 + alt_m, WGS84_A_M / w + alt_m


def ned_to_geodetic(pos_ned_m: np.ndarray, home_lat_deg: float, home_lon_deg: float, home_alt_m: float):
    """(lat [deg], lon [deg], alt AMSL [m]) of NED positions (..., 3) relative to home (flat earth)."""
    p = np.asarray(pos_ned_m, dtype=float)
    m, n = _radii(home_lat_deg, home_alt_m)
    lat = home_lat_deg + np.degrees(p[..., 0] / m)
    lon = home_lon_deg + np.degrees(p[..., 1] / (n * math.cos(math.radians(home_lat_deg))))
    return lat, lon, home_alt_m - p[..., 2]


def geodetic_to_ned(lat_deg, lon_deg, alt_m, home_lat_deg: float, home_lon_deg: float, home_alt_m: float) -> np.ndarray:
    """NED position [m] (..., 3) of geodetic points relative to home; inverse of ``ned_to_geodetic``."""
    m, n = _radii(home_lat_deg, home_alt_m)
    pn = np.radians(np.asarray(lat_deg, dtype=float) - home_lat_deg) * m
    pe = np.radians(np.asarray(lon_deg, dtype=float) - home_lon_deg) * n * math.cos(math.radians(home_lat_deg))
    return np.stack([pn, pe, home_alt_m - np.asarray(alt_m, dtype=float)], axis=-1)


@dataclass(frozen=True)
class GpsConfig:
    """``[sensors.gps]``: rate, home, white and correlated position errors, velocity noise, fix quality."""

    rate_hz: float = 10.0
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    pos_noise_h_m: float = 0.3
    pos_noise_v_m: float = 0.5
    drift_h_m: float = 1.2
    drift_v_m: float = 2.0
    drift_tau_s: float = 60.0
    vel_noise_h_m_s: float = 0.05
    vel_noise_v_m_s: float = 0.08
    fix_type: int = 3
    satellites: int = 12


GPS_DTYPE = np.dtype(
    [
        ("time_s", "f8"),
        ("lat_deg", "f8"),
        ("lon_deg", "f8"),
        ("alt_m", "f8"),
        ("vel_ned_m_s", "f8", (3,)),
        ("fix_type", "i1"),
        ("eph_m", "f8"),
        ("epv_m", "f8"),
        ("satellites", "i2"),
        ("truth_pos_ned_m", "f8", (3,)),
        ("truth_vel_ned_m_s", "f8", (3,)),
    ]
)


class Gps(Sensor[GpsConfig]):
    """GNSS receiver; ``poll``/``measure`` give GpsSample, ``sample_batch`` a GPS_DTYPE array."""

    config_cls = GpsConfig
    default_name = "gps"
    dtype = GPS_DTYPE

    def _validate(self, cfg: GpsConfig) -> None:
        w = self.where
        check_positive(cfg, w, ("rate_hz", "drift_tau_s"))
        check_nonnegative(cfg, w, (
            "pos_noise_h_m", "pos_noise_v_m", "drift_h_m", "drift_v_m", "vel_noise_h_m_s", "vel_noise_v_m_s",
            "fix_type", "satellites",
        ))
        check_finite(cfg, w, ("home_lat_deg", "home_lon_deg", "home_alt_m"))
        if abs(cfg.home_lat_deg) >= 89.0:
            raise ConfigError(f"'{w}.home_lat_deg' must lie within ±89° (flat-earth model), got {cfg.home_lat_deg}")
        for k in ("fix_type", "satellites"):
            if not isinstance(getattr(cfg, k), int):
                raise ConfigError(f"'{w}.{k}' must be an integer, got {getattr(cfg, k)!r}")

    def _derive(self) -> None:
        c = self.config
        self._a = math.exp(-1.0 / (c.rate_hz * c.drift_tau_s))
        self._drift_sigma = np.array([c.drift_h_m, c.drift_h_m, c.drift_v_m])
        self._q = self._drift_sigma * math.sqrt(1.0 - self._a * self._a)
        self._pos_sigma = np.array([c.pos_noise_h_m, c.pos_noise_h_m, c.pos_noise_v_m])
        self._vel_sigma = np.array([c.vel_noise_h_m_s, c.vel_noise_h_m_s, c.vel_noise_v_m_s])
        self.eph_m = math.hypot(c.pos_noise_h_m, c.drift_h_m)
        self.epv_m = math.hypot(c.pos_noise_v_m, c.drift_v_m)
        self._m, n = _radii(c.home_lat_deg, c.home_alt_m)
        self._n_cos = n * math.cos(math.radians(c.home_lat_deg))
        self._q_l, self._pos_sigma_l = self._q.tolist(), self._pos_sigma.tolist()
        self._vel_sigma_l = self._vel_sigma.tolist()
        if not hasattr(self, "_pk"):  # packed parameters, drift state and noise block of the compiled per-event path
            self._pk = np.zeros(K.GPS_SIZE)
            self._cur = np.zeros(1, dtype=np.int64)
        pk = self._pk
        pk[K.GPS_A] = self._a
        pk[K.GPS_Q:K.GPS_Q + 3] = self._q
        pk[K.GPS_PSIG:K.GPS_PSIG + 3] = self._pos_sigma
        pk[K.GPS_VSIG:K.GPS_VSIG + 3] = self._vel_sigma
        pk[K.GPS_LAT0], pk[K.GPS_LON0], pk[K.GPS_ALT0] = c.home_lat_deg, c.home_lon_deg, c.home_alt_m
        pk[K.GPS_M], pk[K.GPS_NCOS] = self._m, self._n_cos
        pk[K.GPS_FIX] = 1.0 if c.fix_type >= 2 else 0.0

    def _init_state(self) -> None:
        self._drift_l = (self._drift_sigma * self._rngs[0].standard_normal(3)).tolist()
        # position white ×3, velocity ×3, drift innovation ×3
        self._noise = SharedStream(self._rngs[1], self._pk[K.GPS_NOISE:].reshape(BLOCK_ROWS, 9), self._cur, 0)

    @property
    def _drift_l(self) -> list[float]:
        """The correlated position error state [m] as floats, kept in the packed buffer of the compiled path."""
        return self._pk[K.GPS_DRIFT:K.GPS_DRIFT + 3].tolist()

    @_drift_l.setter
    def _drift_l(self, value: list[float]) -> None:
        self._pk[K.GPS_DRIFT:K.GPS_DRIFT + 3] = value

    @property
    def drift_ned_m(self) -> np.ndarray:
        """Current correlated position error [m] (truth, for tests)."""
        return np.array(self._drift_l)

    def measure(self, truth: TruthState) -> GpsSample:
        """One GpsSample: one compiled call (``_kernels.gps_measure``, the scalar formulas of ``_measure_py``).

        Its three vectors are views of one fresh array (as the magnetometer's)."""
        out = np.empty(12)
        if K.gps_measure(truth.state, truth.vel_ned_m_s, self._pk, self._cur, out) < 0:  # noise block used up
            self._noise.refill()
            K.gps_measure(truth.state, truth.vel_ned_m_s, self._pk, self._cur, out)
        c = self.config
        lat, lon, alt = out[0:3].tolist()
        if _GPS_SET is None:
            return GpsSample(truth.time_s, lat, lon, alt, out[3:6], c.fix_type, self.eph_m, self.epv_m, c.satellites,
                             out[6:9], out[9:12])
        s_t, s_lat, s_lon, s_alt, s_v, s_fix, s_eph, s_epv, s_sat, s_tp, s_tv = _GPS_SET
        smp = object.__new__(GpsSample)
        s_t(smp, truth.time_s)
        s_lat(smp, lat)
        s_lon(smp, lon)
        s_alt(smp, alt)
        s_v(smp, out[3:6])
        s_fix(smp, c.fix_type)
        s_eph(smp, self.eph_m)
        s_epv(smp, self.epv_m)
        s_sat(smp, c.satellites)
        s_tp(smp, out[6:9])
        s_tv(smp, out[9:12])
        return smp

    def _measure_py(self, truth: TruthState) -> GpsSample:
        """One GpsSample in plain Python floats (the reference form of the compiled path; same formulas as the
        batch path)."""
        c = self.config
        z = self._noise.row()
        a, q, d = self._a, self._q_l, self._drift_l
        d = [a * d[i] + q[i] * z[6 + i] for i in range(3)]
        self._drift_l = d
        pos = truth.state[PN : PN + 3].tolist()
        vel = truth.vel_ned_m_s.tolist()
        if c.fix_type >= 2:
            ps, vs = self._pos_sigma_l, self._vel_sigma_l
            pm = [pos[i] + d[i] + ps[i] * z[i] for i in range(3)]
            lat = c.home_lat_deg + math.degrees(pm[0] / self._m)
            lon = c.home_lon_deg + math.degrees(pm[1] / self._n_cos)
            alt = c.home_alt_m - pm[2]
            vel_m = np.array([vel[i] + vs[i] * z[3 + i] for i in range(3)])
        else:
            lat = lon = alt = math.nan
            vel_m = np.full(3, math.nan)
        return GpsSample(
            time_s=truth.time_s, lat_deg=lat, lon_deg=lon, alt_m=alt, vel_ned_m_s=vel_m,
            fix_type=c.fix_type, eph_m=self.eph_m, epv_m=self.epv_m, satellites=c.satellites,
            truth_pos_ned_m=np.array(pos), truth_vel_ned_m_s=np.array(vel),
        )

    def _measure_rows(self, batch: TruthBatch, idx: np.ndarray) -> np.ndarray:
        c = self.config
        n = idx.size
        out = np.empty(n, dtype=GPS_DTYPE)
        if n == 0:
            return out
        z = self._noise.take(n)
        drift = np.empty((n, 3))
        from scipy.signal import lfilter  # the batch path only: scipy.signal takes ~1 s to import

        for i in range(3):
            drift[:, i] = lfilter([self._q[i]], [1.0, -self._a], z[:, 6 + i], zi=[self._a * self._drift_l[i]])[0]
        self._drift_l = drift[-1].tolist()
        pos = batch.state[idx, PN : PN + 3]
        vel = batch.vel_ned_m_s[idx]
        if c.fix_type >= 2:
            pm = pos + drift + self._pos_sigma * z[:, 0:3]
            lat = c.home_lat_deg + np.degrees(pm[:, 0] / self._m)
            lon = c.home_lon_deg + np.degrees(pm[:, 1] / self._n_cos)
            alt = c.home_alt_m - pm[:, 2]
            vel_m = vel + self._vel_sigma * z[:, 3:6]
        else:
            lat = lon = alt = np.nan
            vel_m = np.nan
        out["time_s"] = batch.time_s[idx]
        out["lat_deg"], out["lon_deg"], out["alt_m"] = lat, lon, alt
        out["vel_ned_m_s"] = vel_m
        out["fix_type"] = c.fix_type
        out["eph_m"], out["epv_m"] = self.eph_m, self.epv_m
        out["satellites"] = c.satellites
        out["truth_pos_ned_m"] = pos
        out["truth_vel_ned_m_s"] = vel
        return out

    def to_samples(self, arr: np.ndarray) -> list[GpsSample]:
        return [
            GpsSample(
                time_s=float(r["time_s"]), lat_deg=float(r["lat_deg"]), lon_deg=float(r["lon_deg"]),
                alt_m=float(r["alt_m"]), vel_ned_m_s=r["vel_ned_m_s"].copy(), fix_type=int(r["fix_type"]),
                eph_m=float(r["eph_m"]), epv_m=float(r["epv_m"]), satellites=int(r["satellites"]),
                truth_pos_ned_m=r["truth_pos_ned_m"].copy(), truth_vel_ned_m_s=r["truth_vel_ned_m_s"].copy(),
            )
            for r in arr
        ]
