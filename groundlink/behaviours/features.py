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

import numpy as np

FEATURES = (
    "heading_change_deg",
    "turn_back_deg",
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
    t, xy, vel = (np.asarray(a, float) for a in (kin.t_s, kin.xy, kin.vel))
    K = t.shape[0]
    speed = np.hypot(vel[:, 0], vel[:, 1])
    dt = np.concatenate([[0.0], np.diff(t)])
    step = np.concatenate([[0.0], np.hypot(*np.diff(xy, axis=0).T)])  # distance from k-1 to k
    zero = np.zeros(1)
    k = np.arange(K)
    start = np.maximum(k - window + 1, 0)
    if name == "heading_change_deg":
        psi = np.arctan2(vel[:, 1], vel[:, 0])
        d = np.concatenate([[0.0], np.angle(np.exp(1j * np.diff(psi)))])
        moving = speed >= params.moving_speed_mps
        d[1:] *= moving[1:] & moving[:-1]
        # the increment into sample j belongs to the window only when j - 1 is in it too: sum j in (start, k]
        c = np.concatenate([zero, np.cumsum(d)])
        return np.degrees(np.abs(c[k + 1] - c[start + 1]))
    if name == "turn_back_deg":
        q = max(window // 4, 1)
        a0, a1 = xy[start], xy[np.minimum(start + q, k)]
        b0, b1 = xy[np.maximum(k - q, start)], xy[k]
        u, v = a1 - a0, b1 - b0
        nu, nv = np.hypot(*u.T), np.hypot(*v.T)
        ok = (nu >= params.min_chord_m) & (nv >= params.min_chord_m)
        cosang = np.einsum("kc,kc->k", u, v) / np.where(ok, nu * nv, 1.0)
        return np.where(ok, np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))), 0.0)
    if name == "stop_duration_s":
        out = np.zeros(K)
        stopped = speed < params.stop_speed_mps
        for j in range(1, K):
            out[j] = out[j - 1] + dt[j] if (stopped[j] and stopped[j - 1]) else 0.0
        return out
    if name == "stopped_s":
        s = np.where((speed < params.stop_speed_mps) & (np.arange(K) > 0), dt, 0.0)
        s[1:] *= speed[:-1] < params.stop_speed_mps
        c = np.concatenate([zero, np.cumsum(s)])
        return c[k + 1] - c[start + 1]
    if name == "path_length_m":
        c = np.concatenate([zero, np.cumsum(step)])
        return c[k + 1] - c[start + 1]
    if name == "net_displacement_m":
        return np.hypot(*(xy[k] - xy[start]).T)
    if name == "closest_return_m":
        path = np.cumsum(step)
        out = np.full(K, np.inf)
        block = max(1, 2**20 // window)
        lags = np.arange(window)
        for k0 in range(0, K, block):
            kk = np.arange(k0, min(K, k0 + block))
            j = kk[:, None] - lags[None, :]  # (b, window): j = k, k-1, ..., k-window+1
            valid = j >= 0
            jc = np.where(valid, j, 0)
            far = valid & (path[kk][:, None] - path[jc] >= params.return_path_m)
            d = np.hypot(xy[jc, 0] - xy[kk, 0][:, None], xy[jc, 1] - xy[kk, 1][:, None])
            out[kk] = np.where(far, d, np.inf).min(axis=1)
        return out
    c1 = np.concatenate([zero, np.cumsum(speed)])
    c2 = np.concatenate([zero, np.cumsum(speed**2)])
    n = (k - start + 1).astype(float)
    mean = (c1[k + 1] - c1[start]) / n
    if name == "speed_mean_mps":
        return mean
    var = np.maximum((c2[k + 1] - c2[start]) / n - mean**2, 0.0)
    return np.sqrt(var)
