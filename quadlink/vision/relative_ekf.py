"""Relative EKF: the target's position and velocity relative to the vehicle, from camera + rangefinder.

Beard §6.6, continuous-discrete EKF (Table 4 / Algorithm 2), with the attitude taken from quadlink's
main EKF rather than re-estimated here. State, all in the vehicle-1 frame (NED rotated by ψ)::

    x = (p_x, p_y, p_z, v_x, v_y, v_z, ψ̃),   p = target - vehicle (p_z = height above the target > 0),
    v = (ṁ - ṙ) resolved in vehicle-1,  ψ̃ = ψ_t - ψ (relative heading)

Sign convention: Beard's p is vehicle-relative with p_z < 0 in some equations and > 0 in others
(``sitl.camera`` docstring); here p = target - vehicle throughout, so Beard's rows "θ a_z - m̈_x" become
"m̈_x - (vehicle acceleration)_x".

Prediction (Beard's f(x, u) with the target feed-forward term of §6.6), at the IMU rate::

    ṗ = v + ψ̇ (p_y, -p_x, 0)                       (vehicle-1 rotates at ψ̇ about z)
    v̇ = m̈^{v1} - (R_b^{v1} f_b + g e_z) + ψ̇ (v_y, -v_x, 0)
    ψ̃̇ = u_2 - ψ̇

f_b is the accelerometer's specific force. Beard uses f_b = (0, 0, a_z) (his §5.2: a_x = a_y = 0 for a
quadrotor) giving rows (c_φ s_θ a_z, -s_φ a_z, g + c_φ c_θ a_z); a real multirotor's accelerometer also
sees rotor drag in x, y, so by default (``use_accel_xy``) the measured f_x, f_y are used too (with
``use_accel_xy=False`` this is exactly Beard's model). The ψ̇ terms are the vehicle-1 frame's rotation,
which Beard drops (it is small for a slowly turning vehicle, but the heading hold turns with the target).
m̈^{v1} = u_1 (cos ψ̃, sin ψ̃) + V_t u_2 (-sin ψ̃, cos ψ̃) is the target's inertial acceleration in
vehicle-1, used only when the target's motion is communicated (feed-forward); otherwise it is process
noise.

Corrections, each χ²-gated on the normalized innovation squared, Joseph form:

* rangefinder (Beard eq. 54, the altimeter): range along body z to the flat ground the target stands on,
  c = p_z / (cos φ cos θ) (Beard's -p_z is his sign of p_z);
* camera pixels (eqs. 55-56): c = exact pinhole projection of p (``sitl.camera.project``); the Jacobian is
  computed NUMERICALLY by central differences, as Beard suggests (his one-sided difference is O(Δ));
* apparent size ε_s = f S / p^c_z (§7.1), numerical Jacobian, when the target size S is known;
* heading (eqs. 57, 59): c = ψ̃, C = e_ψ̃, wrapped innovation.

Pixel noise R includes the attitude-estimate error seen through the lens, (f·σ_att)².
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from sitl.camera import CameraSample, project, relative_position_from_pixels, rotation_v1_to_body, wrap_pi

NX = 7
STATE_NAMES = ("p_x", "p_y", "p_z", "v_x", "v_y", "v_z", "psi_rel")
G = 9.80665


def numerical_jacobian(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, delta: float = 1e-5,
                       cols: range | None = None) -> np.ndarray:
    """∂fun/∂x by central differences (Beard §6.6's numerical linearization, to O(Δ²)); only ``cols``."""
    x = np.asarray(x, dtype=float)
    y0 = np.atleast_1d(fun(x))
    J = np.zeros((y0.size, x.size))
    for j in (cols if cols is not None else range(x.size)):
        h = delta * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        J[:, j] = (np.atleast_1d(fun(xp)) - np.atleast_1d(fun(xm))) / (2.0 * h)
    return J


@dataclass(frozen=True, slots=True)
class TargetMotion:
    """What the robot communicates for feed-forward (Beard §7.6): ground speed V_t and its inputs u_1, u_2."""

    speed_m_s: float
    u1_m_s2: float
    u2_rad_s: float


def target_accel_v1(motion: TargetMotion, rel_heading_rad: float) -> np.ndarray:
    """m̈ of the target: its inertial acceleration resolved in vehicle-1 (x, y).

    From ṁ^{v1} = V_t (cos ψ̃, sin ψ̃) with ψ̃ = ψ_t - ψ: the inertial acceleration is the derivative at
    fixed ψ, u_1 (cos ψ̃, sin ψ̃) + V_t u_2 (-sin ψ̃, cos ψ̃). Beard's printed expression
    [[c, s], [-s, c]]·(u_1, u_2 - ψ̇) drops the V_t factor on the turn-rate term (``target_v1_rate``).
    """
    c, s = math.cos(rel_heading_rad), math.sin(rel_heading_rad)
    v, u1, u2 = motion.speed_m_s, motion.u1_m_s2, motion.u2_rad_s
    return np.array([u1 * c - v * u2 * s, u1 * s + v * u2 * c])


def target_v1_rate(motion: TargetMotion, rel_heading_rad: float, psi_rate_rad_s: float) -> np.ndarray:
    """d/dt of the vehicle-1 components of ṁ = (V_t cos ψ̃, V_t sin ψ̃), with ψ̃̇ = u_2 - ψ̇::

        (u_1 cos ψ̃ - V_t sin ψ̃ ψ̃̇,  u_1 sin ψ̃ + V_t cos ψ̃ ψ̃̇)

    (Beard §7.6 with the V_t factor restored). It differs from ``target_accel_v1`` by the frame-rotation
    term ψ̇ V_t (sin ψ̃, -cos ψ̃); the controller's u_x, u_y (eqs. 60-61) are inertial accelerations in
    vehicle-1, so the feed-forward uses ``target_accel_v1``.
    """
    c, s = math.cos(rel_heading_rad), math.sin(rel_heading_rad)
    v, u1 = motion.speed_m_s, motion.u1_m_s2
    rate = motion.u2_rad_s - psi_rate_rad_s
    return np.array([u1 * c - v * s * rate, u1 * s + v * c * rate])


@dataclass(frozen=True)
class RelativeEkfConfig:
    """Noise and gating of the relative EKF."""

    q_pos_m2_s: float = 1e-4
    q_vel_m2_s3: float = 0.05          # accelerometer / attitude error (always)
    q_target_m2_s3: float = 0.5        # unknown target acceleration (without feed-forward)
    q_target_ff_m2_s3: float = 0.01    # residual with feed-forward
    q_heading_rad2_s: float = 0.05     # unknown target turn rate (without feed-forward)
    q_heading_ff_rad2_s: float = 1e-3
    range_sigma_m: float = 0.04
    pixel_sigma_px: float = 1.0
    attitude_sigma_rad: float = math.radians(0.8)
    size_sigma_px: float = 0.5
    heading_sigma_rad: float = math.radians(3.0)
    gate_prob: float = 0.9999
    reinit_after_rejections: int = 15
    init_sigma_pos_m: float = 1.0
    init_sigma_vel_m_s: float = 1.0
    init_sigma_heading_rad: float = math.radians(20.0)
    use_accel_xy: bool = True


@dataclass
class RelativeEkf:
    """See the module docstring. ``predict``, ``correct_range``, ``correct_camera``; ``x``, ``P``."""

    focal_px: float
    target_size_m: float | None = None
    config: RelativeEkfConfig = field(default_factory=RelativeEkfConfig)

    def __post_init__(self) -> None:
        self.x = np.zeros(NX)
        self.P = np.eye(NX)
        self.initialized = False
        self.time_s = math.nan
        self.nis: dict[str, float] = {}
        self.rejected: dict[str, int] = {"range": 0, "pixels": 0, "size": 0, "heading": 0}
        self.fused: dict[str, int] = {"range": 0, "pixels": 0, "size": 0, "heading": 0}
        self.reinitializations = 0
        self._consecutive_rejections = 0
        self._gate = {m: float(chi2.ppf(self.config.gate_prob, m)) for m in (1, 2)}
        c = self.config
        self._eye = np.eye(NX)
        self._diag = np.diag_indices(NX)
        # process noise spectral densities (diagonal): without / with the target's motion communicated
        self._q = np.array([c.q_pos_m2_s] * 3 + [c.q_vel_m2_s3 + c.q_target_m2_s3] * 2 + [c.q_vel_m2_s3]
                           + [c.q_heading_rad2_s])
        self._q_ff = np.array([c.q_pos_m2_s] * 3 + [c.q_vel_m2_s3 + c.q_target_ff_m2_s3] * 2 + [c.q_vel_m2_s3]
                              + [c.q_heading_ff_rad2_s])

    # ------------------------------------------------------------------ initialization
    def initialize(self, x0: np.ndarray, P0: np.ndarray | None = None, time_s: float = 0.0) -> None:
        """Set the state and covariance (default covariance from the config's initial sigmas)."""
        c = self.config
        self.x = np.asarray(x0, dtype=float).copy()
        if P0 is None:
            P0 = np.diag([c.init_sigma_pos_m**2] * 3 + [c.init_sigma_vel_m_s**2] * 3 + [c.init_sigma_heading_rad**2])
        self.P = np.array(P0, dtype=float)
        self.time_s = float(time_s)
        self.initialized = True
        self._consecutive_rejections = 0

    def initialize_from_camera(self, cam: CameraSample, phi: float, theta: float, height_m: float) -> bool:
        """Initialize from one detection, inverting the projection at the given height (corrected eqs. 42-43)."""
        if not cam.detected or not (height_m > 0):
            return False
        p = relative_position_from_pixels(cam.eps_x_px, cam.eps_y_px, phi, theta, height_m, self.focal_px)
        if not np.all(np.isfinite(p)):
            return False
        psi = cam.rel_heading_rad if math.isfinite(cam.rel_heading_rad) else 0.0
        self.initialize(np.array([*p, 0.0, 0.0, 0.0, psi]), time_s=cam.time_s)
        return True

    # ------------------------------------------------------------------ model
    def f(self, x: np.ndarray, phi: float, theta: float, psi_rate: float, specific_force_frd: np.ndarray,
          motion: TargetMotion | None) -> np.ndarray:
        """ẋ = f(x, u) (module docstring)."""
        fb = np.asarray(specific_force_frd, dtype=float)
        if not self.config.use_accel_xy:
            fb = np.array([0.0, 0.0, fb[2]])
        a_veh = rotation_v1_to_body(phi, theta).T @ fb
        a_veh[2] += G
        px, py, _pz, vx, vy, vz, psir = x
        m_acc = target_accel_v1(motion, psir) if motion is not None else np.zeros(2)
        u2 = motion.u2_rad_s if motion is not None else 0.0
        return np.array([
            vx + psi_rate * py,
            vy - psi_rate * px,
            vz,
            m_acc[0] - a_veh[0] + psi_rate * vy,
            m_acc[1] - a_veh[1] - psi_rate * vx,
            -a_veh[2],
            u2 - psi_rate,
        ])

    def jacobian_f(self, x: np.ndarray, psi_rate: float, motion: TargetMotion | None) -> np.ndarray:
        """A = ∂f/∂x (analytic; checked against ``numerical_jacobian`` in the tests)."""
        A = np.zeros((NX, NX))
        A[0, 3] = A[1, 4] = A[2, 5] = 1.0
        A[0, 1], A[1, 0] = psi_rate, -psi_rate
        A[3, 4], A[4, 3] = psi_rate, -psi_rate
        if motion is not None:
            c, s = math.cos(x[6]), math.sin(x[6])
            v, u1, u2 = motion.speed_m_s, motion.u1_m_s2, motion.u2_rad_s
            A[3, 6] = -u1 * s - v * u2 * c
            A[4, 6] = u1 * c - v * u2 * s
        return A

    def predict(self, dt_s: float, phi: float, theta: float, psi_rate: float, specific_force_frd: np.ndarray,
                motion: TargetMotion | None = None) -> None:
        """One prediction step of ``dt_s`` (Algorithm 2 lines 4-8, one substep)."""
        if not self.initialized or not (dt_s > 0) or not math.isfinite(phi + theta + psi_rate):
            return
        if not np.all(np.isfinite(specific_force_frd)):
            return
        self.x = self.x + dt_s * self.f(self.x, phi, theta, psi_rate, specific_force_frd, motion)
        self.x[6] = wrap_pi(self.x[6])
        Phi = self._eye + dt_s * self.jacobian_f(self.x, psi_rate, motion)
        self.P = Phi @ self.P @ Phi.T
        self.P[self._diag] += dt_s * (self._q_ff if motion is not None else self._q)
        self.time_s += dt_s

    # ------------------------------------------------------------------ corrections
    def _fuse(self, name: str, innov: np.ndarray, H: np.ndarray, R: np.ndarray) -> bool:
        S = H @ self.P @ H.T + R
        try:
            Si = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            self.rejected[name] += 1
            return False
        nis = float(innov @ Si @ innov)
        self.nis[name] = nis
        if not math.isfinite(nis) or nis > self._gate[len(innov)]:
            self.rejected[name] += 1
            return False
        K = self.P @ H.T @ Si
        self.x = self.x + K @ innov
        self.x[6] = wrap_pi(self.x[6])
        IKH = np.eye(NX) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T  # Joseph form
        self.P = 0.5 * (self.P + self.P.T)
        self.fused[name] += 1
        return True

    def range_model(self, x: np.ndarray, phi: float, theta: float) -> float:
        """Range along body z to the flat ground at the target's level (Beard eq. 54 with p_z = height)."""
        return float(x[2] / (math.cos(phi) * math.cos(theta)))

    def correct_range(self, range_m: float, phi: float, theta: float) -> bool:
        """Altimeter correction (Beard eq. 54); invalid / non-finite ranges are ignored."""
        if not self.initialized or not math.isfinite(range_m) or not math.isfinite(phi + theta):
            return False
        H = np.zeros((1, NX))
        H[0, 2] = 1.0 / (math.cos(phi) * math.cos(theta))
        innov = np.array([range_m - self.range_model(self.x, phi, theta)])
        return self._fuse("range", innov, H, np.array([[self.config.range_sigma_m**2]]))

    def pixel_model(self, x: np.ndarray, phi: float, theta: float) -> np.ndarray:
        """(ε_x, ε_y) predicted by the exact projection (Beard eqs. 55-56 are its small-angle form)."""
        ex, ey, _ = project(x[:3], phi, theta, self.focal_px)
        return np.array([ex, ey])

    def size_model(self, x: np.ndarray, phi: float, theta: float) -> float:
        """ε_s = f S / p^c_z."""
        _, _, zc = project(x[:3], phi, theta, self.focal_px)
        return self.focal_px * float(self.target_size_m) / zc if zc > 0 else math.nan

    def correct_camera(self, cam: CameraSample, phi: float, theta: float) -> dict[str, bool]:
        """Pixel (2-D), size and heading corrections from one detected frame; re-initializes after a run of
        gated frames (the state has lost the target) when a height is available from p_z."""
        out = {"pixels": False, "size": False, "heading": False}
        if not self.initialized or not cam.detected or not math.isfinite(phi + theta):
            return out
        if not (math.isfinite(cam.eps_x_px) and math.isfinite(cam.eps_y_px)):
            return out
        c = self.config
        f = self.focal_px
        y = np.array([cam.eps_x_px, cam.eps_y_px])
        yhat = self.pixel_model(self.x, phi, theta)
        if np.all(np.isfinite(yhat)):
            H = numerical_jacobian(lambda xx: self.pixel_model(xx, phi, theta), self.x, cols=range(3))
            r2 = c.pixel_sigma_px**2 + (f * c.attitude_sigma_rad) ** 2
            out["pixels"] = self._fuse("pixels", y - yhat, H, np.eye(2) * r2)
        else:
            self.rejected["pixels"] += 1
        if not out["pixels"]:  # a gated frame is dropped whole (size and heading of a false detection too)
            self._consecutive_rejections += 1
            if self._consecutive_rejections >= c.reinit_after_rejections and self.x[2] > 0:
                if self.initialize_from_camera(cam, phi, theta, float(self.x[2])):
                    self.reinitializations += 1
            return out
        self._consecutive_rejections = 0
        if self.target_size_m is not None and math.isfinite(cam.eps_s_px):
            shat = self.size_model(self.x, phi, theta)
            if math.isfinite(shat):
                H = numerical_jacobian(lambda xx: np.array([self.size_model(xx, phi, theta)]), self.x,
                                       cols=range(3))
                r = c.size_sigma_px**2 + (shat * c.attitude_sigma_rad) ** 2
                out["size"] = self._fuse("size", np.array([cam.eps_s_px - shat]), H, np.array([[r]]))
        if math.isfinite(cam.rel_heading_rad):
            H = np.zeros((1, NX))
            H[0, 6] = 1.0  # Beard eq. 59
            innov = np.array([wrap_pi(cam.rel_heading_rad - self.x[6])])
            r = c.heading_sigma_rad**2 + c.attitude_sigma_rad**2
            out["heading"] = self._fuse("heading", innov, H, np.array([[r]]))
        return out

    # ------------------------------------------------------------------ output
    @property
    def p_v1_m(self) -> np.ndarray:
        return self.x[0:3].copy()

    @property
    def v_v1_m_s(self) -> np.ndarray:
        return self.x[3:6].copy()

    @property
    def rel_heading_rad(self) -> float:
        return float(self.x[6])
