"""Singer acceleration model on the ground plane (paper eq. 1-3, 7; ERRATA points 4, 5, 7).

State order is ``[x, vx, ax, y, vy, ay]`` (ENU metres, x East, y North). Each axis is an
independent Singer process: the acceleration is a first-order Gauss-Markov process with
correlation parameter alpha (1/s) and standard deviation ``sigma_m`` (m/s^2)::

    d/dt [p, v, a] = [[0, 1, 0], [0, 0, 1], [0, 0, -alpha]] [p, v, a] + [0, 0, 1] w,
    E[w(t) w(s)] = 2 alpha sigma_m^2 delta(t - s)

Reference: R. A. Singer, "Estimating optimal tracking filter performance for manned
maneuvering targets", IEEE Trans. AES-6(4), 1970; C. F. Van Loan, "Computing integrals
involving the matrix exponential", IEEE Trans. AC-23(3), 1978.

Choice of ``sigma_m``: Singer's rule sigma_m^2 = A_max^2 / 3 (1 + 4 P_max - P_0) with a car's
manoeuvre acceleration in town A_max = 2.5 m/s^2, P_max = 0.05 and P_0 = 0.7 (most of the time
a car cruises or waits) gives sigma_m ~= 1.0 m/s^2. Calibrated on the paper's town route
(``python -m bench.table1 --sigma-m S`` over 20 seeds), 0.9 m/s^2 puts the tracker's average
six-state NEES at its dimension (5.9 for 6): 1.3 gives 4.1 (under-confident), 0.5 gives 14.5.
:data:`DEFAULT_SIGMA_M` is 0.9; it is a configuration value everywhere it is used.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

DEFAULT_T_S = 0.5
DEFAULT_ALPHA = 0.6
DEFAULT_SIGMA_M = 0.9

_AXIS = (0, 3)  # index of the position of each axis in the six-state vector


def _axis_drift(alpha: float) -> np.ndarray:
    return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -alpha]])


def _block_diag2(block: np.ndarray) -> np.ndarray:
    out = np.zeros((6, 6))
    out[:3, :3] = block
    out[3:, 3:] = block
    return out


def singer_transition_axis(T: float, alpha: float) -> np.ndarray:
    """The 3x3 Singer transition of one axis (ERRATA point 4, the paper's eq. 2 mended).

    ``[[1, T, (alpha T - 1 + e^-alphaT) / alpha^2], [0, 1, (1 - e^-alphaT) / alpha], [0, 0, e^-alphaT]]``

    With ``e^-alphaT - 1`` from ``expm1``: at the usual alpha T ~ 0.01 the direct ``alpha T - 1 + e^-alphaT``
    loses 12 digits to cancellation (1e-12 relative error in the position-acceleration term), this ~1e-14.
    """
    _check_model(T, alpha)
    x = alpha * T
    em1 = np.expm1(-x)  # e^-x - 1
    return np.array(
        [
            [1.0, T, (x + em1) / alpha**2],
            [0.0, 1.0, -em1 / alpha],
            [0.0, 0.0, 1.0 + em1],
        ]
    )


def singer_transition(T: float = DEFAULT_T_S, alpha: float = DEFAULT_ALPHA) -> np.ndarray:
    """The 6x6 transition F(k) of eq. 2 for the state ``[x, vx, ax, y, vy, ay]``."""
    return _block_diag2(singer_transition_axis(T, alpha))


def singer_process_noise_axis(T: float, alpha: float, sigma_m: float) -> np.ndarray:
    """The 3x3 process noise of one axis by Van Loan's method (eq. 3, ERRATA point 5).

    Q = 2 alpha sigma_m^2 * int_0^T Phi(tau) G G^T Phi(tau)^T dtau, computed exactly from
    expm([[-A, G q G^T], [0, A^T]] T) = [[., B12], [0, B22]]: Phi = B22^T, Q = Phi B12.
    """
    _check_model(T, alpha)
    if not (np.isfinite(sigma_m) and sigma_m >= 0.0):
        raise ValueError(f"sigma_m={sigma_m!r}: must be a finite number >= 0 (m/s^2)")
    A = _axis_drift(alpha)
    GqGt = np.zeros((3, 3))
    GqGt[2, 2] = 2.0 * alpha * sigma_m**2
    M = np.zeros((6, 6))
    M[:3, :3] = -A
    M[:3, 3:] = GqGt
    M[3:, 3:] = A.T
    B = expm(M * T)
    Phi = B[3:, 3:].T
    Q = Phi @ B[:3, 3:]
    return 0.5 * (Q + Q.T)


def singer_process_noise_closed_form_axis(T: float, alpha: float, sigma_m: float) -> np.ndarray:
    """Singer's (1970) closed-form q_ij of one axis, Q = 2 alpha sigma_m^2 [q_ij] (cross-check)."""
    _check_model(T, alpha)
    a, e1, e2 = alpha, np.exp(-alpha * T), np.exp(-2.0 * alpha * T)
    aT = a * T
    q11 = (1 - e2 + 2 * aT + 2 * aT**3 / 3 - 2 * aT**2 - 4 * aT * e1) / (2 * a**5)
    q12 = (e2 + 1 - 2 * e1 + 2 * aT * e1 - 2 * aT + aT**2) / (2 * a**4)
    q13 = (1 - e2 - 2 * aT * e1) / (2 * a**3)
    q22 = (4 * e1 - 3 - e2 + 2 * aT) / (2 * a**3)
    q23 = (e2 + 1 - 2 * e1) / (2 * a**2)
    q33 = (1 - e2) / (2 * a)
    q = np.array([[q11, q12, q13], [q12, q22, q23], [q13, q23, q33]])
    return 2.0 * alpha * sigma_m**2 * q


def singer_process_noise(
    T: float = DEFAULT_T_S, alpha: float = DEFAULT_ALPHA, sigma_m: float = DEFAULT_SIGMA_M
) -> np.ndarray:
    """The 6x6 process noise Q(k) of eq. 3 (exact, Van Loan)."""
    return _block_diag2(singer_process_noise_axis(T, alpha, sigma_m))


def initial_covariance(sigma_x: float, T: float = DEFAULT_T_S) -> np.ndarray:
    """P(0) of eq. 7: Blackman's simplified form for small alpha T, per axis

    P1 = sigma_x^2 / T^4 [[T^4, T^3, T^2], [T^3, 2 T^2, 3 T], [T^2, 3 T, 6]].
    """
    if not (np.isfinite(sigma_x) and sigma_x > 0.0):
        raise ValueError(f"sigma_x={sigma_x!r}: must be a finite number > 0 (m)")
    P1 = (sigma_x**2 / T**4) * np.array(
        [[T**4, T**3, T**2], [T**3, 2 * T**2, 3 * T], [T**2, 3 * T, 6.0]]
    )
    return _block_diag2(P1)


def initial_state(z3: np.ndarray, T: float = DEFAULT_T_S) -> np.ndarray:
    """Initial state from the kinematics of the first three ground-plane positions (eq. 7 text).

    ``z3`` has shape ``(..., 3, 2)`` (oldest first, spaced T apart); the state is taken at
    the newest: position z2, velocity (z2 - z1)/T, acceleration (z2 - 2 z1 + z0)/T^2.
    Returns shape ``(..., 6)``.
    """
    z3 = np.asarray(z3, dtype=float)
    if z3.shape[-2:] != (3, 2):
        raise ValueError(f"z3 has shape {z3.shape}: expected (..., 3, 2)")
    p = z3[..., 2, :]
    v = (z3[..., 2, :] - z3[..., 1, :]) / T
    a = (z3[..., 2, :] - 2.0 * z3[..., 1, :] + z3[..., 0, :]) / T**2
    out = np.empty(z3.shape[:-2] + (6,))
    out[..., 0], out[..., 1], out[..., 2] = p[..., 0], v[..., 0], a[..., 0]
    out[..., 3], out[..., 4], out[..., 5] = p[..., 1], v[..., 1], a[..., 1]
    return out


def position_matrix() -> np.ndarray:
    """H of eq. 4: picks (x, y) from ``[x, vx, ax, y, vy, ay]``."""
    H = np.zeros((2, 6))
    H[0, 0] = 1.0
    H[1, 3] = 1.0
    return H


def _check_model(T: float, alpha: float) -> None:
    if not (np.isfinite(T) and T > 0.0):
        raise ValueError(f"T={T!r}: the sampling interval must be a finite number > 0 (s)")
    if not (np.isfinite(alpha) and alpha > 0.0):
        raise ValueError(f"alpha={alpha!r}: the Singer correlation parameter must be > 0 (1/s)")
