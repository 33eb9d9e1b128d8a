"""Batched discrete Kalman filter over many tracks at once (paper eq. 8-9).

Every function works on a stack of ``n`` tracks with ``d`` states (``d = 6`` for the Singer
state ``[x, vx, ax, y, vy, ay]``) and ``m`` measured quantities (``m = 2``: ground-plane x, y):

- ``x``: (n, d) state means, ``P``: (n, d, d) covariances,
- ``z``: (n, m) measurements, ``R``: (n, m, m) or (m, m) measurement covariances,
- ``F``, ``Q``: (d, d) shared by all tracks or (n, d, d) one per track, ``H``: (m, d).

The functions are pure (inputs are never modified) and loop over no track in Python: the
work is numpy ``matmul`` over the batch. Covariances are taken to be symmetric (every ``P``
this module returns is exactly symmetric); the products use that. Linear systems in ``S`` are
solved through its Cholesky factor (forward and back substitution over the ``m`` rows), never
by inverting it.

The covariance update is Joseph's form ``(I - K H) P (I - K H)^T + K R K^T``, symmetrised,
which stays symmetric positive definite where eq. 9's ``(I - K H) P`` drifts (Bucy & Joseph,
"Filtering for Stochastic Processes with Applications to Guidance", 1968; Bar-Shalom, Li,
Kirubarajan, "Estimation with Applications to Tracking and Navigation", 2001, Sec. 5.2.3).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "KalmanUpdate",
    "innovation_covariance",
    "kalman_predict",
    "kalman_update",
    "nees",
    "normalised_innovation_squared",
]


class KalmanUpdate(NamedTuple):
    """Result of :func:`kalman_update`; unpacks as ``x, P, innovation, S``."""

    x: np.ndarray  # (n, d) updated means
    P: np.ndarray  # (n, d, d) updated covariances
    innovation: np.ndarray  # (n, m) z - H x^-; NaN rows where no update was made
    S: np.ndarray  # (n, m, m) H P^- H^T + R; NaN where no update was made


def kalman_predict(
    x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Extrapolate states and covariances one step (eq. 8).

    ``x^- = F x^+``, ``P^- = F P^+ F^T + Q``.

    Args:
        x: (n, d) state means.
        P: (n, d, d) state covariances.
        F: (d, d) or (n, d, d) transition matrices (eq. 2).
        Q: (d, d) or (n, d, d) process noise covariances (eq. 3).

    Returns:
        ``(x, P)``, shapes (n, d) and (n, d, d); ``P`` exactly symmetric.
    """
    x, P = _check_state(x, P)
    n, d = x.shape
    F = _check_matrix_stack("F", F, n, (d, d))
    Q = _check_matrix_stack("Q", Q, n, (d, d))
    if F.ndim == 2:
        # One GEMM each over the whole stack: P F^T row-stacked; its transpose is F P (P symmetric),
        # and (F P) F^T is a second GEMM.
        x_pred = x @ F.T
        PFt = (P.reshape(n * d, d) @ F.T).reshape(n, d, d)
        P_pred = (np.swapaxes(PFt, -1, -2).reshape(n * d, d) @ F.T).reshape(n, d, d)
    else:
        x_pred = np.matmul(F, x[:, :, None])[:, :, 0]
        PFt = P @ np.swapaxes(F, -1, -2)
        P_pred = F @ PFt
    P_pred += Q
    return x_pred, _symmetrise(P_pred, out=PFt)


def innovation_covariance(P: np.ndarray, R: np.ndarray, H: np.ndarray) -> np.ndarray:
    """``S = H P H^T + R`` (the bracket of eq. 9's gain), shape (n, m, m).

    Args:
        P: (n, d, d) predicted covariances.
        R: (n, m, m) or (m, m) measurement covariances.
        H: (m, d) measurement matrix (eq. 4).
    """
    P = _check_covariance_stack("P", P)
    n, d = P.shape[0], P.shape[1]
    H = _check_H(H, d)
    R = _check_matrix_stack("R", R, n, (H.shape[0], H.shape[0]))
    return _symmetrise(H @ P @ H.T + R)


def kalman_update(
    x: np.ndarray,
    P: np.ndarray,
    z: np.ndarray,
    R: np.ndarray,
    H: np.ndarray,
    mask: np.ndarray | None = None,
) -> KalmanUpdate:
    """Correct states and covariances with one measurement per track (eq. 9, Joseph form).

    ``K = P H^T S^-1`` with ``S = H P H^T + R``; ``x^+ = x^- + K (z - H x^-)``;
    ``P^+ = (I - K H) P^- (I - K H)^T + K R K^T`` (symmetrised).

    Args:
        x: (n, d) predicted means.
        P: (n, d, d) predicted covariances.
        z: (n, m) measurements; rows not selected by ``mask`` are ignored (may be NaN).
        R: (n, m, m) or (m, m) measurement covariances (eq. 6); unselected rows ignored.
        H: (m, d) measurement matrix (eq. 4).
        mask: optional (n,) booleans, True where the track has a measurement this scan.
            Tracks with False keep their ``x`` and ``P``; their innovation and ``S`` are NaN.

    Returns:
        :class:`KalmanUpdate` ``(x, P, innovation, S)`` of shapes (n, d), (n, d, d), (n, m),
        (n, m, m).

    Raises:
        ValueError: a shape is wrong, a selected input is not finite, or a selected ``S``
            is not positive definite (names the argument and the first offending track).
    """
    x, P = _check_state(x, P)
    n, d = x.shape
    H = _check_H(H, d)
    m = H.shape[0]
    z = np.asarray(z, dtype=float)
    if z.shape != (n, m):
        raise ValueError(f"z has shape {z.shape}: expected (n, m) = ({n}, {m})")
    R = _check_matrix_stack("R", R, n, (m, m), check_finite=False)
    if mask is None:
        _require_finite("z", z)
        _require_finite("R", R)
        return _update_all(x, P, z, R, H)
    mask = np.asarray(mask)
    if mask.shape != (n,) or mask.dtype != bool:
        raise ValueError(f"mask has shape {mask.shape} and dtype {mask.dtype}: expected ({n},) booleans")
    idx = np.flatnonzero(mask)
    R_sel = R if R.ndim == 2 else R[idx]
    _require_finite("z", z[idx], idx)
    _require_finite("R", R_sel, idx if R.ndim == 3 else None)
    sub = _update_all(x[idx], P[idx], z[idx], R_sel, H, idx)
    x_out, P_out = x.copy(), P.copy()
    x_out[idx], P_out[idx] = sub.x, sub.P
    innovation = np.full((n, m), np.nan)
    S = np.full((n, m, m), np.nan)
    innovation[idx], S[idx] = sub.innovation, sub.S
    return KalmanUpdate(x_out, P_out, innovation, S)


def normalised_innovation_squared(innovation: np.ndarray, S: np.ndarray) -> np.ndarray:
    """NIS ``nu^T S^-1 nu`` per track; chi-square with m degrees of freedom when consistent.

    Args:
        innovation: (..., m) innovations ``z - H x^-``.
        S: (..., m, m) their covariances (leading dimensions broadcast against innovation's).

    Returns:
        (...) the squared Mahalanobis distances.
    """
    return _mahalanobis_squared("innovation", innovation, "S", S)


def nees(x: np.ndarray, P: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared ``(x - truth)^T P^-1 (x - truth)`` per track.

    Chi-square with d degrees of freedom for a consistent filter (Bar-Shalom et al. 2001,
    Sec. 5.4.2).

    Args:
        x: (..., d) estimates. P: (..., d, d) their covariances. truth: (..., d) true states.

    Returns:
        (...) the NEES values.
    """
    x = np.asarray(x, dtype=float)
    truth = np.asarray(truth, dtype=float)
    if truth.shape != x.shape:
        raise ValueError(f"truth has shape {truth.shape}: expected the shape of x, {x.shape}")
    return _mahalanobis_squared("x - truth", x - truth, "P", P)


# ----------------------------------------------------------------------------- internals


def _update_all(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, H: np.ndarray, idx: np.ndarray | None = None
) -> KalmanUpdate:
    n, d = x.shape
    m = H.shape[0]
    # P H^T by one GEMM over the stack; its transpose is H P (P symmetric).
    HP = np.ascontiguousarray(np.swapaxes((P.reshape(n * d, d) @ H.T).reshape(n, d, m), -1, -2))  # (n, m, d)
    S = _symmetrise((HP.reshape(n * m, d) @ H.T).reshape(n, m, m) + R)  # (n, m, m)
    L = _cholesky("S = H P H^T + R", S, idx)
    innovation = z - x @ H.T  # (n, m)
    Kt = _cho_solve(L, HP)  # K^T = S^-1 H P, (n, m, d)
    K = np.swapaxes(Kt, -1, -2)  # (n, d, m)
    x_new = x + np.matmul(K, innovation[:, :, None])[:, :, 0]
    # Joseph form (I - K H) P (I - K H)^T + K R K^T, grouped into rank-m products (m = 2 here):
    # A P = P - K (H P);  (A P) A^T = A P - (A P H^T) K^T;  so P+ = A P + (K R - A P H^T) K^T.
    AP = K @ HP
    np.subtract(P, AP, out=AP)
    M = K @ R
    M -= (AP.reshape(n * d, d) @ H.T).reshape(n, d, m)
    P_new = M @ Kt
    P_new += AP
    return KalmanUpdate(x_new, _symmetrise(P_new, out=AP), innovation, S)


def _symmetrise(A: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``(A + A^T) / 2`` over the last two axes; ``out`` (not ``A``) may receive the result."""
    out = np.add(A, np.swapaxes(A, -1, -2), out=out)
    out *= 0.5
    return out


def _cholesky(name: str, S: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
    """Lower Cholesky factor of a stack (..., m, m), entry by entry, vectorised over the stack.

    Raises ValueError naming ``name`` and the first track whose matrix is not positive definite.
    """
    m = S.shape[-1]
    L = np.zeros(S.shape)
    bad = np.zeros(S.shape[:-2], dtype=bool)
    for j in range(m):
        pivot = S[..., j, j].copy()
        for k in range(j):
            pivot -= L[..., j, k] ** 2
        ok = pivot > 0.0  # False for NaN too
        bad |= ~ok
        root = np.sqrt(np.where(ok, pivot, 1.0))
        L[..., j, j] = root
        for i in range(j + 1, m):
            below = S[..., i, j].copy()
            for k in range(j):
                below -= L[..., i, k] * L[..., j, k]
            L[..., i, j] = below / root
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        track = first if idx is None or not first else (int(idx[first[0]]),) + first[1:]
        where = f" for track {track[0] if len(track) == 1 else track}" if track else ""
        raise ValueError(f"{name} is not positive definite{where}: {S[first].tolist()}")
    return L


def _forward(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve ``L Y = B`` for lower-triangular L (..., m, m), B (..., m, k), row by row."""
    m = L.shape[-1]
    Y = np.empty(np.broadcast_shapes(L.shape[:-2], B.shape[:-2]) + B.shape[-2:])
    for i in range(m):
        acc = B[..., i, :].copy()
        for j in range(i):
            acc -= L[..., i, j, None] * Y[..., j, :]
        Y[..., i, :] = acc / L[..., i, i, None]
    return Y


def _backward_transposed(L: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Solve ``L^T X = Y`` for lower-triangular L (..., m, m), Y (..., m, k)."""
    m = L.shape[-1]
    X = np.empty_like(Y)
    for i in range(m - 1, -1, -1):
        acc = Y[..., i, :].copy()
        for j in range(i + 1, m):
            acc -= L[..., j, i, None] * X[..., j, :]
        X[..., i, :] = acc / L[..., i, i, None]
    return X


def _cho_solve(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve ``(L L^T) X = B`` by forward then back substitution."""
    return _backward_transposed(L, _forward(L, B))


def _mahalanobis_squared(vec_name: str, v: np.ndarray, cov_name: str, C: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    C = np.asarray(C, dtype=float)
    if v.ndim < 1 or C.ndim < 2 or C.shape[-2:] != (v.shape[-1], v.shape[-1]):
        raise ValueError(
            f"{cov_name} has shape {C.shape}: expected (..., m, m) with m = {v.shape[-1:]} from "
            f"{vec_name} of shape {v.shape}"
        )
    try:
        np.broadcast_shapes(v.shape[:-1], C.shape[:-2])
    except ValueError:
        raise ValueError(
            f"{vec_name} of shape {v.shape} and {cov_name} of shape {C.shape} have leading dimensions that "
            "do not broadcast"
        ) from None
    _require_finite(vec_name, v)
    _require_finite(cov_name, C)
    L = _cholesky(cov_name, C)
    w = _forward(L, v[..., None])[..., 0]
    return np.sum(w * w, axis=-1)


def _check_state(x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"x has shape {x.shape}: expected (n, d), one state vector a row")
    n, d = x.shape
    P = np.asarray(P, dtype=float)
    if P.shape != (n, d, d):
        raise ValueError(f"P has shape {P.shape}: expected (n, d, d) = ({n}, {d}, {d}) to match x")
    _require_finite("x", x)
    _require_finite("P", P)
    return x, P


def _check_covariance_stack(name: str, P: np.ndarray) -> np.ndarray:
    P = np.asarray(P, dtype=float)
    if P.ndim != 3 or P.shape[1] != P.shape[2]:
        raise ValueError(f"{name} has shape {P.shape}: expected (n, d, d)")
    _require_finite(name, P)
    return P


def _check_H(H: np.ndarray, d: int) -> np.ndarray:
    H = np.asarray(H, dtype=float)
    if H.ndim != 2 or H.shape[1] != d:
        raise ValueError(f"H has shape {H.shape}: expected (m, d) with d = {d}")
    _require_finite("H", H)
    return H


def _check_matrix_stack(
    name: str, A: np.ndarray, n: int, shape: tuple[int, int], check_finite: bool = True
) -> np.ndarray:
    A = np.asarray(A, dtype=float)
    if A.shape != shape and A.shape != (n,) + shape:
        raise ValueError(f"{name} has shape {A.shape}: expected {shape} or {(n,) + shape}")
    if check_finite:
        _require_finite(name, A)
    return A


def _require_finite(name: str, A: np.ndarray, idx: np.ndarray | None = None) -> None:
    if A.size and not np.isfinite(A).all():
        where = np.argwhere(~np.isfinite(A))[0]
        if idx is not None and where.size:
            where = where.copy()
            where[0] = idx[where[0]]
        raise ValueError(f"{name} holds a non-finite value at index {tuple(int(i) for i in where)}")
