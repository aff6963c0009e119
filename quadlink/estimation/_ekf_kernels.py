"""Numba kernels of the error-state (multiplicative) EKF in ``quadlink.estimation.ekf``.

Continuous-discrete EKF, Beard Table 4 / Algorithm 2: the prediction is driven by the gyro and the
accelerometer at the IMU rate, the corrections arrive at their own rates. Attitude is a nominal unit
quaternion ``q`` (body FRD -> NED) with a 3-vector body-frame error ``δθ`` (R_true = R̂·Exp(δθ)), which
avoids the Euler singularity of Beard's 9-state filter; Euler angles are derived for the output only.

Nominal state ``xs`` (17): q[w,x,y,z], gyro bias b_g (FRD), p_ned, v_ned, accel z bias b_az, baro
offset b_baro, horizontal wind w_n, w_e (the rotor drag acts on the air-relative velocity v - w). Error
state (16) in the order of ``ERR_NAMES``. All arrays are preallocated by the caller;
the per-sample kernels do not allocate except the small m×m inverse in the correction.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sitl.rigid_body import quat_to_dcm_s  # R_b^n of the nominal quaternion: the plant's own

# nominal-state layout
XQ, XBG, XP, XV, XBAZ, XBB, XW = 0, 4, 7, 10, 13, 14, 15
NX = 17
# error-state layout
ETH, EBG, EP, EV, EBAZ, EBB, EW = 0, 3, 6, 9, 12, 13, 14
NE = 16
ERR_NAMES = (
    "dtheta_x", "dtheta_y", "dtheta_z", "bg_x", "bg_y", "bg_z", "pn", "pe", "pd", "vn", "ve", "vd",
    "ba_z", "baro_offset", "wind_n", "wind_e",
)

# parameter vector layout (float64), filled by ekf.EkfConfig.param_vector
PG, PDRAG, PMODE, PGYN, PGBRW, PACCN, PDRAGN, PABRW, PBBRW, PDTMAX, PGJUMP, PAJUMP, PSPIKEN, \
    PCEILP, PCEILV, PFLOOR, PRESTW, PRESTA, PRESTV, PRESTTOL, PRESTTAU, PRESTH, PWRW = range(23)
NPRM = 23
# memory vector layout (float64)
MGPREV, MAPREV, MNGS, MNAS, MASUM, MACNT, MOMEGA, MNAREJ, MEW, MEA, MVA, MREST = 0, 3, 6, 7, 8, 11, 12, 15, 16, \
    19, 22, 25
NMEM = 26
# counter layout (int64)
CNAN, CGSPIKE, CASPIKE, CAREJ, CANAN, CREST = 0, 1, 2, 3, 4, 5
NCNT = 6
# accelerometer-correction parameters (float64)
AEVERY, ASNOISE, ASDRAG, ASGRAV, AKNORM, AGATE2, AGATE3, ARESET, AZUPT, ASREST = range(10)
NAPRM = 10
NOUT = 8 + NE + 18  # imu_step's ``out``: NIS, innovation norm, innov (6), dx (NE), g, a, f (3 each), R (3x3)
# packed buffers of ``imu_step_packed`` (fewer arguments: the dispatch cost grows with their number).
# float64 ``fbuf``: prm, aprm, mem, out, work (4, NE, NE), H (6, NE), Rm (6, 6); int64 ``ibuf``: cnt, iwork (2, NE²)
FB_PRM = 0
FB_APRM = FB_PRM + NPRM
FB_MEM = FB_APRM + NAPRM
FB_OUT = FB_MEM + NMEM
FB_WORK = FB_OUT + NOUT
FB_H = FB_WORK + 4 * NE * NE
FB_RM = FB_H + 6 * NE
FB_BATCH = FB_RM + 36
# batch region of ``fbuf`` (``imu_batch``): its inputs, outputs, the rate LPF and two 3-vector scratch rows
BT, BTFIX, BWIND, BGPSTO, BMAXGAP, BNTIME, BNGAP, BNIS, BINNOV, BLPF, BLPFA, BLPFHAS, BLPFT, BLPFDROP = range(14)
BLPFY = 14  # (3)
BG = 17  # (3) gyro of the current row
BA = 20  # (3) accel of the current row
BFLAGS = 23  # the BF_* flags so far (read when the kernel raised; 0 between calls)
NBATCH = 24
# Python-side state of ``Ekf`` mirrored for the compiled output row and corrections (``row_into``, ``*_fuse``):
# times of the last GPS / external-position fusion, flags, constants of the corrections, the last NIS and
# innovation per ``ROW_SENSORS`` entry (NaN: none yet)
FB_PY = FB_BATCH + NBATCH
(PY_TGPS, PY_TPOS, PY_INIT, PY_HINIT, PY_BINIT, PY_YAWINIT, PY_DRAG, PY_ATTV, PY_GPSTO, PY_POSTO, PY_GATE1,
 PY_GATE3, PY_GATE6, PY_FLOOR, PY_RSIG, PY_RCOSMAX, PY_BSIG, PY_MSIG, PY_MDECL, PY_RESETN, PY_GPSMIN,
 PY_GPSV2) = range(22)
PY_NIS = 22  # (NSENS)
PY_INNOV = 28  # (NSENS)
PY_TWO = 34  # 2.0 at run time: x ** 2 of the Python code is libm pow(x, 2.0), not always x·x (LLVM folds a literal)
PY_M = 35  # rows of the last ``gps_fuse`` (3 or 6)
NPY = 36
NFB = FB_PY + NPY
# ``imu_batch`` return flags
BF_DROP, BF_ACC, BF_WIND, BF_LPF = 1, 2, 4, 8
# the estimate row's sensors (NIS, innovation; also the index of their gated-measurement counter and of their
# consecutive-rejection count) and counters (``Ekf.rejected`` keys in order); ``estimate_row`` re-exports them
ROW_SENSORS = ("accel", "range", "baro", "mag", "gps", "position")
ROW_COUNTERS = ("accel", "range", "baro", "mag", "gps", "position", "imu_nan", "gyro_spike", "accel_spike",
                "imu_time", "imu_gap", "range_invalid", "baro_nan", "mag_nan", "gps_nan", "numerical", "resets",
                "malformed", "position_nan")
NSENS = 6
NPC = 19
SACC, SRANGE, SBARO, SMAG, SGPS, SPOS = range(NSENS)
C_IMU_NAN, C_GYRO_SPIKE, C_ACCEL_SPIKE, C_NUMERICAL = 6, 7, 8, 15
# int64 ``ibuf``: kernel counters (cnt), the Python-side counters in ``ROW_COUNTERS`` order (-1: key absent; the
# kernel-only entries stay 0 and are added from cnt on output), consecutive rejections per sensor, iwork
IB_CNT = 0
IB_PC = NCNT
IB_CONSEC = IB_PC + NPC
IB_IWORK = IB_CONSEC + NSENS
NIB = IB_IWORK + 2 * NE * NE


@njit(cache=True)
def quat_mul_exp(q, a0, a1, a2):
    """q <- q ⊗ Exp([a0, a1, a2]) (right multiplication: rotation vector in the body frame), normalized."""
    ang = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if ang < 1e-12:
        dw, s = 1.0, 0.5
    else:
        dw = math.cos(0.5 * ang)
        s = math.sin(0.5 * ang) / ang
    dx, dy, dz = s * a0, s * a1, s * a2
    w, x, y, z = q[0], q[1], q[2], q[3]
    nw = w * dw - x * dx - y * dy - z * dz
    nx = w * dx + x * dw + y * dz - z * dy
    ny = w * dy - x * dz + y * dw + z * dx
    nz = w * dz + x * dy - y * dx + z * dw
    n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    q[0], q[1], q[2], q[3] = nw / n, nx / n, ny / n, nz / n


@njit(cache=True)
def _symmetrize_floor(P, floor):
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            m = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = m
            P[j, i] = m
        if P[i, i] < floor:
            P[i, i] = floor


@njit(cache=True)
def _cap_variance(P, i, ceiling):
    """Scale row and column ``i`` so that P[i, i] <= ceiling (a congruence: P stays PSD)."""
    if P[i, i] > ceiling:
        s = math.sqrt(ceiling / P[i, i])
        for j in range(P.shape[0]):
            P[i, j] *= s
            P[j, i] *= s


@njit(cache=True)
def drag_coefficient(prm, fz):
    """Linear rotor-drag coefficient c [1/s] at specific force f_z: c0·sqrt(T/T_hover) with T/m = -f_z."""
    r = -fz / prm[PG]
    if r < 0.0:
        r = 0.0
    return prm[PDRAG] * math.sqrt(r)


@njit(cache=True)
def predict(xs, P, gyro, accel, dt, prm, mem, cnt, F, T1, R):
    """Propagate x̂ and P over ``dt`` with one IMU sample; see ``predict_into`` (this one allocates its scratch)."""
    return predict_into(xs, P, gyro, accel, dt, prm, mem, cnt, F, T1, R, np.empty(3), np.empty(3),
                        np.empty(NE * NE, np.int64), np.empty(NE * NE, np.int64))


@njit(cache=True)
def predict_into(xs, P, gyro, accel, dt, prm, mem, cnt, F, T1, R, g, a, nz_i, nz_k):
    """Propagate x̂ and P over ``dt`` with one IMU sample (Beard Algorithm 2 lines 4-8).

    Returns 0 when the sample was used, 1 when it was dropped (non-finite values). Gyro/accel values
    that jump by more than the spike thresholds from the last accepted sample are replaced by that
    sample (counted), for at most ``PSPIKEN`` consecutive samples. The interval is split into
    substeps of at most ``PDTMAX``; each substep is Φ = I + F·h (+ the exact ½h²·∂a/∂x in the position
    rows) and P <- Φ P Φᵀ + G Q Gᵀ h. ``g``/``a`` (3,) and ``nz_i``/``nz_k`` (NE², int64) are scratch.
    """
    for k in range(3):
        if not (math.isfinite(gyro[k]) and math.isfinite(accel[k])):
            cnt[CNAN] += 1
            return 1
    # --- spike gating on magnitude jumps
    jg = 0.0
    ja = 0.0
    for k in range(3):
        jg = max(jg, abs(gyro[k] - mem[MGPREV + k]))
        ja = max(ja, abs(accel[k] - mem[MAPREV + k]))
    if jg > prm[PGJUMP] and mem[MNGS] < prm[PSPIKEN]:
        mem[MNGS] += 1
        cnt[CGSPIKE] += 1
        for k in range(3):
            g[k] = mem[MGPREV + k]
    else:
        mem[MNGS] = 0
        for k in range(3):
            g[k] = gyro[k]
            mem[MGPREV + k] = gyro[k]
    if ja > prm[PAJUMP] and mem[MNAS] < prm[PSPIKEN]:
        mem[MNAS] += 1
        cnt[CASPIKE] += 1
        for k in range(3):
            a[k] = mem[MAPREV + k]
    else:
        mem[MNAS] = 0
        for k in range(3):
            a[k] = accel[k]
            mem[MAPREV + k] = accel[k]
    for k in range(3):
        mem[MASUM + k] += a[k]
    mem[MACNT] += 1
    if dt <= 0.0:
        return 0
    _rest_detect(xs, g, a, dt, prm, mem)
    nsub = int(math.ceil(dt / prm[PDTMAX] - 1e-9))
    if nsub < 1:
        nsub = 1
    h = dt / nsub
    grav = prm[PG]
    # at rest (e.g. on the ground, possibly tilted) the horizontal specific force is a contact force, not
    # rotor drag: propagate with the measured f (a = R f + g = 0) and correct with gravity + zero velocity
    drag_mode = prm[PMODE] > 0.5 and mem[MREST] < 0.5
    n = NE
    for _ in range(nsub):
        wx = g[0] - xs[XBG]
        wy = g[1] - xs[XBG + 1]
        wz = g[2] - xs[XBG + 2]
        mem[MOMEGA], mem[MOMEGA + 1], mem[MOMEGA + 2] = wx, wy, wz
        quat_to_dcm_s(xs[XQ], xs[XQ + 1], xs[XQ + 2], xs[XQ + 3], R)
        fx, fy, fz = a[0], a[1], a[2] - xs[XBAZ]
        vn, ve, vd = xs[XV], xs[XV + 1], xs[XV + 2]
        an, ae = vn - xs[XW], ve - xs[XW + 1]  # air-relative velocity
        c = 0.0
        if drag_mode:
            # Beard §5.2 with linear rotor drag: the horizontal specific force of a multirotor is drag,
            # f_xy = -c·v_b,xy, not gravity; only f_z (thrust) drives the prediction.
            c = drag_coefficient(prm, fz)
            vbx = R[0, 0] * an + R[1, 0] * ae + R[2, 0] * vd
            vby = R[0, 1] * an + R[1, 1] * ae + R[2, 1] * vd
            vbz = R[0, 2] * an + R[1, 2] * ae + R[2, 2] * vd
            fx = -c * vbx
            fy = -c * vby
        else:
            vbx = vby = vbz = 0.0
        ax = R[0, 0] * fx + R[0, 1] * fy + R[0, 2] * fz
        ay = R[1, 0] * fx + R[1, 1] * fy + R[1, 2] * fz
        az = R[2, 0] * fx + R[2, 1] * fy + R[2, 2] * fz + grav
        # ---- error-state Jacobian F (continuous)
        F[:, :] = 0.0
        # dθ' = -[ω]x dθ - dbg
        F[ETH + 0, ETH + 1] = wz
        F[ETH + 0, ETH + 2] = -wy
        F[ETH + 1, ETH + 0] = -wz
        F[ETH + 1, ETH + 2] = wx
        F[ETH + 2, ETH + 0] = wy
        F[ETH + 2, ETH + 1] = -wx
        for k in range(3):
            F[ETH + k, EBG + k] = -1.0
            F[EP + k, EV + k] = 1.0
        # dv' = -R [f]x dθ (+ R D [v_b]x dθ + R D Rᵀ dv in drag mode) - R e3 db_az
        # M = [f]x - D [v_b]x with D = diag(-c, -c, 0); row i of (D [v_b]x) = d_i · row i of [v_b]x
        m00, m01, m02 = 0.0, -fz, fy
        m10, m11, m12 = fz, 0.0, -fx
        m20, m21, m22 = -fy, fx, 0.0
        if drag_mode:
            # [v_b]x rows: (0,-vbz,vby), (vbz,0,-vbx); D rows scale by -c
            m01 -= c * vbz
            m02 += c * vby
            m10 += c * vbz
            m12 -= c * vbx
        # drag mode: c = c0·sqrt(-(f_z - b_az)/g) also depends on b_az: ∂f_xy/∂b_az = -v_b,xy·∂c/∂b_az
        dcb = 0.0
        if drag_mode and fz < 0.0:
            dcb = c / (2.0 * (-fz))
        for i in range(3):
            F[EV + i, ETH + 0] = -(R[i, 0] * m00 + R[i, 1] * m10 + R[i, 2] * m20)
            F[EV + i, ETH + 1] = -(R[i, 0] * m01 + R[i, 1] * m11 + R[i, 2] * m21)
            F[EV + i, ETH + 2] = -(R[i, 0] * m02 + R[i, 1] * m12 + R[i, 2] * m22)
            F[EV + i, EBAZ] = -R[i, 2] - dcb * (R[i, 0] * vbx + R[i, 1] * vby)
            if drag_mode:
                for j in range(3):
                    F[EV + i, EV + j] = -c * (R[i, 0] * R[j, 0] + R[i, 1] * R[j, 1])
                for j in range(2):
                    F[EV + i, EW + j] = c * (R[i, 0] * R[j, 0] + R[i, 1] * R[j, 1])
        # ---- Φ = I + F h, position rows exact for the double integrator: + ½h² F[v, :]
        hh = 0.5 * h * h
        for i in range(3):
            for j in range(n):
                F[EP + i, j] += 0.5 * h * F[EV + i, j]
        for i in range(n):
            for j in range(n):
                F[i, j] *= h
            F[i, i] += 1.0
        # P <- Φ P Φᵀ using the nonzeros of Φ (about 70 of 256)
        nnz = 0
        for i in range(n):
            for k in range(n):
                if F[i, k] != 0.0:
                    nz_i[nnz] = i
                    nz_k[nnz] = k
                    nnz += 1
        T1[:, :] = 0.0
        for e in range(nnz):  # T1 = Φ P
            i, k = nz_i[e], nz_k[e]
            f = F[i, k]
            for j in range(n):
                T1[i, j] += f * P[k, j]
        P[:, :] = 0.0
        for e in range(nnz):  # P = T1 Φᵀ
            j, k = nz_i[e], nz_k[e]
            f = F[j, k]
            for i in range(n):
                P[i, j] += T1[i, k] * f
        # ---- process noise G Q Gᵀ h
        qg = prm[PGYN] ** 2 * h
        qbg = prm[PGBRW] ** 2 * h
        for k in range(3):
            P[ETH + k, ETH + k] += qg
            P[EBG + k, EBG + k] += qbg
        qz = prm[PACCN] ** 2 * h
        qxy = (prm[PDRAGN] ** 2 if drag_mode else prm[PACCN] ** 2) * h
        for i in range(3):
            for j in range(3):
                P[EV + i, EV + j] += qxy * (R[i, 0] * R[j, 0] + R[i, 1] * R[j, 1]) + qz * R[i, 2] * R[j, 2]
        P[EBAZ, EBAZ] += prm[PABRW] ** 2 * h
        P[EBB, EBB] += prm[PBBRW] ** 2 * h
        P[EW, EW] += prm[PWRW] ** 2 * h
        P[EW + 1, EW + 1] += prm[PWRW] ** 2 * h
        # ---- nominal state (attitude exact for constant ω over h)
        quat_mul_exp(xs[XQ:XQ + 4], wx * h, wy * h, wz * h)
        xs[XP] += vn * h + hh * ax
        xs[XP + 1] += ve * h + hh * ay
        xs[XP + 2] += vd * h + hh * az
        xs[XV] += ax * h
        xs[XV + 1] += ay * h
        xs[XV + 2] += az * h
    _symmetrize_floor(P, prm[PFLOOR])
    for k in range(2):
        _cap_variance(P, EP + k, prm[PCEILP])
        _cap_variance(P, EV + k, prm[PCEILV])
        _cap_variance(P, EW + k, prm[PCEILV])
    _cap_variance(P, EV + 2, prm[PCEILV])
    return 0


@njit(cache=True)
def joseph_update(xs, P, innov, H, Rm, gate, force, floor, dx_out, W1, W2):
    """One correction (Beard Algorithm 2 lines 10-13) in Joseph form, χ²-gated on the NIS.

    ``innov`` (m,), ``H`` (m, 14), ``Rm`` (m, m); ``W1``/``W2`` are (14, 14) work arrays. Returns the NIS;
    state and P change only when NIS <= ``gate`` (or ``force``). A non-finite innovation covariance or
    result leaves state and P unchanged and returns NaN. The Joseph form P+ = (I-KH)P(I-KH)ᵀ + KRKᵀ is evaluated as
    B = P - K(HP), P+ = B - (BHᵀ)Kᵀ + KRKᵀ (the same product, O(n²m) instead of O(n³)).
    """
    m = innov.shape[0]
    n = P.shape[0]
    PHt = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(n):
                hjk = H[j, k]
                if hjk != 0.0:
                    s += P[i, k] * hjk
            PHt[i, j] = s
    S = Rm.copy()
    for i in range(m):
        for j in range(m):
            s = 0.0
            for k in range(n):
                s += H[i, k] * PHt[k, j]
            S[i, j] += s
    if m == 1:
        Si = np.empty((1, 1))
        Si[0, 0] = 1.0 / S[0, 0]
    else:
        for i in range(m):
            for j in range(m):
                if not math.isfinite(S[i, j]):  # (np.linalg.inv would raise): a numerical failure
                    return math.nan
        Si = np.linalg.inv(S)
    nis = 0.0
    for i in range(m):
        for j in range(m):
            nis += innov[i] * Si[i, j] * innov[j]
    if not math.isfinite(nis) or nis < 0.0:
        return math.nan
    if nis > gate and not force:
        return nis
    K = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(m):
                s += PHt[i, k] * Si[k, j]
            K[i, j] = s
    dx = np.zeros(n)
    for i in range(n):
        s = 0.0
        for j in range(m):
            s += K[i, j] * innov[j]
        dx[i] = s
        if not math.isfinite(s):
            return math.nan
    # B = P - K (H P) = P - K PHtᵀ   (W1)
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(m):
                s += K[i, k] * PHt[j, k]
            W1[i, j] = P[i, j] - s
    # BHt = B Hᵀ (n×m)
    BHt = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(n):
                hjk = H[j, k]
                if hjk != 0.0:
                    s += W1[i, k] * hjk
            BHt[i, j] = s
    KR = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(m):
                s += K[i, k] * Rm[k, j]
            KR[i, j] = s
    ok = True
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(m):
                s += (KR[i, k] - BHt[i, k]) * K[j, k]
            v = W1[i, j] + s
            W2[i, j] = v
            if not math.isfinite(v):
                ok = False
    if not ok:
        return math.nan
    P[:, :] = W2
    _symmetrize_floor(P, floor)
    for i in range(n):
        dx_out[i] = dx[i]
    inject(xs, dx)
    return nis


@njit(cache=True)
def joseph_update1(xs, P, innov, H, Rm, gate, floor, dx_out, W1, W2, V, nzh):
    """``joseph_update`` for one measurement row (m = 1, not forced) without allocations: the same operations in
    the same order (each sum starts at 0.0 and runs over k ascending; the H sums over its nonzeros), so the same
    results bit for bit. ``V`` (3, NE) float and ``nzh`` (NE,) int64 are scratch."""
    n = P.shape[0]
    nh = 0
    for k in range(n):
        if H[0, k] != 0.0:
            nzh[nh] = k
            nh += 1
    PHt, Kc, BK = V[0], V[1], V[2]
    for i in range(n):
        s = 0.0
        for e in range(nh):
            k = nzh[e]
            s += P[i, k] * H[0, k]
        PHt[i] = s
    s = 0.0
    for k in range(n):
        s += H[0, k] * PHt[k]
    si = 1.0 / (Rm[0, 0] + s)
    y = innov[0]
    nis = 0.0
    nis += y * si * y
    if not math.isfinite(nis) or nis < 0.0:
        return math.nan
    if nis > gate:
        return nis
    for i in range(n):
        Kc[i] = 0.0 + PHt[i] * si
    for i in range(n):
        if not math.isfinite(0.0 + Kc[i] * y):
            return math.nan
    for i in range(n):  # B = P - K (H P)
        ki = Kc[i]
        for j in range(n):
            W1[i, j] = P[i, j] - (0.0 + ki * PHt[j])
    r = Rm[0, 0]
    for i in range(n):  # KR - B Hᵀ
        b = 0.0
        for e in range(nh):
            k = nzh[e]
            b += W1[i, k] * H[0, k]
        BK[i] = (0.0 + Kc[i] * r) - b
    ok = True
    for i in range(n):
        c = BK[i]
        for j in range(n):
            v = W1[i, j] + (0.0 + c * Kc[j])
            W2[i, j] = v
            if not math.isfinite(v):
                ok = False
    if not ok:
        return math.nan
    P[:, :] = W2
    _symmetrize_floor(P, floor)
    for i in range(n):
        dx_out[i] = 0.0 + Kc[i] * y
    inject(xs, dx_out)
    return nis


@njit(cache=True)
def inject(xs, dx):
    """Fold an error-state correction into the nominal state (the reset Jacobian ≈ I is neglected)."""
    quat_mul_exp(xs[XQ:XQ + 4], dx[ETH], dx[ETH + 1], dx[ETH + 2])
    for k in range(3):
        xs[XBG + k] += dx[EBG + k]
        xs[XP + k] += dx[EP + k]
        xs[XV + k] += dx[EV + k]
    xs[XBAZ] += dx[EBAZ]
    xs[XBB] += dx[EBB]
    xs[XW] += dx[EW]
    xs[XW + 1] += dx[EW + 1]


# ------------------------------------------------------------------------------ measurement models
@njit(cache=True)
def accel_model(xs, prm, drag_mode, f, n_avg, s_noise, s_drag, s_grav, k_norm, innov, H, Rm):
    """Accelerometer correction model; fills innov/H/Rm and returns m (2 or 3).

    drag mode (multirotor, Beard §5.2): y = f_xy = -c·(Rᵀ v)_xy (linear rotor drag), which makes the
    horizontal velocity — and through v' = R f + g the roll and pitch — observable without assuming
    that the accelerometer sees gravity. gravity mode: y = f = Rᵀ(0, 0, -g) + e3·b_az with σ inflated by
    k_norm·| |f| - g | (trust reduced when the specific force is far from 1 g). ``f`` is the mean of
    ``n_avg`` samples: R = s_noise²/n_avg + s_model² (the model error does not average down).
    """
    R = np.empty((3, 3))
    quat_to_dcm_s(xs[XQ], xs[XQ + 1], xs[XQ + 2], xs[XQ + 3], R)
    H[:, :] = 0.0
    Rm[:, :] = 0.0
    vn, ve, vd = xs[XV], xs[XV + 1], xs[XV + 2]
    if drag_mode:
        c = drag_coefficient(prm, f[2] - xs[XBAZ])
        vb = np.empty(3)
        an, ae = vn - xs[XW], ve - xs[XW + 1]
        for k in range(3):
            vb[k] = R[0, k] * an + R[1, k] * ae + R[2, k] * vd
        innov[0] = f[0] + c * vb[0]
        innov[1] = f[1] + c * vb[1]
        # v_b(δθ, δv) = v̂_b + [v̂_b]x δθ + R̂ᵀ δv
        H[0, ETH + 1] = -c * (-vb[2])
        H[0, ETH + 2] = -c * vb[1]
        H[1, ETH + 0] = -c * vb[2]
        H[1, ETH + 2] = -c * (-vb[0])
        for j in range(3):
            H[0, EV + j] = -c * R[j, 0]
            H[1, EV + j] = -c * R[j, 1]
        for j in range(2):
            H[0, EW + j] = c * R[j, 0]
            H[1, EW + j] = c * R[j, 1]
        fzc = f[2] - xs[XBAZ]
        if fzc < 0.0:  # c depends on b_az through f_z
            dcb = c / (2.0 * (-fzc))
            H[0, EBAZ] = -vb[0] * dcb
            H[1, EBAZ] = -vb[1] * dcb
        s2 = s_noise * s_noise / n_avg + s_drag * s_drag
        Rm[0, 0] = s2
        Rm[1, 1] = s2
        return 2
    g = prm[PG]
    h0 = np.empty(3)
    for k in range(3):
        h0[k] = -g * R[2, k]
    h0[2] += xs[XBAZ]
    for k in range(3):
        innov[k] = f[k] - h0[k]
    h0[2] -= xs[XBAZ]
    # h(δθ) = h0 + [h0]x δθ
    H[0, ETH + 1] = -h0[2]
    H[0, ETH + 2] = h0[1]
    H[1, ETH + 0] = h0[2]
    H[1, ETH + 2] = -h0[0]
    H[2, ETH + 0] = -h0[1]
    H[2, ETH + 1] = h0[0]
    H[2, EBAZ] = 1.0
    fn = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    s = s_noise * s_noise / n_avg + s_grav * s_grav + (k_norm * (fn - g)) ** 2
    for k in range(3):
        Rm[k, k] = s
    return 3


@njit(cache=True)
def heading_model(xs, psi_meas, sigma, innov, H, Rm):
    """Yaw measurement (tilt-compensated magnetic heading): y = ψ; ∂ψ/∂δθ = (∂ψ/∂ε_world)·R̂."""
    R = np.empty((3, 3))
    quat_to_dcm_s(xs[XQ], xs[XQ + 1], xs[XQ + 2], xs[XQ + 3], R)
    psi = math.atan2(R[1, 0], R[0, 0])
    d = R[0, 0] * R[0, 0] + R[1, 0] * R[1, 0]
    e0 = -R[0, 0] * R[2, 0] / d
    e1 = -R[1, 0] * R[2, 0] / d
    e2 = 1.0
    H[:, :] = 0.0
    for j in range(3):
        H[0, ETH + j] = e0 * R[0, j] + e1 * R[1, j] + e2 * R[2, j]
    v = psi_meas - psi
    innov[0] = (v + math.pi) % (2.0 * math.pi) - math.pi
    Rm[0, 0] = sigma * sigma
    return 1


@njit(cache=True)
def imu_step(xs, P, gyro, accel, dt, prm, aprm, mem, cnt, out, work, H, Rm, iwork):
    """One IMU sample: prediction, then the accelerometer correction when ``AEVERY`` samples have been
    averaged. Returns 1 if the sample was dropped, 2 if an accelerometer correction ran, else 0;
    ``out[0]`` the accelerometer NIS, ``out[1]`` the innovation norm of the last correction, ``out[2:8]``
    and ``out[8:8 + NE]`` scratch, ``out[8 + NE:NOUT]`` more scratch (g, a, f, R). ``work`` is (4, NE, NE) and
    ``iwork`` (2, NE²) int64 scratch (no allocation per sample outside the corrections)."""
    F, T1, W1, W2 = work[0], work[1], work[2], work[3]
    innov = out[2:8]
    dx = out[8:8 + NE]
    o = 8 + NE
    g = out[o:o + 3]
    a = out[o + 3:o + 6]
    f = out[o + 6:o + 9]
    R = out[o + 9:o + 18].reshape((3, 3))
    st = predict_into(xs, P, gyro, accel, dt, prm, mem, cnt, F, T1, R, g, a, iwork[0], iwork[1])
    if st != 0:
        return st
    every = aprm[AEVERY]
    if every <= 0.0 or mem[MACNT] < every:
        return 0
    n_avg = mem[MACNT]
    for k in range(3):
        f[k] = mem[MASUM + k] / n_avg
        mem[MASUM + k] = 0.0
    mem[MACNT] = 0.0
    rest = mem[MREST] > 0.5
    drag_mode = prm[PMODE] > 0.5 and not rest
    s_grav = aprm[ASREST] if rest else aprm[ASGRAV]
    m = accel_model(xs, prm, drag_mode, f, n_avg, aprm[ASNOISE], aprm[ASDRAG], s_grav, aprm[AKNORM], innov, H, Rm)
    gate = aprm[AGATE2] if m == 2 else aprm[AGATE3]
    force = mem[MNAREJ] >= aprm[ARESET]
    nis = joseph_update(xs, P, innov[:m], H[:m], Rm[:m, :m], gate, force, prm[PFLOOR], dx, W1, W2)
    s = 0.0
    for k in range(m):
        s += innov[k] * innov[k]
    out[0] = nis
    out[1] = math.sqrt(s)
    if not math.isfinite(nis):
        cnt[CANAN] += 1
    elif nis > gate and not force:
        cnt[CAREJ] += 1
        mem[MNAREJ] += 1.0
    else:
        mem[MNAREJ] = 0.0
    if rest:  # zero-velocity update
        cnt[CREST] += 1
        H[:, :] = 0.0
        Rm[:, :] = 0.0
        for k in range(3):
            innov[k] = -xs[XV + k]
            H[k, EV + k] = 1.0
            Rm[k, k] = aprm[AZUPT] * aprm[AZUPT]
        joseph_update(xs, P, innov[:3], H[:3], Rm[:3, :3], 1e300, True, prm[PFLOOR], dx, W1, W2)
    return 2


@njit(cache=True)
def _rest_detect(xs, g, a, dt, prm, mem):
    """At-rest flag from exponential window statistics (time constant PRESTTAU): mean bias-corrected rate,
    accelerometer standard deviation and | |f| - g |, the estimated speed, and the height above the ground
    (at most PRESTH: a quiet IMU alone cannot tell ground contact from a slowly drifting hover)."""
    al = math.exp(-dt / prm[PRESTTAU])
    for k in range(3):
        mem[MEW + k] = al * mem[MEW + k] + (1.0 - al) * (g[k] - xs[XBG + k])
        d = a[k] - mem[MEA + k]
        mem[MEA + k] += (1.0 - al) * d
        mem[MVA + k] = al * (mem[MVA + k] + (1.0 - al) * d * d)
    wn = math.sqrt(mem[MEW] ** 2 + mem[MEW + 1] ** 2 + mem[MEW + 2] ** 2)
    fn = math.sqrt(mem[MEA] ** 2 + mem[MEA + 1] ** 2 + mem[MEA + 2] ** 2)
    va = max(mem[MVA], max(mem[MVA + 1], mem[MVA + 2]))
    vn = math.sqrt(xs[XV] ** 2 + xs[XV + 1] ** 2 + xs[XV + 2] ** 2)
    rest = (wn < prm[PRESTW] and va < prm[PRESTA] ** 2 and abs(fn - prm[PG]) < prm[PRESTTOL]
            and vn < prm[PRESTV] and -xs[XP + 2] < prm[PRESTH])
    mem[MREST] = 1.0 if rest else 0.0


@njit(cache=True)
def euler_from_quat(q, out):
    """ZYX Euler angles [phi, theta, psi] of a unit quaternion [w, x, y, z] (as sitl.rotations.quat_to_euler)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    r10 = 2 * (x * y + w * z)
    r00 = 1 - 2 * (y * y + z * z)
    out[0] = math.atan2(r21, r22)
    out[1] = -math.asin(min(1.0, max(-1.0, r20)))
    out[2] = math.atan2(r10, r00)


@njit(cache=True)
def pack_output(xs, P, mem, out):
    """out[0:3] Euler, out[3:6] rates (bias-corrected gyro), out[6:20] diag(P); returns True if all finite."""
    euler_from_quat(xs[XQ:XQ + 4], out[0:3])
    ok = True
    for k in range(3):
        out[3 + k] = mem[MOMEGA + k]
    for i in range(NE):
        out[6 + i] = P[i, i]
        if not math.isfinite(P[i, i]):
            ok = False
    for i in range(NX):
        if not math.isfinite(xs[i]):
            ok = False
    return ok


@njit(cache=True)
def imu_step_packed(xs, P, gyro, accel, dt, fbuf, ibuf):
    """``imu_step`` with its parameter, memory and scratch arrays taken from the packed ``fbuf``/``ibuf``
    (layout ``FB_*``/``IB_*``); the same arithmetic, seven arguments instead of fourteen. After an accelerometer
    correction its NIS and innovation norm are also stored for the estimate row (``PY_NIS``/``PY_INNOV``)."""
    st = imu_step(xs, P, gyro, accel, dt, fbuf[FB_PRM:FB_PRM + NPRM], fbuf[FB_APRM:FB_APRM + NAPRM],
                  fbuf[FB_MEM:FB_MEM + NMEM], ibuf[IB_CNT:IB_CNT + NCNT], fbuf[FB_OUT:FB_OUT + NOUT],
                  fbuf[FB_WORK:FB_H].reshape((4, NE, NE)), fbuf[FB_H:FB_RM].reshape((6, NE)),
                  fbuf[FB_RM:FB_RM + 36].reshape((6, 6)), ibuf[IB_IWORK:NIB].reshape((2, NE * NE)))
    if st == 2:
        fbuf[FB_PY + PY_NIS + SACC] = fbuf[FB_OUT]
        fbuf[FB_PY + PY_INNOV + SACC] = fbuf[FB_OUT + 1]
    return st


# ``estimate_into`` layout: nominal state (NX), Euler (3), rates (3), diag(P) (NE)
EO_X = 0
EO_EUL = NX
EO_RATES = NX + 3
EO_COV = NX + 6
NEO = NX + 6 + NE


@njit(cache=True)
def estimate_into(xs, P, mem, out, nan_mask, att_var_max):
    """Fill ``out`` (``EO_*`` layout) for ``Ekf.estimate``: x̂ with p_n,p_e NaN if ``nan_mask & 1`` and v_n,v_e
    NaN if ``nan_mask & 2``, Euler angles, bias-corrected rates and diag(P). Returns 0 if x̂ or diag(P) has
    a non-finite value, else 2 if both roll/pitch variances are below ``att_var_max``, else 1."""
    ok = True
    for i in range(NX):
        v = xs[i]
        out[EO_X + i] = v
        if not math.isfinite(v):
            ok = False
    for i in range(NE):
        v = P[i, i]
        out[EO_COV + i] = v
        if not math.isfinite(v):
            ok = False
    euler_from_quat(xs[XQ:XQ + 4], out[EO_EUL:EO_EUL + 3])
    for k in range(3):
        out[EO_RATES + k] = mem[MOMEGA + k]
    if nan_mask & 1:
        out[EO_X + XP] = np.nan
        out[EO_X + XP + 1] = np.nan
    if nan_mask & 2:
        out[EO_X + XV] = np.nan
        out[EO_X + XV + 1] = np.nan
    if not ok:
        return 0
    if out[EO_COV + ETH] < att_var_max and out[EO_COV + ETH + 1] < att_var_max:
        return 2
    return 1


@njit(cache=True, inline="always")
def _rate_lpf_update(b, u, t):
    """``LowPassFilter.update(u, t)`` (Beard eq. 45) on the batch region ``b`` (BLPF*): the same arithmetic."""
    if not (math.isfinite(u[0]) and math.isfinite(u[1]) and math.isfinite(u[2]) and math.isfinite(t)):
        b[BLPFDROP] += 1.0
        return
    if b[BLPFHAS] < 0.5 or b[BLPFA] <= 0.0:
        for k in range(3):
            b[BLPFY + k] = u[k]
        b[BLPFT] = t
        b[BLPFHAS] = 1.0
        return
    T = t - b[BLPFT]
    if T < 0.0:
        b[BLPFDROP] += 1.0
        return
    alpha = math.exp(-b[BLPFA] * T)
    for k in range(3):
        b[BLPFY + k] *= alpha
    c = 1.0 - alpha
    for k in range(3):
        b[BLPFY + k] += c * u[k]
    b[BLPFT] = t


@njit(cache=True)
def imu_batch(xs, P, t, gyro, accel, i0, fbuf, ibuf):
    """Rows ``i0:`` of an IMU block through ``imu_step_packed``, exactly as ``Ekf.predict`` does per sample.

    ``t`` (n,), ``gyro``/``accel`` (n, 3). The batch region ``b = fbuf[FB_BATCH:]`` holds the filter time
    (``BT``, in/out), the last GPS/external-position fusion time ``BTFIX``, the wind flag ``BWIND`` with the
    timeout ``BGPSTO``, the gap limit ``BMAXGAP``, counts of time-dropped and gap rows (``BNTIME``/``BNGAP``,
    accumulated), the last accelerometer NIS/innovation norm and the rate LPF state (``BLPF*``). Per row:
    a time that does not advance is dropped, a gap above ``BMAXGAP`` counted, the sample stepped; when it was
    used the clock advances, the wind random walk stops after the GPS timeout (``PWRW`` = 0) and the rate LPF
    filters the bias-corrected rate. Returns ``BF_*`` flags of what happened, or -1 (nothing done) when the
    shapes do not match.
    """
    n = t.shape[0]
    if gyro.shape[0] != n or accel.shape[0] != n or gyro.shape[1] != 3 or accel.shape[1] != 3:
        return -1
    b = fbuf[FB_BATCH:FB_BATCH + NBATCH]
    prm = fbuf[FB_PRM:FB_PRM + NPRM]
    mem = fbuf[FB_MEM:FB_MEM + NMEM]
    g = b[BG:BG + 3]
    a = b[BA:BA + 3]
    omega = mem[MOMEGA:MOMEGA + 3]
    tl = b[BT]
    max_gap = b[BMAXGAP]
    lpf = b[BLPF] > 0.5
    flags = BF_LPF if lpf else 0
    b[BFLAGS] = flags
    for i in range(i0, n):
        ti = t[i]
        dt = ti - tl
        if not dt > 0.0:  # NaN time, duplicate or out of order
            b[BNTIME] += 1.0
            flags |= BF_DROP
            b[BFLAGS] = flags
            continue
        if dt > max_gap:
            b[BNGAP] += 1.0
            flags |= BF_DROP
            b[BFLAGS] = flags
        for k in range(3):
            g[k] = gyro[i, k]
            a[k] = accel[i, k]
        st = imu_step_packed(xs, P, g, a, dt, fbuf, ibuf)
        if st == 1:
            continue
        tl = ti
        if b[BWIND] > 0.5 and ti - b[BTFIX] > b[BGPSTO]:
            b[BWIND] = 0.0
            prm[PWRW] = 0.0
            flags |= BF_WIND
        if st == 2:
            b[BNIS] = fbuf[FB_OUT]
            b[BINNOV] = fbuf[FB_OUT + 1]
            flags |= BF_ACC
        if lpf:
            _rate_lpf_update(b, omega, ti)
        b[BT] = tl  # kept per row: a consistent state if a later row raises
        b[BFLAGS] = flags
    b[BFLAGS] = 0.0  # (0 between calls)
    return flags


@njit(cache=True)
def imu_batch_rows(xs, P, rows, i0, fbuf, ibuf):
    """``imu_batch`` on IMU rows ``[t, gx, gy, gz, ax, ay, az]`` (n, 7): one array argument instead of three."""
    if rows.shape[1] != 7:
        return -1
    return imu_batch(xs, P, rows[:, 0], rows[:, 1:4], rows[:, 4:7], i0, fbuf, ibuf)


# ------------------------------------------------------------------------------ estimate row, corrections
# ``Ekf.estimate_row`` layout (``estimate_row.py`` documents it and names the columns)
ROW_TIME = 0
ROW_EST = 1
ROW_HEALTHY = ROW_EST + NEO
ROW_NIS = ROW_HEALTHY + 1
ROW_INNOV = ROW_NIS + NSENS
ROW_COUNT = ROW_INNOV + NSENS
ROW_SIZE = ROW_COUNT + NPC
NOT_HANDLED = -1.0  # the ``*_fuse`` kernels' "not the plain fusion: nothing changed, use the Python path"


@njit(cache=True)
def row_into(xs, P, fbuf, ibuf, out, t):
    """``Ekf.estimate_row`` in one call: time, the ``estimate_into`` block (N/E masked as ``Ekf._nan_mask``),
    healthy, the last NIS/innovation per sensor and the counters (``ROW_COUNTERS``, NaN for absent keys).
    Returns 0, or -1 (nothing written) when ``out`` is shorter than ``ROW_SIZE``."""
    if out.shape[0] < ROW_SIZE:
        return -1
    py = fbuf[FB_PY:FB_PY + NPY]
    out[ROW_TIME] = t if t == t else 0.0
    if (t - py[PY_TGPS]) <= py[PY_GPSTO] or (t - py[PY_TPOS]) <= py[PY_POSTO]:
        mask = 0
    else:
        mask = 1 if py[PY_DRAG] > 0.5 else 3
    code = estimate_into(xs, P, fbuf[FB_MEM:FB_MEM + NMEM], out[ROW_EST:ROW_HEALTHY], mask, py[PY_ATTV])
    out[ROW_HEALTHY] = 1.0 if (py[PY_INIT] > 0.5 and code == 2) else 0.0
    for i in range(NSENS):
        out[ROW_NIS + i] = py[PY_NIS + i]
        out[ROW_INNOV + i] = py[PY_INNOV + i]
    for i in range(NPC):
        v = ibuf[IB_PC + i]
        out[ROW_COUNT + i] = np.nan if v < 0 else float(v)
    out[ROW_COUNT + SACC] += float(ibuf[IB_CNT + CAREJ])
    out[ROW_COUNT + C_IMU_NAN] += float(ibuf[IB_CNT + CNAN])
    out[ROW_COUNT + C_GYRO_SPIKE] += float(ibuf[IB_CNT + CGSPIKE])
    out[ROW_COUNT + C_ACCEL_SPIKE] += float(ibuf[IB_CNT + CASPIKE])
    out[ROW_COUNT + C_NUMERICAL] += float(ibuf[IB_CNT + CANAN])
    return 0


@njit(cache=True)
def _fuse_packed(xs, P, fbuf, ibuf, s, m, gate):
    """``Ekf._fuse`` on the packed scratch (innovation ``FB_OUT + 2``, H ``FB_H``, R ``FB_RM``, m rows): the gated
    Joseph update and its bookkeeping (counters, consecutive rejections, last NIS; the innovation for m = 1 —
    ``Ekf`` stores the norm of longer ones itself, with numpy's dot). Returns the NIS (NaN: numerical failure)."""
    innov = fbuf[FB_OUT + 2:FB_OUT + 2 + m]
    H = fbuf[FB_H:FB_H + m * NE].reshape((m, NE))
    Rm = fbuf[FB_RM:FB_RM + m * m].reshape((m, m))
    W1 = fbuf[FB_WORK + 2 * NE * NE:FB_WORK + 3 * NE * NE].reshape((NE, NE))
    W2 = fbuf[FB_WORK + 3 * NE * NE:FB_H].reshape((NE, NE))
    py = fbuf[FB_PY:FB_PY + NPY]
    dx = fbuf[FB_OUT + 8:FB_OUT + 8 + NE]
    if m == 1:
        V = fbuf[FB_WORK:FB_WORK + 3 * NE].reshape((3, NE))  # (rows of the IMU kernel's F: scratch)
        nis = joseph_update1(xs, P, innov, H, Rm, gate, py[PY_FLOOR], dx, W1, W2, V, ibuf[IB_IWORK:IB_IWORK + NE])
        py[PY_INNOV + s] = abs(innov[0])
    else:
        nis = joseph_update(xs, P, innov, H, Rm, gate, False, py[PY_FLOOR], dx, W1, W2)
    if not nis == nis:
        ibuf[IB_PC + C_NUMERICAL] += 1
        return nis
    py[PY_NIS + s] = nis
    if nis > gate:
        ibuf[IB_PC + s] += 1
        ibuf[IB_CONSEC + s] += 1
        return nis
    ibuf[IB_CONSEC + s] = 0
    return nis


@njit(cache=True)
def _clear_hr(fbuf, m):
    """Zero the first m rows of the packed H and the m×m R."""
    for i in range(m * NE):
        fbuf[FB_H + i] = 0.0
    for i in range(m * m):
        fbuf[FB_RM + i] = 0.0


@njit(cache=True)
def range_fuse(xs, P, fbuf, ibuf, range_m, valid, min_m, max_m):
    """``Ekf.correct_range`` when the sample is usable, the height initialized and no reset due: the NIS;
    otherwise ``NOT_HANDLED`` with nothing changed. The same arithmetic as the Python method."""
    py = fbuf[FB_PY:FB_PY + NPY]
    x, y = xs[XQ + 1], xs[XQ + 2]
    c22 = 1.0 - 2.0 * (x * x + y * y)
    if not (valid and math.isfinite(range_m) and min_m <= range_m and range_m <= max_m and c22 >= py[PY_RCOSMAX]):
        return NOT_HANDLED
    if py[PY_HINIT] < 0.5 or ibuf[IB_CONSEC + SRANGE] >= py[PY_RESETN]:
        return NOT_HANDLED
    _clear_hr(fbuf, 1)
    fbuf[FB_OUT + 2] = range_m * c22 + xs[XP + 2]
    fbuf[FB_H + EP + 2] = -1.0
    fbuf[FB_RM] = math.pow(py[PY_RSIG] * c22, py[PY_TWO])  # (σ·c22) ** 2 as numpy computes it
    return _fuse_packed(xs, P, fbuf, ibuf, SRANGE, 1, py[PY_GATE1])


@njit(cache=True)
def baro_fuse(xs, P, fbuf, ibuf, alt):
    """``Ekf.correct_baro`` for a finite altitude once the offset is set and no reset is due (else ``NOT_HANDLED``)."""
    py = fbuf[FB_PY:FB_PY + NPY]
    if not math.isfinite(alt) or py[PY_BINIT] < 0.5 or ibuf[IB_CONSEC + SBARO] >= py[PY_RESETN]:
        return NOT_HANDLED
    _clear_hr(fbuf, 1)
    sb = py[PY_BSIG]
    fbuf[FB_OUT + 2] = alt - (-xs[XP + 2] + xs[XBB])
    fbuf[FB_H + EP + 2] = -1.0
    fbuf[FB_H + EBB] = 1.0
    fbuf[FB_RM] = sb * sb
    return _fuse_packed(xs, P, fbuf, ibuf, SBARO, 1, py[PY_GATE1])


@njit(cache=True)
def heading_from_mag_c(mag, phi, theta, declination_rad):
    """``tilt.heading_from_mag``, compiled (the same operations in the same order)."""
    mx, my, mz = mag[0], mag[1], mag[2]
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    mlx = ct * mx + st * sf * my + st * cf * mz
    mly = cf * my - sf * mz
    if not math.hypot(mlx, mly) > 1e-9:
        return math.nan
    return (math.atan2(-mly, mlx) + declination_rad + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def mag_fuse(xs, P, fbuf, ibuf, mag):
    """``Ekf.correct_mag`` for a finite heading once the yaw is set and no reset is due (else ``NOT_HANDLED``)."""
    py = fbuf[FB_PY:FB_PY + NPY]
    e = fbuf[FB_OUT + 8:FB_OUT + 11]  # (dx scratch: written by the update later)
    euler_from_quat(xs[XQ:XQ + 4], e)
    psi_m = heading_from_mag_c(mag, e[0], e[1], py[PY_MDECL])
    if not math.isfinite(psi_m) or py[PY_YAWINIT] < 0.5 or ibuf[IB_CONSEC + SMAG] >= py[PY_RESETN]:
        return NOT_HANDLED
    _clear_hr(fbuf, 1)
    heading_model(xs, psi_m, py[PY_MSIG], fbuf[FB_OUT + 2:FB_OUT + 3], fbuf[FB_H:FB_H + NE].reshape((1, NE)),
                  fbuf[FB_RM:FB_RM + 1].reshape((1, 1)))
    return _fuse_packed(xs, P, fbuf, ibuf, SMAG, 1, py[PY_GATE1])


@njit(cache=True)
def gps_fuse(xs, P, fbuf, ibuf, pn, pe, pd, vel, eph, epv):
    """``Ekf.correct_gps`` after its origin is set, with no reset due: innovation, H, R (velocity rows when
    ``vel`` is finite) and ``_fuse_packed``; ``pn, pe, pd`` computed by the caller as the Python method does.
    Returns the NIS, or ``NOT_HANDLED`` (nothing changed) when a reset is due."""
    py = fbuf[FB_PY:FB_PY + NPY]
    if ibuf[IB_CONSEC + SGPS] >= py[PY_RESETN]:
        return NOT_HANDLED
    use_vel = math.isfinite(vel[0]) and math.isfinite(vel[1]) and math.isfinite(vel[2])
    m = 6 if use_vel else 3
    py[PY_M] = m
    _clear_hr(fbuf, m)
    H = fbuf[FB_H:FB_H + m * NE].reshape((m, NE))
    Rm = fbuf[FB_RM:FB_RM + m * m].reshape((m, m))
    innov = fbuf[FB_OUT + 2:FB_OUT + 2 + m]
    innov[0] = pn - xs[XP]
    innov[1] = pe - xs[XP + 1]
    innov[2] = pd - xs[XP + 2]
    for k in range(3):
        H[k, EP + k] = 1.0
    smin = py[PY_GPSMIN]
    sh = smin if smin > eph else eph  # max(eph, smin) as Python evaluates it
    sv = smin if smin > epv else epv
    Rm[0, 0] = sh * sh
    Rm[1, 1] = sh * sh
    Rm[2, 2] = sv * sv
    if use_vel:
        for k in range(3):
            innov[3 + k] = vel[k] - xs[XV + k]
            H[3 + k, EV + k] = 1.0
            Rm[3 + k, 3 + k] = py[PY_GPSV2]
    return _fuse_packed(xs, P, fbuf, ibuf, SGPS, m, py[PY_GATE6] if use_vel else py[PY_GATE3])
