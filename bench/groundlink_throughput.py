"""The live ground-link chain's CPU cost per estimate per track, by track age.

Run from the repository root:  ``.venv/bin/python -m bench.groundlink_throughput [--tracks 20]``

What is timed: groundlink.chain.live_step (fixed-lag smoothing, modes, behaviour rules and alert
extraction of the samples it decides; the path the ground link runs per fused estimate, with its
``[recognition]`` defaults: every_samples 4, smoother lag 4), as groundlink.app calls it: one estimate
of every track per 0.5 s batch, the tracks interleaved.

Data: ``--tracks`` ordinary town drives (sitl.traffic.scenarios.normal_drive: junction turns, stops at
lights, overtaking lane changes) per age, observed at 2 Hz with a ``--sigma`` m position error and
tracked by a Singer Kalman filter (bench.table1.kalman_track, eq. 7-9): fused-like estimates with
their covariances. For each age A (1, 5 and 10 minutes by default) every track is first stepped
through its first A minutes (not timed), then the next ``--measure-s`` seconds of all tracks are
timed with ``time.process_time`` (CPU of this process). ms per estimate = CPU / estimates timed.

Figures: ms per estimate at each age, and the tracks one core keeps up with at 2 Hz,
``1000 / (2 * ms)``. Last line: one JSON object ``{"ms_per_estimate": m, "tracks_per_core_at_2hz": n,
"by_age_min": {...}, "tracks": N}``, m and n at the oldest age (the steady state: a track's cost no
longer grows once it is older than the longest rule window, 6 min in the default library).
Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from bench.table1 import FIRST_STEP, kalman_track
from groundlink.chain import LiveConfig, LiveTrack, live_step
from payload.maths.singer import DEFAULT_ALPHA, DEFAULT_SIGMA_M, singer_process_noise, singer_transition
from sitl.traffic.scenarios import normal_drive

T = 0.5
AGES_MIN = (1.0, 5.0, 10.0)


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


def measure(age_s: float, n: int, measure_s: float, sigma_m: float, config: LiveConfig, seed: int) -> dict:
    """CPU ms per estimate of n tracks aged ``age_s``, over the next ``measure_s`` of estimates."""
    t, x_f, P_f = fused_tracks(n, age_s + measure_s, sigma_m, seed)
    warm = int(round(age_s / T))
    live = [LiveTrack(str(i)) for i in range(n)]
    for k in range(warm):
        for i in range(n):
            live[i], _, _ = live_step(live[i], t[k], x_f[i, k], P_f[i, k], config)
    c0 = time.process_time()
    timed = 0
    for k in range(warm, t.size):
        for i in range(n):
            live[i], _, _ = live_step(live[i], t[k], x_f[i, k], P_f[i, k], config)
            timed += 1
    cpu = time.process_time() - c0
    ms = 1000.0 * cpu / max(timed, 1)
    kept = max(tr.t_s.size + tr.raw_t_s.size for tr in live)
    return {"ms_per_estimate": round(ms, 4), "estimates": timed, "kept_samples": kept,
            "tracks_per_core_at_2hz": int(1000.0 / (2.0 * ms)) if ms > 0 else None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.groundlink_throughput",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--tracks", type=int, default=20, help="tracks per age (default 20)")
    ap.add_argument("--ages-min", type=float, nargs="+", default=list(AGES_MIN), help="track ages, minutes")
    ap.add_argument("--measure-s", type=float, default=60.0, help="seconds of estimates timed per age")
    ap.add_argument("--sigma", type=float, default=4.0, help="position error of the estimates, m")
    ap.add_argument("--profile", default="default")
    ap.add_argument("--behaviours", default="default")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    for name, v, ok in (("--tracks", a.tracks, a.tracks >= 1), ("--measure-s", a.measure_s, a.measure_s >= T),
                        ("--sigma", a.sigma, a.sigma > 0), ("--ages-min", a.ages_min, min(a.ages_min) >= 0)):
        if not ok:
            ap.error(f"{name}={v!r}: out of range")
    config = LiveConfig.load(a.profile, a.behaviours)
    rows = {}
    for age in sorted(a.ages_min):
        print(f"age {age:g} min, {a.tracks} tracks ...", file=sys.stderr, flush=True)
        rows[f"{age:g}"] = measure(60.0 * age, a.tracks, a.measure_s, a.sigma, config, a.seed)
    print(f"live chain ({a.profile} profile, {a.behaviours} behaviours; "
          f"every_samples {config.every_samples}, smoother lag {config.smoother_lag_samples}; "
          f"kept history <= {config.history} samples), "
          f"{a.tracks} tracks")
    print(f"{'age min':>8} {'ms/estimate':>12} {'tracks/core @2Hz':>17} {'estimates':>10} {'kept':>6}")
    for age, r in rows.items():
        print(f"{age:>8} {r['ms_per_estimate']:>12.3f} {r['tracks_per_core_at_2hz']!s:>17} "
              f"{r['estimates']:>10} {r['kept_samples']:>6}")
    oldest = rows[f"{max(a.ages_min):g}"]
    print(json.dumps({"ms_per_estimate": oldest["ms_per_estimate"],
                      "tracks_per_core_at_2hz": oldest["tracks_per_core_at_2hz"],
                      "by_age_min": rows, "tracks": a.tracks}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
