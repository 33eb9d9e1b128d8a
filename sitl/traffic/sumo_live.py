"""Live SUMO traffic, stepped in lock-step with the emulator's sim clock (an adapter: libsumo).

:class:`LiveSumoTraffic` runs SUMO in this process through libsumo (one simulation a process) on a
network from sitl.traffic.sumo_net, with the vehicle mix of sitl.traffic.sumo_vtypes, SUMO's own
car-following (Krauss), traffic lights, queues, overtakes and lane changes with the sublane model
(``--lateral-resolution``, so a lane change is a lateral motion over ~1-3 s, not a jump), and the
behaviours of sitl.traffic.sumo_behaviours injected through TraCI.

**Time.** Traffic time 0 is SUMO time ``warmup_s``: the network fills with traffic before the UAVs
look. :meth:`state_at` (the interface of sitl.traffic.truth.Traffic the sensor uses) steps SUMO
forward until it has reached the asked time (so SUMO runs exactly as far as the sim clock has
come: lock-step, however fast the clock runs) and interpolates linearly between the two steps
around it. Asking for an earlier time than the last step reads the history.

**Positions.** SUMO's position is the front bumper; the truth here is the vehicle's centre
(``front - length/2 * (sin angle, cos angle)``, angle clockwise from North), in ENU through the
network's placement (payload.adapters.road_map.Placement, the payload's and the ground link's own:
ENU = network (x, y) + offset for a network without geo-reference, the offset putting its centre on
``centre_enu_m`` unless given; the affine fit of its projection about the swarm origin for one with it).

**Demand.** ``vehicles`` vehicles are kept on the network: each second of SUMO time the deficit (up
to a twentieth of the target at once) is filled with vehicles of the mix on routes drawn from a
seeded pool of shortest routes between random edges at least ``MIN_ROUTE_M`` apart. The actors of
the injected behaviours (``inject``: name -> count) are inserted ``ACTOR_LEAD_S`` before their
trigger times, which are spread evenly (with jitter) over
``[BEHAVIOUR_FROM_S, duration - BEHAVIOUR_TAIL_S]`` of traffic time (loitering, minutes long, in the
earliest slots), on routes of at least ``ACTOR_ROUTE_M`` (weaving: between multi-lane edges).

**Truth** (:meth:`write_truth`, beside the recorded run; sitl.record documents the files):
``truth.csv`` (the Traffic truth, sitl.traffic.truth), ``truth_lanes.csv``
(``vehicle_id,t,x,y,speed_mps,heading_deg,edge,lane_index,lateral_offset_m,vtype``),
``lane_changes.csv`` (``vehicle_id,t,edge,from_lane,to_lane,reason``: SUMO's own lane-change output),
``behaviours.csv`` (``vehicle_id,behaviour,t_start_s,t_end_s,status,params``), the network
``network.net.xml`` and its placement ``network.json``. Times are traffic times.
"""

from __future__ import annotations

import bisect
import csv
import json
import logging
import math
import shutil
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from payload.adapters.road_map import Placement, placement_of, read_network
from sitl.traffic.sumo_behaviours import BEHAVIOURS, Injected, make_behaviour
from sitl.traffic.sumo_net import NetworkSpec, centring_offset, make_network
from sitl.traffic.sumo_scenario import check_range
from sitl.traffic.sumo_vtypes import ACTOR_TYPE, VTYPE_SHARES, write_vtypes
from sitl.traffic.truth import Traffic, TrafficState, Trajectory, finite_difference

__all__ = ["LiveSumoTraffic", "SumoTrafficConfig", "parse_inject"]

_LOG = logging.getLogger("sitl.traffic.sumo_live")
MIN_ROUTE_M = 400.0
ACTOR_ROUTE_M = 1200.0
ACTOR_LEAD_S = 25.0
BEHAVIOUR_FROM_S = 20.0
BEHAVIOUR_TAIL_S = 90.0
ROUTE_POOL = 200
TRUTH_LANE_COLUMNS = (
    "vehicle_id",
    "t",
    "x",
    "y",
    "speed_mps",
    "heading_deg",
    "edge",
    "lane_index",
    "lateral_offset_m",
    "vtype",
)


def parse_inject(text: str) -> tuple[tuple[str, int], ...]:
    """``weaving=2,turn-back=1`` -> ((name, count), ...); a ValueError names the bad part."""
    out: dict[str, int] = {}
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            continue
        name, eq, count = part.partition("=")
        name = name.strip()
        if name not in BEHAVIOURS:
            raise ValueError(f"inject={text!r}: {name!r} is not one of {', '.join(BEHAVIOURS)}")
        try:
            n = int(count) if eq else 1
        except ValueError:
            raise ValueError(f"inject={text!r}: count {count!r} of {name} is not an integer") from None
        if not 0 <= n <= 100:
            raise ValueError(f"inject={text!r}: count {n} of {name} must be in [0, 100]")
        out[name] = out.get(name, 0) + n
    return tuple(out.items())


@dataclass(frozen=True)
class SumoTrafficConfig:
    """Live SUMO traffic: the ``network``, ``vehicles`` kept on it, ``inject`` ((behaviour, count), ...),
    ``seed``, ``duration_s`` (the traffic time the behaviours are spread over; None: 600 s), SUMO's
    ``step_s`` and ``lateral_resolution_m``, ``warmup_s``; placement: ``centre_enu_m`` (the network's
    centre goes there) or an explicit ``offset_enu_m``; ``origin`` (lat, lon, alt) for geo-referenced
    networks; ``work_dir`` for the network and SUMO's outputs."""

    network: NetworkSpec = field(default_factory=NetworkSpec)
    vehicles: int = 40
    inject: tuple[tuple[str, int], ...] = ()
    seed: int = 0
    duration_s: float | None = None
    step_s: float = 0.1
    lateral_resolution_m: float = 0.8
    warmup_s: float = 90.0
    centre_enu_m: tuple[float, float] = (0.0, 0.0)
    offset_enu_m: tuple[float, float] | None = None
    origin: tuple[float, float, float] | None = None
    work_dir: str = ""

    def __post_init__(self) -> None:
        check_range("vehicles", self.vehicles, 0, 5000, integer=True)
        check_range("step_s", self.step_s, 0.01, 1.0)
        check_range("lateral_resolution_m", self.lateral_resolution_m, 0.1, 3.0)
        check_range("warmup_s", self.warmup_s, 0.0, 3600.0)
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s={self.duration_s!r}: must be > 0 (or None)")
        for name, _ in self.inject:
            if name not in BEHAVIOURS:
                raise ValueError(f"inject: {name!r} is not one of {', '.join(BEHAVIOURS)}")
        if not self.work_dir:
            raise ValueError("work_dir: a directory for the network and SUMO's outputs is needed")


def _lane_index(v: float) -> int:
    """SUMO's lane index, -1 when the vehicle is on no lane (parked off the road: INVALID_INT)."""
    return int(v) if 0 <= v < 1000 else -1


def _lateral(v: float) -> float:
    """SUMO's lateral offset in its lane, NaN when it is on no lane (INVALID_DOUBLE_VALUE)."""
    return float(v) if abs(v) < 1.0e6 else math.nan


def _lane_label(edge: str, lane_index: float) -> str:
    """The truth label: SUMO's lane id ``edge_index``, or ``edge_parked`` off the lanes."""
    return f"{edge}_{int(lane_index)}" if lane_index >= 0 else f"{edge}_parked"


@dataclass
class _Snapshot:
    t_s: float  # traffic time
    ids: np.ndarray  # (n,) object
    data: np.ndarray  # (n, 6): x, y (ENU centre), speed, heading_deg, lane_index, lateral_offset
    edges: list[str]


class _Follow:
    """A vehicle's truth from the history (for a gimbal that follows it; thread-safe)."""

    def __init__(self, live: LiveSumoTraffic, vehicle_id: str):
        self.live, self.vehicle_id = live, vehicle_id

    def state_at(self, t_s: np.ndarray):
        return self.live.vehicle_state_at(self.vehicle_id, t_s)


class LiveSumoTraffic:
    """Live SUMO traffic (module doc): :meth:`start`, :meth:`state_at`, :meth:`write_truth`, :meth:`close`."""

    def __init__(self, config: SumoTrafficConfig):
        self.config = config
        self.work = Path(config.work_dir)
        self.net_path: Path | None = None
        self.placement: Placement | None = None
        self.behaviours: list[Injected] = []
        self._ls = None
        self._net = None
        self._rng = np.random.default_rng([config.seed, 0x5E30])
        self._lock = threading.RLock()
        self._history: list[_Snapshot] = []
        self._times: list[float] = []  # the history's times, for bisection
        self._seen: set[str] = set()  # every vehicle that has been on the network
        self._seen_sorted: np.ndarray | None = None
        self._lengths: dict[str, float] = {}
        self._vtypes: dict[str, str] = {}
        self._routes: list[str] = []
        self._n_added = 0
        self._actors: list[tuple[float, Injected, str]] = []  # (insert SUMO time, behaviour, route id)
        self._next_fill_s = 0.0
        self.stats = {"steps": 0, "inserted": 0, "insert_failed": 0, "teleports": 0}

    # --- lifecycle ---------------------------------------------------------------------------------
    def start(self) -> LiveSumoTraffic:
        import libsumo

        cfg = self.config
        self.work.mkdir(parents=True, exist_ok=True)
        self.net_path = make_network(cfg.network, self.work)
        self._net = read_network(self.net_path)
        offset = cfg.offset_enu_m
        if offset is None and not self._net.hasGeoProj():
            offset = centring_offset(self._net, cfg.centre_enu_m)
        self.placement = placement_of(self._net, cfg.origin, offset)
        vtypes = write_vtypes(self.work / "vtypes.add.xml")
        args = [
            "sumo",
            "-n",
            str(self.net_path),
            "-a",
            str(vtypes),
            "--step-length",
            repr(cfg.step_s),
            "--lateral-resolution",
            repr(cfg.lateral_resolution_m),
            "--seed",
            str(cfg.seed),
            "--lanechange-output",
            str(self.work / "lanechanges.xml"),
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
            "--time-to-teleport",
            "120",
            "--collision.action",
            "warn",
            "--default.speeddev",
            "0.1",
        ]
        if self._ls_started():
            raise RuntimeError("libsumo: a simulation already runs in this process")
        libsumo.start(args)
        self._ls = libsumo
        self._build_route_pool()
        self._schedule_behaviours()
        self._step()  # SUMO time step_s; the traffic fills during the warm-up
        while self._sumo_t() < cfg.warmup_s - 1e-9:
            self._step()
        return self

    @staticmethod
    def _ls_started() -> bool:
        try:
            import libsumo

            libsumo.simulation.getTime()
            return True
        except Exception:
            return False

    def close(self) -> None:
        """End the SUMO simulation (idempotent); the history stays for :meth:`write_truth`."""
        with self._lock:
            if self._ls is not None:
                try:
                    self._ls.close()
                finally:
                    self._ls = None

    # --- placement ---------------------------------------------------------------------------------
    def to_enu(self, xy: np.ndarray) -> np.ndarray:
        """Network (x, y) (n, 2) -> ENU (n, 2)."""
        return self.placement.to_enu(xy)

    @property
    def fit_residual_m(self) -> float:
        return self.placement.fit_residual_m

    def placement_json(self) -> dict:
        """``network.json``: the placement, with ``offset_enu_m`` (ENU = network + offset) when it is one."""
        d = self.placement.as_json()
        if not self.placement.geo:
            d["offset_enu_m"] = [round(float(v), 4) for v in self.placement.offset_m]
        return d

    # --- demand -----------------------------------------------------------------------------------
    def _edges(self, multilane: bool = False) -> list:
        out = [e for e in self._net.getEdges() if e.allows("passenger") and e.getLength() > 20.0]
        if multilane:
            out = [e for e in out if e.getLaneNumber() >= 2]
        return out

    def _random_route(self, min_m: float, multilane: bool = False, tries: int = 30) -> list[str] | None:
        edges = self._edges(multilane) or self._edges()
        w = np.array([e.getLength() * e.getLaneNumber() for e in edges])
        w = w / w.sum()
        for _ in range(tries):
            a, b = self._rng.choice(len(edges), 2, replace=False, p=w)
            r = self._ls.simulation.findRoute(edges[a].getID(), edges[b].getID())
            if r.edges and r.length >= min_m:
                return list(r.edges)
        return None

    def _build_route_pool(self) -> None:
        for i in range(ROUTE_POOL):
            r = self._random_route(MIN_ROUTE_M)
            if r is None:
                continue
            rid = f"pool{i}"
            self._ls.route.add(rid, r)
            self._routes.append(rid)
        if not self._routes and self.config.vehicles:
            raise ValueError(f"network {self.net_path}: no route of {MIN_ROUTE_M:g} m or more")

    def _fill(self) -> None:
        cfg = self.config
        present = self._ls.vehicle.getIDCount() + len(self._ls.simulation.getPendingVehicles())
        deficit = cfg.vehicles - present
        if deficit <= 0 or not self._routes:
            return
        names = list(VTYPE_SHARES)
        shares = np.array([VTYPE_SHARES[k] for k in names])
        for _ in range(min(deficit, max(1, cfg.vehicles // 20))):
            vid = f"veh{self._n_added}"
            self._n_added += 1
            vtype = names[int(self._rng.choice(len(names), p=shares / shares.sum()))]
            rid = self._routes[int(self._rng.integers(len(self._routes)))]
            try:
                self._ls.vehicle.add(
                    vid,
                    rid,
                    typeID=vtype,
                    depart="now",
                    departLane="best",
                    departPos="random_free",
                    departSpeed="desired",
                )
            except self._ls.TraCIException:
                self.stats["insert_failed"] += 1

    def _schedule_behaviours(self) -> None:
        cfg = self.config
        todo = [name for name, n in cfg.inject for _ in range(n)]
        if not todo:
            return
        order = self._rng.permutation(len(todo))
        # the long behaviours (a loiter lasts minutes) take the earliest slots, so that they end in the run
        order = np.array(sorted(order, key=lambda k: todo[int(k)] != "loitering"), dtype=int)
        dur = cfg.duration_s if cfg.duration_s is not None else 600.0
        lo, hi = BEHAVIOUR_FROM_S, max(BEHAVIOUR_FROM_S + 1.0, dur - BEHAVIOUR_TAIL_S)
        slots = lo + (np.arange(len(todo)) + self._rng.uniform(0.2, 0.8, len(todo))) * (hi - lo) / len(todo)
        counts: dict[str, int] = {}
        for slot, k in zip(slots, order, strict=True):
            name = todo[int(k)]
            i = counts.get(name, 0)
            counts[name] = i + 1
            vid = f"{name}{i}"
            t_trig = cfg.warmup_s + float(slot)
            route = self._random_route(ACTOR_ROUTE_M, multilane=name == "weaving")
            if route is None:
                route = self._random_route(MIN_ROUTE_M)
            if route is None:
                _LOG.warning("inject %s: no route for its actor; left out", vid)
                continue
            rid = f"actor_{vid}"
            self._ls.route.add(rid, route)
            seed = [cfg.seed, 0xBE4A, len(self.behaviours)]
            b = make_behaviour(name, vid, t_trig, np.random.default_rng(seed))
            self.behaviours.append(b)
            self._actors.append((max(t_trig - ACTOR_LEAD_S, 0.0), b, rid))
        self._actors.sort(key=lambda a: a[0])

    def _insert_actors(self, sumo_t: float) -> None:
        while self._actors and self._actors[0][0] <= sumo_t + 1e-9:
            _, b, rid = self._actors.pop(0)
            try:
                self._ls.vehicle.add(
                    b.vehicle_id,
                    rid,
                    typeID=ACTOR_TYPE,
                    depart="now",
                    departLane="best",
                    departPos="base",
                    departSpeed="desired",
                )
            except self._ls.TraCIException as exc:
                b.status, b.params["error"] = "failed", f"insertion: {exc}"

    # --- stepping ---------------------------------------------------------------------------------
    def _sumo_t(self) -> float:
        return float(self._ls.simulation.getTime())

    def _step(self) -> None:
        ls, cfg = self._ls, self.config
        t_before = self._sumo_t()
        if t_before >= self._next_fill_s:
            self._fill()
            self._next_fill_s = t_before + 1.0
        self._insert_actors(t_before)
        ls.simulationStep()
        self.stats["steps"] += 1
        t = self._sumo_t()
        self.stats["teleports"] += ls.simulation.getStartingTeleportNumber()
        for vid in ls.simulation.getDepartedIDList():
            self._lengths[vid] = ls.vehicle.getLength(vid)
            self._vtypes[vid] = ls.vehicle.getTypeID(vid)
            ls.vehicle.subscribe(
                vid,
                [
                    ls.constants.VAR_POSITION,
                    ls.constants.VAR_SPEED,
                    ls.constants.VAR_ANGLE,
                    ls.constants.VAR_ROAD_ID,
                    ls.constants.VAR_LANE_INDEX,
                    ls.constants.VAR_LANEPOSITION_LAT,
                ],
            )
            self.stats["inserted"] += 1
        for b in self.behaviours:
            b.step(t, ls, self._net)
        if t < cfg.warmup_s - 1e-9:
            return
        res = ls.vehicle.getAllSubscriptionResults()
        c = ls.constants
        ids = np.array(list(res), dtype=object)
        data = np.zeros((len(ids), 6))
        edges = []
        for k, vid in enumerate(ids):
            r = res[vid]
            x, y = r[c.VAR_POSITION]
            ang = float(r[c.VAR_ANGLE])
            half = self._lengths.get(vid, 4.5) / 2
            a = math.radians(ang)
            data[k] = (
                x - half * math.sin(a),
                y - half * math.cos(a),
                r[c.VAR_SPEED],
                ang,
                _lane_index(r[c.VAR_LANE_INDEX]),
                _lateral(r[c.VAR_LANEPOSITION_LAT]),
            )
            edges.append(r[c.VAR_ROAD_ID])
        if len(ids):
            data[:, :2] = self.to_enu(data[:, :2])
        snap = _Snapshot(round(t - cfg.warmup_s, 6), ids, data, edges)
        with self._lock:
            self._history.append(snap)
            self._times.append(snap.t_s)
            if not self._seen.issuperset(ids):
                self._seen.update(ids)
                self._seen_sorted = None

    def advance_to(self, t_s: float) -> None:
        """Step SUMO until traffic time ``t_s`` is reached (no-op if it already has been)."""
        with self._lock:
            while self._ls is not None and self._sumo_t() - self.config.warmup_s < t_s - 1e-9:
                self._step()

    @property
    def t_now_s(self) -> float:
        """The traffic time SUMO has reached."""
        return self._history[-1].t_s if self._history else -self.config.warmup_s

    # --- the Traffic interface ------------------------------------------------------------------------
    @property
    def t_start_s(self) -> float:
        return 0.0

    @property
    def t_end_s(self) -> float:
        return self.t_now_s

    @property
    def vehicle_ids(self) -> np.ndarray:
        """Every vehicle that has been on the network so far, sorted."""
        with self._lock:
            if self._seen_sorted is None:
                self._seen_sorted = np.array(sorted(self._seen), dtype=object)
            return self._seen_sorted

    def __len__(self) -> int:
        return len(self._seen)

    def __contains__(self, vehicle_id: object) -> bool:
        with self._lock:
            return vehicle_id in self._seen or vehicle_id in {
                b.vehicle_id for b in self.behaviours
            }

    def __getitem__(self, vehicle_id: str) -> _Follow:
        return _Follow(self, vehicle_id)

    def __iter__(self):
        return iter(self.trajectories())

    def _bracket(self, t_s: float) -> tuple[_Snapshot, _Snapshot, float]:
        h = self._history
        i = min(max(bisect.bisect_right(self._times, t_s) - 1, 0), len(h) - 1)
        j = min(i + 1, len(h) - 1)
        dt = h[j].t_s - h[i].t_s
        w = 0.0 if dt <= 0 else min(max((t_s - h[i].t_s) / dt, 0.0), 1.0)
        return h[i], h[j], w

    def state_at(self, t_s: float) -> TrafficState:
        """Every vehicle on the network at traffic time ``t_s`` (steps SUMO to it first)."""
        self.advance_to(t_s)
        with self._lock:
            if not self._history:
                z = np.zeros((0, 2))
                none = np.zeros(0, dtype=object)
                return TrafficState(float(t_s), none, z, z.copy(), z.copy(), none.copy())
            a, b, w = self._bracket(float(t_s))
        near = a if w < 0.5 else b
        ids = near.ids
        pos = near.data[:, :2].copy()
        if w > 0 and a is not b:
            ia = {v: k for k, v in enumerate(a.ids)}
            ib = {v: k for k, v in enumerate(b.ids)}
            for k, vid in enumerate(ids):
                if vid in ia and vid in ib:
                    pos[k] = (1 - w) * a.data[ia[vid], :2] + w * b.data[ib[vid], :2]
        hd = np.radians(near.data[:, 3])
        vel = near.data[:, 2:3] * np.column_stack([np.sin(hd), np.cos(hd)])
        labels = np.array(
            [_lane_label(e, li) for e, li in zip(near.edges, near.data[:, 4], strict=True)], dtype=object
        )
        return TrafficState(float(t_s), ids, pos, vel, np.zeros_like(vel), labels)

    def vehicle_state_at(self, vehicle_id: str, t_s: np.ndarray):
        """(pos, vel, acc) (n, 2) of one vehicle at times ``t_s`` from the history (clamped to what is
        known; its last known position once it has gone; NaN if never seen)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        pos = np.full((len(t), 2), np.nan)
        vel = np.zeros((len(t), 2))
        with self._lock:
            for k, tk in enumerate(t):
                # back from the last snapshot at or before tk (the first one when tk precedes them all)
                i = max(bisect.bisect_right(self._times, tk + 1e-9) - 1, 0)
                for snap in reversed(self._history[: i + 1]):
                    hit = np.flatnonzero(snap.ids == vehicle_id)
                    if hit.size:
                        pos[k] = snap.data[hit[0], :2]
                        break
        return pos, vel, np.zeros_like(vel)

    # --- truth ------------------------------------------------------------------------------------------
    def _per_vehicle(self) -> dict[str, dict[str, list]]:
        per: dict[str, dict[str, list]] = {}
        with self._lock:
            for snap in self._history:
                for k, vid in enumerate(snap.ids):
                    rec = per.setdefault(vid, {"t": [], "d": [], "e": []})
                    rec["t"].append(snap.t_s)
                    rec["d"].append(snap.data[k])
                    rec["e"].append(snap.edges[k])
        return per

    def trajectories(self) -> Traffic:
        """The history as Traffic truth (labels: SUMO lane ids ``edge_index``)."""
        trajs = []
        for vid, rec in self._per_vehicle().items():
            t = np.asarray(rec["t"])
            d = np.asarray(rec["d"])
            hd = np.radians(d[:, 3])
            vel = d[:, 2:3] * np.column_stack([np.sin(hd), np.cos(hd)])
            labels = np.array(
                [_lane_label(e, li) for e, li in zip(rec["e"], d[:, 4], strict=True)], dtype=object
            )
            trajs.append(Trajectory(vid, t, d[:, :2], vel, finite_difference(t, vel), labels))
        return Traffic(trajs)

    def behaviour_rows(self) -> list[dict]:
        """The injected behaviours' truth (traffic times); weaves settled from SUMO's lane-change output."""
        if not hasattr(self, "_rows"):
            traci: dict[str, list[float]] = {}
            for r in self.lane_change_rows():
                if "traci" in r["reason"]:
                    traci.setdefault(r["vehicle_id"], []).append(r["t"] + self.config.warmup_s)
            for b in self.behaviours:
                b.settle_weave(traci.get(b.vehicle_id, []))
            self._rows = [b.row(self.config.warmup_s) for b in self.behaviours]
        return self._rows

    def lane_change_rows(self) -> list[dict]:
        """SUMO's lane-change output (``--lanechange-output``), traffic times, after the warm-up."""
        path = self.work / "lanechanges.xml"
        rows = []
        if not path.is_file():
            return rows
        try:
            for _, el in ET.iterparse(path):
                if el.tag != "change":
                    continue
                t = float(el.get("time", "nan")) - self.config.warmup_s
                if t < 0:
                    continue
                fr, to = el.get("from", ""), el.get("to", "")
                rows.append(
                    {
                        "vehicle_id": el.get("id", ""),
                        "t": round(t, 3),
                        "edge": fr.rpartition("_")[0],
                        "from_lane": fr.rpartition("_")[2],
                        "to_lane": to.rpartition("_")[2],
                        "reason": el.get("reason", ""),
                    }
                )
                el.clear()
        except ET.ParseError as exc:  # SUMO still writing: what was complete is kept
            _LOG.warning("lane-change output %s: %s (kept %d rows)", path, exc, len(rows))
        return rows

    def write_truth(self, directory: str | Path) -> dict[str, int]:
        """Write the truth files (module doc) into ``directory``; returns rows written per file."""
        from sitl.traffic.truth import write_truth_csv

        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        counts = {"truth.csv": write_truth_csv(self.trajectories(), out / "truth.csv", include_acc=True)}
        with open(out / "truth_lanes.csv", "w", newline="") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(TRUTH_LANE_COLUMNS)
            n = 0
            with self._lock:
                for snap in self._history:
                    for k, vid in enumerate(snap.ids):
                        x, y, v, hd, li, lat = snap.data[k]
                        w.writerow(
                            [
                                vid,
                                f"{snap.t_s:.3f}",
                                f"{x:.3f}",
                                f"{y:.3f}",
                                f"{v:.3f}",
                                f"{hd:.2f}",
                                snap.edges[k],
                                int(li),
                                "" if math.isnan(lat) else f"{lat:.3f}",
                                self._vtypes.get(vid, ""),
                            ]
                        )
                        n += 1
            counts["truth_lanes.csv"] = n
        lc = self.lane_change_rows()
        with open(out / "lane_changes.csv", "w", newline="") as fh:
            w = csv.DictWriter(
                fh, ("vehicle_id", "t", "edge", "from_lane", "to_lane", "reason"), lineterminator="\n"
            )
            w.writeheader()
            w.writerows(lc)
        counts["lane_changes.csv"] = len(lc)
        rows = self.behaviour_rows()
        with open(out / "behaviours.csv", "w", newline="") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(("vehicle_id", "behaviour", "t_start_s", "t_end_s", "status", "params"))
            for r in rows:
                w.writerow(
                    [
                        r["vehicle_id"],
                        r["behaviour"],
                        "" if r["t_start_s"] is None else r["t_start_s"],
                        "" if r["t_end_s"] is None else r["t_end_s"],
                        r["status"],
                        json.dumps(r["params"], sort_keys=True),
                    ]
                )
        counts["behaviours.csv"] = len(rows)
        if self.net_path is not None and self.net_path.resolve() != (out / "network.net.xml").resolve():
            shutil.copyfile(self.net_path, out / "network.net.xml")
        (out / "network.json").write_text(json.dumps(self.placement_json(), indent=1) + "\n")
        return counts
