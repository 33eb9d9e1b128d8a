"""Scoring published track batches against sitl truth (not a test module).

Each batch (one UAV's local or fused tracks at ``t_s`` on the detection clock) is compared with the
truth at traffic time ``t_s - clock_offset_s``: tracks and vehicles are paired by
``scipy.optimize.linear_sum_assignment`` on the distance, pairs farther than ``gate_m`` not counted.
Per vehicle the sequence of paired track ids gives the id switches (a change from one id to
another, gaps ignored).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment


@dataclass
class Score:
    """``errors`` (m, 2) |dx|, |dy| of paired tracks; ``ids`` vehicle -> [(t, track id)]; ``near``
    vehicle -> [distance to the nearest other vehicle at those times];
    ``unpaired_tracks`` tracks paired with no vehicle (false or duplicate), ``missed`` vehicles in
    the area with no track, ``scans`` batches scored."""

    errors: list[np.ndarray] = field(default_factory=list)
    ids: dict[str, list[tuple[float, int]]] = field(default_factory=dict)
    near: dict[str, list[float]] = field(default_factory=dict)
    unpaired_tracks: int = 0
    missed: int = 0
    paired: int = 0
    scans: int = 0

    @property
    def error_array(self) -> np.ndarray:
        return np.concatenate(self.errors) if self.errors else np.empty((0, 2))

    def mean_error(self) -> np.ndarray:
        """Mean |dx|, |dy| (2,)."""
        return self.error_array.mean(axis=0)

    def switch_events(self, lookback_s: float = 10.0) -> list[tuple[str, float, int, int, float, int]]:
        """Every id switch: (vehicle, time, old id, new id, closest other vehicle in the ``lookback_s``
        before (m), scans the new id is then held)."""
        out = []
        for vid, seq in self.ids.items():
            t_all = np.array([t for t, _ in seq])
            ids = [i for _, i in seq]
            near = np.array(self.near[vid])
            for k in range(1, len(seq)):
                if ids[k] != ids[k - 1]:
                    t = t_all[k]
                    win = (t_all >= t - lookback_s) & (t_all <= t)
                    held = 1
                    while k + held < len(ids) and ids[k + held] == ids[k]:
                        held += 1
                    out.append((vid, float(t), ids[k - 1], ids[k], float(near[win].min()), held))
        return sorted(out, key=lambda e: e[1])

    def id_switches(self, hold: int = 1, close_m: float | None = None) -> int:
        """Id switches whose new id is then held for at least ``hold`` scans (``hold`` > 1: a lasting
        renaming, not a one-scan split); with ``close_m``, only those of a vehicle that passed no other
        vehicle within ``close_m`` in the 10 s before (a switch no close pass explains)."""
        return sum(
            1 for *_, d, held in self.switch_events() if held >= hold and (close_m is None or d > close_m)
        )

    def dominant_ids(self) -> dict[str, int]:
        """vehicle -> the track id paired with it most often."""
        out = {}
        for vid, seq in self.ids.items():
            vals, counts = np.unique(np.array([i for _, i in seq], dtype=np.uint64), return_counts=True)
            out[vid] = int(vals[np.argmax(counts)])
        return out


def score_batches(
    batches,
    traffic,
    clock_offset_s: float,
    t_from_s: float,
    t_to_s: float,
    gate_m: float = 30.0,
    area=None,
) -> Score:
    """Score track batches (module doc) whose traffic time lies in ``[t_from_s, t_to_s]``.

    ``area`` (callable (n, 2) -> (n,) bool) restricts the vehicles expected to be tracked (missed
    counts only those); None: every vehicle present.
    """
    trajs = list(traffic)
    sc = Score()
    for b in batches:
        t = b.t_s - clock_offset_s
        if not t_from_s <= t <= t_to_s:
            continue
        sc.scans += 1
        present = [tr for tr in trajs if tr.t_start_s <= t <= tr.t_end_s]
        truth = np.array([tr.state_at(np.array([t]))[0][0] for tr in present]).reshape(-1, 2)
        est = b.state[:, [0, 3]]
        if len(present) == 0 or len(est) == 0:
            sc.unpaired_tracks += len(est)
            sc.missed += len(present)
            continue
        d = np.linalg.norm(est[:, None, :] - truth[None, :, :], axis=2)
        rows, cols = linear_sum_assignment(np.where(d <= gate_m, d, 1e6))
        ok = d[rows, cols] <= gate_m
        rows, cols = rows[ok], cols[ok]
        sc.paired += rows.size
        sc.errors.append(np.abs(est[rows] - truth[cols]))
        dv = np.linalg.norm(truth[:, None, :] - truth[None, :, :], axis=2)
        np.fill_diagonal(dv, np.inf)
        nearest = dv.min(axis=1)
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
            sc.ids.setdefault(present[c].vehicle_id, []).append((t, int(b.track_id[r])))
            sc.near.setdefault(present[c].vehicle_id, []).append(float(nearest[c]))
        sc.unpaired_tracks += len(est) - rows.size
        expected = np.ones(len(present), bool) if area is None else np.asarray(area(truth), bool)
        taken = np.zeros(len(present), bool)
        taken[cols] = True
        sc.missed += int((expected & ~taken).sum())
    return sc
