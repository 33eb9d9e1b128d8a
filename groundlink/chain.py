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
directly (RTS, or fixed-lag with ``lag``), F and Q from each step's own interval. :class:`LiveTrack`,
:func:`live_steps` and :func:`live_flushes` run the chain incrementally for the live ground link at a cost
per estimate independent of the track's age, batched across the tracks of a fused batch (:func:`live_step`,
:func:`live_flush`: one track): fixed-lag smoothing, each sample's mode decided once and kept, each rule
over its own window (:func:`required_history_samples`; the "live" section below); the results equal the
offline chain on the fixed-lag smoothed track (``smooth_estimates(..., lag=S)``).

Alerts (:func:`extract_alerts`): recognise() lists a behaviour at every sample where its rule holds; an
alert is raised where a (track, behaviour) first appears, again only after it has been absent for more
than ``min_absence_s`` (0: for at least one sample), or when it comes back at a higher level while still
present. Each alert holds track_id, t, behaviour, level, x, y (the smoothed position, ENU m) and the
rule's evidence.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from groundlink.behaviours import LEVELS, Kinematics, Library, Raised, load_library
from groundlink.behaviours.evaluate import evidence_labels, evidence_value, window_condition
from groundlink.behaviours.features import sample_intervals_s, window_values
from groundlink.maths.matching import collapse_runs, is_subsequence, mode_string
from groundlink.maths.modes import classify_many, decision_lag_samples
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


@functools.lru_cache(maxsize=64)
def _singer_fq(dt: float, alpha: float, sigma_m: float) -> tuple[np.ndarray, np.ndarray]:
    F, Q = singer_transition(dt, alpha), singer_process_noise(dt, alpha, sigma_m)
    F.setflags(write=False)
    Q.setflags(write=False)
    return F, Q


def _transitions(t_s: np.ndarray, alpha: float, sigma_m: float) -> tuple[np.ndarray, np.ndarray]:
    """F[..., k], Q[..., k] (..., K, 6, 6) from step k-1 to k (F[..., 0] = I, Q[..., 0] = 0, unused) for
    times t_s (..., K): one track (K,) or n tracks of one length (n, K); one (cached) F, Q per distinct
    interval, rounded to 1e-6 s."""
    F = np.empty(t_s.shape + (6, 6))
    Q = np.empty(t_s.shape + (6, 6))
    F[..., 0, :, :], Q[..., 0, :, :] = np.eye(6), 0.0
    dt = np.round(np.diff(t_s, axis=-1), 6)
    F1, Q1 = F[..., 1:, :, :], Q[..., 1:, :, :]
    for d in np.unique(dt):
        sel = dt == d
        F1[sel], Q1[sel] = _singer_fq(float(d), float(alpha), float(sigma_m))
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
#
# The live chain decides each sample once, from data that no later estimate changes, so that its cost
# per estimate is bounded (independent of the track's age) and its results are those of the offline
# chain run on the whole track:
#
# - smoothing at a fixed lag S (``smoother_lag_samples``): the estimate of sample j given the fused
#   estimates up to j + S (groundlink.maths.smoothing.fixed_lag_smooth, "exactly RTS on j .. j + S"),
#   final once sample j + S has arrived; the offline equivalent is ``smooth_estimates(..., lag=S)``;
# - the mode of sample j once D = decision_lag_samples(profile) later smoothed samples exist, by the
#   classifier run over the trailing :func:`classifier_span_samples` smoothed samples (plus the D);
#   decided modes are kept, never recomputed;
# - the behaviours of sample j from the kept modes and smoothed kinematics of the rule's own window
#   (``rule.window`` samples ending at j), each rule evaluated over its window only. The one feature
#   not bounded by its window, ``stop_duration_s``, is carried: the kept stop duration of the window's
#   first sample enters through one virtual sample before it (outside every rule window). Conditions
#   that evaluate() computes at every sample of a window at a cost of (window) each (closest_return_m,
#   collapsed counts) are computed at the decided samples only, by the same definitions.
#
# Batched (:func:`live_steps`, what the ground link runs; 1,000 tracks at 2 Hz): the tracks of one fused
# batch take their estimate together, and those due to decide (every ``every_samples`` estimates; tracks
# that started at different times are due at different batches) are decided in one run
# (:func:`_live_runs`): one fixed-lag smoothing over (n, r, 6) for the tracks holding r raw estimates;
# one groundlink.maths.modes.classify_many over the tracks of one classifier span length (each row alone:
# groundlink.maths.lateral on the rows laid end to end, each about its own mean position); the rules at
# the decided samples only (:func:`_rules_raised`): a rule whose mode-string conditions cannot hold
# anywhere in a track's decided windows is skipped for that track (:func:`_may_hold`, exact), its
# features are computed at the remaining samples of all tracks at once (groundlink.behaviours.features.
# window_values over their windows laid end to end; stop_duration_s is the carried duration), the costly
# closest_return_m last and only where the others hold, its mode-string conditions last, on each sample's
# own window (groundlink.behaviours.evaluate.window_condition). Results equal the per-track chain's
# (tests/groundlink/test_batched_chain.py keeps it as the reference): the same decided samples, modes and
# alerts; evidence to float rounding (window sums over other tracks' samples too, limit (1) below). A run
# refused (ValueError: say a singular covariance) is run again track by track, refusing only the track at
# fault.
#
# Exactness (tests/groundlink/test_chain.py compares with the offline chain on long tracks, both
# profiles): the live modes, behaviours and alerts equal recognise() of the whole fixed-lag smoothed
# track at every sample, with three documented limits: (1) sums over a window (path length, heading
# change, speed mean) are differences of cumulative sums, started at the kept history's first sample
# live and at the track's first sample offline, so evidence values agree to ~1e-9, not bit for bit;
# (2) the classifier's reach back is taken as its reach ahead (the decision lag;
# classifier_span_samples): a lane-change run reaching further back than ahead would be cut at that span;
# (3) a track shorter than a rule's approximate-match width (5 samples) has its first decisions taken as
# if it were longer (evaluate matches nothing before a track's 5th sample, but all of a shorter track).


def classifier_span_samples(profile: Profile) -> int:
    """Earlier smoothed samples the mode of a sample may depend on (groundlink.maths.modes).

    ``paper``: the cubic fit's window of N = ``window.samples`` ends at the sample (N - 1 before it).
    ``significance``: the trailing stop, forward, turn (and cubic-fit) windows, the turn window also
    from anywhere in the lateral detector's half window (``lane_change.window_samples // 2``: its gate
    refuses a window holding a turn); plus the lane-change decision's reach back, which mirrors its
    reach ahead (centred windows, runs and side lobes extend both ways): the decision lag
    (:func:`groundlink.maths.modes.decision_lag_samples`), at least one lateral window.
    """
    p = profile
    if p.method == "paper":
        return p.window.samples - 1
    half = p.lane_change.window_samples // 2
    trailing = max(p.window.samples, p.stop.window_samples, p.forward.window_samples,
                   p.turn.window_samples + half) - 1
    return trailing + max(p.lane_change.window_samples, decision_lag_samples(p))


def rule_span_samples(profile: Profile, library: Library) -> int:
    """Samples (ending at a sample) whose modes and kinematics the behaviours at that sample use: the
    longest rule window (every rule's conditions and features look back over ``rule.window``;
    groundlink.behaviours.evaluate), at least the profile's symbol window N (``symbols.window_samples``)."""
    return max([profile.symbols.window_samples, *(r.window for r in library.rules)])


def required_history_samples(profile: Profile, library: Library) -> int:
    """Smoothed samples a live track needs to decide its newest decidable sample exactly.

    ``max(rule span - 1, classifier span) + 1 + decision lag``: the decided samples' modes over the
    longest rule window before it (:func:`rule_span_samples`), the smoothed samples its own mode depends
    on before it (:func:`classifier_span_samples`) and after it
    (:func:`groundlink.maths.modes.decision_lag_samples`). Independent of the track's age.
    """
    back = max(rule_span_samples(profile, library) - 1, classifier_span_samples(profile))
    return back + 1 + decision_lag_samples(profile)


@dataclass(frozen=True)
class LiveConfig:
    """Settings of the incremental chain (:func:`live_steps`; the section comment above).

    ``every_samples``: the chain decides after this many new estimates (smoothing, modes and rules of the
    samples decided then, a cost independent of the track's age; the decisions themselves do not depend
    on it: a larger value decides the same samples the same way up to ``every_samples - 1`` estimates
    later, for less CPU, each run re-reading the classifier's span and the rules' windows once for
    more samples); ``smoother_lag_samples``: the fixed lag
    S of the smoothing; the decision lag of the profile
    (:func:`groundlink.maths.modes.decision_lag_samples`) plus S holds back the newest samples;
    ``history_samples``: smoothed samples kept per track, 0 or fewer than
    :func:`required_history_samples`: that many (the results do not depend on it; a larger value only
    keeps more).
    """

    profile: Profile
    behaviours: Library
    alpha: float = DEFAULT_ALPHA
    sigma_m: float = DEFAULT_SIGMA_M
    every_samples: int = 8
    smoother_lag_samples: int = 4
    history_samples: int = 0
    min_absence_s: float = 0.0

    def __post_init__(self) -> None:
        for name, lo in (("every_samples", 1), ("smoother_lag_samples", 0), ("history_samples", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
                raise ValueError(f"{name}={v!r}: must be an integer >= {lo} (samples)")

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
    def keep_samples(self) -> int:
        """Decided smoothed samples kept before the first undecided one (their modes too)."""
        rules = rule_span_samples(self.profile, self.behaviours) - 1
        back = max(rules, classifier_span_samples(self.profile))
        return max(back, self.history_samples - 1 - decision_lag_samples(self.profile))

    @property
    def history(self) -> int:
        """The most estimates a track holds (smoothed, undecided and not yet smoothed)."""
        return self.keep_samples + self.hold_samples + self.every_samples


@dataclass(frozen=True)
class Decided:
    """The samples a live run decided: ``t_s`` (n,) and their ``modes`` (n,) int8 (0-8; -1 where the
    profile gives none, the paper method's first N - 1 samples)."""

    t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    modes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int8))

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


@dataclass(frozen=True)
class LiveTrack:
    """One track's incremental state (read-only; :func:`live_step` / :func:`live_steps` return a new one).

    Attributes:
        track_id: the track's id.
        raw_t_s, raw_x_f, raw_cov: (r,), (r, 6), (r, 6, 6) fused estimates not yet smoothed at the lag.
        t_s, x: (m,), (m, 6) the kept fixed-lag smoothed samples; P (p, 6, 6) the covariances of the
            newest p of them (the classifier's span); stop_s (m,) their ``stop_duration_s``.
        modes: (d,) int8, the modes of the first d kept samples (decided); the others are undecided.
        first_index: the track index of kept sample 0.
        decided_t_s: the newest decided sample's time; pending: estimates since the last run;
        alerts: the alert state.
    """

    track_id: str
    raw_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    raw_x_f: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    raw_cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 6, 6)))
    t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    x: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    P: np.ndarray = field(default_factory=lambda: np.zeros((0, 6, 6)))
    stop_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    modes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int8))
    first_index: int = 0
    decided_t_s: float = -math.inf
    pending: int = 0
    alerts: AlertState = field(default_factory=AlertState)

    @property
    def newest_t_s(self) -> float | None:
        """The newest estimate's time (None before the first)."""
        if self.raw_t_s.size:
            return float(self.raw_t_s[-1])
        return float(self.t_s[-1]) if self.t_s.size else None


_NOTHING = Decided(np.zeros(0), np.zeros(0, dtype=np.int8))
for _a in (_NOTHING.t_s, _NOTHING.modes):
    _a.setflags(write=False)

Stepped = tuple[LiveTrack, list[Alert], Decided]


def live_step(
    track: LiveTrack, t_s: float, x_f: np.ndarray, P_f: np.ndarray, config: LiveConfig
) -> tuple[LiveTrack, list[Alert], Decided]:
    """Add one fused estimate (``x_f`` (6,), ``P_f`` (6, 6)) of a track; every ``config.every_samples``
    estimates, decide the samples that can be (section comment above): their alerts and their modes.
    State in, state out. (:func:`live_steps` of one track.)"""
    (out,), errors = live_steps([track], [t_s], np.reshape(x_f, (1, 6)), np.reshape(P_f, (1, 6, 6)), config)
    if errors:
        raise errors[0]
    return out


def live_steps(
    tracks: Sequence[LiveTrack], t_s, x_f: np.ndarray, P_f: np.ndarray, config: LiveConfig
) -> tuple[list[Stepped], dict[int, ValueError]]:
    """One estimate each of n tracks (a fused batch: ``t_s`` (n,) or one time, ``x_f`` (n, 6),
    ``P_f`` (n, 6, 6)), the tracks due to decide (every ``config.every_samples`` estimates) decided
    together: one batched smoothing, classification and rule evaluation across them
    (:func:`_live_runs`), each track's results those of :func:`live_step` on it alone.

    Returns:
        ``[(track, alerts, decided)]`` per input track, in order, and the refused estimates by index
        (a ValueError naming the field: a time not finite or not after the track's previous estimate,
        a state or covariance not finite); a refused estimate leaves its track as it was.
    """
    n = len(tracks)
    t = np.broadcast_to(np.asarray(t_s, dtype=float), (n,))
    x = np.asarray(x_f, dtype=float).reshape(n, 6)
    P = np.asarray(P_f, dtype=float).reshape(n, 6, 6)
    finite = np.isfinite(x).all(axis=1) & np.isfinite(P).all(axis=(1, 2))
    out: list = [None] * n
    errors: dict[int, ValueError] = {}
    due: list[int] = []
    for i, track in enumerate(tracks):
        ti = float(t[i])
        newest = track.newest_t_s
        if not math.isfinite(ti):
            errors[i] = ValueError(f"t_s={ti!r}: must be finite (s)")
        elif newest is not None and not ti > newest:
            errors[i] = ValueError(f"t_s={ti!r}: must be after the track's previous estimate at {newest!r}")
        elif not finite[i]:
            errors[i] = ValueError(f"x_f, P_f at t_s={ti!r}: must be finite")
        if i in errors:
            out[i] = (track, [], _NOTHING)
            continue
        tr = replace(track, raw_t_s=np.append(track.raw_t_s, ti),
                     raw_x_f=np.concatenate([track.raw_x_f, x[i : i + 1]]),
                     raw_cov=np.concatenate([track.raw_cov, P[i : i + 1]]), pending=track.pending + 1)
        if tr.pending < config.every_samples:
            out[i] = (tr, [], _NOTHING)
        else:
            out[i] = tr
            due.append(i)
    _decide(tracks, out, errors, due, config, final=False)
    return out, errors


def live_flush(track: LiveTrack, config: LiveConfig) -> tuple[LiveTrack, list[Alert], Decided]:
    """At the end of a track (deleted, or the end of a record): decide every sample left."""
    (out,), errors = live_flushes([track], config)
    if errors:
        raise errors[0]
    return out


def live_flushes(
    tracks: Sequence[LiveTrack], config: LiveConfig
) -> tuple[list[Stepped], dict[int, ValueError]]:
    """:func:`live_flush` of n tracks, decided together (as :func:`live_steps`; the same returns)."""
    out: list = [(tr, [], _NOTHING) for tr in tracks]
    due = [i for i, tr in enumerate(tracks) if not (tr.raw_t_s.size == 0 and tr.modes.size == tr.t_s.size)]
    errors: dict[int, ValueError] = {}
    for i in due:
        out[i] = tracks[i]
    _decide(tracks, out, errors, due, config, final=True)
    return out, errors


def _decide(tracks: Sequence[LiveTrack], out: list, errors: dict[int, ValueError], due: list[int],
            config: LiveConfig, final: bool) -> None:
    """Run the due tracks (``out[i]``: the track with its new estimate) together into ``out``; should
    the run refuse (a ValueError: say a singular covariance), each alone, so that only the track at fault
    is refused (``errors[i]``, ``out[i]`` its track as it was before)."""
    if not due:
        return
    try:
        results = _live_runs([out[i] for i in due], config, final)
    except ValueError as exc:
        if len(due) == 1:
            errors[due[0]] = exc
            out[due[0]] = (tracks[due[0]], [], _NOTHING)
        else:
            for i in due:
                _decide(tracks, out, errors, [i], config, final)
        return
    for i, res in zip(due, results, strict=True):
        out[i] = res


def _smooth_final(trs: list[LiveTrack], config: LiveConfig, final: bool) -> list[LiveTrack]:
    """Move the raw estimates whose fixed-lag estimate is final into the kept smoothed samples, tracks
    with as many raw estimates smoothed together (fixed_lag_smooth over (n, r, 6))."""
    S = config.smoother_lag_samples
    stop_mps = config.behaviours.features.stop_speed_mps
    out = list(trs)
    by_len: dict[int, list[int]] = {}
    for i, tr in enumerate(trs):
        by_len.setdefault(tr.raw_t_s.size, []).append(i)
    for r, idx in by_len.items():
        n = r if final else max(r - S, 0)
        if n == 0:
            continue
        group = [trs[i] for i in idx]
        t = np.stack([tr.raw_t_s for tr in group])
        F, Q = _transitions(t, config.alpha, config.sigma_m)
        x_f = np.stack([tr.raw_x_f for tr in group])
        P_f = np.stack([tr.raw_cov for tr in group])
        xs, Ps = fixed_lag_smooth(x_f, P_f, F, Q, S)  # = smooth_estimates(..., lag=S) of each track
        x_new = xs[:, :n]
        stopped = np.hypot(x_new[..., 1], x_new[..., 4]) < stop_mps  # groundlink.behaviours.features
        kept = np.array([tr.t_s.size > 0 for tr in group])
        prev_t = np.array([tr.t_s[-1] if k else math.nan for tr, k in zip(group, kept, strict=True)])
        prev_stop = np.array([tr.stop_s[-1] if k else 0.0 for tr, k in zip(group, kept, strict=True)])
        prev_stopped = np.array([bool(np.hypot(tr.x[-1, 1], tr.x[-1, 4]) < stop_mps) if k else False
                                 for tr, k in zip(group, kept, strict=True)])
        stop_new = np.zeros((len(group), n))
        for j in range(n):  # stop_duration_s, carried
            tj = t[:, j]
            stop_new[:, j] = np.where(stopped[:, j] & prev_stopped, prev_stop + (tj - prev_t), 0.0)
            prev_t, prev_stop, prev_stopped = tj, stop_new[:, j], stopped[:, j]
        for b, (i, tr) in enumerate(zip(idx, group, strict=True)):
            out[i] = replace(tr, raw_t_s=tr.raw_t_s[n:], raw_x_f=tr.raw_x_f[n:], raw_cov=tr.raw_cov[n:],
                             t_s=np.concatenate([tr.t_s, t[b, :n]]), x=np.concatenate([tr.x, x_new[b]]),
                             P=np.concatenate([tr.P, Ps[b, :n]]),
                             stop_s=np.concatenate([tr.stop_s, stop_new[b]]))
    return out


def _may_hold(cond, union: str) -> bool:
    """False only when a mode-string condition cannot hold in any window within ``union`` (a string
    holding every window asked): a count or runs with ``min`` > 0 needs one of its patterns or symbols
    (a collapsed window is a substring of the collapsed union), an approximate match with
    ``require_in_order`` needs those symbols in order. Exact: it never refuses a window that holds."""
    if cond.kind == "count":
        if cond.min is None or cond.min <= 0:
            return True
        s = collapse_runs(union) if cond.collapse else union
        return any(p in s for p in cond.patterns)
    if cond.kind == "runs":
        return cond.min is None or cond.min <= 0 or any(c in union for c in cond.symbols)
    if cond.kind == "approx" and cond.require_in_order:
        return is_subsequence(cond.require_in_order, union)
    return True


@dataclass
class _Job:
    """One track decided in a run: kept samples d .. last are decided, ``modes`` (d + n,) all kept modes,
    ``text`` their mode string, ``seen`` the track's samples so far."""

    tr: LiveTrack
    d: int
    last: int
    modes: np.ndarray
    text: str
    seen: int


# features whose value over a window reads the window's samples only (so several tracks' windows can be
# laid end to end in one call); any other feature is computed track by track
_WINDOW_LOCAL = frozenset({"heading_change_deg", "turn_back_deg", "u_turn_deg", "stopped_s", "path_length_m",
                           "net_displacement_m", "closest_return_m", "speed_mean_mps", "speed_std_mps"})


def _feature_at(name: str, jobs: list[_Job], qj: np.ndarray, qk: np.ndarray, window: int,
                params, one: bool = False) -> np.ndarray:
    """A feature at the queried samples (kept index qk of job qj, each over the rule's window ending
    there): groundlink.behaviours.features over the jobs' windows laid end to end (``_WINDOW_LOCAL``;
    ``weave_z`` too, the jobs of one sample interval together; else, or ``one``, over one job's);
    stop_duration_s (not bounded by a window) is the duration the live track carries."""
    if name == "stop_duration_s":
        return np.array([jobs[j].tr.stop_s[k] for j, k in zip(qj.tolist(), qk.tolist(), strict=True)])
    if name == "weave_z" and not one:  # window-local once its interval is given: each job's own, as alone
        dt = _sample_intervals(jobs, np.unique(qj).tolist(), window)
        v = np.empty(qj.size)
        for d in set(dt.values()):
            sel = np.flatnonzero(np.isin(qj, [j for j, dj in dt.items() if dj == d]))
            v[sel] = _laid_end_to_end(name, jobs, qj[sel], qk[sel], window, params, d)
        return v
    if name not in _WINDOW_LOCAL and not one:  # it may read more than its windows: each track alone
        v = np.empty(qj.size)
        for j in np.unique(qj).tolist():
            sel = np.flatnonzero(qj == j)
            v[sel] = _feature_at(name, [jobs[j]], np.zeros(sel.size, dtype=np.int64), qk[sel], window, params,
                                 one=True)
        return v
    return _laid_end_to_end(name, jobs, qj, qk, window, params)


def _sample_intervals(jobs: list[_Job], used: list[int], window: int) -> dict[int, float]:
    """groundlink.behaviours.features.sample_intervals_s of each used job's windows (the samples
    :func:`_laid_end_to_end` lays down for it), jobs of one length at once."""
    by_len: dict[int, list[int]] = {}
    for j in used:
        by_len.setdefault(jobs[j].last + 1 - _first_read(jobs[j], window), []).append(j)
    out: dict[int, float] = {}
    for js in by_len.values():
        t = np.stack([jobs[j].tr.t_s[_first_read(jobs[j], window) : jobs[j].last + 1] for j in js])
        out.update(zip(js, sample_intervals_s(t), strict=True))
    return out


def _first_read(job: _Job, window: int) -> int:
    """The first kept sample the windows of a job's decided samples read."""
    return max(0, job.d - window + 1)


def _laid_end_to_end(name: str, jobs: list[_Job], qj: np.ndarray, qk: np.ndarray, window: int, params,
                     dt_s: float | None = None) -> np.ndarray:
    """window_values over the windows of the queried jobs laid end to end (:func:`_feature_at`)."""
    used = np.unique(qj)
    offset = np.zeros(len(jobs), dtype=np.int64)
    xs, ts, o = [], [], 0
    for j in used.tolist():
        jb = jobs[j]
        s0 = _first_read(jb, window)
        xs.append(jb.tr.x[s0 : jb.last + 1])
        ts.append(jb.tr.t_s[s0 : jb.last + 1])
        offset[j] = o - s0
        o += jb.last + 1 - s0
    x, t = np.concatenate(xs), np.concatenate(ts)
    hi = offset[qj] + qk
    lo = offset[qj] + np.maximum(qk - window + 1, 0)
    return window_values(name, Kinematics(t, x[:, [0, 3]], x[:, [1, 4]]), lo, hi, window, params, dt_s)


def _rules_raised(jobs: list[_Job], config: LiveConfig, final: bool) -> list[list[list[Raised]]]:
    """The behaviours raised at each job's decided samples d .. last (per job, per sample, in the
    library's rule order), every rule at the decided samples only, each over its own window, all jobs
    together: a rule's mode-string conditions first ruled out per track where they cannot hold
    (:func:`_may_hold`), its features at the remaining samples across all tracks at once (the costly
    ``closest_return_m`` last, only where the others hold), its string conditions at the samples still
    holding (groundlink.behaviours.evaluate.window_condition)."""
    lib = config.behaviours
    out: list[list[list[Raised]]] = [[[] for _ in range(jb.last - jb.d + 1)] for jb in jobs]
    for rule in lib.rules:
        W = rule.window
        strings = [c for c in rule.when if c.kind != "feature"]
        live = [j for j, jb in enumerate(jobs)
                if all(_may_hold(c, jb.text[max(0, jb.d - W + 1) : jb.last + 1]) for c in strings)]
        if not live:
            continue
        qj = np.concatenate([np.full(jobs[j].last - jobs[j].d + 1, j) for j in live])
        qk = np.concatenate([np.arange(jobs[j].d, jobs[j].last + 1) for j in live])
        holds = np.ones(qj.size, dtype=bool)
        values: dict[int, np.ndarray] = {}
        order = sorted(range(len(rule.when)), key=lambda c: (rule.when[c].kind != "feature",
                                                             rule.when[c].feature == "closest_return_m"))
        for c in order:
            sel = np.flatnonzero(holds)
            if sel.size == 0:
                break
            cond = rule.when[c]
            v = np.full(qj.size, np.nan)
            if cond.kind == "feature":
                v[sel] = _feature_at(cond.feature, jobs, qj[sel], qk[sel], W, lib.features)
                ok = np.ones(sel.size, dtype=bool)
                if cond.min is not None:
                    ok &= v[sel] >= cond.min
                if cond.max is not None:
                    ok &= v[sel] <= cond.max
            else:
                ok = np.zeros(sel.size, dtype=bool)
                for i, q in enumerate(sel.tolist()):
                    jb, k = jobs[int(qj[q])], int(qk[q])
                    win = jb.text[max(0, k - W + 1) : k + 1]
                    if (cond.kind == "approx" and not cond.collapse and len(win) < cond.width
                            and (jb.seen >= cond.width or not final)):
                        # evaluate matches width-symbol windows only in a track of at least `width` samples
                        v[q], ok[i] = math.inf, False
                    else:
                        v[q], ok[i] = window_condition(lib, rule, cond, win)
            holds[sel] = ok
            values[c] = v
        labels = evidence_labels(rule)
        for q in np.flatnonzero(holds).tolist():
            j, k = int(qj[q]), int(qk[q])
            ev = {lb: evidence_value(values[c][q]) for c, lb in enumerate(labels)}
            out[j][k - jobs[j].d].append(Raised(rule.name, rule.level, ev))
    return out


def _live_runs(trs: list[LiveTrack], config: LiveConfig, final: bool) -> list[Stepped]:
    """Decide what the tracks can decide (the section comment above), all of them together: smoothing
    (:func:`_smooth_final`), the classifier over each track's span (groundlink.maths.modes.classify_many,
    tracks of one span length at once), the rules (:func:`_rules_raised`), then per track its alerts and
    what it keeps."""
    trs = _smooth_final(trs, config, final)
    prof = config.profile
    lag, span = decision_lag_samples(prof), classifier_span_samples(prof)
    out: list = [None] * len(trs)
    jobs: list[_Job] = []
    where: list[int] = []
    by_len: dict[int, list[tuple[int, int, int, int, int]]] = {}
    for i, tr in enumerate(trs):
        m, d = tr.t_s.size, tr.modes.size
        last = m - 1 if final else m - 1 - lag
        if last < d:
            out[i] = (replace(tr, pending=0), [], _NOTHING)
            continue
        a = max(0, d - span)
        p0 = m - tr.P.shape[0]  # kept index of the first covariance held
        if a < p0:
            raise AssertionError(f"live track {tr.track_id}: covariances from {p0} kept, {a} needed")
        by_len.setdefault(m - a, []).append((i, d, last, a, p0))
    new_modes: dict[int, np.ndarray] = {}
    for rows in by_len.values():
        x = np.stack([trs[i].x[a:] for i, _, _, a, _ in rows])
        t = np.stack([trs[i].t_s[a:] for i, _, _, a, _ in rows])
        P = np.stack([trs[i].P[a - p0 :] for i, _, _, a, p0 in rows])
        modes = classify_many(t, x[..., [0, 3]], prof, x, P)
        for b, (i, d, last, a, _) in enumerate(rows):
            new_modes[i] = modes[b, d - a : last - a + 1].astype(np.int8)
    for i in sorted(new_modes):
        tr = trs[i]
        d = tr.modes.size
        last = d + new_modes[i].size - 1
        modes = np.concatenate([tr.modes, new_modes[i]])
        jobs.append(_Job(tr, d, last, modes, mode_string(modes),
                         tr.first_index + tr.t_s.size + tr.raw_t_s.size))
        where.append(i)
    raised_all = _rules_raised(jobs, config, final)
    keep = config.keep_samples  # walks every rule: once per run, not per track
    for i, jb, raised in zip(where, jobs, raised_all, strict=True):
        tr, d, last, m = jb.tr, jb.d, jb.last, jb.tr.t_s.size
        sl = slice(d, last + 1)
        alerts, st = extract_alerts(tr.track_id, tr.t_s[sl], tr.x[sl][:, [0, 3]], raised, tr.alerts,
                                    config.min_absence_s)
        decided = Decided(tr.t_s[sl].copy(), new_modes[i])
        # keep what the next samples need: modes and kinematics over the longest rule window, the
        # classifier's span of covariances (at least one sample, for the stop duration)
        p0 = m - tr.P.shape[0]
        d_new = last + 1
        cut = min(max(0, d_new - keep), m - 1)
        p_cut = max(p0, min(max(0, d_new - span), m - 1))
        out[i] = (replace(tr, t_s=tr.t_s[cut:], x=tr.x[cut:], stop_s=tr.stop_s[cut:], modes=jb.modes[cut:],
                          P=tr.P[p_cut - p0 :], first_index=tr.first_index + cut,
                          decided_t_s=float(tr.t_s[last]), pending=0, alerts=st), alerts, decided)
    return out
