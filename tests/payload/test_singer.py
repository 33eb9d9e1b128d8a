"""Tests of the Singer model (paper eq. 1-3, 7; ERRATA points 4, 5, 7)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from payload.maths.singer import (
    DEFAULT_ALPHA,
    DEFAULT_SIGMA_M,
    DEFAULT_T_S,
    initial_covariance,
    initial_state,
    position_matrix,
    singer_process_noise,
    singer_process_noise_axis,
    singer_process_noise_closed_form_axis,
    singer_transition,
    singer_transition_axis,
)

EPS = np.finfo(float).eps

# (T, alpha) pairs: the paper's, then slow / fast manoeuvres and long / short intervals.
MODELS = [(0.5, 0.6), (0.5, 0.1), (1.0, 0.05), (0.1, 0.6), (2.0, 2.0), (0.25, 3.0), (0.5, 0.02)]


def _closed_form_rtol(T: float, alpha: float) -> float:
    """Tolerance for Singer's closed form: its q11 subtracts O(1) terms to leave O((alpha T)^5)."""
    return max(1e-10, 1e3 * EPS / (alpha * T) ** 5)


@pytest.mark.parametrize(("T", "alpha"), MODELS)
def test_van_loan_matches_singer_closed_form(T: float, alpha: float) -> None:
    q_vl = singer_process_noise_axis(T, alpha, 1.3)
    q_cf = singer_process_noise_closed_form_axis(T, alpha, 1.3)
    np.testing.assert_allclose(q_vl, q_cf, rtol=_closed_form_rtol(T, alpha), atol=0.0)


def test_van_loan_small_alpha_tends_to_integrated_white_jerk() -> None:
    # alpha -> 0 with 2 alpha sigma^2 = q fixed: acceleration is a Wiener process, whose
    # discrete noise is q [[T^5/20, T^4/8, T^3/6], [T^4/8, T^3/3, T^2/2], [T^3/6, T^2/2, T]].
    # Here the closed form is useless (cancellation), Van Loan stays accurate.
    T, alpha, q = 0.5, 1e-7, 2.0
    sigma_m = np.sqrt(q / (2 * alpha))
    expected = q * np.array(
        [[T**5 / 20, T**4 / 8, T**3 / 6], [T**4 / 8, T**3 / 3, T**2 / 2], [T**3 / 6, T**2 / 2, T]]
    )
    np.testing.assert_allclose(singer_process_noise_axis(T, alpha, sigma_m), expected, rtol=1e-5)


def test_van_loan_matches_numerical_integral() -> None:
    # Q = 2 alpha sigma^2 int_0^T Phi(tau) G G^T Phi(tau)^T dtau by Gauss-Legendre quadrature.
    T, alpha, sigma_m = 0.5, 0.6, 1.3
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -alpha]])
    G = np.array([0.0, 0.0, 1.0])
    nodes, weights = np.polynomial.legendre.leggauss(30)
    taus, ws = 0.5 * T * (nodes + 1.0), 0.5 * T * weights
    Q = sum(w * np.outer(expm(A * t) @ G, expm(A * t) @ G) for t, w in zip(taus, ws, strict=True))
    np.testing.assert_allclose(singer_process_noise_axis(T, alpha, sigma_m), 2 * alpha * sigma_m**2 * Q,
                               rtol=1e-12)


@pytest.mark.parametrize(("T", "alpha"), MODELS)
def test_process_noise_symmetric_positive_definite(T: float, alpha: float) -> None:
    Q = singer_process_noise(T, alpha, 1.3)
    assert Q.shape == (6, 6)
    np.testing.assert_array_equal(Q, Q.T)
    assert np.all(np.linalg.eigvalsh(Q) > 0.0)
    # The two axes are independent and identical.
    np.testing.assert_array_equal(Q[:3, 3:], 0.0)
    np.testing.assert_array_equal(Q[:3, :3], Q[3:, 3:])


def test_process_noise_scales_with_sigma_squared() -> None:
    np.testing.assert_allclose(singer_process_noise(0.5, 0.6, 2.6), 4.0 * singer_process_noise(0.5, 0.6, 1.3),
                               rtol=1e-13)
    np.testing.assert_array_equal(singer_process_noise(0.5, 0.6, 0.0), 0.0)


@pytest.mark.parametrize(("T", "alpha"), MODELS)
def test_transition_blocks_match_errata_point_4(T: float, alpha: float) -> None:
    # ERRATA point 4's closed form in extended precision: in doubles alpha T - 1 + e^-alphaT loses 12
    # digits at alpha T = 0.01, more than the tolerance
    Tl, al = np.longdouble(T), np.longdouble(alpha)
    e = np.exp(-al * Tl)
    block = np.array(
        [[1.0, Tl, (al * Tl - 1.0 + e) / al**2], [0.0, 1.0, (1.0 - e) / al], [0.0, 0.0, e]],
        dtype=np.longdouble,
    ).astype(float)
    F = singer_transition(T, alpha)
    assert F.shape == (6, 6)
    np.testing.assert_allclose(F[:3, :3], block, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(F[3:, 3:], block, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(F[:3, 3:], 0.0)
    np.testing.assert_array_equal(F[3:, :3], 0.0)
    # The block is the exact discretisation of the continuous Singer drift.
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -alpha]])
    np.testing.assert_allclose(singer_transition_axis(T, alpha), expm(A * T), rtol=1e-12, atol=1e-14)


def test_paper_defaults() -> None:
    assert (DEFAULT_T_S, DEFAULT_ALPHA) == (0.5, 0.6)
    assert DEFAULT_SIGMA_M > 0.0
    np.testing.assert_array_equal(singer_transition(), singer_transition(0.5, 0.6))


def test_initial_covariance_eq_7() -> None:
    sigma_x, T = 7.0, 0.5
    P = initial_covariance(sigma_x, T)
    s2 = sigma_x**2
    P1 = np.array(
        [
            [s2, s2 / T, s2 / T**2],
            [s2 / T, 2 * s2 / T**2, 3 * s2 / T**3],
            [s2 / T**2, 3 * s2 / T**3, 6 * s2 / T**4],
        ]
    )
    np.testing.assert_allclose(P[:3, :3], P1, rtol=1e-14)
    np.testing.assert_allclose(P[3:, 3:], P1, rtol=1e-14)
    np.testing.assert_array_equal(P[:3, 3:], 0.0)
    assert np.all(np.linalg.eigvalsh(P) > 0.0)


def test_initial_covariance_is_covariance_of_initial_state() -> None:
    # Eq. 7 is exactly the covariance of initial_state's linear map applied to three independent
    # position measurements of variance sigma_x^2 on each axis.
    sigma_x, T = 4.0, 0.5
    J = np.zeros((6, 6))  # d state / d [x0, y0, x1, y1, x2, y2]
    for k in range(6):
        z = np.zeros((3, 2))
        z.flat[k] = 1.0
        J[:, k] = initial_state(z, T)
    np.testing.assert_allclose(J @ (sigma_x**2 * np.eye(6)) @ J.T, initial_covariance(sigma_x, T), rtol=1e-13)


def test_initial_state_constant_acceleration_track() -> None:
    T = 0.5
    p0, v0, a = np.array([120.0, -40.0]), np.array([12.0, 3.0]), np.array([1.5, -2.0])
    t = np.array([-2 * T, -T, 0.0])
    z3 = p0 + np.outer(t, v0) + 0.5 * np.outer(t**2, a)
    x = initial_state(z3, T)
    assert x.shape == (6,)
    np.testing.assert_allclose(x[[0, 3]], p0, rtol=1e-14)
    np.testing.assert_allclose(x[[2, 5]], a, rtol=1e-12)
    # Velocity is the backward difference (z2 - z1) / T (the estimator eq. 7's P(0) describes): exact
    # for constant velocity, and on a constant-acceleration track it is the velocity at t - T/2.
    np.testing.assert_allclose(x[[1, 4]], v0 - a * T / 2, rtol=1e-12)


def test_initial_state_constant_velocity_track_is_exact() -> None:
    T = 0.5
    p0, v0 = np.array([-3.0, 50.0]), np.array([-8.0, 14.0])
    z3 = p0 + np.outer([-2 * T, -T, 0.0], v0)
    np.testing.assert_allclose(initial_state(z3, T), [p0[0], v0[0], 0.0, p0[1], v0[1], 0.0], atol=1e-12)


def test_initial_state_batched_and_shape_checked() -> None:
    rng = np.random.default_rng(7)
    z = rng.normal(size=(5, 3, 2))
    out = initial_state(z)
    assert out.shape == (5, 6)
    for k in range(5):
        np.testing.assert_array_equal(out[k], initial_state(z[k]))
    with pytest.raises(ValueError, match="z3"):
        initial_state(np.zeros((2, 2)))


def test_position_matrix_eq_4() -> None:
    H = position_matrix()
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    np.testing.assert_array_equal(H @ x, [1.0, 4.0])


@pytest.mark.parametrize("T", [0.0, -0.5, np.nan, np.inf])
def test_bad_interval_raises(T: float) -> None:
    with pytest.raises(ValueError, match="T="):
        singer_transition(T, 0.6)
    with pytest.raises(ValueError, match="T="):
        singer_process_noise(T, 0.6, 1.3)


@pytest.mark.parametrize("alpha", [0.0, -0.6, np.nan, np.inf])
def test_bad_alpha_raises(alpha: float) -> None:
    with pytest.raises(ValueError, match="alpha="):
        singer_transition(0.5, alpha)
    with pytest.raises(ValueError, match="alpha="):
        singer_process_noise(0.5, alpha, 1.3)


@pytest.mark.parametrize("sigma_m", [-1.0, np.nan, np.inf])
def test_bad_sigma_raises(sigma_m: float) -> None:
    with pytest.raises(ValueError, match="sigma_m="):
        singer_process_noise(0.5, 0.6, sigma_m)


@pytest.mark.parametrize("sigma_x", [0.0, -1.0, np.nan])
def test_bad_sigma_x_raises(sigma_x: float) -> None:
    with pytest.raises(ValueError, match="sigma_x="):
        initial_covariance(sigma_x)
