"""Kalman filter throughput: the batched filter (payload.maths.kalman) against a loop of filterpy filters.

Run from the repository root:  ``.venv/bin/python -m bench.filter_throughput``

For n = 10, 100, 1,000 and 10,000 tracks, both sides run the same scans on the same data (the
Singer model of eq. 1-3 at the paper's T = 0.5 s, alpha = 0.6; one ground-plane measurement a
track a scan with its own 2x2 covariance): one scan is a predict (eq. 8) and an update (eq. 9,
Joseph form on both sides) of every track. The time of one scan is the median over the timed
scans. filterpy runs fewer scans at the large sizes to keep the whole bench under a minute;
the first scan of each side is a warm-up and is not timed. The two sides' states are compared
after the scans both ran, so the table also shows they computed the same thing.

Prints a table, then as its last line one JSON object ``{"speedup": {"10": r, ...}}``.
Progress goes to stderr.

Figures, with the command, machine and date of each run, and their history: docs/benchmarks.md
(bench.filter_throughput).
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
from filterpy.kalman import KalmanFilter

from payload.maths.kalman import kalman_predict, kalman_update
from payload.maths.singer import initial_covariance, position_matrix, singer_process_noise, singer_transition

SIZES = (10, 100, 1_000, 10_000)
BATCH_SCANS = 60
FILTERPY_TRACK_SCANS = 100_000  # filterpy scans = max(3, this / n): bounded total filterpy work


def _scenario(n: int, scans: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Initial x (n, 6), P (n, 6, 6); measurements z (scans, n, 2) and their R (scans, n, 2, 2)."""
    rng = np.random.default_rng(seed)
    x0 = np.zeros((n, 6))
    x0[:, [0, 3]] = rng.uniform(-2000.0, 2000.0, size=(n, 2))
    x0[:, [1, 4]] = rng.normal(0.0, 10.0, size=(n, 2))
    P0 = np.broadcast_to(initial_covariance(10.0), (n, 6, 6)).copy()
    t = 0.5 * np.arange(1, scans + 1)[:, None, None]
    z = x0[None, :, [0, 3]] + t * x0[None, :, [1, 4]] + rng.normal(0.0, 8.0, size=(scans, n, 2))
    sd = rng.uniform(3.0, 15.0, size=(scans, n, 2))
    rho = rng.uniform(-0.6, 0.6, size=(scans, n))
    R = np.empty((scans, n, 2, 2))
    R[..., 0, 0], R[..., 1, 1] = sd[..., 0] ** 2, sd[..., 1] ** 2
    R[..., 0, 1] = R[..., 1, 0] = rho * sd[..., 0] * sd[..., 1]
    return x0, P0, z, R


def _run_batched(x, P, z, R, F, Q, H, keep_after: int):
    times, snapshot = [], None
    for k in range(z.shape[0]):
        t0 = time.perf_counter()
        x, P = kalman_predict(x, P, F, Q)
        x, P, _, _ = kalman_update(x, P, z[k], R[k], H)
        if k:  # scan 0 is the warm-up
            times.append(time.perf_counter() - t0)
        if k + 1 == keep_after:
            snapshot = (x.copy(), P.copy())
    return float(np.median(times)), snapshot


def _run_filterpy(x0, P0, z, R, F, Q, H, scans: int):
    n = x0.shape[0]
    filters = []
    for i in range(n):
        kf = KalmanFilter(dim_x=6, dim_z=2)
        kf.F, kf.Q, kf.H = F.copy(), Q.copy(), H.copy()
        kf.x, kf.P = x0[i].reshape(6, 1).copy(), P0[i].copy()
        filters.append(kf)
    zc = z[:, :, :, None]  # (scans, n, 2, 1): filterpy takes z as a column
    times = []
    for k in range(scans):
        zk, Rk = zc[k], R[k]
        t0 = time.perf_counter()
        for i, kf in enumerate(filters):
            kf.predict()
            kf.update(zk[i], R=Rk[i])
        if k:
            times.append(time.perf_counter() - t0)
    x = np.stack([kf.x[:, 0] for kf in filters])
    P = np.stack([kf.P for kf in filters])
    return float(np.median(times)), (x, P)


def main() -> int:
    F, Q, H = singer_transition(), singer_process_noise(), position_matrix()
    rows, speedup = [], {}
    for n in SIZES:
        fp_scans = max(3, min(BATCH_SCANS, FILTERPY_TRACK_SCANS // n))
        x0, P0, z, R = _scenario(n, BATCH_SCANS, seed=n)
        print(f"n={n}: batched, {BATCH_SCANS} scans ...", file=sys.stderr, flush=True)
        t_batch, (xb, Pb) = _run_batched(x0, P0, z, R, F, Q, H, keep_after=fp_scans)
        print(f"n={n}: filterpy, {fp_scans} scans ...", file=sys.stderr, flush=True)
        t_fp, (xf, Pf) = _run_filterpy(x0, P0, z, R, F, Q, H, fp_scans)
        dx = float(np.max(np.abs(xb - xf)))
        dP = float(np.max(np.max(np.abs(Pb - Pf), axis=(1, 2)) / np.max(np.abs(Pf), axis=(1, 2))))
        ratio = t_fp / t_batch
        speedup[str(n)] = round(ratio, 1)
        rows.append((n, BATCH_SCANS - 1, t_batch, fp_scans - 1, t_fp, ratio, dx, dP))

    print("Kalman predict + update per scan (median over timed scans), Singer model, 6 states, 2 measured")
    header = (
        f"{'tracks':>7} | {'batched':>8} {'ms/scan':>9} {'us/track':>9} | {'filterpy':>8} {'ms/scan':>9} "
        f"{'us/track':>9} | {'speed-up':>8} | {'max|dx|':>8} {'max dP/|P|':>10}"
    )
    print(header)
    print("-" * len(header))
    for n, sb, tb, sf, tf, ratio, dx, dP in rows:
        print(
            f"{n:>7} | {sb:>5} sc {tb * 1e3:>9.3f} {tb / n * 1e6:>9.2f} | {sf:>5} sc {tf * 1e3:>9.3f} "
            f"{tf / n * 1e6:>9.2f} | {ratio:>7.1f}x | {dx:>8.1e} {dP:>10.1e}"
        )
    print(json.dumps({"speedup": speedup}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
