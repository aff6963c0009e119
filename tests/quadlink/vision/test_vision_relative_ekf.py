"""Relative EKF (quadlink.vision.relative_ekf): Jacobians, convergence from a wrong guess, gating."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlink.vision.relative_ekf import (
    G,
    RelativeEkf,
    RelativeEkfConfig,
    TargetMotion,
    numerical_jacobian,
)
from sitl.camera import Camera, CameraConfig, project
from sitl.target import GroundTarget

F = CameraConfig().focal_px


def _beard_small_angle_pixel_jacobian(p, phi, theta, f):
    """Analytic ∂(ε_x, ε_y)/∂p of Beard's eqs. 55-56 (small-angle p^c of §6.6)."""
    px, py, pz = p
    nx = phi * theta * px + py + phi * pz
    ny = -px + theta * pz
    d = theta * px - phi * py + pz
    dnx = np.array([phi * theta, 1.0, phi])
    dny = np.array([-1.0, 0.0, theta])
    dd = np.array([theta, -phi, 1.0])
    return f * np.vstack([(dnx * d - nx * dd) / d**2, (dny * d - ny * dd) / d**2])


@pytest.mark.parametrize("p", [(0.0, 0.0, 2.0), (0.5, -0.3, 2.0), (-1.0, 1.2, 3.5)])
def test_numerical_pixel_jacobian_equals_analytic_small_angle_near_level(p):
    ekf = RelativeEkf(F)
    x = np.array([*p, 0.0, 0.0, 0.0, 0.0])
    for phi, theta in ((0.0, 0.0), (1e-3, -2e-3)):
        H = numerical_jacobian(lambda xx, a=phi, b=theta: ekf.pixel_model(xx, a, b), x, cols=range(3))
        Ha = _beard_small_angle_pixel_jacobian(p, phi, theta, F)
        np.testing.assert_allclose(H[:, :3], Ha, rtol=0, atol=2e-3 * F / p[2])
        np.testing.assert_allclose(H[:, 3:], 0.0)
    # exactly level: the textbook f/p_z form
    H = numerical_jacobian(lambda xx: ekf.pixel_model(xx, 0.0, 0.0), x, cols=range(3))
    px, py, pz = p
    np.testing.assert_allclose(H[0, :3], F * np.array([0.0, 1 / pz, -py / pz**2]), atol=1e-6)
    np.testing.assert_allclose(H[1, :3], F * np.array([-1 / pz, 0.0, px / pz**2]), atol=1e-6)


def test_central_difference_is_second_order():
    fun = lambda x: np.array([math.exp(x[0]) * math.sin(x[1])])  # noqa: E731
    x = np.array([0.3, 0.7])
    exact = np.array([math.exp(0.3) * math.sin(0.7), math.exp(0.3) * math.cos(0.7)])
    e1 = np.abs(numerical_jacobian(fun, x, 1e-2)[0] - exact).max()
    e2 = np.abs(numerical_jacobian(fun, x, 5e-3)[0] - exact).max()
    assert e2 < e1 / 3.0  # halving Δ quarters the error


def test_analytic_state_jacobian_matches_numerical():
    ekf = RelativeEkf(F, 0.5)
    x = np.array([0.4, -0.2, 2.0, 0.3, -0.5, 0.1, 0.6])
    fb = np.array([-0.2, 0.1, -9.7])
    for motion in (None, TargetMotion(1.3, 0.2, 0.35)):
        A = ekf.jacobian_f(x, 0.25, motion)
        An = numerical_jacobian(lambda xx, m=motion: ekf.f(xx, 0.05, -0.03, 0.25, fb, m), x)
        np.testing.assert_allclose(A, An, atol=1e-7)


def test_prediction_hover_is_at_rest_and_uses_beard_rows_without_accel_xy():
    ekf = RelativeEkf(F, config=RelativeEkfConfig(use_accel_xy=False))
    x = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0])
    # level hover: a_z = -g -> no relative acceleration
    np.testing.assert_allclose(ekf.f(x, 0.0, 0.0, 0.0, np.array([0, 0, -G]), None), 0.0, atol=1e-12)
    # Beard's rows: vehicle accel (c_φ s_θ a_z, -s_φ a_z, g + c_φ c_θ a_z); p = target - vehicle flips the sign
    phi, theta, az = 0.1, -0.05, -10.0
    xd = ekf.f(x, phi, theta, 0.0, np.array([0.3, 0.3, az]), None)  # x, y ignored with use_accel_xy=False
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    veh = np.array([cf * st * az, -sf * az, G + cf * ct * az])
    np.testing.assert_allclose(xd[3:6], -veh, atol=1e-12)


def _simulate(ekf: RelativeEkf, target: GroundTarget, duration_s: float, motion_known: bool, seed: int = 3):
    """Level hover at 2 m over the origin; camera at 30 Hz, range at 25 Hz, IMU (exact) at 200 Hz."""
    cam = Camera(CameraConfig(pixel_noise_px=1.0), seed=seed, target_size_m=target.size_m)
    rng = np.random.default_rng(seed)
    x_veh = np.zeros(12)
    x_veh[2] = -2.0
    dt = 1.0 / 200.0
    errs = []
    for k in range(int(duration_s / dt)):
        t = k * dt
        target.advance_to(t)
        s = target.state()
        motion = TargetMotion(s.speed_m_s, s.u1_m_s2, s.u2_rad_s) if motion_known else None
        ekf.predict(dt, 0.0, 0.0, 0.0, np.array([0.0, 0.0, -G]) + 0.01 * rng.standard_normal(3), motion)
        if k % 8 == 0:
            ekf.correct_range(2.0 + 0.02 * rng.standard_normal(), 0.0, 0.0)
        frame = cam.poll(t, x_veh, s.pos_ned_m, s.heading_rad)
        if frame is not None and frame.detected:
            ekf.correct_camera(frame, 0.0, 0.0)
        p_true = s.pos_ned_m - x_veh[:3]
        errs.append((t, np.linalg.norm(ekf.x[:3] - p_true), np.linalg.norm(ekf.x[3:5] - s.vel_ned_m_s[:2]),
                     abs(ekf.x[6] - s.heading_rad)))
    return np.array(errs)


def test_converges_on_relative_position_from_wrong_initial_guess():
    target = GroundTarget(pos_ne_m=(0.4, -0.3), speed_m_s=0.0)
    ekf = RelativeEkf(F, 0.5)
    ekf.initialize(np.array([-0.6, 0.7, 2.6, 0.5, -0.5, 0.0, 0.5]))  # 1.5 m and 29 deg off
    assert np.linalg.norm(ekf.x[:3] - [0.4, -0.3, 2.0]) > 1.4
    e = _simulate(ekf, target, 6.0, motion_known=False)
    late = e[e[:, 0] > 1.0]
    assert late[:, 1].max() < 0.05
    assert late[:, 2].max() < 0.1
    assert late[:, 3].max() < math.radians(5.0)  # per-frame heading noise is 2 deg
    assert np.sqrt(np.mean(late[:, 3] ** 2)) < math.radians(2.0)
    assert ekf.fused["pixels"] > 150 and ekf.fused["range"] > 100 and ekf.fused["size"] > 150


def test_moving_target_velocity_estimated_and_feedforward_helps_in_turn():
    res = {}
    for known in (False, True):
        target = GroundTarget([(0.0, 0.0, 0.5)], pos_ne_m=(0.0, 0.0), speed_m_s=0.4)
        ekf = RelativeEkf(F, 0.5)
        ekf.initialize(np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0]))
        e = _simulate(ekf, target, 6.0, motion_known=known)
        res[known] = e[e[:, 0] > 2.0]
    assert res[False][:, 2].max() < 0.25  # the target's 0.4 m/s turning velocity is tracked from pixels alone
    assert np.sqrt(np.mean(res[True][:, 2] ** 2)) < np.sqrt(np.mean(res[False][:, 2] ** 2))


def test_gating_rejects_a_wild_frame_and_reinitializes_after_a_run():
    target = GroundTarget(pos_ne_m=(0.0, 0.0))
    ekf = RelativeEkf(F, 0.5, RelativeEkfConfig(reinit_after_rejections=5))
    ekf.initialize(np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0]), np.diag([1e-4] * 6 + [1e-3]))
    cam = Camera(CameraConfig(pixel_noise_px=0.0))
    x_veh = np.zeros(12)
    x_veh[2] = -2.0
    far = np.array([1.5, 1.2, 0.0])  # the "target" jumps 1.9 m: far outside the gate of a confident filter
    for k in range(4):
        ekf.correct_camera(cam.observe(k / 30, x_veh, far, 0.0), 0.0, 0.0)
    assert ekf.rejected["pixels"] == 4
    assert np.linalg.norm(ekf.x[:2]) < 1e-6
    ekf.correct_camera(cam.observe(5 / 30, x_veh, far, 0.0), 0.0, 0.0)
    assert ekf.reinitializations == 1
    np.testing.assert_allclose(ekf.x[:3], [1.5, 1.2, 2.0], atol=1e-6)
    del target


def test_nan_inputs_are_ignored():
    ekf = RelativeEkf(F, 0.5)
    ekf.initialize(np.array([0.1, 0.2, 2.0, 0, 0, 0, 0]))
    x0 = ekf.x.copy()
    ekf.predict(0.01, math.nan, 0.0, 0.0, np.array([0, 0, -G]))
    ekf.predict(0.01, 0.0, 0.0, 0.0, np.array([0, 0, math.nan]))
    assert not ekf.correct_range(math.nan, 0.0, 0.0)
    np.testing.assert_array_equal(ekf.x, x0)
    ex, ey, _ = project(x0[:3], 0.0, 0.0, F)
    assert math.isfinite(ex + ey)
