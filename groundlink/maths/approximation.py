"""Moving-window cubic approximation of a trajectory (paper eq. 24-32, Section 3.2 and Section 4).

For every window of ``N`` consecutive position estimates ``p_i = (x_i, y_i)``, ``k - N + 1 <= i <= k``
(eq. 25), the x and y histories are each fitted in the least-squares sense by a polynomial of degree 3
(eq. 26-29, ``a = T^+ x``), its derivatives give the analytic velocity and acceleration (eq. 30-32)
and the curvature (eq. 24), and all of them are evaluated on the virtual grid
``0, T_n, 2 T_n, ..., (N - 1) T_s`` with ``T_n = T_s / c`` (Section 4: N = 4, T_s = 0.5 s, c = 5, so
16 virtual samples 0.1 s apart).

Conditioning: time is measured from the window's first sample and scaled by the window's span
``L = t_last - t_first`` (``tau = (t - t_0) / L`` in [0, 1]), so the Vandermonde matrix is the same
well-conditioned matrix for every uniform window whatever the absolute time. Coefficients are reported
in seconds from the window start: ``x(t) = sum_j a_j (t - t_0)^j``. Non-uniform timestamps are handled
by a per-window pseudo-inverse; the virtual grid then spans each window's own ``[0, L]`` with
``(N - 1) c + 1`` points (the paper's grid when the sampling is uniform).

With N = 4 the cubic interpolates the four points exactly; N is configurable (N >= degree + 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

DEFAULT_WINDOW = 4
DEFAULT_VIRTUAL_FACTOR = 5
DEFAULT_DEGREE = 3
_SPEED_EPS = 1e-9  # m/s: below this the curvature (eq. 24) is undefined and reported as 0


@dataclass(frozen=True)
class WindowFit:
    """The fitted windows of one or many tracks.

    Shapes use ``n`` tracks (absent when the input was one track), ``W = K - N + 1`` windows, window
    ``w`` covering samples ``w .. w + N - 1`` (it ends at sample ``k = w + N - 1``), and
    ``M = (N - 1) c + 1`` virtual samples per window.

    Attributes:
        t0_s: (n, W) time of each window's first sample.
        span_s: (n, W) window span ``t_last - t_first``.
        coef: (n, W, 2, d + 1) polynomial coefficients ``a_j`` (x) and ``b_j`` (y), seconds from t0 (eq. 28).
        t_s: (n, W, M) absolute times of the virtual samples.
        pos: (n, W, M, 2) fitted positions (eq. 30).
        vel: (n, W, M, 2) analytic velocity (eq. 31).
        acc: (n, W, M, 2) analytic acceleration (eq. 32).
        speed: (n, W, M) ``|v|``.
        curvature: (n, W, M) eq. 24, 0 where the speed is below 1e-9 m/s.
    """

    t0_s: np.ndarray
    span_s: np.ndarray
    coef: np.ndarray
    t_s: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    speed: np.ndarray
    curvature: np.ndarray

    @property
    def n_windows(self) -> int:
        return int(self.t0_s.shape[-1])


def curvature(vel: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """Signed curvature ``k = (x' y'' - y' x'') / (x'^2 + y'^2)^(3/2)`` (eq. 24).

    Args:
        vel: (..., 2) velocity; acc: (..., 2) acceleration.
    Returns:
        (...) curvature in 1/m, positive turning left (counter-clockwise, x East / y North);
        0 where the speed is below 1e-9 m/s.
    """
    cross = vel[..., 0] * acc[..., 1] - vel[..., 1] * acc[..., 0]
    speed = np.hypot(vel[..., 0], vel[..., 1])
    out = np.zeros_like(speed)
    ok = speed > _SPEED_EPS
    out[ok] = cross[ok] / speed[ok] ** 3
    return out


def window_fit(
    t_s: np.ndarray,
    xy: np.ndarray,
    window: int = DEFAULT_WINDOW,
    virtual_factor: int = DEFAULT_VIRTUAL_FACTOR,
    degree: int = DEFAULT_DEGREE,
) -> WindowFit:
    """Fit every moving window of ``window`` samples by a polynomial (eq. 24-32).

    Args:
        t_s: (K,) or (n, K) strictly increasing sample times in seconds.
        xy: (K, 2) or (n, K, 2) position estimates, ENU metres.
        window: N, samples per window (paper: 4).
        virtual_factor: c, virtual samples per sampling interval (paper: 5, T_n = T_s / c).
        degree: polynomial degree (paper: 3).
    Returns:
        :class:`WindowFit`; without the leading track axis when ``t_s`` is 1-D.
    Raises:
        ValueError: on a wrong shape, a non-finite value, non-increasing times, or bad parameters.
    """
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(xy, dtype=float)
    single = t.ndim == 1
    if single:
        t = t[None, :]
        p = p[None, ...]
    _check_inputs(t, p, window, virtual_factor, degree)
    M = (window - 1) * virtual_factor + 1

    tw = sliding_window_view(t, window, axis=1)  # (n, W, N)
    pw = np.moveaxis(sliding_window_view(p, window, axis=1), -1, -2)  # (n, W, N, 2)
    t0 = tw[..., 0]
    span = tw[..., -1] - t0
    tau = (tw - t0[..., None]) / span[..., None]  # (n, W, N) in [0, 1]
    powers = np.arange(degree + 1)

    tau_ref = np.linspace(0.0, 1.0, window)
    if np.allclose(tau, tau_ref, rtol=0.0, atol=1e-9):
        pinv = np.linalg.pinv(tau_ref[:, None] ** powers)  # (d+1, N), one matrix for all windows
        A = np.einsum("jn,swnc->swcj", pinv, pw)
    else:
        V = tau[..., None] ** powers  # (n, W, N, d+1)
        pinv = np.linalg.pinv(V)  # (n, W, d+1, N)
        A = np.einsum("swjn,swnc->swcj", pinv, pw)  # (n, W, 2, d+1), coefficients in tau

    tau_v = np.linspace(0.0, 1.0, M)
    P0 = tau_v[:, None] ** powers  # (M, d+1)
    P1 = np.zeros_like(P0)
    P1[:, 1:] = powers[1:] * tau_v[:, None] ** (powers[1:] - 1)
    P2 = np.zeros_like(P0)
    if degree >= 2:
        P2[:, 2:] = powers[2:] * (powers[2:] - 1) * tau_v[:, None] ** (powers[2:] - 2)
    L = span[..., None, None]  # (n, W, 1, 1)
    pos = np.einsum("mj,swcj->swmc", P0, A)
    vel = np.einsum("mj,swcj->swmc", P1, A) / L
    acc = np.einsum("mj,swcj->swmc", P2, A) / L**2
    coef = A / span[..., None, None] ** powers
    tv = t0[..., None] + tau_v * span[..., None]
    speed = np.hypot(vel[..., 0], vel[..., 1])
    fit = WindowFit(
        t0_s=t0.copy(),
        span_s=span,
        coef=coef,
        t_s=tv,
        pos=pos,
        vel=vel,
        acc=acc,
        speed=speed,
        curvature=curvature(vel, acc),
    )
    if single:
        fit = WindowFit(**{name: getattr(fit, name)[0] for name in fit.__dataclass_fields__})
    return fit


def _check_inputs(t: np.ndarray, p: np.ndarray, window: int, virtual_factor: int, degree: int) -> None:
    if not (isinstance(degree, int | np.integer) and degree >= 1):
        raise ValueError(f"degree={degree!r}: must be an integer >= 1")
    if not (isinstance(window, int | np.integer) and window >= degree + 1):
        raise ValueError(f"window={window!r}: must be an integer >= degree + 1 = {degree + 1}")
    if not (isinstance(virtual_factor, int | np.integer) and virtual_factor >= 1):
        raise ValueError(f"virtual_factor={virtual_factor!r}: must be an integer >= 1")
    if t.ndim != 2:
        raise ValueError(f"t_s has shape {t.shape}: expected (K,) or (n, K)")
    if p.shape != (*t.shape, 2):
        raise ValueError(f"xy has shape {p.shape}: expected {(*t.shape, 2)} to match t_s {t.shape}")
    if t.shape[1] < window:
        raise ValueError(f"t_s has {t.shape[1]} samples: a window needs at least window={window}")
    bad = ~np.isfinite(t)
    if bad.any():
        i = np.argwhere(bad)[0]
        raise ValueError(f"t_s{tuple(int(v) for v in i)}={t[tuple(i)]!r}: must be finite")
    bad = ~np.isfinite(p)
    if bad.any():
        i = np.argwhere(bad)[0]
        raise ValueError(f"xy{tuple(int(v) for v in i)}={p[tuple(i)]!r}: must be finite")
    dt = np.diff(t, axis=1)
    if (dt <= 0).any():
        s, k = np.argwhere(dt <= 0)[0]
        raise ValueError(
            f"t_s[{s}, {k + 1}]={t[s, k + 1]!r} after t_s[{s}, {k}]={t[s, k]!r}: times must strictly increase"
        )
