"""Interpolating timestamped pose samples to query times: bracketing, lerp, slerp, staleness.

Pure array maths for the pose buffer (payload.pose_buffer). A stream is strictly increasing sample
times ``t_samples`` (m,) with values (m, k). For each query time ``t`` (n,) :func:`bracket` finds
the samples ``i0``, ``i1`` on either side and the fraction ``u = (t - t[i0]) / (t[i1] - t[i0])``,
and says whether the stream can answer at ``t`` (status codes, :data:`STATUS_NAMES`):

- ``ok``: ``t`` lies between two samples each within ``max_gap_s`` of ``t`` (or on a sample), or
  at most ``max_extrapolation_s`` outside the sampled span; outside it, the two end samples are
  extrapolated (``u > 1`` or ``u < 0``; a single sample is held);
- ``missing``: the stream has no sample;
- ``too_old``: ``t`` is more than ``max_extrapolation_s`` before the oldest sample (the buffer no
  longer holds it, or the stream started later);
- ``gap``: ``t`` is inside the span but a neighbouring sample is more than ``max_gap_s`` away
  (samples were lost around ``t``);
- ``stale``: ``t`` is more than ``max_extrapolation_s`` after the newest sample.

Positions are interpolated linearly (:func:`lerp`); attitude quaternions along the great circle
(:func:`slerp`, K. Shoemake, "Animating rotation with quaternion curves", SIGGRAPH 1985), whose
formula continues the same constant-rate rotation for ``u`` outside [0, 1].
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "STATUS_GAP",
    "STATUS_MISSING",
    "STATUS_NAMES",
    "STATUS_OK",
    "STATUS_STALE",
    "STATUS_TOO_OLD",
    "Bracket",
    "bracket",
    "interpolate_quaternions",
    "interpolate_vectors",
    "lerp",
    "slerp",
]

STATUS_OK, STATUS_MISSING, STATUS_TOO_OLD, STATUS_GAP, STATUS_STALE = 0, 1, 2, 3, 4
STATUS_NAMES = ("ok", "missing", "too_old", "gap", "stale")

_SLERP_LINEAR_BELOW_RAD = 1e-6  # below this angle between q0 and q1, slerp == normalised lerp


class Bracket(NamedTuple):
    """Per query time: sample indices ``i0``, ``i1`` (n,) int, fraction ``u`` (n,) and ``status`` (n,) int.

    Where ``status`` is not ``STATUS_OK``, ``i0 = i1 = 0`` and ``u = 0`` (placeholders)."""

    i0: np.ndarray
    i1: np.ndarray
    u: np.ndarray
    status: np.ndarray


def _check_limits(max_gap_s: float, max_extrapolation_s: float) -> None:
    if not np.isfinite(max_gap_s) or max_gap_s <= 0.0:
        raise ValueError(f"max_gap_s={max_gap_s!r}: must be a finite number > 0 (s)")
    if not np.isfinite(max_extrapolation_s) or max_extrapolation_s < 0.0:
        raise ValueError(f"max_extrapolation_s={max_extrapolation_s!r}: must be a finite number >= 0 (s)")


def bracket(
    t_samples: np.ndarray, t_query: np.ndarray, max_gap_s: float, max_extrapolation_s: float
) -> Bracket:
    """Bracketing samples and interpolation fraction of each query time (module docstring).

    Args:
        t_samples: (m,) strictly increasing sample times, s (m may be 0).
        t_query: (n,) query times, s (any order).
        max_gap_s: largest distance from ``t`` to each neighbouring sample, s (> 0).
        max_extrapolation_s: largest distance outside the sampled span, s (>= 0).

    Returns:
        :class:`Bracket` of (n,) arrays.

    Raises:
        ValueError: a non-finite query time or sample time, samples not strictly increasing, bad limits.
    """
    _check_limits(max_gap_s, max_extrapolation_s)
    ts = np.asarray(t_samples, dtype=float).reshape(-1)
    tq = np.asarray(t_query, dtype=float).reshape(-1)
    if not np.isfinite(tq).all():
        raise ValueError(f"t_query holds a non-finite time ({tq[~np.isfinite(tq)][0]!r})")
    if not np.isfinite(ts).all():
        raise ValueError("t_samples holds a non-finite time")
    if ts.size > 1 and not (np.diff(ts) > 0.0).all():
        raise ValueError("t_samples must be strictly increasing")
    n, m = tq.size, ts.size
    i0 = np.zeros(n, dtype=np.intp)
    i1 = np.zeros(n, dtype=np.intp)
    u = np.zeros(n)
    status = np.zeros(n, dtype=np.int8)
    if m == 0:
        status[:] = STATUS_MISSING
        return Bracket(i0, i1, u, status)
    before = tq < ts[0]
    after = tq > ts[-1]
    inside = ~(before | after)
    status[before & (ts[0] - tq > max_extrapolation_s)] = STATUS_TOO_OLD
    status[after & (tq - ts[-1] > max_extrapolation_s)] = STATUS_STALE
    if m == 1:  # hold the single sample within the extrapolation limit (and on it)
        return Bracket(i0, i1, u, status)
    # Inside: ts[j - 1] < t <= ts[j]; on a sample (t == ts[j]) the interval is that sample alone.
    j_raw = np.searchsorted(ts, tq, side="left")
    on_sample = inside & (ts[np.minimum(j_raw, m - 1)] == tq)
    j = np.where(on_sample, j_raw, np.clip(j_raw, 1, m - 1))
    lo = np.where(on_sample, j_raw, j - 1)
    far = inside & ~on_sample & ((tq - ts[lo] > max_gap_s) | (ts[j] - tq > max_gap_s))
    status[far] = STATUS_GAP
    i0[inside], i1[inside] = lo[inside], j[inside]
    # Outside but within the limit: extrapolate the two end samples when they are close enough
    # together to stand for the motion at the end (else hold the end sample).
    ext_after = after & (status == STATUS_OK)
    ext_before = before & (status == STATUS_OK)
    if ts[-1] - ts[-2] <= max_gap_s:
        i0[ext_after], i1[ext_after] = m - 2, m - 1
    else:
        i0[ext_after] = i1[ext_after] = m - 1
    if ts[1] - ts[0] <= max_gap_s:
        i0[ext_before], i1[ext_before] = 0, 1
    span = ts[i1] - ts[i0]
    moving = span > 0.0
    u[moving] = (tq[moving] - ts[i0[moving]]) / span[moving]
    bad = status != STATUS_OK
    i0[bad] = i1[bad] = 0
    u[bad] = 0.0
    return Bracket(i0, i1, u, status)


def lerp(a: np.ndarray, b: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Linear interpolation ``a + u (b - a)`` of (n, k) rows by (n,) fractions (any real ``u``)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    u = np.asarray(u, dtype=float).reshape(-1, 1)
    return a + u * (b - a)


def slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (n, 4) by (n,) fractions (Shoemake 1985).

    ``q(u) = sin((1 - u) th) / sin th q0 + sin(u th) / sin th q1`` with ``cos th = |q0 . q1|``,
    ``q1`` sign-flipped onto ``q0``'s hemisphere so the path is the shorter rotation; ``u`` outside
    [0, 1] extrapolates the same constant-rate rotation. Near-identical inputs use normalised lerp.
    Returns unit quaternions (n, 4) with the sign of ``q0``'s hemisphere.
    """
    q0 = np.asarray(q0, dtype=float).reshape(-1, 4)
    q1 = np.asarray(q1, dtype=float).reshape(-1, 4)
    u = np.broadcast_to(np.asarray(u, dtype=float).reshape(-1), (q0.shape[0],))
    dot = np.einsum("ij,ij->i", q0, q1)
    q1 = np.where(dot[:, None] < 0.0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    small = theta < _SLERP_LINEAR_BELOW_RAD
    s = np.sin(np.where(small, 1.0, theta))
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / s)
    w1 = np.where(small, u, np.sin(u * theta) / s)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def interpolate_vectors(
    t_samples: np.ndarray,
    values: np.ndarray,
    t_query: np.ndarray,
    max_gap_s: float,
    max_extrapolation_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Linearly interpolated ``values`` (m, k) at ``t_query`` (n,): ((n, k) with NaN rows where refused,
    status (n,))."""
    v = np.asarray(values, dtype=float)
    if v.ndim != 2 or v.shape[0] != np.size(t_samples):
        raise ValueError(f"values has shape {v.shape}: expected ({np.size(t_samples)}, k)")
    b = bracket(t_samples, t_query, max_gap_s, max_extrapolation_s)
    if v.shape[0] == 0:
        return np.full((b.u.size, v.shape[1]), np.nan), b.status
    out = lerp(v[b.i0], v[b.i1], b.u)
    out[b.status != STATUS_OK] = np.nan
    return out, b.status


def interpolate_quaternions(
    t_samples: np.ndarray,
    q: np.ndarray,
    t_query: np.ndarray,
    max_gap_s: float,
    max_extrapolation_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Slerped unit quaternions ``q`` (m, 4) at ``t_query`` (n,): ((n, 4) with NaN rows where refused,
    status (n,))."""
    qq = np.asarray(q, dtype=float)
    if qq.ndim != 2 or qq.shape != (np.size(t_samples), 4):
        raise ValueError(f"q has shape {qq.shape}: expected ({np.size(t_samples)}, 4)")
    b = bracket(t_samples, t_query, max_gap_s, max_extrapolation_s)
    if qq.shape[0] == 0:
        return np.full((b.u.size, 4), np.nan), b.status
    out = slerp(qq[b.i0], qq[b.i1], b.u)
    out[b.status != STATUS_OK] = np.nan
    return out, b.status
