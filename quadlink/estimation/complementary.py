"""Complementary (Mahony-type) attitude filter with an integral gyro-bias estimate.

q̇ = ½·q ⊗ (ω - b̂ + k_p·e),  b̂̇ = -k_i·e, with e = a × v̂: a the measured specific-force direction, v̂ =
R̂ᵀ·(0, 0, -1) the direction predicted from the estimate (both FRD; at rest f = -Rᵀ·(0, 0, g), Beard §5.2).
The tilt correction is skipped when | |f| - g | exceeds ``accel_tol_m_s2``; a magnetometer heading
(``tilt.heading_from_mag``) pulls the yaw about the world z axis. Height as in ``TiltEstimator``.
"""

from __future__ import annotations

import math

import numpy as np

from quadlink.estimation._ekf_kernels import quat_mul_exp
from quadlink.estimation.config import ComplementaryConfig
from quadlink.estimation.lpf import LowPassFilter
from quadlink.estimation.tilt import RangeHeight, SampleRouting, heading_from_mag, tilt_from_accel
from quadlink.samples import BaroSample, GpsSample, ImuSample, MagSample, RangeSample, StateEstimate
from sitl.rotations import euler_to_quat, quat_to_dcm, quat_to_euler, wrap_pi


class ComplementaryFilter(SampleRouting):
    """See the module docstring; same interface as ``Ekf``."""

    name = "complementary"
    state_names = ("phi", "theta", "psi", "bg_x", "bg_y", "bg_z", "pd", "vd")

    def __init__(self, config: ComplementaryConfig | None = None, airframe=None) -> None:
        self.config = c = config or ComplementaryConfig()
        self.gravity_m_s2 = float(getattr(airframe, "gravity_m_s2", 9.80665)) if airframe is not None else 9.80665
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.bias = np.zeros(3)
        self._rates = LowPassFilter(c.gyro_lpf_cutoff_hz, 3)
        self._height = RangeHeight(c.height_lpf_cutoff_hz, c.vd_lpf_cutoff_hz, c.range_max_tilt_rad)
        self._t = math.nan
        self._psi_mag = math.nan
        self.rejected = {"imu_nan": 0, "imu_time": 0, "range_invalid": 0, "mag_nan": 0}

    def predict(self, imu: ImuSample) -> None:
        c = self.config
        g = np.asarray(imu.gyro_frd_rad_s, dtype=float)
        a = np.asarray(imu.accel_frd_m_s2, dtype=float)
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(a)) and math.isfinite(imu.time_s)):
            self.rejected["imu_nan"] += 1
            return
        if not math.isfinite(self._t):  # first sample: seed 000 tilt
            phi, theta = tilt_from_accel(a)
            self.q = euler_to_quat(phi, theta, 0.0)
            self._t = imu.time_s
            self._rates.update(g, imu.time_s)
            return
        dt = imu.time_s - self._t
        if not dt > 0.0:
            self.rejected["imu_time"] += 1
            return
        self._t = imu.time_s
        R = quat_to_dcm(self.q)
        w = g - self.bias
        fn = float(np.linalg.norm(a))
        if abs(fn - self.gravity_m_s2) < c.accel_tol_m_s2:
            e = np.cross(a / fn, -R[2, :])
            w = w + c.tilt_gain_1_s * e
            self.bias -= c.bias_gain_1_s2 * e * dt
        if math.isfinite(self._psi_mag):
            psi = math.atan2(R[1, 0], R[0, 0])
            w = w + c.yaw_gain_1_s * float(wrap_pi(self._psi_mag - psi)) * R[2, :]
        quat_mul_exp(self.q, w[0] * dt, w[1] * dt, w[2] * dt)
        self._rates.update(g - self.bias, imu.time_s)

    def correct(self, sample) -> StateEstimate:
        if isinstance(sample, RangeSample):
            R = quat_to_dcm(self.q)
            if not self._height.update(sample, float(R[2, 2])):
                self.rejected["range_invalid"] += 1
        elif isinstance(sample, MagSample):
            phi, theta, _ = quat_to_euler(self.q)
            psi = heading_from_mag(sample.mag_frd_gauss, phi, theta, self.config.mag_declination_rad)
            if math.isfinite(psi):
                if not math.isfinite(self._psi_mag):  # first heading: snap
                    self.q = euler_to_quat(phi, theta, psi)
                self._psi_mag = psi
            else:
                self.rejected["mag_nan"] += 1
        elif isinstance(sample, ImuSample):
            self.predict(sample)
        elif not isinstance(sample, (BaroSample, GpsSample)):
            raise TypeError(f"ComplementaryFilter cannot use a {type(sample).__name__}")
        return self.estimate()

    def estimate(self) -> StateEstimate:
        return StateEstimate(
            time_s=float(self._t) if math.isfinite(self._t) else 0.0,
            euler_rad=quat_to_euler(self.q),
            rates_frd_rad_s=self._rates.y.copy(),
            pd_m=float(self._height.pd_m),
            vd_m_s=float(self._height.vd_m_s),
            quat_wxyz=self.q.copy(),
            gyro_bias_frd_rad_s=self.bias.copy(),
            cov_diag=np.full(len(self.state_names), np.nan),
            state_names=self.state_names,
            rejected=dict(self.rejected),
            healthy=math.isfinite(self._t),
        )
