"""Typed samples that flow from the plant and its sensors to the rest of quadlink.

Small frozen dataclasses with a timestamp ``time_s`` (simulated or link time, seconds) and units and
frames in the field names. Every sensor sample carries its noise-free truth alongside (``truth_*``) so
estimator error can be measured without a second bookkeeping path.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Indices into the 12-element state vector [pn, pe, pd, u, v, w, phi, theta, psi, p, q, r].
PN, PE, PD, U, V, W, PHI, THETA, PSI, P, Q, R = range(12)
STATE_NAMES = ("pn", "pe", "pd", "u", "v", "w", "phi", "theta", "psi", "p", "q", "r")


@dataclass(frozen=True, slots=True)
class TruthState:
    """Ground truth of the plant at ``time_s``.

    ``state`` is the 12-vector of Beard eqs. 16-19 (position NED [m], velocity FRD [m/s], ZYX Euler
    [rad], body rates FRD [rad/s]); ``quat_wxyz`` the attitude the plant integrates (body -> NED).
    """

    time_s: float
    state: np.ndarray
    quat_wxyz: np.ndarray
    vel_ned_m_s: np.ndarray
    accel_ned_m_s2: np.ndarray
    specific_force_frd_m_s2: np.ndarray
    motor_thrust_n: np.ndarray
    wind_ned_m_s: np.ndarray
    on_ground: bool = False


@dataclass(frozen=True, slots=True)
class EscCommand:
    """ESC command per motor [µs], in the airframe's rotor order."""

    time_s: float
    cmd_us: np.ndarray


@dataclass(frozen=True, slots=True)
class ImuSample:
    """Gyro [rad/s] and accelerometer specific force [m/s^2], both FRD (Beard §5.1-5.2)."""

    time_s: float
    gyro_frd_rad_s: np.ndarray
    accel_frd_m_s2: np.ndarray
    temperature_c: float = 25.0
    truth_gyro_frd_rad_s: np.ndarray | None = None
    truth_accel_frd_m_s2: np.ndarray | None = None
    truth_spike: bool = False  # an injected fault spike is in this sample (truth side: not for estimators)


@dataclass(frozen=True, slots=True)
class RangeSample:
    """Down-facing rangefinder. ``range_m`` is NaN when ``valid`` is False (``status`` says why)."""

    time_s: float
    range_m: float
    valid: bool
    status: str = "ok"  # "ok" | "out_of_range" | "dropout"
    min_range_m: float = 0.05
    max_range_m: float = 8.0
    truth_range_m: float = float("nan")
    truth_outlier: bool = False  # range_m is an injected spurious value (truth side: not for estimators)


@dataclass(frozen=True, slots=True)
class BaroSample:
    """Static pressure [hPa] and temperature [degC] (ISA), plus the pressure altitude it implies [m]."""

    time_s: float
    pressure_hpa: float
    temperature_c: float
    pressure_altitude_m: float
    truth_pressure_hpa: float = float("nan")


@dataclass(frozen=True, slots=True)
class MagSample:
    """Magnetic field in the body frame [gauss], FRD."""

    time_s: float
    mag_frd_gauss: np.ndarray
    truth_mag_frd_gauss: np.ndarray | None = None


@dataclass(frozen=True, slots=True)
class GpsSample:
    """GNSS fix: WGS84 lat/lon [deg], altitude AMSL [m], NED velocity [m/s]."""

    time_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned_m_s: np.ndarray
    fix_type: int = 3
    eph_m: float = 1.0
    epv_m: float = 1.5
    satellites: int = 12
    truth_pos_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    truth_vel_ned_m_s: np.ndarray | None = None


@dataclass(frozen=True, slots=True)
class TruthBatch:
    """Truth of an open-loop run recorded at ``record_hz`` (the batch path: no Python object per step).

    Arrays have one row per record time: ``time_s`` (N,), ``state`` (N, 12), ``quat_wxyz`` (N, 4),
    ``vel_ned_m_s`` (N, 3), ``accel_ned_m_s2`` (N, 3), ``specific_force_frd_m_s2`` (N, 3),
    ``motor_thrust_n`` (N, n_rotors), ``wind_ned_m_s`` (N, 3), ``on_ground`` (N,) bool.
    """

    time_s: np.ndarray
    state: np.ndarray
    quat_wxyz: np.ndarray
    vel_ned_m_s: np.ndarray
    accel_ned_m_s2: np.ndarray
    specific_force_frd_m_s2: np.ndarray
    motor_thrust_n: np.ndarray
    wind_ned_m_s: np.ndarray
    on_ground: np.ndarray

    def at(self, i: int) -> TruthState:
        """Row ``i`` as a TruthState."""
        return TruthState(
            time_s=float(self.time_s[i]), state=self.state[i], quat_wxyz=self.quat_wxyz[i],
            vel_ned_m_s=self.vel_ned_m_s[i], accel_ned_m_s2=self.accel_ned_m_s2[i],
            specific_force_frd_m_s2=self.specific_force_frd_m_s2[i], motor_thrust_n=self.motor_thrust_n[i],
            wind_ned_m_s=self.wind_ned_m_s[i], on_ground=bool(self.on_ground[i]),
        )
