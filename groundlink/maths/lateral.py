"""Lane-change evidence: the lateral displacement of the smoothed track, and its significance.

The project's answer to ERRATA point 10. A lane change is a lateral displacement of about a lane
(3.5 m) over 2-6 s while the heading returns to the road's. In a window of ``L`` samples (span S)
ending at sample k, the positions are projected on the left normal of the window's chord (its first
to its last position), giving lateral offsets ``e``; the evidence is the lateral displacement across
the window's central ``D`` seconds, less the share D / S of the displacement across the whole window
(which removes the chord's tilt):

    A = e(c + D/2) - e(c - D/2) - (D / S) (e(end) - e(start)),   e(x): mean of the 3 samples nearest x

A lane change centred in the window gives ``A ~ (1 - D/S) * 3.5 m``; one elsewhere in the window gives
at most ``-(D/S) * 3.5 m`` (a side lobe, refused by groundlink.maths.modes.lane_change_runs). ``A`` is a
fixed linear functional of the offsets, so the same weights serve every window; its standard deviation
comes from the smoothed track's error model: per-sample lateral std ``sigma`` (from the covariance,
``n^T P_xy n``) and a correlation ``rho(dt) = (1 - w) exp(-dt^2 / (2 tau^2)) + w [dt = 0]``, tau the
error's correlation time (from the covariances: ``sigma_lat / sigma_vlat``) and w its uncorrelated share.

Speed does not enter: the statistic is a displacement, so the same thresholds hold at 5 and at 20 m/s
(a yaw-rate threshold needs 16 times the lateral acceleration at 20 m/s that it needs at 5 m/s). The
limit is the information in the positions: at fused-estimate errors of ~1.5 m mean, correlated over
~3 s, a single 3.5 m lane change is below the noise for any detector (the report of issue 3 gives the
signal-to-noise ratios).

Reference: matched filtering of a known signal in correlated Gaussian noise, S. M. Kay, *Fundamentals of
Statistical Signal Processing, Vol. II: Detection Theory*, 1998, ch. 4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view


@dataclass(frozen=True)
class LateralEvidence:
    """Per-sample lane-change evidence for the window ending at each sample (NaN before a full window).

    Attributes:
        offset_m: (K,) the lateral displacement A (positive: to the left).
        z: (K,) A / std(A).
        heading_change_rad: (K,) signed change of the chord direction between the window's two halves.
    """

    offset_m: np.ndarray
    z: np.ndarray
    heading_change_rad: np.ndarray


def displacement_weights(
    tau_s: np.ndarray, displacement_s: float, correlation_s: float, white_fraction: float
) -> tuple[np.ndarray, float]:
    """Weights ``g`` with ``A = g . e`` (module docstring) and ``sqrt(g^T R g)``, the std of A for unit sigma.

    Args:
        tau_s: (L,) sample times of the window (any origin), increasing.
        displacement_s: D, the central span whose lateral displacement is taken (< the window's span).
        correlation_s: error correlation time tau (0: white errors).
        white_fraction: uncorrelated share w of the error variance, in [0, 1].
    """
    tau = np.asarray(tau_s, float)
    L = tau.shape[0]
    c = tau - 0.5 * (tau[0] + tau[-1])
    span = tau[-1] - tau[0]
    g = np.zeros(L)

    def add(x: float, weight: float) -> None:
        i = int(np.argmin(np.abs(c - x)))
        lo, hi = max(0, i - 1), min(L, i + 2)
        g[lo:hi] += weight / (hi - lo)

    share = min(displacement_s / span, 1.0)
    add(0.5 * displacement_s, 1.0)
    add(-0.5 * displacement_s, -1.0)
    add(c[-1], -share)
    add(c[0], share)
    R = correlation_matrix(tau, correlation_s, white_fraction)
    return g, float(np.sqrt(max(g @ R @ g, 0.0)))


def correlation_matrix(tau_s: np.ndarray, correlation_s: float, white_fraction: float) -> np.ndarray:
    """(L, L) error correlation ``(1 - w) exp(-dt^2 / 2 tau^2) + w I``."""
    d = np.asarray(tau_s, float)[:, None] - np.asarray(tau_s, float)[None, :]
    if correlation_s <= 0.0:
        return np.eye(d.shape[0])
    rho = np.exp(-0.5 * (d / correlation_s) ** 2)
    return (1.0 - white_fraction) * rho + white_fraction * np.eye(d.shape[0])


def lateral_displacement(
    t_s: np.ndarray,
    xy: np.ndarray,
    position_cov: np.ndarray | None,
    window: int,
    displacement_s: float,
    correlation_s: float,
    white_fraction: float,
    position_sigma_m: float,
    velocity_cov: np.ndarray | None = None,
) -> LateralEvidence:
    """The lateral displacement A of every window of ``window`` samples (module docstring).

    Args:
        t_s: (K,) times, strictly increasing.
        xy: (K, 2) smoothed positions, ENU metres.
        position_cov: (K, 2, 2) position covariances, or None to use ``position_sigma_m`` everywhere.
        window: L, samples per window.
        displacement_s: D, the central span whose lateral displacement is the evidence.
        correlation_s: error correlation time tau used when ``velocity_cov`` is None.
        white_fraction: uncorrelated share of the error variance.
        position_sigma_m: lateral std used when ``position_cov`` is None.
        velocity_cov: optional (K, 2, 2) velocity covariances: with ``position_cov`` they give the error
            correlation time of each window, ``tau = sigma_lat / sigma_vlat`` (for a smooth Gaussian
            process the derivative's std is the std over the correlation time), rounded to 0.1 s.
    Returns:
        :class:`LateralEvidence`, the window ending at sample k reported at k.
    """
    t = np.asarray(t_s, float)
    p = np.asarray(xy, float)
    K = t.shape[0]
    out_a = np.full(K, np.nan)
    out_z = np.full(K, np.nan)
    out_h = np.full(K, np.nan)
    if window > K:
        return LateralEvidence(out_a, out_z, out_h)
    tw = sliding_window_view(t, window)  # (W, L)
    pw = np.moveaxis(sliding_window_view(p, window, axis=0), -1, -2)  # (W, L, 2)
    W = pw.shape[0]
    chord = pw[:, -1] - pw[:, 0]
    norm = np.linalg.norm(chord, axis=-1)
    ok = norm > 1e-6
    u = np.where(ok[:, None], chord / np.where(ok, norm, 1.0)[:, None], np.array([1.0, 0.0]))
    nrm = np.stack([-u[:, 1], u[:, 0]], axis=-1)  # left normal
    lat = np.einsum("wlc,wc->wl", pw - pw[:, :1], nrm)
    if position_cov is None:
        sig = np.full(W, float(position_sigma_m))
        tau_c = np.full(W, float(correlation_s))
    else:
        cw = np.moveaxis(sliding_window_view(np.asarray(position_cov, float), window, axis=0), -1, 1)
        var = np.maximum(np.einsum("wc,wlcd,wd->wl", nrm, cw, nrm), 0.0).mean(axis=1)  # (W,)
        sig = np.sqrt(var)
        if velocity_cov is None:
            tau_c = np.full(W, float(correlation_s))
        else:
            vw = np.moveaxis(sliding_window_view(np.asarray(velocity_cov, float), window, axis=0), -1, 1)
            vvar = np.maximum(np.einsum("wc,wlcd,wd->wl", nrm, vw, nrm), 0.0).mean(axis=1)
            tau_c = np.sqrt(var / np.maximum(vvar, 1e-12))
    tau_c = np.round(np.clip(tau_c, 0.0, 60.0), 1)
    rel = tw - tw[:, :1]
    uniform = np.allclose(rel, rel[0], rtol=0.0, atol=1e-6)
    A = np.empty(W)
    gn = np.empty(W)
    cache: dict[float, tuple[np.ndarray, float]] = {}
    for tc in np.unique(tau_c) if uniform else ():
        if float(tc) not in cache:
            cache[float(tc)] = displacement_weights(rel[0], displacement_s, float(tc), white_fraction)
        g, gnorm = cache[float(tc)]
        sel = tau_c == tc
        A[sel] = lat[sel] @ g
        gn[sel] = gnorm
    if not uniform:  # non-uniform sampling: weights per window
        for w in range(W):
            g, gn[w] = displacement_weights(rel[w], displacement_s, float(tau_c[w]), white_fraction)
            A[w] = lat[w] @ g
    stdA = np.maximum(sig * gn, 1e-12)
    half = window // 2
    d1 = pw[:, half] - pw[:, 0]
    d2 = pw[:, -1] - pw[:, half]
    dpsi = np.arctan2(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0], np.einsum("wc,wc->w", d1, d2))
    out_a[window - 1 :] = A
    out_z[window - 1 :] = A / stdA
    out_h[window - 1 :] = dpsi
    return LateralEvidence(out_a, out_z, out_h)
