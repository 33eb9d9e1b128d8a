"""Multi-target tracker on the ground plane: predict, associate, update, confirm, delete, initiate (Sec. 2).

One :class:`Tracker` holds every track of one UAV as arrays (state ``x`` (n, 6) in the order
``[x, vx, ax, y, vy, ay]``, covariance ``P`` (n, 6, 6), ids, bookkeeping) and advances them a scan at
a time with :meth:`Tracker.step` ``(t_s, z (k, 2), R (k, 2, 2)) -> Tracks`` (the confirmed tracks).
Everything is numpy over all tracks at once; the only Python loops are over the few non-trivial
assignment components (:mod:`payload.tracking.association`). Pure: no I/O, no clock; time comes
from ``t_s``.

A scan:

1. **Predict** every track to ``t_s`` with the Singer model for ``dt = t_s - t_last`` (eq. 1-3, 8;
   ``F`` and ``Q`` cached by ``dt``; every track's state is valid at the last scan time).
2. **Associate** tracks and measurements: chi-square gate on the innovation and global nearest
   neighbour (:func:`payload.tracking.association.associate`).
3. **Update** the matched tracks (eq. 9, Joseph form, :func:`payload.maths.kalman.kalman_update`).
4. **Confirm** a tentative track when ``M`` of its last ``N`` scans had a detection (``confirm_m`` of
   ``confirm_n``; the three detections that started it count).
5. **Delete** a tentative track after ``tentative_max_misses`` consecutive misses or when its first
   ``N`` scans passed without confirmation; a confirmed track after ``confirmed_max_misses`` consecutive
   misses, when fewer than ``keep_m`` of its last ``keep_n`` scans had a detection, or when its
   position standard deviation (sqrt of the largest eigenvalue of ``H P H^T``) exceeds
   ``max_position_std_m``.
6. **Initiate** from measurements no track took (optionally only those outside the
   ``init_exclusion_d2`` Mahalanobis neighbourhood of every track): three-point initiation (eq. 7).
   A measurement first starts a one-point candidate; a later measurement within reach of it (distance at most
   ``max_speed_mps * dt`` plus ``n`` sigma of the two noises) makes it a two-point candidate; a third
   measurement that passes a chi-square gate around the constant-velocity extrapolation of the two
   (noise of the three points plus an unknown acceleration of standard deviation
   ``max_accel_mps2 / 2``) starts a tentative track. A candidate may wait ``init_max_misses`` scans
   without a measurement (a missed detection), then it is dropped. The new track's state is the
   kinematics of the three points (:func:`initial_state`, eq. 7
   text; divided differences when the spacing is uneven) and its covariance is eq. 7 generalised to
   a full measurement covariance: with the state a linear map ``L`` (3 x 3 per axis) of the three
   positions, ``P(0) = sum_k (L_k L_k^T) kron R_k``, which is exactly eq. 7's
   ``P_1 = sigma_x^2 / T^4 [...]`` per axis when every ``R_k = sigma_x^2 I`` and the spacing is ``T``.
   By default (``init_accel_prior``) that estimate is then conditioned on the Singer model's own
   stationary prior of the acceleration, ``N(0, sigma_m^2)`` per axis (three noisy points say little
   about acceleration, and without the prior a young track's wild acceleration carries it off), and
   (``init_speed_prior``) on the speed bound, ``v ~ N(0, (max_speed_mps / 2)^2)`` per axis.

Ids come from :class:`payload.tracking.ids.TrackIdAllocator` (unique, increasing, never reused,
prefixed by UAV and boot counter).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from payload.maths.kalman import kalman_predict, kalman_update
from payload.maths.singer import (
    DEFAULT_ALPHA,
    position_matrix,
    singer_process_noise,
    singer_transition,
)
from payload.tracking.association import (
    POSITION_INDEX,
    assign,
    associate,
    candidate_pairs,
    gate_threshold,
    lambda_max_2x2,
    position_covariances,
)
from payload.tracking.ids import TrackIdAllocator

__all__ = [
    "TRACKER_SIGMA_M",
    "Tracker",
    "TrackerConfig",
    "Tracks",
    "condition_on_zero_mean_prior",
    "initial_covariance_full",
    "initial_state_uneven",
]

# The tracker's default sigma_m is above the single-car filter's DEFAULT_SIGMA_M (1.3, Singer's rule for
# A_max = 3 m/s^2): in town traffic (turns at 2-3 m/s^2 lateral while braking 2-3 m/s^2) with many vehicles
# close together, 2.0 m/s^2 keeps tracks through turns and cut id switches by ~30 % at the same error
# (bench.tracker's traffic and tests/payload/test_tracker.py's scene). Configurable.
TRACKER_SIGMA_M = 2.0

_H = position_matrix()
_HIST_BITS = 32
_TRACK_ARRAYS = (
    "_x", "_P", "_id", "_confirmed", "_hist", "_scans", "_misses", "_n_upd", "_t_upd", "_t_birth",
)


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker parameters (module doc). Validated at construction: ValueError names the field.

    Attributes:
        alpha: Singer correlation parameter (1/s), paper 0.6.
        sigma_m: Singer acceleration standard deviation (m/s^2); default :data:`TRACKER_SIGMA_M`.
        gate_probability: probability mass of the track gate (chi-square, 2 dof).
        confirm_m, confirm_n: confirm when ``confirm_m`` of the last ``confirm_n`` scans had a detection.
        tentative_max_misses: consecutive misses that delete a tentative track.
        confirmed_max_misses: consecutive misses that delete a confirmed track.
        max_position_std_m: a track whose position standard deviation exceeds it is deleted (m).
        max_speed_mps: fastest target the initiator links (m/s).
        max_accel_mps2: largest acceleration the three-point initiator expects (m/s^2).
        init_gate_probability: gate of the initiator's tests (probability, 2 dof).
        init_accel_prior: condition the three-point state on the Singer prior ``a ~ N(0, sigma_m^2)``
            (:func:`condition_on_zero_mean_prior`): eq. 7's acceleration from three noisy points has
            a standard deviation of ``sqrt(6) sigma_x / T^2`` (49 m/s^2 at 5 m, 0.5 s), which sends young
            tracks astray at the first miss; the prior fixes that (fewer lost tracks and id switches).
        init_speed_prior: condition it also on ``v ~ N(0, (max_speed_mps / 2)^2)`` per axis (a
            vehicle's speed is bounded; helps the first scans of a track in dense traffic).
        init_max_misses: scans without a point a candidate may wait before it is dropped (0: the
            three points must come from consecutive scans).
        init_exclusion_d2: a measurement within this squared Mahalanobis distance of a track does not
            start candidates (None: the track gate itself; 0, the default: every measurement no track
            took may start one). In town traffic the gate (up to ~35 m across with 10 m range noise)
            hides vehicles near tracked ones: on bench.tracker's traffic, the gate as exclusion misses
            1.7x (300 vehicles) to 3x (100) more vehicles than none, for no fewer false tracks (the
            ``keep`` rule ends the duplicates that a measurement left over by a track could start).
        keep_m, keep_n: a confirmed track is also deleted when fewer than ``keep_m`` of its last
            ``keep_n`` scans had a detection (0 disables): it catches tracks that live on stray
            detections of a neighbour. Lower it for detection probabilities below ~0.7 (at pd 0.9 a
            true track fails it with probability ~1e-5 a scan).
        max_tracks: hard cap on tracks (new ones beyond it are not started).
        max_dt_s: a gap between scans longer than this is refused (s).
        dt_cache_size: number of ``dt`` values whose ``F`` and ``Q`` are kept.
    """

    alpha: float = DEFAULT_ALPHA
    sigma_m: float = TRACKER_SIGMA_M
    gate_probability: float = 0.997
    confirm_m: int = 4
    confirm_n: int = 5
    tentative_max_misses: int = 2
    confirmed_max_misses: int = 6
    keep_m: int = 3
    keep_n: int = 8
    max_position_std_m: float = 60.0
    max_speed_mps: float = 40.0
    max_accel_mps2: float = 6.0
    init_gate_probability: float = 0.997
    init_exclusion_d2: float | None = 0.0
    init_accel_prior: bool = True
    init_max_misses: int = 1
    init_speed_prior: bool = True
    max_tracks: int = 20_000
    max_dt_s: float = 60.0
    dt_cache_size: int = 64

    def __post_init__(self) -> None:
        def positive(name: str) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
                raise ValueError(f"TrackerConfig.{name}={v!r}: must be a finite number > 0")

        def count(name: str, lo: int, hi: int) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"TrackerConfig.{name}={v!r}: must be an integer in {lo}..{hi}")

        for name in ("alpha", "sigma_m", "max_position_std_m", "max_speed_mps", "max_accel_mps2", "max_dt_s"):
            positive(name)
        for name in ("gate_probability", "init_gate_probability"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 < v < 1.0:
                raise ValueError(f"TrackerConfig.{name}={v!r}: must be a probability in (0, 1)")
        count("confirm_n", 1, _HIST_BITS)
        count("confirm_m", 1, self.confirm_n)
        count("tentative_max_misses", 1, 1000)
        count("init_max_misses", 0, 10)
        count("keep_n", 1, _HIST_BITS)
        count("keep_m", 0, self.keep_n)
        count("confirmed_max_misses", 1, 100_000)
        count("max_tracks", 1, 10_000_000)
        count("dt_cache_size", 1, 100_000)
        e = self.init_exclusion_d2
        bad_e = isinstance(e, bool) or not isinstance(e, int | float) or not np.isfinite(e) or e < 0
        if e is not None and bad_e:
            raise ValueError(f"TrackerConfig.init_exclusion_d2={e!r}: must be None or a finite number >= 0")

    def replace(self, **changes: object) -> TrackerConfig:
        """A copy with ``changes`` (validated)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class Tracks:
    """Tracks at time ``t_s`` (field names as payload.wire's TrackBatch).

    ``track_id`` (n,) uint64; ``state`` (n, 6); ``covariance`` (n, 6, 6); ``t_update_s`` (n,) time of the
    last detection; ``age_s`` (n,) time since the first detection; ``n_updates`` (n,) detections used
    (the three initiating ones included); ``n_misses`` (n,) consecutive scans without one;
    ``confirmed`` (n,) bool; ``coasting`` (n,) bool, no detection at this scan.
    """

    t_s: float
    track_id: np.ndarray
    state: np.ndarray
    covariance: np.ndarray
    t_update_s: np.ndarray
    age_s: np.ndarray
    n_updates: np.ndarray
    n_misses: np.ndarray
    confirmed: np.ndarray
    coasting: np.ndarray

    def __len__(self) -> int:
        return int(self.track_id.shape[0])

    @property
    def position(self) -> np.ndarray:
        """(n, 2) ENU positions (x, y)."""
        return self.state[:, list(POSITION_INDEX)]


# ----------------------------------------------------------------------------- initiation maths


def _three_point_weights(h1: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """(c, 3, 3) ``L``: rows (position, velocity, acceleration) at the newest point, columns z0, z1, z2.

    Position z2, velocity (z2 - z1)/h2, acceleration the second divided difference
    2 ((z2 - z1)/h2 - (z1 - z0)/h1) / (h1 + h2): for h1 = h2 = T, :func:`initial_state`'s formulas.
    """
    c = h1.shape[0]
    L = np.zeros((c, 3, 3))
    L[:, 0, 2] = 1.0
    L[:, 1, 1] = -1.0 / h2
    L[:, 1, 2] = 1.0 / h2
    s = h1 + h2
    L[:, 2, 0] = 2.0 / (h1 * s)
    L[:, 2, 1] = -2.0 / (h1 * h2)
    L[:, 2, 2] = 2.0 / (h2 * s)
    return L


def initial_state_uneven(z3: np.ndarray, t3: np.ndarray) -> np.ndarray:
    """Initial states (c, 6) from three positions z3 (c, 3, 2) at times t3 (c, 3), oldest first (eq. 7 text).

    Equal to :func:`payload.maths.singer.initial_state` when the spacing is uniform.
    """
    L = _three_point_weights(t3[:, 1] - t3[:, 0], t3[:, 2] - t3[:, 1])
    k = np.einsum("cak,cki->cia", L, z3)  # (c, 2 axes, 3 kinematics)
    return k.reshape(-1, 6)


def initial_covariance_full(R3: np.ndarray, t3: np.ndarray) -> np.ndarray:
    """P(0) (c, 6, 6) of the three-point initial state: ``sum_k (L_k L_k^T) kron R_k`` (eq. 7 generalised).

    Args:
        R3: (c, 3, 2, 2) covariances of the three positions. t3: (c, 3) their times.

    Equals :func:`payload.maths.singer.initial_covariance` ``(sigma_x, T)`` when ``R_k = sigma_x^2 I``
    and the spacing is ``T``.
    """
    L = _three_point_weights(t3[:, 1] - t3[:, 0], t3[:, 2] - t3[:, 1])
    P = np.einsum("cak,cbk,ckij->ciajb", L, L, R3)  # (c, axis i, kin a, axis j, kin b)
    P = P.reshape(-1, 6, 6)
    return 0.5 * (P + np.swapaxes(P, 1, 2))


def condition_on_zero_mean_prior(
    x0: np.ndarray, P0: np.ndarray, index: tuple[int, int], sigma: float
) -> tuple[np.ndarray, np.ndarray]:
    """Fuse states (c, 6), (c, 6, 6) with the prior ``N(0, sigma^2 I)`` on the two components ``index``
    (``(2, 5)``: the accelerations; ``(1, 4)``: the velocities).

    Information form: ``P'^-1 = P^-1 + J``, ``P'^-1 x' = P^-1 x`` with ``J`` = ``1/sigma^2`` on those
    diagonal entries; computed as a Kalman update (eq. 9) with the pseudo-measurement 0 of noise
    ``sigma^2`` (no inverse of ``P``).
    """
    H = np.zeros((2, 6))
    H[0, index[0]] = H[1, index[1]] = 1.0
    u = kalman_update(x0, P0, np.zeros((x0.shape[0], 2)), np.eye(2) * sigma**2, H)
    return u.x, u.P


# ----------------------------------------------------------------------------- the tracker


class Tracker:
    """The multi-target tracker of one UAV (module doc). Not thread-safe; one caller advances it.

    Args:
        config: :class:`TrackerConfig`.
        ids: the id allocator (default ``TrackIdAllocator(uav_id=1, boot=0)``); give each UAV and
            each process start its own prefix (payload.tracking.ids).
    """

    def __init__(self, config: TrackerConfig | None = None, ids: TrackIdAllocator | None = None):
        self.config = config if config is not None else TrackerConfig()
        if not isinstance(self.config, TrackerConfig):
            raise ValueError(f"config={config!r}: must be a TrackerConfig")
        self.ids = ids if ids is not None else TrackIdAllocator()
        c = self.config
        self._gate = gate_threshold(c.gate_probability)
        self._init_gate = gate_threshold(c.init_gate_probability)
        self._excl = self._gate if c.init_exclusion_d2 is None else float(c.init_exclusion_d2)
        self._confirm_mask = np.uint32((1 << c.confirm_n) - 1)
        self._keep_mask = np.uint32((1 << c.keep_n) - 1)
        self._fq_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.t_s: float | None = None
        # tracks
        self._x = np.empty((0, 6))
        self._P = np.empty((0, 6, 6))
        self._id = np.empty(0, np.uint64)
        self._confirmed = np.empty(0, bool)
        self._hist = np.empty(0, np.uint32)  # bit 0: a detection at the latest scan
        self._scans = np.empty(0, np.int64)  # scans since the first detection (that one included)
        self._misses = np.empty(0, np.int64)
        self._n_upd = np.empty(0, np.int64)
        self._t_upd = np.empty(0)
        self._t_birth = np.empty(0)
        # one- and two-point initiation candidates
        self._c1 = _Candidates.empty(1)
        self._c2 = _Candidates.empty(2)
        # counters (for the process's status line)
        self.counters = {"scans": 0, "detections": 0, "tracks_started": 0, "tracks_confirmed": 0,
                         "tracks_deleted": 0, "candidates_started": 0}

    # --------------------------------------------------------------------- public

    def __len__(self) -> int:
        return int(self._id.shape[0])

    @property
    def n_candidates(self) -> int:
        """One- and two-point initiation candidates held."""
        return len(self._c1) + len(self._c2)

    def step(self, t_s: float, z: np.ndarray, R: np.ndarray) -> Tracks:
        """Advance to scan time ``t_s`` with measurements ``z`` (k, 2) ENU m and covariances ``R`` (k, 2, 2).

        Returns the confirmed tracks at ``t_s`` (:class:`Tracks`).

        Raises:
            ValueError: ``t_s`` not finite, earlier than the previous scan or more than ``max_dt_s``
                after it; ``z``/``R`` of a wrong shape, not finite, or ``R`` not symmetric positive
                definite (names the field and the first offending row).
        """
        t_s, z, R = self._check_scan(t_s, z, R)
        c = self.config
        self.counters["scans"] += 1
        self.counters["detections"] += z.shape[0]
        dt = 0.0 if self.t_s is None else t_s - self.t_s

        # 1. predict
        if dt > 0.0 and len(self):
            self._predict(dt)

        # 2. associate
        n = len(self)
        pos = self._x[:, list(POSITION_INDEX)]
        C = position_covariances(self._P)
        a = associate(pos, C, z, R, self._gate)

        # 3. update
        if a.track_idx.size:
            ti, mj = a.track_idx, a.meas_idx
            u = kalman_update(self._x[ti], self._P[ti], z[mj], R[mj], _H)
            self._x[ti], self._P[ti] = u.x, u.P
            C[ti] = position_covariances(u.P)

        # bookkeeping
        hit = np.zeros(n, bool)
        hit[a.track_idx] = True
        self._hist = (self._hist << np.uint32(1)) | hit.astype(np.uint32)
        self._scans += 1
        self._misses = np.where(hit, 0, self._misses + 1)
        self._n_upd += hit
        self._t_upd = np.where(hit, t_s, self._t_upd)

        # 4. confirm
        newly = ~self._confirmed & (np.bitwise_count(self._hist & self._confirm_mask) >= c.confirm_m)
        self._confirmed |= newly
        self.counters["tracks_confirmed"] += int(newly.sum())

        # 5. delete
        tent = ~self._confirmed
        drop = tent & ((self._misses >= c.tentative_max_misses) | (self._scans >= c.confirm_n))
        std2 = lambda_max_2x2(C)
        lost = (self._misses >= c.confirmed_max_misses) | (std2 > c.max_position_std_m**2)
        if c.keep_m:
            lost |= (self._scans >= c.keep_n) & (np.bitwise_count(self._hist & self._keep_mask) < c.keep_m)
        drop |= self._confirmed & lost
        if drop.any():
            self.counters["tracks_deleted"] += int(drop.sum())
            self._keep_tracks(~drop)

        # 6. initiate from the measurements nobody took, away from every track
        free = a.unmatched_measurements
        free = free[a.meas_min_d2[free] > self._excl]
        self._initiate(t_s, dt, z[free], R[free])
        self.t_s = t_s
        return self.tracks(confirmed_only=True)

    def tracks(self, confirmed_only: bool = False) -> Tracks:
        """The tracks at the last scan time (copies): confirmed only, or tentative ones too."""
        sel = self._confirmed if confirmed_only else np.ones(len(self), bool)
        t = 0.0 if self.t_s is None else self.t_s
        return Tracks(
            t_s=t,
            track_id=self._id[sel].copy(),
            state=self._x[sel].copy(),
            covariance=self._P[sel].copy(),
            t_update_s=self._t_upd[sel].copy(),
            age_s=t - self._t_birth[sel],
            n_updates=self._n_upd[sel].astype(np.uint32),
            n_misses=np.minimum(self._misses[sel], 2**16 - 1).astype(np.uint16),
            confirmed=self._confirmed[sel].copy(),
            coasting=self._misses[sel] > 0,
        )

    # --------------------------------------------------------------------- internals

    def _check_scan(self, t_s: float, z: np.ndarray, R: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        if isinstance(t_s, bool) or not isinstance(t_s, int | float | np.floating | np.integer):
            raise ValueError(f"t_s={t_s!r}: must be a number (s)")
        t_s = float(t_s)
        if not np.isfinite(t_s):
            raise ValueError(f"t_s={t_s!r}: must be finite (s)")
        if self.t_s is not None:
            if t_s < self.t_s:
                raise ValueError(f"t_s={t_s!r}: earlier than the previous scan at {self.t_s!r} (s)")
            if t_s - self.t_s > self.config.max_dt_s:
                raise ValueError(
                    f"t_s={t_s!r}: {t_s - self.t_s:.3g} s after the previous scan, more than "
                    f"max_dt_s={self.config.max_dt_s!r}"
                )
        z = np.asarray(z, dtype=float)
        if z.ndim != 2 or z.shape[1] != 2:
            raise ValueError(f"z has shape {z.shape}: expected (k, 2) ground-plane positions (m)")
        k = z.shape[0]
        R = np.asarray(R, dtype=float)
        if R.shape != (k, 2, 2):
            raise ValueError(f"R has shape {R.shape}: expected (k, 2, 2) = ({k}, 2, 2)")
        bad = ~np.isfinite(z).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"z[{i}]={z[i].tolist()}: not finite")
        finite = np.isfinite(R).all(axis=(1, 2))
        a, b, b2, d = (np.where(finite, v, 0.0) for v in (R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1]))
        ok = finite & (a > 0) & (d > 0) & (a * d - b * b > 0)
        ok &= np.abs(b - b2) <= 1e-9 * np.sqrt(np.abs(a * d))
        if not ok.all():
            i = int(np.argmin(ok))
            raise ValueError(f"R[{i}]={R[i].tolist()}: must be a finite symmetric positive definite 2x2")
        return t_s, z, R

    def _predict(self, dt: float) -> None:
        """Every track's state and covariance extrapolated by ``dt`` (eq. 8)."""
        F, Q = self._fq(dt)
        self._x, self._P = kalman_predict(self._x, self._P, F, Q)

    def _fq(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        key = round(dt, 9)
        fq = self._fq_cache.get(key)
        if fq is None:
            if len(self._fq_cache) >= self.config.dt_cache_size:
                self._fq_cache.clear()
            c = self.config
            fq = (singer_transition(key, c.alpha), singer_process_noise(key, c.alpha, c.sigma_m))
            self._fq_cache[key] = fq
        return fq

    def _keep_tracks(self, keep: np.ndarray) -> None:
        for name in _TRACK_ARRAYS:
            setattr(self, name, getattr(self, name)[keep])

    def _initiate(self, t_s: float, dt: float, z: np.ndarray, R: np.ndarray) -> None:
        """Extend two-point candidates to tracks, one-point to two-point, start one-point (module doc, 6)."""
        c = self.config
        free = np.ones(z.shape[0], bool)
        sR = lambda_max_2x2(R) if z.shape[0] else np.empty(0)
        c1, c2 = self._c1, self._c2
        grow2 = np.zeros(len(c2), bool)
        grow1 = np.zeros(len(c1), bool)
        new_tracks = None

        # two-point candidates + a third point -> tentative tracks
        if len(c2) and z.shape[0] and dt > 0.0:
            h1 = c2.t[:, 1] - c2.t[:, 0]
            h = t_s - c2.t[:, 1]
            r = (h / h1)[:, None]
            pred = c2.z[:, 1] + (c2.z[:, 1] - c2.z[:, 0]) * r
            r2 = r[:, :, None]
            noise = (1.0 + r2) ** 2 * c2.R[:, 1] + r2**2 * c2.R[:, 0]
            acc_sd = 0.5 * c.max_accel_mps2 * 0.5 * h * (h + h1)
            noise[:, 0, 0] += acc_sd**2
            noise[:, 1, 1] += acc_sd**2
            a = associate(pred, noise, z, R, self._init_gate)
            if a.track_idx.size:
                new_tracks = c2.extended(a.track_idx, z[a.meas_idx], R[a.meas_idx], t_s)
                grow2[a.track_idx] = True
                free[a.meas_idx] = False

        # one-point candidates + a second point -> two-point candidates
        idx = np.flatnonzero(free)
        new_c2 = None
        if len(c1) and idx.size and dt > 0.0:
            h = t_s - c1.t[:, 0]
            g = self._init_gate
            reach = c.max_speed_mps * h
            # pre-gate on radii r = reach + sqrt(g lmax R1), s = sqrt(g lmax R), then the exact test
            # |z - z1| <= reach + sqrt(g (lmax R1 + lmax R)).
            s1 = lambda_max_2x2(c1.R[:, 0])
            ci, mj = candidate_pairs(c1.z[:, 0], reach + np.sqrt(g * s1), z[idx], np.sqrt(g * sR[idx]))
            if ci.size:
                mk = idx[mj]
                dist = np.sqrt(np.sum((z[mk] - c1.z[ci, 0]) ** 2, axis=1))
                bound = reach[ci] + np.sqrt(g * (s1[ci] + sR[mk]))
                ok = dist <= bound
                ci, mk, cost = ci[ok], mk[ok], (dist[ok] / bound[ok]) ** 2  # nearest (relative) wins
                asg = assign(len(c1), z.shape[0], ci, mk, cost, miss_cost=1.0 + 1e-9)
                ci, mk = asg.track_idx, asg.meas_idx
                new_c2 = c1.extended(ci, z[mk], R[mk], t_s)
                grow1[ci] = True
                free[mk] = False

        # candidates that found nothing wait up to init_max_misses scans; the rest start one-point ones
        kept2 = c2.missed(~grow2, c.init_max_misses)
        kept1 = c1.missed(~grow1, c.init_max_misses)
        f = np.flatnonzero(free)
        fresh = _Candidates.start(z[f], R[f], t_s)
        self._c2 = _Candidates.concat([kept2] + ([new_c2] if new_c2 is not None else []), 2)
        self._c1 = _Candidates.concat([kept1, fresh], 1)
        self.counters["candidates_started"] += int(f.size)
        if new_tracks is not None:
            self._add_tracks(t_s, new_tracks)

    def _add_tracks(self, t_s: float, born: _Candidates) -> None:
        room = self.config.max_tracks - len(self)
        if room <= 0:
            return
        born = born.take(np.arange(min(room, len(born))))
        m = len(born)
        x0 = initial_state_uneven(born.z, born.t)
        P0 = initial_covariance_full(born.R, born.t)
        if self.config.init_accel_prior:
            x0, P0 = condition_on_zero_mean_prior(x0, P0, (2, 5), self.config.sigma_m)
        if self.config.init_speed_prior:
            x0, P0 = condition_on_zero_mean_prior(x0, P0, (1, 4), 0.5 * self.config.max_speed_mps)
        self._x = np.concatenate([self._x, x0])
        self._P = np.concatenate([self._P, P0])
        self._id = np.concatenate([self._id, self.ids.allocate(m)])
        self._confirmed = np.concatenate([self._confirmed, np.zeros(m, bool)])
        self._hist = np.concatenate([self._hist, born.hist])
        self._scans = np.concatenate([self._scans, born.scans])
        self._misses = np.concatenate([self._misses, np.zeros(m, np.int64)])
        self._n_upd = np.concatenate([self._n_upd, np.full(m, 3, np.int64)])
        self._t_upd = np.concatenate([self._t_upd, np.full(m, t_s)])
        self._t_birth = np.concatenate([self._t_birth, born.t[:, 0]])
        self.counters["tracks_started"] += m


@dataclass(frozen=True)
class _Candidates:
    """Initiation candidates with ``p`` points each: z (c, p, 2), R (c, p, 2, 2), t (c, p) oldest first;
    hist (c,) uint32 detection history (bit 0 the latest scan), scans (c,) scans since the first
    point, misses (c,) consecutive scans without a point."""

    z: np.ndarray
    R: np.ndarray
    t: np.ndarray
    hist: np.ndarray
    scans: np.ndarray
    misses: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @staticmethod
    def empty(p: int) -> _Candidates:
        return _Candidates(np.empty((0, p, 2)), np.empty((0, p, 2, 2)), np.empty((0, p)),
                           np.empty(0, np.uint32), np.empty(0, np.int64), np.empty(0, np.int64))

    @staticmethod
    def start(z: np.ndarray, R: np.ndarray, t_s: float) -> _Candidates:
        k = z.shape[0]
        return _Candidates(z[:, None], R[:, None], np.full((k, 1), t_s), np.ones(k, np.uint32),
                           np.ones(k, np.int64), np.zeros(k, np.int64))

    @staticmethod
    def concat(parts: list[_Candidates], p: int) -> _Candidates:
        parts = [q for q in parts if len(q)]
        if not parts:
            return _Candidates.empty(p)
        if len(parts) == 1:
            return parts[0]
        return _Candidates(*(np.concatenate([getattr(q, f) for q in parts]) for f in _CANDIDATE_FIELDS))

    def take(self, sel: np.ndarray) -> _Candidates:
        return _Candidates(self.z[sel], self.R[sel], self.t[sel], self.hist[sel], self.scans[sel],
                           self.misses[sel])

    def extended(self, sel: np.ndarray, z: np.ndarray, R: np.ndarray, t_s: float) -> _Candidates:
        """Candidates ``sel`` with one more point (z (m, 2), R (m, 2, 2) at ``t_s``)."""
        q = self.take(sel)
        return _Candidates(
            np.concatenate([q.z, z[:, None]], axis=1),
            np.concatenate([q.R, R[:, None]], axis=1),
            np.concatenate([q.t, np.full((len(q), 1), t_s)], axis=1),
            (q.hist << np.uint32(1)) | np.uint32(1),
            q.scans + 1,
            np.zeros(len(q), np.int64),
        )

    def missed(self, sel: np.ndarray, max_misses: int) -> _Candidates:
        """Candidates ``sel`` after a scan without a point, those within ``max_misses`` misses."""
        if max_misses == 0 or not len(self):
            return _Candidates.empty(self.z.shape[1])
        q = self.take(sel)
        q = _Candidates(q.z, q.R, q.t, q.hist << np.uint32(1), q.scans + 1, q.misses + 1)
        return q.take(q.misses <= max_misses)


_CANDIDATE_FIELDS = tuple(f.name for f in dataclasses.fields(_Candidates))
