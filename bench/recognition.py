"""Behaviour recognition measured: weaving detection and false alarms on normal traffic, paper vs default.

    python -m bench.recognition [--runs 50] [--hours 12] [--within 15] [--jobs 2]

Every run goes through the full chain at the paper's noise (ERRATA point 12): the vehicle's truth
(sitl.traffic.scenarios), two UAVs on the paper's orbits measuring range / azimuth / elevation at 2 Hz
(sitl.paper_series.measure), per-UAV Singer Kalman filters and Covariance Intersection at every step
(bench.table1: kalman_track, fuse; eq. 1-13), then groundlink.chain: RTS smoothing of the fused track
(path b), recognise() (window fit or significance classifier, modes 0-8, mode strings, exact and
approximate matching, behaviour rules) and alert extraction. Two settings: ``paper`` (the paper's eq. 5
conversion of each detection to the ground plane, profile paper + behaviours paper: the paper's thresholds
and rules) and ``default`` (the project's chain: the detection conditioned on the target's known height
below the UAV, payload.maths.ground_constraint, with the project's profile and library); the same
measurements feed both. ``conversion`` in the JSON names each setting's.

Runs:
- weaving (Section 6.3: left lane change at 31.5 s and back 4 s later, right at 39 s and back, an abrupt
  one near 50 s), ``--runs`` seeds in town (12 m/s) and as many at arterial speed (18 m/s);
- normal traffic: ``normal_drive`` runs of ``--duration`` s (ordinary overtaking lane changes, junction
  turns, stops at lights, cruise speeds up to a seeded 10-20 m/s, no manoeuvre of interest) until
  ``--hours`` vehicle-hours.

Figures:
- detection_rate: share of weaving runs with a worrying alert whose time t (its sample's time, as in
  classify's ALERTS.jsonl) is within 15 s of the manoeuvre start, 31.5 <= t <= 46.5 s;
- latency_s: t - 31.5 s of the first such alert, mean over detected runs (the median is in the table);
  a live ground link knows it later by the profile's decision lag (the table gives it); the table also
  gives the share of runs with a worrying alert at any time after 31.5 s and its median delay;
- false_alarms_per_hour: alerts of any level per vehicle-hour of normal traffic (worrying separately:
  worrying_per_hour), with the alerts counted by behaviour in the table.

Why it stays on synthetic drives, not SUMO traffic: it measures the recognition chain alone on one
clean track per vehicle (no association, no other vehicle), against Section 6.3's weave and the
paper's Table 1 noise, so that a change to the chain is seen apart from the tracker's errors. Its
figures are in-sample (the default thresholds were chosen on these drives) and do not say how the
system does in real traffic: ``python -m bench.alerts`` does, through the whole system on live SUMO
traffic with held-out networks and seeds.

Last line: one JSON object ``{"paper": {...}, "default": {...}}``, each with detection_rate,
false_alarms_per_hour, worrying_per_hour, latency_s, latency_median_s, decision_lag_s, runs (weaving runs),
hours (normal vehicle-hours), conversion.

Figures, with the command, machine and date of each run, and their history: docs/benchmarks.md
(bench.recognition).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from bench.table1 import FIRST_STEP, fuse, ground_measurements, kalman_track
from groundlink.behaviours import load_library
from groundlink.chain import extract_alerts, recognise_track, smooth_estimates
from groundlink.maths.modes import decision_lag_samples
from groundlink.profile import load_profile
from payload.maths.singer import (
    DEFAULT_ALPHA,
    DEFAULT_SIGMA_M,
    DEFAULT_T_S,
    singer_process_noise,
    singer_transition,
)
from sitl.paper_series import measure
from sitl.traffic.scenarios import GridNetwork, normal_drive, uavs, weaving

SETTINGS = ("paper", "default")
CONVERSION = {"paper": "paper", "default": "ground"}
"""Each setting's detection-to-ground conversion (bench.table1.ground_measurements): the paper's eq. 5 for
``paper``, the ground constraint (payload.maths.ground_constraint, the project's chain) for ``default``."""
CONVERSION_NAMES = tuple(dict.fromkeys(CONVERSION.values()))
MANOEUVRE_START_S = 31.5
DETECTION_WINDOW_S = 15.0
SPEEDS = {"town": 12.0, "arterial": 18.0}
NORMAL_SEED_BASE = 100_000


@dataclass(frozen=True)
class Job:
    """A chunk of runs of one kind: ``kind`` 'weaving' or 'normal', seeds, and the kind's parameter
    (weaving speed, or the normal run's duration)."""

    kind: str
    label: str
    seeds: tuple[int, ...]
    param: float


@dataclass(frozen=True)
class RunResult:
    """One run's alerts per setting: (behaviour, level, t_s) tuples; ``hours`` of track."""

    kind: str
    label: str
    seed: int
    hours: float
    alerts: dict


_CTX: dict = {}


def _context() -> dict:
    if not _CTX:
        _CTX["settings"] = {s: (load_profile(s), load_library(s)) for s in SETTINGS}
        _CTX["uavs"] = uavs(2)
        _CTX["net"] = GridNetwork.around()
        _CTX["F"] = singer_transition(DEFAULT_T_S, DEFAULT_ALPHA)
        _CTX["Q"] = singer_process_noise(DEFAULT_T_S, DEFAULT_ALPHA, DEFAULT_SIGMA_M)
    return _CTX


def fused_tracks(truths, seeds, conversions=CONVERSION_NAMES) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Two UAVs' measurements of each truth (equal lengths), per-UAV Kalman filters, CI (bench.table1),
    once per detection-to-ground conversion of ``conversions`` (the same measurements for each).

    Returns {conversion: (fused x (n, K, 6), P (n, K, 6, 6))}; the first FIRST_STEP steps are NaN (eq. 7).
    """
    ctx = _context()
    series = [[measure(tr, spec, np.random.default_rng([int(s), 7919, k])) for tr, s in zip(truths, seeds,
                                                                                            strict=True)]
              for k, spec in enumerate(ctx["uavs"])]
    out = {}
    for conv in conversions:
        per_uav = []
        for per in series:
            z, R = ground_measurements(per, conv)
            per_uav.append(kalman_track(z, R, ctx["F"], ctx["Q"], DEFAULT_T_S))
        ci = fuse(*per_uav)
        out[conv] = (ci.x, ci.P)
    return out


def run_job(job: Job) -> list[RunResult]:
    """Truth -> measurements -> KF per UAV -> CI -> RTS -> recognise -> alerts, both settings."""
    ctx = _context()
    if job.kind == "weaving":
        truths = [weaving(s, speed_mps=job.param) for s in job.seeds]
    else:
        truths = []
        for s in job.seeds:
            vmax = float(np.random.default_rng([s, 1]).uniform(10.0, 20.0))
            truths.append(normal_drive(s, duration_s=job.param, max_speed_mps=vmax, network=ctx["net"],
                                       fine_dt_s=0.1, ds_m=2.0))
    fused = fused_tracks(truths, job.seeds)
    out = []
    for i, (tr, seed) in enumerate(zip(truths, job.seeds, strict=True)):
        t = tr.t_s[FIRST_STEP:]
        alerts = {}
        for name, (prof, lib) in ctx["settings"].items():
            x, P = fused[CONVERSION[name]]
            sm = smooth_estimates(t, x[i, FIRST_STEP:], P[i, FIRST_STEP:])
            rec = recognise_track(sm, prof, lib)
            al, _ = extract_alerts(f"{job.kind}{seed}", sm.t_s, sm.xy, rec.raised)
            alerts[name] = [(a.behaviour, a.level, a.t_s) for a in al]
        out.append(RunResult(job.kind, job.label, seed, (t[-1] - t[0] + DEFAULT_T_S) / 3600.0, alerts))
    return out


def plan(runs: int, hours: float, duration_s: float, chunk: int = 6) -> list[Job]:
    """The jobs: ``runs`` weaving seeds per speed class, normal runs until ``hours`` vehicle-hours."""
    jobs = []
    for label, speed in SPEEDS.items():
        seeds = list(range(runs))
        jobs += [Job("weaving", label, tuple(seeds[i:i + chunk]), speed) for i in range(0, runs, chunk)]
    n_normal = math.ceil(hours * 3600.0 / duration_s) if hours > 0 else 0
    seeds = [NORMAL_SEED_BASE + i for i in range(n_normal)]
    jobs += [Job("normal", "normal", tuple(seeds[i:i + chunk]), duration_s)
             for i in range(0, n_normal, chunk)]
    return jobs


def figures(results: list[RunResult], within_s: float = DETECTION_WINDOW_S) -> dict:
    """The figures per setting (module docstring); ``within_s`` the detection window after the start."""
    ctx = _context()
    weave = [r for r in results if r.kind == "weaving"]
    normal = [r for r in results if r.kind == "normal"]
    hours = sum(r.hours for r in normal)
    out = {}
    for name in SETTINGS:
        lat, late = [], []
        by_class: dict[str, list[int]] = {label: [0, 0] for label in SPEEDS}
        for r in weave:
            worrying = [t for _, lvl, t in r.alerts[name] if lvl == "worrying" and t >= MANOEUVRE_START_S]
            hits = [t for t in worrying if t <= MANOEUVRE_START_S + within_s]
            by_class[r.label][1] += 1
            if hits:
                lat.append(min(hits) - MANOEUVRE_START_S)
                by_class[r.label][0] += 1
            if worrying:
                late.append(min(worrying) - MANOEUVRE_START_S)
        n_alerts = sum(len(r.alerts[name]) for r in normal)
        n_worry = sum(1 for r in normal for a in r.alerts[name] if a[1] == "worrying")
        behaviours = Counter(a[0] for r in normal for a in r.alerts[name])
        prof = ctx["settings"][name][0]
        out[name] = {
            "detection_rate": round(len(lat) / len(weave), 4) if weave else None,
            "false_alarms_per_hour": round(n_alerts / hours, 3) if hours > 0 else None,
            "worrying_per_hour": round(n_worry / hours, 3) if hours > 0 else None,
            "latency_s": round(float(np.mean(lat)), 2) if lat else None,
            "latency_median_s": round(float(np.median(lat)), 2) if lat else None,
            "decision_lag_s": decision_lag_samples(prof) * DEFAULT_T_S,
            "conversion": CONVERSION[name],
            "detected_at_all_rate": round(len(late) / len(weave), 4) if weave else None,
            "latency_at_all_median_s": round(float(np.median(late)), 2) if late else None,
            "within_s": within_s,
            "runs": len(weave),
            "hours": round(hours, 3),
            "detected_by_class": {k: f"{v[0]}/{v[1]}" for k, v in by_class.items()},
            "normal_alerts_by_behaviour": dict(behaviours.most_common()),
        }
    return out


def format_table(f: dict) -> str:
    w = f["paper"]["within_s"]
    rows = [(f"weaving detected within {w:g} s", lambda d: f"{d['detection_rate']:.1%}" if d["detection_rate"]
             is not None else "-"),
            ("  of which town (12 m/s)", lambda d: d["detected_by_class"]["town"]),
            ("  of which arterial (18 m/s)", lambda d: d["detected_by_class"]["arterial"]),
            ("latency mean / median, s", lambda d: "-" if d["latency_s"] is None
             else f"{d['latency_s']:.1f} / {d['latency_median_s']:.1f}"),
            ("worrying at all after 31.5 s", lambda d: "-" if d["detected_at_all_rate"] is None
             else f"{d['detected_at_all_rate']:.1%}"),
            ("  its median delay, s", lambda d: "-" if d["latency_at_all_median_s"] is None
             else f"{d['latency_at_all_median_s']:.1f}"),
            ("decision lag (live), s", lambda d: f"{d['decision_lag_s']:.1f}"),
            ("detection to ground plane", lambda d: d["conversion"]),
            ("alerts per vehicle-hour", lambda d: "-" if d["false_alarms_per_hour"] is None
             else f"{d['false_alarms_per_hour']:.2f}"),
            ("worrying per vehicle-hour", lambda d: "-" if d["worrying_per_hour"] is None
             else f"{d['worrying_per_hour']:.2f}")]
    p, d = f["paper"], f["default"]
    lines = [f"Behaviour recognition through the full chain at the paper's noise: {p['runs']} weaving runs, "
             f"{p['hours']:.2f} vehicle-hours of normal traffic",
             f"{'':34s} {'paper':>16s} {'default':>16s}"]
    lines += [f"{label:34s} {fn(p):>16s} {fn(d):>16s}" for label, fn in rows]
    for name in SETTINGS:
        by = f[name]["normal_alerts_by_behaviour"]
        listed = ", ".join(f"{k} {v}" for k, v in by.items()) or "none"
        lines.append(f"normal-traffic alerts, {name}: {listed}")
    return "\n".join(lines)


def run(runs: int, hours: float, duration_s: float = 300.0, jobs: int = 2,
        within_s: float = DETECTION_WINDOW_S, progress=None) -> dict:
    """Measure; returns the figures of :func:`figures`."""
    work = plan(runs, hours, duration_s)
    results: list[RunResult] = []
    started = time.perf_counter()
    if jobs > 1 and len(work) > 1:
        with ProcessPoolExecutor(jobs) as pool:
            for i, res in enumerate(pool.map(run_job, work)):
                results += res
                if progress:
                    progress(f"{i + 1}/{len(work)} chunks ({time.perf_counter() - started:.0f} s)")
    else:
        for i, job in enumerate(work):
            results += run_job(job)
            if progress:
                progress(f"{i + 1}/{len(work)} chunks ({time.perf_counter() - started:.0f} s)")
    return figures(results, within_s)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.recognition", description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=50, help="weaving runs per speed class (default 50)")
    parser.add_argument("--hours", type=float, default=12.0,
                        help="vehicle-hours of normal traffic (default 12)")
    parser.add_argument("--within", type=float, default=DETECTION_WINDOW_S,
                        help=f"detection window after the start, s (default {DETECTION_WINDOW_S:g})")
    parser.add_argument("--duration", type=float, default=300.0, help="normal run length, s (default 300)")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    args = parser.parse_args(argv)
    if args.runs < 1 or args.hours <= 0 or args.duration < 60 or args.jobs < 1:
        parser.error("need --runs >= 1, --hours > 0, --duration >= 60, --jobs >= 1")

    def progress(msg: str) -> None:
        print(f"[recognition] {msg}", file=sys.stderr, flush=True)

    f = run(args.runs, args.hours, args.duration, args.jobs, args.within, progress)
    print(format_table(f))
    keys = ("detection_rate", "false_alarms_per_hour", "worrying_per_hour", "latency_s", "latency_median_s",
            "decision_lag_s", "runs", "hours", "conversion")
    print(json.dumps({name: {k: f[name][k] for k in keys} for name in SETTINGS}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
