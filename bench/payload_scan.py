"""A payload's CPU per scan in process: tracker, wire and track fusion of the town's 1,000 vehicles.

Run from the repository root:  ``.venv/bin/python -m bench.payload_scan [--baseline DIR]``

The scene of bench.town_hops (the town's ordinary vehicles, three UAVs each seeing all of them from
its own side, detections at 2 Hz with error ellipses of ``--sigma`` and clutter), every UAV running
what its payload runs for a scan: the tracker on its detections, its local batch encoded and each
peer's decoded (payload.wire), the fusion of the three local batches with the peers' previous fused
batches as hints (encoded and decoded too). CPU time (``time.process_time``) a UAV-scan, after a
warm-up of ``--warmup`` scans, split into tracker, wire and fusion; the real-time share of one core
is that times the sensor's 2 scans a second.

This machine's speed drifts by tens of percent within minutes (a shared host), so one run's
milliseconds compare with nothing but themselves. ``--baseline DIR`` runs the same measurement on
the checkout DIR (``git worktree add DIR REV``; a revision from e905597 on) at the same time: two
child processes at once (on a 2-core machine, one a core), and reports this checkout's CPU as a
ratio of the baseline's, and whether both computed the same fused tracks (a hash of every fused
batch's ids and states rounded to 1e-6: a state within an ulp of a rounding boundary would report
a difference that is none). Both cap their BLAS pools at one thread, as the payload does. Ratios
of runs this short vary by ~5-10 % from run to run (the same checkout against itself: 0.9-1.2 on
tiny runs): repeat a comparison before believing a few percent.

Prints a table, then as its last line one JSON object (``ms_per_uav_scan``, ``core_share_2hz``,
with ``--baseline`` also ``baseline_ms_per_uav_scan``, ``ratio`` and ``same_fused_tracks``).

Figures, with the command, machine and date of each run, and their history: docs/benchmarks.md
(bench.payload_scan).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from bench.town_hops import T, detections, town_truth
from payload import wire
from payload.tracking.ids import TrackIdAllocator
from payload.tracking.track_fusion import TrackFusion
from payload.tracking.tracker import Tracker

REPO = Path(__file__).resolve().parents[1]
PARTS = ("tracker", "wire", "fusion")


def measure(n_vehicles: int, scans: int, warmup: int, sigma_m: float, seed: int) -> dict:
    """CPU ms a UAV-scan by part after ``warmup`` scans, and a digest of every fused batch (module doc)."""
    threadpool_limits(limits=1, user_api="blas")  # as the payload (payload.adapters.blas_threads)
    t = np.arange(scans) * T
    truth, lo, hi = town_truth(seed, n_vehicles, float(t[-1]) + 10.0, t)
    uavs = (1, 2, 3)
    rngs = {u: np.random.default_rng([seed, u]) for u in uavs}
    scenes = [{u: detections(rngs[u], truth[k], sigma_m, (u - 1) * np.pi / 3, lo, hi) for u in uavs}
              for k in range(scans)]
    trackers = {u: Tracker(ids=TrackIdAllocator(uav_id=u, boot=0)) for u in uavs}
    fusions = {u: TrackFusion() for u in uavs}
    cpu = dict.fromkeys(PARTS, 0.0)
    digest = hashlib.sha256()
    fused_wire: dict[int, bytes] = {}
    for k, tk in enumerate(t.tolist()):
        c0 = time.process_time()
        local = {u: trackers[u].step(tk, *scenes[k][u]) for u in uavs}
        c1 = time.process_time()
        sent = {u: wire.encode(wire.TrackBatch(uav_id=u, kind="local", t_s=tk, track_id=tr.track_id,
                                               state=tr.state, covariance=tr.covariance, age_s=tr.age_s))
                for u, tr in local.items()}
        c1b = time.process_time()
        heard = {u: wire.decode(b) for u, b in sent.items()}  # each UAV decodes its peers' (twice: below)
        hints = {u: wire.decode(b) for u, b in fused_wire.items()}
        c2 = time.process_time()
        out = {u: fusions[u].step(tk, {v: heard[v] for v in uavs},
                                  hints={v: h for v, h in hints.items() if v != u} or None) for u in uavs}
        c3 = time.process_time()
        fused_wire = {u: wire.encode(wire.TrackBatch(
            uav_id=u, kind="fused", t_s=f.t_s, track_id=f.track_id, state=f.state, covariance=f.covariance,
            n_updates=f.n_members.astype(np.uint32), contributors=f.contributors,
            age_s=np.maximum(f.t_s - f.since_s, 0.0))) for u, f in out.items()}
        c4 = time.process_time()
        if k >= warmup:
            # a payload encodes its local and fused batch and decodes its two peers' of each: the
            # encodes as timed, each UAV's batches decoded once here, twice by the payloads
            cpu["tracker"] += c1 - c0
            cpu["wire"] += (c1b - c1) + (c2 - c1b) * (len(uavs) - 1) + (c4 - c3)
            cpu["fusion"] += c3 - c2
        for f in out.values():
            digest.update(f.track_id.tobytes())
            digest.update((np.round(f.state, 6) + 0.0).tobytes())  # + 0.0: -0.0 hashed as 0.0
        print(f"payload_scan: scan {k + 1}/{scans}", file=sys.stderr, end="\r", flush=True)
    print(file=sys.stderr)
    n = (scans - warmup) * len(uavs)
    ms = {p: round(1e3 * cpu[p] / n, 2) for p in PARTS}
    ms["total"] = round(sum(ms[p] for p in PARTS), 2)
    tracks = {u: len(f) for u, f in out.items()}
    return {"ms_per_uav_scan": ms, "fused_tracks": tracks, "digest": digest.hexdigest()}


def _child(checkout: Path, args: argparse.Namespace) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    # this file, run by path, on the checkout's packages (the baseline may not have this bench)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "--vehicles", str(args.vehicles),
           "--scans", str(args.scans), "--warmup", str(args.warmup), "--sigma", str(args.sigma),
           "--seed", str(args.seed)]
    return subprocess.Popen(cmd, cwd=checkout, env=env, stdout=subprocess.PIPE, text=True)


def _result(proc: subprocess.Popen, what: str) -> dict:
    out, _ = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"{what}: exited {proc.returncode}")
    return json.loads(out.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.payload_scan", description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--scans", type=int, default=60, help="scans (default 60, 30 s of traffic)")
    ap.add_argument("--warmup", type=int, default=20, help="scans not timed (default 20)")
    ap.add_argument("--sigma", type=float, default=2.5, help="detection error scale, m (default 2.5)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--baseline", type=Path, help="another checkout measured at the same time")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    checks = (("--vehicles", a.vehicles, a.vehicles >= 1), ("--warmup", a.warmup, a.warmup >= 0),
              ("--scans", a.scans, a.scans > a.warmup), ("--sigma", a.sigma, a.sigma > 0))
    bad = [(n, v) for n, v, ok in checks if not ok]
    if bad:
        print(f"bench.payload_scan: {bad[0][0]}={bad[0][1]!r}: out of range", file=sys.stderr)
        return 2
    if a.baseline is not None and not (a.baseline / "payload" / "tracking" / "track_fusion.py").is_file():
        print(f"bench.payload_scan: --baseline={str(a.baseline)!r}: not a groundwatch checkout",
              file=sys.stderr)
        return 2
    if a.child or a.baseline is None:
        r = measure(a.vehicles, a.scans, a.warmup, a.sigma, a.seed)
    else:  # both at once, each on its core: the same machine state for both
        mine, base = _child(REPO, a), _child(a.baseline.resolve(), a)
        try:
            r, b = _result(mine, "this checkout"), _result(base, f"baseline {a.baseline}")
        except RuntimeError as exc:
            print(f"bench.payload_scan: {exc} (its error above)", file=sys.stderr)
            return 1
        finally:
            for proc in (mine, base):  # neither outlives this run, whichever failed
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    if a.child:
        print(json.dumps(r))
        return 0
    ms = r["ms_per_uav_scan"]
    print(f"{a.vehicles} vehicles, 3 UAVs, {a.scans - a.warmup} scans timed, sigma {a.sigma:g} m")
    print(f"{'ms of CPU a UAV-scan':24s}" + "".join(f"{p:>10s}" for p in (*PARTS, "total")))
    print(f"{'this checkout':24s}" + "".join(f"{ms[p]:10.2f}" for p in (*PARTS, "total")))
    summary = {"ms_per_uav_scan": ms, "core_share_2hz": round(2 * ms["total"] / 1e3, 3),
               "fused_tracks": r["fused_tracks"]}
    if a.baseline is not None:
        bm = b["ms_per_uav_scan"]
        print(f"{'baseline ' + str(a.baseline):24s}" + "".join(f"{bm[p]:10.2f}" for p in (*PARTS, "total")))
        ratio = {p: round(ms[p] / bm[p], 3) if bm[p] > 0 else None for p in (*PARTS, "total")}
        print(f"{'ratio':24s}" + "".join(f"{ratio[p]:10.3f}" for p in (*PARTS, "total")))
        same = r["digest"] == b["digest"]
        print("same fused tracks as the baseline" if same else "fused tracks DIFFER from the baseline's")
        summary.update(baseline_ms_per_uav_scan=bm, ratio=ratio, same_fused_tracks=same)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
