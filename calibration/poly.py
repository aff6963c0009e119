"""Cubic bookkeeping: the fit works on a normalized command x = (u - c)/s (well conditioned); reports and
``motor.toml`` need ``[p3, p2, p1, p0]`` (highest power first) in µs or in the record's own unit."""

from __future__ import annotations

import numpy as np


def affine_poly_matrix(alpha: float, beta: float) -> np.ndarray:
    """M with raw = M @ c: the cubic Σ c_k x^k with x = α·v + β, rewritten in powers of v (both high first)."""
    m = np.zeros((4, 4))
    for k in range(4):  # column for c_k (k = power); c is ordered [c3, c2, c1, c0]
        coeffs = (np.poly1d([alpha, beta]) ** k).coeffs if k else np.array([1.0])
        col = np.zeros(4)
        col[4 - len(coeffs):] = coeffs
        m[:, 3 - k] = col
    return m


def polyval_high_first(p: np.ndarray, x: np.ndarray | float) -> np.ndarray:
    p3, p2, p1, p0 = p
    x = np.asarray(x, dtype=float)
    return ((p3 * x + p2) * x + p1) * x + p0


def poly_derivative(p: np.ndarray, x: np.ndarray | float) -> np.ndarray:
    p3, p2, _p1, _ = p
    x = np.asarray(x, dtype=float)
    return (3 * p3 * x + 2 * p2) * x + p[2]
