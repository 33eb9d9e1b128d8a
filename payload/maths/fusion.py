"""Covariance Intersection of estimates with unknown cross-correlation (paper eq. 12-13, Section 2.4).

For estimates ``(a_i, P_i)`` and convex weights ``w`` (``w_i >= 0``, ``sum w_i = 1``)::

    P^-1     = sum_i w_i P_i^-1          (eq. 12; two estimates: w = (omega, 1 - omega))
    P^-1 c   = sum_i w_i P_i^-1 a_i      (eq. 13)

is consistent whatever the correlation between the estimates (Julier & Uhlmann, "A
non-divergent estimation algorithm in the presence of unknown correlations", Proc. ACC 1997;
Julier & Uhlmann, "General decentralized data fusion with Covariance Intersection", Handbook of
Multisensor Data Fusion, 2001). The weights minimise ``trace(P)`` or ``det(P)``; both costs are
convex in the weights (Section 2.4).

How the weights are found:

- Two estimates (:func:`covariance_intersection_pairs`, vectorised over n pairs): with
  ``P_b = L L^T`` and the eigen-decomposition ``L^T P_a^-1 L = V diag(lam) V^T``, ``W = L V``
  diagonalises both informations at once, so that
  ``P(omega) = W diag(1 / (1 + omega (lam - 1))) W^T``. Then
  ``trace P = sum_k |W_k|^2 / (1 + omega (lam_k - 1))`` and
  ``log det P = log det P_b - sum_k log(1 + omega (lam_k - 1))``: scalar functions per pair,
  whose derivative in omega is increasing (convexity). A vectorised bisection on the sign of the
  derivative over [0, 1] finds the minimiser to ~1e-15 in 52 halvings; where the derivative
  does not change sign the optimum is the end point 0 or 1 exactly. No information matrix is
  inverted, and the fused covariance is built from the factorisation, so it is symmetric
  positive definite by construction.
- More than two estimates (:func:`covariance_intersection`): the convex programme over the
  simplex is solved by SLSQP (scipy.optimize.minimize, bounds 0 <= w_i <= 1, equality
  sum w_i = 1) with the analytic gradients
  ``d trace P / d w_i = -trace(P P_i^-1 P)`` and ``d log det P / d w_i = -trace(P P_i^-1)``,
  from equal weights (Reinhardt, Noack, Hanebeck, "Closed-form optimization of covariance
  intersection for low-dimensional matrices", FUSION 2012, discuss the problem's convexity).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import minimize

__all__ = [
    "CRITERIA",
    "CIResult",
    "ci_fuse",
    "covariance_intersection",
    "covariance_intersection_pairs",
]

CRITERIA = ("trace", "det")
_BISECTION_STEPS = 52


class CIResult(NamedTuple):
    """A fused estimate; unpacks as ``mean, cov, weights``."""

    mean: np.ndarray  # (d,) or (n, d)
    cov: np.ndarray  # (d, d) or (n, d, d)
    weights: np.ndarray  # (m,) weights of the inputs, or (n,) omega of the first of each pair


def ci_fuse(means: np.ndarray, covs: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 12-13 for given convex weights: ``(mean (d,), cov (d, d))`` of m estimates (m, d), (m, d, d).

    Some weights may be 0 (that estimate is ignored); the weighted information must be
    positive definite.
    """
    means, covs, Ls = _check_estimates(means, covs)
    w = np.asarray(weights, dtype=float)
    m = means.shape[0]
    if w.shape != (m,) or not np.isfinite(w).all() or (w < 0).any() or abs(w.sum() - 1.0) > 1e-9:
        raise ValueError(f"weights={w.tolist()}: expected {m} finite weights >= 0 summing to 1")
    info = _cho_inverse(Ls)  # (m, d, d) P_i^-1
    info_vec = np.linalg.solve(covs, means[:, :, None])[:, :, 0]
    J = np.einsum("m,mij->ij", w, info)
    Lj = _cholesky_or_raise("the weighted information sum_i w_i P_i^-1", J[None])[0]
    cov = _cho_inverse(Lj[None])[0]
    mean = cov @ (w @ info_vec)
    return mean, _symmetrise(cov)


def covariance_intersection(
    means: np.ndarray, covs: np.ndarray, criterion: str = "trace", search: str = "auto"
) -> CIResult:
    """Fuse m estimates by Covariance Intersection with optimal weights (eq. 12-13).

    Args:
        means: (m, d) estimates; covs: (m, d, d) their covariances (symmetric positive definite).
        criterion: ``"trace"`` or ``"det"``: what the fused covariance minimises.
        search: ``"auto"`` (bisection for m = 2, SLSQP for m > 2), ``"bisection"`` (m = 2 only)
            or ``"simplex"`` (SLSQP, any m); see the module docstring.

    Returns:
        :class:`CIResult` ``(mean (d,), cov (d, d), weights (m,))``. One estimate is returned
        as it is, with weight 1.
    """
    means, covs, _ = _check_estimates(means, covs)
    _check_criterion(criterion)
    m = means.shape[0]
    if search not in ("auto", "bisection", "simplex"):
        raise ValueError(f"search={search!r}: expected 'auto', 'bisection' or 'simplex'")
    if search == "bisection" and m != 2:
        raise ValueError(f"search='bisection' fuses exactly 2 estimates, got m={m}")
    if m == 1:
        return CIResult(means[0].copy(), covs[0].copy(), np.ones(1))
    if m == 2 and search != "simplex":
        x, P, omega = covariance_intersection_pairs(means[:1], covs[:1], means[1:], covs[1:], criterion)
        return CIResult(x[0], P[0], np.array([omega[0], 1.0 - omega[0]]))
    w = _simplex_weights(covs, criterion)
    mean, cov = ci_fuse(means, covs, w)
    return CIResult(mean, cov, w)


def covariance_intersection_pairs(
    xa: np.ndarray, Pa: np.ndarray, xb: np.ndarray, Pb: np.ndarray, criterion: str = "trace"
) -> CIResult:
    """Fuse n pairs of estimates at once, each with its optimal omega (eq. 12-13).

    Args:
        xa, xb: (n, d) the two estimates of each pair; Pa, Pb: (n, d, d) their covariances.
        criterion: ``"trace"`` or ``"det"``.

    Returns:
        :class:`CIResult` ``(x (n, d), P (n, d, d), omega (n,))`` with omega the weight of ``a``.
    """
    _check_criterion(criterion)
    xa, Pa, La = _check_estimates(xa, Pa, "xa", "Pa")
    xb, Pb, Lb = _check_estimates(xb, Pb, "xb", "Pb")
    if xa.shape != xb.shape:
        raise ValueError(f"xa has shape {xa.shape} and xb {xb.shape}: expected the same (n, d)")
    Y = _solve_lower(La, Lb)  # La^-1 Lb, so L^T Pa^-1 L = Y^T Y with L = Lb
    lam, V = np.linalg.eigh(_symmetrise(np.swapaxes(Y, -1, -2) @ Y))
    lam = np.maximum(lam, np.finfo(float).tiny)  # Pa^-1 is positive definite: lam > 0
    W = Lb @ V  # (n, d, d); P(omega) = W diag(1 / (1 + omega (lam - 1))) W^T
    c = np.sum(W * W, axis=-2)  # (n, d) squared column norms
    g = lam - 1.0
    # the slope is -sum(num / den^power) with den = 1 + omega g: num = c g, power 2 (trace), or g, 1 (det)
    num, power = (c * g, 2) if criterion == "trace" else (g, 1)

    def slope(omega: np.ndarray) -> np.ndarray:
        den = omega[:, None] * g
        den += 1.0
        if power == 2:
            np.square(den, out=den)
        np.divide(num, den, out=den)
        return -den.sum(axis=-1)

    lo, hi = np.zeros(xa.shape[0]), np.ones(xa.shape[0])
    s0, s1 = slope(lo), slope(hi)
    for _ in range(_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        up = slope(mid) > 0.0
        hi[up] = mid[up]
        lo[~up] = mid[~up]
    # Slope >= 0 at 0: omega = 0; <= 0 at 1: omega = 1; both (equal informations): any omega, take 1/2.
    omega = np.where(s0 >= 0.0, 0.0, np.where(s1 <= 0.0, 1.0, 0.5 * (lo + hi)))
    omega = np.where((s0 >= 0.0) & (s1 <= 0.0), 0.5, omega)

    den = 1.0 + omega[:, None] * g  # (n, d)
    P = (W / den[:, None, :]) @ np.swapaxes(W, -1, -2)
    # Mean in the diagonalising coordinates: alpha = W^-1 a, beta = W^-1 b (W^-1 = V^T Lb^-1).
    Vt = np.swapaxes(V, -1, -2)
    alpha = (Vt @ _solve_lower(Lb, xa[:, :, None]))[:, :, 0]
    beta = (Vt @ _solve_lower(Lb, xb[:, :, None]))[:, :, 0]
    u = (omega[:, None] * lam * alpha + (1.0 - omega[:, None]) * beta) / den
    x = (W @ u[:, :, None])[:, :, 0]
    return CIResult(x, _symmetrise(P), omega)


# ----------------------------------------------------------------------------- internals


def _simplex_weights(covs: np.ndarray, criterion: str) -> np.ndarray:
    m, d = covs.shape[0], covs.shape[1]
    scale = np.trace(covs, axis1=1, axis2=2).mean() / d  # work on O(1) numbers
    info = _cho_inverse(np.linalg.cholesky(covs / scale))

    def cost_grad(w: np.ndarray) -> tuple[float, np.ndarray]:
        J = np.einsum("m,mij->ij", w, info)
        try:
            L = np.linalg.cholesky(J)
        except np.linalg.LinAlgError:
            return 1e30, np.zeros(m)
        P = _cho_inverse(L[None])[0]
        if criterion == "trace":
            PP = P @ P
            return float(np.trace(P)), -np.einsum("ij,mji->m", PP, info)
        return float(-2.0 * np.sum(np.log(np.diag(L)))), -np.einsum("ij,mji->m", P, info)

    res = minimize(
        cost_grad,
        np.full(m, 1.0 / m),
        jac=True,
        method="SLSQP",
        bounds=[(0.0, 1.0)] * m,
        constraints=[{"type": "eq", "fun": lambda w: np.sum(w) - 1.0, "jac": lambda w: np.ones(m)}],
        options={"ftol": 1e-14, "maxiter": 500},
    )
    w = np.clip(res.x, 0.0, 1.0)
    return w / w.sum()


def _solve_lower(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``Y = L^-1 B`` for lower triangular (n, d, d) ``L`` and (n, d, k) ``B``: forward substitution,
    ``y_i = (b_i - sum_{j<i} L_ij y_j) / L_ii`` row by row, vectorised over n (numpy's batched
    ``solve`` factorises every L again by LU: 2.5-4 times slower for d = 6)."""
    Y = np.empty(B.shape)
    for i in range(L.shape[-1]):
        row = B[:, i, :]
        if i:
            row = row - (L[:, i:i + 1, :i] @ Y[:, :i, :])[:, 0, :]
        Y[:, i, :] = row / L[:, i, i, None]
    return Y


def _cho_inverse(L: np.ndarray) -> np.ndarray:
    """``(L L^T)^-1`` (..., d, d) from lower Cholesky factors, via triangular solves."""
    eye = np.broadcast_to(np.eye(L.shape[-1]), L.shape)
    Linv = np.linalg.solve(L, eye)
    return _symmetrise(np.swapaxes(Linv, -1, -2) @ Linv)


def _cholesky_or_raise(name: str, P: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        for k in range(P.shape[0]):  # only on the error path
            try:
                np.linalg.cholesky(P[k])
            except np.linalg.LinAlgError:
                raise ValueError(f"{name}[{k}] is not positive definite: {P[k].tolist()}") from None
        raise


def _symmetrise(A: np.ndarray) -> np.ndarray:
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def _check_criterion(criterion: str) -> None:
    if criterion not in CRITERIA:
        raise ValueError(f"criterion={criterion!r}: expected one of {CRITERIA}")


def _check_estimates(
    means: np.ndarray, covs: np.ndarray, mean_name: str = "means", cov_name: str = "covs"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated (m, d) means, (m, d, d) covariances and the covariances' lower Cholesky factors."""
    means = np.asarray(means, dtype=float)
    covs = np.asarray(covs, dtype=float)
    if means.ndim != 2 or means.shape[0] < 1:
        raise ValueError(f"{mean_name} has shape {means.shape}: expected (m, d), one estimate a row")
    m, d = means.shape
    if covs.shape != (m, d, d):
        raise ValueError(f"{cov_name} has shape {covs.shape}: expected ({m}, {d}, {d}) to match {mean_name}")
    for name, arr in ((mean_name, means), (cov_name, covs)):
        if not np.isfinite(arr).all():
            k = int(np.argwhere(~np.isfinite(arr))[0, 0])
            raise ValueError(f"{name}[{k}] holds a non-finite value")
    asym = np.abs(covs - np.swapaxes(covs, -1, -2)).max(axis=(-1, -2))
    tol = 1e-9 * np.abs(covs).max(axis=(-1, -2))
    if (asym > tol).any():
        k = int(np.argmax(asym > tol))
        raise ValueError(f"{cov_name}[{k}] is not symmetric (|P - P^T| = {asym[k]:.3g})")
    return means, covs, _cholesky_or_raise(cov_name, covs)
