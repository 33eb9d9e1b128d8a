"""The demo's figures: fused tracks scored against sitl's truth, and which vehicle each track is.

Each fused batch (one UAV's fused tracks at ``t_s`` on the detection clock) is compared with the truth
at traffic time ``t_s - clock_offset_s`` (sitl's ``meta.json``): tracks and vehicles present are
paired by ``scipy.optimize.linear_sum_assignment`` on the ground-plane distance, pairs farther than
``gate_m`` not counted (the same scoring as tests/integration/scoring.py). The error is per axis,
|x_est - x_true| and |y_est - y_true| (m), and the ground-plane distance.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from payload.tracking.ids import format_track_id

__all__ = ["FusedScore", "score_fused", "track_label"]


def track_label(track_id: int) -> str:
    """``uav.boot.seq`` of a swarm track id (payload.tracking.ids layout: uav 8 bits, boot 24, seq 32;
    the decimal id below 2**32), as the alerts and the console print it (groundlink.alerts)."""
    if track_id < 2**32:
        return str(track_id)
    return format_track_id(track_id)


@dataclass
class FusedScore:
    """``errors`` (m, 2) |dx|, |dy| of paired tracks; ``pairs`` vehicle id -> Counter of track ids
    paired with it; ``track_ids`` every fused track id seen; ``scans``, ``paired``, ``missed`` (vehicles
    present with no track), ``unpaired`` (tracks with no vehicle)."""

    errors: list[np.ndarray] = field(default_factory=list)
    pairs: dict[str, Counter] = field(default_factory=lambda: defaultdict(Counter))
    track_ids: set[int] = field(default_factory=set)
    scans: int = 0
    paired: int = 0
    missed: int = 0
    unpaired: int = 0

    def error_array(self) -> np.ndarray:
        """(m, 2) |dx|, |dy| of every pair."""
        return np.concatenate(self.errors) if self.errors else np.empty((0, 2))

    def mean_abs_xy(self) -> np.ndarray:
        """(2,) mean |dx|, |dy| (NaN when nothing paired)."""
        e = self.error_array()
        return e.mean(axis=0) if e.size else np.full(2, np.nan)

    def rms_m(self) -> float:
        """RMS ground-plane distance of the pairs (NaN when nothing paired)."""
        e = self.error_array()
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if e.size else float("nan")

    def vehicle_of(self) -> dict[int, str]:
        """track id -> the vehicle it was paired with most often."""
        best: dict[int, tuple[int, str]] = {}
        for vid, c in self.pairs.items():
            for tid, n in c.items():
                if tid not in best or n > best[tid][0]:
                    best[tid] = (n, vid)
        return {tid: vid for tid, (_, vid) in best.items()}


def score_fused(batches, traffic, clock_offset_s: float, t_from_s: float, gate_m: float = 30.0) -> FusedScore:
    """Score fused ``batches`` (payload.wire.TrackBatch) whose traffic time is >= ``t_from_s`` against
    ``traffic`` (sitl.traffic.truth.Traffic); every batch's ids go into ``track_ids``."""
    trajs = list(traffic)
    sc = FusedScore()
    for b in batches:
        sc.track_ids.update(int(i) for i in b.track_id)
        t = b.t_s - clock_offset_s
        if t < t_from_s:
            continue
        sc.scans += 1
        present = [tr for tr in trajs if tr.t_start_s <= t <= tr.t_end_s]
        est = np.asarray(b.state)[:, [0, 3]]
        if not present or est.shape[0] == 0:
            sc.missed += len(present)
            sc.unpaired += est.shape[0]
            continue
        truth = np.array([tr.state_at(np.array([t]))[0][0, :2] for tr in present])
        d = np.linalg.norm(est[:, None, :] - truth[None, :, :], axis=2)
        rows, cols = linear_sum_assignment(np.where(d <= gate_m, d, 1e6))
        ok = d[rows, cols] <= gate_m
        rows, cols = rows[ok], cols[ok]
        sc.paired += rows.size
        sc.missed += len(present) - rows.size
        sc.unpaired += est.shape[0] - rows.size
        sc.errors.append(np.abs(est[rows] - truth[cols]))
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
            sc.pairs[present[c].vehicle_id][int(b.track_id[r])] += 1
    return sc
