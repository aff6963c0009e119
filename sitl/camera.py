"""Down-looking pinhole camera that sees a ground target (Beard §5.3, §6.6 eqs. 55-57).

Mounting (Beard §5.3), at the centre of mass: optical axis along body z (down), camera x = body right,
camera y = body back.
A point p^{v1} in the vehicle-1 frame (NED rotated by the heading ψ) is seen in the camera frame as

    p^c = R_g^c R_b^g R_{v1}^b p^{v1},    R_g^c R_b^g = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]   (Beard §6.6),

and its pixel location is the exact pinhole projection ε_x = f·p^c_x / p^c_z, ε_y = f·p^c_y / p^c_z with
the focal length f = (M/2) / tan(η/2) [px] of a camera with field of view η across M pixels. Beard's
eqs. 55-56 are the small-angle form of this (see ``small_angle_camera_point``).

Seed typos handled here (tested in ``tests/sitl/test_camera_projection.py``):

* Beard prints R_{v1}^b as the full body->inertial matrix with ψ in it. The vehicle-1 frame is already
  rotated by ψ, so the correct matrix is R_{v1}^b = (R_b^{v1})^T = (R_y(θ) R_x(φ))^T with only φ and θ;
  his own small-angle p^c = (φθp_x + p_y + φp_z, -p_x + θp_z, θp_x - φp_y + p_z) follows from this one,
  not from the printed one.
* Beard's sign of p is inconsistent (altimeter y_1 = -p_z and "height above the target is -p_z", but the
  camera sees the target in front of the lens at p^c_z = p_z > 0). Here p = target - vehicle, resolved
  in vehicle-1: p_z = height of the vehicle above the target > 0, and a target ahead-right of the vehicle
  has p_x > 0, p_y > 0.
* Eqs. 42-43 (p_y = p_z tan(φ - ε_x η/M_y), p_x = -p_z tan(θ - ε_y η/M_y)) disagree in sign with eqs.
  55-56 for this p (eq. 42 has the wrong sign, eq. 43 is right) and use M_y for both axes. Consistent
  inversion: p_y = p_z tan(atan(ε_x/f) - φ), p_x = p_z tan(θ - atan(ε_y/f)) — exact for a pure roll /
  pure pitch, and atan(ε/f) ≈ ε·η/M is Beard's small-angle form. ``relative_position_from_pixels``
  inverts the full projection exactly (ray through the pixel, scaled to the height p_z).

Apparent size: ε_s = f·S / p^c_z for a target of size S (Beard §7.1: similar triangles, range along the
optical axis). Relative heading (eq. 57): Beard's y_4 = π/2 + ψ̃ is the angle of the target's forward axis
from the image x axis; we report ψ̃ = ψ_t - ψ directly, the angle of the target's forward axis in the
image measured from image "up" (-y_c, the vehicle's nose) towards image right (+x_c), from the exact
projection of that axis, so that at level flight it equals the target heading minus the vehicle heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: body FRD -> camera (Beard's R_g^c · R_b^g of §6.6): x_c = y_b (right), y_c = -x_b (back), z_c = z_b (down)
R_BODY_TO_CAMERA = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def rotation_v1_to_body(phi: float, theta: float) -> np.ndarray:
    """R_{v1}^b = (R_y(θ) R_x(φ))^T: vehicle-1 -> body FRD (only roll and pitch; see the module docstring)."""
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    return np.array([
        [ct, 0.0, -st],
        [sf * st, cf, sf * ct],
        [cf * st, -sf, cf * ct],
    ])


def rotation_v1_to_camera(phi: float, theta: float) -> np.ndarray:
    """R_{v1}^c = R_g^c R_b^g R_{v1}^b (Beard §6.6 with the corrected R_{v1}^b)."""
    return R_BODY_TO_CAMERA @ rotation_v1_to_body(phi, theta)


def camera_point(p_v1: np.ndarray, phi: float, theta: float) -> np.ndarray:
    """p^c of the relative position p^{v1} = target - vehicle (exact)."""
    return rotation_v1_to_camera(phi, theta) @ np.asarray(p_v1, dtype=float)


def small_angle_camera_point(p_v1: np.ndarray, phi: float, theta: float) -> np.ndarray:
    """Beard §6.6's small-angle p^c = (φθp_x + p_y + φp_z, -p_x + θp_z, θp_x - φp_y + p_z)."""
    px, py, pz = (float(v) for v in p_v1)
    return np.array([phi * theta * px + py + phi * pz, -px + theta * pz, theta * px - phi * py + pz])


def project(p_v1: np.ndarray, phi: float, theta: float, focal_px: float) -> tuple[float, float, float]:
    """Exact pinhole projection: (ε_x, ε_y) [px] and the range along the optical axis p^c_z [m]."""
    pc = camera_point(p_v1, phi, theta)
    z = float(pc[2])
    if z <= 0.0:
        return math.nan, math.nan, z
    return focal_px * float(pc[0]) / z, focal_px * float(pc[1]) / z, z


def relative_position_from_pixels(eps_x_px: float, eps_y_px: float, phi: float, theta: float, p_z_m: float,
                                  focal_px: float) -> np.ndarray:
    """Exact inverse of ``project`` given the height p_z above the target (corrected Beard eqs. 42-43).

    The ray through the pixel, (ε_x/f, ε_y/f, 1) in the camera frame, rotated back to vehicle-1 and scaled
    so that its z component is p_z. For a pure roll this is p_y = p_z tan(atan(ε_x/f) - φ), for a pure
    pitch p_x = p_z tan(θ - atan(ε_y/f)).
    """
    ray_c = np.array([eps_x_px / focal_px, eps_y_px / focal_px, 1.0])
    ray_v1 = rotation_v1_to_camera(phi, theta).T @ ray_c
    if ray_v1[2] <= 1e-9:
        return np.full(3, np.nan)
    return ray_v1 * (p_z_m / ray_v1[2])


def image_heading(p_v1: np.ndarray, dir_v1: np.ndarray, phi: float, theta: float) -> float:
    """Angle of the projected direction ``dir_v1`` at ``p_v1`` in the image, from image up (-y_c) towards +x_c."""
    R = rotation_v1_to_camera(phi, theta)
    pc = R @ np.asarray(p_v1, dtype=float)
    dc = R @ np.asarray(dir_v1, dtype=float)
    z = pc[2]
    dex = (dc[0] * z - pc[0] * dc[2]) / (z * z)  # d(ε_x/f) along the direction
    dey = (dc[1] * z - pc[1] * dc[2]) / (z * z)
    return math.atan2(dex, -dey)


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole camera: field of view η [rad] across ``pixels`` M (square image), frame rate, noise, drops."""

    fov_rad: float = math.radians(90.0)
    pixels: int = 640
    rate_hz: float = 30.0
    pixel_noise_px: float = 1.0
    size_noise_px: float = 0.5
    heading_noise_rad: float = math.radians(2.0)
    drop_prob: float = 0.0
    min_range_m: float = 0.3

    def __post_init__(self) -> None:
        if not (0.0 < self.fov_rad < math.pi):
            raise ValueError(f"fov_rad must be in (0, π), got {self.fov_rad}")
        if int(self.pixels) != self.pixels or self.pixels < 2:
            raise ValueError(f"pixels must be an integer >= 2, got {self.pixels}")
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)):
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        for k in ("pixel_noise_px", "size_noise_px", "heading_noise_rad", "min_range_m"):
            v = getattr(self, k)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"{k} must be >= 0, got {v}")
        if not (0.0 <= self.drop_prob <= 1.0):
            raise ValueError(f"drop_prob must be in [0, 1], got {self.drop_prob}")

    @property
    def focal_px(self) -> float:
        """f = (M/2) / tan(η/2) [px]."""
        return 0.5 * self.pixels / math.tan(0.5 * self.fov_rad)

    @property
    def half_image_px(self) -> float:
        return 0.5 * self.pixels


@dataclass(frozen=True, slots=True)
class CameraSample:
    """One camera frame: pixel location, apparent size and relative heading of the target.

    ``status`` is "ok", "out_of_fov" (centre outside the image or closer than ``min_range_m`` along the
    optical axis) or "dropped"; the measured fields are NaN unless ``detected``. ``truth_*`` are the
    noise-free values (truth side, not for estimators); ``truth_rel_pos_v1_m`` is p = target - vehicle in
    vehicle-1.
    """

    time_s: float
    eps_x_px: float
    eps_y_px: float
    eps_s_px: float
    rel_heading_rad: float
    detected: bool
    status: str = "ok"
    truth_eps_x_px: float = math.nan
    truth_eps_y_px: float = math.nan
    truth_eps_s_px: float = math.nan
    truth_rel_heading_rad: float = math.nan
    truth_rel_pos_v1_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))


class Camera:
    """Frames at ``rate_hz`` from the vehicle's truth state and the target's; own seeded Generator.

    Every frame draws the same five random numbers (drop, 2 pixel, size, heading) whatever happens, so
    the noise sequence depends only on the seed and the frame index.
    """

    def __init__(self, config: CameraConfig | None = None, seed: int = 0, target_size_m: float = 0.5) -> None:
        self.config = config or CameraConfig()
        if not (target_size_m > 0 and math.isfinite(target_size_m)):
            raise ValueError(f"target_size_m must be positive, got {target_size_m}")
        self.target_size_m = float(target_size_m)
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xCA3E7A]))
        self._k = 0
        self.frames = 0
        self.detections = 0

    @property
    def focal_px(self) -> float:
        return self.config.focal_px

    @property
    def next_time_s(self) -> float:
        return self._k / self.config.rate_hz

    def observe(self, time_s: float, vehicle_state: np.ndarray, target_ned_m: np.ndarray,
                target_heading_rad: float) -> CameraSample:
        """The frame at ``time_s`` for vehicle state ``[pn, pe, pd, u, v, w, φ, θ, ψ, ...]`` and the target."""
        c = self.config
        x = np.asarray(vehicle_state, dtype=float)
        phi, theta, psi = float(x[6]), float(x[7]), float(x[8])
        d_ned = np.asarray(target_ned_m, dtype=float) - x[0:3]
        cp, sp = math.cos(psi), math.sin(psi)
        p_v1 = np.array([cp * d_ned[0] + sp * d_ned[1], -sp * d_ned[0] + cp * d_ned[1], d_ned[2]])
        rel_psi = wrap_pi(target_heading_rad - psi)
        f = c.focal_px
        ex, ey, zc = project(p_v1, phi, theta, f)
        u = self.rng.random()
        n = self.rng.standard_normal(4)
        self.frames += 1
        visible = zc >= max(c.min_range_m, 1e-6) and abs(ex) <= c.half_image_px and abs(ey) <= c.half_image_px
        if visible:
            es = f * self.target_size_m / zc
            hd = image_heading(p_v1, np.array([math.cos(rel_psi), math.sin(rel_psi), 0.0]), phi, theta)
        else:
            ex = ey = es = hd = math.nan
        truth = dict(truth_eps_x_px=ex, truth_eps_y_px=ey, truth_eps_s_px=es, truth_rel_heading_rad=hd,
                     truth_rel_pos_v1_m=p_v1)
        if not visible:
            return CameraSample(time_s, math.nan, math.nan, math.nan, math.nan, False, "out_of_fov", **truth)
        if u < c.drop_prob:
            return CameraSample(time_s, math.nan, math.nan, math.nan, math.nan, False, "dropped", **truth)
        self.detections += 1
        return CameraSample(
            time_s,
            ex + c.pixel_noise_px * n[0],
            ey + c.pixel_noise_px * n[1],
            max(es + c.size_noise_px * n[2], 1e-3),
            wrap_pi(hd + c.heading_noise_rad * n[3]),
            True,
            "ok",
            **truth,
        )

    def poll(self, time_s: float, vehicle_state: np.ndarray, target_ned_m: np.ndarray,
             target_heading_rad: float) -> CameraSample | None:
        """The frame due at ``time_s`` (one per call at most), or None when no frame is due."""
        if time_s + 1e-9 < self.next_time_s:
            return None
        self._k = int(math.floor((time_s + 1e-9) * self.config.rate_hz)) + 1
        return self.observe(time_s, vehicle_state, target_ned_m, target_heading_rad)
