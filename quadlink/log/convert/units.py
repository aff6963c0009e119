"""Unit and frame conversions of imported autopilot logs — the ONE place they happen.

Sources (checked against the formats' own definitions):
* PX4 ULog ``sensor_combined``: ``gyro_rad`` [rad/s], ``accelerometer_m_s2`` [m/s²], both FRD;
  ``magnetometer_ga`` [gauss]; ``vehicle_air_data.baro_pressure_pa`` [Pa]; ``sensor_baro.pressure``
  [Pa]; ``vehicle_attitude.q`` [w, x, y, z] body FRD -> NED; timestamps [µs] since boot.
* ArduPilot DataFlash: ``IMU.GyrX`` [rad/s], ``IMU.AccX`` [m/s²] FRD; ``MAG.MagX`` [mGauss];
  ``BARO.Press`` [Pa]; ``ATT.Roll/Pitch/Yaw``, ``NKF1``/``XKF1`` and ``SIM`` angles [deg]; ``TimeUS`` [µs].
* MAVLink: ``HIGHRES_IMU``/``HIL_SENSOR`` SI (gauss, hPa); ``SCALED_IMU*`` acc [mG], gyro [mrad/s],
  mag [mgauss]; ``SCALED_PRESSURE*.press_abs`` [hPa], ``temperature`` [cdegC];
  ``DISTANCE_SENSOR`` [cm]; ``GPS_RAW_INT`` lat/lon [degE7], alt [mm], vel [cm/s], eph [cm];
  ``time_boot_ms`` [ms], ``time_usec`` [µs].
"""

from __future__ import annotations

import math

import numpy as np

from sitl.airframe import GRAVITY_M_S2
from sitl.environment import isa, isa_altitude_m

US = 1e-6
MS = 1e-3
DEG = math.pi / 180.0
MGAUSS_TO_GAUSS = 1e-3
MG_TO_M_S2 = GRAVITY_M_S2 * 1e-3
MRAD_TO_RAD = 1e-3
CM_TO_M = 1e-2
MM_TO_M = 1e-3
DEGE7 = 1e-7
PA_TO_HPA = 1e-2
CDEGC_TO_DEGC = 1e-2


def hpa_from_pressure_altitude(alt_m: float) -> float:
    """Static pressure [hPa] that an ISA pressure altitude [m] implies (logs that store only altitude)."""
    return float(isa(float(alt_m))[0]) * PA_TO_HPA


def pressure_altitude_m(pressure_hpa: float) -> float:
    """ISA pressure altitude [m] of a static pressure [hPa]."""
    return float(isa_altitude_m(pressure_hpa * 100.0))


def quat_to_euler_wxyz(q: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler (roll, pitch, yaw) [rad] of a body->NED quaternion [w, x, y, z]."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n or not math.isfinite(n):
        return math.nan, math.nan, math.nan
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
