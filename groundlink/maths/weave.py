"""Weaving as one joint detection: a generalised likelihood-ratio test of the whole weave in a window.

The per-step lane-change test (groundlink.maths.lateral) sees each lane change alone, at a signal-to-noise
ratio near 2.8 at the paper's noise (ERRATA point 12, smoothed fused track): a weave of four lane changes
then needs three or four marginal decisions to come out right. Tested as one signal, the whole weave has
the SNR of its four edges together (``python -m bench.lane_changes --limit``: ~4.2 for the ideal detector).

Model of the lateral offset ``y`` (n,) of a window's positions from the window's road chord (ENU metres,
positive to the left of travel), samples ``dt`` apart:

    y = a + b t + A d(t) + e,   e ~ N(0, R),   R_ij = sigma^2 ((1 - nu) exp(-(t_i - t_j)^2 / (2 tau^2))
                                                             + nu [i == j])

``d`` a unit weave (Section 6.3): a lane change (minimum-jerk, ``change_s`` long) to one side at 0, back at
``period_s``, to the other side ``gap_s`` after that and back ``period_s`` later, ending ``post_s`` before
the window's end; ``A`` its amplitude (a lane, ~3.5 m; A > 0 the left side first); ``a``, ``b`` the road's
unknown offset and tilt; ``sigma``, ``tau`` the smoothed estimate's lateral error std and correlation time
(Gaussian autocorrelation, measured on normal traffic through the real chain, bench.lane_changes); ``nu`` a
small white share keeping R well conditioned. The generalised least-squares estimate of ``A`` and its std
give ``z = A / std(A)``; the GLR statistic for ``A != 0`` is ``z^2``. A few templates (``period_s`` and
``gap_s`` +- ``spread_s``) cover weaves a little quicker or slower; the largest |z| wins. A single lane
change, or an overtake (a change and its return), also correlates with the weave: the rival hypotheses, one
blurred step anywhere in the window or a pair of opposite ones (:func:`step_filter`), give their own
largest |z|; the caller asks the weave to come near it (groundlink.behaviours.features ``weave_z``).

References: S. M. Kay, *Fundamentals of Statistical Signal Processing, Vol. II: Detection Theory*, 1998,
ch. 4 (linear model, correlated noise) and 7 (GLR, unknown amplitude and nuisance parameters).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WHITE_SHARE = 0.05
"""nu: white share of the lateral error variance (keeps the Gaussian-correlated R invertible)."""


@dataclass(frozen=True)
class WeaveFilter:
    """GLS weights of the weave amplitude for windows of ``n`` samples: ``weights`` (m, n), one row per
    template; ``std`` (m,) the amplitude std of each; ``templates`` (m, n) the unit weaves."""

    weights: np.ndarray
    std: np.ndarray
    templates: np.ndarray


def _min_jerk(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def weave_template(n: int, dt: float, period_s: float, gap_s: float, change_s: float, post_s: float,
                   blur_s: float = 0.0) -> np.ndarray:
    """Unit weave (module docstring) on ``n`` samples ``dt`` apart, ending ``post_s`` before the last, as
    the smoothed track carries it: blurred by a Gaussian of std ``blur_s`` (the smoother's response): (n,).

    Raises:
        ValueError: a non-positive duration, or a weave that does not fit in the window.
    """
    for name, v in (("dt", dt), ("period_s", period_s), ("gap_s", gap_s), ("change_s", change_s)):
        if not v > 0:
            raise ValueError(f"{name}={v!r}: must be > 0")
    if blur_s < 0 or post_s < 0:
        raise ValueError(f"blur_s={blur_s!r}, post_s={post_s!r}: must be >= 0")
    span = 2 * period_s + gap_s + change_s
    t = np.arange(n) * dt
    t0 = t[-1] - post_s - span
    if t0 < 0:
        raise ValueError(f"a weave of {span:g} s ending {post_s:g} s before the end does not fit in {n} "
                         f"samples of {dt:g} s")
    edges = (t0, t0 + period_s, t0 + period_s + gap_s, t0 + 2 * period_s + gap_s)
    signs = (1.0, -1.0, -1.0, 1.0)
    if blur_s == 0:
        return sum(s * _min_jerk((t - e) / change_s) for s, e in zip(signs, edges, strict=True))
    h = min(dt, blur_s) / 10.0  # fine grid, 4 blur stds beyond the window either side
    tf = np.arange(t[0] - 4 * blur_s, t[-1] + 4 * blur_s + h, h)
    fine = sum(s * _min_jerk((tf - e) / change_s) for s, e in zip(signs, edges, strict=True))
    g = np.exp(-0.5 * (np.arange(-4 * blur_s, 4 * blur_s + h, h) / blur_s) ** 2)
    blurred = np.convolve(fine, g / g.sum(), mode="same")
    return np.interp(t, tf, blurred)


def weave_filter(n: int, dt: float, sigma_m: float, correlation_s: float, period_s: float = 4.0,
                 gap_s: float = 3.5, spread_s: float = 0.0, change_s: float = 2.0, post_s: float = 1.0,
                 blur_s: float = 1.7) -> WeaveFilter:
    """The GLS amplitude weights of the module docstring for every template ((period, gap) each at
    -spread, 0, +spread when ``spread_s`` > 0; templates that do not fit are left out)."""
    offsets = (-spread_s, 0.0, spread_s) if spread_s > 0 else (0.0,)
    temps = []
    for dp in offsets:
        for dg in offsets:
            if period_s + dp <= 0 or gap_s + dg <= 0:
                continue
            try:
                temps.append(weave_template(n, dt, period_s + dp, gap_s + dg, change_s, post_s, blur_s))
            except ValueError:
                continue
    if not temps:
        raise ValueError(f"no weave template fits in {n} samples of {dt:g} s")
    return gls_filter(np.array(temps), dt, sigma_m, correlation_s)


def step_filter(n: int, dt: float, sigma_m: float, correlation_s: float, change_s: float | tuple = 2.0,
                blur_s: float = 1.7, first: float = 0.0, last: float = 0.9, pairs: bool = False,
                min_pair_s: float = 2.0) -> WeaveFilter:
    """The rival: one lane change (a blurred minimum-jerk step lasting each of ``change_s``) starting at
    every sample from ``first`` to ``last`` of the window, and with ``pairs`` also a lane change and its
    return (an overtake: opposite steps at least ``min_pair_s`` apart, both in that span); same noise model
    (its largest |z| says how well ordinary lane changes explain the window)."""
    t = np.arange(n) * dt
    temps = []
    for ch in np.atleast_1d(change_s):
        h = min(dt, blur_s) / 10.0 if blur_s > 0 else dt
        tf = np.arange(t[0] - 4 * blur_s - ch, t[-1] + 4 * blur_s + h, h)
        steps = []
        for j in range(int(first * n), int(last * n)):
            fine = _min_jerk((tf - t[j]) / ch)
            if blur_s > 0:
                g = np.exp(-0.5 * (np.arange(-4 * blur_s, 4 * blur_s + h, h) / blur_s) ** 2)
                m = len(g)
                fine = np.convolve(np.pad(fine, (m, m), mode="edge"), g / g.sum(), mode="same")[m:-m]
            steps.append(np.interp(t, tf, fine))
        temps += steps
        if pairs:
            gap = max(int(round(min_pair_s / dt)), 1)
            temps += [steps[a] - steps[b] for a in range(len(steps)) for b in range(a + gap, len(steps))]
    return gls_filter(np.array(temps), dt, sigma_m, correlation_s)


def gls_filter(templates: np.ndarray, dt: float, sigma_m: float, correlation_s: float) -> WeaveFilter:
    """GLS amplitude weights and stds of each template (m, n) under the module docstring's noise model,
    with the road's offset and tilt as nuisance parameters."""
    if not (sigma_m > 0 and correlation_s >= 0):
        raise ValueError(f"sigma_m={sigma_m!r}, correlation_s={correlation_s!r}: need sigma > 0, tau >= 0")
    n = templates.shape[1]
    t = np.arange(n) * dt
    d = t[:, None] - t[None, :]
    tau = max(correlation_s, 1e-6)
    R = sigma_m**2 * ((1 - WHITE_SHARE) * np.exp(-0.5 * (d / tau) ** 2) + WHITE_SHARE * np.eye(n))
    Ri = np.linalg.inv(R)
    # GLS of the amplitude with the offset and tilt projected out (Frisch-Waugh): w = Ri_perp d / d' Ri_perp d
    N = np.column_stack([np.ones(n), t - t.mean()])
    Rp = Ri - Ri @ N @ np.linalg.solve(N.T @ Ri @ N, N.T @ Ri)
    D = np.asarray(templates, float)
    RD = D @ Rp  # (m, n)
    info = np.einsum("mn,mn->m", RD, D)
    return WeaveFilter(RD / info[:, None], 1.0 / np.sqrt(info), D)


def lateral_offsets(windows: np.ndarray) -> np.ndarray:
    """Lateral offsets (q, n) of windows of positions (q, n, 2) from each window's road chord (the line
    through the mean of its first and of its last quarter), positive to the left of travel."""
    w = np.asarray(windows, float)
    n = w.shape[1]
    q = max(n // 4, 1)
    chord = w[:, -q:].mean(axis=1) - w[:, :q].mean(axis=1)
    norm = np.linalg.norm(chord, axis=1, keepdims=True)
    u = chord / np.maximum(norm, 1e-9)
    nrm = np.stack([-u[:, 1], u[:, 0]], axis=1)
    return np.einsum("qnc,qc->qn", w - w.mean(axis=1, keepdims=True), nrm)


def weave_evidence(windows: np.ndarray, filt: WeaveFilter) -> tuple[np.ndarray, np.ndarray]:
    # (also the rival's: the best step's z and amplitude with a step_filter)
    """Best template's ``z`` and amplitude ``A`` (m) for each window of positions (q, n, 2): (q,), (q,)."""
    return offsets_evidence(lateral_offsets(windows), filt)


def offsets_evidence(y: np.ndarray, filt: WeaveFilter) -> tuple[np.ndarray, np.ndarray]:
    """:func:`weave_evidence` from the windows' lateral offsets ``y`` (q, n) (:func:`lateral_offsets`),
    for a caller that tests one window against several filters."""
    A = y @ filt.weights.T  # (q, m)
    z = A / filt.std
    best = np.argmax(np.abs(z), axis=1)
    idx = np.arange(y.shape[0])
    return z[idx, best], A[idx, best]
