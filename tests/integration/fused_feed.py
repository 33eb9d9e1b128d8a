"""Fused-track feeds for the ground link's tests (test support, not a test module).

A clean (low-noise) weaving vehicle from sitl.traffic.scenarios.weaving, whose fused estimates make
the default profile and library raise ``weaving`` (worrying) -- at the paper's noise the default
profile cannot see it (bench.lane_changes), so the estimates here are the truth with a 1 m position
covariance -- and ordinary vehicles driving straight at a steady speed, which raise nothing. The
vehicles' samples are put into fused TrackBatches at common 2 Hz times, as a UAV's payload publishes.
"""

from __future__ import annotations

import numpy as np

from payload import wire
from payload.tracking.ids import make_track_id
from sitl.traffic.scenarios import weaving

T_S = 0.5
POSITION_SIGMA_M = 1.0
# the weaving of Section 6.3, its events moved earlier so that a run is short
WEAVING = dict(speed_mps=12.0, duration_s=42.0, left_at_s=10.0, right_at_s=17.5, abrupt_at_s=28.0)


def covariance(sigma_m: float = POSITION_SIGMA_M) -> np.ndarray:
    """(6, 6) covariance of the clean estimates [x, vx, ax, y, vy, ay]."""
    return np.diag([sigma_m**2, 0.1, 0.5, sigma_m**2, 0.1, 0.5])


def weaving_states(t_s: np.ndarray, t0_s: float, seed: int = 0, start_xy=(0.0, 0.0),
                   heading_rad: float = 0.3) -> np.ndarray:
    """(K, 6) states of the weaving vehicle started at ``t0_s``, at times ``t_s`` (NaN outside its run)."""
    tr = weaving(seed=seed, heading_rad=heading_rad, start_xy=start_xy, t_offset_s=t0_s, **WEAVING)
    p, v, a = tr.state_at(t_s)
    x = np.column_stack([p[:, 0], v[:, 0], a[:, 0], p[:, 1], v[:, 1], a[:, 1]])
    x[(t_s < tr.t_start_s) | (t_s > tr.t_end_s)] = np.nan
    return x


def straight_states(t_s: np.ndarray, start_xy, heading_rad: float, speed_mps: float) -> np.ndarray:
    """(K, 6) states of a vehicle driving straight at a steady speed."""
    u = np.array([np.cos(heading_rad), np.sin(heading_rad)])
    x = np.zeros((t_s.size, 6))
    d = speed_mps * (t_s - t_s[0])
    x[:, 0], x[:, 3] = start_xy[0] + d * u[0], start_xy[1] + d * u[1]
    x[:, 1], x[:, 4] = speed_mps * u[0], speed_mps * u[1]
    return x


def track_id(uav: int, seq: int) -> int:
    return int(make_track_id(uav, 1, seq))


def batches(
    uav_id: int, t_s: np.ndarray, tracks: dict[int, np.ndarray], seq0: int = 0
) -> list[wire.TrackBatch]:
    """One fused batch per time of ``t_s`` (K,) with every track whose state (K, 6) is finite then."""
    P = covariance()
    out = []
    for k, t in enumerate(t_s):
        ids = [tid for tid, x in tracks.items() if np.isfinite(x[k]).all()]
        if not ids:
            continue
        st = np.array([tracks[tid][k] for tid in ids])
        out.append(wire.TrackBatch(
            uav_id=uav_id, kind="fused", t_s=float(t), seq=seq0 + len(out), track_id=np.array(ids, np.uint64),
            state=st, covariance=np.broadcast_to(P, (len(ids), 6, 6)).copy(),
            contributors=np.full(len(ids), 1 << (uav_id - 1), np.uint64),
        ))
    return out


def ordinary(t_s: np.ndarray, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """``n`` ordinary vehicles over the whole of ``t_s``: straight roads, random heading, 8-15 m/s."""
    return [straight_states(t_s, rng.uniform(-300, 300, 2), rng.uniform(0, 2 * np.pi), rng.uniform(8, 15))
            for _ in range(n)]
