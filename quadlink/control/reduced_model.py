"""The reduced, decoupled hover model of seed 000 Eq. 2 in NED/FRD, its integral augmentation and ZOH.

State ``x_red = (z, φ, θ, ψ, ż, p, q, r)`` with z = pd (down position) and input the virtual input
``u = [δT, τx, τy, τz]`` (thrust deviation from hover along -z_b [N], body torque FRD [N·m]):

    ż  = ż                 φ̇ = p,  θ̇ = q,  ψ̇ = r           (hover linearization of seed 000 Eq. 1)
    z̈  = -δT / m           (NED: z̈ = g - T·cosφ·cosθ/m, thrust along -z_b)
    ṗ, q̇, ṙ = J⁻¹·τ        (full inertia J incl. the product Θ13, seed 000 App. C.2)

Seed gaps fixed here: seed 000 prints x_red with 6 states for its 7×7 / 8×8 matrices; the physics (and
issue #3) need the 8 above. Seed 000's body frame has z up (thrust +z, B entry +1/m); in NED the
thrust points along -z_b, so the ż row of B is -1/m.

Integral action: ``augment_integrators`` adds ξ_z = ∫(z - z_ref) and ξ_ψ = ∫(ψ - ψ_ref) so that the
LQR rejects a constant thrust-model or mass error without steady-state error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from sitl.airframe import Airframe

STATES = ("pd", "phi", "theta", "psi", "vd", "p", "q", "r")
AUG_STATES = STATES + ("int_pd", "int_psi")
INPUTS = ("thrust", "tau_x", "tau_y", "tau_z")
IZ, IPHI, ITHETA, IPSI, IVZ, IP, IQ, IR, IXIZ, IXIPSI = range(10)


@dataclass(frozen=True)
class ReducedModel:
    """Continuous x' = A·x + B·u of seed 000 Eq. 2 (8 states, 4 inputs), from the nominal airframe."""

    A: np.ndarray
    B: np.ndarray
    mass_kg: float
    inertia_kg_m2: np.ndarray


def reduced_model(airframe: Airframe) -> ReducedModel:
    """Seed 000 Eq. 2 (corrected, NED) for ``airframe``'s nominal mass and full inertia."""
    m = float(airframe.mass_kg)
    J = np.asarray(airframe.inertia_kg_m2, dtype=float)
    A = np.zeros((8, 8))
    A[0:4, 4:8] = np.eye(4)
    B = np.zeros((8, 4))
    B[IVZ, 0] = -1.0 / m
    B[IP:IR + 1, 1:4] = np.linalg.inv(J)
    return ReducedModel(A=A, B=B, mass_kg=m, inertia_kg_m2=J)


def augment_actuator_lag(A: np.ndarray, B: np.ndarray, tau_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Add the rotors' first-order lag on the virtual input: w_act' = (u - w_act)/τ, x' = A·x + B·w_act.

    State [x (n), w_act (4)], input u (the commanded virtual input). The plant's motors (seed 000 §1.3)
    lag each rotor thrust by τ; the wrench, a linear map of the thrusts, lags by the same τ.
    """
    n, m = B.shape
    Aa = np.zeros((n + m, n + m))
    Aa[:n, :n] = A
    Aa[:n, n:] = B
    Aa[n:, n:] = -np.eye(m) / tau_s
    Ba = np.zeros((n + m, m))
    Ba[n:, :] = np.eye(m) / tau_s
    return Aa, Ba


def zoh(A: np.ndarray, B: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization: expm([[A, B], [0, 0]]·dt) = [[Ad, Bd], [0, I]]."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * dt_s)
    return E[:n, :n], E[:n, n:]


def integral_rows(outputs: tuple[int, ...] = (IZ, IPSI), n_states: int = 8) -> np.ndarray:
    """C_i (k×n) picking the integrated states (default z and ψ, the LQR's integral action)."""
    C = np.zeros((len(outputs), n_states))
    for row, idx in enumerate(outputs):
        C[row, idx] = 1.0
    return C


def augment_integrators(
    A: np.ndarray, B: np.ndarray, outputs: tuple[int, ...] = (IZ, IPSI)
) -> tuple[np.ndarray, np.ndarray]:
    """Continuous augmentation ξ' = C_i·x (8 + k states)."""
    n, m = B.shape
    C = integral_rows(outputs, n)
    k = C.shape[0]
    Aa = np.zeros((n + k, n + k))
    Aa[:n, :n] = A
    Aa[n:, :n] = C
    return Aa, np.vstack([B, np.zeros((k, m))])


def augment_integrators_discrete(
    Ad: np.ndarray, Bd: np.ndarray, dt_s: float, outputs: tuple[int, ...] = (IZ, IPSI)
) -> tuple[np.ndarray, np.ndarray]:
    """Discrete augmentation matching the runtime integrator ξ[k+1] = ξ[k] + dt·C_i·x[k] (8 + k states)."""
    n, m = Bd.shape
    C = integral_rows(outputs, n)
    k = C.shape[0]
    Aa = np.eye(n + k)
    Aa[:n, :n] = Ad
    Aa[n:, :n] = dt_s * C
    return Aa, np.vstack([Bd, np.zeros((k, m))])
