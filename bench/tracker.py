"""Multi-target tracker: the payload's (payload.tracking.tracker) against Stone Soup's standard tracker.

Run from the repository root:  ``.venv/bin/python -m bench.tracker``  (Stone Soup: the ``bench`` extra)

The traffic is the ``town`` scenario (sitl.traffic.scenarios; ordinary drives on the grid around the
orbit centre, no weaver) with about 10, 30, 100, 300 and 1,000 vehicles, all in view of one UAV of
the paper (UAV1: 500 m orbit, sigma_r 10 m, sigma_az = sigma_el = 5e-3 rad; sitl.sensor_model) with
detection probability 0.9 and 0.5 false detections per km^2 per scan, scanned at 2 Hz. Detections are
converted once to ground-plane positions and their covariances (payload.maths.measurement,
debiased) and both trackers get exactly these (Stone Soup: a ``LinearGaussian`` measurement model per
detection carrying its own covariance).

Both trackers use the same Singer model (alpha 0.6 1/s, sigma_m 2.0 m/s^2; Stone Soup's
``Singer(noise_diff_coeff = 2 alpha sigma_m^2, damping_coeff = alpha)`` per axis in a
``CombinedLinearGaussianTransitionModel``, checked equal to ours at start), the same 99.7 % chi-square
gate on the Mahalanobis distance, global-nearest-neighbour assignment, confirmation at the fourth
detection and deletion after 6 missed scans:

- ours: ``Tracker`` with its defaults (three-point initiation, 4 of 5 confirmation).
- Stone Soup: ``KalmanPredictor``, ``KalmanUpdater``, ``DistanceHypothesiser(Mahalanobis,
  missed_distance = sqrt(gate))``, ``GNNWith2DAssignment``, ``MultiMeasurementInitiator`` (prior:
  velocity sd 20 m/s, acceleration sd sigma_m; ``min_points=4``; holding tracks deleted after 2
  misses), ``UpdateTimeStepsDeleter(6)``, ``MultiTargetTracker``.

Figures per size: time per scan (mean, p95) of each tracker, the mean position error of its
confirmed tracks against truth (CLEAR-MOT matching within 25 m, Bernardin & Stiefelhagen 2008, after a
5 s warm-up), false and missed tracks per scan and id switches. Ours runs the whole window (60 s);
Stone Soup runs scans until its budget (60 s per size) is spent, and where that cuts the window
short, the comparison (ratio and both errors) is made on the scans Stone Soup finished; the table
says so. Progress goes to stderr; the last line is one JSON object
``{"sizes": {"N": {"ours_ms": .., "stonesoup_ms": .., "ours_err_m": .., "stonesoup_err_m": .., ...}}}``
where ``ours_ms``/``ours_err_m`` are over the common window and ``*_full`` over the whole window.

Figures, with the command, machine and date of each run, and their history: docs/benchmarks.md
(bench.tracker).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from payload.maths.measurement import spherical_to_ground
from payload.maths.singer import singer_process_noise, singer_transition
from payload.tracking.association import gate_threshold
from payload.tracking.tracker import Tracker, TrackerConfig
from sitl.sensor_model import SensorModel, scan
from sitl.traffic.scenarios import town, uavs

SIZES = (10, 30, 100, 300, 1000)
SCAN_DT_S = 0.5
WINDOW_S = 60.0
WARMUP_S = 5.0
BUDGET_S = 60.0
MATCH_M = 25.0
PD = 0.9
CLUTTER_PER_KM2 = 0.5
MAX_RANGE_M = 2500.0


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- the data


@dataclass
class Scan:
    t_s: float
    z: np.ndarray  # (k, 2) ENU ground-plane positions
    R: np.ndarray  # (k, 2, 2)
    truth_id: np.ndarray  # (n,) vehicle ids present
    truth_pos: np.ndarray  # (n, 2)
    det_vehicle: np.ndarray  # (k,) the vehicle each detection came from ("" for clutter)


def make_scans(n_vehicles: int, window_s: float = WINDOW_S, seed: int = 0) -> list[Scan]:
    """Detections of the town traffic by UAV1 (module doc), converted to the ground plane."""
    traffic = town(seed, n_vehicles=n_vehicles, duration_s=window_s + 5.0, include_weaver=False)
    uav = uavs(1)[0]
    model = SensorModel(noise=uav.noise, detection_probability=PD, max_range_m=MAX_RANGE_M,
                        clutter_density_per_km2=CLUTTER_PER_KM2)
    rng = np.random.default_rng(seed + 1)
    nz = uav.noise
    out = []
    for k in range(int(round(window_s / SCAN_DT_S))):
        t = k * SCAN_DT_S
        st = traffic.state_at(t)
        sensor = uav.flight.positions(np.array([t]))[0]
        d = scan(t, st.vehicle_ids, st.pos, sensor, model, rng)
        off, R = spherical_to_ground(d.range_m, d.azimuth_rad, d.elevation_rad, nz.sigma_range_m,
                                     nz.sigma_azimuth_rad, nz.sigma_elevation_rad)
        out.append(Scan(t, sensor[:2] + off, R, np.asarray(st.vehicle_ids), st.pos.copy(),
                        np.asarray(d.vehicle_ids)))
    return out


# ----------------------------------------------------------------------------- the two trackers


@dataclass
class Run:
    ms: list[float] = field(default_factory=list)  # wall time per scan
    cpu_ms: list[float] = field(default_factory=list)  # process CPU time per scan
    ids: list[np.ndarray] = field(default_factory=list)  # confirmed track ids per scan
    pos: list[np.ndarray] = field(default_factory=list)  # their positions (k, 2)
    stopped_early: bool = False


def run_ours(scans: list[Scan], config: TrackerConfig) -> Run:
    trk = Tracker(config)
    run = Run()
    for s in scans:
        t0, c0 = time.perf_counter(), time.process_time()
        out = trk.step(s.t_s, s.z, s.R)
        run.ms.append(1e3 * (time.perf_counter() - t0))
        run.cpu_ms.append(1e3 * (time.process_time() - c0))
        run.ids.append(out.track_id.astype(np.int64))
        run.pos.append(out.position)
    return run


def _stonesoup_models(config: TrackerConfig):
    from stonesoup.models.transition.linear import CombinedLinearGaussianTransitionModel, Singer

    q = 2.0 * config.alpha * config.sigma_m**2
    transition = CombinedLinearGaussianTransitionModel([Singer(q, config.alpha), Singer(q, config.alpha)])
    # the same model as ours (eq. 2-3), or the comparison means nothing
    step = dt.timedelta(seconds=SCAN_DT_S)
    F = singer_transition(SCAN_DT_S, config.alpha)
    Q = singer_process_noise(SCAN_DT_S, config.alpha, config.sigma_m)
    np.testing.assert_allclose(transition.matrix(time_interval=step), F, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(transition.covar(time_interval=step), Q, rtol=1e-6, atol=1e-9)
    return transition


def run_stonesoup(scans: list[Scan], config: TrackerConfig, budget_s: float) -> Run:
    from stonesoup.dataassociator.neighbour import GNNWith2DAssignment
    from stonesoup.deleter.time import UpdateTimeStepsDeleter
    from stonesoup.hypothesiser.distance import DistanceHypothesiser
    from stonesoup.initiator.simple import MultiMeasurementInitiator
    from stonesoup.measures import Mahalanobis
    from stonesoup.models.measurement.linear import LinearGaussian
    from stonesoup.predictor.kalman import KalmanPredictor
    from stonesoup.tracker.simple import MultiTargetTracker
    from stonesoup.types.detection import Detection
    from stonesoup.types.state import GaussianState
    from stonesoup.updater.kalman import KalmanUpdater

    transition = _stonesoup_models(config)
    default_mm = LinearGaussian(ndim_state=6, mapping=(0, 3), noise_covar=np.eye(2) * 100.0)
    predictor = KalmanPredictor(transition)
    updater = KalmanUpdater(default_mm)
    missed = float(np.sqrt(gate_threshold(config.gate_probability)))
    hypothesiser = DistanceHypothesiser(predictor, updater, measure=Mahalanobis(), missed_distance=missed)
    associator = GNNWith2DAssignment(hypothesiser)
    prior = GaussianState(np.zeros((6, 1)), np.diag([0.0, 20.0**2, config.sigma_m**2] * 2))
    initiator = MultiMeasurementInitiator(
        prior_state=prior, measurement_model=default_mm, deleter=UpdateTimeStepsDeleter(2),
        data_associator=GNNWith2DAssignment(hypothesiser), updater=updater, min_points=4,
    )
    epoch = dt.datetime(2024, 1, 1)

    def detections(s: Scan):
        when = epoch + dt.timedelta(seconds=s.t_s)
        return when, {
            Detection(z.reshape(2, 1), timestamp=when,
                      measurement_model=LinearGaussian(ndim_state=6, mapping=(0, 3), noise_covar=R))
            for z, R in zip(s.z, s.R, strict=True)
        }

    prepared = [detections(s) for s in scans]  # built before timing
    deleter = UpdateTimeStepsDeleter(config.confirmed_max_misses)
    tracker = MultiTargetTracker(initiator=initiator, deleter=deleter, detector=iter(prepared),
                                 data_associator=associator, updater=updater)
    run = Run()
    spent = 0.0
    number: dict[str, int] = {}  # Stone Soup's uuid track ids -> small ints
    it = iter(tracker)
    for k in range(len(scans)):
        t0, c0 = time.perf_counter(), time.process_time()
        _, tracks = next(it)
        elapsed = time.perf_counter() - t0
        spent += elapsed
        run.ms.append(1e3 * elapsed)
        run.cpu_ms.append(1e3 * (time.process_time() - c0))
        tr = sorted(tracks, key=lambda t: t.id)
        run.ids.append(np.array([number.setdefault(t.id, len(number)) for t in tr], dtype=np.int64))
        run.pos.append(np.array([[t.state_vector[0, 0], t.state_vector[3, 0]] for t in tr]).reshape(-1, 2))
        if spent > budget_s and k + 1 < len(scans):
            run.stopped_early = True
            _log(f"    stone soup: budget of {budget_s:.0f} s spent after {k + 1} of {len(scans)} scans")
            break
    return run


# ----------------------------------------------------------------------------- scoring


@dataclass
class Score:
    err_m: float
    false_tracks: float  # confirmed tracks matched to no vehicle, per scan
    missed: float  # vehicles matched to no confirmed track, per scan
    switches: int


def score(scans: list[Scan], run: Run, n_scans: int, warmup_scans: int) -> Score:
    """CLEAR-MOT matching (keep last correspondences within 25 m, Hungarian for the rest)."""
    last: dict[str, int] = {}
    errors, fp, fn, switches = [], [], [], 0
    for k in range(n_scans):
        s, ids, pos = scans[k], run.ids[k], run.pos[k]
        d = np.linalg.norm(pos[:, None, :] - s.truth_pos[None], axis=-1) if len(ids) else np.zeros((0, 0))
        row = {int(i): r for r, i in enumerate(ids)}
        pairs, used_r, used_c = [], set(), set()
        for c, v in enumerate(s.truth_id.tolist()):
            r = row.get(last.get(v, -1))
            if r is not None and d[r, c] < MATCH_M:
                pairs.append((r, c))
                used_r.add(r)
                used_c.add(c)
        rr = [r for r in range(len(ids)) if r not in used_r]
        cc = [c for c in range(len(s.truth_id)) if c not in used_c]
        if rr and cc:
            sub = d[np.ix_(rr, cc)]
            a, b = linear_sum_assignment(np.where(sub < MATCH_M, sub, 1e9))
            pairs += [(rr[i], cc[j]) for i, j in zip(a, b, strict=True) if sub[i, j] < MATCH_M]
        for r, c in pairs:
            v, i = str(s.truth_id[c]), int(ids[r])
            if k >= warmup_scans and v in last and last[v] != i:
                switches += 1
            last[v] = i
        if k >= warmup_scans:
            errors.extend(d[r, c] for r, c in pairs)
            fp.append(len(ids) - len(pairs))
            fn.append(len(s.truth_id) - len(pairs))
    mean = lambda a: float(np.mean(a)) if len(a) else float("nan")  # noqa: E731
    return Score(mean(errors), mean(fp), mean(fn), switches)


# ----------------------------------------------------------------------------- main


def _p95(a: list[float]) -> float:
    return float(np.percentile(a, 95)) if a else float("nan")


def bench_size(n: int, window_s: float, budget_s: float, seed: int, with_stonesoup: bool) -> dict:
    config = TrackerConfig()
    _log(f"[{n} vehicles] traffic and detections ...")
    scans = make_scans(n, window_s, seed)
    k_det = np.mean([len(s.z) for s in scans])
    warm = int(round(WARMUP_S / SCAN_DT_S))
    _log(f"[{n} vehicles] {len(scans)} scans, {k_det:.0f} detections a scan; ours ...")
    ours = run_ours(scans, config)
    full = score(scans, ours, len(scans), warm)
    row = {"vehicles": n, "scans": len(scans), "detections_per_scan": round(float(k_det), 1),
           "ours_ms_full": float(np.mean(ours.ms)), "ours_p95_ms_full": _p95(ours.ms),
           "ours_cpu_ms_full": float(np.mean(ours.cpu_ms)),
           "ours_err_m_full": full.err_m, "ours_false_full": full.false_tracks,
           "ours_missed_full": full.missed, "ours_switches_full": full.switches}
    if not with_stonesoup:
        return row
    _log(f"[{n} vehicles] stone soup (budget {budget_s:.0f} s) ...")
    ss = run_stonesoup(scans, config, budget_s)
    m = len(ss.ms)
    warm_m = min(warm, m // 2)  # a window cut short keeps its second half for the errors
    s_ours, s_ss = score(scans, ours, m, warm_m), score(scans, ss, m, warm_m)
    ours_ms = float(np.mean(ours.ms[:m]))
    row.update({"stonesoup_scans": m, "stonesoup_cut_short": ss.stopped_early, "warmup_scans": warm_m,
                "ours_ms": ours_ms, "ours_p95_ms": _p95(ours.ms[:m]),
                "ratio": float(np.mean(ss.ms)) / ours_ms,
                "stonesoup_ms": float(np.mean(ss.ms)), "stonesoup_p95_ms": _p95(ss.ms),
                "ours_cpu_ms": float(np.mean(ours.cpu_ms[:m])), "stonesoup_cpu_ms": float(np.mean(ss.cpu_ms)),
                "cpu_ratio": float(np.mean(ss.cpu_ms)) / max(float(np.mean(ours.cpu_ms[:m])), 1e-9)})
    for who, sc in (("ours", s_ours), ("stonesoup", s_ss)):
        row.update({f"{who}_err_m": sc.err_m, f"{who}_false": sc.false_tracks, f"{who}_missed": sc.missed,
                    f"{who}_switches": sc.switches})
    return row


def _table(rows: list[dict]) -> str:
    cols = [("vehicles", "vehicles", "{:>8}"), ("det/scan", "detections_per_scan", "{:>8.0f}"),
            ("|scans", "scans", "{:>6}"), ("ms", "ours_ms_full", "{:>7.2f}"),
            ("p95", "ours_p95_ms_full", "{:>7.2f}"), ("cpu", "ours_cpu_ms_full", "{:>6.2f}"),
            ("err_m", "ours_err_m_full", "{:>6.2f}"), ("false", "ours_false_full", "{:>5.1f}"),
            ("miss", "ours_missed_full", "{:>5.1f}"), ("sw", "ours_switches_full", "{:>4}"),
            ("|common", "stonesoup_scans", "{:>7}"), ("ours_ms", "ours_ms", "{:>7.2f}"),
            ("SS_ms", "stonesoup_ms", "{:>9.1f}"), ("SS_p95", "stonesoup_p95_ms", "{:>9.1f}"),
            ("ratio", "ratio", "{:>6.0f}"), ("cpu_r", "cpu_ratio", "{:>6.0f}"),
            ("err_m", "ours_err_m", "{:>6.2f}"),
            ("SS_err", "stonesoup_err_m", "{:>6.2f}"),
            ("false", "ours_false", "{:>5.1f}"), ("SS_fal", "stonesoup_false", "{:>6.1f}"),
            ("miss", "ours_missed", "{:>5.1f}"), ("SS_mis", "stonesoup_missed", "{:>6.1f}"),
            ("sw", "ours_switches", "{:>4}"), ("SS_sw", "stonesoup_switches", "{:>5}")]
    widths = [len(f.format(0)) for _, _, f in cols]
    head = " ".join(h.rjust(w) for (h, _, _), w in zip(cols, widths, strict=True))
    lines = ["ours over the whole window | ours and Stone Soup (SS) over the scans Stone Soup finished", head,
             "-" * len(head)]
    for r in rows:
        cells = []
        for (_, key, fmt), w in zip(cols, widths, strict=True):
            v = r.get(key)
            missing = v is None or (isinstance(v, float) and not np.isfinite(v))
            cell = "-".rjust(w) if missing else fmt.format(v)
            if key == "stonesoup_scans" and r.get("stonesoup_cut_short"):
                cell = (str(v) + "*").rjust(w)
            cells.append(cell)
        lines.append(" ".join(cells))
    lines += ["",
              "ms, p95: wall time per scan (ms); cpu: process CPU time per scan (ms), the steadier figure",
              "on a busy machine. ratio = SS_ms / ours_ms on the common scans, cpu_r the same in CPU time.",
              "'*': Stone Soup's budget was spent and the window cut short. err_m: mean position error of",
              f"confirmed tracks matched to truth within {MATCH_M:.0f} m after the warm-up "
              f"({WARMUP_S:.0f} s, or half a window cut", "short); false / miss: unmatched tracks / vehicles "
              "per scan; sw: id switches after the warm-up."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.tracker", description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default=",".join(str(s) for s in SIZES),
                        help="vehicle counts, comma-separated")
    parser.add_argument("--window-s", type=float, default=WINDOW_S, help="traffic window (s)")
    parser.add_argument("--budget-s", type=float, default=BUDGET_S, help="Stone Soup budget per size (s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-stonesoup", action="store_true", help="run only ours")
    args = parser.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    with_ss = not args.no_stonesoup
    if with_ss:
        try:
            import stonesoup  # noqa: F401
        except ImportError:
            _log("stonesoup is not installed (pip install '.[bench]'); running ours only")
            with_ss = False
    rows = [bench_size(n, args.window_s, args.budget_s, args.seed, with_ss) for n in sizes]
    print(_table(rows))
    keys = ("ours_ms", "stonesoup_ms", "ours_err_m", "stonesoup_err_m", "ours_p95_ms", "stonesoup_p95_ms",
            "ratio", "stonesoup_scans", "stonesoup_cut_short", "scans", "ours_switches", "stonesoup_switches",
            "ours_ms_full", "ours_p95_ms_full", "ours_err_m_full", "ours_switches_full", "ours_cpu_ms",
            "stonesoup_cpu_ms", "cpu_ratio", "ours_cpu_ms_full")
    out = {"sizes": {str(r["vehicles"]): {k: _round(r[k]) for k in keys if k in r} for r in rows}}
    print(json.dumps(out))
    return 0


def _round(v):
    if isinstance(v, float):
        return round(v, 4) if np.isfinite(v) else None  # JSON has no NaN
    return v


if __name__ == "__main__":
    sys.exit(main())
