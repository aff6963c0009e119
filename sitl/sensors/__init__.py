"""Simulated sensors of the built-in quadrotor: IMU, rangefinder, barometer, magnetometer, GPS, and the suite.

One module per sensor (config dataclass with real-part defaults, own rate, own seeded streams); every
sample carries its truth alongside. ``SensorSuite`` schedules them per event (``poll``) or in batch
(``sample_batch``); see ``sitl.sensors.suite``.
"""

from sitl.sensors._common import EPS_S, Sensor, sensor_seed_sequence
from sitl.sensors.baro import BARO_DTYPE, Baro, BaroConfig
from sitl.sensors.gps import GPS_DTYPE, Gps, GpsConfig, geodetic_to_ned, ned_to_geodetic
from sitl.sensors.imu import IMU_DTYPE, Imu, ImuConfig
from sitl.sensors.magnetometer import MAG_DTYPE, Magnetometer, MagnetometerConfig
from sitl.sensors.rangefinder import RANGE_DTYPE, RANGE_STATUS, Rangefinder, RangefinderConfig, true_range_m
from sitl.sensors.suite import SENSOR_CLASSES, SENSOR_NAMES, SensorSuite
from sitl.sensors.synthetic import synthetic_batch, synthetic_truth

__all__ = [
    "BARO_DTYPE", "EPS_S", "GPS_DTYPE", "IMU_DTYPE", "MAG_DTYPE", "RANGE_DTYPE", "RANGE_STATUS",
    "SENSOR_CLASSES", "SENSOR_NAMES", "Baro", "BaroConfig", "Gps", "GpsConfig", "Imu", "ImuConfig",
    "Magnetometer", "MagnetometerConfig", "Rangefinder", "RangefinderConfig", "Sensor", "SensorSuite",
    "geodetic_to_ned", "ned_to_geodetic", "sensor_seed_sequence", "synthetic_batch",
    "synthetic_truth", "true_range_m",
]
