"""Optimal smoothing of forward Kalman estimates (paper Section 3.1, eq. 14-23; ERRATA point 8).

Three smoothers over the arrays a forward filter (paper eq. 8-9) leaves behind:

* :func:`rts_smooth` -- Rauch-Tung-Striebel fixed-interval smoother (no Q^-1 needed).
* :func:`two_filter_smooth` -- the paper's two-filter form: a backward information filter
  (eq. 14-20, :func:`backward_information_filter`) combined with the forward estimates (eq. 21-23).
* :func:`fixed_lag_smooth` -- the estimate of x_k given the measurements up to k + L, for every k;
  and its streaming form for the live ground link: :func:`fixed_lag_start`,
  :func:`fixed_lag_step`, :func:`fixed_lag_window`, :func:`fixed_lag_flush` (state in, state out).

For this linear-Gaussian model the two fixed-interval forms give the same estimates (the tests
check it); RTS is the one to use, the two-filter form is the paper's and the cross-check.

Conventions (all functions)
---------------------------
* ``K`` time steps, state dimension ``d`` (6 for ``[x, vx, ax, y, vy, ay]``), measurement
  dimension ``m``. Track arrays are one track ``x_f (K, d)``, ``P_f (K, d, d)`` or a batch of
  ``n`` tracks of equal length ``x_f (n, K, d)``, ``P_f (n, K, d, d)``.
* ``x_f[k]``, ``P_f[k]`` are the forward filter's *updated* estimate at step k (eq. 9's
  ``X(k)+``, ``P(k)+``; simply the prediction where step k had no measurement).
* ``F`` and ``Q`` index like paper eq. 8's ``F(k)``, ``Q(k)``: ``F[k]``, ``Q[k]`` take step k-1
  to step k, so ``F[0]``, ``Q[0]`` are never used (the same convention as filterpy's
  ``KalmanFilter.batch_filter`` / ``KalmanFilter.rts_smoother``; note that filterpy's
  module-level ``rts_smoother`` uses the other one, ``Fs[k]`` from k to k+1). Each may be one
  matrix ``(d, d)`` for every step, per step ``(K, d, d)``, or per track and step
  ``(n, K, d, d)``.
* Vectorisation: every step-wise product, gain and solve that does not depend on the recursion
  is computed for all steps (and all tracks) at once; the backward recursions loop over time in
  Python with each iteration vectorised over the ``n`` tracks. :func:`fixed_lag_smooth` loops
  ``L`` times, each pass vectorised over all K outputs and the tracks.

References: H. E. Rauch, F. Tung, C. T. Striebel, "Maximum likelihood estimates of linear dynamic
systems", AIAA J. 3(8), 1965. D. C. Fraser, J. E. Potter, "The optimum linear smoother as a
combination of two optimum linear filters", IEEE Trans. AC-14(4), 1969. A. Gelb (ed.), Applied
Optimal Estimation, MIT Press 1974, Section 5.2 (the discrete form the paper reproduces).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

BackwardGain = Literal["push_through", "eq18"]

__all__ = [
    "BackwardGain",
    "FixedLagEstimate",
    "FixedLagState",
    "backward_information_filter",
    "fixed_lag_flush",
    "fixed_lag_smooth",
    "fixed_lag_start",
    "fixed_lag_step",
    "fixed_lag_window",
    "rts_smooth",
    "two_filter_smooth",
]


# ----------------------------------------------------------------------------------------------
# Small array helpers


def _mv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Batched matrix-vector product: (..., a, b) @ (..., b) -> (..., a)."""
    return (A @ x[..., None])[..., 0]


def _sym(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def _tr(A: np.ndarray) -> np.ndarray:
    return np.swapaxes(A, -1, -2)


def _finite(name: str, a: np.ndarray) -> None:
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"{name}: holds a non-finite value at index {tuple(int(i) for i in bad)}")


def _track_arrays(x_f: np.ndarray, P_f: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """Validate ``x_f (K, d) | (n, K, d)`` and ``P_f (K, d, d) | (n, K, d, d)``; returns batch shape."""
    x_f = np.asarray(x_f, dtype=float)
    P_f = np.asarray(P_f, dtype=float)
    if x_f.ndim not in (2, 3):
        raise ValueError(f"x_f has shape {x_f.shape}: expected (K, d) or (n, K, d)")
    if x_f.shape[-2] < 1 or x_f.shape[-1] < 1:
        raise ValueError(f"x_f has shape {x_f.shape}: needs at least one step and one state")
    d = x_f.shape[-1]
    want = x_f.shape + (d,)
    if P_f.shape != want:
        raise ValueError(f"P_f has shape {P_f.shape}: expected {want} to match x_f {x_f.shape}")
    _finite("x_f", x_f)
    _finite("P_f", P_f)
    return x_f, P_f, x_f.shape[:-2]


def _per_step(name: str, M, batch: tuple[int, ...], K: int, rows: int, cols: int) -> np.ndarray:
    """Broadcast a model matrix given as (r, c), (K, r, c) or (n, K, r, c) to batch + (K, r, c)."""
    M = np.asarray(M, dtype=float)
    full = batch + (K, rows, cols)
    allowed = [(rows, cols), (K, rows, cols)] + ([full] if batch else [])
    if M.shape not in allowed:
        raise ValueError(
            f"{name} has shape {M.shape}: expected one of {allowed} "
            f"(one matrix, per step k = 0..K-1, or per track and step)"
        )
    _finite(name, M)
    return np.broadcast_to(M, full) if M.shape != full else M


def _predictions(
    x_f: np.ndarray, P_f: np.ndarray, F: np.ndarray, Q: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predictions and RTS gains between consecutive steps (eq. 8; RTS 1965), all steps at once.

    Returns ``x_p (..., K-1, d)``, ``P_p (..., K-1, d, d)`` (the predictions of steps 1..K-1 from
    steps 0..K-2) and the gains ``G (..., K-1, d, d)``, ``G[k] = P_f[k] F[k+1]^T P_p[k+1]^-1``
    computed by a solve (P_p is symmetric: ``G^T = solve(P_p, F P_f)``).
    """
    F1, Q1 = F[..., 1:, :, :], Q[..., 1:, :, :]
    x_p = _mv(F1, x_f[..., :-1, :])
    FP = F1 @ P_f[..., :-1, :, :]
    P_p = _sym(FP @ _tr(F1) + Q1)
    try:
        G = _tr(np.linalg.solve(P_p, FP))
    except np.linalg.LinAlgError as exc:
        raise ValueError(
            "P_f, F, Q: a predicted covariance F P_f F^T + Q is singular; the RTS gain needs it invertible"
        ) from exc
    return x_p, P_p, G


def _rts_backward(
    x_f: np.ndarray,
    P_f: np.ndarray,
    x_p: np.ndarray,
    P_p: np.ndarray,
    G: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The RTS backward recursion over the last axis of time, from the final step down."""
    K = x_f.shape[-2]
    x_s = x_f.copy()
    P_s = P_f.copy()
    for k in range(K - 2, -1, -1):
        Gk = G[..., k, :, :]
        x_s[..., k, :] = x_f[..., k, :] + _mv(Gk, x_s[..., k + 1, :] - x_p[..., k, :])
        P_s[..., k, :, :] = _sym(
            P_f[..., k, :, :] + Gk @ (P_s[..., k + 1, :, :] - P_p[..., k, :, :]) @ _tr(Gk)
        )
    return x_s, P_s


# ----------------------------------------------------------------------------------------------
# Rauch-Tung-Striebel


def rts_smooth(x_f, P_f, F, Q) -> tuple[np.ndarray, np.ndarray]:
    """Rauch-Tung-Striebel fixed-interval smoother (Rauch, Tung, Striebel 1965; ERRATA point 8).

    With ``x_p[k+1] = F[k+1] x_f[k]``, ``P_p[k+1] = F[k+1] P_f[k] F[k+1]^T + Q[k+1]`` (eq. 8) and
    ``G[k] = P_f[k] F[k+1]^T P_p[k+1]^-1``, from ``x_s[K-1] = x_f[K-1]`` down::

        x_s[k] = x_f[k] + G[k] (x_s[k+1] - x_p[k+1])
        P_s[k] = P_f[k] + G[k] (P_s[k+1] - P_p[k+1]) G[k]^T

    Args:
        x_f: filtered means, (K, d) or (n, K, d).
        P_f: filtered covariances, (K, d, d) or (n, K, d, d).
        F: transitions, (d, d), (K, d, d) or (n, K, d, d); F[k] takes step k-1 to k.
        Q: process noise, same shapes as F; Q[k] is that of the step k-1 to k.

    Returns:
        ``(x_s, P_s)`` with the shapes of ``x_f`` and ``P_f``: the estimates given all K steps.
    """
    x_f, P_f, batch = _track_arrays(x_f, P_f)
    K, d = x_f.shape[-2:]
    F = _per_step("F", F, batch, K, d, d)
    Q = _per_step("Q", Q, batch, K, d, d)
    if K == 1:
        return x_f.copy(), P_f.copy()
    x_p, P_p, G = _predictions(x_f, P_f, F, Q)
    return _rts_backward(x_f, P_f, x_p, P_p, G)


# ----------------------------------------------------------------------------------------------
# The paper's two-filter form


def _measurements(z, H, R, batch: tuple[int, ...], K: int, d: int) -> tuple[np.ndarray, np.ndarray]:
    """The information each measurement adds: ``H^T R^-1 z`` (..., K, d) and ``H^T R^-1 H`` (..., K, d, d).

    A row of z that is all NaN is a step without a measurement (adds nothing).
    """
    z = np.asarray(z, dtype=float)
    H = np.asarray(H, dtype=float)
    if H.ndim != 2 or H.shape[1] != d:
        raise ValueError(f"H has shape {H.shape}: expected (m, {d})")
    _finite("H", H)
    m = H.shape[0]
    if z.shape != batch + (K, m):
        raise ValueError(f"z has shape {z.shape}: expected {batch + (K, m)} (one row of m values a step)")
    missing = np.isnan(z).all(axis=-1)
    partial = np.isnan(z).any(axis=-1) & ~missing
    if partial.any():
        where = tuple(int(i) for i in np.argwhere(partial)[0])
        raise ValueError(f"z: row {where} is partly NaN; a missing measurement is a row of all NaN")
    if np.isinf(z).any():
        raise ValueError("z: holds an infinite value")
    R = _per_step("R", R, batch, K, m, m)
    z0 = np.where(missing[..., None], 0.0, z)
    try:
        RiH = np.linalg.solve(R, np.broadcast_to(H, R.shape[:-2] + H.shape))
        Riz = np.linalg.solve(R, z0[..., None])[..., 0]
    except np.linalg.LinAlgError as exc:
        raise ValueError("R: a measurement covariance is singular") from exc
    w = _mv(np.broadcast_to(H.T, R.shape[:-2] + H.T.shape), Riz)
    W = _sym(H.T @ RiH)
    w = np.where(missing[..., None], 0.0, w)
    W = np.where(missing[..., None, None], 0.0, W)
    return w, W


def _scaled_q_inverse(Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Q = D C D with D = diag(sqrt(diag Q)); returns ``(D_diag (..., d), C^-1 (..., d, d))``.

    The Singer Q has a condition number ~1e4 at T = 0.5, alpha = 0.6 (~7e6 at T = 0.1,
    alpha = 0.1), its correlation matrix C only ~2e2-3e2: C is inverted, never Q.
    """
    dq = np.diagonal(Q, axis1=-2, axis2=-1)
    if np.any(dq <= 0.0):
        raise ValueError(
            "Q: eq. 18 (backward_gain='eq18') needs Q^-1, and a process noise has a zero or negative "
            "diagonal entry; use backward_gain='push_through', which needs no Q^-1"
        )
    D = np.sqrt(dq)
    C = Q / (D[..., :, None] * D[..., None, :])
    try:
        np.linalg.cholesky(C)
        Ci = np.linalg.solve(C, np.broadcast_to(np.eye(Q.shape[-1]), C.shape))
    except np.linalg.LinAlgError as exc:
        raise ValueError(
            "Q: eq. 18 (backward_gain='eq18') needs Q^-1 and a process noise is not positive definite; "
            "use backward_gain='push_through', which needs no Q^-1"
        ) from exc
    return D, _sym(Ci)


def backward_information_filter(
    z, H, R, F, Q, *, backward_gain: BackwardGain = "push_through"
) -> tuple[np.ndarray, np.ndarray]:
    """The backward filter in information form (paper eq. 14-20), from ``y_N(-) = 0, S_N(-) = 0``.

    Measurement update (eq. 16-17), then time update from step k to k-1 (eq. 18-20)::

        y_k(+) = y_k(-) + H^T R_k^-1 z_k          S_k(+) = S_k(-) + H^T R_k^-1 H
        K_k^b = S_k(+) (S_k(+) + Q_k^-1)^-1                                   (eq. 18)
        S_{k-1}(-) = F_k^T (I - K_k^b) S_k(+) F_k                             (eq. 19)
        y_{k-1}(-) = F_k^T (I - K_k^b) y_k(+)                                 (eq. 20)

    ``S = P_b^-1`` and ``y = S x_b`` (eq. 14-15) are the information matrix and vector of the
    estimate from the measurements *after* step k; a z row of all NaN adds no information.

    Q^-1 (ERRATA point 8). ``backward_gain="push_through"`` (default) never forms Q^-1: from
    ``(S + Q^-1)^-1 = (I + Q S)^-1 Q`` and the push-through identity,
    ``I - K^b = I - S (I + Q S)^-1 Q = (I + S Q)^-1``, exactly, so eq. 19-20 become
    ``S_{k-1}(-) = F^T solve(I + S Q, S) F``, ``y_{k-1}(-) = F^T solve(I + S Q, y)``. The
    eigenvalues of S Q are those of the PSD ``Q^1/2 S Q^1/2``, so ``I + S Q`` has all eigenvalues
    >= 1 and is always invertible, also for a singular Q (deterministic dynamics) and at S = 0.
    ``backward_gain="eq18"`` computes eq. 18 literally, in the scaled basis Q = D C D (D the
    standard deviations, C the correlation matrix, which is inverted instead of Q):
    ``K^b = S D (D S D + C^-1)^-1 D``; it needs a positive definite Q.

    Args:
        z: measurements, (K, m) or (n, K, m); a row of all NaN = no measurement at that step.
        H: measurement matrix, (m, d).
        R: measurement covariance, (m, m), (K, m, m) or (n, K, m, m) (finite even at missing steps).
        F, Q: as in :func:`rts_smooth`, (d, d), (K, d, d) or (n, K, d, d); F[k] takes step k-1 to k.
        backward_gain: ``"push_through"`` or ``"eq18"``.

    Returns:
        ``(y_minus, S_minus)``: ``y_k(-)`` (K, d) | (n, K, d) and ``S_k(-)`` (K, d, d) | (n, K, d, d),
        the information from the measurements at steps k+1..K-1 (so ``S_{K-1}(-) = 0``).
    """
    z = np.asarray(z, dtype=float)
    H = np.asarray(H, dtype=float)
    if z.ndim not in (2, 3):
        raise ValueError(f"z has shape {z.shape}: expected (K, m) or (n, K, m)")
    if H.ndim != 2:
        raise ValueError(f"H has shape {H.shape}: expected (m, d)")
    batch, K, d = z.shape[:-2], z.shape[-2], H.shape[1]
    if K < 1:
        raise ValueError(f"z has shape {z.shape}: needs at least one step")
    F = _per_step("F", F, batch, K, d, d)
    Q = _per_step("Q", Q, batch, K, d, d)
    w, W = _measurements(z, H, R, batch, K, d)
    return _backward_information(w, W, F, Q, backward_gain)


def _backward_information(
    w: np.ndarray, W: np.ndarray, F: np.ndarray, Q: np.ndarray, backward_gain: str
) -> tuple[np.ndarray, np.ndarray]:
    if backward_gain not in ("push_through", "eq18"):
        raise ValueError(f"backward_gain={backward_gain!r}: expected 'push_through' or 'eq18'")
    K, d = w.shape[-2:]
    eye = np.eye(d)
    if backward_gain == "eq18" and K > 1:
        Dq, Ci = _scaled_q_inverse(Q[..., 1:, :, :])  # Q[0] is never used
    y_m = np.zeros_like(w)
    S_m = np.zeros_like(W)
    y = np.zeros(w.shape[:-2] + (d,))
    S = np.zeros(W.shape[:-3] + (d, d))
    for k in range(K - 1, -1, -1):
        y_m[..., k, :] = y
        S_m[..., k, :, :] = S
        if k == 0:
            break
        y_p = y + w[..., k, :]  # eq. 16
        S_p = S + W[..., k, :, :]  # eq. 17
        Fk = F[..., k, :, :]
        if backward_gain == "push_through":
            A = eye + S_p @ Q[..., k, :, :]  # (I + S Q) = (I - K^b)^-1
            rhs = np.concatenate([S_p, y_p[..., None]], axis=-1)
            sol = np.linalg.solve(A, rhs)
            MS, My = sol[..., :d], sol[..., d]
        else:
            D = Dq[..., k - 1, :]
            DSD = D[..., :, None] * S_p * D[..., None, :]
            Kb = (S_p * D[..., None, :]) @ np.linalg.solve(DSD + Ci[..., k - 1, :, :], eye * D[..., None, :])
            IK = eye - Kb  # eq. 18: K^b = S (S + Q^-1)^-1 = S D (D S D + C^-1)^-1 D
            MS, My = IK @ S_p, _mv(IK, y_p)
        S = _sym(_tr(Fk) @ MS @ Fk)  # eq. 19
        y = _mv(_tr(Fk), My)  # eq. 20
    return y_m, S_m


def two_filter_smooth(
    x_f, P_f, z, H, R, F, Q, *, backward_gain: BackwardGain = "push_through"
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's optimal fixed-interval smoother, forward filter + backward filter (eq. 14-23).

    The backward information filter (:func:`backward_information_filter`, eq. 14-20) gives
    ``y_k(-)``, ``S_k(-)`` from the measurements after step k; they are combined with the forward
    ``x_f[k] = x_k^f(+)``, ``P_f[k] = P_k^f(+)`` (which hold z_k, so the backward side must not)::

        K_k = P_k^f(+) S_k(-) [I + P_k^f(+) S_k(-)]^-1                        (eq. 21)
        P_k = (I - K_k) P_k^f(+)                                              (eq. 22)
        x_k = (I - K_k) x_k^f(+) + P_k y_k(-)                                 (eq. 23)

    Eq. 21 as printed, ``P(S(I + P(S))^-1`` with two unclosed parentheses, reads as above: the
    smoothed estimate is the information-form fusion of two independent estimates,
    ``P_k = (P_f^-1 + S(-))^-1`` and ``x_k = P_k (P_f^-1 x_f + y(-))``; the matrix inversion lemma
    turns the first into ``P_f - P_f S (I + P_f S)^-1 P_f = (I - K_k) P_f`` with K_k as above
    (no P_f^-1 needed), and then ``P_k P_f^-1 = I - K_k`` gives eq. 23. K_k is computed by a
    solve, ``K_k^T = solve((I + P_f S)^T, (P_f S)^T)``, for all steps at once.

    Args:
        x_f, P_f: the forward filter's updated estimates, (K, d) | (n, K, d) and (K, d, d) | (n, K, d, d);
            they must come from a filter run with the same z, H, R, F, Q (and the same missing steps).
        z, H, R, F, Q, backward_gain: as in :func:`backward_information_filter`.

    Returns:
        ``(x_s, P_s)`` with the shapes of ``x_f`` and ``P_f``.
    """
    x_f, P_f, batch = _track_arrays(x_f, P_f)
    K, d = x_f.shape[-2:]
    F = _per_step("F", F, batch, K, d, d)
    Q = _per_step("Q", Q, batch, K, d, d)
    w, W = _measurements(z, H, R, batch, K, d)
    y_m, S_m = _backward_information(w, W, F, Q, backward_gain)
    PS = P_f @ S_m
    Kk = _tr(np.linalg.solve(_tr(np.eye(d) + PS), _tr(PS)))  # eq. 21
    IK = np.eye(d) - Kk
    P_s = _sym(IK @ P_f)  # eq. 22
    x_s = _mv(IK, x_f) + _mv(P_s, y_m)  # eq. 23
    return x_s, P_s


# ----------------------------------------------------------------------------------------------
# Fixed lag, batch


def fixed_lag_smooth(x_f, P_f, F, Q, lag: int) -> tuple[np.ndarray, np.ndarray]:
    """Fixed-lag smoother: for every k, the estimate of x_k given the measurements up to k + lag.

    Exactly RTS (:func:`rts_smooth`) run on the filtered estimates ``k .. min(k + lag, K-1)``,
    i.e. the fixed-interval smoother of the data truncated at ``k + lag``: the RTS backward pass
    from step j down to k uses only the filtered estimates k..j. The last ``lag`` outputs have
    fewer than ``lag`` steps after them and are smoothed with what there is; a ``lag >= K-1``
    gives :func:`rts_smooth`, ``lag = 0`` the filtered estimates.

    Cost: the predictions and gains of all steps once, then ``min(lag, K-1)`` backward passes,
    each vectorised over every output step (and track).

    Args:
        x_f, P_f, F, Q: as in :func:`rts_smooth`.
        lag: L >= 0, in samples.

    Returns:
        ``(x_l, P_l)`` with the shapes of ``x_f`` and ``P_f``.
    """
    lag = _check_lag(lag)
    x_f, P_f, batch = _track_arrays(x_f, P_f)
    K, d = x_f.shape[-2:]
    F = _per_step("F", F, batch, K, d, d)
    Q = _per_step("Q", Q, batch, K, d, d)
    if K == 1 or lag == 0:
        return x_f.copy(), P_f.copy()
    x_p, P_p, G = _predictions(x_f, P_f, F, Q)
    # Start each output k at the filtered estimate of j = min(k + lag, K - 1) ...
    j = np.minimum(np.arange(K) + lag, K - 1)
    x_l = x_f[..., j, :].copy()
    P_l = P_f[..., j, :, :].copy()
    # ... then pass l steps back: at pass l, output k (k + l <= K - 2) moves from step k+l+1 to k+l.
    # Outputs whose window is cut by the end of the data join the pass that reaches them.
    for offset in range(min(lag, K - 1) - 1, -1, -1):
        n_out = K - 1 - offset
        idx = slice(offset, offset + n_out)
        Gi = G[..., idx, :, :]
        x_l[..., :n_out, :] = x_f[..., idx, :] + _mv(Gi, x_l[..., :n_out, :] - x_p[..., idx, :])
        P_l[..., :n_out, :, :] = _sym(
            P_f[..., idx, :, :] + Gi @ (P_l[..., :n_out, :, :] - P_p[..., idx, :, :]) @ _tr(Gi)
        )
    return x_l, P_l


def _check_lag(lag) -> int:
    if isinstance(lag, bool) or not isinstance(lag, (int, np.integer)) or lag < 0:
        raise ValueError(f"lag={lag!r}: must be an integer >= 0 (samples)")
    return int(lag)


# ----------------------------------------------------------------------------------------------
# Fixed lag, streaming (pure: state in, state out)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class FixedLagEstimate:
    """One fixed-lag output: the estimate of the step at ``t_s`` given the data ``lag`` steps on.

    ``x`` (d,), ``P`` (d, d); ``t_s`` is the caller's timestamp of that step (seconds, carried, not used).
    """

    t_s: float
    x: np.ndarray
    P: np.ndarray


@dataclass(frozen=True)
class FixedLagState:
    """The window of a streaming fixed-lag smoother of one track (read-only arrays, never mutated).

    Holds the last ``j <= lag`` filtered estimates not yet emitted: ``t_s (j,)``, ``x_f (j, d)``,
    ``P_f (j, d, d)``, and between consecutive ones the predictions ``x_p (j-1, d)``,
    ``P_p (j-1, d, d)`` and RTS gains ``G (j-1, d, d)``. ``count`` is the number of estimates
    stepped in so far and ``last_t_s`` the newest one's timestamp (None before the first).
    """

    lag: int
    dim: int
    count: int
    t_s: np.ndarray
    x_f: np.ndarray
    P_f: np.ndarray
    x_p: np.ndarray
    P_p: np.ndarray
    G: np.ndarray
    last_t_s: float | None


def fixed_lag_start(lag: int, dim: int = 6) -> FixedLagState:
    """An empty streaming fixed-lag smoother of lag ``lag`` samples for states of dimension ``dim``."""
    lag = _check_lag(lag)
    if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
        raise ValueError(f"dim={dim!r}: must be an integer >= 1")
    d = int(dim)
    return FixedLagState(
        lag=lag,
        dim=d,
        count=0,
        t_s=_frozen(np.zeros(0)),
        x_f=_frozen(np.zeros((0, d))),
        P_f=_frozen(np.zeros((0, d, d))),
        x_p=_frozen(np.zeros((0, d))),
        P_p=_frozen(np.zeros((0, d, d))),
        G=_frozen(np.zeros((0, d, d))),
        last_t_s=None,
    )


def _window_rts(x_f, P_f, x_p, P_p, G) -> tuple[np.ndarray, np.ndarray]:
    if x_f.shape[0] <= 1:
        return np.array(x_f), np.array(P_f)
    return _rts_backward(np.array(x_f), np.array(P_f), x_p, P_p, G)


def fixed_lag_step(
    state: FixedLagState, t_s: float, x_f, P_f, F=None, Q=None
) -> tuple[FixedLagState, FixedLagEstimate | None]:
    """Step one new filtered estimate into a streaming fixed-lag smoother (one track).

    Once ``count > lag``, returns the estimate of the step ``lag`` samples behind the new one,
    given the data up to the new one; before that, ``None``. The outputs of a whole track,
    followed by :func:`fixed_lag_flush`, equal :func:`fixed_lag_smooth` of the same arrays.
    Cost per step: one d x d solve for the new gain and ``lag`` RTS steps.

    Args:
        state: from :func:`fixed_lag_start` or the previous call.
        t_s: the new estimate's timestamp (s); must increase. Carried to the output, not used.
        x_f: the new filtered mean, (d,).
        P_f: its covariance, (d, d).
        F: (d, d), the transition from the previous estimate to this one (ignored, may be None,
            on the first call and when lag = 0).
        Q: (d, d), the process noise of that transition (likewise).

    Returns:
        ``(new_state, estimate_or_None)``.
    """
    d = state.dim
    x_new = np.asarray(x_f, dtype=float)
    P_new = np.asarray(P_f, dtype=float)
    if x_new.shape != (d,):
        raise ValueError(f"x_f has shape {x_new.shape}: expected ({d},)")
    if P_new.shape != (d, d):
        raise ValueError(f"P_f has shape {P_new.shape}: expected ({d}, {d})")
    _finite("x_f", x_new)
    _finite("P_f", P_new)
    t_s = float(t_s)
    if not np.isfinite(t_s):
        raise ValueError(f"t_s={t_s!r}: must be finite (s)")
    if state.last_t_s is not None and not t_s > state.last_t_s:
        raise ValueError(f"t_s={t_s!r}: must be after the previous estimate's t_s={state.last_t_s!r}")

    t_w, x_w, P_w = state.t_s, state.x_f, state.P_f
    x_p, P_p, G = state.x_p, state.P_p, state.G
    if x_w.shape[0] > 0:  # lag >= 1 and not the first step: link the newest estimate to this one
        for name, M in (("F", F), ("Q", Q)):
            if M is None or np.shape(M) != (d, d):
                raise ValueError(f"{name} has shape {np.shape(M)}: expected ({d}, {d}) after the first step")
            _finite(name, np.asarray(M, dtype=float))
        F2 = np.stack([np.eye(d), np.asarray(F, dtype=float)])
        Q2 = np.stack([np.zeros((d, d)), np.asarray(Q, dtype=float)])
        xp1, Pp1, G1 = _predictions(np.stack([x_w[-1], x_new]), np.stack([P_w[-1], P_new]), F2, Q2)
        x_p = np.concatenate([x_p, xp1])
        P_p = np.concatenate([P_p, Pp1])
        G = np.concatenate([G, G1])
    t_w = np.concatenate([t_w, [t_s]])
    x_w = np.concatenate([x_w, x_new[None]])
    P_w = np.concatenate([P_w, P_new[None]])

    out = None
    if x_w.shape[0] == state.lag + 1:
        xs, Ps = _window_rts(x_w, P_w, x_p, P_p, G)
        out = FixedLagEstimate(t_s=float(t_w[0]), x=_frozen(xs[0]), P=_frozen(Ps[0]))
        t_w, x_w, P_w = t_w[1:], x_w[1:], P_w[1:]
        x_p, P_p, G = x_p[1:], P_p[1:], G[1:]
    new = FixedLagState(
        lag=state.lag,
        dim=d,
        count=state.count + 1,
        t_s=_frozen(t_w),
        x_f=_frozen(x_w),
        P_f=_frozen(P_w),
        x_p=_frozen(x_p),
        P_p=_frozen(P_p),
        G=_frozen(G),
        last_t_s=t_s,
    )
    return new, out


def fixed_lag_window(state: FixedLagState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RTS over the window: the not-yet-emitted steps, each smoothed with all the data so far.

    Returns ``(t_s (j,), x_s (j, d), P_s (j, d, d))``, ``j = min(count, lag)``, oldest first; the
    newest row is the filtered estimate itself.
    """
    xs, Ps = _window_rts(state.x_f, state.P_f, state.x_p, state.P_p, state.G)
    return np.array(state.t_s), xs, Ps


def fixed_lag_flush(state: FixedLagState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """At the end of a track: the steps never emitted, smoothed with all the data.

    Same as :func:`fixed_lag_window`; returns ``(t_s (j,), x_s (j, d), P_s (j, d, d))``.
    """
    return fixed_lag_window(state)
