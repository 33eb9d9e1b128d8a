"""The scoring of ``python -m bench.alerts``: alerts and fused tracks against the emulator's truth (pure).

No I/O and no clock: the record readers (bench.alert_records) hand this module arrays and rows, every
time already on the **traffic clock** (seconds of the emulator's ground traffic, ``truth.csv``'s ``t``;
bench.alert_records says how each clock is mapped onto it). One run's inputs are a :class:`RunInput`;
:func:`score_run` gives its :class:`RunScore`; :func:`aggregate` pools runs into the figures
``bench.alerts`` prints.

**Clocks** (the conversions, pure, used by the readers):

- a message time ``t_s`` (detections, fused tracks, the ground link's alerts and samples; UNIX time by
  default) is ``UAV time + clock_offset_s`` and the traffic time is ``UAV time - traffic_offset_s``
  (sitl/record.py's meta.json), so ``traffic = t_s - clock_offset_s - traffic_offset_s``
  (:func:`traffic_time_of_message`);
- a wall time (the console's receipt of an alert, UNIX seconds) becomes UAV time through the sim
  clock's ``uav = K * wall + c`` (sitl/clock.py, ``K`` the speed-up): ``c`` is estimated from anchor
  pairs (UAV time, wall time) stamped at the same instant -- each STATUSTEXT the emulated autopilots
  logged (``statustext_uav<N>.jsonl``: ``t_s`` and ``wall_time_s`` read together) -- as the median of
  ``uav_i - K wall_i`` (:func:`wall_to_uav_intercept`); then traffic time as above.

**Association** (:func:`nearest_vehicles`, :func:`associate_alerts`): each fused track sample (the
ground link's ``track_samples``, 1 s apart) is given the truth vehicle nearest to it at its time if
that one is within :data:`ASSOC_RADIUS_M`, else none. An alert belongs to the vehicle that most of its
track's samples in the :data:`ASSOC_WINDOW_S` before the alert (its ``t_s`` included) were given
(plurality vote, "none" being a candidate; a tie goes to a vehicle rather than to none, and between
vehicles to the one nearest on average); with no sample
there, the vehicle nearest the alert's own position. No vehicle: the alert is *unassociated*.

**Cases** (:class:`Case`): the injected behaviours' truth intervals (``behaviours.csv``). Behaviour
names are the behaviour library's; an alert's behaviour is mapped to the injected one it detects by
:data:`ALERT_FAMILY` (``circling-again`` is circling's worrying repeat), others keep their name. A case
is *scored* when it ended at least :data:`MIN_TAIL_S` before the run ended (the chain's decision lag
must have had time to speak) and the injector says it was ``done``; the others (later, or
``partial``: a weave of fewer than three lane changes, a behaviour still going at the end) are
reported as unscored and count in nothing but the windows below (their alerts are true or cross, not
false alarms). A ``failed`` injection (no interval: the behaviour never happened) is no case at all:
its vehicle is ordinary traffic.

Each alert is exactly one of:

- **true**: associated with vehicle ``v``, its family the behaviour ``b`` of a case of ``v``, its
  ``t_s`` within ``[t_start - LEAD_S, t_end + GRACE_S]`` of that case;
- **cross**: associated with a vehicle in such a window of one of its cases, of another family (e.g.
  ``rapid-lane-change`` during a weave): not a false alarm (the vehicle was not ordinary traffic) and
  not a detection;
- **false alarm**: unassociated, or on a vehicle outside every window of its cases.

Figures:

- **recall** of a behaviour: scored cases with at least one true alert, over scored cases;
- **false alarms per vehicle-hour**: false alarms over the *ordinary vehicle-hours in view*: for each
  vehicle, the time it was in view (detected by some UAV, detections less than :data:`VIEW_GAP_S`
  apart joined; the truth presence when no detection record is given) less its cases' windows
  ``[t_start - LEAD_S, t_end + GRACE_S]``. Per behaviour: those of its family. **Worrying** false
  alarms: those of level ``worrying`` only;
- **precision**: true alerts over all alerts;
- **latency** of a caught case: the traffic time its first true alert (first at the console) reached
  the console, minus the case's end (sim s; negative when caught before the behaviour ended);
  p50/p95 (linear interpolation) over caught cases that reached the console;
- **tracks per vehicle**: distinct fused track ids given to a vehicle by at least
  :data:`MIN_TRACK_SAMPLES` samples, averaged over the vehicles that have at least one;
- **clear hops per track-minute**: bench.town_hops.clear_hops on the track samples placed on its
  0.5 s scan grid, looked at every :data:`HOP_STEP_S` (its 5 s; town_hops' far and near distances);
- **position error**: the distance from each fused sample to its vehicle (samples with a vehicle
  within :data:`ASSOC_RADIUS_M`): median (``position_error_m``) and RMS.

**Development and held-out sets** (:func:`split_of`): :data:`DEV_NETWORKS` x :data:`DEV_SEEDS` (the
``grid`` network, seeds 1-3) is the only data future tuning may look at; runs on other network kinds
with seeds >= :data:`HELD_OUT_MIN_SEED` are held out (no threshold of the project was chosen on them)
and reported apart. Anything else is neither (counted in the totals only).
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from bench.town_hops import FAR_M as HOP_FAR_M
from bench.town_hops import NEAR_M as HOP_NEAR_M
from bench.town_hops import STEP_SCANS as HOP_STEP_SCANS
from bench.town_hops import T as HOP_SCAN_S
from bench.town_hops import clear_hops

__all__ = [
    "ALERT_FAMILY",
    "ASSOC_RADIUS_M",
    "ASSOC_WINDOW_S",
    "BEHAVIOURS",
    "DEV_NETWORKS",
    "DEV_SEEDS",
    "GRACE_S",
    "HELD_OUT_MIN_SEED",
    "HOP_STEP_S",
    "LEAD_S",
    "MIN_TAIL_S",
    "MIN_TRACK_SAMPLES",
    "VIEW_GAP_S",
    "AlertRow",
    "Case",
    "RunInput",
    "RunScore",
    "TruthTable",
    "aggregate",
    "associate_alerts",
    "family",
    "interval_seconds",
    "nearest_vehicles",
    "score_run",
    "split_of",
    "traffic_time_of_message",
    "view_intervals",
    "wall_to_uav_intercept",
]

BEHAVIOURS = ("weaving", "turn-back", "circling", "loitering", "erratic-speed")  # the injectable ones
ALERT_FAMILY = {"circling-again": "circling"}  # a rule that raises the same behaviour again, worrying

# An alert belongs to the vehicle its track followed over the last 10 s (10 samples at the record's 1 s
# decimation): long enough to outvote a sample or two near a passing vehicle, short enough that a track
# which hopped an hour ago is judged by whom it follows now. 20 m: the fused error at the paper's noise
# is a few metres (median ~3-6 m), lanes are 3.5 m apart, and vehicles in a queue 7-10 m apart, so the
# nearest vehicle within 20 m is the one followed, while a track 20 m from every vehicle follows none.
ASSOC_WINDOW_S = 10.0
ASSOC_RADIUS_M = 20.0
# An alert of a behaviour may come up to 60 s after the behaviour ended: the ground link's decision lag
# (~23 message s, bench.load) and a rule's window that still holds the behaviour after its end (weaving
# 23 s, turn-back 30 s); 5 s before its start: the behaviour's truth interval is where the injector put
# it, while the fixed-lag smoother and the rule windows may see its first signs a little earlier.
GRACE_S = 60.0
LEAD_S = 5.0
# A case that ended within 30 s of the run's end had no fair chance to be alerted (decision lag ~23 s).
MIN_TAIL_S = 30.0
# Detections of a vehicle less than 10 s apart are one stretch in view (pd 0.9 leaves gaps of a scan
# or two; 10 s is the ground link's track time-out scale).
VIEW_GAP_S = 10.0
# A track counts for a vehicle after 3 samples (3 s) near it: fewer is a track passing by.
MIN_TRACK_SAMPLES = 3
HOP_STEP_S = HOP_STEP_SCANS * HOP_SCAN_S  # 5 s, bench.town_hops' step

DEV_NETWORKS = ("grid",)
DEV_SEEDS = (1, 2, 3)
HELD_OUT_MIN_SEED = 100

_FAR = 1e9  # an absent vehicle's distance (town_hops: "a vehicle absent at scan k far away")


# ----------------------------------------------------------------------------------- sets, clocks


def split_of(network: str, seed: int) -> str:
    """``dev``, ``held_out`` or ``other`` (module doc)."""
    if network in DEV_NETWORKS and seed in DEV_SEEDS:
        return "dev"
    if network not in DEV_NETWORKS and seed >= HELD_OUT_MIN_SEED:
        return "held_out"
    return "other"


def traffic_time_of_message(t_s: np.ndarray | float, clock_offset_s: float, traffic_offset_s: float = 0.0
                            ) -> np.ndarray | float:
    """Traffic time of a message time ``t_s`` (a number or an array; module doc)."""
    if np.ndim(t_s) == 0:
        return float(t_s) - clock_offset_s - traffic_offset_s
    return np.asarray(t_s, dtype=float) - clock_offset_s - traffic_offset_s


def wall_to_uav_intercept(uav_s: Sequence[float], wall_s: Sequence[float], speedup: float) -> float:
    """``c`` of ``uav = speedup * wall + c`` from anchor pairs stamped together (module doc): the median
    of ``uav_i - speedup * wall_i``. ValueError without anchors."""
    u, w = np.asarray(uav_s, dtype=float), np.asarray(wall_s, dtype=float)
    if u.shape != w.shape or u.ndim != 1:
        raise ValueError(f"uav_s shape {u.shape} and wall_s shape {w.shape}: need two (n,) arrays")
    if u.size == 0:
        raise ValueError("no anchor (UAV time, wall time) pairs: cannot map the wall clock to sim time")
    if not speedup > 0:
        raise ValueError(f"speedup={speedup!r}: must be > 0")
    return float(np.median(u - speedup * w))


# ----------------------------------------------------------------------------------- inputs


@dataclass(frozen=True)
class TruthTable:
    """Every vehicle's truth positions: ``vehicle_ids`` (V,), per vehicle ``t_s`` (k,) increasing and
    ``xy_m`` (k, 2) ENU, traffic time. A vehicle is present from its first to its last row."""

    vehicle_ids: tuple[str, ...]
    t_s: tuple[np.ndarray, ...]
    xy_m: tuple[np.ndarray, ...]

    def __post_init__(self):
        if not len(self.vehicle_ids) == len(self.t_s) == len(self.xy_m):
            raise ValueError("vehicle_ids, t_s and xy_m must have one entry per vehicle")
        for v, t, xy in zip(self.vehicle_ids, self.t_s, self.xy_m, strict=True):
            if t.ndim != 1 or xy.shape != (t.size, 2) or t.size == 0:
                raise ValueError(f"vehicle {v!r}: t_s (k,) and xy_m (k, 2) with k >= 1, got {t.shape}, "
                                 f"{xy.shape}")
            if t.size > 1 and np.any(np.diff(t) <= 0):
                raise ValueError(f"vehicle {v!r}: t_s must be strictly increasing")

    @classmethod
    def from_rows(cls, vehicle_id: Sequence[str], t_s, x_m, y_m) -> TruthTable:
        """From flat rows (any order; a repeated (vehicle, t) keeps its last row)."""
        t, x, y = (np.asarray(a, dtype=float) for a in (t_s, x_m, y_m))
        by: dict[str, dict[float, tuple[float, float]]] = defaultdict(dict)
        for v, ti, xi, yi in zip(vehicle_id, t.tolist(), x.tolist(), y.tolist(), strict=True):
            by[v][ti] = (xi, yi)
        ids = tuple(sorted(by))
        ts, xys = [], []
        for v in ids:
            rows = sorted(by[v].items())
            ts.append(np.array([r[0] for r in rows]))
            xys.append(np.array([r[1] for r in rows]).reshape(-1, 2))
        return cls(ids, tuple(ts), tuple(xys))

    def positions(self, times_s) -> np.ndarray:
        """(T, V, 2) positions at ``times_s`` (T,), linear between rows; NaN where a vehicle is absent."""
        q = np.asarray(times_s, dtype=float).reshape(-1)
        out = np.full((q.size, len(self.vehicle_ids), 2), np.nan)
        for j, (t, xy) in enumerate(zip(self.t_s, self.xy_m, strict=True)):
            inside = (q >= t[0]) & (q <= t[-1])
            if inside.any():
                out[inside, j, 0] = np.interp(q[inside], t, xy[:, 0])
                out[inside, j, 1] = np.interp(q[inside], t, xy[:, 1])
        return out

    def presence(self) -> dict[str, list[tuple[float, float]]]:
        """Each vehicle's one interval of presence."""
        return {v: [(float(t[0]), float(t[-1]))] for v, t in zip(self.vehicle_ids, self.t_s, strict=True)}


@dataclass(frozen=True)
class Case:
    """One injected behaviour: ``behaviour`` by ``vehicle_id`` over ``[t_start_s, t_end_s]`` (traffic s);
    ``status`` the injector's (``done``; ``partial``: begun, not completed as asked, or still going when
    the run ended, ``t_end_s`` then inf)."""

    vehicle_id: str
    behaviour: str
    t_start_s: float
    t_end_s: float
    status: str = "done"

    def window(self) -> tuple[float, float]:
        """Where its alerts may fall (module doc)."""
        return (self.t_start_s - LEAD_S, self.t_end_s + GRACE_S)


@dataclass(frozen=True)
class AlertRow:
    """One alert of the ground link's record: ``t_s`` traffic time of the fused sample that raised it,
    ``x_m, y_m`` its position (ENU; NaN when unknown), ``console_t_s`` the traffic time it reached the
    console (None when the console did not show it)."""

    seq: int
    track_id: int
    t_s: float
    behaviour: str
    level: str
    x_m: float = math.nan
    y_m: float = math.nan
    console_t_s: float | None = None


@dataclass(frozen=True)
class RunInput:
    """One run: ``truth``, its ``cases``, the ``alerts``, the fused ``samples`` ({track id: (t_s (k,),
    xy_m (k, 2))}, traffic time), the vehicles' ``view`` intervals ({vehicle: [(t0, t1)...]}; None: the
    truth presence), and the traffic time the run ended, ``t_end_s``."""

    truth: TruthTable
    cases: tuple[Case, ...]
    alerts: tuple[AlertRow, ...]
    samples: Mapping[int, tuple[np.ndarray, np.ndarray]]
    t_end_s: float
    view: Mapping[str, Sequence[tuple[float, float]]] | None = None


def family(behaviour: str) -> str:
    """The injected behaviour an alert of ``behaviour`` detects (module doc)."""
    return ALERT_FAMILY.get(behaviour, behaviour)


# ----------------------------------------------------------------------------------- intervals


def view_intervals(times_by_vehicle: Mapping[str, Iterable[float]], gap_s: float = VIEW_GAP_S
                   ) -> dict[str, list[tuple[float, float]]]:
    """Each vehicle's stretches in view: its detection times sorted, joined where less than ``gap_s``
    apart (a single detection is a stretch of length 0)."""
    out: dict[str, list[tuple[float, float]]] = {}
    for v, ts in times_by_vehicle.items():
        t = np.unique(np.asarray(list(ts), dtype=float))
        if t.size == 0:
            continue
        cut = np.flatnonzero(np.diff(t) >= gap_s)
        starts = np.concatenate([[0], cut + 1])
        ends = np.concatenate([cut, [t.size - 1]])
        out[v] = [(float(t[a]), float(t[b])) for a, b in zip(starts, ends, strict=True)]
    return out


def _merge(iv: Iterable[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for a, b in sorted(iv):
        if b < a:
            continue
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def interval_seconds(intervals: Iterable[tuple[float, float]], minus: Iterable[tuple[float, float]] = (),
                     within: tuple[float, float] = (-math.inf, math.inf)) -> float:
    """Total length of the union of ``intervals`` clipped to ``within``, less the union of ``minus``."""
    lo, hi = within
    keep = _merge((max(a, lo), min(b, hi)) for a, b in intervals)
    cut = _merge(minus)
    total = 0.0
    for a, b in keep:
        total += b - a
        for c, d in cut:
            total -= max(0.0, min(b, d) - max(a, c))
    return total


# ----------------------------------------------------------------------------------- association


def nearest_vehicles(truth: TruthTable, t_s: np.ndarray, xy_m: np.ndarray, radius_m: float = ASSOC_RADIUS_M
                     ) -> tuple[np.ndarray, np.ndarray]:
    """For points ``xy_m`` (n, 2) at ``t_s`` (n,): the index of the nearest present vehicle within
    ``radius_m`` (-1: none) and its distance (inf: none), each (n,)."""
    t = np.asarray(t_s, dtype=float).reshape(-1)
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    if xy.shape[0] != t.size:
        raise ValueError(f"xy_m shape {xy.shape}: expected ({t.size}, 2)")
    idx = np.full(t.size, -1)
    dist = np.full(t.size, np.inf)
    if t.size == 0 or not truth.vehicle_ids:
        return idx, dist
    ut, inv = np.unique(t, return_inverse=True)
    pos = truth.positions(ut)  # (U, V, 2)
    chunk = 4096
    for a in range(0, t.size, chunk):
        sl = slice(a, a + chunk)
        d = np.hypot(*(pos[inv[sl]] - xy[sl, None, :]).transpose(2, 0, 1))  # (m, V)
        d = np.where(np.isnan(d), np.inf, d)
        j = np.argmin(d, axis=1)
        dj = d[np.arange(j.size), j]
        ok = dj <= radius_m
        idx[sl] = np.where(ok, j, -1)
        dist[sl] = np.where(ok, dj, np.inf)
    return idx, dist


@dataclass(frozen=True)
class _Given:
    """Every fused sample's vehicle (index into truth.vehicle_ids, -1 none) and distance, per track."""

    t_s: dict[int, np.ndarray]
    xy_m: dict[int, np.ndarray]
    vehicle: dict[int, np.ndarray]
    dist_m: dict[int, np.ndarray]


def _give(truth: TruthTable, samples: Mapping[int, tuple[np.ndarray, np.ndarray]], radius_m: float) -> _Given:
    tids = sorted(samples)
    ts = [np.asarray(samples[k][0], dtype=float).reshape(-1) for k in tids]
    xys = [np.asarray(samples[k][1], dtype=float).reshape(-1, 2) for k in tids]
    for k, t, xy in zip(tids, ts, xys, strict=True):
        if xy.shape[0] != t.size:
            raise ValueError(f"track {k}: {t.size} times but xy_m of shape {xy.shape}")
    if tids:
        idx, dist = nearest_vehicles(truth, np.concatenate(ts), np.concatenate(xys), radius_m)
    else:
        idx, dist = np.zeros(0, int), np.zeros(0)
    bounds = np.cumsum([0] + [t.size for t in ts])
    return _Given(dict(zip(tids, ts, strict=True)), dict(zip(tids, xys, strict=True)),
                  {k: idx[bounds[i]:bounds[i + 1]] for i, k in enumerate(tids)},
                  {k: dist[bounds[i]:bounds[i + 1]] for i, k in enumerate(tids)})


def _vote(vehicles: np.ndarray, dists: np.ndarray) -> int:
    """Plurality of the samples' vehicles (-1 = none, a candidate too); ties to the smallest mean distance."""
    c = Counter(vehicles.tolist())
    top = max(c.values())
    best = [v for v, n in c.items() if n == top]
    if len(best) == 1:
        return best[0]
    real = [v for v in best if v >= 0]
    if not real:
        return -1
    return min(real, key=lambda v: (float(np.mean(dists[vehicles == v])), v))


def associate_alerts(alerts: Sequence[AlertRow], truth: TruthTable,
                     samples: Mapping[int, tuple[np.ndarray, np.ndarray]], radius_m: float = ASSOC_RADIUS_M,
                     window_s: float = ASSOC_WINDOW_S, given: _Given | None = None) -> list[str | None]:
    """The vehicle of each alert, None when unassociated (module doc)."""
    g = given if given is not None else _give(truth, samples, radius_m)
    out: list[str | None] = []
    for a in alerts:
        t = g.t_s.get(a.track_id)
        j = -1
        if t is not None:
            m = (t >= a.t_s - window_s) & (t <= a.t_s + 1e-6)
            if m.any():
                j = _vote(g.vehicle[a.track_id][m], g.dist_m[a.track_id][m])
                out.append(truth.vehicle_ids[j] if j >= 0 else None)
                continue
        if math.isfinite(a.x_m) and math.isfinite(a.y_m):
            idx, _ = nearest_vehicles(truth, np.array([a.t_s]), np.array([[a.x_m, a.y_m]]), radius_m)
            j = int(idx[0])
        out.append(truth.vehicle_ids[j] if j >= 0 else None)
    return out


# ----------------------------------------------------------------------------------- one run


@dataclass
class BehaviourScore:
    """One behaviour's counts in a run (or pooled)."""

    cases: int = 0
    caught: int = 0
    unscored: int = 0
    latencies_s: list[float] = field(default_factory=list)
    caught_not_at_console: int = 0
    false_alarms: int = 0
    worrying_false_alarms: int = 0
    true_alerts: int = 0
    cross_alerts: int = 0


@dataclass
class RunScore:
    """One run's counts (module doc); pooled by :func:`aggregate`."""

    by_behaviour: dict[str, BehaviourScore] = field(default_factory=lambda: defaultdict(BehaviourScore))
    alerts: int = 0
    true_alerts: int = 0
    cross_alerts: int = 0
    false_alarms: int = 0
    worrying_false_alarms: int = 0
    unassociated: int = 0
    alerts_not_at_console: int = 0
    ordinary_vehicle_s: float = 0.0
    in_view_vehicle_s: float = 0.0
    tracks_by_vehicle: dict[str, int] = field(default_factory=dict)
    hops: int = 0
    track_minutes: float = 0.0
    errors_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    alert_kinds: list[str] = field(default_factory=list)  # per alert: true / cross / false


def _clear_hops_of(g: _Given, truth: TruthTable) -> tuple[int, float]:
    """bench.town_hops.clear_hops on the samples put on its 0.5 s grid (module doc)."""
    if not g.t_s or not truth.vehicle_ids:
        return 0, 0.0
    t_all = np.concatenate(list(g.t_s.values()))
    if t_all.size == 0:
        return 0, 0.0
    t0 = float(t_all.min())
    k_all = np.rint((t_all - t0) / HOP_SCAN_S).astype(int)
    grid_t = t0 + HOP_SCAN_S * np.arange(int(k_all.max()) + 1)
    pos = truth.positions(grid_t)
    pos = np.where(np.isnan(pos), _FAR, pos)
    tracks: dict[int, dict[int, np.ndarray]] = {}
    for tid, t in g.t_s.items():
        k = np.rint((t - t0) / HOP_SCAN_S).astype(int)
        tracks[tid] = {int(ki): g.xy_m[tid][i] for i, ki in enumerate(k.tolist())}
    step = max(1, round(HOP_STEP_S / _sample_spacing_s(g)))
    return clear_hops(tracks, pos, step=step, far_m=HOP_FAR_M, near_m=HOP_NEAR_M)


def _sample_spacing_s(g: _Given) -> float:
    """The samples' typical spacing (the record's decimation, 1 s by default)."""
    d = np.concatenate([np.diff(t) for t in g.t_s.values() if t.size > 1] or [np.zeros(0)])
    return float(np.median(d)) if d.size else 1.0


def _inside(t: float, window: tuple[float, float]) -> bool:
    return window[0] <= t <= window[1]


def score_run(inp: RunInput, radius_m: float = ASSOC_RADIUS_M) -> RunScore:
    """Every count of one run (module doc)."""
    truth = inp.truth
    sc = RunScore()
    g = _give(truth, inp.samples, radius_m)
    vehicle_of = associate_alerts(inp.alerts, truth, inp.samples, radius_m, given=g)
    cases_of: dict[str, list[int]] = defaultdict(list)
    scored = [c.status == "done" and c.t_end_s <= inp.t_end_s - MIN_TAIL_S for c in inp.cases]
    for i, c in enumerate(inp.cases):
        cases_of[c.vehicle_id].append(i)
        b = sc.by_behaviour[c.behaviour]
        if scored[i]:
            b.cases += 1
        else:
            b.unscored += 1
    first_true: dict[int, list[AlertRow]] = defaultdict(list)
    for a, v in zip(inp.alerts, vehicle_of, strict=True):
        sc.alerts += 1
        fam = family(a.behaviour)
        if a.console_t_s is None:
            sc.alerts_not_at_console += 1
        in_window = [i for i in cases_of.get(v, []) if _inside(a.t_s, inp.cases[i].window())]
        hits = [i for i in in_window if inp.cases[i].behaviour == fam]
        if v is None:
            sc.unassociated += 1
        if hits:
            kind = "true"
            sc.true_alerts += 1
            sc.by_behaviour[fam].true_alerts += 1
            for i in hits:
                first_true[i].append(a)
        elif in_window:
            kind = "cross"
            sc.cross_alerts += 1
            sc.by_behaviour[fam].cross_alerts += 1
        else:
            kind = "false"
            sc.false_alarms += 1
            b = sc.by_behaviour[fam]
            b.false_alarms += 1
            if a.level == "worrying":
                sc.worrying_false_alarms += 1
                b.worrying_false_alarms += 1
        sc.alert_kinds.append(kind)
    for i, c in enumerate(inp.cases):
        if not scored[i] or not first_true.get(i):
            continue
        b = sc.by_behaviour[c.behaviour]
        b.caught += 1
        heard = [a.console_t_s for a in first_true[i] if a.console_t_s is not None]
        if heard:
            b.latencies_s.append(min(heard) - c.t_end_s)
        else:
            b.caught_not_at_console += 1
    # ordinary vehicle time in view
    view = inp.view if inp.view is not None else truth.presence()
    for v, iv in view.items():
        windows = [inp.cases[i].window() for i in cases_of.get(v, [])]
        sc.in_view_vehicle_s += interval_seconds(iv, within=(0.0, inp.t_end_s))
        sc.ordinary_vehicle_s += interval_seconds(iv, windows, within=(0.0, inp.t_end_s))
    # tracks per vehicle, position error, hops
    per_vehicle: dict[int, set[int]] = defaultdict(set)
    errs = []
    for tid, idx in g.vehicle.items():
        for j, n in Counter(idx[idx >= 0].tolist()).items():
            if n >= MIN_TRACK_SAMPLES:
                per_vehicle[j].add(tid)
        d = g.dist_m[tid]
        errs.append(d[np.isfinite(d)])
    sc.tracks_by_vehicle = {truth.vehicle_ids[j]: len(s) for j, s in sorted(per_vehicle.items())}
    sc.errors_m = np.concatenate(errs) if errs else np.zeros(0)
    sc.hops, sc.track_minutes = _clear_hops_of(g, truth)
    return sc


# ----------------------------------------------------------------------------------- pooled


def _ratio(a: float, b: float, nd: int = 4) -> float | None:
    return round(a / b, nd) if b > 0 else None


def _pct(x: Sequence[float], q: float) -> float | None:
    return round(float(np.percentile(np.asarray(x, dtype=float), q)), 2) if len(x) else None


def aggregate(scores: Sequence[RunScore]) -> dict:
    """The figures of ``scores`` pooled (module doc): counts summed, latencies and errors pooled."""
    hours = sum(s.ordinary_vehicle_s for s in scores) / 3600.0
    by: dict[str, BehaviourScore] = defaultdict(BehaviourScore)
    for s in scores:
        for name, b in s.by_behaviour.items():
            p = by[name]
            p.cases += b.cases
            p.caught += b.caught
            p.unscored += b.unscored
            p.latencies_s += b.latencies_s
            p.caught_not_at_console += b.caught_not_at_console
            p.false_alarms += b.false_alarms
            p.worrying_false_alarms += b.worrying_false_alarms
            p.true_alerts += b.true_alerts
            p.cross_alerts += b.cross_alerts
    names = list(BEHAVIOURS) + sorted(set(by) - set(BEHAVIOURS))
    by_behaviour = {}
    for name in names:
        b = by[name]
        by_behaviour[name] = {
            "recall": _ratio(b.caught, b.cases, 3), "cases": b.cases, "caught": b.caught,
            "unscored_cases": b.unscored, "true_alerts": b.true_alerts, "cross_alerts": b.cross_alerts,
            "false_alarms": b.false_alarms,
            "false_alarms_per_vehicle_hour": _ratio(b.false_alarms, hours),
            "worrying_false_alarms_per_vehicle_hour": _ratio(b.worrying_false_alarms, hours),
            "latency_s_p50": _pct(b.latencies_s, 50), "latency_s_p95": _pct(b.latencies_s, 95),
        }
    lat = [x for b in by.values() for x in b.latencies_s]
    n_alerts = sum(s.alerts for s in scores)
    tracks = [n for s in scores for n in s.tracks_by_vehicle.values()]
    errs = np.concatenate([s.errors_m for s in scores]) if scores else np.zeros(0)
    minutes = sum(s.track_minutes for s in scores)
    return {
        "weaving_recall": by_behaviour["weaving"]["recall"],
        "false_alarms_per_vehicle_hour": _ratio(sum(s.false_alarms for s in scores), hours),
        "worrying_false_alarms_per_vehicle_hour": _ratio(sum(s.worrying_false_alarms for s in scores), hours),
        "precision": _ratio(sum(s.true_alerts for s in scores), n_alerts, 3),
        "latency_s_p50": _pct(lat, 50),
        "latency_s_p95": _pct(lat, 95),
        "tracks_per_vehicle": round(float(np.mean(tracks)), 3) if tracks else None,
        "hops_per_track_minute": _ratio(sum(s.hops for s in scores), minutes),
        "position_error_m": round(float(np.median(errs)), 2) if errs.size else None,
        "position_error_rms_m": round(float(np.sqrt(np.mean(errs ** 2))), 2) if errs.size else None,
        "vehicle_hours": round(hours, 3),
        "vehicle_hours_in_view": round(sum(s.in_view_vehicle_s for s in scores) / 3600.0, 3),
        "alerts": n_alerts,
        "true_alerts": sum(s.true_alerts for s in scores),
        "cross_alerts": sum(s.cross_alerts for s in scores),
        "false_alarms": sum(s.false_alarms for s in scores),
        "unassociated_alerts": sum(s.unassociated for s in scores),
        "alerts_not_at_console": sum(s.alerts_not_at_console for s in scores),
        "vehicles_tracked": len(tracks),
        "by_behaviour": by_behaviour,
        "runs": len(scores),
    }
