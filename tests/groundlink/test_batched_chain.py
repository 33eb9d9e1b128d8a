"""The batched live chain (groundlink.chain.live_steps / live_flushes, what the ground link runs) against
the per-track live chain it replaced, kept here as the reference (ref_live_step / ref_live_flush: the
chain as it was before batching, one track at a time, verbatim but for the names): on a seeded feed of
many tracks entering and leaving at different times, the same decided samples, modes, alerts and kept
state, for both profiles."""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import numpy as np
import pytest

from groundlink.behaviours import Kinematics, Library, Raised, evaluate, parse_library, rule_masks
from groundlink.chain import (
    Alert,
    Decided,
    LiveConfig,
    LiveTrack,
    _transitions,
    classifier_span_samples,
    extract_alerts,
    live_flush,
    live_flushes,
    live_step,
    live_steps,
)
from groundlink.maths.matching import collapse_runs, count, mode_string
from groundlink.maths.modes import classify, decision_lag_samples
from groundlink.maths.smoothing import fixed_lag_smooth
from tests.groundlink.test_chain import _town_track

T = 0.5

# ------------------------------------------------------------------------------ the reference (per track)

def ref_live_step(
    track: LiveTrack, t_s: float, x_f: np.ndarray, P_f: np.ndarray, config: LiveConfig
) -> tuple[LiveTrack, list[Alert], Decided]:
    """Add one fused estimate (``x_f`` (6,), ``P_f`` (6, 6)) of a track; every ``config.every_samples``
    estimates, decide the samples that can be (section comment above): their alerts and their modes.
    State in, state out."""
    x_new = np.asarray(x_f, dtype=float).reshape(1, 6)
    P_new = np.asarray(P_f, dtype=float).reshape(1, 6, 6)
    newest = track.newest_t_s
    if not math.isfinite(float(t_s)):
        raise ValueError(f"t_s={t_s!r}: must be finite (s)")
    if newest is not None and not float(t_s) > newest:
        raise ValueError(f"t_s={float(t_s)!r}: must be after the track's previous estimate at {newest!r}")
    if not (np.isfinite(x_new).all() and np.isfinite(P_new).all()):
        raise ValueError(f"x_f, P_f at t_s={float(t_s)!r}: must be finite")
    tr = replace(track, raw_t_s=np.append(track.raw_t_s, float(t_s)),
                 raw_x_f=np.concatenate([track.raw_x_f, x_new]),
                 raw_cov=np.concatenate([track.raw_cov, P_new]), pending=track.pending + 1)
    if tr.pending < config.every_samples:
        return tr, [], Decided()
    return _live_run(tr, config, final=False)


def ref_live_flush(track: LiveTrack, config: LiveConfig) -> tuple[LiveTrack, list[Alert], Decided]:
    """At the end of a track (deleted, or the end of a record): decide every sample left."""
    if track.raw_t_s.size == 0 and track.modes.size == track.t_s.size:
        return track, [], Decided()
    return _live_run(track, config, final=True)


def _uses_stop_duration(rule) -> bool:
    return any(c.kind == "feature" and c.feature == "stop_duration_s" for c in rule.when)


def _smooth_final(tr: LiveTrack, config: LiveConfig, final: bool) -> LiveTrack:
    """Move the raw estimates whose fixed-lag estimate is final into the kept smoothed samples."""
    S = config.smoother_lag_samples
    r = tr.raw_t_s.size
    n = r if final else max(r - S, 0)
    if n == 0:
        return tr
    F, Q = _transitions(tr.raw_t_s, config.alpha, config.sigma_m)
    xs, Ps = fixed_lag_smooth(tr.raw_x_f, tr.raw_cov, F, Q, S)  # = smooth_estimates(..., lag=S)
    t_new, x_new = tr.raw_t_s[:n], xs[:n]
    speed = np.hypot(x_new[:, 1], x_new[:, 4])  # groundlink.behaviours.features: stop_duration_s
    stopped = speed < config.behaviours.features.stop_speed_mps
    stop_new = np.zeros(n)
    if tr.t_s.size:
        prev_t, prev_stop = float(tr.t_s[-1]), float(tr.stop_s[-1])
        prev_stopped = bool(np.hypot(tr.x[-1, 1], tr.x[-1, 4]) < config.behaviours.features.stop_speed_mps)
    else:
        prev_t, prev_stop, prev_stopped = math.nan, 0.0, False
    for j in range(n):
        tj = float(t_new[j])
        stop_new[j] = prev_stop + (tj - prev_t) if (stopped[j] and prev_stopped) else 0.0
        prev_t, prev_stop, prev_stopped = tj, stop_new[j], bool(stopped[j])
    return replace(tr, raw_t_s=tr.raw_t_s[n:], raw_x_f=tr.raw_x_f[n:], raw_cov=tr.raw_cov[n:],
                   t_s=np.concatenate([tr.t_s, t_new]), x=np.concatenate([tr.x, x_new]),
                   P=np.concatenate([tr.P, Ps[:n]]), stop_s=np.concatenate([tr.stop_s, stop_new]))


_POINTWISE = ("closest_return_m",)  # features costing (K, window) in features.compute: taken where decided


def _pointwise(cond) -> bool:
    """Conditions computed at the decided samples only (evaluate computes them at every sample of the
    window: (K, window) work, or a Python loop over K): closest_return_m, collapsed counts."""
    return (cond.kind == "feature" and cond.feature in _POINTWISE) or (cond.kind == "count" and cond.collapse)


def _closest_return_at(xy: np.ndarray, idx: np.ndarray, window: int, return_path_m: float) -> np.ndarray:
    """groundlink.behaviours.features' ``closest_return_m`` (the same definition and arithmetic) at the
    samples ``idx`` (n,) of ``xy`` (K, 2) only: (n,)."""
    step = np.concatenate([[0.0], np.hypot(*np.diff(xy, axis=0).T)])
    path = np.cumsum(step)
    kk = np.asarray(idx)
    j = kk[:, None] - np.arange(window)[None, :]
    valid = j >= 0
    jc = np.where(valid, j, 0)
    far = valid & (path[kk][:, None] - path[jc] >= return_path_m)
    d = np.hypot(xy[jc, 0] - xy[kk, 0][:, None], xy[jc, 1] - xy[kk, 1][:, None])
    return np.where(far, d, np.inf).min(axis=1)


def _evidence(v) -> float | int | None:
    """An evidence value as groundlink.behaviours.evaluate writes it (None, int, or 3 decimals)."""
    f = float(v)
    if not np.isfinite(f):
        return None
    return int(f) if f.is_integer() else round(f, 3)


def _rule_at(lib: Library, rule, modes: np.ndarray, kin: Kinematics, idx: np.ndarray) -> list[list[Raised]]:
    """groundlink.behaviours.evaluate of one rule at the samples ``idx`` (n,) of a window (K,)."""
    if not any(_pointwise(c) for c in rule.when):
        raised = evaluate(replace(lib, rules=(rule,)), modes, kin)
        return [raised[i] for i in idx]
    text = mode_string(modes)
    holds = np.ones(idx.size, dtype=bool)
    values: dict[str, np.ndarray] = {}
    for cond in rule.when:
        if _pointwise(cond):
            if cond.kind == "count":  # evaluate: count in the run-collapsed window string
                W, pats = rule.window, list(cond.patterns)
                v = np.array([float(count(collapse_runs(text[max(0, k - W + 1) : k + 1]), pats))
                              for k in idx.tolist()])
            else:
                xy = np.asarray(kin.xy, float)
                v = _closest_return_at(xy, idx, rule.window, lib.features.return_path_m)
            ok = np.ones(idx.size, dtype=bool)
            if cond.min is not None:
                ok &= v >= cond.min
            if cond.max is not None:
                ok &= v <= cond.max
        else:
            ok_all, vals = rule_masks(lib, replace(rule, when=(cond,)), text, kin)
            ok, v = ok_all[idx], next(iter(vals.values()))[idx]
        holds &= ok
        label = cond.label
        while label in values:
            label += "'"
        values[label] = v
    return [[Raised(rule.name, rule.level, {lb: _evidence(v[i]) for lb, v in values.items()})]
            if holds[i] else [] for i in range(idx.size)]


def _rule_raised(
    tr: LiveTrack, modes: np.ndarray, d: int, last: int, config: LiveConfig, final: bool
) -> list[list[Raised]]:
    """The behaviours raised at kept samples d .. last, each rule over its own window only."""
    lib = config.behaviours
    n = last - d + 1
    out: list[list[Raised]] = [[] for _ in range(n)]
    seen = tr.first_index + tr.t_s.size + tr.raw_t_s.size  # samples of the track so far
    for rule in lib.rules:
        s0 = max(0, d - rule.window + 1)
        t, x, m = tr.t_s[s0 : last + 1], tr.x[s0 : last + 1], modes[s0 : last + 1]
        xy, vel = x[:, [0, 3]], x[:, [1, 4]]
        if tr.first_index + s0 > 0 and _uses_stop_duration(rule):
            # one virtual sample before the window carries the stop duration of its first sample
            c = float(tr.stop_s[s0])
            moving = lib.features.stop_speed_mps + 1.0
            t = np.concatenate([[t[0] - c if c > 0 else t[0] - 1.0], t])
            xy = np.concatenate([xy[:1], xy])
            vel = np.concatenate([[[0.0, 0.0] if c > 0 else [moving, 0.0]], vel])
            m = np.concatenate([[-1], m]).astype(np.int8)
        size = t.size
        width = max((c.width for c in rule.when if c.kind == "approx" and not c.collapse), default=0)
        if size < width and (seen >= width or not final):
            # evaluate matches windows only once a track has `width` samples (any later sample holds
            # them); virtual samples after the last decided one (trailing windows: unused) stand for them
            pad = width - size
            t = np.concatenate([t, t[-1] + np.arange(1, pad + 1)])
            xy = np.concatenate([xy, np.repeat(xy[-1:], pad, axis=0)])
            vel = np.concatenate([vel, np.repeat(vel[-1:], pad, axis=0)])
            m = np.concatenate([m, np.full(pad, -1)]).astype(np.int8)
        raised = _rule_at(lib, rule, m, Kinematics(t, xy, vel), np.arange(size - n, size))
        for i, per in enumerate(raised):
            out[i].extend(per)
    return out


def _live_run(tr: LiveTrack, config: LiveConfig, final: bool) -> tuple[LiveTrack, list[Alert], Decided]:
    tr = _smooth_final(tr, config, final)
    prof = config.profile
    m, d = tr.t_s.size, tr.modes.size
    last = m - 1 if final else m - 1 - decision_lag_samples(prof)
    if last < d:
        return replace(tr, pending=0), [], Decided()
    a = max(0, d - classifier_span_samples(prof))
    p0 = m - tr.P.shape[0]  # kept index of the first covariance held
    if a < p0:
        raise AssertionError(f"live track {tr.track_id}: covariances from {p0} kept, {a} needed")
    x = tr.x[a:]
    new_modes = classify(tr.t_s[a:], x[:, [0, 3]], prof, x, tr.P[a - p0 :])[d - a : last - a + 1]
    modes = np.concatenate([tr.modes, new_modes.astype(np.int8)])
    raised = _rule_raised(tr, modes, d, last, config, final)
    sl = slice(d, last + 1)
    alerts, st = extract_alerts(tr.track_id, tr.t_s[sl], tr.x[sl][:, [0, 3]], raised, tr.alerts,
                                config.min_absence_s)
    decided = Decided(tr.t_s[sl].copy(), new_modes.astype(np.int8))
    # keep what the next samples need: modes and kinematics over the longest rule window, the
    # classifier's span of covariances (at least one sample, for the stop duration)
    d_new = last + 1
    cut = min(max(0, d_new - config.keep_samples), m - 1)
    p_cut = max(p0, min(max(0, d_new - classifier_span_samples(prof)), m - 1))
    tr = replace(tr, t_s=tr.t_s[cut:], x=tr.x[cut:], stop_s=tr.stop_s[cut:], modes=modes[cut:],
                 P=tr.P[p_cut - p0 :], first_index=tr.first_index + cut, decided_t_s=float(tr.t_s[last]),
                 pending=0, alerts=st)
    return tr, alerts, decided


# ------------------------------------------------------------------------------------- the comparison

BAD = (1, 100)  # (track, sample): a non-finite estimate, refused by both paths; the track goes on


def _feed(seed: int):
    """Seven tracks over one tick clock (2 Hz, each tick's time jittered by -20, 0 or +20 ms, the same for
    every track in it): five 6-8 min town drives (weaving, a turn, a long stop, circling, a U-turn, erratic
    speed: tests.groundlink.test_chain) entering at seeded ticks and leaving after seeded lengths, one of
    40 samples and one of 3. Returns the tick times (k,) and per track (first tick, x_f (n, 6),
    P_f (n, 6, 6))."""
    rng = np.random.default_rng(seed)
    tracks = []
    for s in (3, 4, 5, 6, 7):
        _, x, P = _town_track(s, stop_s=float(rng.uniform(60.0, 200.0)))
        n = int(rng.integers(x.shape[0] - 200, x.shape[0] + 1))
        tracks.append((int(rng.integers(0, 80)), x[:n], P[:n]))
    _, x, P = _town_track(8, stop_s=10.0)
    tracks.append((int(rng.integers(0, 200)), x[:40], P[:40]))
    tracks.append((int(rng.integers(0, 200)), x[:3], P[:3]))
    ticks = max(first + x.shape[0] for first, x, _ in tracks)
    t = 1000.0 + T * np.arange(ticks) + rng.choice([-0.02, 0.0, 0.02], size=ticks)
    return t, tracks


def _run(t, tracks, cfg, how: str):
    """Feed the tracks tick by tick: ``batched`` (live_steps / live_flushes over the tick's tracks, as the
    ground link), ``single`` (live_step / live_flush one track at a time) or ``reference``. Per track:
    alerts, decided times, decided modes, the final LiveTrack; and the refused (track, sample)."""
    n = len(tracks)
    live = [LiveTrack(str(i)) for i in range(n)]
    alerts: list[list[Alert]] = [[] for _ in range(n)]
    dec_t: list[list[np.ndarray]] = [[] for _ in range(n)]
    dec_m: list[list[np.ndarray]] = [[] for _ in range(n)]
    refused = []
    step = {"single": live_step, "reference": ref_live_step}.get(how)
    flush = {"single": live_flush, "reference": ref_live_flush}.get(how)

    def took(i, res):
        live[i], new, dec = res
        alerts[i] += new
        dec_t[i].append(dec.t_s)
        dec_m[i].append(dec.modes)

    for k in range(t.size):
        ids = [i for i, (first, x, _) in enumerate(tracks) if first <= k < first + x.shape[0]]
        if not ids:
            continue
        x = np.stack([tracks[i][1][k - tracks[i][0]] for i in ids])
        P = np.stack([tracks[i][2][k - tracks[i][0]] for i in ids])
        for b, i in enumerate(ids):
            if (i, k - tracks[i][0]) == BAD:
                x[b, 0] = np.nan
        if how == "batched":
            results, errors = live_steps([live[i] for i in ids], t[k], x, P, cfg)
            refused += [(ids[b], k - tracks[ids[b]][0]) for b in errors]
            for b, i in enumerate(ids):
                took(i, results[b])
        else:
            for b, i in enumerate(ids):
                try:
                    took(i, step(live[i], t[k], x[b], P[b], cfg))
                except ValueError:
                    refused.append((i, k - tracks[i][0]))
        ending = [i for i in ids if k == tracks[i][0] + tracks[i][1].shape[0] - 1]
        if how == "batched":
            results, errors = live_flushes([live[i] for i in ending], cfg)
            assert not errors
            for b, i in enumerate(ending):
                took(i, results[b])
        else:
            for i in ending:
                took(i, flush(live[i], cfg))
    return alerts, [np.concatenate(d) for d in dec_t], [np.concatenate(d) for d in dec_m], live, refused


def _same_alerts(got, want):
    assert [(a.track_id, a.t_s, a.behaviour, a.level, a.x_m, a.y_m) for a in got] == \
        [(a.track_id, a.t_s, a.behaviour, a.level, a.x_m, a.y_m) for a in want]
    for a, b in zip(got, want, strict=True):
        assert a.evidence.keys() == b.evidence.keys()
        for key, v in a.evidence.items():  # window sums: cumulative sums over other tracks' samples too
            assert (v is None) == (b.evidence[key] is None)
            if v is not None:
                assert v == pytest.approx(b.evidence[key], abs=1.5e-3)


# every kind of condition, often true on the feed (the libraries' own rules seldom hold on ordinary driving)
_MIXED = parse_library("""
name = "mixed"
[features]
stop_speed_mps = 3.0  # the Kalman estimates' speed at a standstill is noise of ~1 m/s
[[rule]]
name = "stopped-20s"
level = "suspicious"
window = 4
when = [{ feature = "stop_duration_s", min = 20 }, { count = ["0"], min = 1 }]
[[rule]]
name = "speed-swings"
level = "suspicious"
window = 40
when = [
  { count = ["45", "54", "35", "53"], collapse = true, min = 2 },
  { feature = "speed_std_mps", min = 0.5 },
]
[[rule]]
name = "left-twice"
level = "worrying"
window = 120
when = [
  { runs = "1", min = 2 },
  { feature = "path_length_m", min = 100 },
  { feature = "stopped_s", max = 60 },
]
[[rule]]
name = "steady"
level = "suspicious"
window = 12
when = [{ approx = "44444", width = 5, max_distance = 1 }, { feature = "net_displacement_m", min = 30 }]
[[rule]]
name = "turned"
level = "suspicious"
window = 40
when = [
  { approx = "414", width = 3, max_distance = 1, collapse = true },
  { feature = "heading_change_deg", min = 60 },
]
""")
_CASES = {"default": ("default", "default"), "paper": ("paper", "paper"), "mixed": ("default", _MIXED)}


@functools.cache
def _runs(case: str):
    t, tracks = _feed(11)
    cfg = LiveConfig.load(*_CASES[case])
    return t, tracks, cfg, {how: _run(t, tracks, cfg, how) for how in ("reference", "batched", "single")}


@pytest.mark.parametrize("case", list(_CASES))
@pytest.mark.parametrize("how", ["batched", "single"])
def test_batched_chain_equals_the_per_track_reference_on_a_multi_track_feed(case, how):
    t, tracks, cfg, runs = _runs(case)
    ref_alerts, ref_t, ref_m, ref_live, ref_refused = runs["reference"]
    alerts, dec_t, dec_m, live, refused = runs[how]
    assert refused == ref_refused == [BAD]
    raised = {a.behaviour for a in sum(ref_alerts, [])}
    assert len(raised) >= (5 if case == "mixed" else 2)  # the comparison has alerts to compare
    for i, (_, x, _) in enumerate(tracks):
        n_ok = x.shape[0] - (i == BAD[0])
        assert ref_t[i].size == n_ok  # every sample decided once (the reference itself)
        np.testing.assert_array_equal(dec_t[i], ref_t[i])
        np.testing.assert_array_equal(dec_m[i], ref_m[i])
        _same_alerts(alerts[i], ref_alerts[i])
        a, b = live[i], ref_live[i]
        assert (a.first_index, a.decided_t_s, a.pending) == (b.first_index, b.decided_t_s, b.pending)
        assert a.alerts == b.alerts
        np.testing.assert_array_equal(a.t_s, b.t_s)
        np.testing.assert_array_equal(a.modes, b.modes)
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.stop_s, b.stop_s, rtol=0, atol=1e-9)


def test_live_steps_refuse_only_the_bad_estimates_of_a_batch():
    cfg = LiveConfig.load("default", "default")
    _, x, P = _town_track(3)
    tracks = [LiveTrack("a"), LiveTrack("b"), LiveTrack("c")]
    out, errors = live_steps(tracks, 10.0, x[:3], P[:3], cfg)
    assert errors == {} and [o[0].raw_t_s.tolist() for o in out] == [[10.0]] * 3
    tracks = [o[0] for o in out]
    bad_x, bad_P = x[1:4].copy(), P[1:4].copy()
    bad_P[2, 1, 1] = np.inf
    out, errors = live_steps(tracks, [10.5, 10.0, 10.5], bad_x, bad_P, cfg)
    assert sorted(errors) == [1, 2]
    assert "after the track's previous estimate" in str(errors[1]) and "must be finite" in str(errors[2])
    assert out[1][0] is tracks[1] and out[2][0] is tracks[2]  # refused: the track as it was
    assert out[0][0].raw_t_s.tolist() == [10.0, 10.5]
    with pytest.raises(ValueError, match="must be finite"):
        live_step(tracks[0], math.nan, x[0], P[0], cfg)
