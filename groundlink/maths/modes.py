"""The nine driving modes (paper Section 4, eq. 33-34; ERRATA points 1, 2, 3, 9, 10).

Modes (ERRATA point 1): 0 stopping, 1 left turn, 2 left lane change, 3 widening gap, 4 accelerating
ahead, 5 decelerating ahead, 6 closing gap, 7 right lane change, 8 right turn.

Two methods, chosen by the profile (groundlink.profile):

``paper`` -- per moving window of the cubic fit (groundlink.maths.approximation), on its virtual
samples: u = min |v| (eq. 33), theta = |v| k (eq. 34, the yaw rate), a_f = (v . a) / |v| (ERRATA 3).
Decision order (ERRATA 9): u < u_stop -> 0; else if max|theta| > theta_max: a sign change of theta
(max theta * min theta < 0) is a lane change, 2 if theta(0) > 0 else 7; otherwise a turn, 1 if
max theta > 0 else 8 (ERRATA 2); else a sign change of a_f is 6 if a_f(0) > 0 else 3, and no sign
change is 4 if a_f(0) > 0 else 5. The mode of a window is the mode of its last sample.

``significance`` -- the project's default (ERRATA 10), per sample k from windows of the smoothed track
(trailing ones, and a centred one for lane changes; states and covariances when given, otherwise
derivatives of the cubic fit and the profile's fallback standard deviations). In order:

- 0 when the least speed of the last ``stop.window_samples`` samples is below
  ``max(stop.speed_mps, min(stop.sigma * speed std, stop.max_speed_mps))`` (a standstill's estimated
  speed is noise of about the speed std; an uncertain start of track is not a stop above max_speed_mps);
- 1 / 8 when the heading change over the last ``turn.window_samples`` samples exceeds both
  ``turn.heading_change_deg`` and ``turn.sigma`` times its std, above ``turn.min_speed_mps``;
- 2 / 7 on the samples of a lane change: the step of the lateral offset from the local road line
  (groundlink.maths.lateral, a window of ``lane_change.window_samples`` centred on the sample) is at
  least ``min_step_m`` and ``z_on`` standard deviations to enter, ``z_off`` to stay (hysteresis,
  at most ``max_run_samples`` from the strongest evidence), side lobes of an opposite step refused
  (``sidelobe_samples``, ``sidelobe_ratio``; :func:`lane_change_runs`), with no turn in the window,
  no bend (``max_heading_change_deg``) and speed above ``min_speed_mps``; a run that moves
  ``double_step_m`` or more across is two lane changes (:func:`split_double_runs`); 2 is a step to the
  left of travel (counter-clockwise), 7 to the right;
- else forward modes from the *significant* forward acceleration over ``forward.window_samples``
  (|a_f| > max(deadband, sigma * std)): + then - is 6, - then + is 3, only + or none is 4
  ("ahead": the paper has no steady mode), only - is 5.

Lags: the stop, turn and forward decisions look back; the lane-change evidence is centred, so a lane
change is marked on its own samples, and the mode at sample k is final only once
:func:`decision_lag_samples` later samples have been classified (half the lateral window, plus the
run and side-lobe reach: 19 s with the default profile; 0 for the paper method). A live caller
classifies with that lag.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from groundlink.maths.approximation import WindowFit, window_fit
from groundlink.maths.lateral import lateral_steps

STOPPING, LEFT_TURN, LEFT_LANE_CHANGE, WIDENING_GAP = 0, 1, 2, 3
ACCELERATING, DECELERATING, CLOSING_GAP, RIGHT_LANE_CHANGE, RIGHT_TURN = 4, 5, 6, 7, 8
UNDEFINED = -1
MODE_NAMES = {
    0: "stopping",
    1: "left turn",
    2: "left lane change",
    3: "widening gap",
    4: "accelerating ahead",
    5: "decelerating ahead",
    6: "closing gap",
    7: "right lane change",
    8: "right turn",
}
_EPS = 1e-9


def driving_quantities(vel: np.ndarray, acc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed, yaw rate and forward acceleration (eq. 33-34, ERRATA point 3).

    Args:
        vel: (..., 2) velocity; acc: (..., 2) acceleration (ENU).
    Returns:
        speed (...) ``|v|``; theta (...) ``|v| k = (vx ay - vy ax) / |v|^2`` rad/s (positive left);
        a_f (...) ``(vx ax + vy ay) / |v|``; theta and a_f are 0 where |v| < 1e-9.
    """
    speed = np.hypot(vel[..., 0], vel[..., 1])
    ok = speed > _EPS
    safe = np.where(ok, speed, 1.0)
    theta = np.where(ok, (vel[..., 0] * acc[..., 1] - vel[..., 1] * acc[..., 0]) / safe**2, 0.0)
    a_f = np.where(ok, (vel[..., 0] * acc[..., 0] + vel[..., 1] * acc[..., 1]) / safe, 0.0)
    return speed, theta, a_f


def classify_windows_paper(
    fit: WindowFit, stop_speed_mps: float = 1.0, yaw_rate_radps: float = 0.8, deadband_mps2: float = 0.0
) -> np.ndarray:
    """The paper's decision (ERRATA point 9) for every window of a fit.

    Args:
        fit: a :class:`WindowFit` with virtual samples of shape (..., W, M).
        stop_speed_mps: u below this is stopping (paper: 1 m/s).
        yaw_rate_radps: max|theta| above this is lateral (paper: 0.8 rad/s).
        deadband_mps2: |a_f| at or below this counts as 0 in the sign tests (paper: 0).
    Returns:
        (..., W) int8 modes 0-8.
    """
    speed, theta, a_f = driving_quantities(fit.vel, fit.acc)
    u = speed.min(axis=-1)
    th_max, th_min = theta.max(axis=-1), theta.min(axis=-1)
    lateral = np.abs(theta).max(axis=-1) > yaw_rate_radps
    th_change = th_max * th_min < 0.0
    af = np.where(np.abs(a_f) <= deadband_mps2, 0.0, a_f)
    af_change = af.max(axis=-1) * af.min(axis=-1) < 0.0
    th0, af0 = theta[..., 0], af[..., 0]
    forward = np.where(af_change, np.where(af0 > 0, CLOSING_GAP, WIDENING_GAP),
                       np.where(af0 > 0, ACCELERATING, DECELERATING))
    lat = np.where(th_change, np.where(th0 > 0, LEFT_LANE_CHANGE, RIGHT_LANE_CHANGE),
                   np.where(th_max > 0, LEFT_TURN, RIGHT_TURN))
    modes = np.where(u < stop_speed_mps, STOPPING, np.where(lateral, lat, forward))
    return modes.astype(np.int8)


def classify(
    t_s: np.ndarray,
    xy: np.ndarray,
    profile,
    states: np.ndarray | None = None,
    covs: np.ndarray | None = None,
) -> np.ndarray:
    """Per-sample driving modes of one track.

    Args:
        t_s: (K,) strictly increasing times, s.
        xy: (K, 2) position estimates (smoothed), ENU m.
        profile: a groundlink.profile.Profile (its ``method`` picks the classifier).
        states: optional (K, 6) smoothed states ``[x, vx, ax, y, vy, ay]`` (significance method only).
        covs: optional (K, 6, 6) their covariances (significance method only).
    Returns:
        (K,) int8 modes 0-8; the paper method leaves the first N - 1 samples UNDEFINED (-1),
        since its first window ends at sample N - 1.
    """
    t = np.asarray(t_s, float)
    p = np.asarray(xy, float)
    if t.ndim != 1 or p.shape != (t.shape[0], 2):
        raise ValueError(f"t_s {t.shape} and xy {p.shape}: expected (K,) and (K, 2)")
    if profile.method == "significance":
        states, covs = _check_state_inputs(t.shape[0], states, covs)
    else:
        states = covs = None
    return classify_many(t[None], p[None], profile, None if states is None else states[None],
                         None if covs is None else covs[None])[0]


def classify_many(
    t_s: np.ndarray,
    xy: np.ndarray,
    profile,
    states: np.ndarray | None = None,
    covs: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`classify` of n tracks of equal length at once, every track alone (row i of the result is
    ``classify(t_s[i], xy[i], profile, states[i], covs[i])``; the live ground link's batched tick).

    Args:
        t_s: (n, K) strictly increasing times per track, s; xy: (n, K, 2) positions, ENU m.
        states: optional (n, K, 6); covs: optional (n, K, 6, 6).
    Returns:
        (n, K) int8 modes (see :func:`classify`).
    """
    t = np.asarray(t_s, float)
    p = np.asarray(xy, float)
    if t.ndim != 2 or p.shape != (*t.shape, 2):
        raise ValueError(f"t_s {t.shape} and xy {p.shape}: expected (n, K) and (n, K, 2)")
    n, K = t.shape
    if states is not None and np.shape(states) != (n, K, 6):
        raise ValueError(f"states has shape {np.shape(states)}: expected ({n}, {K}, 6) "
                         "[x, vx, ax, y, vy, ay]")
    if covs is not None and np.shape(covs) != (n, K, 6, 6):
        raise ValueError(f"covs has shape {np.shape(covs)}: expected ({n}, {K}, 6, 6)")
    if profile.method == "paper":
        out = np.full((n, K), UNDEFINED, dtype=np.int8)
        N = profile.window.samples
        if K >= N:
            fit = window_fit(t, p, window=N, virtual_factor=profile.window.virtual_factor)
            out[:, N - 1 :] = classify_windows_paper(
                fit, profile.stop.speed_mps, profile.turn.yaw_rate_radps, profile.forward.deadband_mps2
            )
        return out
    if profile.method == "significance":
        return _classify_significance(t, p, profile, states, covs)
    raise ValueError(f"profile.method={profile.method!r}: not a known classifier")


# --------------------------------------------------------------------------- significance method


def sample_kinematics(
    t_s: np.ndarray, xy: np.ndarray, window: int = 4, virtual_factor: int = 5
) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample velocity and acceleration (K, 2) from the cubic window fit (eq. 31-32); or of n
    tracks at once: ``t_s`` (n, K), ``xy`` (n, K, 2) give (n, K, 2).

    Sample k takes the window in which it is the second sample (an interior point, less noisy than an
    end point); the first sample takes the first window, the last samples the last window.
    """
    K = t_s.shape[-1]
    if window > K:
        v = np.zeros(xy.shape)
        if K >= 2:
            v[:] = ((xy[..., -1, :] - xy[..., 0, :]) / (t_s[..., -1] - t_s[..., 0])[..., None])[..., None, :]
        return v, np.zeros(xy.shape)
    fit = window_fit(t_s, xy, window=window, virtual_factor=virtual_factor)
    W = fit.n_windows
    k = np.arange(K)
    w = np.clip(k - 1, 0, W - 1)
    j = np.clip(k - w, 0, window - 1) * virtual_factor  # the virtual sample on sample k
    return fit.vel[..., w, j, :].copy(), fit.acc[..., w, j, :].copy()


def _check_state_inputs(K: int, states, covs) -> tuple[np.ndarray | None, np.ndarray | None]:
    if states is not None:
        states = np.asarray(states, float)
        if states.shape != (K, 6):
            raise ValueError(f"states has shape {states.shape}: expected ({K}, 6) [x, vx, ax, y, vy, ay]")
        if not np.isfinite(states).all():
            raise ValueError("states: must be finite")
    if covs is not None:
        covs = np.asarray(covs, float)
        if covs.shape != (K, 6, 6):
            raise ValueError(f"covs has shape {covs.shape}: expected ({K}, 6, 6)")
        if not np.isfinite(covs).all():
            raise ValueError("covs: must be finite")
    return states, covs


def _trailing_min(x: np.ndarray, n: int) -> np.ndarray:
    """min of x[..., max(0, k - n + 1) .. k] for every k (last axis)."""
    x = np.asarray(x, dtype=float)
    if x.shape[-1] == 0:
        return x.copy()
    padded = np.concatenate([np.full(x.shape[:-1] + (n - 1,), np.inf), x], axis=-1)
    return sliding_window_view(padded, n, axis=-1).min(axis=-1)


def _trailing_signs(sig: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Over the trailing window ``max(0, k - w + 1) .. k`` of every sample k of ``sig`` (n, K) in
    {-1, 0, 1}: whether it holds a +1, whether it holds a -1, and its first nonzero sign (0 if none).
    By running counts and the next nonzero index, O(n K) whatever ``w``."""
    n, K = sig.shape
    lead = np.zeros((n, w), dtype=np.int64)
    c_pos = np.concatenate([lead, np.cumsum(sig > 0, axis=1)], axis=1)
    c_neg = np.concatenate([lead, np.cumsum(sig < 0, axis=1)], axis=1)
    pos = c_pos[:, w:] > c_pos[:, :K]
    neg = c_neg[:, w:] > c_neg[:, :K]
    k = np.arange(K)
    nonzero_at = np.where(sig != 0, k, K)
    next_nonzero = np.minimum.accumulate(nonzero_at[:, ::-1], axis=1)[:, ::-1]  # first nonzero index >= j
    f = next_nonzero[:, np.maximum(k - w + 1, 0)]
    first = np.where(f <= k, np.take_along_axis(sig, np.minimum(f, K - 1), axis=1), 0.0)
    return pos, neg, first


def _centred_any(x: np.ndarray, half: int) -> np.ndarray:
    """any of x[..., k - half .. k + half] for every k (bool, last axis)."""
    return _centred_any_max(x.astype(float), half) > 0


def _centred_any_max(x: np.ndarray, half: int) -> np.ndarray:
    """max of x[..., k - half .. k + half] (clipped at the ends) for every k (last axis)."""
    x = np.asarray(x, dtype=float)
    if x.shape[-1] == 0:
        return x.copy()
    pad = np.full(x.shape[:-1] + (half,), -np.inf)
    padded = np.concatenate([pad, x, pad], axis=-1)
    return sliding_window_view(padded, 2 * half + 1, axis=-1).max(axis=-1)


def decision_lag_samples(profile) -> int:
    """How many later samples the mode of a sample depends on (see the module docstring)."""
    if profile.method == "paper":
        return 0
    lc = profile.lane_change
    # a run holding k starts at a core sample within max_run of k, whose side-lobe test looks
    # max(max_run, sidelobe) further, and ends within max_run of it (its two-lane test reads side more);
    # each step reads half a lateral window ahead
    r = lc.max_run_samples
    return lc.window_samples // 2 + r + max(r + 1, lc.sidelobe_samples, r + lc.side_samples)


def lane_change_runs(step_m: np.ndarray, z: np.ndarray, gate: np.ndarray, min_step_m: float, z_on: float,
                     z_off: float, sidelobe_samples: int = 0, sidelobe_ratio: float = 0.0,
                     max_run_samples: int = 6) -> np.ndarray:
    """Lane-change runs from the lateral-step evidence: +1 left, -1 right, 0 none, per sample (K,)
    (or (n, K) for n tracks at once, each row alone).

    A run starts where the gate holds, |z| >= z_on and |step| >= min_step_m (a core sample), and extends
    either way while the sign holds, the gate holds, |z| >= z_off and |step| >= min_step_m / 2
    (hysteresis), at most ``max_run_samples`` from its core sample; runs of one sign that touch are one
    lane change, a sign change ends a run. A lane change leaves opposite-sign side lobes just before and
    after it (the road line tilts towards the new lane, by the share d_near / d_far of the step,
    groundlink.maths.lateral): a core sample whose |step| (the largest of its sign within
    ``max_run_samples``) is below ``sidelobe_ratio`` times the |step| of an opposite-sign core sample at
    most ``sidelobe_samples`` away is such a lobe and seeds no run. A rapid reversal (two lane changes of
    like size) keeps both. The decision at k uses the evidence up to
    ``k + max_run_samples + max(max_run_samples, sidelobe_samples)``.
    """
    s = np.sign(np.nan_to_num(step_m))
    az = np.abs(np.nan_to_num(z))
    ab = np.abs(np.nan_to_num(step_m))
    core = gate & (az >= z_on) & (ab >= min_step_m)
    keep = gate & (az >= z_off) & (ab >= 0.5 * min_step_m)
    K = z.shape[-1]
    left = np.where(core & (s > 0), ab, 0.0)
    right = np.where(core & (s < 0), ab, 0.0)
    r, w = max_run_samples, sidelobe_samples
    own_l, own_r = _centred_any_max(left, r), _centred_any_max(right, r)
    opp_l, opp_r = _centred_any_max(right, w), _centred_any_max(left, w)  # opposite of a left: right
    lobe = np.where(s > 0, own_l < sidelobe_ratio * opp_l, own_r < sidelobe_ratio * opp_r)
    out = np.zeros(z.shape, dtype=np.int8)
    seeds = core & ~lobe
    if not seeds.any():
        return out
    out2, s2, keep2 = out.reshape(-1, K), s.reshape(-1, K), keep.reshape(-1, K)
    for i, k in np.argwhere(seeds.reshape(-1, K)).tolist():  # each row in increasing k, as one track
        o, si, kp = out2[i], s2[i], keep2[i]
        sgn = int(si[k])
        a = k
        while a - 1 >= max(0, k - r) and kp[a - 1] and si[a - 1] == sgn and o[a - 1] != -sgn:
            a -= 1
        b = k
        while b + 1 < min(K, k + r + 1) and kp[b + 1] and si[b + 1] == sgn and o[b + 1] != -sgn:
            b += 1
        o[a : b + 1] = sgn
    return out


def split_double_runs(lane: np.ndarray, xy: np.ndarray, half: int, side: int, double_step_m: float,
                      min_samples: int = 4) -> np.ndarray:
    """Split a lane-change run that moves two lanes into two lane changes ((K,) copy of ``lane``; or
    ``lane`` (n, K) with ``xy`` (n, K, 2), each row alone).

    Two lane changes the same way in a row (a weave's return and its change to the other side, 3.5 s
    apart) make one run of steps. Its lateral displacement ``D`` is taken across the whole run: the mean
    of the ``side`` samples after its end less the mean of the ``side`` samples before its start, on the
    left normal of the road chord ``p[m + half] - p[m - half]`` about its middle sample m. A run of at
    least ``min_samples`` with ``|D| >= double_step_m`` (0: never) moving its own way is two lane
    changes: its middle sample is cleared, leaving two runs.
    """
    out = lane.copy()
    if double_step_m <= 0.0:
        return out
    if out.ndim == 2:
        for i in np.flatnonzero(out.any(axis=1)):
            out[i] = split_double_runs(out[i], xy[i], half, side, double_step_m, min_samples)
        return out
    p = np.asarray(xy, float)
    K = out.shape[0]
    edges = np.flatnonzero(np.diff(np.concatenate([[0], out, [0]])) != 0)
    for a, b in zip(edges[:-1], edges[1:], strict=True):  # run [a, b)
        sgn = int(out[a])
        if sgn == 0 or b - a < min_samples or a - side < 0 or b + side > K:
            continue
        m = (a + b - 1) // 2
        lo, hi = max(0, m - half), min(K - 1, m + half)
        chord = p[hi] - p[lo]
        nc = np.linalg.norm(chord)
        if nc < 1e-6:
            continue
        nrm = np.array([-chord[1], chord[0]]) / nc
        d = float((p[b : b + side].mean(axis=0) - p[a - side : a].mean(axis=0)) @ nrm)
        if d * sgn >= double_step_m:
            out[m] = 0
    return out


def _lateral_steps_many(p: np.ndarray, Pp: np.ndarray | None, Pv: np.ndarray | None, dt: np.ndarray, lc,
                        half: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """groundlink.maths.lateral.lateral_steps of each track (row) alone: step_m, z, heading_change_rad
    (n, K). One track is one call; n tracks of one sampling interval are one call on their rows laid end
    to end (each row about its own mean position: the statistic is a difference of positions), the
    samples whose centred window reaches into a neighbouring row set to NaN as a track's first and last
    ``half`` samples are."""
    n, K = p.shape[:2]

    def call(xy, P, V, d):
        ev = lateral_steps(xy, P, half, lc.exclude_samples, lc.gap_samples, lc.side_samples,
                           lc.error_inflation, lc.position_sigma_m, V, lc.error_correlation_s, d)
        return ev.step_m, ev.z, ev.heading_change_rad

    if n == 1:
        return tuple(a[None] for a in call(p[0], None if Pp is None else Pp[0], None if Pv is None else Pv[0],
                                           float(dt[0])))
    out = [np.full((n, K), np.nan) for _ in range(3)]
    inside = np.zeros(K, dtype=bool)
    inside[half : K - half] = True
    for d in np.unique(dt):
        rows = np.flatnonzero(dt == d)
        xy = (p[rows] - p[rows].mean(axis=1, keepdims=True)).reshape(-1, 2)
        P = None if Pp is None else Pp[rows].reshape(-1, 2, 2)
        V = None if Pv is None else Pv[rows].reshape(-1, 2, 2)
        for o, v in zip(out, call(xy, P, V, float(d)), strict=True):
            o[rows] = np.where(inside, v.reshape(rows.size, K), np.nan)
    return out[0], out[1], out[2]


def _classify_significance(t, p, profile, states, covs) -> np.ndarray:
    """The significance method (module docstring) of n tracks (rows) at once: t (n, K), p (n, K, 2),
    states (n, K, 6) or None, covs (n, K, 6, 6) or None -> (n, K) int8."""
    n, K = t.shape
    for name, a in (("states", states), ("covs", covs)):
        if a is not None and not np.isfinite(a).all():
            raise ValueError(f"{name}: must be finite")
    fw = profile.forward
    if states is not None:
        vel = states[..., [1, 4]]
        acc = states[..., [2, 5]]
    else:
        vel, acc = sample_kinematics(t, p, profile.window.samples, profile.window.virtual_factor)
    if covs is not None:
        Pv = covs[..., [1, 4], :][..., [1, 4]]
        Pa = covs[..., [2, 5], :][..., [2, 5]]
        Pp = covs[..., [0, 3], :][..., [0, 3]]
    else:
        Pv = np.broadcast_to(np.eye(2) * fw.velocity_sigma_mps**2, (n, K, 2, 2))
        Pa = np.broadcast_to(np.eye(2) * fw.accel_sigma_mps2**2, (n, K, 2, 2))
        Pp = None
    speed, _, a_f = driving_quantities(vel, acc)
    ok = speed > _EPS
    vhat = np.where(ok[..., None], vel / np.where(ok, speed, 1.0)[..., None], np.array([1.0, 0.0]))
    nhat = np.stack([-vhat[..., 1], vhat[..., 0]], axis=-1)
    speed_std = np.sqrt(np.einsum("nkc,nkcd,nkd->nk", vhat, Pv, vhat))
    cross_std = np.sqrt(np.einsum("nkc,nkcd,nkd->nk", nhat, Pv, nhat))
    af_std = np.sqrt(np.einsum("nkc,nkcd,nkd->nk", vhat, Pa, vhat))
    heading = np.unwrap(np.arctan2(vel[..., 1], vel[..., 0]), axis=-1)
    heading_std = cross_std / np.maximum(speed, 0.1)

    # forward modes from significant a_f signs over the trailing window: only + (or none) 4, only - 5,
    # both 6 when the first nonzero sign is + else 3
    sig = np.where(np.abs(a_f) > np.maximum(fw.deadband_mps2, fw.sigma * af_std), np.sign(a_f), 0.0)
    pos, neg, first = _trailing_signs(sig, fw.window_samples)
    modes = np.where(~neg, ACCELERATING, np.where(~pos, DECELERATING,
                                                  np.where(first > 0, CLOSING_GAP, WIDENING_GAP)))
    modes = modes.astype(np.int8)

    # lane changes: steps of the lateral offset from the local road line (groundlink.maths.lateral)
    lc = profile.lane_change
    half = lc.window_samples // 2
    dt = np.median(np.diff(t, axis=1), axis=1) if K > 1 else np.full(n, 0.5)
    step_m, z, heading_change = _lateral_steps_many(p, Pp, Pv if covs is not None else None, dt, lc, half)
    # turns first: a lane change is not looked for in a window that holds a turn
    tn = profile.turn
    lag = tn.window_samples - 1
    turn = np.zeros((n, K), dtype=bool)
    d_heading = np.zeros((n, K))
    if lag < K:
        d_std = np.full((n, K), np.inf)
        d_heading[:, lag:] = heading[:, lag:] - heading[:, :-lag] if lag else 0.0
        before = heading_std[:, :-lag] if lag else heading_std[:, lag:]
        d_std[:, lag:] = np.hypot(heading_std[:, lag:], before)
        fast = _trailing_min(speed, tn.window_samples) >= tn.min_speed_mps
        turn = fast & (np.abs(d_heading) >= np.maximum(np.radians(tn.heading_change_deg), tn.sigma * d_std))
    span = 2 * half + 1
    turn_near = _centred_any(turn, half)
    min_speed_lc = -_centred_any_max(-speed, half)
    bend = np.abs(np.nan_to_num(heading_change, nan=np.inf))
    straight = bend <= np.radians(lc.max_heading_change_deg)
    gate = straight & (min_speed_lc >= lc.min_speed_mps) & ~turn_near & (span <= K)
    lane = lane_change_runs(step_m, z, gate, lc.min_step_m, lc.z_on, lc.z_off, lc.sidelobe_samples,
                            lc.sidelobe_ratio, lc.max_run_samples)
    lane = split_double_runs(lane, p, half, lc.side_samples, lc.double_step_m)
    modes[lane > 0] = LEFT_LANE_CHANGE
    modes[lane < 0] = RIGHT_LANE_CHANGE

    modes[turn] = np.where(d_heading[turn] > 0, LEFT_TURN, RIGHT_TURN)

    # stopping
    st = profile.stop
    u = _trailing_min(speed, st.window_samples)
    noise_thr = np.minimum(st.sigma * _trailing_min(speed_std, st.window_samples), st.max_speed_mps)
    stop_thr = np.maximum(st.speed_mps, noise_thr)
    modes[u < stop_thr] = STOPPING
    return modes
