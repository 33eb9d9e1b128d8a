"""Named kinematic features of a track's trailing window, for behaviour rules beyond mode strings.

Every feature is computed for every sample k over the rule's window (samples ``k - window + 1 .. k``,
fewer at the start of a track) from the per-sample positions and velocities, in O(K) per feature
and window from cumulative sums (``closest_return_m`` in O(K window)).

Features (units in the name):

- ``heading_change_deg``: |net signed change of the velocity heading| over the window, accumulated only
  between consecutive samples both moving faster than ``moving_speed_mps`` (a standstill's heading is
  noise). A U-turn is ~180, once round a block ~360.
- ``turn_back_deg``: angle between the direction of travel over the window's first quarter and over its
  last quarter (chords of the positions, each at least ``min_chord_m`` long, else 0): a turn back, even by
  a three-point turn through a stop, is ~180.
- ``u_turn_deg``: angle between the direction of travel over ``min_chord_m`` of path and over the last
  ``min_chord_m`` of path up to k, the two chords ``u_turn_path_m`` of path apart (positions interpolated
  along the distance driven between samples both faster than ``moving_speed_mps``: a standstill's
  estimated speed is noise of 1-2 m/s and its jitter no path; 0 when the earlier chord starts
  before the window or a chord is shorter than half ``min_chord_m``): a U-turn or a three-point turn
  reverses within a few tens of metres of path (~180), driving round a block (90 deg turns a block,
  100+ m, apart) does not (at most ~90).
- ``weave_z``: the joint weaving statistic of groundlink.maths.weave on the window's positions (the
  generalised likelihood-ratio test of a whole weave, ending ``weave_post_s`` before the window's end, against
  none; |z|, calibrated to unit std on normal traffic through the chain by ``weave_sigma_m``), 0 unless every
  sample of the window moves faster than ``moving_speed_mps`` and heads within
  ``weave_max_heading_dev_deg`` of the window's chord (no turn, no stop in it) and the weave explains the
  window at least ``weave_rival_ratio`` times as well (|z|) as ordinary lane changes do (one lane change,
  or one and its return: an overtake); the window is the rule's.
- ``stop_duration_s``: how long the track has been stopped (speed below ``stop_speed_mps``) at sample k,
  not limited by the window.
- ``stopped_s``: total time stopped within the window.
- ``path_length_m``, ``net_displacement_m``: distance driven and distance made good over the window.
- ``closest_return_m``: the least distance from the position at k to a position of the window from which
  at least ``return_path_m`` has been driven since (inf when none): circling comes back.
- ``speed_mean_mps``, ``speed_std_mps``: mean and standard deviation of the speed over the window.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from groundlink.maths.weave import WeaveFilter, lateral_offsets, offsets_evidence, step_filter, weave_filter

FEATURES = (
    "heading_change_deg",
    "turn_back_deg",
    "u_turn_deg",
    "weave_z",
    "stop_duration_s",
    "stopped_s",
    "path_length_m",
    "net_displacement_m",
    "closest_return_m",
    "speed_mean_mps",
    "speed_std_mps",
)


@dataclass(frozen=True)
class FeatureParams:
    """The features' own thresholds (a behaviour library's ``[features]`` table)."""

    moving_speed_mps: float = 3.0
    stop_speed_mps: float = 1.0
    min_chord_m: float = 10.0
    return_path_m: float = 300.0
    u_turn_path_m: float = 40.0
    weave_sigma_m: float = 1.1
    weave_correlation_s: float = 2.64
    weave_period_s: float = 4.0
    weave_gap_s: float = 3.5
    weave_spread_s: float = 0.0
    weave_change_s: float = 2.0
    weave_blur_s: float = 1.7
    weave_post_s: float = 0.5
    weave_max_heading_dev_deg: float = 30.0
    weave_rival_ratio: float = 0.8


@dataclass(frozen=True)
class Kinematics:
    """Per-sample inputs: t_s (K,), xy (K, 2), vel (K, 2)."""

    t_s: np.ndarray
    xy: np.ndarray
    vel: np.ndarray

    def __post_init__(self):
        K = np.shape(self.t_s)[0]
        if np.shape(self.xy) != (K, 2) or np.shape(self.vel) != (K, 2):
            raise ValueError(f"t_s {np.shape(self.t_s)}, xy {np.shape(self.xy)}, vel {np.shape(self.vel)}: "
                             "expected (K,), (K, 2), (K, 2)")


def wrap_pi(angle_rad: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-pi, pi): ``(a + pi) mod 2 pi - pi`` (elementwise; cheaper than the
    phase of ``exp(i a)``)."""
    return np.remainder(angle_rad + np.pi, 2.0 * np.pi) - np.pi


def _window_sum(c: np.ndarray, window: int) -> np.ndarray:
    """Given c[j] = sum of x[:j] (length K + 1), the sums of x over each trailing window (K,)."""
    K = c.shape[0] - 1
    k = np.arange(K)
    return c[k + 1] - c[np.maximum(k - window + 1, 0)]


def compute(name: str, kin: Kinematics, window: int, params: FeatureParams = FeatureParams()) -> np.ndarray:
    """Feature ``name`` (see the module docstring) for every sample, over trailing windows of ``window``."""
    if name not in FEATURES:
        raise ValueError(f"feature={name!r}: not one of {', '.join(FEATURES)}")
    if window < 1:
        raise ValueError(f"window={window!r}: must be >= 1")
    K = np.shape(kin.t_s)[0]
    k = np.arange(K)
    if name == "stop_duration_s":
        t, vel = np.asarray(kin.t_s, float), np.asarray(kin.vel, float)
        dt = np.concatenate([[0.0], np.diff(t)])
        stopped = np.hypot(vel[:, 0], vel[:, 1]) < params.stop_speed_mps
        out = np.zeros(K)
        for j in range(1, K):
            out[j] = out[j - 1] + dt[j] if (stopped[j] and stopped[j - 1]) else 0.0
        return out
    return window_values(name, kin, np.maximum(k - window + 1, 0), k, window, params)


def window_values(
    name: str,
    kin: Kinematics,
    lo: np.ndarray,
    hi: np.ndarray,
    window: int,
    params: FeatureParams = FeatureParams(),
    dt_s: float | None = None,
) -> np.ndarray:
    """Feature ``name`` over the samples ``lo[i] .. hi[i]`` of ``kin`` (q,): the trailing window of
    ``window`` samples ending at ``hi[i]``, cut at ``lo[i]`` (:func:`compute` asks every sample,
    ``lo = max(k - window + 1, 0)``, ``hi = k``). ``kin`` may hold several tracks end to end (the live
    ground link's batched tick): each window must lie within one of them. Not ``stop_duration_s`` (not
    bounded by a window). ``dt_s``: the sample interval ``weave_z``'s templates are laid on (default the
    median interval of ``kin``, rounded to the microsecond: :func:`sample_interval_s`)."""
    if name not in FEATURES or name == "stop_duration_s":
        raise ValueError(f"feature={name!r}: not one of the windowed features")
    t, xy, vel = (np.asarray(a, float) for a in (kin.t_s, kin.xy, kin.vel))
    k, start = np.asarray(hi), np.asarray(lo)
    zero = np.zeros(1)
    if name == "turn_back_deg":
        q = max(window // 4, 1)
        a0, a1 = xy[start], xy[np.minimum(start + q, k)]
        b0, b1 = xy[np.maximum(k - q, start)], xy[k]
        u, v = a1 - a0, b1 - b0
        nu, nv = np.hypot(*u.T), np.hypot(*v.T)
        ok = (nu >= params.min_chord_m) & (nv >= params.min_chord_m)
        cosang = np.einsum("kc,kc->k", u, v) / np.where(ok, nu * nv, 1.0)
        return np.where(ok, np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))), 0.0)
    if name == "net_displacement_m":
        return np.hypot(*(xy[k] - xy[start]).T)
    if name == "weave_z":
        return _weave_z(xy, vel, k, start, window, params, sample_interval_s(t) if dt_s is None else dt_s)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    if name == "heading_change_deg":
        psi = np.arctan2(vel[:, 1], vel[:, 0])
        d = np.concatenate([[0.0], wrap_pi(np.diff(psi))])
        moving = speed >= params.moving_speed_mps
        d[1:] *= moving[1:] & moving[:-1]
        # the increment into sample j belongs to the window only when j - 1 is in it too: sum j in (start, k]
        c = np.concatenate([zero, np.cumsum(d)])
        return np.degrees(np.abs(c[k + 1] - c[start + 1]))
    if name == "stopped_s":
        dt = np.concatenate([[0.0], np.diff(t)])
        s = np.where((speed < params.stop_speed_mps) & (np.arange(t.shape[0]) > 0), dt, 0.0)
        s[1:] *= speed[:-1] < params.stop_speed_mps
        c = np.concatenate([zero, np.cumsum(s)])
        return c[k + 1] - c[start + 1]
    step = np.concatenate([[0.0], np.hypot(*np.diff(xy, axis=0).T)])  # distance from k-1 to k
    if name == "u_turn_deg":
        return _u_turn_deg(xy, speed, step, k, start, params)
    if name == "path_length_m":
        c = np.concatenate([zero, np.cumsum(step)])
        return c[k + 1] - c[start + 1]
    if name == "closest_return_m":
        path = np.cumsum(step)
        out = np.full(k.shape[0], np.inf)
        block = max(1, 2**20 // window)
        lags = np.arange(window)
        for b0 in range(0, k.shape[0], block):
            kk, ss = k[b0 : b0 + block], start[b0 : b0 + block]
            j = kk[:, None] - lags[None, :]  # (b, window): j = k, k-1, ..., k-window+1
            valid = j >= ss[:, None]
            jc = np.where(valid, j, 0)
            far = valid & (path[kk][:, None] - path[jc] >= params.return_path_m)
            d = np.hypot(xy[jc, 0] - xy[kk, 0][:, None], xy[jc, 1] - xy[kk, 1][:, None])
            out[b0 : b0 + block] = np.where(far, d, np.inf).min(axis=1)
        return out
    c1 = np.concatenate([zero, np.cumsum(speed)])
    c2 = np.concatenate([zero, np.cumsum(speed**2)])
    n = (k - start + 1).astype(float)
    mean = (c1[k + 1] - c1[start]) / n
    if name == "speed_mean_mps":
        return mean
    var = np.maximum((c2[k + 1] - c2[start]) / n - mean**2, 0.0)
    return np.sqrt(var)


def sample_intervals_s(t_s: np.ndarray) -> list[float]:
    """The median interval of each row of times ``t_s`` (n, K), rounded to the microsecond (0.5 s, the
    paper's T_s, for rows of fewer than two samples): the interval ``weave_z``'s templates are laid on."""
    t = np.asarray(t_s, float)
    if t.shape[1] < 2:
        return [0.5] * t.shape[0]
    return [round(m, 6) for m in np.median(np.diff(t, axis=1), axis=1).tolist()]


def sample_interval_s(t_s: np.ndarray) -> float:
    """:func:`sample_intervals_s` of one track's times ``t_s`` (K,)."""
    return sample_intervals_s(np.asarray(t_s, float)[None])[0]


RIVAL_CHANGES_S = (2.0, 4.0)
"""Durations of the rival's ordinary lane changes (weave_z): an abrupt 2 s one and a 4 s one."""


@lru_cache(maxsize=32)
def _weave_filters(n: int, dt: float, p: FeatureParams) -> tuple[WeaveFilter, WeaveFilter]:
    return (weave_filter(n, dt, p.weave_sigma_m, p.weave_correlation_s, p.weave_period_s, p.weave_gap_s,
                         p.weave_spread_s, p.weave_change_s, p.weave_post_s, p.weave_blur_s),
            step_filter(n, dt, p.weave_sigma_m, p.weave_correlation_s, RIVAL_CHANGES_S, p.weave_blur_s,
                        pairs=True))


def _weave_z(xy: np.ndarray, vel: np.ndarray, k: np.ndarray, start: np.ndarray, window: int,
             params: FeatureParams, dt: float = 0.5) -> np.ndarray:
    """``weave_z`` (module docstring) of the windows ``start[i] .. k[i]`` (q,): positions and velocities
    (K, 2); windows shorter than ``window`` (a track's start) give 0."""
    out = np.zeros(k.shape[0])
    full = k - window + 1 >= start
    if not full.any():
        return out
    try:
        filt, rival = _weave_filters(int(window), float(dt), params)
    except ValueError:
        return out  # the weave does not fit in this window
    idx = k[full][:, None] - window + 1 + np.arange(window)[None, :]  # (q', n)
    win, v = xy[idx], vel[idx]
    y = lateral_offsets(win)  # once for the weave and its rival
    z, _ = offsets_evidence(y, filt)
    q = max(window // 4, 1)
    chord = win[:, -q:].mean(axis=1) - win[:, :q].mean(axis=1)
    ang = np.arctan2(v[..., 1], v[..., 0]) - np.arctan2(chord[:, 1], chord[:, 0])[:, None]
    dev = np.degrees(np.abs(wrap_pi(ang))).max(axis=1)
    slow = np.hypot(v[..., 0], v[..., 1]).min(axis=1) < params.moving_speed_mps
    # the rival (1,488 templates for the default window) only where the weave can still count
    scores = np.flatnonzero((dev <= params.weave_max_heading_dev_deg) & ~slow & (z != 0.0))
    value = np.zeros(z.shape[0])
    if scores.size:
        z_step, _ = offsets_evidence(y[scores], rival)
        beats = np.abs(z[scores]) >= params.weave_rival_ratio * np.abs(z_step)
        value[scores] = np.where(beats, np.abs(z[scores]), 0.0)
    out[full] = value
    return out


def _u_turn_deg(xy: np.ndarray, speed: np.ndarray, step: np.ndarray, k: np.ndarray, start: np.ndarray,
                params: FeatureParams) -> np.ndarray:
    """``u_turn_deg`` (module docstring) of the windows ``start[i] .. k[i]`` (q,), from positions (K, 2),
    speeds (K,) and the steps into each sample (K,)."""
    K = xy.shape[0]
    if K == 0 or k.size == 0:
        return np.zeros(k.shape)
    fast = speed >= params.moving_speed_mps  # a standstill's estimated speed (~1-2 m/s) would add jitter
    moving = np.concatenate([[False], fast[1:] & fast[:-1]])
    s = np.cumsum(np.where(moving, step, 0.0)) + 1e-9 * np.arange(K)  # strictly increasing path, m
    L, D = params.min_chord_m, params.u_turn_path_m

    def at(q: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(q, s, xy[:, 0]), np.interp(q, s, xy[:, 1])], axis=1)

    sk = s[k]
    b1, b0 = xy[k], at(sk - L)
    a1, a0 = at(sk - L - D), at(sk - 2 * L - D)
    u, v = a1 - a0, b1 - b0
    nu, nv = np.hypot(*u.T), np.hypot(*v.T)
    first = np.searchsorted(s, sk - 2 * L - D, side="right") - 1  # the sample at or before the earlier chord
    ok = (nu >= 0.5 * L) & (nv >= 0.5 * L) & (first >= start)
    cosang = np.einsum("kc,kc->k", u, v) / np.where(ok, nu * nv, 1.0)
    return np.where(ok, np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))), 0.0)
