"""Pinhole camera (sitl.camera): projection, the corrected Beard eqs. 42-43, size, FOV, noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.camera import (
    Camera,
    CameraConfig,
    camera_point,
    image_heading,
    project,
    relative_position_from_pixels,
    rotation_v1_to_body,
    small_angle_camera_point,
)
from sitl.rotations import euler_to_dcm

F = CameraConfig().focal_px


def _state(pn=0.0, pe=0.0, pd=-2.0, phi=0.0, theta=0.0, psi=0.0):
    x = np.zeros(12)
    x[0:3] = pn, pe, pd
    x[6:9] = phi, theta, psi
    return x


def test_focal_length_from_fov():
    c = CameraConfig(fov_rad=math.radians(90.0), pixels=640)
    assert c.focal_px == pytest.approx(320.0)
    c = CameraConfig(fov_rad=math.radians(60.0), pixels=1000)
    assert c.focal_px == pytest.approx(500.0 / math.tan(math.radians(30.0)))


def test_target_under_level_vehicle_is_image_centre_and_size_is_fS_over_h():
    cam = Camera(CameraConfig(pixel_noise_px=0.0, size_noise_px=0.0, heading_noise_rad=0.0), target_size_m=0.5)
    s = cam.observe(0.0, _state(pd=-2.0, psi=0.7), np.array([0.0, 0.0, 0.0]), 0.7)
    assert s.detected and s.status == "ok"
    assert s.eps_x_px == pytest.approx(0.0, abs=1e-9)
    assert s.eps_y_px == pytest.approx(0.0, abs=1e-9)
    assert s.eps_s_px == pytest.approx(F * 0.5 / 2.0)
    assert s.rel_heading_rad == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(s.truth_rel_pos_v1_m, [0.0, 0.0, 2.0], atol=1e-12)


def test_level_offsets_hand_computed():
    # target 1 m right of the vehicle (east, ψ = 0) from 2 m: ε_x = f·1/2, ε_y = 0
    ex, ey, z = project(np.array([0.0, 1.0, 2.0]), 0.0, 0.0, F)
    assert (ex, ey, z) == pytest.approx((F / 2, 0.0, 2.0))
    # target 1 m ahead: camera y points back, so the target is up in the image: ε_y = -f/2
    ex, ey, z = project(np.array([1.0, 0.0, 2.0]), 0.0, 0.0, F)
    assert (ex, ey, z) == pytest.approx((0.0, -F / 2, 2.0))


def test_roll_and_pitch_shift_pixel_as_corrected_eqs_42_43():
    h = 2.0
    # right roll φ > 0 (right side down) turns the optical axis to the LEFT: a target straight below moves
    # right in the image, ε_x = f tan φ (ε_x/f ≈ p_y/p_z + φ)
    phi = math.radians(10.0)
    ex, ey, _ = project(np.array([0.0, 0.0, h]), phi, 0.0, F)
    assert ex == pytest.approx(F * math.tan(phi))
    assert ey == pytest.approx(0.0, abs=1e-9)
    # corrected eq. 42: p_y = p_z tan(atan(ε_x/f) - φ) (Beard prints tan(φ - ε_x η/M), the opposite sign)
    for py in (-1.0, 0.3, 1.2):
        ex, _, _ = project(np.array([0.0, py, h]), phi, 0.0, F)
        assert h * math.tan(math.atan(ex / F) - phi) == pytest.approx(py, abs=1e-12)
        assert h * math.tan(phi - math.atan(ex / F)) == pytest.approx(-py, abs=1e-12)  # Beard's sign: wrong
    # nose-up pitch θ > 0 turns the optical axis forwards: a target straight below is now behind the axis,
    # i.e. towards camera +y (body back): ε_y = f tan θ
    theta = math.radians(8.0)
    ex, ey, _ = project(np.array([0.0, 0.0, h]), 0.0, theta, F)
    assert ex == pytest.approx(0.0, abs=1e-9)
    assert ey == pytest.approx(F * math.tan(theta))
    # eq. 43 (sign as printed is right for p = target - vehicle): p_x = p_z tan(θ - atan(ε_y/f))
    for px in (-1.0, 0.4, 1.5):
        _, ey, _ = project(np.array([px, 0.0, h]), 0.0, theta, F)
        assert h * math.tan(theta - math.atan(ey / F)) == pytest.approx(px, abs=1e-12)
    # Beard's ε·η/M is the small-angle / small-FOV form of atan(ε/f) = atan(2ε tan(η/2)/M): good for a
    # narrow lens (1 %), 27 % off for a 90 deg lens, hence the exact form here
    eps = 20.0
    narrow, wide = CameraConfig(fov_rad=math.radians(20.0)), CameraConfig(fov_rad=math.radians(90.0))
    assert eps * narrow.fov_rad / narrow.pixels == pytest.approx(math.atan(eps / narrow.focal_px), rel=0.015)
    assert eps * wide.fov_rad / wide.pixels < 0.8 * math.atan(eps / wide.focal_px)


def test_corrected_rotation_matches_euler_dcm_without_yaw():
    # R_v1^b = (R_b^v1)^T: the body->NED DCM with ψ = 0, transposed (Beard prints it with ψ, a typo)
    phi, theta = 0.2, -0.15
    R_b_ned = euler_to_dcm(phi, theta, 0.0)
    np.testing.assert_allclose(rotation_v1_to_body(phi, theta), R_b_ned.T, atol=1e-12)


def test_small_angle_form_of_beard_follows_from_corrected_rotation():
    p = np.array([0.7, -0.4, 2.0])
    phi, theta = 1e-3, -2e-3
    exact = camera_point(p, phi, theta)
    approx = small_angle_camera_point(p, phi, theta)
    np.testing.assert_allclose(exact, approx, atol=5e-6)
    # at larger angles the difference is second order
    phi, theta = 0.05, 0.04
    assert np.max(np.abs(camera_point(p, phi, theta) - small_angle_camera_point(p, phi, theta))) < 0.01


@settings(max_examples=60, deadline=None)
@given(st.floats(-2, 2), st.floats(-2, 2), st.floats(0.5, 6), st.floats(-0.4, 0.4), st.floats(-0.4, 0.4))
def test_exact_inversion_round_trip(px, py, pz, phi, theta):
    p = np.array([px, py, pz])
    ex, ey, zc = project(p, phi, theta, F)
    if not zc > 0.05:
        return
    back = relative_position_from_pixels(ex, ey, phi, theta, pz, F)
    np.testing.assert_allclose(back, p, atol=1e-9 * max(1.0, abs(pz)))


def test_out_of_fov_and_behind_and_too_close_not_detected():
    cfg = CameraConfig(fov_rad=math.radians(90.0), pixel_noise_px=0.0)
    cam = Camera(cfg)
    # at 2 m the half-width seen is 2 m (90 deg FOV): 1.9 m east is seen, 2.1 m is not
    assert cam.observe(0.0, _state(pd=-2.0), np.array([0.0, 1.9, 0.0]), 0.0).detected
    s = cam.observe(0.0, _state(pd=-2.0), np.array([0.0, 2.1, 0.0]), 0.0)
    assert not s.detected and s.status == "out_of_fov" and math.isnan(s.eps_x_px)
    assert math.isnan(s.truth_eps_x_px)
    # vehicle on the ground next to the target: not in front of the lens
    assert not cam.observe(0.0, _state(pd=0.0), np.array([0.0, 0.0, 0.0]), 0.0).detected
    # closer than min_range along the optical axis
    assert not cam.observe(0.0, _state(pd=-0.2), np.array([0.0, 0.0, 0.0]), 0.0).detected
    # a big roll turns the target out of the image
    assert not cam.observe(0.0, _state(pd=-2.0, phi=math.radians(50)), np.array([0.0, 0.0, 0.0]), 0.0).detected


def test_relative_heading_is_target_heading_minus_vehicle_heading_at_level():
    cam = Camera(CameraConfig(pixel_noise_px=0.0, size_noise_px=0.0, heading_noise_rad=0.0))
    for psi, psi_t in ((0.0, 0.5), (1.0, -2.0), (3.0, -3.0)):
        s = cam.observe(0.0, _state(pe=0.3, psi=psi), np.array([0.5, 0.0, 0.0]), psi_t)
        d = (psi_t - psi + math.pi) % (2 * math.pi) - math.pi
        assert s.rel_heading_rad == pytest.approx(d, abs=1e-9)
    # direction projected through a tilted camera is still close to it
    hd = image_heading(np.array([0.0, 0.0, 2.0]), np.array([math.cos(0.4), math.sin(0.4), 0.0]), 0.05, 0.0)
    assert hd == pytest.approx(0.4, abs=0.02)


def test_seeded_noise_statistics_and_dropped_frames():
    cfg = CameraConfig(pixel_noise_px=1.5, size_noise_px=0.4, heading_noise_rad=0.03, drop_prob=0.2)
    cam = Camera(cfg, seed=7)
    xs = _state(pd=-2.0)
    samples = [cam.observe(k / 30.0, xs, np.array([0.3, -0.2, 0.0]), 0.1) for k in range(4000)]
    det = [s for s in samples if s.detected]
    drop = [s for s in samples if s.status == "dropped"]
    assert len(det) + len(drop) == len(samples)
    assert len(drop) / len(samples) == pytest.approx(0.2, abs=0.025)
    ex = np.array([s.eps_x_px - s.truth_eps_x_px for s in det])
    es = np.array([s.eps_s_px - s.truth_eps_s_px for s in det])
    eh = np.array([s.rel_heading_rad - s.truth_rel_heading_rad for s in det])
    assert abs(ex.mean()) < 0.1 and np.std(ex) == pytest.approx(1.5, rel=0.06)
    assert np.std(es) == pytest.approx(0.4, rel=0.06)
    assert np.std(eh) == pytest.approx(0.03, rel=0.06)
    # same seed -> same frames; other seed -> other noise
    again = Camera(cfg, seed=7)
    a = [again.observe(k / 30.0, xs, np.array([0.3, -0.2, 0.0]), 0.1) for k in range(50)]
    assert all(u.status == v.status for u, v in zip(a, samples[:50], strict=True))
    assert all(u.eps_x_px == v.eps_x_px for u, v in zip(a, samples[:50], strict=True) if u.detected)
    other = Camera(cfg, seed=8).observe(0.0, xs, np.array([0.3, -0.2, 0.0]), 0.1)
    assert other.eps_x_px != samples[0].eps_x_px


def test_frame_rate_schedule():
    cam = Camera(CameraConfig(rate_hz=30.0))
    xs = _state()
    got = [t for t in np.arange(0.0, 1.0, 0.001) if cam.poll(float(t), xs, np.zeros(3), 0.0) is not None]
    assert len(got) == 30
    assert np.allclose(np.diff(got), 1 / 30, atol=0.0011)


def test_bad_config_raises():
    with pytest.raises(ValueError):
        CameraConfig(fov_rad=0.0)
    with pytest.raises(ValueError):
        CameraConfig(drop_prob=1.5)
    with pytest.raises(ValueError):
        Camera(target_size_m=-1.0)
