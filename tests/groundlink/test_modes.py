"""Driving-mode classification (paper Section 4, eq. 33-34; ERRATA points 2, 3, 9, 10)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view

from groundlink.maths.approximation import window_fit
from groundlink.maths.modes import (
    ACCELERATING,
    CLOSING_GAP,
    DECELERATING,
    LEFT_LANE_CHANGE,
    LEFT_TURN,
    RIGHT_LANE_CHANGE,
    RIGHT_TURN,
    STOPPING,
    UNDEFINED,
    WIDENING_GAP,
    _trailing_signs,
    classify,
    classify_windows_paper,
    driving_quantities,
)
from groundlink.profile import load_profile
from tests.groundlink.synthetic import min_jerk_step, road_truth, smoothed_estimate

PAPER = load_profile("paper")
DEFAULT = load_profile("default")
# noise-free positions come with no covariance: tell the default profile they are good to 0.3 m
EXACT = dataclasses.replace(
    DEFAULT, lane_change=dataclasses.replace(DEFAULT.lane_change, position_sigma_m=0.3)
)
DT = 0.5


def _track(pos_fn, t_end: float = 10.0, dt: float = DT):
    t = np.arange(0.0, t_end + 1e-9, dt)
    return t, np.stack(pos_fn(t), axis=-1)


def _runs(modes: np.ndarray, symbols) -> int:
    x = np.isin(modes, symbols).astype(int)
    return int((np.diff(np.concatenate([[0], x])) == 1).sum())


# ------------------------------------------------------------------ eq. 33-34 and ERRATA 3


def test_driving_quantities_on_a_circle_and_a_straight_acceleration():
    w, r = 0.5, 20.0  # counter-clockwise, 10 m/s
    ang = np.linspace(0, 1, 5)
    vel = r * w * np.stack([-np.sin(ang), np.cos(ang)], -1)
    acc = -r * w**2 * np.stack([np.cos(ang), np.sin(ang)], -1)
    speed, theta, a_f = driving_quantities(vel, acc)
    np.testing.assert_allclose(speed, 10.0)
    np.testing.assert_allclose(theta, 0.5)  # yaw rate = v k = w, positive to the left
    np.testing.assert_allclose(a_f, 0.0, atol=1e-12)
    # heading North-East, accelerating along it: a_f = |a| (ERRATA 3: not ax cos psi + ay sin psi)
    v = np.array([[3.0, 4.0]])
    a = np.array([[0.6, 0.8]])
    np.testing.assert_allclose(driving_quantities(v, a)[2], [1.0])
    np.testing.assert_allclose(driving_quantities(v, -a)[2], [-1.0])


# ------------------------------------------------------------------ paper profile, one manoeuvre per mode


def test_paper_stopping():
    t, xy = _track(lambda t: (0.5 * t, 0 * t))  # 0.5 m/s: u < 1 m/s
    m = classify(t, xy, PAPER)
    assert (m[:3] == UNDEFINED).all() and (m[3:] == STOPPING).all()


@pytest.mark.parametrize(("sign", "mode"), [(1.0, LEFT_TURN), (-1.0, RIGHT_TURN)])
def test_paper_turns(sign, mode):
    # 5 m/s on a 5 m radius: theta = 1 rad/s > 0.8 with one sign over the window
    t, xy = _track(lambda t: (5 * np.sin(t), sign * 5 * (1 - np.cos(t))))
    m = classify(t, xy, PAPER)
    assert (m[3:] == mode).all()


@pytest.mark.parametrize(("sign", "mode", "other"), [(1.0, LEFT_LANE_CHANGE, RIGHT_LANE_CHANGE),
                                                     (-1.0, RIGHT_LANE_CHANGE, LEFT_LANE_CHANGE)])
def test_paper_lane_changes(sign, mode, other):
    # 4 m/s, 3 m lateral in 2 s: theta peaks ~1.1 rad/s and changes sign at the inflection (1 s)
    t, xy = _track(lambda t: (4 * t, sign * 3 * min_jerk_step((t - 4) / 2)[0]), t_end=10.0)
    m = classify(t, xy, PAPER)
    fit = window_fit(t, xy)
    spans = [(fit.t0_s[w], fit.t_s[w, -1]) for w in range(fit.n_windows)]
    across = [w + 3 for w, (a, b) in enumerate(spans) if a < 5.0 < b]  # windows holding the inflection
    assert len(across) >= 2 and (m[across] == mode).all()
    # the entry and exit windows see theta's small opposite lobes of the cubic: the other lane change
    # appears there (the paper's classifier labels a left lane change '7227'), never at the inflection
    assert (m == mode).sum() >= (m == other).sum()
    assert not np.isin(m[(t < 3.0) | (t > 8.0)], [1, 2, 7, 8]).any()  # nothing lateral off the manoeuvre


def test_paper_forward_modes():
    # constant acceleration +1 / -1 m/s^2 along a heading of 30 deg
    u = np.array([np.cos(0.5), np.sin(0.5)])
    t, xy = _track(lambda t: tuple(u[i] * (5 * t + 0.5 * t**2) for i in range(2)))
    assert (classify(t, xy, PAPER)[3:] == ACCELERATING).all()
    t, xy = _track(lambda t: tuple(u[i] * (15 * t - 0.5 * t**2) for i in range(2)))
    assert (classify(t, xy, PAPER)[3:] == DECELERATING).all()


@pytest.mark.parametrize(("sign", "mode"), [(-1.0, CLOSING_GAP), (1.0, WIDENING_GAP)])
def test_paper_gap_modes(sign, mode):
    # a(t) = sign (t - 5): the acceleration changes sign at 5 s (+ -> -: closing gap; - -> +: widening)
    t, xy = _track(lambda t: (20 * t + sign * ((t - 5) ** 3 / 6 - 12.5 * t), 0 * t))  # speed >= 7.5 m/s
    m = classify(t, xy, PAPER)
    fit = window_fit(t, xy)
    across = [w + 3 for w in range(fit.n_windows) if fit.t0_s[w] < 5.0 < fit.t_s[w, -1]]
    assert (m[across] == mode).all()
    far = (t > 7.0)
    assert (m[far] == (DECELERATING if sign < 0 else ACCELERATING)).all()


def test_paper_decision_order_stopping_beats_lateral():
    # a slow circle: theta = 2 rad/s but u = 0.6 m/s < 1: stopping first (ERRATA 9)
    t, xy = _track(lambda t: (0.3 * np.sin(2 * t), 0.3 * (1 - np.cos(2 * t))))
    assert (classify(t, xy, PAPER)[3:] == STOPPING).all()


def test_paper_windows_vectorised_over_tracks():
    t = np.arange(0, 5, DT)
    xy = np.stack([np.stack([4 * t, 0 * t], -1), np.stack([5 * np.sin(t), 5 * (1 - np.cos(t))], -1)])
    modes = classify_windows_paper(window_fit(np.stack([t, t]), xy), 1.0, 0.8)
    assert modes.shape == (2, 7)
    assert (modes[1] == LEFT_TURN).all() and not np.isin(modes[0], [1, 2, 7, 8]).any()


# ------------------------------------------------------------------ default profile


def test_default_noise_free_modes():
    t = np.arange(0, 40, DT)
    cases = [(3.5, LEFT_LANE_CHANGE, RIGHT_LANE_CHANGE), (-3.5, RIGHT_LANE_CHANGE, LEFT_LANE_CHANGE)]
    for offset, mode, other in cases:
        tr = road_truth(t, 10.0, lane_changes=[(15, 4.0, offset)], heading_rad=1.0)
        m = classify(t, tr.xy[0], EXACT, tr.state[0])
        assert _runs(m, [mode]) == 1 and other not in m  # one lane change, its side lobes refused
        assert (m[(t < 14) | (t > 32)] == ACCELERATING).all()  # steady is "ahead" (mode 4)
    # with the default fallback std (1.5 m, the paper's smoothed error) a lone lane change is not significant
    assert _runs(classify(t, tr.xy[0], DEFAULT, tr.state[0]), [2, 7]) == 0
    # braking 10 -> 0 m/s over 8 s from 10 s, then standing: 5 then 0
    tr = road_truth(t, 10.0, accel=[(10, 8.0, -10.0)], heading_rad=1.0)
    m = classify(t, tr.xy[0], EXACT, tr.state[0])
    assert DECELERATING in m[(t > 10) & (t < 16)] and (m[t > 19] == STOPPING).all()
    # a 90 deg left turn at 6 m/s in ~4 s, then a right one: 1 then 8, no lane change
    tr = road_truth(t, 6.0, heading_rad=0.0, yaw_rate_radps=0.0)
    yaw = np.where((t > 10) & (t < 14), np.pi / 8, 0.0) - np.where((t > 25) & (t < 29), np.pi / 8, 0.0)
    psi = np.cumsum(yaw) * DT
    xy = np.cumsum(6.0 * DT * np.stack([np.cos(psi), np.sin(psi)], -1), axis=0)
    m = classify(t, xy, EXACT)
    assert LEFT_TURN in m[(t > 10) & (t < 18)] and RIGHT_TURN in m[(t > 25) & (t < 33)]
    assert not np.isin(m, [LEFT_LANE_CHANGE, RIGHT_LANE_CHANGE]).any()


@pytest.mark.parametrize("speed", [5.0, 20.0])
def test_default_sees_lane_changes_with_noise_the_paper_does_not(speed):
    """ERRATA 10: at road speed the paper's 0.8 rad/s is never reached; the default sees the lateral step.

    Noise: 1 m white position noise at 2 Hz through a Singer Kalman filter + RTS smoother (mean smoothed
    error ~0.35 m). At the paper's noise a single lane change is below the information in the track
    (see test_default_does_not_fire_on_noise and the issue 3 report).
    """
    rng = np.random.default_rng(42 + int(speed))
    t = np.arange(0, 45, DT)
    n = 20
    heading = rng.uniform(0, 2 * np.pi, n)
    tr = road_truth(t, np.full(n, speed), lane_changes=[(20, 4.0, 3.5)], heading_rad=heading)
    est = smoothed_estimate(tr, 1.0, rng)
    during = (t >= 20) & (t <= 33)
    hits_default = hits_paper = wrong = 0
    for i in range(n):
        md = classify(t, est.xy[i], DEFAULT, est.state[i], est.cov)
        mp = classify(t, est.xy[i], PAPER)
        hits_default += LEFT_LANE_CHANGE in md[during]
        wrong += RIGHT_LANE_CHANGE in md
        hits_paper += np.isin(mp, [LEFT_LANE_CHANGE, RIGHT_LANE_CHANGE]).any()
    assert hits_default >= 0.6 * n
    assert wrong <= 0.15 * n
    assert hits_paper == 0


# Lane-change events a minute allowed on noise alone. The default profile's inflation (c = 0.71) is
# calibrated on the real chain's fused error (~1 m, correlated over ~2.6 s: bench.lane_changes --calibrate,
# 0.9 false events an hour there); this synthetic smoother on 5 m white measurements leaves a larger,
# differently correlated error, and fires more (measured 0.59 a minute at c = 0.71; under 0.3 at 0.75).
@pytest.mark.parametrize(("sigma_meas", "max_per_minute"), [(1.0, 0.3), (5.0, 0.7)])
def test_default_does_not_fire_on_noise(sigma_meas, max_per_minute):
    rng = np.random.default_rng(7)
    t = np.arange(0, 120, DT)
    n = 12
    tr = road_truth(t, rng.uniform(5, 20, n), heading_rad=rng.uniform(0, 2 * np.pi, n))
    est = smoothed_estimate(tr, sigma_meas, rng)
    events = sum(_runs(classify(t, est.xy[i], DEFAULT, est.state[i], est.cov), [2, 7]) for i in range(n))
    minutes = n * (t[-1] - t[0]) / 60
    assert events / minutes <= max_per_minute
    stops = sum(int((classify(t, est.xy[i], DEFAULT, est.state[i], est.cov) == STOPPING).sum())
                for i in range(n))
    assert stops == 0


def test_default_with_positions_only_uses_the_fit_and_fallback_sigmas():
    t = np.arange(0, 40, DT)
    tr = road_truth(t, 12.0, lane_changes=[(15, 4.0, 3.5)], heading_rad=2.0)
    m = classify(t, tr.xy[0], EXACT)
    assert m.shape == t.shape and _runs(m, [LEFT_LANE_CHANGE]) == 1 and RIGHT_LANE_CHANGE not in m


def test_classify_refuses_bad_shapes():
    t = np.arange(10.0)
    with pytest.raises(ValueError, match="states has shape"):
        classify(t, np.zeros((10, 2)), DEFAULT, states=np.zeros((10, 4)))
    with pytest.raises(ValueError, match="covs has shape"):
        classify(t, np.zeros((10, 2)), DEFAULT, states=np.zeros((10, 6)), covs=np.zeros((10, 2, 2)))
    with pytest.raises(ValueError, match="expected"):
        classify(t, np.zeros((9, 2)), PAPER)


def test_decision_lag_bounds_how_far_ahead_a_mode_looks():
    from groundlink.maths.modes import decision_lag_samples

    assert decision_lag_samples(PAPER) == 0
    lag = decision_lag_samples(DEFAULT)
    rng = np.random.default_rng(3)
    t = np.arange(0, 80, DT)
    tr = road_truth(t, 10.0, lane_changes=[(20, 3.0, 3.5), (28, 3.0, -3.5)], heading_rad=0.5)
    est = smoothed_estimate(tr, 1.0, rng)
    full = classify(t, est.xy[0], DEFAULT, est.state[0], est.cov)
    assert {LEFT_LANE_CHANGE, RIGHT_LANE_CHANGE} <= set(full.tolist())  # the lag matters here
    for cut in (60, 75, 90, 120):  # classify a prefix: modes older than the lag must not change
        part = classify(t[:cut], est.xy[0, :cut], DEFAULT, est.state[0, :cut], est.cov[:cut])
        assert (part[: cut - lag] == full[: cut - lag]).all()


@pytest.mark.parametrize("w", [1, 2, 5, 9])
def test_trailing_signs_match_the_sliding_window_they_replace(w):
    """_trailing_signs (running counts) against the (n, K, w) sliding window the forward modes used."""
    rng = np.random.default_rng(w)
    assert all(a.shape == (5, 0) for a in _trailing_signs(np.zeros((5, 0)), w))
    for K in (1, 3, 7, 60):
        sig = rng.choice([-1.0, 0.0, 0.0, 1.0], size=(5, K))
        win = sliding_window_view(np.concatenate([np.zeros((5, w - 1)), sig], axis=1), w, axis=1)
        first = np.take_along_axis(win, np.argmax(win != 0, axis=-1)[..., None], axis=-1)[..., 0]
        pos, neg, got_first = _trailing_signs(sig, w)
        np.testing.assert_array_equal(pos, (win > 0).any(axis=-1))
        np.testing.assert_array_equal(neg, (win < 0).any(axis=-1))
        np.testing.assert_array_equal(got_first, first)
