"""``python -m bench.town_hops``: how often the payload's tracks jump from one vehicle to another in the town.

In process, no MAVLink nor Zenoh: the SITL town (sitl.traffic.scenarios.town, ``--vehicles`` ordinary
drives, no weaver) for ``--duration`` s at 2 Hz, seen by ``--uavs`` UAVs, each detecting every vehicle
with probability 0.9 plus Poisson clutter (5 a scan over the 2 km square), each detection with its own
Gaussian ground-plane error ellipse (axes ~1.2 and ~0.7 ``--sigma``, the major axis within 0.3 rad of
a direction fixed per UAV, 60 deg apart: different lines of sight). Each UAV runs the payload's
tracker (payload.tracking.tracker) on its detections and its own track-to-track fusion
(payload.tracking.track_fusion) over all the UAVs' local batches, with the other UAVs' fused tracks of
the scan before as id hints, as the payloads do.

A **clear hop** of a track (:func:`clear_hops`): at steps of ``STEP_SCANS`` scans (5 s), the truth
vehicle nearest the track changes, the one it was nearest before is now over ``FAR_M`` away and the
new one within ``NEAR_M``: the track followed one vehicle and now follows another. Rates are per
track-minute (tracks over at least two steps), for UAV 1's local tracks and for its fused tracks.

The town's vehicles do not interact: some hops at low noise are vehicles driving through each other.

Why it stays on the synthetic town: it measures the tracker's association at 1,000 vehicles in
process, over detection noise swept far past the sensors' (``--sigma``), where a SUMO network of that
density would be a jam; the non-interacting drives make it an upper bound of crossing-induced hops.
Hops in real traffic (queues, overtakes, lane changes) are measured by ``python -m bench.alerts``
(``hops_per_track_minute``), through the real processes on live SUMO traffic.

``--traffic sumo [--network grid|spider|rand|NET.net.xml]``: the same on live SUMO traffic
(sitl.traffic.sumo_live: ``--vehicles`` kept on the network, SUMO's queues, lights, overtakes and lane
changes, no injected behaviour; vehicles come and go), with ``ids_per_vehicle`` (:func:`ids_per_vehicle`)
beside the hop rates. The grid and seed 1 are the development set of bench.alerts
(bench.alert_scoring): tune on them, report held-out networks apart.

Last line: one JSON object ``{"by_sigma": {"<sigma>": {"local_hops_per_track_min": .., ...}}, ...}``.

Figures, with the command, machine and date of each run, and their history: docs/benchmarks.md
(bench.town_hops).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict

import numpy as np

from payload import wire
from payload.tracking.ids import TrackIdAllocator
from payload.tracking.track_fusion import TrackFusion
from payload.tracking.tracker import Tracker
from sitl.sensor_model import ground_error_covariances
from sitl.traffic.scenarios import town

T = 0.5  # scan interval, s
STEP_SCANS = 10  # hops looked for every 5 s
FAR_M = 15.0
NEAR_M = 8.0
PD = 0.9
CLUTTER_PER_SCAN = 5.0


def clear_hops(tracks: dict[int, dict[int, np.ndarray]], truth_pos: np.ndarray, step: int = STEP_SCANS,
               far_m: float = FAR_M, near_m: float = NEAR_M) -> tuple[int, float]:
    """Clear hops (module doc) of ``tracks`` ({track id: {scan k: (2,) position}}) against
    ``truth_pos`` (K, N, 2) (a vehicle absent at scan k far away); returns (hops, track-minutes)."""
    hops, minutes = 0, 0.0
    for scans in tracks.values():
        ks = sorted(scans)[::step]
        if len(ks) < 2:
            continue
        before = None
        for k in ks:
            d = np.hypot(*(truth_pos[k] - scans[k]).T)
            j = int(np.argmin(d))
            if before is not None and j != before and d[before] > far_m and d[j] < near_m:
                hops += 1
            before = j
        minutes += (ks[-1] - ks[0]) * T / 60.0
    return hops, minutes


def detections(rng: np.random.Generator, pos: np.ndarray, sigma_m: float, centre_rad: float,
               lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One scan's detections of the vehicles at ``pos`` (n, 2) and clutter in the box lo..hi: z, R."""
    pos = pos[pos[:, 0] < ABSENT_M / 2]  # vehicles on the road
    seen = pos[rng.random(pos.shape[0]) < PD]
    R = ground_error_covariances(rng, seen.shape[0], sigma_m, (centre_rad - 0.3, centre_rad + 0.3))
    z = seen + (np.linalg.cholesky(R) @ rng.standard_normal((seen.shape[0], 2, 1)))[:, :, 0]
    nc = int(rng.poisson(CLUTTER_PER_SCAN))
    zc = rng.uniform(lo, hi, size=(nc, 2))
    Rc = ground_error_covariances(rng, nc, sigma_m, (centre_rad - 0.3, centre_rad + 0.3))
    order = rng.permutation(seen.shape[0] + nc)
    return np.concatenate([z, zc])[order], np.concatenate([R, Rc])[order]


def town_truth(seed: int, n_vehicles: int, traffic_s: float, t: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The town's ordinary vehicles (no weaver) driving for ``traffic_s`` (their random walks depend on
    it), at the scan times ``t`` (K,): positions (K, N, 2), and the corners lo, hi (2,) of the box they
    drive in (where clutter falls)."""
    trs = list(town(seed, n_vehicles, duration_s=traffic_s, include_weaver=False))
    truth = np.stack([tr.state_at(t)[0][:, :2] for tr in trs], axis=1)
    return truth, truth.reshape(-1, 2).min(axis=0), truth.reshape(-1, 2).max(axis=0)


ABSENT_M = 1.0e9  # where a vehicle not on the road at a scan is put in the truth array


def sumo_truth(network: str, seed: int, n_vehicles: int, t: np.ndarray, work_dir: str
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Live SUMO traffic (sitl.traffic.sumo_live: ``n_vehicles`` kept on a ``network`` of
    sitl.traffic.sumo_net's kinds, no injected behaviour) at the scan times ``t``: positions (K, N, 2)
    of every vehicle that drove (``ABSENT_M`` away when not on the road), and the box lo, hi."""
    from sitl.traffic.sumo_live import LiveSumoTraffic, SumoTrafficConfig
    from sitl.traffic.sumo_net import NetworkSpec

    cfg = SumoTrafficConfig(network=NetworkSpec(kind=network, seed=seed), vehicles=n_vehicles, seed=seed,
                            duration_s=float(t[-1]) + 1.0, work_dir=work_dir, centre_enu_m=(1000.0, 700.0))
    live = LiveSumoTraffic(cfg).start()
    try:
        states = [live.state_at(float(tk)) for tk in t]
    finally:
        live.close()
    ids = sorted({v for st in states for v in st.vehicle_ids})
    col = {v: j for j, v in enumerate(ids)}
    truth = np.full((len(t), len(ids), 2), ABSENT_M)
    for k, st in enumerate(states):
        truth[k, [col[v] for v in st.vehicle_ids]] = st.pos
    present = truth[truth[..., 0] < ABSENT_M / 2]
    return truth, present.min(axis=0), present.max(axis=0)


def ids_per_vehicle(tracks: dict[int, dict[int, np.ndarray]], truth_pos: np.ndarray, near_m: float = NEAR_M,
                    min_scans: int = 2 * STEP_SCANS) -> float | None:
    """Distinct track ids per truth vehicle: each track's sample at every ``STEP_SCANS``-th scan is given to
    the vehicle within ``near_m`` nearest it; a vehicle counts the tracks given to it at least twice, over
    the vehicles given any (each seen for ``min_scans`` scans or more)."""
    per: dict[int, dict[int, int]] = defaultdict(lambda: defaultdict(int))
    for tid, scans in tracks.items():
        for k in sorted(scans)[::STEP_SCANS]:
            d = np.hypot(*(truth_pos[k] - scans[k]).T)
            j = int(np.argmin(d))
            if d[j] < near_m:
                per[j][tid] += 1
    present = (truth_pos[..., 0] < ABSENT_M / 2).sum(axis=0)
    counts = [sum(1 for n in tids.values() if n >= 2) for j, tids in per.items() if present[j] >= min_scans]
    counts = [c for c in counts if c > 0]
    return round(float(np.mean(counts)), 3) if counts else None


def run(n_vehicles: int, duration_s: float, sigma_m: float, n_uavs: int, seed: int,
        truth_lo_hi: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> dict:
    """Hop rates of UAV 1's local and fused tracks (module doc); ``truth_lo_hi`` (positions (K, N, 2) at the
    scan times and the clutter box) replaces the synthetic town (e.g. :func:`sumo_truth`)."""
    t = np.arange(0.0, duration_s, T)
    if truth_lo_hi is None:
        truth, lo, hi = town_truth(seed, n_vehicles, duration_s + 10.0, t)
    else:
        truth, lo, hi = truth_lo_hi
    uavs = list(range(1, n_uavs + 1))
    rngs = {u: np.random.default_rng([seed, u, int(1000 * sigma_m)]) for u in uavs}
    trackers = {u: Tracker(ids=TrackIdAllocator(uav_id=u, boot=0)) for u in uavs}
    fusions = {u: TrackFusion() for u in uavs}
    local: dict[int, dict[int, np.ndarray]] = defaultdict(dict)
    fused: dict[int, dict[int, np.ndarray]] = defaultdict(dict)
    hints: dict[int, wire.TrackBatch] = {}
    for k, tk in enumerate(t.tolist()):
        batches = {}
        for u in uavs:
            z, R = detections(rngs[u], truth[k], sigma_m, (u - 1) * np.pi / 3, lo, hi)
            tr = trackers[u].step(tk, z, R)
            batches[u] = wire.TrackBatch(uav_id=u, kind="local", t_s=tk, track_id=tr.track_id, state=tr.state,
                                         covariance=tr.covariance)
        out = {u: fusions[u].step(tk, batches, hints={v: h for v, h in hints.items() if v != u} or None)
               for u in uavs}
        hints = {u: wire.TrackBatch(uav_id=u, kind="fused", t_s=f.t_s, track_id=f.track_id, state=f.state,
                                    covariance=f.covariance, age_s=np.maximum(f.t_s - f.since_s, 0.0))
                 for u, f in out.items()}
        for i, x in zip(batches[1].track_id.tolist(), batches[1].state, strict=True):
            local[i][k] = x[[0, 3]]
        for i, x in zip(out[1].track_id.tolist(), out[1].state, strict=True):
            fused[i][k] = x[[0, 3]]
    res: dict = {}
    for name, tracks in (("local", local), ("fused", fused)):
        h, m = clear_hops(tracks, truth)
        res[f"{name}_hops_per_track_min"] = round(h / m, 3) if m > 0 else None
        res[f"{name}_ids_per_vehicle"] = ids_per_vehicle(tracks, truth)
        res[f"{name}_hops"], res[f"{name}_track_min"], res[f"{name}_ids"] = h, round(m, 1), len(tracks)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.town_hops", description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=120.0, help="seconds of traffic (default 120)")
    ap.add_argument("--sigma", default="1,2.5,5", help="detection error scales, m, comma-separated")
    ap.add_argument("--uavs", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--traffic", choices=("town", "sumo"), default="town",
                    help="the synthetic town (default) or live SUMO traffic (--vehicles kept on the network)")
    ap.add_argument("--network", default="grid", help="with --traffic sumo: grid, spider, rand or a .net.xml")
    a = ap.parse_args(argv)
    try:
        sigmas = [float(s) for s in a.sigma.split(",")]
    except ValueError:
        print(f"bench.town_hops: --sigma={a.sigma!r}: expected numbers separated by commas", file=sys.stderr)
        return 2
    checks = (("--vehicles", a.vehicles, a.vehicles >= 1), ("--uavs", a.uavs, a.uavs >= 1),
              ("--duration", a.duration, a.duration >= 2 * STEP_SCANS * T),
              ("--sigma", a.sigma, all(s > 0 for s in sigmas)))
    bad = [(n, v) for n, v, ok in checks if not ok]
    if bad:
        print(f"bench.town_hops: {bad[0][0]}={bad[0][1]!r}: out of range", file=sys.stderr)
        return 2
    by_sigma = {}
    truth = None
    if a.traffic == "sumo":
        import tempfile

        with tempfile.TemporaryDirectory(prefix="town-hops-sumo-") as work:
            truth = sumo_truth(a.network, a.seed, a.vehicles, np.arange(0.0, a.duration, T), work)
    for s in sigmas:
        print(f"town_hops: sigma {s:g} m: {a.vehicles} vehicles ({a.traffic}), {a.duration:g} s, "
              f"{a.uavs} UAVs", file=sys.stderr, flush=True)
        by_sigma[f"{s:g}"] = r = run(a.vehicles, a.duration, s, a.uavs, a.seed, truth)
        print(f"  local {r['local_hops_per_track_min']} / fused {r['fused_hops_per_track_min']} clear hops "
              f"per track-minute ({r['local_ids']} local ids, {r['fused_ids']} fused; ids per vehicle "
              f"{r['local_ids_per_vehicle']} / {r['fused_ids_per_vehicle']})", flush=True)
    summary = {"by_sigma": by_sigma, "vehicles": a.vehicles, "duration_s": a.duration, "uavs": a.uavs,
               "traffic": a.traffic, "network": a.network if a.traffic == "sumo" else None}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
