"""Actuator limits derived from the airframe: per-rotor thrust range and wrench authority around hover."""

from __future__ import annotations

import numpy as np

from sitl.airframe import Airframe


def rotor_thrust_limits(airframe: Airframe) -> tuple[np.ndarray, np.ndarray]:
    """(F_min, F_max) per rotor [N].

    F_min is the steady thrust at the spin threshold (the idle a running motor never goes below, ≥ 0);
    F_max = motor.max_thrust_n · thrust_scale (the plant's rotor i gives thrust_scale_i · K·ũ(u)).
    """
    m = airframe.motor
    f_idle = max(0.0, float(m.static_thrust_n(m.spin_threshold_us)))
    scale = np.asarray(airframe.thrust_scale, dtype=float)
    return f_idle * scale, m.max_thrust_n * scale


def mixing_matrix(airframe: Airframe) -> np.ndarray:
    """n×4 matrix from [T, τx, τy, τz] to rotor thrusts: inverse (n = 4) or pseudo-inverse of the allocation."""
    a = airframe.allocation_matrix()
    return np.linalg.inv(a) if a.shape[0] == a.shape[1] else np.linalg.pinv(a)


def wrench_authority(airframe: Airframe) -> np.ndarray:
    """Largest deviation from hover per input [δT, τx, τy, τz] that the linear mixer delivers unsaturated.

    Each input alone, from the nominal hover thrusts F_h = M·[m·g, 0, 0, 0]: the largest |u_j| with
    F_h + M[:, j]·u_j inside [F_min, F_max] for both signs.
    """
    mix = mixing_matrix(airframe)
    lo, hi = rotor_thrust_limits(airframe)
    f_h = mix[:, 0] * airframe.mass_kg * airframe.gravity_m_s2
    up, down = hi - f_h, f_h - lo
    out = np.zeros(4)
    for j in range(4):
        c = mix[:, j]
        with np.errstate(divide="ignore"):
            pos = np.where(c > 1e-12, up / np.abs(c), np.where(c < -1e-12, down / np.abs(c), np.inf))
            neg = np.where(c > 1e-12, down / np.abs(c), np.where(c < -1e-12, up / np.abs(c), np.inf))
        out[j] = max(0.0, min(float(np.min(pos)), float(np.min(neg))))
    return out
