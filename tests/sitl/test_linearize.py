"""Hover linearization: the numerical Jacobian of the plant's dynamics vs seed 000 §1.4 (NED/FRD, typos fixed)."""

from dataclasses import replace

import numpy as np
import pytest

from sitl.airframe import load_airframe
from sitl.linearize import numerical_jacobian, seed_inertia_inverse, seed_linear_model
from sitl.samples import PHI, THETA, U, V, W


def no_drag(af):
    return replace(af, rotor_drag_n_s_m=0.0, frame_drag_n_s2_m2=np.zeros(3))


@pytest.mark.parametrize("name", ["quad_x_450", "quad_plus"])
def test_numerical_jacobian_equals_seed_model_without_drag(name):
    af = no_drag(load_airframe(name))
    A, B = numerical_jacobian(af)
    As, Bs = seed_linear_model(af)
    np.testing.assert_allclose(A, As, atol=1e-6)
    np.testing.assert_allclose(B, Bs, rtol=1e-6, atol=1e-6)


def test_seed_model_entries_in_ned_frd():
    af = load_airframe()
    g, m = af.gravity_m_s2, af.mass_kg
    A, B = seed_linear_model(af)
    assert A[U, THETA] == -g and A[V, PHI] == g  # seed (z up): +g and -g
    np.testing.assert_array_equal(B[W], -1.0 / m)  # seed: +1/m
    np.testing.assert_array_equal(A[0:3, 3:6], np.eye(3))
    np.testing.assert_array_equal(A[6:9, 9:12], np.eye(3))
    np.testing.assert_allclose(seed_inertia_inverse(af.inertia_kg_m2), np.linalg.inv(af.inertia_kg_m2), rtol=1e-12)


def test_plus_quad_with_theta13_matches_the_seed_printed_b_rows():
    """Seed 000's printed B rows (its y-left/z-up frame, motors 1 front, 2 left, 3 back, 4 right), mapped to FRD."""
    plus = no_drag(load_airframe("quad_plus"))
    J = plus.inertia_kg_m2.copy()
    J[0, 2] = J[2, 0] = -0.0004  # a product of inertia, FRD
    plus = replace(plus, inertia_kg_m2=J)
    S = np.diag([1.0, -1.0, -1.0])
    Js = S @ J @ S  # the same body in the seed's frame: Θ13 changes sign
    t11, t22, t33, t13 = Js[0, 0], Js[1, 1], Js[2, 2], Js[0, 2]
    d = t11 * t33 - t13**2
    l, dM = plus.arm_length_m, plus.motor.gamma_m
    seed_rows = np.array([
        [-t13 / d * dM, (t33 * l + t13 * dM) / d, -t13 / d * dM, (-t33 * l + t13 * dM) / d],
        [-l / t22, 0.0, l / t22, 0.0],
        [t11 / d * dM, (-t13 * l - t11 * dM) / d, t11 / d * dM, (t13 * l - t11 * dM) / d],
    ])
    _, Bs = seed_linear_model(plus)
    _, Bn = numerical_jacobian(plus)
    np.testing.assert_allclose(Bs[9:12], S @ seed_rows, rtol=1e-12)
    np.testing.assert_allclose(Bn[9:12], S @ seed_rows, rtol=1e-6)


def test_rotor_drag_adds_only_drag_terms():
    af = load_airframe()
    A, B = numerical_jacobian(af)
    As, Bs = seed_linear_model(af)
    c, m, n = af.rotor_drag_n_s_m, af.mass_kg, af.n_rotors
    assert A[U, U] == pytest.approx(-n * c / m, rel=1e-6)
    assert A[V, V] == pytest.approx(-n * c / m, rel=1e-6)
    np.testing.assert_allclose(B, Bs, rtol=1e-6, atol=1e-6)  # no velocity at hover: thrust-drag coupling is 0
    diff = np.abs(A - As) > 1e-6
    # only the translational and rotational rows respond, and only to velocity and body rates
    assert not diff[0:3].any() and not diff[6:9].any()
    assert not diff[:, 0:3].any() and not diff[:, 6:9].any()
