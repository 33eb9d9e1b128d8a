"""Lane changes and weaving through the real estimation chain (issue 3; ERRATA point 10).

Two UAVs on the paper's orbits measure the vehicle, Kalman per UAV, CI fusion, RTS smoothing
(bench.lane_changes.estimate, the chain of bench.table1), then groundlink.recognition.recognise with
the smoothed states and covariances and the default profile and library. ``noise_scale`` multiplies the
paper's sensor standard deviations. At the paper's full noise the weave is near the information in the
smoothed track (``python -m bench.lane_changes --limit``; bench.recognition measures it over many seeds);
what is asserted there is how rarely ordinary driving raises a worrying alert.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench.lane_changes import events, normal_runs, weaving_runs, worrying_times
from groundlink.maths.lateral import side_difference_std
from groundlink.maths.modes import LEFT_LANE_CHANGE, RIGHT_LANE_CHANGE
from groundlink.recognition import recognise

NO_CHANGES = {"left_at_s": 1e3, "right_at_s": 1e3, "abrupt_at_s": None}  # changes after the end: none
START_S, WITHIN_S = 31.5, 15.0  # the weave begins at 31.5 s (Section 6.3); flagged within 15 s


def _recognise(est, i):
    return recognise(est.t_s, est.xy[i], "default", "default", est.states[i], est.covs[i])


@pytest.mark.parametrize("speed", [12.0, 18.0])
def test_weaving_is_flagged_worrying_within_15_s_at_030_of_the_papers_noise(speed):
    n = 8
    _, est = weaving_runs(n, speed, first_seed=300, noise_scale=0.3)
    flagged = 0
    for i in range(n):
        rec = _recognise(est, i)
        w = worrying_times(rec, est.t_s)
        assert not (w < START_S).any()  # nothing worrying before the weave
        flagged += bool(((w >= START_S) & (w <= START_S + WITHIN_S)).any())
        assert "weaving" in {r.name for per in rec.raised for r in per} or not w.size
    assert flagged >= 7


def test_lane_change_direction_through_the_chain_at_020_of_the_papers_noise():
    """A lone 2 s lane change at 30 s (3.5 m, the new lane kept), left or right: marked on its own samples,
    its way. A lone change steps less than a weave's edges (the road line tilts towards the new lane,
    groundlink.maths.lateral), so this is asserted at 0.2 of the paper's noise."""
    n = 8
    seen = 0
    for direction, mode, other in (("left", LEFT_LANE_CHANGE, RIGHT_LANE_CHANGE),
                                   ("right", RIGHT_LANE_CHANGE, LEFT_LANE_CHANGE)):
        _, est = weaving_runs(n, 12.0, first_seed=200, noise_scale=0.2, left_at_s=1e3, right_at_s=1e3,
                              abrupt_at_s=30.0, abrupt_s=2.0, abrupt_direction=direction)
        t = est.t_s
        during = (t >= 28.0) & (t <= 34.0)
        for i in range(n):
            m = _recognise(est, i).modes
            seen += bool((m[during] == mode).any())
            assert not (m[during] == other).any()  # never the wrong way on the change itself
            assert not np.isin(m[t < 25.0], [LEFT_LANE_CHANGE, RIGHT_LANE_CHANGE]).any()  # before it: none
    assert seen >= 10  # of 16


def test_weave_edges_have_the_right_directions_at_030_of_the_papers_noise():
    """Left at 31.5 s ('2' on 31.5-34 s), back right at 35.5 s, right at 39 s ('7' on 35.5-41.5 s)."""
    n = 8
    _, est = weaving_runs(n, 12.0, first_seed=400, noise_scale=0.3, abrupt_at_s=None)
    t = est.t_s
    first, second = (t >= 31.0) & (t <= 34.5), (t >= 35.5) & (t <= 41.5)
    right_way = 0
    for i in range(n):
        m = _recognise(est, i).modes
        assert not (m[first] == RIGHT_LANE_CHANGE).any() and not (m[second] == LEFT_LANE_CHANGE).any()
        right_way += bool((m[first] == LEFT_LANE_CHANGE).any() and (m[second] == RIGHT_LANE_CHANGE).any())
    assert right_way >= 7


@pytest.mark.parametrize("speed", [12.0, 18.0])
def test_straight_driving_raises_no_worrying_alert_at_030_of_the_papers_noise(speed):
    _, est = weaving_runs(6, speed, first_seed=100, noise_scale=0.3, **NO_CHANGES)
    for i in range(6):
        rec = _recognise(est, i)
        assert worrying_times(rec, est.t_s).size == 0
        assert events(rec.modes, LEFT_LANE_CHANGE) + events(rec.modes, RIGHT_LANE_CHANGE) == 0


def test_straight_driving_false_worrying_share_at_the_papers_noise():
    """At the paper's noise a weave is ~4.2 std of the smoothed track's evidence (bench.lane_changes
    --limit), so catching 95% of weaves (the joint test, groundlink.maths.weave) lets noise alone raise
    a false worrying alert on some straight drives: 8 of these 80 65 s drives with the nine templates at
    2.7, 14 with one at 2.4 (seeds 100-139, both speeds). Asserted: at most 12 of the 80 drives, and
    the per-step lane-change events stay rare."""
    runs = 0
    spurious = 0
    for speed in (12.0, 18.0):
        _, est = weaving_runs(40, speed, first_seed=100, **NO_CHANGES)
        for i in range(40):
            rec = _recognise(est, i)
            runs += bool(worrying_times(rec, est.t_s).size)
            spurious += events(rec.modes, LEFT_LANE_CHANGE) + events(rec.modes, RIGHT_LANE_CHANGE)
    assert runs <= 12
    assert spurious <= 24  # of 80 drives (~1.4 h): a spurious lane change every few minutes at most


@pytest.mark.parametrize("noise_scale", [1.0, 0.3])
def test_normal_traffic_raises_no_worrying_alert(noise_scale):
    """Ordinary drives (overtakes: a lane change out and one back 10-20 s later, turns, stops): none at 0.3
    of the paper's noise; at the paper's noise the joint weave test's false alarms (~10 an hour of normal
    traffic, bench.recognition) allow at most one of six 4-minute drives."""
    truths, est = normal_runs(6, first_seed=700, duration_s=240.0, noise_scale=noise_scale)
    changes = alarmed = 0
    for i in range(6):
        rec = _recognise(est, i)
        alarmed += bool(worrying_times(rec, est.t_s).size)
        lab = truths[i].labels
        changes += int(np.isin(lab, ["lane_change_left", "lane_change_right"]).any())
    assert alarmed <= (1 if noise_scale == 1.0 else 0)
    assert changes >= 2  # the drives do hold ordinary lane changes


def test_a_two_lane_run_is_split_into_two_lane_changes():
    """The weave's return and its change to the other side, 3.5 s apart, make one run of right steps;
    it moves ~7 m across, so it is two lane changes (split_double_runs), and the weave counts four."""
    from groundlink.maths.modes import split_double_runs

    t = np.arange(0.0, 60.0, 0.5)
    u, nrm = np.array([np.cos(0.4), np.sin(0.4)]), np.array([-np.sin(0.4), np.cos(0.4)])
    lateral = np.interp(t, [20, 22, 24, 26, 29.5, 31.5, 33.5, 35.5], [0, 3.5, 3.5, 0, 0, -3.5, -3.5, 0])
    xy = 12.0 * t[:, None] * u + lateral[:, None] * nrm
    lane = np.zeros(t.size, dtype=np.int8)
    lane[(t >= 20) & (t <= 22)] = 1
    lane[(t >= 24) & (t <= 31.5)] = -1  # the merged run
    lane[(t >= 33.5) & (t <= 35.5)] = 1
    split = split_double_runs(lane, xy, 24, 3, 5.5)
    assert events(split, -1) == 2 and events(split, 1) == 2 and (split != lane).sum() == 1
    assert (split_double_runs(lane, xy, 24, 3, 0.0) == lane).all()  # 0: never
    one_lane = lane.copy()
    one_lane[(t >= 24) & (t <= 31.5)] = 0
    one_lane[(t >= 24) & (t <= 26)] = -1  # a single lane's move is left alone
    assert (split_double_runs(one_lane, xy, 24, 3, 5.5) == one_lane).all()


def test_a_lateral_window_too_short_for_its_step_is_refused():
    from groundlink.profile import parse_profile
    from groundlink.toml_lines import ConfigError

    text = 'name = "x"\nmethod = "significance"\n\n[lane_change]\nwindow_samples = 7\nside_samples = 3\n'
    with pytest.raises(ConfigError, match=r"lane_change.window_samples.*7.*side_samples - 1 = 4"):
        parse_profile(text, "x.toml")


@pytest.mark.parametrize(("gap", "side"), [(1, 1), (2, 3), (3, 4)])
def test_side_difference_std_by_lag_equals_the_quadratic_form(gap, side):
    """m(tau) summed over distinct lags equals sqrt(g^T R g) over every pair (the module's definition),
    from white errors (sqrt(2 / side)) to errors correlated far beyond the window."""
    dt = 0.5
    tau = np.array([0.0, 1e-3, 0.3, 1.0, 2.64, 7.5, 60.0])
    off = (gap + np.arange(side)) * dt
    tt = np.concatenate([-off, off])
    g = np.concatenate([-np.ones(side), np.ones(side)]) / side
    R = np.exp(-0.5 * ((tt[:, None] - tt[None, :])[None] / np.maximum(tau, 1e-6)[:, None, None]) ** 2)
    want = np.sqrt(np.maximum(np.einsum("i,kij,j->k", g, R, g), 0.0))
    got = side_difference_std(tau, gap, side, dt)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    assert got[0] == pytest.approx(np.sqrt(2.0 / side))
