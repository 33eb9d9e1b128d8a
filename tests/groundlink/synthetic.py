"""Synthetic manoeuvres and fused-estimate noise for the recognition tests (test support, not a test).

Truth: a vehicle on a straight road of random direction, with a lateral offset history ``l(t)``
(lane changes as minimum-jerk steps) and a speed history. Estimates: the truth positions observed
with white Gaussian noise (sigma per axis, 2 Hz) and passed through a Singer Kalman filter and a
Rauch-Tung-Striebel smoother (payload.maths.singer's F, Q, P(0); ERRATA points 4, 5, 7, 8), so the
errors have the size and the time correlation of the fused, smoothed track that reaches the ground link
(sigma_meas = 5 m gives a mean absolute position error ~1.5 m per axis, near Table 1's smoothed CI).

Because F, Q, H, R are the same for every run, the covariances and gains are computed once and the
filter runs vectorised over many runs.

Run ``python -m tests.groundlink.synthetic`` to print the error statistics of the smoothed estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from payload.maths.singer import (
    initial_covariance,
    initial_state,
    position_matrix,
    singer_process_noise,
    singer_transition,
)

LANE_WIDTH_M = 3.5


@dataclass(frozen=True)
class Truth:
    """t_s (K,), state (n, K, 6) as [x, vx, ax, y, vy, ay]."""

    t_s: np.ndarray
    state: np.ndarray

    @property
    def xy(self) -> np.ndarray:
        return self.state[..., [0, 3]]


@dataclass(frozen=True)
class Estimate:
    """Smoothed estimate: state (n, K, 6), cov (K, 6, 6) (the same for every run)."""

    t_s: np.ndarray
    state: np.ndarray
    cov: np.ndarray

    @property
    def xy(self) -> np.ndarray:
        return self.state[..., [0, 3]]


def min_jerk_step(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum-jerk step 10 s^3 - 15 s^4 + 6 s^5 on [0, 1] and its first two derivatives in s."""
    s = np.clip(s, 0.0, 1.0)
    f = 10 * s**3 - 15 * s**4 + 6 * s**5
    f1 = 30 * s**2 - 60 * s**3 + 30 * s**4
    f2 = 60 * s - 180 * s**2 + 120 * s**3
    return f, f1, f2


def road_truth(
    t_s: np.ndarray,
    speed_mps: float | np.ndarray,
    lane_changes: list[tuple[float, float, float]] = (),
    heading_rad: float | np.ndarray = 0.3,
    accel: list[tuple[float, float, float]] = (),
    yaw_rate_radps: float = 0.0,
) -> Truth:
    """Truth of n vehicles on a road: lane changes and speed changes as minimum-jerk steps.

    Args:
        t_s: (K,) times.
        speed_mps: initial speed (scalar or (n,)).
        lane_changes: (start_s, duration_s, offset_m) each: the lateral offset grows by ``offset_m``
            (positive to the left) over ``duration_s`` from ``start_s``.
        heading_rad: road direction, counter-clockwise from East (scalar or (n,)).
        accel: (start_s, duration_s, delta_speed_mps) each: the speed changes by delta smoothly.
        yaw_rate_radps: a constant turning rate of the road (0: straight road).
    """
    t = np.asarray(t_s, float)
    v0 = np.atleast_1d(np.asarray(speed_mps, float))
    h0 = np.atleast_1d(np.asarray(heading_rad, float))
    n = max(v0.size, h0.size)
    v0 = np.broadcast_to(v0, (n,))[:, None]
    h0 = np.broadcast_to(h0, (n,))[:, None]
    # fine time grid to integrate the along-road motion exactly enough
    tf = np.linspace(t[0], t[-1], (len(t) - 1) * 20 + 1)
    lat = np.zeros((1, tf.size))
    lat1 = np.zeros_like(lat)
    lat2 = np.zeros_like(lat)
    for start, dur, off in lane_changes:
        f, f1, f2 = min_jerk_step((tf - start) / dur)
        lat = lat + off * f
        lat1 = lat1 + off * f1 / dur
        lat2 = lat2 + off * f2 / dur**2
    sp = np.broadcast_to(v0, (n, tf.size)).copy()
    sp1 = np.zeros_like(sp)
    for start, dur, dv in accel:
        f, f1, _ = min_jerk_step((tf - start) / dur)
        sp = sp + dv * f
        sp1 = sp1 + dv * f1 / dur
    # road centre line: heading psi(t) = h0 + yaw t, speed sp(t), integrated by trapezoids
    dtf = np.diff(tf)
    psi = h0 + yaw_rate_radps * (tf - tf[0])
    dx = sp * np.cos(psi)
    dy = sp * np.sin(psi)
    cx = np.concatenate([np.zeros((n, 1)), np.cumsum(0.5 * (dx[:, 1:] + dx[:, :-1]) * dtf, axis=1)], axis=1)
    cy = np.concatenate([np.zeros((n, 1)), np.cumsum(0.5 * (dy[:, 1:] + dy[:, :-1]) * dtf, axis=1)], axis=1)
    u = np.stack([np.cos(psi), np.sin(psi)], -1)
    nrm = np.stack([-np.sin(psi), np.cos(psi)], -1)
    w = yaw_rate_radps
    pos = np.stack([cx, cy], -1) + lat[..., None] * nrm
    vel = sp[..., None] * u + lat1[..., None] * nrm - w * lat[..., None] * u
    acc = (sp1[..., None] * u + sp[..., None] * w * nrm + lat2[..., None] * nrm
           - 2 * w * lat1[..., None] * u - w**2 * lat[..., None] * nrm)
    idx = np.arange(len(t)) * 20
    state = np.stack(
        [pos[:, idx, 0], vel[:, idx, 0], acc[:, idx, 0], pos[:, idx, 1], vel[:, idx, 1], acc[:, idx, 1]], -1
    )
    return Truth(t_s=t, state=state)


def smoothed_estimate(
    truth: Truth,
    sigma_meas_m: float,
    rng: np.random.Generator | None,
    sigma_m: float = 1.3,
    alpha: float = 0.6,
    smooth: bool = True,
) -> Estimate:
    """Observe the truth positions with white noise and run a Singer Kalman filter + RTS smoother.

    ``rng=None`` adds no noise (the smoother's mean response to the truth, with the gains of sigma_meas).
    ``smooth=False`` returns the forward (Kalman) estimates instead.
    """
    t = truth.t_s
    T = float(np.median(np.diff(t)))
    z = truth.xy.copy()  # (n, K, 2)
    if rng is not None:
        z += rng.normal(scale=sigma_meas_m, size=truth.xy.shape)
    n, K, _ = z.shape
    F = singer_transition(T, alpha)
    Q = singer_process_noise(T, alpha, sigma_m)
    H = position_matrix()
    R = np.eye(2) * sigma_meas_m**2
    x = np.zeros((n, K, 6))
    P = np.zeros((K, 6, 6))
    Pp = np.zeros((K, 6, 6))
    x[:, 2] = initial_state(z[:, :3], T)
    P[2] = initial_covariance(sigma_meas_m, T)
    Pp[2] = P[2]
    for k in range(3, K):
        xp = x[:, k - 1] @ F.T
        Pp[k] = F @ P[k - 1] @ F.T + Q
        S = H @ Pp[k] @ H.T + R
        G = Pp[k] @ H.T @ np.linalg.inv(S)
        x[:, k] = xp + (z[:, k] - xp @ H.T) @ G.T
        P[k] = (np.eye(6) - G @ H) @ Pp[k]
    xs = x.copy()
    Ps = P.copy()
    for k in range(K - 2, 1, -1) if smooth else ():
        C = P[k] @ F.T @ np.linalg.inv(Pp[k + 1])
        xs[:, k] = x[:, k] + (xs[:, k + 1] - x[:, k] @ F.T) @ C.T
        Ps[k] = P[k] + C @ (Ps[k + 1] - Pp[k + 1]) @ C.T
    # the first two samples precede the filter's start: back-propagate the smoothed state at k = 2
    Finv = np.linalg.inv(F)
    for k in (1, 0):
        xs[:, k] = xs[:, k + 1] @ Finv.T
        Ps[k] = Finv @ Ps[k + 1] @ Finv.T
    return Estimate(t_s=t, state=xs, cov=Ps)


if __name__ == "__main__":  # pragma: no cover - a measuring aid
    rng = np.random.default_rng(0)
    t = np.arange(0, 120, 0.5)
    tr = road_truth(t, np.full(200, 12.0), heading_rad=rng.uniform(0, 2 * np.pi, 200))
    for sig in (3.0, 5.0, 7.0):
        est = smoothed_estimate(tr, sig, rng)
        e = (est.state - tr.state)[:, 10:-10]
        print(f"sigma_meas={sig} m: mean |e| pos (x,y)={np.abs(e[..., [0, 3]]).mean((0, 1)).round(2)}, "
              f"std vel={e[..., [1, 4]].std((0, 1)).round(2)}, std acc={e[..., [2, 5]].std((0, 1)).round(2)}")
        ex = e[..., 0] - e[..., 0].mean(1, keepdims=True)
        ac = [float(np.mean(ex[:, :-j] * ex[:, j:]) / np.mean(ex * ex)) if j else 1.0
              for j in range(0, 13, 2)]
        print("   autocorrelation of x error at lags 0,1,...,6 s:", np.round(ac, 2))
