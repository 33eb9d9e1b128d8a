"""A sensor's footprint on the ground: where a UAV is looking (pure maths on arrays, no I/O).

The field of view is a rectangle of ``fov_deg = (horizontal, vertical)`` full angles about the
boresight, in the sensor frame of DESIGN.md (x forward along the boresight, y right, z down; azimuth
clockwise from the boresight, elevation positive up). Rays along its edges (``per_edge`` a side) are
turned into ENU by ``sensor_to_enu`` (payload.maths.frames ``sensor_rotation_to_enu``) and met with
the flat ground ``z = 0`` (the ENU origin's height, as the ground link's ROI commands assume). A ray
that does not reach the ground within ``max_range_m`` (above the horizon, or too shallow) ends at
``max_range_m`` along its horizontal direction, so the polygon is always closed and bounded. A
horizontal field of 360 deg is a sensor that sees all round (the emulator's radar, the paper's): its
footprint is the ground disc within ``max_range_m``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["footprint_enu", "fov_rays"]


def fov_rays(fov_deg: tuple[float, float], per_edge: int = 4) -> np.ndarray:
    """Unit rays (4 per_edge, 3) in the sensor frame round the edge of the field of view, in order."""
    ha, va = np.radians(fov_deg[0]) / 2, np.radians(fov_deg[1]) / 2
    s = np.linspace(-1.0, 1.0, per_edge, endpoint=False)
    az = np.concatenate([s * ha, np.full(per_edge, ha), -s * ha, np.full(per_edge, -ha)])
    el = np.concatenate([np.full(per_edge, va), -s * va, np.full(per_edge, -va), s * va])
    return np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])


def footprint_enu(pos_enu: np.ndarray, sensor_to_enu: np.ndarray, fov_deg: tuple[float, float],
                  max_range_m: float, per_edge: int = 4) -> np.ndarray:
    """Ground polygon (k, 2) ENU metres of a sensor at ``pos_enu`` (3,) (z: height above the ground)
    with rotation ``sensor_to_enu`` (3, 3) (module doc)."""
    p = np.asarray(pos_enu, dtype=float).reshape(3)
    R = np.asarray(sensor_to_enu, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"sensor_to_enu shape {R.shape}: expected (3, 3)")
    h = max(p[2], 0.0)
    if fov_deg[0] >= 360.0:  # a sensor that sees all round (the paper's radar): the ground within range
        a = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
        r = np.sqrt(max(max_range_m**2 - h**2, 0.0))
        return p[None, :2] + r * np.column_stack([np.cos(a), np.sin(a)])
    d = fov_rays(fov_deg, per_edge) @ R.T  # (k, 3) ENU
    down = d[:, 2] < -1e-9
    t = np.full(len(d), np.inf)
    t[down] = h / -d[down, 2]
    hit = p[None, :2] + np.where(down, t, 0.0)[:, None] * d[:, :2]
    horiz = np.hypot(d[:, 0], d[:, 1])
    reach = np.sqrt(max(max_range_m**2 - h**2, 0.0))
    far = ~np.isfinite(t) | (t > max_range_m)
    unit = np.divide(d[:, :2], horiz[:, None], out=np.zeros((len(d), 2)), where=horiz[:, None] > 1e-12)
    hit[far] = p[None, :2] + reach * unit[far]
    return hit
