"""Scenario generator: the paper's route, weaving (Section 6.3), ordinary drives, the town, the UAVs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.traffic.route import (
    LaneChange,
    Stop,
    compose,
    constant_speed_motion,
    lateral_offset,
    polyline_path,
    speed_profile,
)
from sitl.traffic.scenarios import (
    ORBIT_CENTRE_XY_M,
    SCENARIOS,
    WEAVER_ID,
    GridNetwork,
    build_scenario,
    normal_drive,
    paper_route,
    town,
    uavs,
    weaving,
)
from sitl.traffic.truth import Traffic

SEEDS = range(6)


def _split_acc(tr):
    """Tangential and lateral acceleration (m/s^2) where the vehicle moves."""
    sp = tr.speed
    ok = sp > 0.5
    T = tr.vel[ok] / sp[ok, None]
    a_t = np.sum(tr.acc[ok] * T, axis=1)
    a_n = tr.acc[ok, 1] * T[:, 0] - tr.acc[ok, 0] * T[:, 1]
    return a_t, a_n


def _runs(mask: np.ndarray) -> np.ndarray:
    """(start, stop) index pairs of the True runs."""
    e = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return e.reshape(-1, 2)


def _heading_deg(tr):
    return np.degrees(np.arctan2(tr.vel[:, 0], tr.vel[:, 1])) % 360.0


# ---------------------------------------------------------------- paper


@pytest.mark.parametrize("seed", SEEDS)
def test_paper_route_character(seed):
    tr = paper_route(seed)
    assert tr.t_s[0] == 0.0 and tr.t_s[-1] == pytest.approx(300.0)
    assert np.allclose(np.diff(tr.t_s), 0.5)  # 2 Hz
    sp = tr.speed
    assert sp.min() >= 0.0 and sp.max() <= 15.0 and sp.max() > 11.0  # urban speeds 0-15 m/s
    stops = [(a, b) for a, b in _runs(sp < 0.3) if (b - a) * 0.5 >= 2.0]
    assert len(stops) >= 3  # lights and give-ways, each at least 2 s at rest
    labels = set(tr.labels)
    assert {"turn_left", "turn_right", "cruise", "stop"} <= labels
    # a turn back: it sets off eastwards and later drives westwards for a long way
    h = _heading_deg(tr)
    moving = sp > 3.0
    east = moving & ((h > 45) & (h < 135))
    west = moving & ((h > 225) & (h < 315))
    assert east[: len(h) // 3].sum() > 40 and west[len(h) // 2:].sum() > 40
    # it ends elsewhere, and stays within range of the orbit
    assert np.linalg.norm(tr.pos[-1] - tr.pos[0]) > 300.0
    d = np.hypot(tr.pos[:, 0] - ORBIT_CENTRE_XY_M[0], tr.pos[:, 1] - ORBIT_CENTRE_XY_M[1])
    assert d.max() < 1500.0
    # a car's limits: accelerate <= 3, brake <= 4, lateral <= 4 m/s^2
    a_t, a_n = _split_acc(tr)
    assert a_t.max() <= 3.0 and a_t.min() >= -4.0 and np.abs(a_n).max() <= 4.0
    # turns are slowed for: at 90 deg corners (radius 10-15 m) the speed stays below sqrt(4 r)
    turning = np.isin(tr.labels, ["turn_left", "turn_right"])
    assert sp[turning].max() < math.sqrt(4.0 * 15.0)


def test_paper_route_turns_back_both_ways_over_seeds():
    kinds = {"u_turn" in set(paper_route(s).labels) for s in range(10)}
    assert kinds == {True, False}  # some seeds U-turn, others go round a block
    tr = next(paper_route(s) for s in range(10) if "u_turn" in set(paper_route(s).labels))
    assert [e.name for e in tr.events] == ["u_turn"]
    ev = tr.events[0]
    h = _heading_deg(tr)
    i0, i1 = np.searchsorted(tr.t_s, [ev.t_start_s, ev.t_end_s])
    turned = (h[min(i1 + 2, len(h) - 1)] - h[max(i0 - 2, 0)]) % 360.0
    assert abs(turned - 180.0) < 20.0  # heading reversed


def test_paper_route_derivatives_are_consistent():
    tr = paper_route(2, dt_s=0.05)
    vel_fd = np.gradient(tr.pos, tr.t_s, axis=0)
    assert np.abs(vel_fd - tr.vel)[1:-1].max() < 0.1
    acc_fd = np.gradient(tr.vel, tr.t_s, axis=0)
    err = np.linalg.norm(acc_fd - tr.acc, axis=1)[1:-1]
    assert np.percentile(err, 99) < 0.2  # (the centripetal term jumps where an arc begins)


def test_paper_route_is_deterministic_in_its_seed():
    a, b, c = paper_route(5), paper_route(5), paper_route(6)
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.labels, b.labels)
    assert not np.allclose(a.pos, c.pos)


# ---------------------------------------------------------------- weaving


def _lateral(tr):
    """Offset to the left of the road axis (m) (the road is straight along the initial velocity)."""
    h = math.atan2(tr.vel[0, 1], tr.vel[0, 0])
    n = np.array([-math.sin(h), math.cos(h)])
    return (tr.pos - tr.pos[0]) @ n


def test_weaving_labels_and_lane_offsets_at_the_papers_times():
    tr = weaving(0)
    assert tr.t_s[-1] >= 60.0

    def label(t):
        return tr.label_at(t)

    for t in (31.5, 32.5, 33.5, 43.5, 44.5, 50.0, 50.5, 51.0):
        assert label(t) == "lane_change_left", t
    for t in (35.5, 36.5, 37.5, 39.0, 40.0, 41.0):
        assert label(t) == "lane_change_right", t
    for t in (34.0, 38.0, 42.0):
        assert label(t) == "weave", t
    for t in (10.0, 30.5, 47.0, 55.0):
        assert label(t) not in ("weave",) and not label(t).startswith("lane_change"), t
    lat = _lateral(tr)
    at = {t: lat[np.searchsorted(tr.t_s, t)] for t in (30.0, 34.0, 38.0, 42.0, 47.0, 55.0)}
    assert at[30.0] == pytest.approx(0.0, abs=1e-6)
    assert at[34.0] == pytest.approx(3.5, abs=1e-6)  # one lane (3.5 m) to the left
    assert at[38.0] == pytest.approx(0.0, abs=1e-6)
    assert at[42.0] == pytest.approx(-3.5, abs=1e-6)
    assert at[47.0] == pytest.approx(0.0, abs=1e-6)
    assert at[55.0] == pytest.approx(3.5, abs=1e-6)  # the abrupt change stays
    assert [e.name for e in tr.events] == ["weave", "abrupt_lane_change"]
    assert tr.events[0].t_start_s == 31.5 and tr.events[1].t_start_s == 50.0
    sp = tr.speed[(tr.t_s < 30.0)]
    assert sp.min() >= 10.0 and sp.max() <= 14.0  # urban speed


def test_weaving_speed_and_times_are_parameters():
    tr = weaving(1, speed_mps=18.0, left_at_s=20.0, right_at_s=30.0, abrupt_at_s=None, duration_s=50.0)
    assert np.mean(tr.speed) == pytest.approx(18.0, abs=0.5)
    assert tr.label_at(20.5) == "lane_change_left" and tr.label_at(30.5) == "lane_change_right"
    assert tr.label_at(31.5) == "lane_change_right"  # still within the 2 s change
    assert [e.name for e in tr.events] == ["weave"]


def test_weaving_lane_change_is_the_minimum_jerk_profile():
    tr = weaving(2, dt_s=0.05, speed_wobble_mps=0.0)
    lat = _lateral(tr)
    t = tr.t_s
    d, d1, d2 = lateral_offset(t, [LaneChange(31.5, 2.0, 3.5), LaneChange(35.5, 2.0, -3.5),
                                   LaneChange(39.0, 2.0, -3.5), LaneChange(43.0, 2.0, 3.5),
                                   LaneChange(50.0, 1.0, 3.5)])
    assert np.allclose(lat, d, atol=1e-6)
    # peak lateral acceleration 5.77 w / T^2 (10 / sqrt(3) for the quintic)
    win = (t > 31.5) & (t < 33.5)
    assert np.abs(d2[win]).max() == pytest.approx(10 / math.sqrt(3) * 3.5 / 4.0, rel=0.01)
    dt = t[1] - t[0]  # midpoint differences: d' and d'' are the derivatives of d and d'
    assert np.allclose(np.diff(d) / dt, (d1[1:] + d1[:-1]) / 2, atol=0.05)
    assert np.allclose(np.diff(d1) / dt, (d2[1:] + d2[:-1]) / 2, atol=0.3)
    _, a_n = _split_acc(tr)
    assert np.abs(a_n).max() > 15.0  # the 1 s abrupt change is beyond grip, as documented


def test_weaving_is_deterministic_and_refuses_bad_input():
    assert np.array_equal(weaving(3).pos, weaving(3).pos)
    assert not np.allclose(weaving(3).pos, weaving(4).pos)
    with pytest.raises(ValueError, match="abrupt_direction"):
        weaving(0, abrupt_direction="up")
    with pytest.raises(ValueError, match="speed_mps"):
        weaving(0, speed_mps=0.0)


# ---------------------------------------------------------------- normal traffic


@pytest.mark.parametrize("seed", range(8))
def test_normal_drive_is_ordinary(seed):
    tr = normal_drive(seed, duration_s=300.0, max_speed_mps=20.0)
    labels = set(tr.labels)
    assert "weave" not in labels and "u_turn" not in labels
    assert tr.events == ()
    assert tr.speed.max() <= 20.0 + 1e-6
    a_t, a_n = _split_acc(tr)
    assert a_t.max() <= 3.0 and a_t.min() >= -4.0 and np.abs(a_n).max() <= 4.0
    # lane changes come as an overtake (left, then back right) with >= 10 s between changes
    starts = [(tr.t_s[a], tr.labels[a]) for a, _ in _runs(np.char.startswith(tr.labels.astype(str), "lane_"))]
    for (t0, _), (t1, _) in zip(starts[:-1], starts[1:], strict=True):
        assert t1 - t0 >= 10.0
    assert [lab for _, lab in starts] == ["lane_change_left", "lane_change_right"] * (len(starts) // 2)


def test_normal_drives_show_turns_stops_and_lane_changes_over_seeds():
    seen = set()
    for seed in range(10):
        seen |= set(normal_drive(seed, 300.0, 20.0).labels)
    assert {"turn_left", "turn_right", "stop", "lane_change_left", "lane_change_right"} <= seen


def test_normal_drive_refuses_bad_input():
    with pytest.raises(ValueError, match="max_speed_mps"):
        normal_drive(0, 60.0, 3.0)
    with pytest.raises(ValueError, match="dt_s"):
        normal_drive(0, 60.0, 15.0, dt_s=0.33)


# ---------------------------------------------------------------- town


def test_town_holds_the_vehicles_and_the_weaver():
    tw = town(1, n_vehicles=40, duration_s=120.0, weaver_start_s=30.0)
    assert len(tw) == 41 and WEAVER_ID in tw
    assert len(town(1, n_vehicles=40, duration_s=60.0, include_weaver=False)) == 40
    net = GridNetwork.around(seed=1)
    assert WEAVER_ID not in tw.state_at(10.0).vehicle_ids
    st = tw.state_at(60.0)
    assert WEAVER_ID in st.vehicle_ids and len(st.vehicle_ids) == 41
    assert tw[WEAVER_ID].t_start_s == 30.0 and tw[WEAVER_ID].label_at(30.0 + 32.0) == "lane_change_left"
    lo, hi = min(net.xs.min(), net.ys.min()) - 20.0, max(net.xs.max(), net.ys.max()) + 20.0
    for tr in tw:
        assert tr.pos.min() > lo and tr.pos.max() < hi  # on the grid
    others = [tr for tr in tw if tr.vehicle_id != WEAVER_ID]
    assert all("weave" not in set(tr.labels) for tr in others)


def test_town_scales_to_hundreds_and_is_deterministic():
    a = town(7, n_vehicles=200, duration_s=60.0)
    assert len(a) == 201
    b = town(7, n_vehicles=200, duration_s=60.0)
    c = town(8, n_vehicles=200, duration_s=60.0)
    sa, sb, sc = a.state_at(33.0), b.state_at(33.0), c.state_at(33.0)
    assert np.array_equal(sa.pos, sb.pos)
    assert not np.allclose(sa.pos, sc.pos)
    assert len({tuple(np.round(p, 1)) for p in sa.pos}) > 150  # vehicles spread over the town


# ---------------------------------------------------------------- UAVs and registry


def test_uavs_follow_errata_12():
    u = uavs(2)
    assert [x.name for x in u] == ["uav1", "uav2"] and [x.system_id for x in u] == [1, 2]
    assert [x.flight.altitude_m for x in u] == [500.0, 800.0]
    for x in u:
        assert x.flight.centre_xy_m == (1000.0, 700.0) and x.flight.radius_m == 500.0
        assert x.flight.speed_mps == 25.0 and x.flight.period_s == pytest.approx(125.7, abs=0.1)
    assert u[0].noise.as_array().tolist() == [10.0, 5e-3, 5e-3]
    assert u[1].noise.as_array().tolist() == [10.0, 7e-3, 3e-3]
    assert uavs(3)[2].flight.altitude_m == 650.0
    assert not np.allclose(u[0].flight.pose(0.0).pos_enu[:2], u[1].flight.pose(0.0).pos_enu[:2])
    with pytest.raises(ValueError, match="n="):
        uavs(0)


def test_registry_names_the_cli_scenarios():
    assert {"paper", "weaving", "town"} <= set(SCENARIOS)
    assert isinstance(build_scenario("paper", 1), Traffic) and len(build_scenario("paper", 1)) == 1
    assert len(build_scenario("weaving", 1)) == 1
    assert len(build_scenario("town", 1, n_vehicles=5, duration_s=30.0)) == 6
    with pytest.raises(ValueError, match="scenario='nowhere'"):
        build_scenario("nowhere")


# ---------------------------------------------------------------- route primitives


def test_corners_become_arcs_and_short_legs_are_refused():
    pp = polyline_path(np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]]), 12.0)
    assert pp.path.kind == ("straight", "turn_left", "straight")
    assert pp.path.length_m == pytest.approx(2 * 88.0 + 12.0 * math.pi / 2)
    pos, h, k = pp.path.evaluate(np.array([0.0, 88.0 + 6.0 * math.pi, pp.path.length_m]))
    assert np.allclose(pos[-1], [100.0, 100.0]) and h[-1] == pytest.approx(math.pi / 2)
    assert np.hypot(*(pos[1] - [88.0, 12.0])) == pytest.approx(12.0)  # on the fillet circle
    with pytest.raises(ValueError, match="too short"):
        polyline_path(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 100.0]]), 12.0)


def test_speed_profile_stops_for_the_dwell_and_respects_limits():
    pp = polyline_path(np.array([[0.0, 0.0], [300.0, 0.0]]), 10.0)
    m = speed_profile(pp.path, 14.0, 60.0, stops=[Stop(150.0, 6.0)], accel_mps2=2.0, brake_mps2=3.0)
    held = (np.abs(m.s - 150.0) < 1.0) & (m.v < 0.3)
    assert 5.5 <= held.sum() * 0.05 <= 7.0  # at rest at the stop line for the dwell
    assert m.a.max() <= 2.0 + 1e-6 and m.a.min() >= -3.0 - 1e-6
    assert m.v.max() <= 14.0 + 1e-9
    assert m.s[-1] <= 300.0 and m.v[-1] == pytest.approx(0.0, abs=1e-6)  # parks at the end
    assert np.allclose(np.gradient(m.s, m.t_s)[1:-1], m.v[1:-1], atol=0.05)


def test_compose_refuses_times_off_the_motion_grid():
    pp = polyline_path(np.array([[0.0, 0.0], [300.0, 0.0]]), 10.0)
    m = constant_speed_motion(10.0, 10.0)
    with pytest.raises(ValueError, match="sample_t_s"):
        compose("x", pp.path, m, np.array([0.0, 0.123]))
