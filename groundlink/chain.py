"""The ground link's chain from track estimates onward, shared by ``classify`` and the live ground link.

    (a) positions only (a CSV of track estimates)      (b) fused state + covariance (the live path)
        grid -> Singer Kalman filter -> RTS                 RTS / fixed-lag over the fused estimates
                           \\                                  /
                            smoothed track  t_s (K,), x (K, 6), P (K, 6, 6)
                                          |
              groundlink.recognition.recognise (window fit / significance classifier, modes 0-8,
                                          |    mode strings, matching, behaviour rules)
                            alert extraction (one alert per (track, behaviour) at its first appearance)

Path (a) (:func:`smooth_position_tracks`). Positions arrive at 2 Hz nominal with some jitter, gaps and
no velocities. Each track stretch is put on the nominal grid ``T`` (:func:`grid_segments`): a row goes to
the grid step nearest to it, its offset ``delta`` from that step is kept (a row off its grid by more than
``T / 4`` re-anchors the grid there, so a drifting clock is followed), a gap longer than ``max_gap_s``
splits the track into independent segments, and a shorter gap leaves grid steps without a row (the filter
predicts over them: NaN-fill). A Singer Kalman filter (payload.maths.singer, eq. 1-9; ERRATA 4-5) runs on
the grid, vectorised over all segments of a batch; a row's offset is absorbed by comparing it with the
predicted position at its own time, ``p + v delta + a delta^2 / 2`` (the measurement is of the state at
``t_k + delta``, H F(delta) to second order in delta, delta <= T / 4). The filter starts from the first
row alone: position = the row (covariance R), velocity 0 +- ``INITIAL_SPEED_SIGMA_MPS``, acceleration
0 +- sigma_m (the Singer stationary std), so the smoother gives an estimate at every row (eq. 7's
three-point start would give none for the first two). RTS smoothing (groundlink.maths.smoothing, ERRATA
8) follows; the segments of one batch are padded to the batch's length with copies of their last
estimate and F = I, Q = 0, which leaves the smoothed real steps exactly as a smoother of each segment
alone would (x_s = x_f and P_s = P_f through the padding).

Measurement covariance R per row (:func:`position_covariances`): ``sxx, sxy, syy`` (m^2) when given,
else ``sigma_x, sigma_y`` (m, uncorrelated), else ``sigma`` (m, both axes), else
``DEFAULT_POSITION_SIGMA_M`` = 4 m: the CI-fused position error of Table 1 (mean |error| ~3.1 m per axis,
sigma = mean |e| / sqrt(2 / pi) ~ 3.9 m), since a CSV of track estimates is most often the fused tracks.

Path (b) (:func:`smooth_estimates`): the fused tracks already are Kalman/CI estimates; they are smoothed
directly (RTS, or fixed-lag with ``lag``), F and Q from each step's own interval. :class:`LiveTrack`
and :func:`live_step` run it incrementally for the live ground link.

Alerts (:func:`extract_alerts`): recognise() lists a behaviour at every sample where its rule holds; an
alert is raised where a (track, behaviour) first appears, again only after it has been absent for more
than ``min_absence_s`` (0: for at least one sample), or when it comes back at a higher level while still
present. Each alert holds track_id, t, behaviour, level, x, y (the smoothed position, ENU m) and the
rule's evidence.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from groundlink.behaviours import LEVELS, Library, Raised, load_library
from groundlink.maths.modes import decision_lag_samples
from groundlink.maths.smoothing import fixed_lag_smooth, rts_smooth
from groundlink.profile import Profile, load_profile
from groundlink.recognition import Recognition, recognise
from payload.maths.singer import (
    DEFAULT_ALPHA,
    DEFAULT_SIGMA_M,
    DEFAULT_T_S,
    singer_process_noise,
    singer_transition,
)

DEFAULT_POSITION_SIGMA_M = 4.0  # m: the CI-fused error of Table 1 (module docstring)
DEFAULT_MAX_GAP_S = 3.0  # s: longer gaps split a track into segments (up to 5 missing samples bridged)
INITIAL_SPEED_SIGMA_MPS = 20.0  # m/s: the speed prior of a track's first row (town and arterial traffic)
JITTER_FRACTION = 0.25  # a row within T / 4 of its grid step keeps the grid; further, it re-anchors it
BATCH_SAMPLES = 100_000  # grid steps per filter batch (memory: ~29 MB per (n, K, 6, 6) array)
_LEVEL_RANK = {lvl: i for i, lvl in enumerate(LEVELS)}


# ----------------------------------------------------------------------------------------------- data


@dataclass(frozen=True)
class SmoothedTrack:
    """A smoothed track: ``t_s`` (K,) times, ``x`` (K, 6) states [x, vx, ax, y, vy, ay], ``P`` (K, 6, 6)."""

    t_s: np.ndarray
    x: np.ndarray
    P: np.ndarray

    @property
    def xy(self) -> np.ndarray:
        """(K, 2) smoothed positions, ENU m."""
        return self.x[:, [0, 3]]

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


@dataclass(frozen=True)
class GridSegment:
    """One stretch of a track on the nominal grid (:func:`grid_segments`).

    Attributes:
        rows: (J,) indices of its rows in the caller's (time-sorted) arrays.
        step: (J,) strictly increasing grid step of each row, 0 for the first.
        delta_s: (J,) each row's time minus its grid step's time (|delta| <= T / 4).
        t0_s: the grid's time at step 0 (the first row's time); step k is at ``t0_s + k T``.
    """

    rows: np.ndarray
    step: np.ndarray
    delta_s: np.ndarray
    t0_s: float

    @property
    def n_steps(self) -> int:
        return int(self.step[-1]) + 1


@dataclass(frozen=True)
class PositionTrack:
    """The input of path (a) for one segment: its grid, ``z`` (J, 2) positions and ``R`` (J, 2, 2)."""

    grid: GridSegment
    z: np.ndarray
    R: np.ndarray


@dataclass(frozen=True)
class Alert:
    """One alert: a behaviour of a track at its first appearance (or re-appearance / escalation)."""

    track_id: str
    t_s: float
    behaviour: str
    level: str
    x_m: float
    y_m: float
    evidence: dict = field(default_factory=dict)

    def as_record(self) -> dict:
        """The JSON object of ALERTS.jsonl: track_id, t, behaviour, level, x, y, evidence."""
        return {"track_id": self.track_id, "t": self.t_s, "behaviour": self.behaviour, "level": self.level,
                "x": round(self.x_m, 3), "y": round(self.y_m, 3), "evidence": self.evidence}


@dataclass(frozen=True)
class AlertState:
    """Per behaviour name: the level last alerted and since when it is absent (None: present at the
    last sample seen). Read-only; :func:`extract_alerts` returns a new one."""

    behaviours: tuple[tuple[str, str, float | None], ...] = ()

    def as_dict(self) -> dict[str, tuple[str, float | None]]:
        return {b: (lvl, since) for b, lvl, since in self.behaviours}


# ----------------------------------------------------------------------------------- path (a): grid


def grid_segments(
    t_s: np.ndarray, T: float = DEFAULT_T_S, max_gap_s: float = DEFAULT_MAX_GAP_S
) -> list[GridSegment]:
    """Put one track's sorted row times on the nominal grid (module docstring).

    Args:
        t_s: (J,) row times, s, with every interval >= T / 2 (the caller refuses closer rows).
        T: nominal sampling interval, s (2 Hz: 0.5).
        max_gap_s: an interval longer than this starts a new segment.
    Returns:
        The segments, in time order; every row belongs to exactly one.
    Raises:
        ValueError: on non-finite times or an interval below T / 2.
    """
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t_s has shape {t.shape}: expected (J,)")
    if not np.isfinite(t).all():
        raise ValueError("t_s: must be finite")
    if not (T > 0 and max_gap_s >= T):
        raise ValueError(f"T={T!r}, max_gap_s={max_gap_s!r}: need T > 0 and max_gap_s >= T")
    if t.size == 0:
        return []
    dt = np.diff(t)
    if dt.size and dt.min() < T / 2 - 1e-9:
        i = int(np.argmin(dt))
        raise ValueError(f"t_s[{i + 1}]={float(t[i + 1])!r}: only {dt[i]:.3f} s after the previous row "
                         f"(need >= {T / 2} s)")
    cuts = np.concatenate([[0], np.flatnonzero(dt > max_gap_s + 1e-9) + 1, [t.size]])
    tol = JITTER_FRACTION * T
    out = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        ts = t[a:b]
        step = np.rint((ts - ts[0]) / T).astype(np.int64)
        delta = ts - (ts[0] + step * T)
        if np.abs(delta).max() > tol or (step.size > 1 and np.diff(step).min() < 1):
            step, delta = _reanchored(ts, T, tol)
        out.append(GridSegment(np.arange(a, b), step, delta, float(ts[0])))
    return out


def _reanchored(ts: np.ndarray, T: float, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Grid steps with re-anchoring where a row is more than ``tol`` off the current anchor's grid.

    After a re-anchoring the grid time of step k is still ``t0 + k T`` for the algorithms; the row's
    offset from it is measured from the new anchor (the clock drifted by less than T / 2 since).
    """
    step = np.zeros(ts.size, dtype=np.int64)
    delta = np.zeros(ts.size)
    anchor_t, anchor_k = ts[0], 0
    for i in range(1, ts.size):
        k = anchor_k + int(round((ts[i] - anchor_t) / T))
        d = ts[i] - (anchor_t + (k - anchor_k) * T)
        if abs(d) > tol or k <= step[i - 1]:
            k = int(step[i - 1] + max(1, round((ts[i] - ts[i - 1]) / T)))
            anchor_t, anchor_k, d = ts[i], k, 0.0
        step[i], delta[i] = k, d
    return step, delta


def position_covariances(
    n: int,
    sxx: np.ndarray | None = None,
    sxy: np.ndarray | None = None,
    syy: np.ndarray | None = None,
    sigma_x: np.ndarray | None = None,
    sigma_y: np.ndarray | None = None,
    sigma: np.ndarray | None = None,
    default_sigma_m: float = DEFAULT_POSITION_SIGMA_M,
) -> np.ndarray:
    """Measurement covariances (n, 2, 2) of position estimates, from the first columns given of
    ``sxx, sxy, syy`` (m^2), ``sigma_x, sigma_y`` (m), ``sigma`` (m), else ``default_sigma_m``.

    Raises:
        ValueError: naming the column when a value is not finite, a std is not > 0 or a covariance is
            not positive definite (first offending row index).
    """
    R = np.zeros((n, 2, 2))
    if sxx is not None or syy is not None or sxy is not None:
        if sxx is None or syy is None:
            raise ValueError("sxx, syy: both are needed when covariance columns are given (sxy optional)")
        a, c = np.asarray(sxx, float), np.asarray(syy, float)
        b = np.zeros(n) if sxy is None else np.asarray(sxy, float)
        for name, v in (("sxx", a), ("sxy", b), ("syy", c)):
            _finite_col(name, v)
        bad = ~((a > 0) & (c > 0) & (a * c - b * b > 0))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"sxx, sxy, syy = {float(a[i])!r}, {float(b[i])!r}, {float(c[i])!r} (row {i}): "
                             "not positive definite")
        R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = a, b, b, c
        return R
    if sigma_x is not None or sigma_y is not None:
        if sigma_x is None or sigma_y is None:
            raise ValueError("sigma_x, sigma_y: both are needed when one is given")
        sx, sy = np.asarray(sigma_x, float), np.asarray(sigma_y, float)
    elif sigma is not None:
        sx = sy = np.asarray(sigma, float)
    else:
        if not (math.isfinite(default_sigma_m) and default_sigma_m > 0):
            raise ValueError(f"default_sigma_m={default_sigma_m!r}: must be a finite number > 0 (m)")
        sx = sy = np.full(n, float(default_sigma_m))
    for name, v in (("sigma_x", sx), ("sigma_y", sy)):
        _finite_col(name, v)
        if (v <= 0).any():
            i = int(np.flatnonzero(v <= 0)[0])
            raise ValueError(f"{name}={float(v[i])!r} (row {i}): a standard deviation must be > 0 (m)")
    R[:, 0, 0], R[:, 1, 1] = sx**2, sy**2
    return R


def _finite_col(name: str, v: np.ndarray) -> None:
    if not np.isfinite(v).all():
        i = int(np.flatnonzero(~np.isfinite(v))[0])
        raise ValueError(f"{name}={float(v[i])!r} (row {i}): must be finite")


# ------------------------------------------------------------------------- path (a): filter + smooth


def smooth_position_tracks(
    tracks: Sequence[PositionTrack],
    T: float = DEFAULT_T_S,
    alpha: float = DEFAULT_ALPHA,
    sigma_m: float = DEFAULT_SIGMA_M,
    batch_samples: int = BATCH_SAMPLES,
) -> list[SmoothedTrack]:
    """Singer Kalman filter + RTS of many position tracks on their grids, vectorised over each batch.

    Args:
        tracks: the segments with their positions z (J, 2) and covariances R (J, 2, 2).
        T, alpha, sigma_m: the Singer model (eq. 2-3; payload.maths.singer defaults).
        batch_samples: segments are filtered together, longest first, up to this many grid steps a batch.
    Returns:
        One :class:`SmoothedTrack` per input, over all its grid steps ``0 .. step[-1]`` (t_s = t0 + k T).
    """
    F, Q = singer_transition(T, alpha), singer_process_noise(T, alpha, sigma_m)
    lengths = np.array([tr.grid.n_steps for tr in tracks], dtype=np.int64)
    order = np.argsort(-lengths, kind="stable")
    out: list[SmoothedTrack | None] = [None] * len(tracks)
    i = 0
    while i < len(order):
        L = int(lengths[order[i]])
        j = i + 1
        while j < len(order) and (j - i + 1) * L <= batch_samples and lengths[order[j]] * 2 >= L:
            j += 1
        idx = order[i:j]
        xs, Ps = _filter_smooth_batch([tracks[k] for k in idx], L, F, Q, T, sigma_m)
        for b, k in enumerate(idx):
            n_k = int(lengths[k])
            t = tracks[k].grid.t0_s + T * np.arange(n_k)
            out[k] = SmoothedTrack(t, xs[b, :n_k].copy(), Ps[b, :n_k].copy())
        i = j
    return out  # type: ignore[return-value]


def _filter_smooth_batch(batch: list[PositionTrack], L: int, F, Q, T: float, sigma_m: float):
    n = len(batch)
    z = np.zeros((n, L, 2))
    R = np.broadcast_to(np.eye(2), (n, L, 2, 2)).copy()
    delta = np.zeros((n, L))
    has = np.zeros((n, L), dtype=bool)
    lengths = np.empty(n, dtype=np.int64)
    for b, tr in enumerate(batch):
        s = tr.grid.step
        z[b, s], R[b, s], delta[b, s], has[b, s] = tr.z, tr.R, tr.grid.delta_s, True
        lengths[b] = tr.grid.n_steps
    x = np.zeros((n, 6))
    x[:, 0], x[:, 3] = z[:, 0, 0], z[:, 0, 1]
    P = np.zeros((n, 6, 6))
    P[:, 0, 0], P[:, 0, 3] = R[:, 0, 0, 0], R[:, 0, 0, 1]
    P[:, 3, 0], P[:, 3, 3] = R[:, 0, 1, 0], R[:, 0, 1, 1]
    P[:, 1, 1] = P[:, 4, 4] = INITIAL_SPEED_SIGMA_MPS**2
    P[:, 2, 2] = P[:, 5, 5] = sigma_m**2
    xs = np.empty((n, L, 6))
    Ps = np.empty((n, L, 6, 6))
    xs[:, 0], Ps[:, 0] = x, P
    FT = F.T
    pos = [0, 3]
    for k in range(1, L):
        active = k < lengths
        xp = x @ FT  # eq. 8
        Pp = F @ P @ FT + Q
        Pp = 0.5 * (Pp + np.swapaxes(Pp, 1, 2))
        d = delta[:, k, None]
        zc = z[:, k] - d * xp[:, [1, 4]] - 0.5 * d * d * xp[:, [2, 5]]  # row at t_k + delta (docstring)
        x, P = _position_update(xp, Pp, zc, R[:, k], pos)  # eq. 9
        upd = has[:, k] & active
        x = np.where(upd[:, None], x, np.where(active[:, None], xp, xs[:, k - 1]))
        P = np.where(upd[:, None, None], P, np.where(active[:, None, None], Pp, Ps[:, k - 1]))
        xs[:, k], Ps[:, k] = x, P
    pad = np.arange(L)[None, :] >= lengths[:, None]  # (n, L): padded steps (F = I, Q = 0: exact)
    Fs = np.broadcast_to(F, (n, L, 6, 6)).copy()
    Qs = np.broadcast_to(Q, (n, L, 6, 6)).copy()
    Fs[pad] = np.eye(6)
    Qs[pad] = 0.0
    return rts_smooth(xs, Ps, Fs, Qs)


def _position_update(xp, Pp, z, R, pos) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update by a position measurement, every track at once (eq. 9 with H = eq. 4's).

    ``S = P[pos, pos] + R`` (2 x 2, inverted in closed form), ``K = P[:, pos] S^-1``,
    ``x = x + K (z - x[pos])``, ``P = P - K S K^T`` (symmetrised). Same as
    payload.maths.kalman.kalman_update for this H (the tests compare), at a fraction of its cost.
    """
    PHt = Pp[:, :, pos]  # (n, 6, 2)
    S = PHt[:, pos, :] + R
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    Si = np.empty_like(S)
    Si[:, 0, 0], Si[:, 1, 1] = S[:, 1, 1] / det, S[:, 0, 0] / det
    Si[:, 0, 1], Si[:, 1, 0] = -S[:, 0, 1] / det, -S[:, 1, 0] / det
    G = PHt @ Si
    x = xp + (G @ (z - xp[:, pos])[:, :, None])[:, :, 0]
    P = Pp - G @ np.swapaxes(PHt, 1, 2)
    return x, 0.5 * (P + np.swapaxes(P, 1, 2))


# ---------------------------------------------------------------------------- path (b): fused tracks


def _transitions(t_s: np.ndarray, alpha: float, sigma_m: float) -> tuple[np.ndarray, np.ndarray]:
    """F[k], Q[k] (K, 6, 6) from step k-1 to k (F[0] = I, Q[0] = 0, unused), one per distinct interval."""
    K = t_s.shape[0]
    F = np.empty((K, 6, 6))
    Q = np.empty((K, 6, 6))
    F[0], Q[0] = np.eye(6), 0.0
    dt = np.round(np.diff(t_s), 6)
    for d in np.unique(dt):
        sel = np.flatnonzero(dt == d) + 1
        F[sel] = singer_transition(float(d), alpha)
        Q[sel] = singer_process_noise(float(d), alpha, sigma_m)
    return F, Q


def smooth_estimates(
    t_s: np.ndarray,
    x_f: np.ndarray,
    P_f: np.ndarray,
    alpha: float = DEFAULT_ALPHA,
    sigma_m: float = DEFAULT_SIGMA_M,
    lag: int | None = None,
) -> SmoothedTrack:
    """Smooth one track of fused (CI) filtered estimates (path b): RTS, or fixed-lag with ``lag`` samples.

    Args:
        t_s: (K,) strictly increasing times, s.
        x_f: (K, 6) filtered states [x, vx, ax, y, vy, ay]; P_f: (K, 6, 6) their covariances.
        alpha, sigma_m: the Singer model of the trackers (F and Q from each interval, eq. 2-3).
        lag: None for the fixed-interval RTS smoother, else the fixed lag in samples.
    """
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"t_s has shape {t.shape}: expected (K,) with K >= 1")
    if t.size > 1 and not (np.diff(t) > 0).all():
        i = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise ValueError(f"t_s[{i}]={float(t[i])!r}: times must be strictly increasing "
                         f"(previous {float(t[i - 1])!r})")
    F, Q = _transitions(t, alpha, sigma_m)
    x, P = rts_smooth(x_f, P_f, F, Q) if lag is None else fixed_lag_smooth(x_f, P_f, F, Q, lag)
    return SmoothedTrack(t, x, P)


# ----------------------------------------------------------------------------- recognition + alerts


def recognise_track(
    track: SmoothedTrack, profile: Profile | str = "default", behaviours: Library | str = "default"
) -> Recognition:
    """recognise() on a smoothed track, with its states and covariances."""
    return recognise(track.t_s, track.xy, profile, behaviours, track.x, track.P)


def extract_alerts(
    track_id: str,
    t_s: np.ndarray,
    xy: np.ndarray,
    raised: Sequence[Sequence[Raised]],
    state: AlertState | None = None,
    min_absence_s: float = 0.0,
) -> tuple[list[Alert], AlertState]:
    """Alerts from the behaviours raised per sample (module docstring).

    Args:
        track_id: the track's id.
        t_s: (K,) sample times; xy: (K, 2) positions reported with the alert.
        raised: K lists of Raised (recognise()'s ``raised``).
        state: the state after the previous samples of this track (None: a new track).
        min_absence_s: a behaviour is alerted again only after an absence longer than this.
    Returns:
        (alerts in time order, the new state).
    """
    t = np.asarray(t_s, dtype=float)
    if len(raised) != t.shape[0] or np.shape(xy) != (t.shape[0], 2):
        raise ValueError(f"t_s {t.shape}, xy {np.shape(xy)}, raised ({len(raised)}): need K, (K, 2), K")
    st = dict((state or AlertState()).as_dict())
    alerts: list[Alert] = []
    present_before = {b for b, (_, since) in st.items() if since is None}
    for k, per in enumerate(raised):
        if not per and not present_before:
            continue
        tk = float(t[k])
        present: dict[str, Raised] = {}
        for r in per:
            if r.name not in present or _LEVEL_RANK[r.level] > _LEVEL_RANK[present[r.name].level]:
                present[r.name] = r
        for name, r in present.items():
            prev = st.get(name)
            new = prev is None or (prev[1] is not None and tk - prev[1] > min_absence_s)
            if new or _LEVEL_RANK[r.level] > _LEVEL_RANK[prev[0]]:
                alerts.append(Alert(track_id, tk, name, r.level, float(xy[k][0]), float(xy[k][1]),
                                    dict(r.evidence)))
                st[name] = (r.level, None)
            elif prev[1] is not None:
                st[name] = (prev[0], None)
        for name in present_before - present.keys():
            st[name] = (st[name][0], tk)
        present_before = set(present)
    return alerts, AlertState(tuple((b, lvl, since) for b, (lvl, since) in st.items()))


def track_alerts(
    track_id: str,
    track: SmoothedTrack,
    profile: Profile | str = "default",
    behaviours: Library | str = "default",
    min_absence_s: float = 0.0,
) -> tuple[Recognition, list[Alert]]:
    """recognise_track + extract_alerts of one whole track (offline)."""
    rec = recognise_track(track, profile, behaviours)
    alerts, _ = extract_alerts(track_id, track.t_s, track.xy, rec.raised, None, min_absence_s)
    return rec, alerts


# ------------------------------------------------------------------------------ live (incremental)


@dataclass(frozen=True)
class LiveConfig:
    """Settings of the incremental chain (:func:`live_step`).

    ``history_samples``: fused estimates kept per track (0: derived, the longest rule window plus the
    classifier's windows and decision lag); ``every_samples``: recognition reruns after this many new
    estimates (it costs about the history's length each time); the decision lag of the profile
    (:func:`groundlink.maths.modes.decision_lag_samples`) plus ``smoother_lag_samples`` holds back
    the decision on the newest samples, which are decided once their later data have arrived.
    """

    profile: Profile
    behaviours: Library
    alpha: float = DEFAULT_ALPHA
    sigma_m: float = DEFAULT_SIGMA_M
    every_samples: int = 4
    smoother_lag_samples: int = 4
    history_samples: int = 0
    min_absence_s: float = 0.0

    @classmethod
    def load(cls, profile: Profile | str = "default", behaviours: Library | str = "default",
             **kw) -> LiveConfig:
        prof = profile if isinstance(profile, Profile) else load_profile(profile)
        lib = behaviours if isinstance(behaviours, Library) else load_library(behaviours)
        return cls(prof, lib, **kw)

    @property
    def hold_samples(self) -> int:
        """Newest samples left undecided at each run."""
        return decision_lag_samples(self.profile) + self.smoother_lag_samples

    @property
    def history(self) -> int:
        if self.history_samples > 0:
            return self.history_samples
        p = self.profile
        classifier = max(p.window.samples, p.lane_change.window_samples, p.turn.window_samples,
                         p.stop.window_samples, p.forward.window_samples)
        rules = max((r.window for r in self.behaviours.rules), default=1)
        return rules + classifier + self.hold_samples + self.every_samples + 1


@dataclass(frozen=True)
class LiveTrack:
    """One track's incremental state: the last fused estimates (``t_s`` (j,), ``x_f`` (j, 6),
    ``P_f`` (j, 6, 6)), the newest decided time, new estimates since the last run, the alert state."""

    track_id: str
    t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    x_f: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    P_f: np.ndarray = field(default_factory=lambda: np.zeros((0, 6, 6)))
    decided_t_s: float = -math.inf
    pending: int = 0
    alerts: AlertState = field(default_factory=AlertState)


def live_step(
    track: LiveTrack, t_s: float, x_f: np.ndarray, P_f: np.ndarray, config: LiveConfig
) -> tuple[LiveTrack, list[Alert]]:
    """Add one fused estimate of a track; every ``config.every_samples`` estimates, smooth the kept
    history (RTS: each sample given all data so far), recognise it and return the alerts of the samples
    decided now (those older than ``config.hold_samples``). State in, state out."""
    x_new = np.asarray(x_f, dtype=float).reshape(1, 6)
    P_new = np.asarray(P_f, dtype=float).reshape(1, 6, 6)
    if track.t_s.size and not float(t_s) > track.t_s[-1]:
        raise ValueError(f"t_s={float(t_s)!r}: must be after the track's previous estimate at "
                         f"{float(track.t_s[-1])!r}")
    keep = config.history - 1
    tr = replace(track, t_s=np.append(track.t_s[-keep:], float(t_s)),
                 x_f=np.concatenate([track.x_f[-keep:], x_new]),
                 P_f=np.concatenate([track.P_f[-keep:], P_new]),
                 pending=track.pending + 1)
    if tr.pending < config.every_samples:
        return tr, []
    return _live_run(tr, config, final=False)


def live_flush(track: LiveTrack, config: LiveConfig) -> tuple[LiveTrack, list[Alert]]:
    """At the end of a track (deleted, or the end of a record): decide every sample left."""
    if track.t_s.size == 0:
        return track, []
    return _live_run(track, config, final=True)


def _live_run(tr: LiveTrack, config: LiveConfig, final: bool) -> tuple[LiveTrack, list[Alert]]:
    sm = smooth_estimates(tr.t_s, tr.x_f, tr.P_f, config.alpha, config.sigma_m)
    rec = recognise_track(sm, config.profile, config.behaviours)
    K = len(sm)
    last = K - 1 if final else K - 1 - config.hold_samples
    first = int(np.searchsorted(sm.t_s, tr.decided_t_s, side="right"))
    if last < first:
        return replace(tr, pending=0), []
    sl = slice(first, last + 1)
    alerts, st = extract_alerts(tr.track_id, sm.t_s[sl], sm.xy[sl], rec.raised[sl], tr.alerts,
                                config.min_absence_s)
    return replace(tr, decided_t_s=float(sm.t_s[last]), pending=0, alerts=st), alerts
