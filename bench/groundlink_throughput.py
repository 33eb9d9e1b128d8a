"""The live ground-link chain's CPU cost per estimate, by track age and by the number of concurrent tracks.

Run from the repository root:  ``.venv/bin/python -m bench.groundlink_throughput [--tracks 20]``

What is timed: the live chain (fixed-lag smoothing, modes, behaviour rules and alert extraction of the
samples it decides; groundlink.chain, with the ground link's ``[recognition]`` defaults: every_samples
8, smoother lag 4) fed as groundlink.app feeds it: one estimate of every track per 0.5 s batch, the
tracks entering at staggered ticks (so that one in every_samples of them decides at each batch, as
tracks that start at different times do).

Data: ordinary town drives (sitl.traffic.scenarios.normal_drive: junction turns, stops at lights,
overtaking lane changes) observed at 2 Hz with a ``--sigma`` m position error and tracked by a Singer
Kalman filter (bench.table1.kalman_track, eq. 7-9): fused-like estimates with their covariances.

1. **By age** (``--tracks`` tracks; ages ``--ages-min``, 1, 5 and 10 minutes by default): every track is
   stepped through its first A minutes (not timed), then the next ``--measure-s`` seconds of all tracks
   are timed with ``time.process_time`` (CPU of this process), through groundlink.chain.live_steps (the
   batched path the ground link runs: all the batch's tracks at once). ms per estimate = CPU /
   estimates timed; tracks one core keeps up with at 2 Hz = ``1000 / (2 * ms)``.
2. **Concurrent tracks** (``--concurrent``, 100 and 1,000 by default, aged ``--concurrent-age-min`` = 6
   min, the longest rule window of the default library, so the steady state): from the same warmed-up
   track states, the next ``--concurrent-measure-s`` seconds timed three ways on the same estimates:
   ``before``, the per-track chain the batched one replaced (kept as the reference in
   tests/groundlink/test_batched_chain.py: one track at a time, as the ground link ran it); ``per_track``,
   groundlink.chain.live_step one track at a time; ``batched``, live_steps. ``speedup`` = before /
   batched (and per_track / batched); ``identical``: the three decided the same samples, modes and
   alerts.

Last line: one JSON object ``{"ms_per_estimate": m, "tracks_per_core_at_2hz": n, "by_age_min": {...},
"tracks": N, "concurrent": {"100": {...}, "1000": {...}}}``, m and n at the oldest age (a track's cost no
longer grows once it is older than the longest rule window, 6 min in the default library). Progress goes
to stderr.

Figures, with the command, machine and date of each run, and their history: docs/benchmarks.md
(bench.groundlink_throughput).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from bench.table1 import FIRST_STEP, kalman_track
from groundlink.chain import LiveConfig, LiveTrack, live_step, live_steps
from payload.maths.singer import DEFAULT_ALPHA, DEFAULT_SIGMA_M, singer_process_noise, singer_transition
from sitl.traffic.scenarios import normal_drive

T = 0.5
AGES_MIN = (1.0, 5.0, 10.0)
CONCURRENT = (100, 1000)
CHUNK = 100  # tracks generated at a time


def fused_tracks(n: int, duration_s: float, sigma_m: float, seed: int) -> tuple[np.ndarray, np.ndarray,
                                                                                   np.ndarray]:
    """n drives' Kalman estimates: t (K,), x_f (n, K, 6), P_f (n, K, 6, 6), from the first filtered step."""
    rng = np.random.default_rng(seed)
    truths = [normal_drive(int(s), duration_s=duration_s + FIRST_STEP * T) for s in rng.integers(0, 2**31, n)]
    K = min(tr.t_s.size for tr in truths)
    z = np.stack([tr.pos[:K] for tr in truths]) + rng.normal(0.0, sigma_m, size=(n, K, 2))
    R = np.broadcast_to(np.eye(2) * sigma_m**2, (n, K, 2, 2))
    tracks = kalman_track(z, R, singer_transition(T, DEFAULT_ALPHA),
                          singer_process_noise(T, DEFAULT_ALPHA, DEFAULT_SIGMA_M), T)
    return truths[0].t_s[FIRST_STEP:K], tracks.x[:, FIRST_STEP:], tracks.P[:, FIRST_STEP:]


def many_fused_tracks(n: int, duration_s: float, sigma_m: float, seed: int):
    """:func:`fused_tracks` of n drives, made CHUNK at a time (memory), cut to one length."""
    parts = [fused_tracks(min(CHUNK, n - i), duration_s, sigma_m, seed + i) for i in range(0, n, CHUNK)]
    K = min(p[0].size for p in parts)
    x_f = np.concatenate([p[1][:, :K] for p in parts])
    return parts[0][0][:K], x_f, np.concatenate([p[2][:, :K] for p in parts])


def warm(n: int, t: np.ndarray, x_f: np.ndarray, P_f: np.ndarray, ticks: int, config: LiveConfig) -> list:
    """The tracks' states after ``ticks`` batches, track i entering at tick i mod every_samples (staggered
    decisions); batched (live_steps), not timed. Track i's estimate at tick k is its sample k."""
    live = [LiveTrack(str(i)) for i in range(n)]
    phase = np.arange(n) % config.every_samples
    for k in range(ticks):
        act = np.flatnonzero(phase <= k)
        out, errors = live_steps([live[i] for i in act], t[k], x_f[act, k], P_f[act, k], config)
        if errors:
            raise RuntimeError(f"warm-up refused estimates: {errors}")
        for i, o in zip(act.tolist(), out, strict=True):
            live[i] = o[0]
    return live


def run_batched(live: list, t, x_f, P_f, k0: int, config: LiveConfig) -> tuple[float, list, list]:
    """CPU s of ticks k0.. through live_steps; the states after; per tick, per track (alerts, decided)."""
    got = []
    c0 = time.process_time()
    for k in range(k0, t.size):
        out, _ = live_steps(live, t[k], x_f[:, k], P_f[:, k], config)
        live = [o[0] for o in out]
        got.append([(o[1], o[2]) for o in out])
    return time.process_time() - c0, live, got


def run_one_at_a_time(step, live: list, t, x_f, P_f, k0: int, config: LiveConfig) -> tuple[float, list, list]:
    """As :func:`run_batched`, one track at a time through ``step`` (live_step or the reference)."""
    live = list(live)
    got = []
    c0 = time.process_time()
    for k in range(k0, t.size):
        row = []
        for i in range(len(live)):
            live[i], alerts, decided = step(live[i], t[k], x_f[i, k], P_f[i, k], config)
            row.append((alerts, decided))
        got.append(row)
    return time.process_time() - c0, live, got


def _same(a: list, b: list) -> bool:
    """The same decided samples, modes and alerts (time, behaviour, level) at every tick and track."""
    for ra, rb in zip(a, b, strict=True):
        for (al_a, d_a), (al_b, d_b) in zip(ra, rb, strict=True):
            if not (np.array_equal(d_a.t_s, d_b.t_s) and np.array_equal(d_a.modes, d_b.modes)):
                return False
            if [(x.t_s, x.behaviour, x.level) for x in al_a] != [(x.t_s, x.behaviour, x.level) for x in al_b]:
                return False
    return True


def measure(age_s: float, n: int, measure_s: float, sigma_m: float, config: LiveConfig, seed: int) -> dict:
    """CPU ms per estimate of n tracks aged ``age_s`` (batched), over the next ``measure_s`` of estimates."""
    t, x_f, P_f = many_fused_tracks(n, age_s + measure_s + T * config.every_samples, sigma_m, seed)
    k0 = int(round(age_s / T)) + config.every_samples
    live = warm(n, t, x_f, P_f, k0, config)
    cpu, live, _ = run_batched(live, t, x_f, P_f, k0, config)
    timed = n * (t.size - k0)
    ms = 1000.0 * cpu / max(timed, 1)
    kept = max(tr.t_s.size + tr.raw_t_s.size for tr in live)
    return {"ms_per_estimate": round(ms, 4), "estimates": timed, "kept_samples": kept,
            "tracks_per_core_at_2hz": int(1000.0 / (2.0 * ms)) if ms > 0 else None}


def _reference_step():
    """The per-track chain before batching (tests/groundlink/test_batched_chain.py), or None."""
    try:
        from tests.groundlink.test_batched_chain import ref_live_step
    except ImportError as exc:  # a tree without tests (or without pytest): no "before"
        print(f"no reference per-track chain ({exc}): 'before' left out", file=sys.stderr)
        return None
    return ref_live_step


def concurrent(n: int, age_s: float, measure_s: float, sigma_m: float, config: LiveConfig, seed: int) -> dict:
    """Before (the per-track reference), per track (live_step) and batched (live_steps) on the same
    estimates of n concurrent tracks aged ``age_s``: ms per estimate and ratios."""
    t, x_f, P_f = many_fused_tracks(n, age_s + measure_s + T * config.every_samples, sigma_m, seed)
    k0 = int(round(age_s / T)) + config.every_samples
    print(f"  {n} tracks: warming up {age_s / 60:g} min ...", file=sys.stderr, flush=True)
    start = warm(n, t, x_f, P_f, k0, config)
    timed = n * (t.size - k0)
    ms = {}
    print(f"  {n} tracks: batched ...", file=sys.stderr, flush=True)
    cpu, _, got_b = run_batched(start, t, x_f, P_f, k0, config)
    ms["batched"] = 1000.0 * cpu / timed
    print(f"  {n} tracks: per track ...", file=sys.stderr, flush=True)
    cpu, _, got_p = run_one_at_a_time(live_step, start, t, x_f, P_f, k0, config)
    ms["per_track"] = 1000.0 * cpu / timed
    identical = _same(got_b, got_p)
    ref = _reference_step()
    if ref is not None:
        print(f"  {n} tracks: before (reference) ...", file=sys.stderr, flush=True)
        cpu, _, got_r = run_one_at_a_time(ref, start, t, x_f, P_f, k0, config)
        ms["before"] = 1000.0 * cpu / timed
        identical = identical and _same(got_b, got_r)
    alerts = sum(len(a) for row in got_b for a, _ in row)
    out = {f"{k}_ms_per_estimate": round(v, 4) for k, v in ms.items()}
    out.update({"estimates": timed, "alerts": alerts, "identical": identical,
                "tracks_per_core_at_2hz": int(1000.0 / (2.0 * ms["batched"])),
                "speedup_vs_per_track": round(ms["per_track"] / ms["batched"], 2)})
    if "before" in ms:
        out["speedup_vs_before"] = round(ms["before"] / ms["batched"], 2)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.groundlink_throughput",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--tracks", type=int, default=20, help="tracks per age (default 20)")
    ap.add_argument("--ages-min", type=float, nargs="+", default=list(AGES_MIN), help="track ages, minutes")
    ap.add_argument("--measure-s", type=float, default=60.0, help="seconds of estimates timed per age")
    ap.add_argument("--concurrent", type=int, nargs="*", default=list(CONCURRENT),
                    help="numbers of concurrent tracks timed before / per track / batched (none: skip)")
    ap.add_argument("--concurrent-age-min", type=float, default=6.0, help="their age, minutes")
    ap.add_argument("--concurrent-measure-s", type=float, default=30.0,
                    help="seconds of their estimates timed")
    ap.add_argument("--sigma", type=float, default=4.0, help="position error of the estimates, m")
    ap.add_argument("--profile", default="default")
    ap.add_argument("--behaviours", default="default")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    for name, v, ok in (("--tracks", a.tracks, a.tracks >= 1), ("--measure-s", a.measure_s, a.measure_s >= T),
                        ("--sigma", a.sigma, a.sigma > 0), ("--ages-min", a.ages_min, min(a.ages_min) >= 0),
                        ("--concurrent", a.concurrent, all(n >= 1 for n in a.concurrent)),
                        ("--concurrent-age-min", a.concurrent_age_min, a.concurrent_age_min >= 0),
                        ("--concurrent-measure-s", a.concurrent_measure_s, a.concurrent_measure_s >= T)):
        if not ok:
            ap.error(f"{name}={v!r}: out of range")
    config = LiveConfig.load(a.profile, a.behaviours)
    rows = {}
    for age in sorted(a.ages_min):
        print(f"age {age:g} min, {a.tracks} tracks ...", file=sys.stderr, flush=True)
        rows[f"{age:g}"] = measure(60.0 * age, a.tracks, a.measure_s, a.sigma, config, a.seed)
    conc = {}
    for n in a.concurrent:
        print(f"{n} concurrent tracks ...", file=sys.stderr, flush=True)
        conc[str(n)] = concurrent(n, 60.0 * a.concurrent_age_min, a.concurrent_measure_s, a.sigma, config,
                                  a.seed)
    print(f"live chain, batched as the ground link runs it ({a.profile} profile, {a.behaviours} behaviours; "
          f"every_samples {config.every_samples}, smoother lag {config.smoother_lag_samples}; "
          f"kept history <= {config.history} samples), {a.tracks} tracks")
    print(f"{'age min':>8} {'ms/estimate':>12} {'tracks/core @2Hz':>17} {'estimates':>10} {'kept':>6}")
    for age, r in rows.items():
        print(f"{age:>8} {r['ms_per_estimate']:>12.3f} {r['tracks_per_core_at_2hz']!s:>17} "
              f"{r['estimates']:>10} {r['kept_samples']:>6}")
    if conc:
        print(f"\nconcurrent tracks aged {a.concurrent_age_min:g} min, ms per estimate (CPU):")
        print(f"{'tracks':>7} {'before':>8} {'per track':>10} {'batched':>8} {'x before':>9} "
              f"{'x per track':>12} {'tracks/core':>12} {'identical':>10}")
        for n, r in conc.items():
            before = r.get("before_ms_per_estimate")
            print(f"{n:>7} {before if before is not None else '-':>8} {r['per_track_ms_per_estimate']:>10} "
                  f"{r['batched_ms_per_estimate']:>8} {r.get('speedup_vs_before', '-')!s:>9} "
                  f"{r['speedup_vs_per_track']:>12} {r['tracks_per_core_at_2hz']:>12} {r['identical']!s:>10}")
    oldest = rows[f"{max(a.ages_min):g}"]
    print(json.dumps({"ms_per_estimate": oldest["ms_per_estimate"],
                      "tracks_per_core_at_2hz": oldest["tracks_per_core_at_2hz"],
                      "by_age_min": rows, "tracks": a.tracks, "path": "batched",
                      "concurrent_age_min": a.concurrent_age_min, "concurrent": conc}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
