"""Track-to-track fusion across UAVs: common time, association, Covariance Intersection, global ids.

Paper Section 2.4 (eq. 12-13) for the fusion itself; the rest is this module's design.

Each UAV publishes its confirmed local tracks; every UAV runs the same :class:`TrackFusion` on the
latest batch of each UAV (its own included) and gets one fused track per vehicle:

1. **Common time.** A batch older than ``peer_timeout_s`` before the fusion time ``t_s`` does not
   count (its UAV is silent); every other batch is predicted from its own time to ``t_s`` with the
   Singer model (eq. 1-3, 8; each batch its own ``dt``).
2. **Association.** UAVs are taken in increasing ``uav_id`` (never in the order the caller lists
   them). The first one's tracks start the clusters; each following UAV's tracks are gated against
   the clusters' current fused estimates on the position difference, ``d^2 = dp^T (C_c + C_t)^-1 dp``
   with the chi-square gate of 2 degrees of freedom, and assigned by global nearest neighbour
   (:func:`payload.tracking.association.assign`; cost ``d^2``, minus ``sticky_bonus`` for a pair whose
   track and cluster carried the same global id at the previous step, so that associations hold
   through brief ambiguity). A cluster takes at most one track per UAV; unassigned tracks start
   clusters.
3. **Fusion.** Each cluster's estimate is the Covariance Intersection of its members (eq. 12-13,
   :func:`payload.maths.fusion.covariance_intersection_pairs` applied member by member in the order of
   step 2, vectorised over clusters; ``"optimal"`` weights all members at once with
   :func:`payload.maths.fusion.covariance_intersection` instead).
4. **Global ids.** The fused id of a cluster is a local track id of the swarm, chosen by a rule that
   depends only on the clusters, on what each member track was labelled before and on the batch times:

   - every member track remembers the global id (its *label*) of the cluster it was last in, and
     every global id in use remembers since when it names a cluster (its *tenure*), stamped with
     the birth time of its originator (the member track whose own id it is: its batch time less its
     ``age_s``), so that UAVs that hear each other's tracks late, or first fused alone, stamp it alike;
   - a cluster's candidates are the labels its members carry that are *inherited* (the originator is
     in no current cluster) or *owned* (the originator is in this cluster), and the own ids of its
     *naming* members (a member that carries its own id or is new to this fusion; a never-used id's
     tenure starts at its batch time);
   - clusters, in the order of their smallest member key ``(uav_id, local_id)``, take the candidate
     not taken with the longest tenure (ties: the smallest id); one with none left is named after its
     smallest member.

   So a new cluster is named after its smallest member; a track joining a cluster does not rename it;
   after a split the part with the originator keeps the id and a merge keeps the id carried longest
   (not the smallest originator's: that gave lasting renamings after one-scan splits); a global id
   stays with the cluster as long as any member that carried it remains (a peer going silent leaves
   its partner holding the id; a restarted peer's new tracks join and take the id); ids are unique at
   every step (an owned id is a candidate only where its originator is). Labels of members not seen
   for ``forget_after_s`` are forgotten, and a global id unused for ``LABEL_GAP_S`` loses its tenure.
   Tenures are compared to the microsecond.
5. **Hints from the peers' fused tracks.** A UAV also hears its peers' fused batches (``hints``; each
   fused track's ``age_s`` is ``t_s`` less its id's tenure, :attr:`FusedTracks.since_s`). Each recent
   one (within ``peer_timeout_s``, predicted to ``t_s``) is paired with the clusters by global nearest
   neighbour in the association gate (cost ``d^2``), against all clusters so that a peer's track goes
   to the vehicle it is nearest. A cluster whose members are all new to this fusion or carry their own
   ids (no member carries a label from memory that is not its own) adds the peer's global id to its
   candidates, with the peer's tenure, unless that id is the own id of a track in another cluster or a
   candidate of another cluster; the choice is then step 4's (longest tenure). So a hint never
   replaces a label a cluster carries from memory, never takes an id whose originator is live
   elsewhere, and moves a cluster only to an id carried longer than its own: a UAV that has the
   memory never changes for a UAV that has not, and two UAVs cannot pass a label back and forth (an
   adopted id is carried from memory afterwards and takes no more hints).

**Agreement between UAVs.** Everything above is a deterministic function of the inputs and of the
label memory, in which the order the batches are handed in plays no part: two UAVs that fused the
same sequence of batch sets compute identical clusters, estimates and ids. UAVs see each other's
tracks a message late, so their memories differ; the tenures are stamped with track births, which
are the same on every UAV, so the UAVs converge on the id that began first (tests measure > 97 %
agreement with one-scan-old peer batches). Failure modes: (a) a UAV that starts late (or restarts)
has no memory: a cluster whose id is inherited (its originator gone before the UAV started, e.g. the
UAV's own previous boot, killed) is named after its members' own ids there at first; once it hears a
peer's fused batch naming that vehicle under the inherited id (step 5) it takes that id (carried
longer), so the UAVs disagree for a scan or two, not for good as they did without hints; without
any peer's fused batch (no peer fusing, or fusion hints not plumbed) the disagreement lasts as long
as the vehicle; (b) a pair of tracks near the edge
of the gate can be associated on one UAV and not on the other for a while; (c) local ids must be
unique across the swarm (payload.tracking.ids prefixes them with the UAV), a duplicate is refused;
(d) when a local tracker swaps two vehicles' tracks, the fused ids follow the local tracks.

Pure: no I/O, no clock; ``t_s`` and the batch times come from the messages.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from payload.maths.fusion import CRITERIA, covariance_intersection, covariance_intersection_pairs
from payload.maths.kalman import kalman_predict
from payload.maths.singer import DEFAULT_ALPHA, singer_process_noise, singer_transition
from payload.tracking.association import assign, gate, gate_threshold, position_covariances
from payload.tracking.tracker import TRACKER_SIGMA_M

__all__ = ["FusedTracks", "FusionConfig", "TrackFusion", "TrackSource"]

MIN_UAV_ID, MAX_UAV_ID = 1, 64  # the contributor mask has one bit per UAV (payload.keys)
_POS = [0, 3]
LABEL_GAP_S = 2.0  # a global id unused for longer than this starts afresh when used again (s)


class TrackSource(Protocol):
    """What :meth:`TrackFusion.step` reads from one UAV's batch (payload.wire's TrackBatch and
    payload.tracking.tracker's Tracks both qualify): ``t_s`` the time the states are valid at,
    ``track_id`` (n,) uint64, ``state`` (n, 6), ``covariance`` (n, 6, 6)."""

    t_s: float
    track_id: np.ndarray
    state: np.ndarray
    covariance: np.ndarray


@dataclass(frozen=True)
class FusionConfig:
    """Track fusion parameters (module doc). Validated: ValueError names the field.

    Attributes:
        alpha, sigma_m: Singer model used to bring batches to the common time.
        gate_probability: gate on the position difference (chi-square, 2 dof).
        peer_timeout_s: a batch older than this (before ``t_s``) is from a silent UAV and not used.
        forget_after_s: labels of member tracks not seen for this long are forgotten.
        sticky_bonus: cost reduction (in d^2) of a pair that shared a global id at the previous step.
        criterion: CI criterion, ``"trace"`` or ``"det"``.
        n_ary: ``"sequential"`` (pairwise CI member by member, vectorised) or ``"optimal"`` (weights of
            all members at once, a small optimisation per cluster of three or more).
        time_slack_s: a batch may be this much newer than ``t_s`` (clock jitter) and is then used as is.
    """

    alpha: float = DEFAULT_ALPHA
    sigma_m: float = TRACKER_SIGMA_M
    gate_probability: float = 0.997
    peer_timeout_s: float = 2.0
    forget_after_s: float = 30.0
    sticky_bonus: float = 4.0
    criterion: str = "trace"
    n_ary: str = "sequential"
    time_slack_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("alpha", "sigma_m", "peer_timeout_s", "forget_after_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
                raise ValueError(f"FusionConfig.{name}={v!r}: must be a finite number > 0")
        for name in ("sticky_bonus", "time_slack_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v < 0:
                raise ValueError(f"FusionConfig.{name}={v!r}: must be a finite number >= 0")
        p = self.gate_probability
        if isinstance(p, bool) or not isinstance(p, int | float) or not 0.0 < p < 1.0:
            raise ValueError(f"FusionConfig.gate_probability={p!r}: must be a probability in (0, 1)")
        if self.criterion not in CRITERIA:
            raise ValueError(f"FusionConfig.criterion={self.criterion!r}: must be one of {CRITERIA}")
        if self.n_ary not in ("sequential", "optimal"):
            raise ValueError(f"FusionConfig.n_ary={self.n_ary!r}: must be 'sequential' or 'optimal'")

    def replace(self, **changes: object) -> FusionConfig:
        """A copy with ``changes`` (validated)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class FusedTracks:
    """Fused tracks at ``t_s``, sorted by global id.

    ``track_id`` (m,) uint64 global ids; ``state`` (m, 6); ``covariance`` (m, 6, 6); ``contributors``
    (m,) uint64 mask, bit ``uav_id - 1`` per contributing UAV; ``n_members`` (m,). The members:
    ``member_cluster`` (p,) row of the fused track, ``member_uav`` (p,), ``member_track_id`` (p,)
    uint64, sorted by row then UAV. ``active_uavs``: the UAVs whose batches counted. ``since_s`` (m,):
    each global id's tenure (s, module doc step 4), published as ``age_s = t_s - since_s`` so that
    peers can take the fused ids as label hints.
    """

    t_s: float
    track_id: np.ndarray
    state: np.ndarray
    covariance: np.ndarray
    contributors: np.ndarray
    n_members: np.ndarray
    member_cluster: np.ndarray
    member_uav: np.ndarray
    member_track_id: np.ndarray
    active_uavs: tuple[int, ...]
    since_s: np.ndarray

    def __len__(self) -> int:
        return int(self.track_id.shape[0])

    @property
    def position(self) -> np.ndarray:
        """(m, 2) ENU positions."""
        return self.state[:, _POS]


class TrackFusion:
    """Fuses the UAVs' local tracks step by step, keeping the label memory of the global ids (module doc)."""

    def __init__(self, config: FusionConfig | None = None):
        self.config = config if config is not None else FusionConfig()
        if not isinstance(self.config, FusionConfig):
            raise ValueError(f"config={config!r}: must be a FusionConfig")
        self._gate = gate_threshold(self.config.gate_probability)
        self._fq_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._labels: dict[tuple[int, int], tuple[int, float]] = {}  # (uav, local id) -> (label, last seen)
        self._label_since: dict[int, tuple[float, float]] = {}  # global id -> (naming since, last used)
        self.t_s: float | None = None

    @property
    def n_remembered(self) -> int:
        """Member tracks whose label is remembered."""
        return len(self._labels)

    def step(
        self, t_s: float | None, tracks_by_uav: Mapping[int, TrackSource],
        hints: Mapping[int, TrackSource] | None = None,
    ) -> FusedTracks:
        """Fuse the latest batch of each UAV at time ``t_s`` (None: the newest batch's time).

        Args:
            t_s: fusion time (s), from message timestamps.
            tracks_by_uav: ``{uav_id: batch}`` with ``uav_id`` in 1..64 and each batch a
                :class:`TrackSource`; batches older than ``peer_timeout_s`` are ignored.
            hints: ``{uav_id: fused batch}``, the peers' latest fused tracks (a :class:`TrackSource`
                whose ``track_id`` are global ids, with ``age_s`` = ``t_s`` less the id's tenure): label
                hints for clusters new to this fusion (module doc, step 5); those older than
                ``peer_timeout_s`` are ignored.

        Raises:
            ValueError: a bad uav id, a batch of wrong shapes or non-finite values, a batch newer than
                ``t_s`` by more than ``time_slack_s``, ``t_s`` earlier than the previous step, or a
                local track id present in two UAVs' batches (names the field).
        """
        c = self.config
        batches = self._check(t_s, tracks_by_uav)
        hinted = self._check(t_s, hints, "hints", unique_across=False) if hints else {}
        if t_s is None:
            t_s = max((b[0] for b in batches.values()), default=self.t_s if self.t_s is not None else 0.0)
        t_s = float(t_s)
        active = [u for u in sorted(batches) if t_s - batches[u][0] <= c.peer_timeout_s]

        # 1. common time
        preds = {}
        for u in active:
            tb, ids, x, P = batches[u]
            dt = t_s - tb
            if dt > 1e-9 and ids.size:
                F, Q = self._fq(dt)
                x, P = kalman_predict(x, P, F, Q)
            preds[u] = (ids, x, P)

        # 2-3. association and sequential CI, UAV by UAV in increasing uav_id
        cx = np.empty((0, 6))
        cP = np.empty((0, 6, 6))
        m_cluster: list[np.ndarray] = []
        m_uav: list[np.ndarray] = []
        m_id: list[np.ndarray] = []
        m_foreign: list[np.ndarray] = []  # the member carries a remembered label not its own id
        c_prev = np.empty(0, np.uint64)  # previous label of each cluster's first member
        c_known = np.empty(0, bool)  # ... if it had one
        for u in active:
            ids, x, P = preds[u]
            if ids.size == 0:
                continue
            prev, known = self._previous_labels(u, ids)
            foreign = known & (prev != ids)
            nc = cx.shape[0]
            if nc:
                g = gate(cx[:, _POS], position_covariances(cP), x[:, _POS], position_covariances(P),
                         self._gate)
                cost = g.d2.copy()
                same = c_known[g.track_idx] & known[g.meas_idx] & (c_prev[g.track_idx] == prev[g.meas_idx])
                cost[same] = np.maximum(cost[same] - c.sticky_bonus, 0.0)
                a = assign(nc, ids.size, g.track_idx, g.meas_idx, cost, miss_cost=self._gate)
                ci, tj = a.track_idx, a.meas_idx
                if ci.size:
                    fx, fP, _ = covariance_intersection_pairs(cx[ci], cP[ci], x[tj], P[tj], c.criterion)
                    cx, cP = cx.copy(), cP.copy()
                    cx[ci], cP[ci] = fx, fP
                    m_cluster.append(ci)
                    m_uav.append(np.full(ci.size, u))
                    m_id.append(ids[tj])
                    m_foreign.append(foreign[tj])
                new = a.unmatched_measurements
            else:
                new = np.arange(ids.size)
            cx = np.concatenate([cx, x[new]])
            cP = np.concatenate([cP, P[new]])
            c_prev = np.concatenate([c_prev, prev[new]])
            c_known = np.concatenate([c_known, known[new]])
            m_cluster.append(np.arange(nc, nc + new.size))
            m_uav.append(np.full(new.size, u))
            m_id.append(ids[new])
            m_foreign.append(foreign[new])

        if m_cluster:
            mc = np.concatenate(m_cluster)
            mu = np.concatenate(m_uav).astype(np.int64)
            mi = np.concatenate(m_id).astype(np.uint64)
            mf = np.concatenate(m_foreign)
        else:
            mc, mu, mi = np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, np.uint64)
            mf = np.empty(0, bool)
        order = np.lexsort((mu, mc))
        mc, mu, mi, mf = mc[order], mu[order], mi[order], mf[order]
        n_clusters = cx.shape[0]
        if c.n_ary == "optimal" and n_clusters:
            cx, cP = self._optimal(cx, cP, mc, mu, mi, preds)

        # 4-5. global ids, with the peers' fused ids as hints
        births = self._births(active, batches, tracks_by_uav)
        may_take_hints = np.bincount(mc, weights=mf, minlength=n_clusters) == 0  # module doc, step 5
        cluster_hints = self._match_hints(t_s, cx, cP, hinted, hints, may_take_hints)
        labels, tenure = self._assign_labels(n_clusters, mc, mu, mi, t_s, births, cluster_hints,
                                             may_take_hints)
        rank = np.argsort(labels, kind="stable")
        inv = np.empty(n_clusters, np.int64)
        inv[rank] = np.arange(n_clusters)
        mc = inv[mc]
        order = np.lexsort((mu, mc))
        mc, mu, mi = mc[order], mu[order], mi[order]
        contributors = np.zeros(n_clusters, np.uint64)
        np.bitwise_or.at(contributors, mc, np.left_shift(np.uint64(1), (mu - 1).astype(np.uint64)))
        self.t_s = t_s
        return FusedTracks(
            t_s=t_s,
            track_id=labels[rank],
            state=cx[rank],
            covariance=cP[rank],
            contributors=contributors,
            n_members=np.bincount(mc, minlength=n_clusters),
            member_cluster=mc,
            member_uav=mu,
            member_track_id=mi,
            active_uavs=tuple(active),
            since_s=tenure[rank],
        )

    # --------------------------------------------------------------------- internals

    def _check(self, t_s: float | None, tracks_by_uav: Mapping[int, TrackSource], what: str = "tracks",
               unique_across: bool = True) -> dict:
        if not isinstance(tracks_by_uav, Mapping):
            name = "tracks_by_uav" if what == "tracks" else what
            raise ValueError(f"{name}={type(tracks_by_uav).__name__}: must be a mapping uav_id -> tracks")
        if t_s is not None:
            if isinstance(t_s, bool) or not isinstance(t_s, int | float | np.floating | np.integer):
                raise ValueError(f"t_s={t_s!r}: must be a number (s) or None")
            if not np.isfinite(t_s):
                raise ValueError(f"t_s={t_s!r}: must be finite (s)")
            if self.t_s is not None and t_s < self.t_s:
                raise ValueError(f"t_s={t_s!r}: earlier than the previous fusion at {self.t_s!r} (s)")
        out = {}
        owner: dict[int, int] = {}
        for u, b in tracks_by_uav.items():
            bad_u = isinstance(u, bool) or not isinstance(u, int | np.integer)
            if bad_u or not MIN_UAV_ID <= u <= MAX_UAV_ID:
                raise ValueError(f"uav_id={u!r}: must be an integer in {MIN_UAV_ID}..{MAX_UAV_ID}")
            u = int(u)
            missing = [a for a in ("t_s", "track_id", "state", "covariance") if not hasattr(b, a)]
            if missing:
                raise ValueError(f"{what}[{u}]: {type(b).__name__} has no {', '.join(missing)}")
            tb = float(b.t_s)
            if not np.isfinite(tb):
                raise ValueError(f"{what}[{u}].t_s={b.t_s!r}: must be finite (s)")
            if t_s is not None and tb > t_s + self.config.time_slack_s:
                raise ValueError(f"{what}[{u}].t_s={tb!r}: newer than the fusion time t_s={t_s!r}")
            ids = np.asarray(b.track_id, dtype=np.uint64)
            n = ids.shape[0] if ids.ndim == 1 else -1
            x = np.asarray(b.state, dtype=float)
            P = np.asarray(b.covariance, dtype=float)
            if ids.ndim != 1 or x.shape != (n, 6) or P.shape != (n, 6, 6):
                raise ValueError(
                    f"{what}[{u}]: track_id {ids.shape}, state {x.shape}, covariance {P.shape}: "
                    "expected (n,), (n, 6), (n, 6, 6)"
                )
            if not (np.isfinite(x).all() and np.isfinite(P).all()):
                raise ValueError(f"{what}[{u}]: state or covariance not finite")
            if unique_across and np.unique(ids).size != ids.size:
                srt = np.sort(ids)
                dup = int(srt[np.flatnonzero(srt[1:] == srt[:-1])[0]])
                raise ValueError(f"{what}[{u}].track_id: {dup} twice")
            for i in ids.tolist() if unique_across else ():
                other = owner.setdefault(i, u)
                if other != u:
                    raise ValueError(
                        f"{what}[{u}].track_id: {i} also in the batch of uav {other} "
                        "(local ids must be unique across the swarm)"
                    )
            out[u] = (tb, ids, x, P)
        return out

    def _fq(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        key = round(dt, 9)
        fq = self._fq_cache.get(key)
        if fq is None:
            if len(self._fq_cache) >= 256:
                self._fq_cache.clear()
            fq = (singer_transition(key, self.config.alpha),
                  singer_process_noise(key, self.config.alpha, self.config.sigma_m))
            self._fq_cache[key] = fq
        return fq

    def _previous_labels(self, u: int, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(labels (n,) uint64, known (n,) bool) remembered for UAV u's tracks ``ids``."""
        got = list(map(self._labels.get, zip(itertools.repeat(u), ids.tolist())))
        known = np.fromiter((g is not None for g in got), dtype=bool, count=len(got))
        labels = np.fromiter((g[0] if g is not None else 0 for g in got), dtype=np.uint64, count=len(got))
        return labels, known

    def _optimal(self, cx, cP, mc, mu, mi, preds):
        """Recompute clusters of three or more members with jointly optimal CI weights."""
        cx, cP = cx.copy(), cP.copy()
        counts = np.bincount(mc, minlength=cx.shape[0])
        rows = {u: {int(i): k for k, i in enumerate(preds[u][0].tolist())} for u in preds}
        for cl in np.flatnonzero(counts >= 3):
            sel = np.flatnonzero(mc == cl)
            xs = np.stack([preds[int(mu[s])][1][rows[int(mu[s])][int(mi[s])]] for s in sel])
            Ps = np.stack([preds[int(mu[s])][2][rows[int(mu[s])][int(mi[s])]] for s in sel])
            r = covariance_intersection(xs, Ps, self.config.criterion)
            cx[cl], cP[cl] = r.mean, r.cov
        return cx, cP

    @staticmethod
    def _births(active: list[int], batches, tracks_by_uav: Mapping[int, TrackSource]) -> dict[int, float]:
        """Each active track's birth time, ``t_batch - age_s``: the same on every UAV however late it
        heard the track (the batch time alone when a batch has no usable ``age_s``)."""
        out: dict[int, float] = {}
        for u in active:
            tb, ids = batches[u][0], batches[u][1]
            age = _ages(tracks_by_uav[u], ids)
            out.update(zip(ids.tolist(), (tb - age).tolist(), strict=True))
        return out

    def _match_hints(
        self, t_s: float, cx: np.ndarray, cP: np.ndarray, hinted: dict,
        hints: Mapping[int, TrackSource] | None, may_take: np.ndarray,
    ) -> list[list[tuple[int, float]]]:
        """Per cluster, the ``(global id, tenure)`` of the peers' fused tracks it is paired with: each
        peer's fused batch (recent, predicted to ``t_s``) against the clusters ``cx`` (n, 6), ``cP``
        (n, 6, 6) by global nearest neighbour in the association gate (module doc, step 5).

        Only the clusters that ``may_take`` (n,) hints use them, so only the gated graph's connected
        components holding such a cluster are assigned (the assignment of a component does not
        depend on the others: the same pairs as assigning all); the lists of the other clusters, not
        used, are empty or hold what their component gave."""
        c = self.config
        out: list[list[tuple[int, float]]] = [[] for _ in range(cx.shape[0])]
        if not cx.shape[0] or not may_take.any():
            return out
        for u in sorted(hinted):
            tb, ids, x, P = hinted[u]
            if not ids.size or t_s - tb > c.peer_timeout_s or tb > t_s + c.time_slack_s:
                continue
            age = _ages(hints[u] if hints is not None else None, ids)
            dt = t_s - tb
            if dt > 1e-9:
                F, Q = self._fq(dt)
                x, P = kalman_predict(x, P, F, Q)
            g = gate(cx[:, _POS], position_covariances(cP), x[:, _POS], position_covariances(P), self._gate)
            keep = _in_components_of(cx.shape[0], ids.size, g.track_idx, g.meas_idx, may_take)
            a = assign(cx.shape[0], ids.size, g.track_idx[keep], g.meas_idx[keep], g.d2[keep],
                       miss_cost=self._gate)
            for ci, tj in zip(a.track_idx.tolist(), a.meas_idx.tolist(), strict=True):
                out[ci].append((int(ids[tj]), tb - float(age[tj])))
        return out

    def _assign_labels(
        self, n: int, mc: np.ndarray, mu: np.ndarray, mi: np.ndarray, t_s: float, births: Mapping[int, float],
        hints: list[list[tuple[int, float]]], may_take: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The global id of each of the n clusters and its tenure (module doc, steps 4-5); updates the
        label memory. ``hints``: per cluster, the peers' ``(global id, tenure)`` paired with it;
        ``may_take`` (n,): the clusters none of whose members carries a remembered label not its own."""
        mem, since = self._labels, self._label_since
        members: list[list[tuple[int, int]]] = [[] for _ in range(n)]
        for cl, u, i in zip(mc.tolist(), mu.tolist(), mi.tolist(), strict=True):
            members[cl].append((u, i))  # sorted by uav within a cluster (mc, mu order)
        where = {i: cl for cl, ms in enumerate(members) for _, i in ms}  # local id -> its cluster
        born = births  # a member's birth, alike on all UAVs (every active track is a member)
        label: list[int | None] = [None] * n
        taken: set[int] = set()
        # each cluster's candidates: a label its members carry that is inherited (originator in no
        # cluster) or owned (originator here), or the own id of a naming member (new, or carrying its
        # own id)
        cands: list[set[int]] = []
        for cl in range(n):
            cs: set[int] = set()
            for k in members[cl]:
                got = mem.get(k)
                if got is None or got[0] == k[1]:
                    cs.add(k[1])
                elif where.get(got[0], cl) == cl:
                    cs.add(got[0])
            cands.append(cs)
        # step 5: a cluster whose members are new here or carry their own ids also takes the peers'
        # fused ids paired with it, unless another cluster has that id as a candidate or its originator
        # is elsewhere
        hint_since: dict[int, float] = {}
        if any(hints):
            claimed: dict[int, int] = {}
            for cs in cands:
                for lab in cs:
                    claimed[lab] = claimed.get(lab, 0) + 1
            for cl in np.flatnonzero(may_take).tolist():
                if not hints[cl]:
                    continue
                for lab, ten in hints[cl]:
                    if where.get(lab, cl) != cl or claimed.get(lab, 0) > (lab in cands[cl]):
                        continue
                    cands[cl].add(lab)
                    hint_since[lab] = min(ten, hint_since.get(lab, ten))

        def tenure(lab: int) -> float:
            if lab in since:
                return since[lab][0]
            return born[lab] if lab in born else hint_since.get(lab, t_s)

        # clusters in the order of their smallest member key; each takes its longest-carried candidate
        # not taken (tenures compared to the microsecond: a hint's tenure comes back from a peer's
        # t_s - age_s, within rounding of the originator's birth)
        for cl in sorted(range(n), key=lambda c: members[c][0]):
            cs = cands[cl] - taken
            if len(cs) == 1:
                label[cl] = next(iter(cs))
            elif cs:
                label[cl] = min(cs, key=lambda lab: (round(tenure(lab), 6), lab))
            else:  # every label it carries went to a cluster that carried it longer: its smallest member
                label[cl] = members[cl][0][1]
            taken.add(label[cl])
        # remember, forget
        held = np.empty(n)
        for cl, ms in enumerate(members):
            for k in ms:
                mem[k] = (label[cl], t_s)
            got = since.get(label[cl])
            since[label[cl]] = (got[0] if got is not None else tenure(label[cl]), t_s)
            held[cl] = since[label[cl]][0]
        horizon = t_s - self.config.forget_after_s
        for k in [k for k, (_, seen) in mem.items() if seen < horizon]:
            del mem[k]
        for lab in [lab for lab, (_, used) in since.items() if used < t_s - LABEL_GAP_S]:
            del since[lab]
        return np.array(label, dtype=np.uint64), held


def _in_components_of(n_rows: int, n_cols: int, rows: np.ndarray, cols: np.ndarray,
                      chosen: np.ndarray) -> np.ndarray:
    """(p,) which pairs ``(rows, cols)`` of a bipartite graph lie in a connected component holding a
    ``chosen`` (n_rows,) row."""
    if not rows.size or chosen[rows].all():
        return np.ones(rows.size, bool)
    graph = coo_matrix((np.ones(rows.size), (rows, cols + n_rows)), shape=(n_rows + n_cols,) * 2)
    _, label = connected_components(graph, directed=False)
    wanted = np.zeros(label.max() + 1, bool)
    wanted[label[:n_rows][chosen]] = True
    return wanted[label[rows]]


def _ages(batch: object, ids: np.ndarray) -> np.ndarray:
    """A batch's ``age_s`` (n,) when it carries a usable one (finite, >= 0, one per id), else zeros."""
    age = getattr(batch, "age_s", None)
    age = None if age is None else np.asarray(age, dtype=float)
    if age is None or age.shape != ids.shape or not (np.isfinite(age) & (age >= 0.0)).all():
        return np.zeros(ids.shape)
    return age
