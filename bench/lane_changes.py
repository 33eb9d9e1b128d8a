"""Lane-change and weaving detection of the ``default`` profile through the real estimation chain.

    python -m bench.lane_changes [--seeds 40] [--normal 40] [--noise-scale 1.0] [--profile default]
                                 [--behaviours default] [--conversion paper|ground]
                                 [--timing-scale 0.6,0.8,1,1.25,1.5]
    python -m bench.lane_changes --limit [--seeds 200] [--conversion paper|ground]
    python -m bench.lane_changes --calibrate [--normal 96]

Chain per run (the paper's, Sections 2-3; as bench.table1): two UAVs on the orbits of ERRATA point 12
measure the vehicle at 2 Hz with the paper's noise, each UAV's detections are converted to the ground plane
(``--conversion``: ``paper``, eq. 5, for the ``paper`` profile; ``ground``, the ground constraint of the
project's chain, payload.maths.ground_constraint, otherwise and for ``--limit``; printed and in the JSON)
and its ground-plane measurements feed a Singer
Kalman filter, the two tracks are fused by Covariance Intersection and the fused track is RTS-smoothed;
the smoothed states and covariances go to groundlink.recognition.recognise.

Reported: the share of ``weaving`` runs (Section 6.3, at 12 m/s and at 18 m/s, scenario and noise seeded
per run) flagged ``worrying`` within 15 s of the manoeuvre's start, its latency, and the lane-change
events (runs of '2' / '7') and worrying alerts per vehicle-hour on ``normal_drive`` (ordinary lane
changes, turns, stops at lights; no manoeuvre of interest). Last line: one JSON object.

``--timing-scale`` (one scale or a comma-separated list) runs weaves quicker or slower than Section 6.3's
(:func:`scaled_timing`: the out-and-back dwell, 4 s, and the gap before the other side, 3.5 s, times the
scale; each lane change still lasts 2 s), the detection window stretched to the weave's end + 1.5 s when it
outlasts 15 s: how detection falls off away from the paper's timings (one row per scale and speed).

``--calibrate`` measures the default detectors' noise scales on normal traffic (:func:`calibrate`): the
profile's ``error_inflation`` and the behaviour library's ``weave_*`` noise model.

``--limit`` measures what any linear detector can get from the smoothed track: one weaving truth (no
abrupt change), many noise seeds; the mean smoothed lateral offset is the signal the track carries (the
smoother's response to the lane changes), the seeds' scatter about it the noise (its std and
autocorrelation); the signal-to-noise ratio of the best linear detector that knows the signal exactly
(generalised matched filter, ``sqrt(d^T P d)``, P the inverse noise covariance with the road's unknown
offset and tilt projected out; Kay 1998, Vol. II, ch. 4 and 7) for the first out-and-back alone and for
the whole weave, on positions and on positions + velocities + accelerations; and the bound from the raw
ground-plane measurements of both UAVs (white, independent, baseline known).

Figures, with the command, machine and date of each run, and their history: docs/benchmarks.md
(bench.lane_changes).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass

import numpy as np

from bench.table1 import CONVERSIONS, FIRST_STEP, fuse, ground_measurements, kalman_track, smooth
from groundlink.recognition import recognise
from payload.maths.singer import singer_process_noise, singer_transition
from sitl.paper_series import measure
from sitl.traffic.scenarios import normal_drive, uavs, weaving
from sitl.traffic.truth import Trajectory


@dataclass(frozen=True)
class Estimated:
    """Smoothed fused estimates of runs of equal length: t_s (K,), states (n, K, 6), covs (n, K, 6, 6),
    from sample FIRST_STEP on (the filter's start)."""

    t_s: np.ndarray
    states: np.ndarray
    covs: np.ndarray

    @property
    def xy(self) -> np.ndarray:
        return self.states[..., [0, 3]]


def estimate(truths: list[Trajectory], noise_seeds: list[int], n_uavs: int = 2,
             noise_scale: float = 1.0, conversion: str = "ground") -> Estimated:
    """Two-UAV measurement, Kalman per UAV, CI fusion, RTS smoothing of each truth (all of one length);
    ``noise_scale`` multiplies the paper's sensor standard deviations (1: the paper's noise);
    ``conversion`` that of bench.table1.ground_measurements ("ground": the project's chain)."""
    F, Q = singer_transition(), singer_process_noise()
    specs = [dataclasses.replace(u, noise=dataclasses.replace(
        u.noise, sigma_range_m=u.noise.sigma_range_m * noise_scale,
        sigma_azimuth_rad=u.noise.sigma_azimuth_rad * noise_scale,
        sigma_elevation_rad=u.noise.sigma_elevation_rad * noise_scale)) for u in uavs(n_uavs)]
    pairs = list(zip(truths, noise_seeds, strict=True))
    per_uav = [[measure(tr, spec, np.random.default_rng([int(s), 104729, k])) for tr, s in pairs]
               for k, spec in enumerate(specs)]
    tracks = []
    for series in per_uav:
        z, R = ground_measurements(series, conversion)
        tracks.append(kalman_track(z, R, F, Q, 0.5))
    fused = tracks[0]
    for other in tracks[1:]:
        fused = fuse(fused, other)
    sm = smooth(fused, F, Q)
    return Estimated(truths[0].t_s[FIRST_STEP:], sm.x[:, FIRST_STEP:], sm.P[:, FIRST_STEP:])


def weaving_runs(n: int, speed_mps: float, first_seed: int = 0, noise_scale: float = 1.0,
                 conversion: str = "ground", **weaving_options) -> tuple[list[Trajectory], Estimated]:
    """``n`` seeded weaving scenarios (sitl.traffic.scenarios.weaving) through the chain."""
    truths = [weaving(first_seed + i, speed_mps=speed_mps, **weaving_options) for i in range(n)]
    return truths, estimate(truths, [first_seed + i for i in range(n)], noise_scale=noise_scale,
                            conversion=conversion)


def normal_runs(n: int, first_seed: int = 0, duration_s: float = 300.0,
                noise_scale: float = 1.0, conversion: str = "ground") -> tuple[list[Trajectory], Estimated]:
    """``n`` seeded normal drives (sitl.traffic.scenarios.normal_drive) through the chain."""
    truths = [normal_drive(first_seed + i, duration_s=duration_s) for i in range(n)]
    return truths, estimate(truths, [10_000 + first_seed + i for i in range(n)], noise_scale=noise_scale,
                            conversion=conversion)


def default_conversion(profile: str) -> str:
    """The conversion a setting uses: the paper's (eq. 5) for the ``paper`` profile, the ground constraint
    (the project's chain) for any other."""
    return "paper" if profile == "paper" else "ground"


def events(modes: np.ndarray, symbol: int) -> int:
    """Runs of one mode symbol."""
    x = (np.asarray(modes) == symbol).astype(int)
    return int((np.diff(np.concatenate([[0], x])) == 1).sum())


def worrying_times(rec, t_s: np.ndarray) -> np.ndarray:
    """Times at which a worrying behaviour is raised."""
    return np.array([t_s[k] for k, per in enumerate(rec.raised) if any(r.level == "worrying" for r in per)])


PAPER_LEFT_AT_S, PAPER_DWELL_S, PAPER_GAP_S, CHANGE_S, PAPER_ABRUPT_AT_S = 31.5, 4.0, 3.5, 2.0, 50.0
"""Section 6.3's weave (sitl.traffic.scenarios.weaving's defaults): left at 31.5 s, back 4 s later, right
3.5 s after that and back 4 s later, lane changes of 2 s, the abrupt one at 50 s."""


def scaled_timing(scale: float, within_s: float = 15.0) -> tuple[dict, float]:
    """Section 6.3's weave with its dwell (4 s) and gap (3.5 s) times ``scale``: the options of
    sitl.traffic.scenarios.weaving and the detection window after the start (``within_s``, stretched to
    the weave's end + the paper's 1.5 s slack when the weave outlasts it). The abrupt lane change stays at
    50 s unless the weave ends less than 5 s before (then 5 s after its end, as in the paper's 45 s / 50 s).

    Raises:
        ValueError: a scale <= 0.
    """
    if not scale > 0:
        raise ValueError(f"timing_scale={scale!r}: must be > 0")
    dwell, gap = PAPER_DWELL_S * scale, PAPER_GAP_S * scale
    right = PAPER_LEFT_AT_S + dwell + gap
    end = right + dwell + CHANGE_S
    slack = within_s - (PAPER_DWELL_S * 2 + PAPER_GAP_S + CHANGE_S)
    opts = {"left_at_s": PAPER_LEFT_AT_S, "right_at_s": right, "back_after_s": dwell,
            "abrupt_at_s": max(PAPER_ABRUPT_AT_S, end + 5.0)}
    return opts, max(within_s, end - PAPER_LEFT_AT_S + slack)


def measure_weaving(n: int, speed_mps: float, profile="default", behaviours="default",
                    start_s: float = 31.5, within_s: float = 15.0, noise_scale: float = 1.0,
                    conversion: str = "ground", timing_scale: float = 1.0) -> dict:
    opts, within_s = scaled_timing(timing_scale, within_s)
    _, est = weaving_runs(n, speed_mps, noise_scale=noise_scale, conversion=conversion, **opts)
    hits, lat = 0, []
    for i in range(n):
        rec = recognise(est.t_s, est.xy[i], profile, behaviours, est.states[i], est.covs[i])
        w = worrying_times(rec, est.t_s)
        w = w[(w >= start_s) & (w <= start_s + within_s)]
        if w.size:
            hits += 1
            lat.append(float(w[0] - start_s))
    return {"speed_mps": speed_mps, "timing_scale": timing_scale, "within_s": within_s, "runs": n,
            "detection_rate": hits / n, "latency_s": float(np.median(lat)) if lat else None}


def measure_normal(n: int, profile="default", behaviours="default", duration_s: float = 300.0,
                   noise_scale: float = 1.0, conversion: str = "ground") -> dict:
    truths, est = normal_runs(n, duration_s=duration_s, noise_scale=noise_scale, conversion=conversion)
    alarms = lcs = true_lcs = 0
    for i in range(n):
        rec = recognise(est.t_s, est.xy[i], profile, behaviours, est.states[i], est.covs[i])
        w = worrying_times(rec, est.t_s)
        alarms += int(w.size and (1 + (np.diff(w) > 15.0).sum()))  # alerts 15 s apart count once
        lcs += events(rec.modes, 2) + events(rec.modes, 7)
        lab = truths[i].labels
        starts = (lab[1:] != lab[:-1]) & np.isin(lab[1:], ["lane_change_left", "lane_change_right"])
        true_lcs += int(starts.sum())
    hours = n * (est.t_s[-1] - est.t_s[0]) / 3600.0
    return {"runs": n, "hours": round(hours, 3), "worrying_per_hour": alarms / hours,
            "lane_change_events_per_hour": lcs / hours, "true_lane_changes_per_hour": true_lcs / hours}


def information_limit(n: int = 200, heading_rad: float = 0.3, conversion: str = "ground") -> dict:
    """SNR of the ideal linear weave detector on the smoothed track (module docstring, ``--limit``)."""
    tr = weaving(0, abrupt_at_s=None, heading_rad=heading_rad)
    est = estimate([tr] * n, list(range(n)), conversion=conversion)
    nv = np.array([-np.sin(heading_rad), np.cos(heading_rad)])
    lat = (est.xy - tr.pos[FIRST_STEP]) @ nv
    vl = est.states[..., [1, 4]] @ nv
    al = est.states[..., [2, 5]] @ nv
    t = est.t_s

    def idx(x: float) -> int:
        return int(np.argmin(np.abs(t - x)))

    def snr(feats, t0: float, t1: float) -> float:
        a, b = idx(t0), idx(t1)
        X = np.concatenate([f[:, a:b] for f in feats], axis=1)
        d = X.mean(axis=0)
        R = np.cov((X - d).T)
        R += 1e-4 * np.trace(R) / R.shape[0] * np.eye(R.shape[0])
        Ri = np.linalg.inv(R)
        L = b - a
        N = np.zeros((X.shape[1], 2))
        N[:L, 0], N[:L, 1] = 1.0, np.arange(L) * 0.5  # the road's offset and tilt (positions) ...
        if len(feats) > 1:
            N[L:2 * L, 1] = 1.0  # ... and the tilt's velocity
        P = Ri - Ri @ N @ np.linalg.inv(N.T @ Ri @ N) @ N.T @ Ri
        return float(np.sqrt(d @ P @ d))

    resid = lat - lat.mean(axis=0)
    mid = resid[:, 20:-20]
    ac = [float(np.mean(mid[:, :-j] * mid[:, j:]) / np.mean(mid * mid)) for j in range(1, 9)]
    truth_lat = (tr.pos - tr.pos[FIRST_STEP]) @ nv
    info = 0.0
    for spec in uavs(2):
        z, R = ground_measurements([measure(tr, spec, None)], conversion)
        info = info + np.einsum("i,kij,j->k", nv, np.linalg.inv(R[0]), nv)
    sl = slice(idx(26.0) + FIRST_STEP, idx(50.0) + FIRST_STEP)
    return {
        "runs": n,
        "conversion": conversion,
        "truth_peaks_m": [3.5, -3.5],
        "smoothed_mean_peaks_m": [round(float(lat.mean(0)[idx(30):idx(38)].max()), 2),
                                  round(float(lat.mean(0)[idx(38):idx(46)].min()), 2)],
        "noise_std_m": round(float(resid.std()), 3),
        "noise_autocorrelation_0.5_to_4s": [round(a, 2) for a in ac],
        "snr_first_out_and_back_pos": round(snr([lat], 26.0, 40.0), 2),
        "snr_first_out_and_back_pos_vel_acc": round(snr([lat, vl, al], 26.0, 40.0), 2),
        "snr_whole_weave_pos": round(snr([lat], 26.0, 50.0), 2),
        "snr_whole_weave_pos_vel_acc": round(snr([lat, vl, al], 26.0, 50.0), 2),
        "snr_whole_weave_raw_bound": round(float(np.sqrt((truth_lat[sl] ** 2 * info[sl]).sum())), 2),
    }


def calibrate(n: int = 96, profile: str = "default", behaviours: str = "default", conversion: str = "ground",
              duration_s: float = 300.0) -> dict:
    """The noise scales of the default detectors on normal traffic through the chain (``--calibrate``).

    On the samples whose whole window is ordinary driving in the truth (cruise / accelerate / decelerate: no
    lane change, turn or stop): the std of the lateral step's z with inflation 1 (the profile's
    ``error_inflation``, c, groundlink.maths.lateral) and the std of the joint weave z
    (groundlink.maths.weave, before the gates) in units of the library's ``weave_sigma_m`` (1 when it is
    calibrated); and the smoothed lateral error's std and its Gaussian correlation time fitted to the
    autocorrelation at 2 s (``weave_correlation_s``).
    """
    from numpy.lib.stride_tricks import sliding_window_view

    from groundlink.behaviours import load_library
    from groundlink.maths.lateral import lateral_steps
    from groundlink.maths.weave import weave_evidence, weave_filter
    from groundlink.profile import load_profile

    lc = load_profile(profile).lane_change
    fp = load_library(behaviours).features
    half = lc.window_samples // 2
    nw = 46
    wf = weave_filter(nw, 0.5, fp.weave_sigma_m, fp.weave_correlation_s, fp.weave_period_s, fp.weave_gap_s,
                      fp.weave_spread_s, fp.weave_change_s, fp.weave_post_s, fp.weave_blur_s)
    truths, est = normal_runs(n, duration_s=duration_s, conversion=conversion)
    zs, wz, lat = [], [], []
    for i, tr in enumerate(truths):
        x, P = est.states[i], est.covs[i]
        lab = tr.labels[FIRST_STEP:]
        bad = ~np.isin(lab, ["cruise", "accelerate", "decelerate"])
        ev = lateral_steps(x[:, [0, 3]], P[:, [0, 3]][:, :, [0, 3]], half, lc.exclude_samples, lc.gap_samples,
                           lc.side_samples, 1.0, lc.position_sigma_m, P[:, [1, 4]][:, :, [1, 4]],
                           lc.error_correlation_s, 0.5)
        badc = np.convolve(bad, np.ones(2 * half + 1), mode="same") > 0
        zs.append(ev.z[~badc & np.isfinite(ev.z)])
        win = sliding_window_view(x[:, [0, 3]], (nw, 2))[:, 0]
        clean = ~sliding_window_view(bad, nw).any(axis=1)
        wz.append(weave_evidence(win[clean], wf)[0])
        err = x[:, [0, 3]] - tr.pos[FIRST_STEP:]
        v = x[:, [1, 4]]
        nv = np.stack([-v[:, 1], v[:, 0]], 1) / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
        e = np.where(bad, np.nan, np.einsum("kc,kc->k", err, nv))
        lat.append(e)
    z, w = np.concatenate(zs), np.concatenate(wz)
    e = np.concatenate([a - np.nanmean(a) for a in lat])
    ok = np.isfinite(e[:-4]) & np.isfinite(e[4:])
    rho2 = float(np.mean(e[:-4][ok] * e[4:][ok]) / np.nanmean(e**2))
    return {"runs": n, "conversion": conversion, "samples": int(z.size), "windows": int(w.size),
            "step_z_std_c1": round(float(z.std()), 3), "weave_z_std": round(float(w.std()), 3),
            "lateral_error_std_m": round(float(np.nanstd(e)), 3),
            "lateral_autocorrelation_2s": round(rho2, 3),
            "gaussian_correlation_s": round(2.0 / np.sqrt(-2.0 * np.log(rho2)), 2) if 0 < rho2 < 1 else None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--normal", type=int, default=40)
    ap.add_argument("--profile", default="default")
    ap.add_argument("--behaviours", default="default")
    ap.add_argument("--noise-scale", type=float, default=1.0,
                    help="multiplies the paper's sensor standard deviations (1: the paper's noise)")
    ap.add_argument("--conversion", choices=CONVERSIONS, default=None,
                    help="detection to ground plane (bench.table1.ground_measurements); default: paper for "
                         "--profile paper, ground (the project's chain) otherwise")
    ap.add_argument("--timing-scale", default="1",
                    help="weave dwell and gap times this (comma-separated: a row each; 1: Section 6.3)")
    ap.add_argument("--limit", action="store_true", help="measure the information limit instead")
    ap.add_argument("--calibrate", action="store_true",
                    help="measure the detectors' noise scales on --normal runs of normal traffic instead")
    a = ap.parse_args(argv)
    try:
        scales = [float(x) for x in a.timing_scale.split(",")]
        for sc in scales:
            scaled_timing(sc)
    except ValueError as e:
        ap.error(f"--timing-scale {a.timing_scale!r}: {e}")
    conv = a.conversion or default_conversion(a.profile)
    if a.limit:
        print(json.dumps(information_limit(a.seeds, conversion=conv)))
        return 0
    if a.calibrate:
        print(json.dumps(calibrate(a.normal, a.profile, a.behaviours, conv)))
        return 0
    ns = a.noise_scale
    out = {"noise_scale": ns, "conversion": conv,
           "weaving": [measure_weaving(a.seeds, v, a.profile, a.behaviours, noise_scale=ns, conversion=conv,
                                       timing_scale=sc) for sc in scales for v in (12.0, 18.0)],
           "normal": measure_normal(a.normal, a.profile, a.behaviours, noise_scale=ns, conversion=conv)}
    print(f"conversion: {conv}")
    for row in out["weaving"]:
        print(f"weaving x{row['timing_scale']:g} at {row['speed_mps']:4.1f} m/s: flagged worrying within "
              f"{row['within_s']:g} s in "
              f"{row['detection_rate']:.0%} of {row['runs']} runs, median latency {row['latency_s']} s")
    nr = out["normal"]
    print(f"normal traffic ({nr['hours']} vehicle-h): {nr['worrying_per_hour']:.1f} worrying alerts/h, "
          f"{nr['lane_change_events_per_hour']:.1f} lane-change events/h "
          f"(true lane changes {nr['true_lane_changes_per_hour']:.1f}/h)")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
