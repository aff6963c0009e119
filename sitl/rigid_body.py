"""Rigid-body dynamics of a multirotor: forces, moments and state derivatives (compiled with numba).

Two forms of the same physics:

* the plant form (13 states ``y = [p_ned(3), v_frd(3), q_wxyz(4), omega_frd(3)]``) integrates the attitude
  as a quaternion, q̇ = ½ q ⊗ (0, ω), so a flip or θ = 90° never hits the Euler singularity;
* the Euler form (12 states ``[pn, pe, pd, u, v, w, phi, theta, psi, p, q, r]``) is Beard eqs. 16-19,
  written for pd (NED) instead of h, with Beard eq. 19 generalized to the full inertia matrix of seed 000
  Eq. 1 (Θ13 ≠ 0): ω̇ = J⁻¹(ΣM − ω × Jω). It is the reference the quaternion form is tested against
  and what ``sitl.linearize`` differentiates.

Forces and moments (body FRD), for rotor i at r_i with thrust F_i and spin s_i (+1 = CCW seen from above):

* thrust (0, 0, −F_i) at r_i and the yaw reaction s_i·γ·F_i·ẑ (``Airframe.allocation_matrix`` semantics);
* rotor drag −c·√(F_i/F_hover)·(v_hub,x, v_hub,y, 0), linear in the in-plane air velocity of the hub
  v_hub = v − Rᵀ·wind + ω × r_i, with its moment r_i × F_drag (this is what lets an accelerometer see tilt
  in forward flight; without it Beard §5.2 shows it reads only thrust);
* quadratic frame drag −k_j·v_air,j·|v_air,j| per body axis;
* gravity (0, 0, m·g) in NED (Beard eq. 17's second term).

Everything here is allocation-free once compiled; scratch space comes from the caller.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sitl.airframe import Airframe

# ------------------------------------------------------------------------ body parameter vector layout
BP_MASS = 0
BP_G = 1
BP_J = 2  # 9 entries, row-major
BP_JINV = 11  # 9 entries, row-major
BP_CDRAG = 20  # rotor drag at hover thrust [N/(m/s)]
BP_FHOVER = 21  # hover thrust per rotor [N]
BP_KFRAME = 22  # 3 entries, quadratic frame drag [N/(m/s)^2]
BP_GAMMA = 25  # yaw reaction torque per newton of thrust [m]
BP_SIZE = 26

# rotor table columns: x, y, z [m], spin (+1 CCW), thrust scale
ROT_X, ROT_Y, ROT_Z, ROT_SPIN, ROT_SCALE = range(5)

N_Y = 13  # plant state size


def body_params(airframe: Airframe) -> np.ndarray:
    """The airframe's rigid-body and aerodynamic constants as the flat vector the kernels read."""
    bp = np.zeros(BP_SIZE)
    J = np.asarray(airframe.inertia_kg_m2, dtype=float)
    bp[BP_MASS] = airframe.mass_kg
    bp[BP_G] = airframe.gravity_m_s2
    bp[BP_J:BP_J + 9] = J.ravel()
    bp[BP_JINV:BP_JINV + 9] = np.linalg.inv(J).ravel()
    bp[BP_CDRAG] = airframe.rotor_drag_n_s_m
    bp[BP_FHOVER] = airframe.hover_thrust_per_rotor_n
    bp[BP_KFRAME:BP_KFRAME + 3] = airframe.frame_drag_n_s2_m2
    bp[BP_GAMMA] = airframe.motor.gamma_m
    return bp


def rotor_table(airframe: Airframe) -> np.ndarray:
    """(n_rotors, 5) table: position FRD [m], spin (+1 CCW), thrust scale."""
    n = airframe.n_rotors
    rot = np.zeros((n, 5))
    rot[:, 0:3] = airframe.rotor_positions_frd_m
    rot[:, ROT_SPIN] = airframe.rotor_spin
    rot[:, ROT_SCALE] = airframe.thrust_scale
    return rot


# ------------------------------------------------------------------------ small compiled helpers
@njit(cache=True)
def euler_to_dcm_into(phi: float, theta: float, psi: float, R: np.ndarray) -> None:
    """R_b^i from ZYX Euler angles (Beard eq. 12 / seed 000 Eq. 8)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    R[0, 0] = ct * cp
    R[0, 1] = sf * st * cp - cf * sp
    R[0, 2] = cf * st * cp + sf * sp
    R[1, 0] = ct * sp
    R[1, 1] = sf * st * sp + cf * cp
    R[1, 2] = cf * st * sp - sf * cp
    R[2, 0] = -st
    R[2, 1] = sf * ct
    R[2, 2] = cf * ct


@njit(cache=True)
def euler_to_quat_s(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) (body -> NED) from ZYX Euler angles."""
    cf, sf = math.cos(0.5 * phi), math.sin(0.5 * phi)
    ct, st = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cp, sp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return (cf * ct * cp + sf * st * sp, sf * ct * cp - cf * st * sp, cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp)


@njit(cache=True)
def dcm_euler(R: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (phi, theta, psi) from R_b^i; theta in [-pi/2, pi/2]; phi = 0 at gimbal lock."""
    s = R[2, 0]
    if s > 1.0:
        s = 1.0
    elif s < -1.0:
        s = -1.0
    if math.hypot(R[2, 1], R[2, 2]) < 1e-9:
        return 0.0, -math.asin(s), math.atan2(-R[0, 1], R[1, 1])
    return math.atan2(R[2, 1], R[2, 2]), -math.asin(s), math.atan2(R[1, 0], R[0, 0])


# ------------------------------------------------------------------------ forces and moments
# Hot-path functions take (array, offset) pairs and return tuples instead of slicing: array views cost
# reference counting in numba, and this loop runs four times per physics step.
@njit(cache=True)
def drag_coeffs(F: np.ndarray, fo: int, bp: np.ndarray, n: int, out: np.ndarray, oo: int) -> None:
    """Rotor drag coefficient per rotor c_i = c·√(F_i/F_hover) [N/(m/s)] into out[oo:oo+n]."""
    cd = bp[BP_CDRAG]
    fh = bp[BP_FHOVER]
    for i in range(n):
        Fi = F[fo + i]
        out[oo + i] = cd * math.sqrt(Fi / fh) if (cd > 0.0 and Fi > 0.0) else 0.0


@njit(cache=True)
def forces_moments(u: float, v: float, w: float, p: float, q: float, r: float, R: np.ndarray, F: np.ndarray,
                   fo: int, co: int, wn: float, we: float, wd: float, bp: np.ndarray,
                   rot: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """Non-gravity force [N] and moment [N·m] on the body, both FRD: (fx, fy, fz, mx, my, mz).

    (u, v, w) is the inertial velocity in FRD, (p, q, r) the body rates, ``F[fo:fo+n]`` the rotor thrusts [N]
    and ``F[co:co+n]`` their drag coefficients (``drag_coeffs``), (wn, we, wd) the wind (air velocity) in NED
    [m/s]. See the module docstring for the terms.
    """
    # air-relative velocity of the centre of mass in FRD: v - R^T wind
    ax = u - (R[0, 0] * wn + R[1, 0] * we + R[2, 0] * wd)
    ay = v - (R[0, 1] * wn + R[1, 1] * we + R[2, 1] * wd)
    az = w - (R[0, 2] * wn + R[1, 2] * we + R[2, 2] * wd)
    gam = bp[BP_GAMMA]
    fx = 0.0
    fy = 0.0
    fz = 0.0
    mx = 0.0
    my = 0.0
    mz = 0.0
    for i in range(rot.shape[0]):
        rx, ry, rz = rot[i, ROT_X], rot[i, ROT_Y], rot[i, ROT_Z]
        Fi = F[fo + i]
        # rotor drag on the in-plane hub air velocity v_air + omega x r_i
        c = F[co + i]
        dx = -c * (ax + q * rz - r * ry)
        dy = -c * (ay + r * rx - p * rz)
        fx += dx
        fy += dy
        fz -= Fi
        # r_i x (dx, dy, -F_i) + s_i gamma F_i z
        mx += -ry * Fi - rz * dy
        my += rz * dx + rx * Fi
        mz += rx * dy - ry * dx + rot[i, ROT_SPIN] * gam * Fi
    fx -= bp[BP_KFRAME] * ax * abs(ax)
    fy -= bp[BP_KFRAME + 1] * ay * abs(ay)
    fz -= bp[BP_KFRAME + 2] * az * abs(az)
    return fx, fy, fz, mx, my, mz


@njit(cache=True)
def omega_dot(p: float, q: float, r: float, mx: float, my: float, mz: float,
              bp: np.ndarray) -> tuple[float, float, float]:
    """ω̇ = J⁻¹(M − ω × Jω) (seed 000 Eq. 1; Beard eq. 19 with the full J)."""
    j = BP_J
    hx = bp[j] * p + bp[j + 1] * q + bp[j + 2] * r
    hy = bp[j + 3] * p + bp[j + 4] * q + bp[j + 5] * r
    hz = bp[j + 6] * p + bp[j + 7] * q + bp[j + 8] * r
    bx = mx - (q * hz - r * hy)
    by = my - (r * hx - p * hz)
    bz = mz - (p * hy - q * hx)
    k = BP_JINV
    return (bp[k] * bx + bp[k + 1] * by + bp[k + 2] * bz,
            bp[k + 3] * bx + bp[k + 4] * by + bp[k + 5] * bz,
            bp[k + 6] * bx + bp[k + 7] * by + bp[k + 8] * bz)


@njit(cache=True)
def quat_to_dcm_s(qw: float, qx: float, qy: float, qz: float, R: np.ndarray) -> None:
    """R_b^i from quaternion components (unit norm)."""
    R[0, 0] = 1.0 - 2.0 * (qy * qy + qz * qz)
    R[0, 1] = 2.0 * (qx * qy - qw * qz)
    R[0, 2] = 2.0 * (qx * qz + qw * qy)
    R[1, 0] = 2.0 * (qx * qy + qw * qz)
    R[1, 1] = 1.0 - 2.0 * (qx * qx + qz * qz)
    R[1, 2] = 2.0 * (qy * qz - qw * qx)
    R[2, 0] = 2.0 * (qx * qz - qw * qy)
    R[2, 1] = 2.0 * (qy * qz + qw * qx)
    R[2, 2] = 1.0 - 2.0 * (qx * qx + qy * qy)


@njit(cache=True)
def quat_derivative(ya: np.ndarray, yo: int, F: np.ndarray, fo: int, co: int, wn: float, we: float, wd: float,
                    bp: np.ndarray, rot: np.ndarray, R: np.ndarray, da: np.ndarray, do: int) -> None:
    """d/dt of the 13-state plant form ``ya[yo:yo+13]`` into ``da[do:do+13]`` (no ground contact).

    Thrusts ``F[fo:fo+n]``, rotor drag coefficients ``F[co:co+n]``.

    ``R`` (3, 3) is scratch and holds R_b^i of the input state afterwards.
    """
    u, v, w = ya[yo + 3], ya[yo + 4], ya[yo + 5]
    qw, qx, qy, qz = ya[yo + 6], ya[yo + 7], ya[yo + 8], ya[yo + 9]
    p, q, r = ya[yo + 10], ya[yo + 11], ya[yo + 12]
    quat_to_dcm_s(qw, qx, qy, qz, R)
    fx, fy, fz, mx, my, mz = forces_moments(u, v, w, p, q, r, R, F, fo, co, wn, we, wd, bp, rot)
    im = 1.0 / bp[BP_MASS]
    g = bp[BP_G]
    # position: p_dot = R v (Beard eq. 16)
    da[do] = R[0, 0] * u + R[0, 1] * v + R[0, 2] * w
    da[do + 1] = R[1, 0] * u + R[1, 1] * v + R[1, 2] * w
    da[do + 2] = R[2, 0] * u + R[2, 1] * v + R[2, 2] * w
    # velocity: v_dot = f/m + R^T (0, 0, g) - omega x v (Beard eq. 17)
    da[do + 3] = fx * im + g * R[2, 0] + (r * v - q * w)
    da[do + 4] = fy * im + g * R[2, 1] + (p * w - r * u)
    da[do + 5] = fz * im + g * R[2, 2] + (q * u - p * v)
    # attitude: q_dot = 0.5 q (x) (0, omega)
    da[do + 6] = 0.5 * (-qx * p - qy * q - qz * r)
    da[do + 7] = 0.5 * (qw * p + qy * r - qz * q)
    da[do + 8] = 0.5 * (qw * q + qz * p - qx * r)
    da[do + 9] = 0.5 * (qw * r + qx * q - qy * p)
    dp, dq, dr = omega_dot(p, q, r, mx, my, mz, bp)
    da[do + 10] = dp
    da[do + 11] = dq
    da[do + 12] = dr


# scratch layout of the flat work array used by rk4_step (and the plant kernels)
WK_K1, WK_K2, WK_K3, WK_K4, WK_YT = 0, 13, 26, 39, 52
WK_W3 = 65  # wind at t, t + dt/2, t + dt (9)
WK_WTR = 74  # wind for truth (3)
WK_FAVG = 77  # mean thrust over the step (n), then its rotor drag coefficients (n)


def work_size(n_rotors: int) -> int:
    return WK_FAVG + 2 * n_rotors


@njit(cache=True)
def rk4_step(ya: np.ndarray, yo: int, F: np.ndarray, fo: int, co: int, dt: float, bp: np.ndarray,
             rot: np.ndarray, wk: np.ndarray, R: np.ndarray) -> None:
    """One classical RK4 step of the plant form ``ya[yo:yo+13]`` in place; thrust ``F[fo:]`` (drag coefficients
    ``F[co:]``) held over the step, wind from ``wk[WK_W3:WK_W3+9]`` (at t, t + dt/2, t + dt); quaternion
    renormalized afterwards."""
    w3 = WK_W3
    quat_derivative(ya, yo, F, fo, co, wk[w3], wk[w3 + 1], wk[w3 + 2], bp, rot, R, wk, WK_K1)
    for j in range(N_Y):
        wk[WK_YT + j] = ya[yo + j] + 0.5 * dt * wk[WK_K1 + j]
    quat_derivative(wk, WK_YT, F, fo, co, wk[w3 + 3], wk[w3 + 4], wk[w3 + 5], bp, rot, R, wk, WK_K2)
    for j in range(N_Y):
        wk[WK_YT + j] = ya[yo + j] + 0.5 * dt * wk[WK_K2 + j]
    quat_derivative(wk, WK_YT, F, fo, co, wk[w3 + 3], wk[w3 + 4], wk[w3 + 5], bp, rot, R, wk, WK_K3)
    for j in range(N_Y):
        wk[WK_YT + j] = ya[yo + j] + dt * wk[WK_K3 + j]
    quat_derivative(wk, WK_YT, F, fo, co, wk[w3 + 6], wk[w3 + 7], wk[w3 + 8], bp, rot, R, wk, WK_K4)
    c = dt / 6.0
    for j in range(N_Y):
        ya[yo + j] += c * (wk[WK_K1 + j] + 2.0 * wk[WK_K2 + j] + 2.0 * wk[WK_K3 + j] + wk[WK_K4 + j])
    n = math.sqrt(ya[yo + 6] ** 2 + ya[yo + 7] ** 2 + ya[yo + 8] ** 2 + ya[yo + 9] ** 2)
    for j in range(6, 10):
        ya[yo + j] /= n


@njit(cache=True)
def euler_derivative(x: np.ndarray, F: np.ndarray, wind_ned: np.ndarray, bp: np.ndarray, rot: np.ndarray,
                     dx: np.ndarray) -> None:
    """dx/dt of the 12-state Euler form: Beard eqs. 16-19 (pd, not h), eq. 19 with the full J (seed 000 Eq. 1)."""
    R = np.empty((3, 3))
    phi, theta, psi = x[6], x[7], x[8]
    euler_to_dcm_into(phi, theta, psi, R)
    u, vv, ww = x[3], x[4], x[5]
    p, q, r = x[9], x[10], x[11]
    n = rot.shape[0]
    Fc = np.empty(2 * n)
    Fc[:n] = F
    drag_coeffs(Fc, 0, bp, n, Fc, n)
    fx, fy, fz, mx, my, mz = forces_moments(u, vv, ww, p, q, r, R, Fc, 0, n, wind_ned[0], wind_ned[1],
                                            wind_ned[2], bp, rot)
    m = bp[BP_MASS]
    g = bp[BP_G]
    for i in range(3):  # Beard eq. 16
        dx[i] = R[i, 0] * u + R[i, 1] * vv + R[i, 2] * ww
    st, ct = math.sin(theta), math.cos(theta)
    sf, cf = math.sin(phi), math.cos(phi)
    # Beard eq. 17, with the general non-gravity force in place of (0, 0, -F)
    dx[3] = r * vv - q * ww - g * st + fx / m
    dx[4] = p * ww - r * u + g * ct * sf + fy / m
    dx[5] = q * u - p * vv + g * ct * cf + fz / m
    # Beard eq. 18
    dx[6] = p + sf * st / ct * q + cf * st / ct * r
    dx[7] = cf * q - sf * r
    dx[8] = sf / ct * q + cf / ct * r
    dx[9], dx[10], dx[11] = omega_dot(p, q, r, mx, my, mz, bp)


# ------------------------------------------------------------------------ Python-facing wrappers
def wrench_frd(airframe: Airframe, thrust_n: np.ndarray, state: np.ndarray | None = None,
               wind_ned_m_s: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(force, moment) on the body in FRD for rotor thrusts ``thrust_n`` at a 12-state (default: hover at rest).

    The same compiled function the plant integrates; gravity is not included.
    """
    x = np.zeros(12) if state is None else np.asarray(state, dtype=float)
    R = np.empty((3, 3))
    euler_to_dcm_into(x[6], x[7], x[8], R)
    wind = np.zeros(3) if wind_ned_m_s is None else np.asarray(wind_ned_m_s, dtype=float)
    bp = body_params(airframe)
    n = airframe.n_rotors
    Fc = np.zeros(2 * n)
    Fc[:n] = thrust_n
    drag_coeffs(Fc, 0, bp, n, Fc, n)
    fm = forces_moments(x[3], x[4], x[5], x[9], x[10], x[11], R, Fc, 0, n, wind[0], wind[1], wind[2], bp,
                        rotor_table(airframe))
    return np.array(fm[:3]), np.array(fm[3:])


def euler_state_derivative(airframe: Airframe, state: np.ndarray, thrust_n: np.ndarray,
                           wind_ned_m_s: np.ndarray | None = None) -> np.ndarray:
    """ẋ of the 12-state Euler form (Beard eqs. 16-19, full J), no ground contact."""
    dx = np.zeros(12)
    wind = np.zeros(3) if wind_ned_m_s is None else np.asarray(wind_ned_m_s, dtype=float)
    euler_derivative(np.asarray(state, dtype=float), np.asarray(thrust_n, dtype=float), wind,
                     body_params(airframe), rotor_table(airframe), dx)
    return dx


def quat_state_derivative(airframe: Airframe, y: np.ndarray, thrust_n: np.ndarray,
                          wind_ned_m_s: np.ndarray | None = None) -> np.ndarray:
    """ẏ of the 13-state quaternion plant form, no ground contact."""
    dy = np.zeros(N_Y)
    w = np.zeros(3) if wind_ned_m_s is None else np.asarray(wind_ned_m_s, dtype=float)
    bp = body_params(airframe)
    n = airframe.n_rotors
    Fc = np.zeros(2 * n)
    Fc[:n] = thrust_n
    drag_coeffs(Fc, 0, bp, n, Fc, n)
    quat_derivative(np.asarray(y, dtype=float), 0, Fc, 0, n, w[0], w[1], w[2], bp, rotor_table(airframe),
                    np.empty((3, 3)), dy, 0)
    return dy


def state12_to_y13(state: np.ndarray) -> np.ndarray:
    """12-state (Euler) -> 13-state (quaternion) plant form."""
    x = np.asarray(state, dtype=float)
    y = np.zeros(N_Y)
    y[0:6] = x[0:6]
    y[6:10] = euler_to_quat_s(x[6], x[7], x[8])
    y[10:13] = x[9:12]
    return y


def y13_to_state12(y: np.ndarray) -> np.ndarray:
    """13-state (quaternion) -> 12-state (Euler) plant form."""
    x = np.zeros(12)
    R = np.empty((3, 3))
    q = np.asarray(y[6:10], dtype=float)
    q = q / np.linalg.norm(q)
    quat_to_dcm_s(q[0], q[1], q[2], q[3], R)
    x[0:6] = y[0:6]
    x[6:9] = dcm_euler(R)
    x[9:12] = y[10:13]
    return x
