"""The swarm's geodetic origin and the ENU <-> WGS-84 conversions of the emulator (pymap3d).

DESIGN.md: the local frame is ENU metres (x East, y North, z Up) about one geodetic origin shared
by the swarm. The default origin is Devizes (the paper's S-Paramics town), 100 m above mean sea
level. Altitudes here are treated as AMSL: the emulator has no geoid model, so height above the
ellipsoid and above mean sea level are the same number (a real autopilot reports both in
GPS_RAW_INT; the emulator reports ``alt_ellipsoid`` equal to ``alt``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d

DEVIZES_LAT_DEG = 51.35
DEVIZES_LON_DEG = -2.0
DEVIZES_ALT_M = 120.0  # the swarm's default origin (payload and scenarios share it)


@dataclass(frozen=True)
class GeodeticOrigin:
    """Origin of the local ENU frame: latitude, longitude (degrees, WGS-84), altitude (m)."""

    lat_deg: float = DEVIZES_LAT_DEG
    lon_deg: float = DEVIZES_LON_DEG
    alt_m: float = DEVIZES_ALT_M

    def __post_init__(self) -> None:
        for name, lo, hi in (("lat_deg", -90.0, 90.0), ("lon_deg", -180.0, 180.0), ("alt_m", -1000.0, 1.0e5)):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or not lo <= v <= hi:
                raise ValueError(f"{name}={v!r}: must be a finite number in [{lo}, {hi}]")

    def enu_to_geodetic(self, pos_enu: np.ndarray) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of an ENU point ``pos_enu`` (3,) metres."""
        p = np.asarray(pos_enu, dtype=float).reshape(3)
        lat, lon, alt = pymap3d.enu2geodetic(p[0], p[1], p[2], self.lat_deg, self.lon_deg, self.alt_m)
        return float(lat), float(lon), float(alt)

    def geodetic_to_enu(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """ENU position (3,) metres of a geodetic point."""
        e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, self.lat_deg, self.lon_deg, self.alt_m)
        return np.array([float(e), float(n), float(u)])
