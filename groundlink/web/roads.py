"""The road network drawn under the tracks: every lane's centre line in WGS-84 (adapter: a SUMO file).

The network is read and placed in ENU by payload.adapters.road_map (sumolib; ENU = network + offset,
or the network's own projection), the one road geometry the payload and the ground link share; here
its lanes become polylines of ``[lat, lon]`` (6 decimals) for the page, once at start.
"""

from __future__ import annotations

import numpy as np
import pymap3d

__all__ = ["lane_lines_enu", "road_lines"]


def lane_lines_enu(path: str, origin: tuple[float, float, float],
                   offset_enu_m: tuple[float, float] | None) -> list[np.ndarray]:
    """Each lane's centre line (k, 2) ENU of the SUMO network at ``path`` (MapError when refused)."""
    from payload.adapters.road_map import load_road_map

    lanes = load_road_map(path, origin, offset_enu_m).lanes
    seg = np.asarray(lanes.seg_lane)
    out = []
    if not len(seg):
        return out
    starts = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
    ends = np.r_[starts[1:], len(seg)]
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        out.append(np.vstack([lanes.seg_a[a:b], lanes.seg_b[b - 1:b]]))
    return out


def road_lines(path: str, origin: tuple[float, float, float],
               offset_enu_m: tuple[float, float] | None) -> dict:
    """``{"lines": [[[lat, lon], ...], ...], "lanes": n}`` of the network (module doc)."""
    lines = lane_lines_enu(path, origin, offset_enu_m)
    out = []
    for enu in lines:
        lat, lon, _ = pymap3d.enu2geodetic(enu[:, 0], enu[:, 1], 0.0, *origin)
        out.append(np.round(np.column_stack([lat, lon]), 6).tolist())
    return {"lines": out, "lanes": len(out)}
