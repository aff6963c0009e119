"""Linear models of the 12-state dynamics at hover (seed 000 §1.4 "Model Analysis").

* ``numerical_jacobian``: A = ∂f/∂x, B = ∂f/∂F by central differences of the continuous Euler-form dynamics
  the plant integrates (``sitl.rigid_body.euler_derivative``: Beard eqs. 16-19 with the full J, rotor drag,
  frame drag), inputs the rotor thrusts F_i [N].
* ``seed_linear_model``: seed 000's closed forms, in quadlink's NED/FRD frames.
"""

from __future__ import annotations

import numpy as np

from sitl.airframe import Airframe
from sitl.rigid_body import body_params, euler_derivative, rotor_table
from sitl.samples import PD, PHI, PSI, THETA, U, V, W


def hover_point(airframe: Airframe, altitude_m: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """x0 = (0, 0, −altitude, 0…), F0 = m·g/n per rotor (seed 000 Model Analysis: F_0 = m·g/4)."""
    x0 = np.zeros(12)
    x0[PD] = -altitude_m
    return x0, np.full(airframe.n_rotors, airframe.hover_thrust_per_rotor_n)


def numerical_jacobian(airframe: Airframe, x0: np.ndarray | None = None, F0: np.ndarray | None = None,
                       wind_ned_m_s: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(A (12×12), B (12×n)) of ẋ = f(x, F) at (x0, F0) by central differences (default: hover, 10 m up).

    With the airframe's rotor drag the velocity rows carry drag terms the seed does not have (A[u̇,u] =
    A[v̇,v] = −n·c/m and the moments of drag acting at rotor_z); with ``rotor_drag_n_s_m = 0`` the result
    equals ``seed_linear_model``.
    """
    hx0, hF0 = hover_point(airframe)
    x0 = hx0 if x0 is None else np.asarray(x0, dtype=float)
    F0 = hF0 if F0 is None else np.asarray(F0, dtype=float)
    wind = np.zeros(3) if wind_ned_m_s is None else np.asarray(wind_ned_m_s, dtype=float)
    bp, rot = body_params(airframe), rotor_table(airframe)
    n = airframe.n_rotors

    def f(x: np.ndarray, F: np.ndarray) -> np.ndarray:
        dx = np.zeros(12)
        euler_derivative(x, F, wind, bp, rot, dx)
        return dx

    A = np.zeros((12, 12))
    B = np.zeros((12, n))
    for j in range(12):
        h = 1e-6 * max(1.0, abs(x0[j]))
        e = np.zeros(12)
        e[j] = h
        A[:, j] = (f(x0 + e, F0) - f(x0 - e, F0)) / (2 * h)
    for j in range(n):
        # the drag term has √F: smooth for F > 0
        h = 1e-6 * max(1.0, abs(F0[j]))
        e = np.zeros(n)
        e[j] = h
        B[:, j] = (f(x0, F0 + e) - f(x0, F0 - e)) / (2 * h)
    return A, B


def seed_inertia_inverse(J: np.ndarray) -> np.ndarray:
    """J⁻¹ in the closed form of seed 000 App. C.2 (Θ12 = Θ23 = 0):
    [[Θ33, 0, −Θ13], [0, det/Θ22, 0], [−Θ13, 0, Θ11]] / (Θ11·Θ33 − Θ13²).

    Falls back to the general inverse when the frame is not symmetric about x-z (Θ12 or Θ23 ≠ 0).
    """
    J = np.asarray(J, dtype=float)
    if abs(J[0, 1]) > 0 or abs(J[1, 2]) > 0:
        return np.linalg.inv(J)
    d = J[0, 0] * J[2, 2] - J[0, 2] ** 2
    return np.array([[J[2, 2] / d, 0.0, -J[0, 2] / d], [0.0, 1.0 / J[1, 1], 0.0], [-J[0, 2] / d, 0.0, J[0, 0] / d]])


def seed_linear_model(airframe: Airframe) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of seed 000 §1.4 at hover (x0 = (x0, y0, z0, 0…), F0 = m·g/4), transformed to NED/FRD.

    Seed 000 writes its body frame with y left and z up (gravity (0, 0, −mg), thrust +z). Mapping to FRD
    (x same, y and z flipped: S = diag(1, −1, −1)) changes these entries of the printed matrices:

    * A[u̇, θ] = −g (seed: +g) and A[v̇, φ] = +g (seed: −g) — Beard eq. 17 linearized,
      u̇ ≈ −g·θ, v̇ ≈ g·φ. (The seed's Eq. 1 u̇ row also has the typo "−g·−sΘ".)
    * B[ẇ, :] = −1/m (seed: +1/m): thrust acts along −z_b.
    * B[ṗ…ṙ, :] = J⁻¹·(rows τx, τy, τz of ``Airframe.allocation_matrix``), J⁻¹ in the seed's App. C.2 closed
      form with Θ13. In the seed's own frame these rows are J_s⁻¹·[[0, l, 0, −l], [−l, 0, l, 0],
      [γ, −γ, γ, −γ]] for its "+" order; with J_s = S·J·S (so Θ13 changes sign too) S·J_s⁻¹·Ẽ_s = J⁻¹·S·Ẽ_s,
      which is what is computed here for any rotor layout. The seed's printed entries are the same products
      (no typo in B beyond the frame).
    * A has Beard eq. 16's identity blocks (ψ0 = 0) and eq. 18's identity block, as in the seed.
    """
    g = airframe.gravity_m_s2
    m = airframe.mass_kg
    A = np.zeros((12, 12))
    A[0:3, 3:6] = np.eye(3)
    A[U, THETA] = -g
    A[V, PHI] = g
    A[PHI:PSI + 1, 9:12] = np.eye(3)
    B = np.zeros((12, airframe.n_rotors))
    B[W, :] = -1.0 / m
    B[9:12, :] = seed_inertia_inverse(airframe.inertia_kg_m2) @ airframe.allocation_matrix()[1:4]
    return A, B
