"""Behaviours injected into live SUMO traffic through TraCI (libsumo), each with its truth interval.

Each :class:`Injected` drives one actor vehicle (type ``actor``, sitl.traffic.sumo_vtypes) that the
live traffic (sitl.traffic.sumo_live) inserts a lead time before the behaviour's trigger time, on a
long route. From the trigger time on, each SUMO step calls :meth:`Injected.step`, which waits (up to
``MAX_WAIT_S``) until the vehicle is where the behaviour can happen, does it by TraCI commands, and
records what SUMO then did: ``t_start_s``, ``t_end_s`` (SUMO time; the live traffic converts to
traffic time) and ``params`` (the drawn parameters and what happened). The names are the behaviour
library's (groundlink/behaviours/default.toml):

- ``weaving``: 3 to 8 alternating lane changes between two adjacent lanes, 2 to 8 s apart (drawn per
  change), on multi-lane roads: it starts once the vehicle's lane and an adjacent one both lead on
  along its route for the whole weave at its speed (SUMO's best lanes); ``vehicle.changeLane`` with
  the lane-change mode set to follow the requests (avoiding collisions only; strategic changes kept
  where they do not conflict); a request is postponed while the vehicle is on a junction, within 40 m
  of a block's end, or slower than 5 m/s (a queue, a light). A vehicle that stops mid-weave ends its
  weave there if it has made three changes, and otherwise starts it again once it moves on
  (``params.restarts``). The interval is settled from SUMO's own lane-change output
  (:meth:`Injected.settle_weave`): from 1 s before the first lane change SUMO made on TraCI's request
  to 1 s after the last; ``params.changes_done`` counts them (``done`` with three or more).
- ``turn-back``: a U-turn mid-block: the vehicle slows to ``uturn_speed_mps`` (2-3.5 m/s), then
  follows a half circle onto the nearest lane of the opposite edge (``vehicle.moveToXY`` each step,
  ``keepRoute=2``), and drives on on a new route from there. Only on a two-way street (an edge whose
  reverse exists).
- ``circling``: twice round the same block: the vehicle's route becomes the shortest loop from its
  edge back to it (150-1,500 m, not through a turnaround), twice, then on to its destination; the
  interval runs from leaving the edge to coming back onto it the second time.
- ``loitering``: a stop on the road where traffic does not stop (a parking stop mid-edge, 90-240 s:
  longer than a light or a queue makes anyone wait), then crawling at 1.5-3 m/s for 30-60 s; the
  interval runs from the stop's start to the crawl's end.
- ``erratic-speed``: for 30-60 s, a new target speed every 3-8 s drawn in 0.3-1.15 of the lane's
  limit (``vehicle.setSpeed``; SUMO keeps its acceleration limits and safe following).

Parameters come from the live traffic's seeded generator. A behaviour that cannot happen (the
vehicle left the network, or found no place for it in ``MAX_WAIT_S``) ends with ``status``
``failed`` and no interval; one partly done (a weave with fewer than three lane changes) with
``partial``. References: SUMO documentation, "TraCI/Change Vehicle State" (changeLane, setStop,
moveToXY, setSpeed, setLaneChangeMode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["BEHAVIOURS", "Injected", "make_behaviour"]

BEHAVIOURS = ("weaving", "turn-back", "circling", "loitering", "erratic-speed")
MAX_WAIT_S = 60.0
# A loiter outlasts what ordinary traffic does in one place: a red light (~45 s here), a queue of two
# cycles; loitering is minutes of stopping and crawling, not a stop at a light.
LOITER_STOP_S = (90.0, 240.0)
LOITER_CRAWL_S = (30.0, 60.0)  # how long after its trigger time a behaviour may wait for a place to happen
LC_MODE_DEFAULT = 0b011001010101  # SUMO's default lane-change mode (1621)
# during a weave: strategic changes only where they do not conflict with TraCI's (so the vehicle still
# reaches the lane its route needs), no speed-gain or keep-right changes, TraCI's requests avoiding
# collisions only, sublane alignment as by default
LC_MODE_WEAVE = 0b010100000001


def _is_internal(edge: str) -> bool:
    return edge.startswith(":") or not edge


def _weave_partner(ls, vid: str, lane: int, need_m: float) -> int | None:
    """An adjacent lane to weave with: both it and ``lane`` lead on along the vehicle's route for
    ``need_m`` without another lane change (SUMO's best lanes, ``vehicle.getBestLanes``); None if none."""
    reach = {}
    for info in ls.vehicle.getBestLanes(vid):
        lane_id, length = info[0], info[1]
        reach[int(lane_id.rpartition("_")[2])] = float(length)
    if reach.get(lane, 0.0) < need_m:
        return None
    for other in (lane + 1, lane - 1):
        if reach.get(other, 0.0) >= need_m:
            return other
    return None


@dataclass
class Injected:
    """One injected behaviour on actor ``vehicle_id`` from SUMO time ``t_trigger_s`` (see module doc)."""

    behaviour: str
    vehicle_id: str
    t_trigger_s: float
    rng: np.random.Generator
    status: str = "waiting"  # waiting, active, done, partial, failed
    t_start_s: float | None = None
    t_end_s: float | None = None
    params: dict = field(default_factory=dict)
    _plan: dict = field(default_factory=dict)

    # --- the step -------------------------------------------------------------------------------
    def step(self, t_s: float, ls, net) -> None:
        """Advance at SUMO time ``t_s`` (after the step that reached it); ``ls`` libsumo, ``net`` the
        sumolib network. Any TraCI error ends the behaviour as it stands."""
        if self.status in ("done", "partial", "failed") or t_s < self.t_trigger_s:
            return
        if self.vehicle_id not in ls.vehicle.getIDList():
            self._finish(t_s, gone=True)
            return
        try:
            getattr(self, "_" + self.behaviour.replace("-", "_"))(t_s, ls, net)
        except ls.TraCIException as exc:
            self.params["error"] = str(exc)
            self._finish(t_s, gone=True)

    def _start_edge(self, t_s: float, ls) -> str | None:
        """While waiting: the vehicle's edge when it is on one (not a junction) and has not waited too
        long (then the behaviour fails), else None."""
        if self._waited_too_long(t_s):
            return None
        edge = ls.vehicle.getRoadID(self.vehicle_id)
        return None if _is_internal(edge) else edge

    def _waited_too_long(self, t_s: float) -> bool:
        if self.status == "waiting" and t_s > self.t_trigger_s + MAX_WAIT_S:
            self.params["error"] = f"no place for it within {MAX_WAIT_S:g} s of its trigger time"
            self.status = "failed"
            return True
        return False

    def _finish(self, t_s: float, gone: bool = False) -> None:
        if self.status == "waiting":
            self.status = "failed"
            self.params.setdefault("error", "the vehicle left the network before it could start")
            return
        if self.t_end_s is None:
            self.t_end_s = t_s
        ok = self._complete() and not gone
        self.status = "done" if ok else ("partial" if self.t_start_s is not None else "failed")

    def _complete(self) -> bool:
        if self.behaviour == "weaving":
            return self.params.get("changes_done", 0) >= 3
        return self._plan.get("complete", False)

    # --- weaving ----------------------------------------------------------------------------------
    def _weaving(self, t_s: float, ls, net) -> None:
        vid, p = self.vehicle_id, self._plan
        edge = ls.vehicle.getRoadID(vid)
        lanes = 0 if _is_internal(edge) else ls.edge.getLaneNumber(edge)
        lane = ls.vehicle.getLaneIndex(vid)
        if self.status == "waiting":
            if self._waited_too_long(t_s):
                return
            speed = ls.vehicle.getSpeed(vid)
            if lanes < 2 or speed < 5.0:
                return
            if "n" not in p:  # drawn once; waits until the road ahead holds the whole weave
                p["n"] = int(self.rng.integers(3, 9))
                p["gaps"] = list(self.rng.uniform(2.0, 8.0, p["n"] - 1))
            n, gaps = p["n"], np.asarray(p["gaps"])
            other = _weave_partner(ls, vid, lane, speed * gaps.sum() + 40.0)
            if other is None:
                return
            p.update(
                n=n,
                gaps=list(gaps),
                lanes=(lane, other),
                k=0,
                next_s=t_s,
                last_lane=lane,
                edge=edge,
                last_change_s=None,
            )
            self.params.update(changes_asked=n, gaps_s=[round(float(g), 2) for g in gaps], changes_done=0)
            ls.vehicle.setLaneChangeMode(vid, LC_MODE_WEAVE)
            self.status, self.t_start_s = "active", t_s
        # count SUMO's lane changes on one edge (a change of lane index with the edge unchanged)
        if not _is_internal(edge):
            if edge == p["edge"] and lane != p["last_lane"]:
                self.params["changes_done"] += 1
                p["last_change_s"] = t_s
            p["edge"], p["last_lane"] = edge, lane
        if 0 < p["k"] < p["n"] and ls.vehicle.getSpeed(vid) < 2.0:
            # stopped mid-weave (a light, a queue): a weave of three changes or more ends here; a shorter
            # start is not a weave, and it starts again once the vehicle moves on
            if p["k"] >= 3:
                p["k"] = p["n"]
            else:
                p["k"], p["next_s"] = 0, t_s
                self.t_start_s = t_s
                self.params["restarts"] = self.params.get("restarts", 0) + 1
        if p["k"] < p["n"] and t_s >= p["next_s"]:
            left_m = (
                0.0
                if lanes < 2
                else ls.lane.getLength(ls.vehicle.getLaneID(vid)) - ls.vehicle.getLanePosition(vid)
            )
            if lanes < 2 or left_m < 40.0 or ls.vehicle.getSpeed(vid) < 5.0:
                # a junction, a one-lane edge, the end of a block, or a queue: ask again shortly
                p["next_s"] = t_s + 0.5
                if t_s > self.t_start_s + sum(p["gaps"]) + MAX_WAIT_S:
                    p["k"] = p["n"]
                return
            target = p["lanes"][0] if lane == p["lanes"][1] else p["lanes"][1]
            target = min(target, lanes - 1)
            gap = p["gaps"][p["k"]] if p["k"] < len(p["gaps"]) else 4.0
            ls.vehicle.changeLane(vid, target, gap + 1.0)
            p["k"] += 1
            p["next_s"] = t_s + gap
            p["asked_last_s"] = t_s
        elif p["k"] >= p["n"] and t_s >= p.get("asked_last_s", t_s) + 4.0:
            ls.vehicle.setLaneChangeMode(vid, LC_MODE_DEFAULT)
            self.t_end_s = p["last_change_s"] + 1.5 if p["last_change_s"] is not None else t_s
            self._finish(t_s)

    # --- turn-back (a U-turn mid-block) ------------------------------------------------------------
    def _turn_back(self, t_s: float, ls, net) -> None:
        vid, p = self.vehicle_id, self._plan
        if self.status == "waiting":
            edge = self._start_edge(t_s, ls)
            if edge is None:
                return
            e = net.getEdge(edge)
            rev = [o for o in e.getToNode().getOutgoing() if o.getToNode() == e.getFromNode()]
            pos = ls.vehicle.getLanePosition(vid)
            if not rev or pos < 30.0 or e.getLength() - pos < 60.0:
                return
            v = float(self.rng.uniform(2.0, 3.5))
            p.update(rev=rev[0].getID(), v=v, phase="slow", dest=ls.vehicle.getRoute(vid)[-1])
            self.params.update(uturn_speed_mps=round(v, 2), edge=edge, reverse_edge=rev[0].getID())
            ls.vehicle.slowDown(vid, v, 3.0)
            self.status, self.t_start_s = "active", t_s
            return
        if p["phase"] == "slow":
            if ls.vehicle.getSpeed(vid) > p["v"] + 0.3 and t_s < self.t_start_s + 8.0:
                ls.vehicle.setSpeed(vid, p["v"])
                return
            x, y = ls.vehicle.getPosition(vid)
            a = math.radians(ls.vehicle.getAngle(vid))
            rev = net.getEdge(p["rev"])
            lane = rev.getLanes()[-1]  # the reverse edge's leftmost lane: nearest the centre line
            shape = lane.getShape()
            from sumolib.geomhelper import polygonOffsetWithMinimumDistanceToPoint, positionAtShapeOffset

            off = polygonOffsetWithMinimumDistanceToPoint((x, y), shape)
            ex, ey = positionAtShapeOffset(shape, off)
            d = max(math.hypot(ex - x, ey - y), 4.0)
            left = (-math.cos(a), math.sin(a))  # heading a clockwise from North: left is a - 90 deg
            cx, cy = x + left[0] * d / 2, y + left[1] * d / 2
            dur = math.pi * (d / 2) / p["v"]
            p.update(
                phase="arc",
                cx=cx,
                cy=cy,
                r=d / 2,
                a0=a,
                t0=t_s,
                dur=dur,
                lane_index=lane.getIndex(),
                lane_pos=off,
            )
            self.params["uturn_diameter_m"] = round(d, 2)
            ls.vehicle.setSpeed(vid, p["v"])
        if p["phase"] == "arc":
            f = min((t_s - p["t0"]) / p["dur"], 1.0)
            # the circle's centre lies to the left of the start; a left turn is counter-clockwise in
            # (x East, y North): the unit vector centre -> start, (cos a0, -sin a0), rotated by +phi
            phi = f * math.pi
            sx, sy = math.cos(p["a0"]), -math.sin(p["a0"])
            rx, ry = sx * math.cos(phi) - sy * math.sin(phi), sx * math.sin(phi) + sy * math.cos(phi)
            x, y = p["cx"] + p["r"] * rx, p["cy"] + p["r"] * ry
            heading = math.degrees(p["a0"] - phi) % 360.0
            if f < 1.0:
                ls.vehicle.moveToXY(vid, "", -1, x, y, heading, 2)
                return
            ls.vehicle.moveToXY(vid, p["rev"], p["lane_index"], x, y, heading, 2)
            p["phase"] = "reroute"
            return
        if p["phase"] == "reroute":
            edge = ls.vehicle.getRoadID(vid)
            if edge == p["rev"] or not _is_internal(edge):
                dest = p["dest"]
                route = ls.simulation.findRoute(edge, dest).edges if dest != edge else ()
                if len(route) >= 1:
                    ls.vehicle.setRoute(vid, list(route))
                ls.vehicle.setSpeed(vid, -1)
                self._plan["complete"] = edge == p["rev"]
                self.params["after_edge"] = edge
                self._finish(t_s)

    # --- circling --------------------------------------------------------------------------------
    def _circling(self, t_s: float, ls, net) -> None:
        vid, p = self.vehicle_id, self._plan
        edge = ls.vehicle.getRoadID(vid)
        if self.status == "waiting":
            if self._waited_too_long(t_s) or _is_internal(edge):
                return
            e = net.getEdge(edge)
            best = None
            for o in e.getToNode().getOutgoing():
                if o.getToNode() == e.getFromNode():
                    continue  # the turnaround
                r = ls.simulation.findRoute(o.getID(), edge)
                loop = list(r.edges)
                if len(loop) < 2 or any(loop.count(x) > 1 for x in loop):
                    continue
                if 150.0 <= r.length <= 1500.0 and (best is None or r.length < best[0]):
                    best = (r.length, loop)
            if best is None:
                return
            route = ls.vehicle.getRoute(vid)
            dest = route[-1]
            onward = list(ls.simulation.findRoute(edge, dest).edges) if dest != edge else [edge]
            new = [edge] + best[1] + best[1][:-1] + onward  # e, loop (back at e), loop again, then on
            ls.vehicle.setRoute(vid, new)
            p.update(loop=best[1], entries=0, last=edge, origin=edge)
            self.params.update(loop_length_m=round(best[0], 1), loop_edges=len(best[1]), laps=2)
            self.status = "active"
            return
        if _is_internal(edge) or edge == p["last"]:
            return
        if p["last"] == p["origin"] and self.t_start_s is None:
            self.t_start_s = t_s  # left the edge: the first lap begins
        p["last"] = edge
        if edge == p["origin"]:
            p["entries"] += 1
            if p["entries"] >= 2:
                self._plan["complete"] = True
                self._finish(t_s)

    # --- loitering -----------------------------------------------------------------------------
    def _loitering(self, t_s: float, ls, net) -> None:
        vid, p = self.vehicle_id, self._plan
        if self.status == "waiting":
            edge = self._start_edge(t_s, ls)
            if edge is None:
                return
            length = net.getEdge(edge).getLength()
            pos = ls.vehicle.getLanePosition(vid)
            if length - pos < 70.0 or ls.vehicle.getSpeed(vid) < 3.0:
                return
            stop_s = float(self.rng.uniform(LOITER_STOP_S[0], LOITER_STOP_S[1]))
            crawl_s = float(self.rng.uniform(LOITER_CRAWL_S[0], LOITER_CRAWL_S[1]))
            crawl_v = float(self.rng.uniform(1.5, 3.0))
            at = pos + min(50.0, length - pos - 20.0)
            ls.vehicle.setStop(vid, edge, at, 0, stop_s, 1)  # flags 1: parking, off the lane
            p.update(phase="to_stop", stop_s=stop_s, crawl_s=crawl_s, crawl_v=crawl_v)
            self.params.update(
                stop_s=round(stop_s, 1), crawl_s=round(crawl_s, 1), crawl_mps=round(crawl_v, 2), edge=edge
            )
            self.status = "active"
            return
        stopped = ls.vehicle.isStopped(vid)
        if p["phase"] == "to_stop" and stopped:
            p["phase"], self.t_start_s = "stopped", t_s
        elif p["phase"] == "stopped" and not stopped:
            ls.vehicle.setSpeed(vid, p["crawl_v"])
            p["phase"], p["crawl_from"] = "crawl", t_s
        elif p["phase"] == "crawl" and t_s >= p["crawl_from"] + p["crawl_s"]:
            ls.vehicle.setSpeed(vid, -1)
            self._plan["complete"] = True
            self._finish(t_s)
        elif p["phase"] == "to_stop" and t_s > self.t_trigger_s + MAX_WAIT_S + 20.0:
            self.params["error"] = "did not reach its stop"
            self.status = "failed"

    # --- erratic speed -----------------------------------------------------------------------------
    def _erratic_speed(self, t_s: float, ls, net) -> None:
        vid, p = self.vehicle_id, self._plan
        edge = ls.vehicle.getRoadID(vid)
        if self.status == "waiting":
            if self._waited_too_long(t_s) or _is_internal(edge) or ls.vehicle.getSpeed(vid) < 4.0:
                return
            dur = float(self.rng.uniform(30.0, 60.0))
            p.update(until=t_s + dur, next_s=t_s, speeds=[])
            self.params["duration_s"] = round(dur, 1)
            self.status, self.t_start_s = "active", t_s
        if t_s >= p["until"]:
            ls.vehicle.setSpeed(vid, -1)
            self.params["targets_mps"] = p["speeds"]
            self._plan["complete"] = len(p["speeds"]) >= 3
            self._finish(t_s)
            return
        if t_s >= p["next_s"]:
            lane = ls.vehicle.getLaneID(vid)
            limit = ls.lane.getMaxSpeed(lane) if lane and not lane.startswith(":") else 13.9
            v = float(self.rng.uniform(0.3, 1.15)) * limit
            ls.vehicle.setSpeed(vid, v)
            p["speeds"].append(round(v, 2))
            p["next_s"] = t_s + float(self.rng.uniform(3.0, 8.0))

    # --- truth ---------------------------------------------------------------------------------------
    def settle_weave(self, traci_changes_s: list[float]) -> None:
        """Set a weave's truth from SUMO's own lane-change output: the times ``traci_changes_s`` at which
        this vehicle changed lane on TraCI's request while the weave ran. A lane change is output when
        the vehicle's centre crosses the lane boundary, about halfway through its lateral motion
        (~1.5-2 s at the actor's 2.5 m/s sideways), so the interval is [first - 1 s, last + 1 s]."""
        if self.behaviour != "weaving" or self.t_start_s is None:
            return
        end = self.t_end_s if self.t_end_s is not None else math.inf
        times = sorted(t for t in traci_changes_s if self.t_start_s - 0.5 <= t <= end + 0.5)
        self.params["changes_done"] = len(times)
        self.params["change_times_s"] = [round(t, 2) for t in times]
        if times:
            self.t_start_s, self.t_end_s = times[0] - 1.0, times[-1] + 1.0
        self.status = "done" if len(times) >= 3 else ("partial" if times else "failed")

    def row(self, time_shift_s: float = 0.0) -> dict:
        """The truth row (``vehicle_id, behaviour, t_start_s, t_end_s, status, params``), times shifted
        (a behaviour still running when the traffic ended is ``partial``)."""

        def sh(t):
            return None if t is None else round(t - time_shift_s, 2)

        if self.status in ("active", "waiting"):
            self.params.setdefault("note", f"still {self.status} when the traffic ended")
            self.status = "partial" if self.status == "active" else "failed"
        if "change_times_s" in self.params:
            self.params["change_times_s"] = [
                round(t - time_shift_s, 2) for t in self.params["change_times_s"]
            ]
        return {
            "vehicle_id": self.vehicle_id,
            "behaviour": self.behaviour,
            "t_start_s": sh(self.t_start_s),
            "t_end_s": sh(self.t_end_s),
            "status": self.status,
            "params": dict(self.params),
        }


def make_behaviour(name: str, vehicle_id: str, t_trigger_s: float, rng: np.random.Generator) -> Injected:
    """A behaviour by the library's name (ValueError for an unknown one)."""
    if name not in BEHAVIOURS:
        raise ValueError(f"behaviour={name!r}: must be one of {', '.join(BEHAVIOURS)}")
    return Injected(name, vehicle_id, float(t_trigger_s), rng)
