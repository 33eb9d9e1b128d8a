"""The paper's Table 1, measured: Kalman tracking per UAV, CI fusion, smoothing of the fused track.

    python -m bench.table1 [--seeds 20] [--sigma-m 1.3] [--out out/table1] [--conversion paper|ground]

For each seed: the ``paper`` town route (sitl.paper_series), two UAVs on the station-keeping
orbit of ERRATA point 12 with the paper's noise, each measuring range/azimuth/elevation at 2 Hz.
Per UAV the measurements are converted to the ground plane (eq. 5-6, debiased; ``--conversion ground``:
the project's chain instead conditions the 3D conversion on the target's known height below the UAV,
payload.maths.ground_constraint, see :func:`ground_measurements`) and tracked by
the Singer Kalman filter (eq. 1-9, initialised from the first three measurements, eq. 7); the two
tracks are fused by Covariance Intersection at every step (eq. 12-13, trace criterion) and the
fused track is smoothed (Rauch-Tung-Striebel over the fused estimates, ERRATA point 8). All seeds
run at once as one batch of tracks in the batched filter.

Errors are |x error| and |y error| against truth. "mean" is the per-run mean averaged over
seeds, "max" the per-run maximum averaged over seeds (the paper reports one run); the worst
run's maximum is printed beside it. Consistency of the trackers is the average NEES of the
six-state estimate over the seeds at each step, against the two-sided 95% chi-square bounds
for ``seeds * 6`` degrees of freedom (Bar-Shalom, Li, Kirubarajan 2001, Sec. 5.4.2).

Last line: one JSON object with ``kf1_mean, kf1_max, kf2_mean, kf2_max, ci_mean, ci_max,
smoothed_mean, smoothed_max`` ([x, y] metres), ``nees_mean``, ``nees_in_bounds``, ``seeds``.

Figures, with the command, machine and date of each run, and their history: docs/benchmarks.md
(bench.table1).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from groundlink.maths.smoothing import rts_smooth
from payload.maths.fusion import covariance_intersection_pairs
from payload.maths.ground_constraint import DEFAULT_SIGMA_HEIGHT_M, spherical_to_ground_constrained
from payload.maths.kalman import kalman_predict, kalman_update, nees
from payload.maths.measurement import spherical_to_ground
from payload.maths.singer import (
    DEFAULT_ALPHA,
    DEFAULT_SIGMA_M,
    DEFAULT_T_S,
    initial_covariance,
    initial_state,
    position_matrix,
    singer_process_noise,
    singer_transition,
)
from sitl.paper_series import MeasurementSeries, paper_measurements

PAPER_TABLE1 = {  # ERRATA point 13: (x, y) metres
    "kf1": ((3.63, 2.89), (16.25, 13.80)),
    "kf2": ((3.48, 2.89), (16.25, 13.25)),
    "ci": ((3.11, 2.35), (13.57, 10.89)),
    "smoothed": ((1.64, 1.57), (8.41, 7.77)),
}
ROW_NAMES = {
    "kf1": "Kalman tracker (UAV1)",
    "kf2": "Kalman tracker (UAV2)",
    "ci": "Cov. Intersection",
    "smoothed": "Smoothing with CI",
}
FIRST_STEP = 2  # the filter starts at the third measurement (eq. 7)
CONVERSIONS = ("paper", "ground")
"""Detection-to-ground-plane conversions of :func:`ground_measurements`."""
GROUND_Z_M = 0.0  # the paper series' ground (sitl.paper_series.measure's ground_z_m)


@dataclass(frozen=True)
class Tracks:
    """Estimates of ``n`` runs over ``K`` steps: ``x`` (n, K, 6), ``P`` (n, K, 6, 6)."""

    x: np.ndarray
    P: np.ndarray


def ground_measurements(series: list[MeasurementSeries], conversion: str = "paper",
                        ground_z_m: float = GROUND_Z_M) -> tuple[np.ndarray, np.ndarray]:
    """Stack one UAV's series over runs: z (n, K, 2) ENU ground-plane positions, R (n, K, 2, 2).

    ``conversion`` (:data:`CONVERSIONS`): ``"paper"`` is eq. 5-6 (debiased), the detection's vertical
    coordinate dropped; ``"ground"`` conditions the 3D converted detection on the target being on the
    ground at ENU z = ``ground_z_m`` (payload.maths.ground_constraint: height above the ground = UAV z -
    ground z, sigma_height_m = DEFAULT_SIGMA_HEIGHT_M); sitl.paper_series.measure puts the target at
    ``ground_z_m = 0``.
    """
    if conversion not in CONVERSIONS:
        raise ValueError(f"conversion={conversion!r}: not one of {', '.join(CONVERSIONS)}")
    zs, Rs = [], []
    for s in series:
        k = len(s.t_s)
        sig = (s.range_m, s.azimuth_rad, s.elevation_rad, np.full(k, s.noise.sigma_range_m),
               np.full(k, s.noise.sigma_azimuth_rad), np.full(k, s.noise.sigma_elevation_rad))
        if conversion == "paper":
            offset, cov = spherical_to_ground(*sig, method="debiased")
        else:
            offset, cov = spherical_to_ground_constrained(
                *sig, height_above_ground_m=s.uav_pos_enu[:, 2] - ground_z_m,
                sigma_height_m=DEFAULT_SIGMA_HEIGHT_M, method="debiased")
        zs.append(s.uav_pos_enu[:, :2] + offset)
        Rs.append(cov)
    return np.stack(zs), np.stack(Rs)


def kalman_track(z: np.ndarray, R: np.ndarray, F: np.ndarray, Q: np.ndarray, T: float) -> Tracks:
    """Singer Kalman filter of each run (eq. 7-9), all runs as one batch; steps before the third are NaN."""
    n, K, _ = z.shape
    H = position_matrix()
    xs = np.full((n, K, 6), np.nan)
    Ps = np.full((n, K, 6, 6), np.nan)
    x = initial_state(z[:, :FIRST_STEP + 1], T)
    sigma_x = np.sqrt(np.trace(R[:, FIRST_STEP], axis1=-2, axis2=-1) / 2.0)
    P = np.stack([initial_covariance(float(s), T) for s in sigma_x])
    xs[:, FIRST_STEP], Ps[:, FIRST_STEP] = x, P
    for k in range(FIRST_STEP + 1, K):
        x, P = kalman_predict(x, P, F, Q)
        x, P, _, _ = kalman_update(x, P, z[:, k], R[:, k], H)
        xs[:, k], Ps[:, k] = x, P
    return Tracks(xs, Ps)


def fuse(a: Tracks, b: Tracks) -> Tracks:
    """Covariance Intersection of the two UAVs' estimates at every step (eq. 12-13, trace)."""
    n, K, d = a.x.shape
    sl = slice(FIRST_STEP, K)
    xa, Pa = a.x[:, sl].reshape(-1, d), a.P[:, sl].reshape(-1, d, d)
    xb, Pb = b.x[:, sl].reshape(-1, d), b.P[:, sl].reshape(-1, d, d)
    x, P, _ = covariance_intersection_pairs(xa, Pa, xb, Pb, criterion="trace")
    xs = np.full_like(a.x, np.nan)
    Ps = np.full_like(a.P, np.nan)
    xs[:, sl] = x.reshape(n, K - FIRST_STEP, d)
    Ps[:, sl] = P.reshape(n, K - FIRST_STEP, d, d)
    return Tracks(xs, Ps)


def smooth(t: Tracks, F: np.ndarray, Q: np.ndarray) -> Tracks:
    """Fixed-interval RTS smoothing of the fused track (ERRATA point 8)."""
    sl = slice(FIRST_STEP, t.x.shape[1])
    x_s, P_s = rts_smooth(t.x[:, sl], t.P[:, sl], F, Q)
    xs, Ps = np.full_like(t.x, np.nan), np.full_like(t.P, np.nan)
    xs[:, sl], Ps[:, sl] = x_s, P_s
    return Tracks(xs, Ps)


def abs_errors(t: Tracks, truth_pos: np.ndarray) -> np.ndarray:
    """|x error|, |y error| per run and step from the first filtered step: (n, K', 2)."""
    return np.abs(t.x[:, FIRST_STEP:, [0, 3]] - truth_pos[:, FIRST_STEP:])


def consistency(t: Tracks, truth_state: np.ndarray, level: float = 0.95) -> tuple[float, float, np.ndarray]:
    """Average NEES over runs per step, its mean, and the share of steps inside the chi-square bounds."""
    n = t.x.shape[0]
    e = nees(t.x[:, FIRST_STEP:], t.P[:, FIRST_STEP:], truth_state[:, FIRST_STEP:])  # (n, K')
    anees = e.mean(axis=0)
    lo, hi = chi2.ppf([(1 - level) / 2, (1 + level) / 2], df=6 * n) / n
    inside = float(np.mean((anees >= lo) & (anees <= hi)))
    return float(anees.mean()), inside, anees


def plot(path: Path, truth_pos: np.ndarray, rows: dict[str, Tracks], z1: np.ndarray, z2: np.ndarray) -> None:
    """Trajectory of run 0 with the estimates (Figure 7) and the covariance ellipses of the last
    four steps (Figure 8)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(15, 6.5), gridspec_kw={"width_ratios": [1.6, 1]})
    ax.plot(z1[0, :, 0], z1[0, :, 1], ".", ms=2, color="0.7", label="UAV1 measurements")
    ax.plot(truth_pos[0, :, 0], truth_pos[0, :, 1], "k-", lw=2, label="truth")
    styles = {"kf1": ("tab:blue", "-"), "kf2": ("tab:orange", "-"), "ci": ("tab:green", "-"),
              "smoothed": ("tab:red", "--")}
    for key, tr in rows.items():
        c, ls = styles[key]
        ax.plot(tr.x[0, :, 0], tr.x[0, :, 3], ls, color=c, lw=1, label=ROW_NAMES[key])
    ax.set_aspect("equal")
    ax.set_xlabel("x East (m)")
    ax.set_ylabel("y North (m)")
    ax.set_title("Ground vehicle tracked by two UAVs (seed 0), cf. Figure 7")
    ax.legend(loc="best", fontsize=8)
    K = truth_pos.shape[1]
    for k in range(K - 4, K):
        ax2.plot(*truth_pos[0, k], "k+", ms=10)
        for key, tr in rows.items():
            mean = tr.x[0, k, [0, 3]]
            cov = tr.P[0, k][np.ix_([0, 3], [0, 3])]
            vals, vecs = np.linalg.eigh(cov)
            angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
            w, h = 2 * 2.0 * np.sqrt(vals[::-1])  # 2-sigma ellipse, major axis first
            ax2.add_patch(Ellipse(mean, w, h, angle=angle, fill=False, color=styles[key][0], lw=1.2,
                                  label=ROW_NAMES[key] if k == K - 4 else None))
            ax2.plot(*mean, ".", color=styles[key][0])
    ax2.set_aspect("equal")
    ax2.autoscale_view()
    ax2.set_xlabel("x East (m)")
    ax2.set_ylabel("y North (m)")
    ax2.set_title("2-sigma covariance ellipses, last four steps (cf. Figure 8)")
    ax2.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(seeds: int, sigma_m: float, T: float = DEFAULT_T_S, alpha: float = DEFAULT_ALPHA,
        progress=None, conversion: str = "paper") -> dict:
    """Measure Table 1 over ``seeds`` runs; returns the figures and the per-run arrays for plotting.

    ``conversion``: that of :func:`ground_measurements` ("paper": eq. 5-6, the reproduction)."""
    truths, series1, series2 = [], [], []
    for s in range(seeds):
        truth, (m1, m2) = paper_measurements(seed=s, n_uavs=2)
        truths.append(truth)
        series1.append(m1)
        series2.append(m2)
        if progress:
            progress(f"scenario {s + 1}/{seeds}")
    K = min(len(tr.t_s) for tr in truths)
    truths_pos = np.stack([tr.pos[:K] for tr in truths])
    truth_state = np.stack([np.column_stack([tr.pos[:K, 0], tr.vel[:K, 0], tr.acc[:K, 0],
                                             tr.pos[:K, 1], tr.vel[:K, 1], tr.acc[:K, 1]]) for tr in truths])
    dt = np.diff(truths[0].t_s[:K])
    if not np.allclose(dt, T):
        raise ValueError(f"scenario sampling {dt.min()}..{dt.max()} s differs from the filter's T={T} s")
    F, Q = singer_transition(T, alpha), singer_process_noise(T, alpha, sigma_m)
    z1, R1 = ground_measurements(series1, conversion)
    z2, R2 = ground_measurements(series2, conversion)
    z1, R1, z2, R2 = z1[:, :K], R1[:, :K], z2[:, :K], R2[:, :K]
    kf1 = kalman_track(z1, R1, F, Q, T)
    kf2 = kalman_track(z2, R2, F, Q, T)
    ci = fuse(kf1, kf2)
    sm = smooth(ci, F, Q)
    rows = {"kf1": kf1, "kf2": kf2, "ci": ci, "smoothed": sm}
    figures: dict = {}
    for key, tr in rows.items():
        err = abs_errors(tr, truths_pos)
        figures[f"{key}_mean"] = err.mean(axis=1).mean(axis=0).round(3).tolist()
        figures[f"{key}_max"] = err.max(axis=1).mean(axis=0).round(3).tolist()
        figures[f"{key}_worst"] = err.max(axis=(0, 1)).round(3).tolist()
    nees1, inside1, _ = consistency(kf1, truth_state)
    nees2, inside2, _ = consistency(kf2, truth_state)
    figures["nees_mean"] = round(nees1, 3)
    figures["nees_in_bounds"] = round(inside1, 3)
    figures["nees_uav2_mean"] = round(nees2, 3)
    figures["nees_uav2_in_bounds"] = round(inside2, 3)
    figures["seeds"] = seeds
    figures["sigma_m"] = sigma_m
    figures["conversion"] = conversion
    return {"figures": figures, "rows": rows, "truth_pos": truths_pos, "z1": z1, "z2": z2}


def format_table(f: dict) -> str:
    """The readable side-by-side table."""
    def pair(v) -> str:
        return f"({v[0]:5.2f}, {v[1]:5.2f})"

    lines = [
        f"Table 1 side by side: paper (one run of its Devizes route) vs groundwatch ({f['seeds']} seeds of "
        f"the paper-like town route, sigma_m = {f['sigma_m']} m/s^2, conversion "
        f"{f.get('conversion', 'paper')})",
        f"{'':24s} {'paper mean':>16s} {'ours mean':>16s} {'paper max':>16s} {'ours max':>16s} "
        f"{'ours worst max':>16s}",
    ]
    for key, name in ROW_NAMES.items():
        pm, px = PAPER_TABLE1[key]
        lines.append(f"{name:24s} {pair(pm):>16s} {pair(f[key + '_mean']):>16s} {pair(px):>16s} "
                     f"{pair(f[key + '_max']):>16s} {pair(f[key + '_worst']):>16s}")
    lines.append("")
    lines.append(f"{'ratio':24s} {'paper (x, y)':>16s} {'ours (x, y)':>16s}")
    for num, den, label in (("ci", "kf1", "CI / KF(UAV1)"), ("smoothed", "kf1", "smoothed / KF(UAV1)"),
                            ("ci", "kf2", "CI / KF(UAV2)"), ("smoothed", "kf2", "smoothed / KF(UAV2)")):
        pr = np.divide(PAPER_TABLE1[num][0], PAPER_TABLE1[den][0])
        ours = np.divide(f[num + "_mean"], f[den + "_mean"])
        lines.append(f"{label:24s} {pair(pr):>16s} {pair(ours):>16s}")
    lines.append("")
    lines.append(f"Tracker consistency (6-state NEES averaged over {f['seeds']} runs, 95% chi2 bounds):")
    for uav, key in (("UAV1", "nees"), ("UAV2", "nees_uav2")):
        lines.append(f"  {uav}: mean {f[key + '_mean']:.2f} (ideal 6), "
                     f"{100 * f[key + '_in_bounds']:.1f}% of steps inside the bounds")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.table1", description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=20, help="number of seeded runs (default 20)")
    parser.add_argument("--sigma-m", type=float, default=DEFAULT_SIGMA_M,
                        help=f"Singer acceleration standard deviation, m/s^2 (default {DEFAULT_SIGMA_M})")
    parser.add_argument("--out", type=Path, default=Path("out/table1"),
                        help="directory for the PNG (default out/table1)")
    parser.add_argument("--conversion", choices=CONVERSIONS, default="paper",
                        help="detection to ground plane: paper (eq. 5-6, default) or ground (the ground "
                             "constraint of the project's chain)")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds={args.seeds}: must be >= 1")

    def progress(msg: str) -> None:
        print(f"[table1] {msg}", file=sys.stderr, flush=True)

    result = run(args.seeds, args.sigma_m, progress=progress, conversion=args.conversion)
    f = result["figures"]
    png = args.out / "table1_trajectory.png"
    plot(png, result["truth_pos"], result["rows"], result["z1"], result["z2"])
    print(format_table(f))
    print(f"trajectory plot: {png}")
    keys = ("kf1_mean", "kf1_max", "kf2_mean", "kf2_max", "ci_mean", "ci_max", "smoothed_mean",
            "smoothed_max", "nees_mean", "nees_in_bounds", "seeds", "conversion")
    print(json.dumps({k: f[k] for k in keys}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
