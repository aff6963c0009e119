"""Quadrotor-consistent synthetic sensor streams for the estimator tests and ``scripts/bench_estimation.py``.

A small kinematic generator, not the full plant: the attitude follows a prescribed smooth ZYX Euler
profile (body rates from the inverse of Beard eq. 14), the thrust holds the altitude, and the
translational motion obeys v̇ = R·f + g·e3 with the specific force a multirotor's accelerometer really
sees (Beard §5.2 plus linear rotor drag): f = (-c·u, -c·v, -T/m), c = c0·sqrt(T/T_hover). The IMU
reports the mean rate and mean specific force over each sample interval (like a delta-angle/velocity
IMU), plus white noise (σ = N·√f_s) and a constant gyro bias. Range, baro and magnetometer samples are
derived from the same truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from quadlink.samples import BaroSample, ImuSample, MagSample, RangeSample
from sitl.rotations import euler_to_dcm, euler_to_quat

GRAVITY = 9.80665
DEFAULT_MAG_NED_GAUSS = np.array([0.2138, 0.0112, 0.4296])  # ~Zurich: 0.48 G, inclination 63.5°, decl. 3°


@dataclass(frozen=True)
class SyntheticStream:
    """IMU rows at ``time_s`` and truth at the same times, plus optional range/baro/mag rows."""

    name: str
    time_s: np.ndarray
    gyro_frd_rad_s: np.ndarray
    accel_frd_m_s2: np.ndarray
    truth_euler_rad: np.ndarray
    truth_rates_frd_rad_s: np.ndarray
    truth_pos_ned_m: np.ndarray
    truth_vel_ned_m_s: np.ndarray
    gyro_bias_frd_rad_s: np.ndarray
    range_time_s: np.ndarray
    range_m: np.ndarray
    baro_time_s: np.ndarray
    baro_alt_m: np.ndarray
    mag_time_s: np.ndarray
    mag_frd_gauss: np.ndarray

    @property
    def imu_hz(self) -> float:
        return float(1.0 / np.median(np.diff(self.time_s)))

    def imu_samples(self) -> list[ImuSample]:
        return [ImuSample(float(t), g, a) for t, g, a in zip(self.time_s, self.gyro_frd_rad_s, self.accel_frd_m_s2,
                                                             strict=True)]

    def samples(self, imu: bool = True, range_: bool = True, baro: bool = True, mag: bool = True) -> list:
        """All samples merged in time order (IMU first at equal times)."""
        out: list[tuple[float, int, object]] = []
        if imu:
            out += [(s.time_s, 0, s) for s in self.imu_samples()]
        if range_:
            out += [(float(t), 1, RangeSample(float(t), float(r), True)) for t, r in zip(self.range_time_s,
                                                                                      self.range_m, strict=True)]
        if baro:
            out += [(float(t), 2, BaroSample(float(t), float("nan"), 15.0, float(h)))
                    for t, h in zip(self.baro_time_s, self.baro_alt_m, strict=True)]
        if mag:
            out += [(float(t), 3, MagSample(float(t), m)) for t, m in zip(self.mag_time_s, self.mag_frd_gauss,
                                                                          strict=True)]
        out.sort(key=lambda x: (x[0], x[1]))
        return [s for _, _, s in out]


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)


def _profile(t: np.ndarray, knots: list[tuple[float, float, float, float, float]]) -> np.ndarray:
    """Euler angles (N, 3) through ``knots`` = (t_start, t_end, phi, theta, psi): quintic blend to each target."""
    e = np.zeros((t.size, 3))
    cur = np.zeros(3)
    for t0, t1, *target in knots:
        target = np.asarray(target, dtype=float)
        s = _smoothstep((t - t0) / max(t1 - t0, 1e-9))[:, None]
        mask = t >= t0
        e[mask] = (cur + s * (target - cur))[mask]
        cur = target
    return e


@njit(cache=True)
def _integrate(euler, rates, h, mass_kg, c0, pd_ref, kp, kd, wind, f_out, pos_out, vel_out):
    """Translational motion on the fine grid: altitude-holding thrust, linear rotor drag (see module doc)."""
    n = euler.shape[0]
    p = np.array([0.0, 0.0, pd_ref])
    v = np.zeros(3)
    R = np.empty((3, 3))
    for i in range(n):
        cf, sf = math.cos(euler[i, 0]), math.sin(euler[i, 0])
        ct, st = math.cos(euler[i, 1]), math.sin(euler[i, 1])
        cp, sp = math.cos(euler[i, 2]), math.sin(euler[i, 2])
        R[0, 0], R[0, 1], R[0, 2] = ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp
        R[1, 0], R[1, 1], R[1, 2] = ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp
        R[2, 0], R[2, 1], R[2, 2] = -st, sf * ct, cf * ct
        an, ae, ad = v[0] - wind[0], v[1] - wind[1], v[2] - wind[2]  # rotor drag sees the air velocity
        vbx = R[0, 0] * an + R[1, 0] * ae + R[2, 0] * ad
        vby = R[0, 1] * an + R[1, 1] * ae + R[2, 1] * ad
        thrust = mass_kg * (GRAVITY + kp * (p[2] - pd_ref) + kd * v[2]) / R[2, 2]
        if thrust < 0.0:
            thrust = 0.0
        c = c0 * math.sqrt(thrust / (mass_kg * GRAVITY))
        f = np.array([-c * vbx, -c * vby, -thrust / mass_kg])
        a = R @ f
        a[2] += GRAVITY
        for k in range(3):
            f_out[i, k] = f[k]
            pos_out[i, k] = p[k]
            vel_out[i, k] = v[k]
        v += a * h
        p += v * h


def generate(knots, duration_s: float, *, name: str = "custom", imu_hz: float = 400.0, oversample: int = 8,
             seed: int = 0, gyro_noise_density_rad_s_rthz: float = 0.005, accel_sigma_m_s2: float = 0.05,
             gyro_bias_frd_rad_s=(0.01, -0.01, 0.01), drag_coeff_1_s: float = 0.2667, mass_kg: float = 1.2,
             height_m: float = 2.0, range_hz: float = 25.0, range_sigma_m: float = 0.02, baro_hz: float = 50.0,
             baro_sigma_m: float = 0.3, mag_hz: float = 50.0, mag_sigma_gauss: float = 0.003,
             mag_ned_gauss: np.ndarray = DEFAULT_MAG_NED_GAUSS, wind_ned_m_s=(0.0, 0.0, 0.0)) -> SyntheticStream:
    """Stream of ``duration_s`` through the Euler ``knots`` (see ``_profile``); defaults as in the bench brief."""
    rng = np.random.default_rng(seed)
    h = 1.0 / (imu_hz * oversample)
    nf = int(round(duration_s / h)) + 1
    tf = np.arange(nf) * h
    eul = _profile(tf, knots)
    deul = np.gradient(eul, h, axis=0)
    phi, theta = eul[:, 0], eul[:, 1]
    # body rates from Euler rates: inverse of Beard eq. 14
    p = deul[:, 0] - np.sin(theta) * deul[:, 2]
    q = np.cos(phi) * deul[:, 1] + np.sin(phi) * np.cos(theta) * deul[:, 2]
    r = -np.sin(phi) * deul[:, 1] + np.cos(phi) * np.cos(theta) * deul[:, 2]
    rates = np.column_stack([p, q, r])
    f = np.zeros((nf, 3))
    pos = np.zeros((nf, 3))
    vel = np.zeros((nf, 3))
    _integrate(eul, rates, h, mass_kg, drag_coeff_1_s, -height_m, 4.0, 4.0, np.asarray(wind_ned_m_s, dtype=float),
               f, pos, vel)
    # IMU sample k at t_k = k/imu_hz reports the means over (t_{k-1}, t_k]
    n = (nf - 1) // oversample
    idx = np.arange(1, n + 1) * oversample
    w = np.arange(1, oversample + 1)
    win = idx[:, None] - oversample + w[None, :]
    gyro_mean = rates[win].mean(axis=1)
    f_mean = f[win].mean(axis=1)
    t = tf[idx]
    bias = np.asarray(gyro_bias_frd_rad_s, dtype=float)
    gyro = gyro_mean + bias + gyro_noise_density_rad_s_rthz * math.sqrt(imu_hz) * rng.standard_normal((n, 3))
    accel = f_mean + accel_sigma_m_s2 * rng.standard_normal((n, 3))

    def at(rate_hz: float) -> np.ndarray:
        step = max(1, int(round(imu_hz / rate_hz)))
        return np.arange(step - 1, n, step)

    ir = at(range_hz)
    r22 = np.cos(eul[idx[ir], 0]) * np.cos(eul[idx[ir], 1])
    range_m = -pos[idx[ir], 2] / r22 + range_sigma_m * rng.standard_normal(ir.size)
    ib = at(baro_hz)
    baro = 400.0 - pos[idx[ib], 2] + baro_sigma_m * rng.standard_normal(ib.size)
    im = at(mag_hz)
    mag = np.array([euler_to_dcm(*eul[idx[i]]).T @ mag_ned_gauss for i in im])
    mag += mag_sigma_gauss * rng.standard_normal(mag.shape)
    return SyntheticStream(
        name=name, time_s=t, gyro_frd_rad_s=gyro, accel_frd_m_s2=accel, truth_euler_rad=eul[idx],
        truth_rates_frd_rad_s=rates[idx], truth_pos_ned_m=pos[idx], truth_vel_ned_m_s=vel[idx],
        gyro_bias_frd_rad_s=bias, range_time_s=t[ir], range_m=range_m, baro_time_s=t[ib], baro_alt_m=baro,
        mag_time_s=t[im], mag_frd_gauss=mag,
    )


def maneuver_knots(duration_s: float, seed: int = 0, hover_s: float = 3.0, max_tilt_deg: float = 30.0,
                   period_s: float = 3.0, transition_s: float = 1.0):
    """Roll and pitch to random targets in ±``max_tilt_deg`` and yaw turns of up to ±120°, every ``period_s``."""
    rng = np.random.default_rng(seed + 1000)
    knots = []
    psi = 0.0
    t = hover_s
    lim = math.radians(max_tilt_deg)
    while t + period_s <= duration_s - 2.0:
        psi += math.radians(rng.uniform(-120.0, 120.0))
        knots.append((t, t + transition_s, rng.uniform(-lim, lim), rng.uniform(-lim, lim), psi))
        t += period_s
    knots.append((t, t + transition_s, 0.0, 0.0, psi))
    return knots


def maneuver_stream(duration_s: float = 60.0, seed: int = 0, **kw) -> SyntheticStream:
    """Hover, then attitude maneuvers (roll/pitch to ±30°, yaw turns), then level again."""
    return generate(maneuver_knots(duration_s, seed), duration_s, name="maneuver", seed=seed, **kw)


def sustained_stream(duration_s: float = 17.0, seed: int = 0, pitch_deg: float = -20.0, hold_s: float = 10.0,
                     **kw) -> SyntheticStream:
    """Hover 3 s, pitch nose-down to ``pitch_deg`` and hold ``hold_s`` (sustained forward acceleration), level."""
    th = math.radians(pitch_deg)
    knots = [(3.0, 3.5, 0.0, th, 0.0), (3.5 + hold_s, 4.0 + hold_s, 0.0, 0.0, 0.0)]
    return generate(knots, duration_s, name="sustained", seed=seed, **kw)


def hover_stream(duration_s: float = 30.0, seed: int = 0, **kw) -> SyntheticStream:
    """Level hover (the accelerometer reads -g along z; what a vehicle at rest on the ground sees too)."""
    return generate([], duration_s, name="hover", seed=seed, **kw)


def static_stream(phi: float, theta: float, psi: float = 0.0, duration_s: float = 2.0, *, imu_hz: float = 400.0,
                  seed: int = 0, gyro_noise_density_rad_s_rthz: float = 0.005, accel_sigma_m_s2: float = 0.05,
                  gyro_bias_frd_rad_s=(0.01, -0.01, 0.01), height_m: float = 0.1) -> SyntheticStream:
    """At rest (e.g. on the ground) at a fixed attitude: f = -Rᵀ·(0, 0, g) (Beard §5.2 with v = 0)."""
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * imu_hz))
    t = np.arange(1, n + 1) / imu_hz
    R = euler_to_dcm(phi, theta, psi)
    f = -R.T @ np.array([0.0, 0.0, GRAVITY])
    bias = np.asarray(gyro_bias_frd_rad_s, dtype=float)
    gyro = bias + gyro_noise_density_rad_s_rthz * math.sqrt(imu_hz) * rng.standard_normal((n, 3))
    accel = f + accel_sigma_m_s2 * rng.standard_normal((n, 3))
    eul = np.tile([phi, theta, psi], (n, 1))
    pos = np.tile([0.0, 0.0, -height_m], (n, 1))
    empty = np.zeros(0)
    return SyntheticStream(
        name="static", time_s=t, gyro_frd_rad_s=gyro, accel_frd_m_s2=accel, truth_euler_rad=eul,
        truth_rates_frd_rad_s=np.zeros((n, 3)), truth_pos_ned_m=pos, truth_vel_ned_m_s=np.zeros((n, 3)),
        gyro_bias_frd_rad_s=bias, range_time_s=empty, range_m=empty, baro_time_s=empty, baro_alt_m=empty,
        mag_time_s=empty, mag_frd_gauss=np.zeros((0, 3)),
    )


def rms_attitude_deg(est_euler: np.ndarray, truth_euler: np.ndarray, align_yaw: bool = False) -> dict[str, float]:
    """RMS roll, pitch, pooled roll/pitch and yaw error [deg] (yaw wrapped; optionally minus its first error)."""
    err = est_euler - truth_euler
    err = (err + np.pi) % (2 * np.pi) - np.pi
    if align_yaw:
        err[:, 2] = (err[:, 2] - err[0, 2] + np.pi) % (2 * np.pi) - np.pi
    d = np.degrees(err)
    return {
        "roll": float(np.sqrt(np.mean(d[:, 0] ** 2))),
        "pitch": float(np.sqrt(np.mean(d[:, 1] ** 2))),
        "roll_pitch": float(np.sqrt(np.mean(d[:, :2] ** 2))),
        "yaw": float(np.sqrt(np.mean(d[:, 2] ** 2))),
    }


__all__ = ["SyntheticStream", "generate", "hover_stream", "maneuver_stream", "rms_attitude_deg", "static_stream",
           "sustained_stream", "euler_to_quat"]
