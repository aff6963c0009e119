"""Row channels of the closed loop's high-rate samples: one CDR row schema per sample dataclass.

The loop logs IMU, baro, magnetometer, GPS and rangefinder samples, estimates, setpoints, wrenches, motor
thrusts, ESC commands and plant truth as fixed-size ROS 2 CDR rows (``quadlink.log.rows``) instead of JSON: ~10x
cheaper per message, read by Foxglove, and decoded by ``quadlink.log.reader`` into the dict the JSON channel
gave (the field names are the dataclass's, arrays as lists, a None truth array as NaNs; the estimate row is
rebuilt into the ``StateEstimate`` dict, the range status code into its name), so every consumer — replay,
report, ``quadlink estimate``, ``quadlink log`` — reads both.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from quadlink.log.rows import RowSchema

RANGE_ROW_TYPE = "quadlink_msgs/msg/RangeSample"


def _range_status() -> tuple[str, ...]:
    """``sitl.sensors.rangefinder.RANGE_STATUS`` (imported when needed: the writer process does without sitl)."""
    from sitl.sensors.rangefinder import RANGE_STATUS

    return RANGE_STATUS

# topic -> (ROS 2 type name, fields as (name, ros2 type, count); "n" = one per rotor)
_LAYOUTS: dict[str, tuple[str, tuple[tuple[str, str, int | str], ...]]] = {
    "/sensors/imu": ("quadlink_msgs/msg/ImuSample", (
        ("time_s", "float64", 1), ("gyro_frd_rad_s", "float64", 3), ("accel_frd_m_s2", "float64", 3),
        ("temperature_c", "float64", 1), ("truth_gyro_frd_rad_s", "float64", 3),
        ("truth_accel_frd_m_s2", "float64", 3), ("truth_spike", "bool", 1))),
    "/control/setpoint": ("quadlink_msgs/msg/Setpoint", (
        ("time_s", "float64", 1), ("pd_m", "float64", 1), ("roll_rad", "float64", 1), ("pitch_rad", "float64", 1),
        ("yaw_rad", "float64", 1), ("pos_ned_m", "float64", 3), ("vel_ned_m_s", "float64", 3))),
    "/control/wrench": ("quadlink_msgs/msg/Wrench", (
        ("time_s", "float64", 1), ("thrust_n", "float64", 1), ("torque_frd_nm", "float64", 3))),
    "/motors/thrust": ("quadlink_msgs/msg/MotorThrusts", (
        ("time_s", "float64", 1), ("thrust_n", "float64", "n"), ("saturated", "bool", 1))),
    "/motors/command": ("quadlink_msgs/msg/EscCommand", (("time_s", "float64", 1), ("cmd_us", "float64", "n"))),
    "/truth/state": ("quadlink_msgs/msg/TruthState", (
        ("time_s", "float64", 1), ("state", "float64", 12), ("quat_wxyz", "float64", 4),
        ("vel_ned_m_s", "float64", 3), ("accel_ned_m_s2", "float64", 3), ("specific_force_frd_m_s2", "float64", 3),
        ("motor_thrust_n", "float64", "n"), ("wind_ned_m_s", "float64", 3), ("on_ground", "bool", 1))),
    "/sensors/baro": ("quadlink_msgs/msg/BaroSample", (
        ("time_s", "float64", 1), ("pressure_hpa", "float64", 1), ("temperature_c", "float64", 1),
        ("pressure_altitude_m", "float64", 1), ("truth_pressure_hpa", "float64", 1))),
    "/sensors/mag": ("quadlink_msgs/msg/MagSample", (
        ("time_s", "float64", 1), ("mag_frd_gauss", "float64", 3), ("truth_mag_frd_gauss", "float64", 3))),
    "/sensors/gps": ("quadlink_msgs/msg/GpsSample", (
        ("time_s", "float64", 1), ("lat_deg", "float64", 1), ("lon_deg", "float64", 1), ("alt_m", "float64", 1),
        ("vel_ned_m_s", "float64", 3), ("fix_type", "int32", 1), ("eph_m", "float64", 1), ("epv_m", "float64", 1),
        ("satellites", "int32", 1), ("truth_pos_ned_m", "float64", 3), ("truth_vel_ned_m_s", "float64", 3))),
    "/sensors/range": (RANGE_ROW_TYPE, (
        ("time_s", "float64", 1), ("range_m", "float64", 1), ("valid", "bool", 1), ("status_code", "uint8", 1),
        ("min_range_m", "float64", 1), ("max_range_m", "float64", 1), ("truth_range_m", "float64", 1),
        ("truth_outlier", "bool", 1))),
}
ESTIMATE_ROW_TYPE = "quadlink_msgs/msg/EstimateRow"
SENSOR_ROW_TOPICS = ("/sensors/baro", "/sensors/mag", "/sensors/gps", "/sensors/range")
_NAN3 = (math.nan, math.nan, math.nan)


def _vec(v: Any) -> list[float]:
    return _NAN3 if v is None else v.tolist()


def sensor_rows(topic: str, samples: list[Any]) -> np.ndarray:
    """Rows (n, width) of the ``/sensors/baro|mag|gps|range`` samples (a None truth array -> NaNs; the range
    status as its ``sitl.sensors.rangefinder.RANGE_STATUS`` index)."""
    if topic == "/sensors/baro":
        vals = [(s.time_s, s.pressure_hpa, s.temperature_c, s.pressure_altitude_m, s.truth_pressure_hpa)
                for s in samples]
    elif topic == "/sensors/mag":
        vals = [(s.time_s, *s.mag_frd_gauss.tolist(), *_vec(s.truth_mag_frd_gauss)) for s in samples]
    elif topic == "/sensors/gps":
        vals = [(s.time_s, s.lat_deg, s.lon_deg, s.alt_m, *s.vel_ned_m_s.tolist(), s.fix_type, s.eph_m, s.epv_m,
                 s.satellites, *_vec(s.truth_pos_ned_m), *_vec(s.truth_vel_ned_m_s)) for s in samples]
    elif topic == "/sensors/range":
        code = {name: i for i, name in enumerate(_range_status())}
        vals = [(s.time_s, s.range_m, s.valid, code.get(s.status, 255), s.min_range_m, s.max_range_m,
                 s.truth_range_m, s.truth_outlier) for s in samples]
    else:
        raise KeyError(f"{topic}: not a sensor row topic ({', '.join(SENSOR_ROW_TOPICS)})")
    return np.array(vals, dtype=float).reshape(len(samples), -1)


def range_status_name(code: int) -> str:
    """A range row's ``status_code`` as its ``RangeSample.status`` ("code N" for one this version does not know)."""
    names = _range_status()
    return names[code] if 0 <= code < len(names) else f"code {code}"


def sensor_samples(topic: str, c: dict[str, np.ndarray]) -> list[Any]:
    """``sensor_rows``' inverse: the sample dataclasses of a decoded sensor row table (``RowSchema.decode``
    columns), what the run's sensor models produced (a NaN truth array stays NaN)."""
    from quadlink.samples import BaroSample, GpsSample, MagSample, RangeSample

    t = c["time_s"].tolist()
    if topic == "/sensors/baro":
        return [BaroSample(*v) for v in zip(t, c["pressure_hpa"].tolist(), c["temperature_c"].tolist(),
                                            c["pressure_altitude_m"].tolist(), c["truth_pressure_hpa"].tolist(),
                                            strict=True)]
    if topic == "/sensors/mag":
        return [MagSample(ti, m, tm) for ti, m, tm in zip(t, c["mag_frd_gauss"], c["truth_mag_frd_gauss"], strict=True)]
    if topic == "/sensors/gps":
        cols = zip(t, c["lat_deg"].tolist(), c["lon_deg"].tolist(), c["alt_m"].tolist(), c["vel_ned_m_s"],
                   c["fix_type"].tolist(), c["eph_m"].tolist(), c["epv_m"].tolist(), c["satellites"].tolist(),
                   c["truth_pos_ned_m"], c["truth_vel_ned_m_s"], strict=True)
        return [GpsSample(ti, la, lo, al, v, int(fx), eh, ev, int(sa), tp, tv)
                for ti, la, lo, al, v, fx, eh, ev, sa, tp, tv in cols]
    cols = zip(t, c["range_m"].tolist(), c["valid"].tolist(), c["status_code"].tolist(), c["min_range_m"].tolist(),
               c["max_range_m"].tolist(), c["truth_range_m"].tolist(), c["truth_outlier"].tolist(), strict=True)
    return [RangeSample(ti, r, bool(v), range_status_name(k), lo, hi, tr, bool(o))
            for ti, r, v, k, lo, hi, tr, o in cols]


def range_dict_from_row(d: dict) -> dict:
    """A decoded range row as the JSON ``RangeSample`` message (``status_code`` back to ``status``)."""
    code = d.pop("status_code")
    out = {"time_s": d["time_s"], "range_m": d["range_m"], "valid": d["valid"], "status": range_status_name(code)}
    out.update(d)
    return out
ROW_TOPICS = (*_LAYOUTS, "/estimate/state")


def estimate_row_schema() -> RowSchema:
    """``/estimate/state`` as the flat ``Ekf.estimate_row`` (``quadlink.estimation.estimate_row.ROW_NAMES``,
    every value a float64: NaN for "none yet"); readers decode it back to the ``StateEstimate`` dict."""
    from quadlink.estimation.estimate_row import ROW_NAMES

    return RowSchema(ESTIMATE_ROW_TYPE, [(n, "float64", 1) for n in ROW_NAMES])


def estimate_dict_from_row(d: dict) -> dict:
    """A decoded ``EstimateRow`` message as the JSON ``/estimate/state`` message of the same estimate (the
    ``StateEstimate`` fields, NaN as None), so replay, reports and ``quadlink estimate`` read both forms."""
    import orjson

    from quadlink.estimation.estimate_row import ROW_NAMES, state_estimate_from_row
    from quadlink.log.writer import encoder_for
    from quadlink.samples import StateEstimate

    row = np.array([d[n] for n in ROW_NAMES], dtype=float)
    return orjson.loads(encoder_for(StateEstimate)(state_estimate_from_row(row)))


def sample_row_schema(topic: str, n_rotors: int) -> RowSchema:
    """The row schema of ``topic`` (one of ``ROW_TOPICS``) for an airframe with ``n_rotors``."""
    if topic == "/estimate/state":
        return estimate_row_schema()
    name, fields = _LAYOUTS[topic]
    return RowSchema(name, [(f, t, n_rotors if c == "n" else c) for f, t, c in fields])


def truth_row_index(n_rotors: int) -> np.ndarray:
    """Columns of a ``sitl.plant`` truth row (``R_*`` layout) in ``/truth/state`` row order (time first)."""
    from sitl import _kernels as K

    return np.r_[K.R_T, K.R_X:K.R_SF + 3, K.R_F:K.R_F + n_rotors, K.R_WIND:K.R_WIND + 3, K.R_GND].astype(np.intp)
