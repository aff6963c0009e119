"""Typed samples between quadlink's stages (estimator -> controller -> mixer -> motor inverse).

Sensor and plant samples live in ``sitl.samples`` (re-exported here); these are the ones quadlink adds.
All are frozen dataclasses with ``time_s`` and units/frames in the field names.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sitl.samples import (  # noqa: F401  (re-exported)
    BaroSample,
    EscCommand,
    GpsSample,
    ImuSample,
    MagSample,
    RangeSample,
    TruthBatch,
    TruthState,
)


@dataclass(frozen=True, slots=True)
class StateEstimate:
    """Estimator output at ``time_s``.

    ``euler_rad`` [phi, theta, psi]; ``rates_frd_rad_s`` bias-corrected (and optionally filtered) gyro;
    ``pd_m`` down position (height = -pd_m) and ``vd_m_s`` down velocity in NED; ``pos_ned_m`` and
    ``vel_ned_m_s`` when horizontal position is observed (GPS/mocap), else NaN; ``gyro_bias_frd_rad_s``,
    ``accel_bias_z_m_s2``; ``cov_diag`` the covariance diagonal in the estimator's own state order
    (``state_names`` says which); ``innovations``/``nis`` the last normalized innovation squared per
    sensor (e.g. {"range": 0.8}); ``rejected`` counts of gated samples per sensor; ``healthy`` False when
    the filter diverged or has not been initialized.
    """

    time_s: float
    euler_rad: np.ndarray
    rates_frd_rad_s: np.ndarray
    pd_m: float
    vd_m_s: float
    quat_wxyz: np.ndarray | None = None
    pos_ned_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    vel_ned_m_s: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    gyro_bias_frd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_bias_z_m_s2: float = 0.0
    cov_diag: np.ndarray = field(default_factory=lambda: np.zeros(0))
    state_names: tuple[str, ...] = ()
    innovations: dict[str, float] = field(default_factory=dict)
    nis: dict[str, float] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    healthy: bool = True


@dataclass(frozen=True, slots=True)
class Setpoint:
    """What the vehicle should do: down position [m] (height = -pd_m), attitude [rad].

    ``pos_ned_m``/``vel_ned_m_s`` are used by the outer position loop when not NaN; otherwise roll and
    pitch are commanded directly.
    """

    time_s: float
    pd_m: float
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    pos_ned_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    vel_ned_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True, slots=True)
class Wrench:
    """Controller output: total thrust along -z_b [N] and body torque FRD [N·m]."""

    time_s: float
    thrust_n: float
    torque_frd_nm: np.ndarray


@dataclass(frozen=True, slots=True)
class MotorThrusts:
    """Mixer output: thrust per rotor [N] (airframe rotor order); ``saturated`` if any limit was hit."""

    time_s: float
    thrust_n: np.ndarray
    saturated: bool = False
