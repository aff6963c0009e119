"""Compiled inner loop of the plant (numba): motors, wind, RK4 rigid body, ground contact, recording.

Private to ``sitl.plant``; all state lives in flat arrays owned by the Plant, so one compiled call can run
any number of physics steps with no allocation and no Python object per step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sitl.rigid_body import (
    BP_G,
    BP_J,
    BP_MASS,
    N_Y,
    ROT_SCALE,
    WK_FAVG,
    WK_W3,
    WK_WTR,
    dcm_euler,
    drag_coeffs,
    euler_to_quat_s,
    forces_moments,
    quat_to_dcm_s,
    rk4_step,
)

# ------------------------------------------------------------------------ plant state vector layout
ST_STEP = 0  # physics step counter (time = step * dt)
ST_MODE = 1  # 0 airborne, 1 in ground contact
ST_CRASH = 2  # bit 0 hard landing, bit 1 tipped over
ST_NEV = 3  # events written by the last call
ST_NDROP = 4  # events dropped (buffer full)
ST_RING = 5  # dead-time ring buffer index
ST_Y = 6  # 13 entries: p_ned, v_frd, q_wxyz, omega_frd
ST_TURB = ST_Y + N_Y  # 6 entries: 2 filter states per NED axis
ST_F = ST_TURB + 6  # n entries: motor thrust [N]; then n entries: commanded ESC input [us]


def st_size(n_rotors: int) -> int:
    return ST_F + 2 * n_rotors


# ------------------------------------------------------------------------ motor/ground parameter layout
MP_DT = 0
MP_PWMMIN = 1
MP_PWMMAX = 2
MP_THR = 3
MP_POLY = 4  # p3, p2, p1, p0
MP_K = 8
MP_EUP = 9  # e^{-dt/tau_up}
MP_EDOWN = 10
MP_AVGUP = 11  # tau/dt (1 - e^{-dt/tau}): mean of the exponential over a step
MP_AVGDOWN = 12
MP_HARD = 13  # hard landing speed [m/s]
MP_MU = 14  # friction coefficient
MP_LVL = 15  # per-step decay of roll/pitch while resting e^{-dt/tau_level}
MP_ARM = 16  # mean arm length [m] (yaw friction lever)
MP_TURB = 17  # 1 when turbulence is on
MP_TIPCOS = 18  # cos of the tilt beyond which a touchdown is a tip-over
MP_SIZE = 19

EV_TOUCHDOWN, EV_LIFTOFF, EV_HARD, EV_TIP = 1, 2, 3, 4
EVENT_NAMES = {EV_TOUCHDOWN: "touchdown", EV_LIFTOFF: "liftoff", EV_HARD: "hard_landing", EV_TIP: "tip_over"}

V_EPS = 1e-4  # [m/s] below this a sliding contact sticks
W_EPS = 1e-4  # [rad/s] same for yaw

# record row layout (truth): t, state12, quat4, vel_ned3, acc_ned3, sf_frd3, wind3, on_ground, F(n)
R_T, R_X, R_Q, R_VN, R_ACC, R_SF, R_WIND, R_GND, R_F = 0, 1, 13, 17, 20, 23, 26, 29, 30

_U64_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_U64_M1 = np.uint64(0xBF58476D1CE4E5B9)
_U64_M2 = np.uint64(0x94D049BB133111EB)


@njit(cache=True)
def _rand_u01(rng: np.ndarray) -> float:
    """splitmix64 -> uniform in (0, 1): the plant's own seeded generator (no global state)."""
    rng[0] += _U64_GOLDEN
    z = rng[0]
    z = (z ^ (z >> np.uint64(30))) * _U64_M1
    z = (z ^ (z >> np.uint64(27))) * _U64_M2
    z = z ^ (z >> np.uint64(31))
    return (float(z >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def _randn2(rng: np.ndarray) -> tuple[float, float]:
    """Two independent standard normals (Box-Muller)."""
    u1 = _rand_u01(rng)
    u2 = _rand_u01(rng)
    rad = math.sqrt(-2.0 * math.log(u1))
    return rad * math.cos(2.0 * math.pi * u2), rad * math.sin(2.0 * math.pi * u2)


@njit(cache=True)
def _static_thrust(u: float, mp: np.ndarray) -> float:
    """Hammerstein static curve (seed 000): clamp, ũ = poly(u), F = K·ũ ≥ 0, zero below the spin threshold."""
    if u < mp[MP_PWMMIN]:
        u = mp[MP_PWMMIN]
    elif u > mp[MP_PWMMAX]:
        u = mp[MP_PWMMAX]
    if u < mp[MP_THR]:
        return 0.0
    f = mp[MP_K] * (((mp[MP_POLY] * u + mp[MP_POLY + 1]) * u + mp[MP_POLY + 2]) * u + mp[MP_POLY + 3])
    return f if f > 0.0 else 0.0


@njit(cache=True)
def _motor_step(st: np.ndarray, mp: np.ndarray, rot: np.ndarray, cmdbuf: np.ndarray, wk: np.ndarray) -> None:
    """Advance the motors one physics step: dead time (ring buffer), exact first-order lag (τ up / τ down).

    ``wk[WK_FAVG:]`` receives the exact mean thrust over the step (what the rigid body integrates).
    """
    n = rot.shape[0]
    m = cmdbuf.shape[0]
    idx = int(st[ST_RING])
    ofs_cmd = ST_F + n
    for i in range(n):
        cmdbuf[idx, i] = st[ofs_cmd + i]
    eff = (idx + 1) % m
    st[ST_RING] = eff
    for i in range(n):
        fss = rot[i, ROT_SCALE] * _static_thrust(cmdbuf[eff, i], mp)
        f = st[ST_F + i]
        if fss >= f:
            e, a = mp[MP_EUP], mp[MP_AVGUP]
        else:
            e, a = mp[MP_EDOWN], mp[MP_AVGDOWN]
        wk[WK_FAVG + i] = fss - (fss - f) * a
        st[ST_F + i] = fss - (fss - f) * e


@njit(cache=True)
def _turb_advance(st: np.ndarray, ttab: np.ndarray, rng: np.ndarray) -> None:
    for k in range(3):
        x1 = st[ST_TURB + 2 * k]
        x2 = st[ST_TURB + 2 * k + 1]
        n1, n2 = _randn2(rng)
        st[ST_TURB + 2 * k] = ttab[k, 0] * x1 + ttab[k, 1] * x2 + ttab[k, 4] * n1
        st[ST_TURB + 2 * k + 1] = ttab[k, 2] * x1 + ttab[k, 3] * x2 + ttab[k, 5] * n1 + ttab[k, 6] * n2


@njit(cache=True)
def wind_at(t: float, st: np.ndarray, mp: np.ndarray, wconst: np.ndarray, gusts: np.ndarray, ttab: np.ndarray,
            out: np.ndarray, o: int) -> None:
    """Wind NED at time t into out[o:o+3]: constant + 1−cos gusts + the current turbulence output."""
    for j in range(3):
        out[o + j] = wconst[j]
    for k in range(gusts.shape[0]):
        x = (t - gusts[k, 0]) / gusts[k, 1]
        if 0.0 <= x <= 1.0:
            s = 0.5 * (1.0 - math.cos(2.0 * math.pi * x))
            for j in range(3):
                out[o + j] += s * gusts[k, 2 + j]
    if mp[MP_TURB] > 0.0:
        for j in range(3):
            out[o + j] += ttab[j, 7] * st[ST_TURB + 2 * j] + ttab[j, 8] * st[ST_TURB + 2 * j + 1]


@njit(cache=True)
def _event(st: np.ndarray, ev: np.ndarray, t: float, code: int, speed: float) -> None:
    k = int(st[ST_NEV])
    if k < ev.shape[0]:
        ev[k, 0] = t
        ev[k, 1] = code
        ev[k, 2] = speed
        st[ST_NEV] = k + 1
    else:
        st[ST_NDROP] += 1


@njit(cache=True)
def _contact(vx: float, vy: float, fnx: float, fny: float, fnz: float, m: float, g: float,
             mu: float) -> tuple[float, float, float]:
    """Ground reaction on flat ground: normal force N ≥ 0 (up) and Coulomb friction (x, y) in NED.

    ``fn*`` is the non-gravity force in NED; sticks when the sliding speed is < V_EPS and |F_h| ≤ μN.
    """
    nrm = fnz + m * g
    if nrm < 0.0:
        nrm = 0.0
    lim = mu * nrm
    sp = math.sqrt(vx * vx + vy * vy)
    fh = math.sqrt(fnx * fnx + fny * fny)
    if sp >= V_EPS:
        return nrm, -lim * vx / sp, -lim * vy / sp
    if fh <= lim:
        return nrm, -fnx, -fny
    return nrm, -lim * fnx / fh, -lim * fny / fh


@njit(cache=True)
def _touchdown_check(st: np.ndarray, mp: np.ndarray, ev: np.ndarray, R: np.ndarray, t: float) -> None:
    """After an airborne step: if the centre of mass reached pd >= 0, an inelastic touchdown (events, mode)."""
    y = ST_Y
    if st[y + 2] < 0.0:
        return
    quat_to_dcm_s(st[y + 6], st[y + 7], st[y + 8], st[y + 9], R)
    u, v, w = st[y + 3], st[y + 4], st[y + 5]
    vn0 = R[0, 0] * u + R[0, 1] * v + R[0, 2] * w
    vn1 = R[1, 0] * u + R[1, 1] * v + R[1, 2] * w
    vn2 = R[2, 0] * u + R[2, 1] * v + R[2, 2] * w
    speed = vn2 if vn2 > 0.0 else 0.0
    _event(st, ev, t, EV_TOUCHDOWN, speed)
    crash = int(st[ST_CRASH])
    if speed > mp[MP_HARD]:
        _event(st, ev, t, EV_HARD, speed)
        crash |= 1
    if R[2, 2] < mp[MP_TIPCOS]:
        _event(st, ev, t, EV_TIP, speed)
        crash |= 2
        for j in range(3, 6):
            st[y + j] = 0.0
        for j in range(10, 13):
            st[y + j] = 0.0
    else:
        # inelastic impact: keep the horizontal NED velocity, drop the vertical one
        for j in range(3):
            st[y + 3 + j] = R[0, j] * vn0 + R[1, j] * vn1
    st[ST_CRASH] = crash
    st[y + 2] = 0.0
    st[ST_MODE] = 1.0


@njit(cache=True)
def _ground_step(st: np.ndarray, bp: np.ndarray, mp: np.ndarray, rot: np.ndarray, wk: np.ndarray,
                 R: np.ndarray, dt: float) -> bool:
    """One step in ground contact; returns True when the vehicle lifts off instead (net force upward)."""
    y = ST_Y
    if int(st[ST_CRASH]) & 2:  # tipped over: lies still
        for j in range(3, 6):
            st[y + j] = 0.0
        for j in range(10, 13):
            st[y + j] = 0.0
        return False
    m = bp[BP_MASS]
    g = bp[BP_G]
    w1 = WK_W3 + 3  # wind at mid-step
    quat_to_dcm_s(st[y + 6], st[y + 7], st[y + 8], st[y + 9], R)
    u, v, w = st[y + 3], st[y + 4], st[y + 5]
    n = rot.shape[0]
    fx, fy, fz, mx, my, mz = forces_moments(u, v, w, st[y + 10], st[y + 11], st[y + 12], R, wk, WK_FAVG,
                                            WK_FAVG + n, wk[w1], wk[w1 + 1], wk[w1 + 2], bp, rot)
    fnx = R[0, 0] * fx + R[0, 1] * fy + R[0, 2] * fz
    fny = R[1, 0] * fx + R[1, 1] * fy + R[1, 2] * fz
    fnz = R[2, 0] * fx + R[2, 1] * fy + R[2, 2] * fz
    if fnz + m * g < 0.0:
        return True
    vx = R[0, 0] * u + R[0, 1] * v + R[0, 2] * w
    vy = R[1, 0] * u + R[1, 1] * v + R[1, 2] * w
    mu = mp[MP_MU]
    nrm, frx, fry = _contact(vx, vy, fnx, fny, fnz, m, g, mu)
    sp = math.sqrt(vx * vx + vy * vy)
    if sp < V_EPS and frx == -fnx and fry == -fny:  # static friction holds
        nvx = 0.0
        nvy = 0.0
    else:
        nvx = vx + (fnx + frx) / m * dt
        nvy = vy + (fny + fry) / m * dt
        if sp >= V_EPS and nvx * vx + nvy * vy <= 0.0:  # friction stopped it within the step
            nvx = 0.0
            nvy = 0.0
    st[y] += 0.5 * (vx + nvx) * dt
    st[y + 1] += 0.5 * (vy + nvy) * dt
    st[y + 2] = 0.0
    # roll/pitch settle level on the landing gear; yaw is held by the friction torque mu*N*arm
    phi, theta, psi = dcm_euler(R)
    lvl = mp[MP_LVL]
    nphi = phi * lvl
    nth = theta * lvl
    if abs(nphi) < 1e-9:
        nphi = 0.0
    if abs(nth) < 1e-9:
        nth = 0.0
    r = st[y + 12]
    tlim = mu * nrm * mp[MP_ARM]
    jz = bp[BP_J + 8]
    if abs(r) < W_EPS and abs(mz) <= tlim:
        nr = 0.0
    else:
        sgn = 1.0 if (r > 0.0 or (r == 0.0 and mz > 0.0)) else -1.0
        nr = r + (mz - sgn * tlim) / jz * dt
        if abs(r) >= W_EPS and nr * r <= 0.0:
            nr = 0.0
    npsi = psi + 0.5 * (r + nr) * dt
    st[y + 10] = (nphi - phi) / dt
    st[y + 11] = (nth - theta) / dt
    st[y + 12] = nr
    qw, qx, qy, qz = euler_to_quat_s(nphi, nth, npsi)
    st[y + 6] = qw
    st[y + 7] = qx
    st[y + 8] = qy
    st[y + 9] = qz
    quat_to_dcm_s(qw, qx, qy, qz, R)
    for j in range(3):
        st[y + 3 + j] = R[0, j] * nvx + R[1, j] * nvy
    return False


@njit(cache=True)
def step_once(st: np.ndarray, bp: np.ndarray, mp: np.ndarray, rot: np.ndarray, cmdbuf: np.ndarray,
              wconst: np.ndarray, gusts: np.ndarray, ttab: np.ndarray, rng: np.ndarray, ev: np.ndarray,
              wk: np.ndarray, R: np.ndarray) -> None:
    """One physics step: motors, wind, then RK4 in the air or the contact model on the ground."""
    dt = mp[MP_DT]
    t = st[ST_STEP] * dt
    n = rot.shape[0]
    _motor_step(st, mp, rot, cmdbuf, wk)
    drag_coeffs(wk, WK_FAVG, bp, n, wk, WK_FAVG + n)
    wind_at(t, st, mp, wconst, gusts, ttab, wk, WK_W3)
    wind_at(t + 0.5 * dt, st, mp, wconst, gusts, ttab, wk, WK_W3 + 3)
    wind_at(t + dt, st, mp, wconst, gusts, ttab, wk, WK_W3 + 6)
    airborne = st[ST_MODE] == 0.0
    if not airborne:
        if _ground_step(st, bp, mp, rot, wk, R, dt):
            st[ST_MODE] = 0.0
            _event(st, ev, t, EV_LIFTOFF, 0.0)
            airborne = True
    if airborne:
        rk4_step(st, ST_Y, wk, WK_FAVG, WK_FAVG + n, dt, bp, rot, wk, R)
        _touchdown_check(st, mp, ev, R, t + dt)
    if mp[MP_TURB] > 0.0:
        _turb_advance(st, ttab, rng)
    st[ST_STEP] += 1.0


@njit(cache=True)
def run_steps(n_steps: int, st: np.ndarray, bp: np.ndarray, mp: np.ndarray, rot: np.ndarray, cmdbuf: np.ndarray,
              wconst: np.ndarray, gusts: np.ndarray, ttab: np.ndarray, rng: np.ndarray, ev: np.ndarray,
              wk: np.ndarray, R: np.ndarray) -> None:
    """``n_steps`` physics steps in one compiled call."""
    for _ in range(n_steps):
        step_once(st, bp, mp, rot, cmdbuf, wconst, gusts, ttab, rng, ev, wk, R)


@njit(cache=True)
def truth_row(st: np.ndarray, bp: np.ndarray, mp: np.ndarray, rot: np.ndarray, wconst: np.ndarray,
              gusts: np.ndarray, ttab: np.ndarray, wk: np.ndarray, R: np.ndarray, out: np.ndarray, k: int) -> None:
    """Write the truth at the current time into row ``k`` of ``out`` (record row layout R_*)."""
    n = rot.shape[0]
    dt = mp[MP_DT]
    t = st[ST_STEP] * dt
    y = ST_Y
    wind_at(t, st, mp, wconst, gusts, ttab, wk, WK_WTR)
    wn, we, wd = wk[WK_WTR], wk[WK_WTR + 1], wk[WK_WTR + 2]
    out[k, R_T] = t
    quat_to_dcm_s(st[y + 6], st[y + 7], st[y + 8], st[y + 9], R)
    phi, theta, psi = dcm_euler(R)
    for j in range(6):
        out[k, R_X + j] = st[y + j]
    out[k, R_X + 6] = phi
    out[k, R_X + 7] = theta
    out[k, R_X + 8] = psi
    for j in range(3):
        out[k, R_X + 9 + j] = st[y + 10 + j]
    for j in range(4):
        out[k, R_Q + j] = st[y + 6 + j]
    u, v, w = st[y + 3], st[y + 4], st[y + 5]
    for i in range(3):
        out[k, R_VN + i] = R[i, 0] * u + R[i, 1] * v + R[i, 2] * w
    m = bp[BP_MASS]
    g = bp[BP_G]
    for i in range(n):  # truth uses the current motor thrust (the step's mean-thrust slots are free now)
        wk[WK_FAVG + i] = st[ST_F + i]
    drag_coeffs(wk, WK_FAVG, bp, n, wk, WK_FAVG + n)
    fx, fy, fz, mx, my, mz = forces_moments(u, v, w, st[y + 10], st[y + 11], st[y + 12], R, wk, WK_FAVG,
                                            WK_FAVG + n, wn, we, wd, bp, rot)
    fn0 = R[0, 0] * fx + R[0, 1] * fy + R[0, 2] * fz
    fn1 = R[1, 0] * fx + R[1, 1] * fy + R[1, 2] * fz
    fn2 = R[2, 0] * fx + R[2, 1] * fy + R[2, 2] * fz
    if st[ST_MODE] != 0.0 and fn2 + m * g >= 0.0:  # resting/sliding: ground reaction included
        if int(st[ST_CRASH]) & 2:
            nrm, frx, fry = fn2 + m * g, -fn0, -fn1
        else:
            nrm, frx, fry = _contact(out[k, R_VN], out[k, R_VN + 1], fn0, fn1, fn2, m, g, mp[MP_MU])
        tx, ty, tz = fn0 + frx, fn1 + fry, fn2 - nrm
        out[k, R_ACC + 2] = 0.0
    else:
        tx, ty, tz = fn0, fn1, fn2
        out[k, R_ACC + 2] = tz / m + g
    out[k, R_ACC] = tx / m
    out[k, R_ACC + 1] = ty / m
    for j in range(3):
        out[k, R_SF + j] = (R[0, j] * tx + R[1, j] * ty + R[2, j] * tz) / m
    out[k, R_WIND] = wn
    out[k, R_WIND + 1] = we
    out[k, R_WIND + 2] = wd
    out[k, R_GND] = 1.0 if st[ST_MODE] != 0.0 else 0.0
    for i in range(n):
        out[k, R_F + i] = st[ST_F + i]


@njit(cache=True)
def simulate(n_rec: int, steps_per_rec: int, cmds: np.ndarray, st: np.ndarray, bp: np.ndarray, mp: np.ndarray,
             rot: np.ndarray, cmdbuf: np.ndarray, wconst: np.ndarray, gusts: np.ndarray, ttab: np.ndarray,
             rng: np.ndarray, ev: np.ndarray, wk: np.ndarray, R: np.ndarray, out: np.ndarray) -> None:
    """Batch path: record truth, apply command row i (last row held), run ``steps_per_rec`` steps; n_rec times."""
    n = rot.shape[0]
    ncmd = cmds.shape[0]
    for k in range(n_rec):
        row = k if k < ncmd else ncmd - 1
        for i in range(n):
            st[ST_F + n + i] = cmds[row, i]
        truth_row(st, bp, mp, rot, wconst, gusts, ttab, wk, R, out, k)
        for _ in range(steps_per_rec):
            step_once(st, bp, mp, rot, cmdbuf, wconst, gusts, ttab, rng, ev, wk, R)


# ------------------------------------------------------------------------ packed entry points (per-event path)
# One float buffer + one layout vector instead of a dozen arrays: a compiled call's dispatch cost grows with
# its argument count. The per-event path makes one call per sensor event (``advance_packed``: steps + truth row).
@njit(cache=True)
def unpack(buf: np.ndarray, lay: np.ndarray):
    """Views (st, bp, mp, rot, cmdbuf, wconst, gusts, ttab, ev, wk, R) into the packed buffer."""
    n, m, g, e = lay[12], lay[13], lay[14], lay[15]
    st = buf[lay[0]:lay[1]]
    bp = buf[lay[1]:lay[2]]
    mp = buf[lay[2]:lay[3]]
    rot = buf[lay[3]:lay[4]].reshape((n, 5))
    cmdbuf = buf[lay[4]:lay[5]].reshape((m, n))
    wconst = buf[lay[5]:lay[6]]
    gusts = buf[lay[6]:lay[7]].reshape((g, 5))
    ttab = buf[lay[7]:lay[8]].reshape((3, 10))
    ev = buf[lay[8]:lay[9]].reshape((e, 3))
    wk = buf[lay[9]:lay[10]]
    R = buf[lay[10]:lay[11]].reshape((3, 3))
    return st, bp, mp, rot, cmdbuf, wconst, gusts, ttab, ev, wk, R


@njit(cache=True)
def truth_row_packed(buf: np.ndarray, lay: np.ndarray, out: np.ndarray) -> None:
    st, bp, mp, rot, cmdbuf, wconst, gusts, ttab, ev, wk, R = unpack(buf, lay)
    truth_row(st, bp, mp, rot, wconst, gusts, ttab, wk, R, out, 0)


@njit(cache=True)
def advance_packed(n_steps: int, buf: np.ndarray, lay: np.ndarray, rng: np.ndarray, row: np.ndarray) -> int:
    """Per-event path in one compiled call: ``n_steps`` steps, then the truth row into ``row`` (1, R_F + n).

    Returns 2 × (events written) + (1 if in ground contact): the Python side needs no other array read.
    """
    st, bp, mp, rot, cmdbuf, wconst, gusts, ttab, ev, wk, R = unpack(buf, lay)
    for _ in range(n_steps):
        step_once(st, bp, mp, rot, cmdbuf, wconst, gusts, ttab, rng, ev, wk, R)
    truth_row(st, bp, mp, rot, wconst, gusts, ttab, wk, R, row, 0)
    return 2 * int(st[ST_NEV]) + (1 if st[ST_MODE] != 0.0 else 0)


@njit(cache=True)
def set_command_packed(buf: np.ndarray, lay: np.ndarray, cmd: np.ndarray) -> bool:
    """Write the ESC command (n,) into the state; False (nothing written) if any entry is not finite."""
    n = lay[12]
    o = lay[0] + ST_F + n
    for i in range(n):
        if not math.isfinite(cmd[i]):
            return False
    for i in range(n):
        buf[o + i] = cmd[i]
    return True
