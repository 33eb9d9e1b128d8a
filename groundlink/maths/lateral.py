"""Lane-change evidence: steps in the lateral offset of the smoothed track from the local road line.

The project's answer to ERRATA point 10. A lane change is a step of about a lane (3.5 m) in the lateral
offset from the road, made in 2-6 s. For every sample k (the window is *centred* on k, so the evidence
of a lane change sits on the samples of the change itself):

- the road line's direction ``u`` joins the mean position of the far samples before k
  (``k - half .. k - exclude``) to that of the far samples after k (``k + exclude .. k + half``): a
  least-squares line through the two groups, the central ``2 exclude - 1`` samples (the manoeuvre)
  left out; ``n`` is its left normal (counter-clockwise of travel);
- the step is the lateral displacement between the mean of the ``side`` samples just before k
  (ending ``gap`` samples before k) and the mean of the ``side`` samples just after k (starting ``gap``
  samples after k):

      S_k = n . (mean p[k+gap .. k+gap+side-1] - mean p[k-gap-side+1 .. k-gap])

  S > 0 is a step to the left. A lone lane change centred on k gives ``S ~ w (1 - d_near / d_far)`` (w
  the lane, d the distances between the group centres: the road line tilts by the change itself);
  with the default spans (``half = 24``, ``exclude = 4``, ``gap = 2``, ``side = 3``) ``S ~ 0.8 w``.
- its significance ``z = S / (c sigma m(tau))``: ``sigma`` the lateral std of the samples (``n^T P n``
  from the smoothed covariances, mean over the step's samples); ``m(tau) = sqrt(g^T R g)`` the std of
  the difference of the two side means (weights g, +-1/side) for unit sigma under the error correlation
  ``R_ij = exp(-(t_i - t_j)^2 / (2 tau^2))``, tau the error's correlation time (``sigma / sigma_v``,
  sigma_v the lateral velocity std: for a smooth Gaussian process the derivative's std is the std over
  the correlation time), or a fixed tau when no velocity covariance is given; ``c`` a factor for what
  the model leaves out (the road line's own error, the model's shape), calibrated on normal traffic
  through the real chain (bench.lane_changes: the std of z on roads without a lane change);
- the heading change across the window: the angle between the direction of travel before k (far-before
  mean to near-before mean) and after k (near-after mean to far-after mean); a turn or a bend refuses
  the window.

Speed does not enter: the statistic is a displacement, so the same thresholds hold at 5 and at 20 m/s.
The limit is the information in the positions: at the paper's fused-estimate errors (~1.5 m, correlated
over ~3 s) a single 3.5 m lane change is near the noise for any detector (bench.lane_changes --limit); with
the detections conditioned on the ground (the project's chain) each lane change of a weave is ~2.8 std, the
whole weave ~4.2: the default library tests the weave jointly (groundlink.maths.weave).

Reference: the step (edge) detector as a difference of window means, J. Canny, "A computational approach
to edge detection", IEEE PAMI 8(6), 1986; significance of a linear statistic in correlated Gaussian
noise, S. M. Kay, *Fundamentals of Statistical Signal Processing, Vol. II*, 1998, ch. 4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LateralSteps:
    """Per-sample lane-change evidence for the window centred on each sample (NaN where it does not fit).

    Attributes:
        step_m: (K,) the lateral step S (positive: to the left of travel).
        z: (K,) S / (inflation * sigma).
        heading_change_rad: (K,) signed change of the direction of travel across the window.
        sigma_m: (K,) the lateral position std used (sigma).
    """

    step_m: np.ndarray
    z: np.ndarray
    heading_change_rad: np.ndarray
    sigma_m: np.ndarray


def _window_means(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mean of x[lo .. hi] (inclusive, per row) for (K,) index arrays; x is (K, ...)."""
    c = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x, axis=0)])
    n = (hi - lo + 1).reshape((-1,) + (1,) * (x.ndim - 1))
    return (c[hi + 1] - c[lo]) / n


def side_difference_std(tau_s: np.ndarray, gap: int, side: int, sample_interval_s: float) -> np.ndarray:
    """m(tau) (module docstring): std of the difference of the two side means for unit error std, (n,)
    for tau_s (n,); white errors (tau = 0) give sqrt(2 / side).

    ``m^2 = g^T R g = sum_L c_L exp(-(L T)^2 / (2 tau^2))``: the side samples sit at whole multiples of the
    interval T, so R_ij depends on the lag L = |i - j| in samples only, and ``c_L`` (the sum of g_i g_j
    over the pairs at lag L) is fixed by the spans: one exponential per distinct lag (8 for side 3)
    instead of one per pair (36)."""
    o = np.concatenate([-(gap + np.arange(side)), gap + np.arange(side)])
    g = np.concatenate([-np.ones(side), np.ones(side)]) / side
    lag = np.abs(o[:, None] - o[None, :])
    c = np.bincount(lag.ravel(), weights=np.outer(g, g).ravel())
    used = np.flatnonzero(c)
    tau = np.maximum(np.asarray(tau_s, float), 1e-6)
    R = np.exp(-0.5 * (used * float(sample_interval_s) / tau[:, None]) ** 2)
    return np.sqrt(np.maximum(R @ c[used], 0.0))


def lateral_steps(
    xy: np.ndarray,
    position_cov: np.ndarray | None,
    half: int,
    exclude: int,
    gap: int,
    side: int,
    inflation: float,
    position_sigma_m: float,
    velocity_cov: np.ndarray | None = None,
    correlation_s: float = 2.0,
    sample_interval_s: float = 0.5,
) -> LateralSteps:
    """The lateral step S of the window centred on every sample (module docstring).

    Args:
        xy: (K, 2) smoothed positions, ENU metres, at a uniform rate (2 Hz nominal).
        position_cov: (K, 2, 2) position covariances, or None to use ``position_sigma_m`` everywhere.
        half: the window reaches ``half`` samples either side of k (the road line's span).
        exclude: the road line leaves out samples nearer than ``exclude`` to k (``1 <= exclude <= half``).
        gap: the step's sides start ``gap`` samples either side of k (``gap >= 1``).
        side: samples averaged on each side of the step (``gap + side - 1 <= half``).
        inflation: c (module docstring).
        position_sigma_m: lateral std used when ``position_cov`` is None.
        velocity_cov: optional (K, 2, 2) velocity covariances: with ``position_cov`` they give the error
            correlation time tau of each window (module docstring).
        correlation_s: tau when ``velocity_cov`` or ``position_cov`` is None.
        sample_interval_s: the sampling interval (the side samples' spacing in m(tau)).
    Returns:
        :class:`LateralSteps`; NaN on the first and last ``half`` samples.
    Raises:
        ValueError: a window setting out of range, or xy / position_cov of the wrong shape.
    """
    p = np.asarray(xy, float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"xy has shape {p.shape}: expected (K, 2)")
    if not (1 <= exclude <= half and gap >= 1 and side >= 1 and gap + side - 1 <= half):
        raise ValueError(f"half={half}, exclude={exclude}, gap={gap}, side={side}: need "
                         "1 <= exclude <= half, "
                         "gap >= 1, side >= 1 and gap + side - 1 <= half")
    K = p.shape[0]
    nan = np.full(K, np.nan)
    if 2 * half + 1 > K:
        return LateralSteps(nan, nan.copy(), nan.copy(), nan.copy())
    k = np.arange(half, K - half)
    far_b = _window_means(p, k - half, k - exclude)
    far_a = _window_means(p, k + exclude, k + half)
    near_b = _window_means(p, k - gap - side + 1, k - gap)
    near_a = _window_means(p, k + gap, k + gap + side - 1)
    chord = far_a - far_b
    norm = np.linalg.norm(chord, axis=1)
    ok = norm > 1e-6
    u = np.where(ok[:, None], chord / np.where(ok, norm, 1.0)[:, None], np.array([1.0, 0.0]))
    nrm = np.stack([-u[:, 1], u[:, 0]], axis=1)
    step = np.einsum("kc,kc->k", near_a - near_b, nrm)
    d1 = near_b - far_b
    d2 = far_a - near_a
    dpsi = np.arctan2(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0], np.einsum("kc,kc->k", d1, d2))
    tau = np.full(k.shape[0], float(correlation_s))
    if position_cov is None:
        sig = np.full(k.shape[0], float(position_sigma_m))
    else:
        P = np.asarray(position_cov, float)
        if P.shape != (K, 2, 2):
            raise ValueError(f"position_cov has shape {P.shape}: expected ({K}, 2, 2)")
        lat_var = _window_means(P, k - gap - side + 1, k + gap + side - 1)  # mean covariance over the step
        sig = np.sqrt(np.maximum(np.einsum("kc,kcd,kd->k", nrm, lat_var, nrm), 0.0))
        if velocity_cov is not None:
            V = np.asarray(velocity_cov, float)
            if V.shape != (K, 2, 2):
                raise ValueError(f"velocity_cov has shape {V.shape}: expected ({K}, 2, 2)")
            v_var = _window_means(V, k - gap - side + 1, k + gap + side - 1)
            sig_v = np.sqrt(np.maximum(np.einsum("kc,kcd,kd->k", nrm, v_var, nrm), 1e-12))
            tau = np.clip(sig / sig_v, 0.0, 60.0)
    m = side_difference_std(tau, gap, side, sample_interval_s)
    out_s, out_z, out_h, out_sig = nan, nan.copy(), nan.copy(), nan.copy()
    out_s[k] = np.where(ok, step, np.nan)
    out_z[k] = np.where(ok, step / np.maximum(inflation * sig * m, 1e-12), np.nan)
    out_h[k] = np.where(ok, dpsi, np.nan)
    out_sig[k] = sig
    return LateralSteps(out_s, out_z, out_h, out_sig)
