"""Estimator settings: dataclasses built strictly from ``quadlink/config/estimator.toml`` (unknown keys are errors).

The TOML holds one table per estimator (``[ekf]``, ``[tilt]``, ``[complementary]``); ``load_config(name,
overrides)`` merges a dict of overrides over the file's table and builds the dataclass with
``sitl.config.from_table``.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sitl.config import ConfigError, from_table

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parent.parent / "config" / "estimator.toml"


@dataclass(frozen=True)
class EkfConfig:
    """Error-state EKF (``quadlink.estimation.ekf.Ekf``). Noise densities are continuous-time (per √Hz)."""

    accel_model: str = "drag"  # "drag" (multirotor rotor-drag model, Beard §5.2) | "gravity"
    init_time_s: float = 0.15  # accelerometer averaging window for the initial tilt (seed 000)
    dt_max_s: float = 0.005  # prediction substep (Beard Algorithm 2: N = ceil(T / dt_max))
    max_gap_s: float = 0.5  # IMU gaps longer than this are counted ("imu_gap") but still propagated
    gyro_noise_density_rad_s_rthz: float = 0.005
    gyro_bias_rw_rad_s2_rthz: float = 1.0e-4
    accel_noise_density_m_s2_rthz: float = 0.02  # f_z as the prediction input (and all axes in gravity mode)
    drag_model_noise_m_s2_rthz: float = 0.15  # horizontal acceleration model error in drag mode (gusts)
    accel_bias_rw_m_s3_rthz: float = 1.0e-3
    baro_bias_rw_m_s_rthz: float = 0.02
    estimate_wind: bool = True  # horizontal wind states (the rotor drag sees the air-relative velocity)
    wind_rw_m_s_rthz: float = 0.5
    init_wind_sigma_m_s: float = 1.0
    rotor_drag_coeff_1_s: float = 0.0  # c0 in f_xy = -c0·sqrt(T/T_hover)·v_b; 0 -> from the airframe
    accel_every: int = 4  # accelerometer correction on the mean of this many IMU samples
    accel_noise_sigma_m_s2: float = 0.1  # per-sample accelerometer noise
    accel_drag_model_sigma_m_s2: float = 0.1  # drag model error (does not average down)
    accel_gravity_model_sigma_m_s2: float = 0.5  # gravity-direction model error (unmodelled acceleration)
    accel_norm_inflation: float = 3.0  # gravity mode: σ += k·| |f| - g |
    accel_gate_probability: float = 0.9999
    accel_gate_reset_count: int = 400  # after this many consecutive rejections the next one is forced
    gate_probability: float = 0.999  # χ² gate of range, baro, mag, GPS
    gate_reset_count: int = 25
    range_sigma_m: float = 0.05
    range_max_tilt_rad: float = 0.7
    baro_sigma_m: float = 0.5
    mag_heading_sigma_rad: float = 0.05
    mag_declination_rad: float = 0.05236  # sitl default location (Zurich, 3° E)
    gps_vel_sigma_m_s: float = 0.2
    gps_pos_sigma_min_m: float = 0.3
    gps_timeout_s: float = 2.0  # pos_ned_m is reported (not NaN) within this time after a GPS fusion
    init_att_sigma_rad: float = 0.05
    init_yaw_sigma_rad: float = 0.1
    init_gyro_bias_sigma_rad_s: float = 0.02
    init_gyro_bias_rest_sigma_rad_s: float = 0.003  # when the initial window was at rest
    init_height_sigma_m: float = 0.5
    init_vel_sigma_m_s: float = 0.1
    init_accel_bias_sigma_m_s2: float = 0.2
    rest_accel_tol_m_s2: float = 0.3  # "at rest": | |mean f| - g | below this, ...
    rest_gyro_max_rad_s: float = 0.05  # ... |mean gyro - bias| below this (init window: seeds the bias), ...
    rest_accel_std_m_s2: float = 0.5  # ... accelerometer std below this ...
    rest_speed_max_m_s: float = 0.5  # ... estimated speed below this (over rest_window_s) ...
    rest_max_height_m: float = 0.3  # ... and height -p_d below this (on or near the ground)
    rest_window_s: float = 0.2
    rest_detection: bool = True  # at rest: propagate with the measured f, gravity + zero-velocity corrections
    rest_velocity_sigma_m_s: float = 0.05
    rest_accel_model_sigma_m_s2: float = 0.05
    gyro_spike_jump_rad_s: float = 3.0  # per-sample jump; 3 rad/s in 2 ms is ~1500 rad/s², not a vehicle
    accel_spike_jump_m_s2: float = 20.0
    spike_max_consecutive: int = 3
    horizontal_pos_var_ceiling_m2: float = 1.0e4
    vel_var_ceiling_m2_s2: float = 1.0e4
    cov_floor: float = 1.0e-12
    rate_lpf_cutoff_hz: float = 0.0  # 0: rates are the bias-corrected gyro; > 0: Beard eq. 45 LPF
    health_att_sigma_max_rad: float = 0.3


@dataclass(frozen=True)
class TiltConfig:
    """Accelerometer tilt (seed 000) + gyro LPF (Beard eqs. 45-48) + rangefinder height."""

    gyro_lpf_cutoff_hz: float = 30.0
    accel_lpf_cutoff_hz: float = 5.0
    height_lpf_cutoff_hz: float = 10.0
    vd_lpf_cutoff_hz: float = 3.0
    range_max_tilt_rad: float = 0.7
    mag_declination_rad: float = 0.05236  # sitl default location (Zurich, 3° E)


@dataclass(frozen=True)
class ComplementaryConfig:
    """Complementary filter: gyro integration corrected towards the accelerometer tilt and mag heading."""

    tilt_gain_1_s: float = 1.0  # crossover of the tilt correction [rad/s]
    yaw_gain_1_s: float = 0.5
    bias_gain_1_s2: float = 0.1  # integral gain of the gyro bias estimate
    accel_tol_m_s2: float = 1.0  # no tilt correction when | |f| - g | exceeds this
    gyro_lpf_cutoff_hz: float = 30.0
    height_lpf_cutoff_hz: float = 10.0
    vd_lpf_cutoff_hz: float = 3.0
    range_max_tilt_rad: float = 0.7
    mag_declination_rad: float = 0.05236  # sitl default location (Zurich, 3° E)


CONFIG_CLASSES: dict[str, type] = {"ekf": EkfConfig, "tilt": TiltConfig, "complementary": ComplementaryConfig}


def read_config_file(path: str | Path = DEFAULT_CONFIG_PATH) -> dict[str, Any]:
    """The parsed estimator TOML; unknown top-level tables are errors."""
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"estimator config {path}: not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(CONFIG_CLASSES))
    if unknown:
        raise ConfigError(f"unknown key '{unknown[0]}' in {path} (known tables: {', '.join(CONFIG_CLASSES)})")
    return data


def load_config(name: str, overrides: dict[str, Any] | None = None, path: str | Path = DEFAULT_CONFIG_PATH):
    """Settings of estimator ``name``: the TOML table, then ``overrides`` on top (strict keys)."""
    if name not in CONFIG_CLASSES:
        raise ConfigError(f"unknown estimator '{name}' (known: {', '.join(CONFIG_CLASSES)})")
    table = dict(read_config_file(path).get(name, {}))
    overrides = dict(overrides or {})
    if name in overrides and isinstance(overrides[name], dict):  # {"ekf": {...}} form
        overrides = dict(overrides[name])
    table.update(overrides)
    cfg = from_table(CONFIG_CLASSES[name], table, f"estimator.{name}")
    if isinstance(cfg, EkfConfig) and cfg.accel_model not in ("drag", "gravity"):
        raise ConfigError(f"estimator.ekf.accel_model: must be 'drag' or 'gravity', got {cfg.accel_model!r}")
    return cfg
