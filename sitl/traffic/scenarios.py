"""Built-in seeded scenarios: the paper's town route, Section 6.3's weaving, ordinary drives, a town.

Every builder is pure and deterministic in its ``seed``. :data:`SCENARIOS` maps the names of the
CLI contract (DESIGN.md: ``paper``, ``weaving``, ``town``) to builders ``(seed=0, **options) -> Traffic``;
:func:`build_scenario` looks a name up. :func:`uavs` gives the paper's UAV orbits and sensor noise
(ERRATA point 12).

- :func:`paper_route`: one vehicle, ~300 s at 2 Hz, 0-15 m/s, 90 deg corners (radius 10-15 m) with
  slowing, stops at lights, straight runs, a turn back (a U-turn or round a block, by seed), from the
  west of the orbit centre to its north-west (the character of Section 6.1's Devizes journey).
- :func:`weaving`: Section 6.3: left lane change at 31.5 s, back 4 s later; right lane change at 39 s,
  back 4 s later; an abrupt lane change near 50 s; lane width 3.5 m.
- :func:`normal_drive`: an ordinary drive on a grid town (turns at junctions, stops at lights, an
  occasional overtaking lane change and return >= 10 s apart, speeds up to ``max_speed_mps``).
- :func:`town`: many ordinary drives on one grid around the orbit centre, plus the weaving vehicle
  (:data:`WEAVER_ID`). Vehicles do not interact (no car following): each is an independent drive.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sitl.flight import OrbitFlight
from sitl.geodetic import DEVIZES_ALT_M, DEVIZES_LAT_DEG, DEVIZES_LON_DEG
from sitl.sensor_model import PAPER_NOISE, SensorNoise
from sitl.traffic.route import (
    LaneChange,
    Motion,
    Stop,
    compose,
    constant_speed_motion,
    offset_polyline,
    polyline_path,
    speed_profile,
)
from sitl.traffic.truth import Traffic, Trajectory

ORBIT_CENTRE_XY_M = (1000.0, 700.0)  # ERRATA point 12
ORBIT_RADIUS_M = 500.0  # 1 km diameter
ORBIT_SPEED_MPS = 25.0  # 90 km/h
UAV_ALTITUDES_M = (500.0, 800.0, 650.0)  # h1, h2 of Section 6.1; a third for n = 3
# A geodetic origin for the ENU frame (Devizes, Wiltshire, the paper's town): lat, lon deg, height m.
DEFAULT_ORIGIN_GEODETIC = (DEVIZES_LAT_DEG, DEVIZES_LON_DEG, DEVIZES_ALT_M)
LANE_WIDTH_M = 3.5
WEAVER_ID = "weaver"
PAPER_VEHICLE_ID = "car"
FINE_DT_S = 0.05  # internal integration step (divides the 0.5 s sampling)
TOWN_FINE_DT_S = 0.1  # a coarser step for many vehicles

_DIRS = {"E": 0.0, "N": math.pi / 2, "W": math.pi, "S": -math.pi / 2}
_STEP = ((1, 0), (0, 1), (-1, 0), (0, -1))  # E, N, W, S as grid index steps


def _rng(seed: int | np.random.Generator) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _sample_times(duration_s: float, dt_s: float, fine_dt_s: float = FINE_DT_S) -> np.ndarray:
    if dt_s <= 0 or abs(dt_s / fine_dt_s - round(dt_s / fine_dt_s)) > 1e-9:
        raise ValueError(f"dt_s={dt_s!r}: must be a positive multiple of {fine_dt_s} s")
    if duration_s <= 0:
        raise ValueError(f"duration_s={duration_s!r}: must be > 0")
    return np.arange(int(round(duration_s / dt_s)) + 1) * dt_s


# ---------------------------------------------------------------- the paper's route


def _legs_to_points(start_xy: np.ndarray, legs: list[tuple[str, float]]) -> np.ndarray:
    pts = [np.asarray(start_xy, dtype=float)]
    for d, length in legs:
        h = _DIRS[d]
        pts.append(pts[-1] + length * np.array([math.cos(h), math.sin(h)]))
    return np.array(pts)


def paper_route(seed: int = 0, duration_s: float = 300.0, dt_s: float = 0.5,
                vehicle_id: str = PAPER_VEHICLE_ID) -> Trajectory:
    """One vehicle on a town route of Section 6.1's character (see the module docstring).

    Seed varies leg lengths, cruise speeds (9-14.5 m/s), corner radii (10-15 m), stop durations
    and the turn back (U-turn of radius 6 m, or round a block). Limits: acceleration <= 2.5 m/s^2,
    braking <= 3 m/s^2, lateral acceleration <= ~3 m/s^2 (design 2.5-3.0). A U-turn is an ``Event``.
    """
    rng = _rng(seed)
    t = _sample_times(duration_s, dt_s)
    cx, cy = ORBIT_CENTRE_XY_M
    start = np.array([cx - rng.uniform(950.0, 1050.0), cy - rng.uniform(50.0, 150.0)])
    l1, l2, l3, l4, l5, l6, l7, l8 = rng.uniform([380, 150, 300, 150, 120, 420, 150, 350],
                                                 [450, 220, 380, 200, 200, 520, 230, 450])
    use_uturn = bool(rng.random() < 0.5)
    legs = [("E", l1), ("N", l2), ("E", l3 / 2), ("E", l3 / 2), ("S", l4)]
    if use_uturn:
        legs += [("N", l4 + l5)]
    else:
        legs += [("W", rng.uniform(100, 140)), ("N", l4 + l5)]
    radii = rng.uniform(10.0, 15.0, size=len(legs) + 3)
    dwell = rng.uniform([5.0, 4.0, 1.0, 4.0, 1.0], [15.0, 12.0, 3.0, 12.0, 3.0])
    give_way = bool(rng.random() < 0.5)
    cruise = np.minimum(rng.uniform(9.0, 14.5, size=len(legs) + 4), 15.0)
    limits = {"accel_mps2": rng.uniform(1.5, 2.5), "brake_mps2": rng.uniform(2.0, 3.0),
              "lateral_mps2": rng.uniform(2.5, 3.0)}
    park_s = rng.uniform(2.0, 8.0)
    mid_w = len(legs)  # index of the vertex in the middle of the westward leg

    def build(last_leg_m: float):
        pts = _legs_to_points(start, legs + [("W", l6 / 2), ("W", l6 / 2), ("N", l7), ("W", last_leg_m)])
        pp = polyline_path(pts, radii[: len(pts) - 2], uturn_radius_m=6.0)
        stops = [Stop(pp.s_vertex[0] - 2.0, dwell[0]),  # light before the left turn
                 Stop(pp.s_vertex[2] - 8.0, dwell[1]),  # light, straight through
                 Stop(pp.s_vertex[4] - 1.0, dwell[2]),  # give way before turning back
                 Stop(pp.s_vertex[mid_w] - 8.0, dwell[3])]  # light on the way back
        if give_way:
            stops.append(Stop(pp.s_vertex[mid_w + 2] - 2.0, dwell[4]))  # give way before the last turn
        motion = speed_profile(pp.path, cruise[: len(pts) - 1], duration_s, stops=stops,
                               s_cruise_breaks=pp.s_leg_start, v_start_mps=0.0, dt_s=FINE_DT_S, **limits)
        return pp, motion

    # fit the last leg so that the journey ends (and the car parks) a few seconds before duration_s
    # (and stays within 1.4 km of the orbit centre)
    corner = _legs_to_points(start, legs + [("W", l6 / 2), ("W", l6 / 2), ("N", l7)])[-1]
    max_last = corner[0] - (cx - math.sqrt(max(1400.0**2 - (corner[1] - cy) ** 2, 0.0)))
    last = min(l8, max_last)
    for _ in range(4):
        pp, motion = build(last)
        arrived = motion.s >= pp.path.length_m - 0.5
        t_arrive = float(motion.t_s[np.argmax(arrived)]) if arrived.any() else duration_s + 10.0
        err = (duration_s - park_s) - t_arrive
        if abs(err) < 1.0:
            break
        last = min(max(80.0, last + 0.9 * err * cruise[len(legs) + 3]), max(max_last, 80.0))
    episodes = []
    if use_uturn:
        ju = int(np.flatnonzero(np.array(pp.path.kind) == "u_turn")[0])
        s_a, s_b = pp.path.s0[ju], pp.path.s0[ju + 1]
        on = np.flatnonzero((motion.s >= s_a) & (motion.s <= s_b))
        episodes.append(("u_turn", float(motion.t_s[on[0]]), float(motion.t_s[on[-1]])))
    return compose(vehicle_id, pp.path, motion, t, episodes=episodes)


# ---------------------------------------------------------------- weaving (Section 6.3)


def weaving(seed: int = 0, speed_mps: float = 12.0, duration_s: float = 65.0, dt_s: float = 0.5, *,
            left_at_s: float = 31.5, right_at_s: float = 39.0, back_after_s: float = 4.0,
            abrupt_at_s: float | None = 50.0, lane_change_s: float = 2.0, abrupt_s: float = 1.0,
            abrupt_direction: str = "left", lane_width_m: float = LANE_WIDTH_M,
            start_xy: tuple[float, float] | None = None, heading_rad: float | None = None,
            base_offset_m: float = 0.0, speed_wobble_mps: float | None = None,
            t_offset_s: float = 0.0, vehicle_id: str = WEAVER_ID) -> Trajectory:
    """The weaving vehicle of Section 6.3 on a straight road (heading ``heading_rad``, mathematical
    angle from East; by default seeded), passing near the orbit centre.

    Lane changes are minimum-jerk quintics of ``lane_width_m``: left at ``left_at_s`` (lasting
    ``lane_change_s``) and back ``back_after_s`` after it began; right at ``right_at_s`` and back
    likewise; then (unless ``abrupt_at_s`` is None) an abrupt change of ``abrupt_s`` towards
    ``abrupt_direction`` that stays. Peak lateral acceleration 5.77 w / T^2: 5.0 m/s^2 for 2 s, and
    20 m/s^2 for the 1 s abrupt change -- beyond a tyre's grip (ERRATA point 10); pass a longer
    ``abrupt_s`` (1.5 s: 9 m/s^2) for a physically possible swerve.
    Speed: ``speed_mps`` plus a slow seeded wobble (amplitude 0.3-0.8 m/s unless given).
    Times are relative to the vehicle's start; the trajectory's times are shifted by ``t_offset_s``.
    Labels: lane_change_left/right in each change, "weave" between them (events "weave",
    "abrupt_lane_change").
    """
    rng = _rng(seed)
    if speed_mps <= 0:
        raise ValueError(f"speed_mps={speed_mps!r}: must be > 0")
    if abrupt_direction not in ("left", "right"):
        raise ValueError(f"abrupt_direction={abrupt_direction!r}: must be 'left' or 'right'")
    t = _sample_times(duration_s, dt_s)
    heading = rng.uniform(0, 2 * math.pi) if heading_rad is None else float(heading_rad)
    wobble = rng.uniform(0.3, 0.8) if speed_wobble_mps is None else float(speed_wobble_mps)
    period, phase = rng.uniform(15.0, 30.0), rng.uniform(0, 2 * math.pi)
    u = np.array([math.cos(heading), math.sin(heading)])
    if start_xy is None:
        near = np.array(ORBIT_CENTRE_XY_M) + rng.uniform(-200.0, 200.0, size=2)
        start = near - u * speed_mps * duration_s / 2
    else:
        start = np.asarray(start_xy, dtype=float)
    length = (speed_mps + wobble) * duration_s + 50.0
    pp = polyline_path(np.array([start, start + length * u]), 10.0)
    motion = constant_speed_motion(duration_s, speed_mps, FINE_DT_S, wobble, period, phase)
    w = float(lane_width_m)
    changes = [LaneChange(left_at_s, lane_change_s, w),
               LaneChange(left_at_s + back_after_s, lane_change_s, -w),
               LaneChange(right_at_s, lane_change_s, -w),
               LaneChange(right_at_s + back_after_s, lane_change_s, w)]
    episodes = [("weave", left_at_s, right_at_s + back_after_s + lane_change_s)]
    if abrupt_at_s is not None:
        changes.append(LaneChange(abrupt_at_s, abrupt_s, w if abrupt_direction == "left" else -w))
        episodes.append(("abrupt_lane_change", abrupt_at_s, abrupt_at_s + abrupt_s))
    changes = [c for c in changes if c.t_start_s < duration_s]
    return compose(vehicle_id, pp.path, motion, t, changes=changes, base_offset_m=base_offset_m,
                   t_offset_s=t_offset_s, episodes=[e for e in episodes if e[1] < duration_s])


# ---------------------------------------------------------------- a grid town and ordinary drives


@dataclass(frozen=True)
class GridNetwork:
    """A grid of two-way roads: North-South roads at ``xs`` (nx,), East-West roads at ``ys`` (ny,),
    ENU metres; two lanes each way of ``lane_width_m`` (traffic keeps right)."""

    xs: np.ndarray
    ys: np.ndarray
    lane_width_m: float = LANE_WIDTH_M

    @classmethod
    def around(cls, centre_xy: tuple[float, float] = ORBIT_CENTRE_XY_M, half_extent_m: float = 1000.0,
               block_m: float = 120.0, jitter_m: float = 15.0, seed: int = 0) -> GridNetwork:
        """Roads every ``block_m`` (+- ``jitter_m``, seeded) over the square of half side
        ``half_extent_m``."""
        if block_m < 60.0 or jitter_m < 0 or jitter_m > block_m / 4:
            raise ValueError(f"block_m={block_m!r}, jitter_m={jitter_m!r}: "
                             "need block >= 60 m and 0 <= jitter <= block / 4")
        rng = np.random.default_rng(seed)
        n = int(half_extent_m // block_m)
        k = np.arange(-n, n + 1) * block_m
        xs = centre_xy[0] + k + rng.uniform(-jitter_m, jitter_m, size=k.size)
        ys = centre_xy[1] + k + rng.uniform(-jitter_m, jitter_m, size=k.size)
        return cls(xs=xs, ys=ys)

    def node(self, i: int, j: int) -> np.ndarray:
        return np.array([self.xs[i], self.ys[j]])


def _random_walk(net: GridNetwork, rng: np.random.Generator, length_m: float) -> np.ndarray:
    """Junction sequence (m, 2) of a walk that goes straight (p 0.6) or turns (0.2 each way), never
    back, and stays on the grid, until its length reaches ``length_m``."""
    nx, ny = len(net.xs), len(net.ys)
    i, j = int(rng.integers(1, nx - 1)), int(rng.integers(1, ny - 1))
    d = int(rng.integers(0, 4))
    ii, jj = [i], [j]
    total = 0.0
    mean_block = 0.5 * (np.mean(np.diff(net.xs)) + np.mean(np.diff(net.ys)))
    u = rng.random(int(length_m / mean_block * 1.5) + 16)
    k = 0
    while total < length_m:
        options, weights = [], []
        for dd, wgt in ((d, 0.6), ((d + 1) % 4, 0.2), ((d + 3) % 4, 0.2)):
            ni, nj = i + _STEP[dd][0], j + _STEP[dd][1]
            if 0 <= ni < nx and 0 <= nj < ny:
                options.append(dd)
                weights.append(wgt)
        if k >= len(u):
            u = np.concatenate([u, rng.random(len(u))])
        x = u[k] * sum(weights)
        k += 1
        acc = 0.0
        for dd, wgt in zip(options, weights, strict=True):
            acc += wgt
            d = dd
            if x < acc:
                break
        ni, nj = i + _STEP[d][0], j + _STEP[d][1]
        total += abs(net.xs[ni] - net.xs[i]) + abs(net.ys[nj] - net.ys[j])
        i, j = ni, nj
        ii.append(i)
        jj.append(j)
    return np.column_stack([net.xs[ii], net.ys[jj]])


def _overtakes(motion: Motion, kappa_at: Callable[[np.ndarray], np.ndarray], rng: np.random.Generator,
               lane_width_m: float, probability: float) -> list[LaneChange]:
    """Out-and-back lane changes (left, hold >= 10 s, right) inside runs on straights above 5 m/s."""
    ok = (kappa_at(motion.s) == 0.0) & (motion.v > 5.0)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
    runs = edges.reshape(-1, 2)
    dt = motion.t_s[1] - motion.t_s[0]
    out: list[LaneChange] = []
    last_end = -np.inf
    for a, b in runs:
        t_a, t_b = a * dt, (b - 1) * dt
        T1, T2, hold = rng.uniform(3.0, 5.0), rng.uniform(3.0, 5.0), rng.uniform(10.0, 20.0)
        need = T1 + hold + T2 + 2.0
        if t_b - t_a < need or rng.random() >= probability:
            continue
        t0 = rng.uniform(t_a + 1.0, t_b - need + 1.0)
        if t0 < last_end + 10.0:
            continue
        out += [LaneChange(t0, T1, lane_width_m), LaneChange(t0 + T1 + hold, T2, -lane_width_m)]
        last_end = t0 + T1 + hold + T2
    return out


def normal_drive(seed: int | np.random.Generator = 0, duration_s: float = 300.0, max_speed_mps: float = 20.0,
                 dt_s: float = 0.5, *, network: GridNetwork | None = None, vehicle_id: str = "car",
                 lane_changes: bool = True, lane_change_probability: float = 0.4,
                 light_probability: float = 0.3, t_offset_s: float = 0.0, fine_dt_s: float = FINE_DT_S,
                 ds_m: float = 0.5) -> Trajectory:
    """An ordinary drive (no manoeuvre of interest) on ``network`` (default the town grid around the
    orbit centre): keeps right (outer of two lanes), goes straight or turns at junctions (radius
    10-15 m, slowing for lateral acceleration 2-3 m/s^2), stops at lights (``light_probability`` per
    junction, 3-20 s), cruises at 65-100 % of ``max_speed_mps``, and now and then overtakes: a left
    lane change of 3-5 s, 10-20 s in the inner lane, and back. Starts moving at its cruise speed.
    ``fine_dt_s`` and ``ds_m`` are the integration steps (coarser is cheaper; ``dt_s`` must be a
    multiple of ``fine_dt_s``)."""
    rng = _rng(seed)
    t = _sample_times(duration_s, dt_s, fine_dt_s)
    if max_speed_mps <= 5.0:
        raise ValueError(f"max_speed_mps={max_speed_mps!r}: must be > 5 m/s")
    net = network if network is not None else GridNetwork.around()
    w = net.lane_width_m
    base = rng.uniform(0.65, 1.0) * max_speed_mps
    nodes = _random_walk(net, rng, base * duration_s + 300.0)
    first = nodes[1] - nodes[0]
    nodes[0] = nodes[0] + rng.uniform(0.0, 0.5) * first
    pts = offset_polyline(nodes, -1.5 * w)
    radius = rng.uniform(10.0, 15.0)
    pp = polyline_path(pts, radius)
    cruise = base * rng.uniform(0.85, 1.0, size=len(pts) - 1)
    stops = []
    for s_v, turn in zip(pp.s_vertex, pp.turn_rad, strict=True):
        if rng.random() < light_probability:
            s_stop = s_v - (2.0 if abs(turn) > 1e-6 else 8.0)
            if s_stop > 30.0 and (not stops or s_stop - stops[-1].s_m > 20.0):
                stops.append(Stop(s_stop, rng.uniform(3.0, 20.0)))
    motion = speed_profile(pp.path, cruise, duration_s, stops=stops, s_cruise_breaks=pp.s_leg_start,
                           accel_mps2=rng.uniform(1.5, 2.5), brake_mps2=rng.uniform(2.0, 3.0),
                           lateral_mps2=rng.uniform(2.0, 3.0), dt_s=fine_dt_s, ds_m=ds_m)
    changes: list[LaneChange] = []
    if lane_changes:
        changes = _overtakes(motion, lambda s: pp.path.kappa[pp.path.segment_index(s)], rng, w,
                             lane_change_probability)
    return compose(vehicle_id, pp.path, motion, t, changes=changes, t_offset_s=t_offset_s)


def town(seed: int = 0, n_vehicles: int = 50, duration_s: float = 600.0, dt_s: float = 0.5, *,
         max_speed_mps: float = 15.0, include_weaver: bool = True, weaver_start_s: float = 0.0,
         weaver_speed_mps: float = 12.0, block_m: float = 120.0, half_extent_m: float = 1000.0) -> Traffic:
    """``n_vehicles`` ordinary drives (ids ``car0000``...) on one seeded grid around the orbit centre,
    and (``include_weaver``) the :func:`weaving` vehicle :data:`WEAVER_ID` on the East-West road
    nearest the centre, present from ``weaver_start_s`` for its 65 s (cut at ``duration_s``)."""
    if n_vehicles < 0:
        raise ValueError(f"n_vehicles={n_vehicles!r}: must be >= 0")
    net = GridNetwork.around(half_extent_m=half_extent_m, block_m=block_m, seed=seed)
    ss = np.random.SeedSequence(seed)
    child = ss.spawn(n_vehicles + 1)
    fine = TOWN_FINE_DT_S if abs(dt_s / TOWN_FINE_DT_S - round(dt_s / TOWN_FINE_DT_S)) < 1e-9 else FINE_DT_S
    trajs = [normal_drive(np.random.default_rng(child[k]), duration_s, max_speed_mps, dt_s, network=net,
                          vehicle_id=f"car{k:04d}", fine_dt_s=fine, ds_m=2.0) for k in range(n_vehicles)]
    if include_weaver and weaver_start_s < duration_s:
        wdur = min(65.0, duration_s - weaver_start_s)
        wdur = math.floor(wdur / dt_s) * dt_s
        if wdur >= dt_s:
            y = float(net.ys[np.argmin(np.abs(net.ys - ORBIT_CENTRE_XY_M[1]))])
            x0 = ORBIT_CENTRE_XY_M[0] - weaver_speed_mps * 65.0 / 2
            trajs.append(weaving(np.random.default_rng(child[-1]), weaver_speed_mps, wdur, dt_s,
                                 start_xy=(x0, y), heading_rad=0.0, base_offset_m=-1.5 * net.lane_width_m,
                                 t_offset_s=weaver_start_s))
    return Traffic(trajs)


# ---------------------------------------------------------------- UAVs (ERRATA point 12)


@dataclass(frozen=True)
class UavSpec:
    """One emulated UAV: ``name`` ("uav1"...), MAVLink ``system_id``, its orbit and its sensor noise."""

    name: str
    system_id: int
    flight: OrbitFlight
    noise: SensorNoise


def uavs(n: int = 2, centre_xy_m: tuple[float, float] = ORBIT_CENTRE_XY_M, radius_m: float = ORBIT_RADIUS_M,
         speed_mps: float = ORBIT_SPEED_MPS) -> list[UavSpec]:
    """The paper's UAVs: counter-clockwise orbits of 25 m/s on a 1 km circle centred at (1000, 700),
    UAV1 at 500 m (phase 0), UAV2 at 800 m (phase pi), UAV3 at 650 m (phase pi/2); further ones
    150 m apart above. Noise: UAV1 (10 m, 5e-3, 5e-3), UAV2 (10 m, 7e-3, 3e-3), others UAV1's."""
    if n < 1:
        raise ValueError(f"n={n!r}: must be >= 1")
    out = []
    for k in range(n):
        alt = UAV_ALTITUDES_M[k] if k < len(UAV_ALTITUDES_M) else UAV_ALTITUDES_M[1] + 150.0 * (k - 2)
        phase = (0.0, math.pi, math.pi / 2, 3 * math.pi / 2)[k] if k < 4 else (k * 2.399963) % (2 * math.pi)
        noise = PAPER_NOISE[k] if k < len(PAPER_NOISE) else PAPER_NOISE[0]
        flight = OrbitFlight(centre_xy_m, radius_m, speed_mps, alt, phase)
        out.append(UavSpec(f"uav{k + 1}", k + 1, flight, noise))
    return out


# ---------------------------------------------------------------- registry


def _paper(seed: int = 0, **kw) -> Traffic:
    return Traffic([paper_route(seed, **kw)])


def _weaving(seed: int = 0, **kw) -> Traffic:
    return Traffic([weaving(seed, **kw)])


SCENARIOS: dict[str, Callable[..., Traffic]] = {"paper": _paper, "weaving": _weaving, "town": town}


def build_scenario(name: str, seed: int = 0, **options) -> Traffic:
    """The Traffic of the built-in scenario ``name`` (one of :data:`SCENARIOS`)."""
    try:
        builder = SCENARIOS[name]
    except KeyError:
        raise ValueError(f"scenario={name!r}: unknown (known: {', '.join(sorted(SCENARIOS))})") from None
    return builder(seed, **options)
