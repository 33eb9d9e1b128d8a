"""groundlink.chain: grid, batched Kalman + RTS of position tracks, fused-track smoothing, alerts, live."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from groundlink.behaviours import Raised, load_library, parse_library
from groundlink.chain import (
    DEFAULT_POSITION_SIGMA_M,
    INITIAL_SPEED_SIGMA_MPS,
    AlertState,
    LiveConfig,
    LiveTrack,
    PositionTrack,
    classifier_span_samples,
    extract_alerts,
    grid_segments,
    live_flush,
    live_step,
    position_covariances,
    recognise_track,
    required_history_samples,
    smooth_estimates,
    smooth_position_tracks,
    track_alerts,
)
from groundlink.maths.modes import decision_lag_samples
from groundlink.maths.smoothing import fixed_lag_smooth, rts_smooth
from groundlink.profile import load_profile
from payload.maths.singer import (
    DEFAULT_ALPHA,
    DEFAULT_SIGMA_M,
    position_matrix,
    singer_process_noise,
    singer_transition,
)
from tests.groundlink.synthetic import Truth, road_truth, smoothed_estimate

T = 0.5


# ------------------------------------------------------------------------------------------- grid


def test_grid_fills_short_gaps_splits_long_ones_and_keeps_jitter():
    t = np.array([10.0, 10.52, 11.0, 12.03, 12.5, 13.0, 17.0, 17.48, 18.0])  # 11.5 missing; 13 -> 17 long
    segs = grid_segments(t, T, max_gap_s=3.0)
    assert len(segs) == 2
    a, b = segs
    assert a.rows.tolist() == [0, 1, 2, 3, 4, 5] and b.rows.tolist() == [6, 7, 8]
    assert a.step.tolist() == [0, 1, 2, 4, 5, 6] and a.n_steps == 7
    np.testing.assert_allclose(a.delta_s, [0, 0.02, 0, 0.03, 0, 0], atol=1e-12)
    assert b.t0_s == 17.0 and b.step.tolist() == [0, 1, 2]
    np.testing.assert_allclose(b.delta_s, [0, -0.02, 0], atol=1e-12)


def test_grid_follows_a_drifting_clock_by_reanchoring():
    t = 100.0 + np.arange(400) * 0.503  # 0.6 % slow: 0.125 s off after ~42 samples
    (seg,) = grid_segments(t, T)
    assert seg.step.tolist() == list(range(400))  # one grid step per row, no row skipped or doubled
    assert np.abs(seg.delta_s).max() <= 0.25 * T + 1e-12
    assert np.count_nonzero(seg.delta_s == 0.0) > 5  # re-anchored several times


def test_grid_refuses_rows_closer_than_half_a_step():
    with pytest.raises(ValueError, match=r"t_s\[2\]=1\.1.*only 0\.100 s"):
        grid_segments(np.array([0.5, 1.0, 1.1]), T)
    with pytest.raises(ValueError, match="finite"):
        grid_segments(np.array([0.5, np.nan]), T)


# ------------------------------------------------------------------------------------ covariances


def test_position_covariances_take_the_first_columns_given():
    R = position_covariances(2, sxx=[4.0, 9.0], sxy=[1.0, 0.0], syy=[2.0, 1.0], sigma=[7.0, 7.0])
    np.testing.assert_array_equal(R[0], [[4.0, 1.0], [1.0, 2.0]])
    R = position_covariances(2, sigma_x=[1.0, 2.0], sigma_y=[3.0, 4.0])
    np.testing.assert_array_equal(R[1], [[4.0, 0.0], [0.0, 16.0]])
    R = position_covariances(1, sigma=[2.0])
    np.testing.assert_array_equal(R[0], [[4.0, 0.0], [0.0, 4.0]])
    R = position_covariances(1)
    np.testing.assert_array_equal(R[0], np.eye(2) * DEFAULT_POSITION_SIGMA_M**2)


@pytest.mark.parametrize(("kw", "match"), [
    ({"sxx": [1.0], "sxy": [2.0], "syy": [1.0]}, "not positive definite"),
    ({"sxx": [1.0]}, "both are needed"),
    ({"sigma_x": [1.0], "sigma_y": [0.0]}, r"sigma_y=0\.0 \(row 0\)"),
    ({"sigma": [np.inf]}, "must be finite"),
])
def test_position_covariances_refuse_bad_values_naming_the_column(kw, match):
    with pytest.raises(ValueError, match=match):
        position_covariances(1, **kw)


# ------------------------------------------------------------------------- batched filter + smooth


def _reference(track: PositionTrack):
    """One segment alone: a plain Kalman loop (same start and delta handling) + rts_smooth."""
    F, Q, H = singer_transition(T, DEFAULT_ALPHA), singer_process_noise(T, DEFAULT_ALPHA, DEFAULT_SIGMA_M), \
        position_matrix()
    K = track.grid.n_steps
    row = {int(s): j for j, s in enumerate(track.grid.step)}
    x = np.array([track.z[0, 0], 0, 0, track.z[0, 1], 0, 0], float)
    P = np.diag([0, INITIAL_SPEED_SIGMA_MPS**2, DEFAULT_SIGMA_M**2] * 2)
    P[np.ix_([0, 3], [0, 3])] = track.R[0]
    xs, Ps = [x], [P]
    for k in range(1, K):
        x, P = F @ x, F @ P @ F.T + Q
        if k in row:
            j = row[k]
            d = track.grid.delta_s[j]
            z = track.z[j] - d * x[[1, 4]] - 0.5 * d * d * x[[2, 5]]
            S = H @ P @ H.T + track.R[j]
            G = P @ H.T @ np.linalg.inv(S)
            x = x + G @ (z - H @ x)
            IKH = np.eye(6) - G @ H
            P = IKH @ P @ IKH.T + G @ track.R[j] @ G.T
        xs.append(x)
        Ps.append(P)
    return rts_smooth(np.array(xs), np.array(Ps), F, Q)


def _noisy_track(rng, t, speed, sigma):
    (seg,) = grid_segments(t, T)
    tr = road_truth(t, speed, heading_rad=rng.uniform(0, 2 * np.pi))
    z = tr.xy[0] + rng.normal(0, sigma, (t.size, 2))
    return PositionTrack(seg, z, position_covariances(t.size, sigma=np.full(t.size, sigma)))


def test_batched_filter_and_smoother_equal_each_segment_alone():
    rng = np.random.default_rng(3)
    tracks = []
    for L, missing in ((60, [7, 8, 30]), (41, [3]), (35, []), (12, [5, 6, 7]), (3, [])):
        keep = np.setdiff1d(np.arange(L), missing)
        t = 20.0 + T * keep + rng.uniform(-0.05, 0.05, keep.size) * (keep > 0)
        tracks.append(_noisy_track(rng, t, rng.uniform(3, 18), rng.uniform(1, 5)))
    out = smooth_position_tracks(tracks, batch_samples=130)  # several batches, padded
    for tr, sm in zip(tracks, out, strict=True):
        x_ref, P_ref = _reference(tr)
        assert len(sm) == tr.grid.n_steps
        np.testing.assert_allclose(sm.t_s, tr.grid.t0_s + T * np.arange(len(sm)))
        np.testing.assert_allclose(sm.x, x_ref, rtol=1e-9, atol=1e-8)
        np.testing.assert_allclose(sm.P, P_ref, rtol=1e-9, atol=1e-8)


def test_row_time_offsets_are_absorbed_by_the_filter():
    """Exact positions at jittered times: the smoothed grid positions match the truth at grid times."""
    rng = np.random.default_rng(4)
    grid_t = 5.0 + T * np.arange(120)
    t = grid_t + np.concatenate([[0.0], rng.uniform(-0.12, 0.12, 119)])
    v = np.array([14.0, -6.0])
    z = np.array([300.0, 200.0]) + t[:, None] * v
    (seg,) = grid_segments(t, T)
    R = position_covariances(t.size, sigma=np.full(t.size, 0.05))
    (sm,) = smooth_position_tracks([PositionTrack(seg, z, R)])
    truth_grid = np.array([300.0, 200.0]) + sm.t_s[:, None] * v
    err = np.abs(sm.xy - truth_grid)[5:-5].max()
    ignored = type(seg)(seg.rows, seg.step, np.zeros_like(seg.delta_s), seg.t0_s)
    (naive,) = smooth_position_tracks([PositionTrack(ignored, z, R)])
    err_naive = np.abs(naive.xy - truth_grid)[5:-5].max()
    assert err < 0.1 < 0.5 < err_naive


# ------------------------------------------------------------------------------- fused (path b)


def test_smooth_estimates_uses_each_interval_and_matches_rts_and_fixed_lag():
    rng = np.random.default_rng(5)
    t = np.cumsum(np.r_[0.0, rng.choice([0.5, 0.5, 1.0], 39)])
    tr = road_truth(np.arange(0, 40, 0.5), 10.0)
    est = smoothed_estimate(tr, 3.0, rng, smooth=False)
    x_f, P_f = est.state[0, :40], est.cov[:40]
    F = np.stack([np.eye(6)] + [singer_transition(d, DEFAULT_ALPHA) for d in np.diff(t)])
    Q = np.stack([np.zeros((6, 6))] + [singer_process_noise(d, DEFAULT_ALPHA, DEFAULT_SIGMA_M)
                                       for d in np.diff(t)])
    sm = smooth_estimates(t, x_f, P_f)
    x_ref, P_ref = rts_smooth(x_f, P_f, F, Q)
    np.testing.assert_allclose(sm.x, x_ref, atol=1e-9)
    np.testing.assert_allclose(sm.P, P_ref, atol=1e-9)
    lagged = smooth_estimates(t, x_f, P_f, lag=3)
    np.testing.assert_allclose(lagged.x, fixed_lag_smooth(x_f, P_f, F, Q, 3)[0], atol=1e-9)
    with pytest.raises(ValueError, match=r"t_s\[2\]"):
        smooth_estimates(np.array([0.0, 0.5, 0.5]), x_f[:3], P_f[:3])


# ------------------------------------------------------------------------------------------ alerts


def _raised(spec: str) -> list[list[Raised]]:
    """'.': nothing; 's': behaviour b suspicious; 'w': b worrying; 'x': b at both levels."""
    out = []
    for c in spec:
        out.append({".": [], "s": [Raised("b", "suspicious", {"n": 1})], "w": [Raised("b", "worrying", {})],
                    "x": [Raised("b", "suspicious", {}), Raised("b", "worrying", {})]}[c])
    return out


def test_alerts_at_first_appearance_reraised_after_absence_or_at_a_higher_level():
    spec = "..sss.ss..swwsx.."
    t = np.arange(len(spec)) * T
    xy = np.c_[np.arange(len(spec)), -np.arange(len(spec))].astype(float)
    alerts, st = extract_alerts("car7", t, xy, _raised(spec))
    assert [(a.t_s, a.level) for a in alerts] == [(1.0, "suspicious"), (3.0, "suspicious"),
                                                  (5.0, "suspicious"), (5.5, "worrying")]
    assert alerts[0].as_record() == {"track_id": "car7", "t": 1.0, "behaviour": "b", "level": "suspicious",
                                     "x": 2.0, "y": -2.0, "evidence": {"n": 1}}
    assert st.as_dict() == {"b": ("worrying", 7.5)}
    # an absence of one sample is tolerated with min_absence_s = 0.5
    alerts, _ = extract_alerts("car7", t, xy, _raised(spec), min_absence_s=0.5)
    assert [a.t_s for a in alerts] == [1.0, 5.0, 5.5]
    # the state carries over: a behaviour still present at the next call's first sample is not re-alerted
    a1, st1 = extract_alerts("c", t[:4], xy[:4], _raised("..ss"))
    a2, _ = extract_alerts("c", t[4:8], xy[4:8], _raised("ss.s"), st1)
    assert [a.t_s for a in a1 + a2] == [1.0, 3.5]
    with pytest.raises(ValueError, match="need K"):
        extract_alerts("c", t, xy[:-1], _raised(spec))


# --------------------------------------------------------------------------------- offline vs live

_STOPS = parse_library("""
name = "stops"
[[rule]]
name = "stopped"
level = "suspicious"
window = 1
when = [{ count = ["0"], min = 1 }]
""")


def test_live_chain_decides_the_same_alerts_as_the_offline_chain():
    """Stop, go, stop again: two alerts of 'stopped' offline, the same from the incremental chain."""
    rng = np.random.default_rng(6)
    t = np.arange(0, 90, T)
    tr = road_truth(t, 0.0, accel=[(10.0, 5.0, 10.0), (50.0, 5.0, -10.0)], heading_rad=0.7)
    est = smoothed_estimate(tr, 1.0, rng, smooth=False)
    x_f, P_f = est.state[0], est.cov
    offline = track_alerts("v", smooth_estimates(t, x_f, P_f), "default", _STOPS)[1]
    assert [a.behaviour for a in offline] == ["stopped", "stopped"]
    assert offline[0].t_s < 10.0 and 50.0 < offline[1].t_s < 58.0
    cfg = LiveConfig.load("default", _STOPS, every_samples=3)
    live, got = LiveTrack("v"), []
    for k in range(t.size):
        live, new, _ = live_step(live, t[k], x_f[k], P_f[k], cfg)
        assert all(a.t_s <= t[k] - cfg.hold_samples * T for a in new)  # decided only once held back
        got += new
    live, new, _ = live_flush(live, cfg)
    got += new
    assert [a.behaviour for a in got] == ["stopped", "stopped"]
    np.testing.assert_allclose([a.t_s for a in got], [a.t_s for a in offline], atol=1.0)
    assert isinstance(live.alerts, AlertState) and live.t_s.size <= cfg.history
    with pytest.raises(ValueError, match="after the track's previous"):
        live_step(live, t[-1], x_f[-1], P_f[-1], cfg)


# ------------------------------------------------------------- live: bounded history, exact decisions


def _town_track(seed: int, stop_s: float = 200.0):
    """A 7.5 min drive: weaving, a junction turn, a long stop, circling twice, a U-turn, erratic speed;
    Kalman (not smoothed) estimates of it at 2 Hz: t (K,), x_f (K, 6), P_f (K, 6, 6)."""
    # (duration s, speed at its end m/s, yaw rate rad/s, lateral offset gained m)
    segs = [(20, 12, 0, 0), (4, 12, 0, 3.5), (3, 12, 0, -3.5), (4, 12, 0, 3.5), (15, 12, 0, 0),
            (4, 8, 0.39, 0), (10, 0, 0, 0), (stop_s, 0, 0, 0), (10, 10, 0, 0), (63, 10, 0.2, 0),
            (10, 6, 0, 0), (5.2, 6, 0.6, 0), (10, 12, 0, 0), (5, 6, 0, 0), (5, 12, 0, 0), (5, 6, 0, 0),
            (5, 12, 0, 0), (5, 6, 0, 0), (20, 12, 0, 0), (3, 12, 0, -3.5), (3, 12, 0, 3.5), (40, 12, 0, 0)]
    dt, psi, v = 0.05, 0.3, 12.0
    pos = [np.zeros(2)]
    for dur, v1, w, dl in segs:
        n, v0 = int(round(dur / dt)), v
        for i in range(1, n + 1):
            s = i / n
            v = v0 + (v1 - v0) * (10 * s**3 - 15 * s**4 + 6 * s**5)
            lat_rate = dl * (30 * s**2 - 60 * s**3 + 30 * s**4) / dur
            psi += w * dt
            u = np.array([np.cos(psi), np.sin(psi)])
            pos.append(pos[-1] + (v * u + lat_rate * np.array([-u[1], u[0]])) * dt)
    step = int(round(T / dt))
    p = np.array(pos)[::step]
    t = np.arange(p.shape[0]) * T
    vel = np.gradient(p, t, axis=0)
    acc = np.gradient(vel, t, axis=0)
    st = np.stack([p[:, 0], vel[:, 0], acc[:, 0], p[:, 1], vel[:, 1], acc[:, 1]], -1)[None]
    est = smoothed_estimate(Truth(t, st), 3.0, np.random.default_rng(seed), smooth=False)
    return t, est.state[0], est.cov


def _run_live(cfg, t, x_f, P_f):
    live, alerts, dec_t, dec_m, kept = LiveTrack("v"), [], [], [], 0
    for k in range(t.size):
        live, new, dec = live_step(live, t[k], x_f[k], P_f[k], cfg)
        assert all(a.t_s <= t[k] - cfg.hold_samples * T + 1e-9 for a in new)
        assert np.all(dec.t_s <= t[k] - cfg.hold_samples * T + 1e-9)
        alerts += new
        dec_t.append(dec.t_s)
        dec_m.append(dec.modes)
        kept = max(kept, live.t_s.size + live.raw_t_s.size)
    live, new, dec = live_flush(live, cfg)
    alerts += new
    dec_t.append(dec.t_s)
    dec_m.append(dec.modes)
    return alerts, np.concatenate(dec_t), np.concatenate(dec_m), kept


def _offline(cfg, t, x_f, P_f):
    """The whole track at once: fixed-lag smoothing at the live lag, recognise(), alerts."""
    sm = smooth_estimates(t, x_f, P_f, cfg.alpha, cfg.sigma_m, lag=cfg.smoother_lag_samples)
    rec = recognise_track(sm, cfg.profile, cfg.behaviours)
    alerts, _ = extract_alerts("v", sm.t_s, sm.xy, rec.raised, None, cfg.min_absence_s)
    return sm, rec, alerts


def _assert_same_alerts(live, offline):
    assert [(a.t_s, a.behaviour, a.level, a.x_m, a.y_m) for a in live] == \
        [(a.t_s, a.behaviour, a.level, a.x_m, a.y_m) for a in offline]
    for a, b in zip(live, offline, strict=True):
        assert a.evidence.keys() == b.evidence.keys()
        for key, v in a.evidence.items():  # window sums: cumulative sums from another start (chain.py)
            assert (v is None) == (b.evidence[key] is None)
            if v is not None:
                assert v == pytest.approx(b.evidence[key], abs=2e-3)


@pytest.mark.parametrize("profile", ["default", "paper"])
def test_live_chain_equals_offline_recognition_of_the_whole_track(profile):
    """A 7.5 min track (longer than the kept history): every sample decided once, in order; its mode,
    the behaviours and the alerts equal recognise() of the whole fixed-lag smoothed track."""
    t, x_f, P_f = _town_track(3)
    cfg = LiveConfig.load(profile, profile)
    assert cfg.history < t.size
    alerts, dec_t, dec_m, kept = _run_live(cfg, t, x_f, P_f)
    sm, rec, offline = _offline(cfg, t, x_f, P_f)
    np.testing.assert_array_equal(dec_t, sm.t_s)
    np.testing.assert_array_equal(dec_m, rec.modes)
    assert len({a.behaviour for a in offline}) >= 2  # the comparison has something to compare
    _assert_same_alerts(alerts, offline)
    assert kept <= cfg.history  # bounded, whatever the track's age


_STOP_RULES = parse_library("""
name = "stops-short-windows"
[features]
stop_speed_mps = 3.0  # the Kalman estimates' speed at a standstill is noise of ~1 m/s
[[rule]]
name = "long-stop"
level = "worrying"
window = 4
when = [{ feature = "stop_duration_s", min = 150 }]
[[rule]]
name = "stop-20-25"
level = "suspicious"
window = 2
when = [{ feature = "stop_duration_s", min = 20, max = 25 }, { count = ["0"], min = 1 }]
[[rule]]
name = "u-turn"
level = "suspicious"
window = 60
when = [{ feature = "turn_back_deg", min = 150 }]
""")


@pytest.mark.parametrize("profile", ["default", "paper"])
def test_live_chain_carries_a_stop_longer_than_its_history(profile):
    """stop_duration_s is not bounded by a rule's window: a 200 s stop, a history of ~1 min kept."""
    t, x_f, P_f = _town_track(4)
    cfg = LiveConfig.load(profile, _STOP_RULES)
    assert cfg.history * T < 150.0
    alerts, dec_t, dec_m, kept = _run_live(cfg, t, x_f, P_f)
    sm, rec, offline = _offline(cfg, t, x_f, P_f)
    assert {"long-stop", "stop-20-25"} <= {a.behaviour for a in offline}
    long_stop = next(a for a in offline if a.behaviour == "long-stop")
    assert long_stop.evidence["stop_duration_s"] >= 150.0 > cfg.history * T
    np.testing.assert_array_equal(dec_m, rec.modes)
    _assert_same_alerts(alerts, offline)
    assert kept <= cfg.history


def test_required_history_follows_the_profile_and_the_library():
    prof, lib = load_profile("default"), load_library("default")
    need = required_history_samples(prof, lib)
    longest = max(r.window for r in lib.rules)
    assert need == max(longest - 1, classifier_span_samples(prof)) + 1 + decision_lag_samples(prof)
    assert need >= longest + decision_lag_samples(prof)
    wide = replace(prof, lane_change=replace(prof.lane_change, window_samples=401))
    assert classifier_span_samples(wide) > classifier_span_samples(prof) + 300
    assert required_history_samples(wide, lib) > need  # the lateral window's span and its decision lag
    short = replace(lib, rules=lib.rules[:2])
    assert required_history_samples(prof, short) < longest < need  # the 6 min rules are gone
    paper = load_profile("paper")
    assert classifier_span_samples(paper) == paper.window.samples - 1
    assert required_history_samples(paper, short) == max(longest_of(short) - 1, paper.window.samples - 1) + 1
    assert LiveConfig(prof, lib, history_samples=10).keep_samples == LiveConfig(prof, lib).keep_samples
    assert LiveConfig(prof, lib, history_samples=need + 100).keep_samples == need + 100 - 1 - \
        decision_lag_samples(prof)
    with pytest.raises(ValueError, match="every_samples=0"):
        LiveConfig(prof, lib, every_samples=0)


def longest_of(library) -> int:
    return max(r.window for r in library.rules)


_ANY_FIVE = parse_library("""
name = "any-five"
[[rule]]
name = "five"
level = "suspicious"
window = 5
when = [{ approx = "44444", width = 5, max_distance = 5 }]
""")


@pytest.mark.parametrize("profile", ["default", "paper"])
def test_live_approximate_match_waits_for_a_full_width_as_offline(profile):
    """evaluate matches width-symbol windows only in a track of at least `width` samples: the live
    chain's first decisions (fewer samples than that so far) must not match shorter strings."""
    t, x_f, P_f = _town_track(5)
    t, x_f, P_f = t[:80], x_f[:80], P_f[:80]
    cfg = LiveConfig.load(profile, _ANY_FIVE, every_samples=1, smoother_lag_samples=0)
    alerts, _, dec_m, _ = _run_live(cfg, t, x_f, P_f)
    sm, rec, offline = _offline(cfg, t, x_f, P_f)
    assert [a.t_s for a in offline] == [t[4]]  # every window of 5 matches; the first ends at sample 4
    np.testing.assert_array_equal(dec_m, rec.modes)
    _assert_same_alerts(alerts, offline)
