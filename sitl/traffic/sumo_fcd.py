"""SUMO floating-car-data (FCD) output as truth trajectories (an adapter; streaming XML).

SUMO (Eclipse SUMO, the open microscopic traffic simulator) writes, with ``--fcd-output FILE``::

    <fcd-export>
      <timestep time="0.00">
        <vehicle id="veh0" x="5.10" y="-1.60" angle="90.00" type="DEFAULT_VEHTYPE" speed="13.89"
                 pos="5.10" lane="E0_0" slope="0.00"/>
      </timestep>
    </fcd-export>

``x``, ``y`` are metres in the network's projected (Cartesian) frame, taken here as an ENU offset
(plus ``offset_xy``, e.g. to move the network origin onto the scenario origin); with
``--fcd-output.geo`` they are lon, lat degrees: pass ``geo_origin`` (lat, lon, height) to convert
with pymap3d. ``angle`` is the heading in degrees clockwise from North, so the velocity is
``speed (sin angle, cos angle)``. Lane ids are kept as the sample labels (a lane change shows as a
change of lane index on one edge, :func:`lane_changes`). Parsed with ``xml.etree.ElementTree.iterparse``,
clearing each timestep, so memory holds the trajectories, not the document.
Vehicles with a bad attribute are refused sample by sample (timestep, id, reason) and counted.
Reference: SUMO documentation, "Simulation/Output/FCDOutput".
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np
import pymap3d

from sitl.traffic.truth import Traffic, Trajectory, finite_difference


@dataclass
class FcdReport:
    """Counts of a read: ``timesteps``, vehicle ``samples`` seen, ``kept``, and ``refused``
    (time, id, reason)."""

    timesteps: int = 0
    samples: int = 0
    kept: int = 0
    refused: list[tuple[float, str, str]] = field(default_factory=list)

    @property
    def refused_count(self) -> int:
        return len(self.refused)


def _attr(elem: ET.Element, name: str) -> float:
    raw = elem.get(name)
    if raw is None:
        raise ValueError(f"attribute {name!r} is missing")
    try:
        v = float(raw)
    except ValueError:
        raise ValueError(f"{name}={raw!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}={raw!r} is not finite")
    return v


def read_sumo_fcd(source: str | Path | IO[bytes], offset_xy: tuple[float, float] = (0.0, 0.0),
                  geo_origin: tuple[float, float, float] | None = None, strict: bool = False
                  ) -> tuple[Traffic, FcdReport]:
    """Trajectories (Traffic) and a :class:`FcdReport` from a SUMO FCD file (path or binary stream).

    Samples of one vehicle repeated at one time keep the first. ``strict=True`` raises ValueError on
    the first bad sample. A document that is not FCD (root not ``fcd-export``) is refused whole.
    """
    report = FcdReport()
    per: dict[str, dict[str, list]] = {}
    t_now: float | None = None
    root = None
    try:
        for event, elem in ET.iterparse(source, events=("start", "end")):
            if root is None:
                root = elem
                if elem.tag != "fcd-export":
                    raise ValueError(f"root element <{elem.tag}>: not an FCD export (<fcd-export>)")
                continue
            if event == "start" and elem.tag == "timestep":
                t_now = _attr(elem, "time")
                report.timesteps += 1
            elif event == "end" and elem.tag == "vehicle":
                report.samples += 1
                vid = elem.get("id") or ""
                try:
                    if t_now is None:
                        raise ValueError("vehicle outside a <timestep>")
                    if not vid:
                        raise ValueError("attribute 'id' is missing")
                    x, y = _attr(elem, "x"), _attr(elem, "y")
                    angle, speed = _attr(elem, "angle"), _attr(elem, "speed")
                    rec = per.setdefault(vid, {"t": [], "xy": [], "v": [], "lane": []})
                    if rec["t"] and t_now <= rec["t"][-1]:
                        raise ValueError(f"time {t_now} does not follow {rec['t'][-1]}")
                    rec["t"].append(t_now)
                    rec["xy"].append((x, y))
                    a = math.radians(angle)
                    rec["v"].append((speed * math.sin(a), speed * math.cos(a)))
                    rec["lane"].append(elem.get("lane") or elem.get("edge") or "")
                    report.kept += 1
                except ValueError as exc:
                    if strict:
                        raise ValueError(f"timestep {t_now}, vehicle {vid!r}: {exc}") from None
                    report.refused.append((t_now if t_now is not None else math.nan, vid, str(exc)))
            elif event == "end" and elem.tag == "timestep":
                root.clear()  # drop parsed timesteps
    except ET.ParseError as exc:
        raise ValueError(f"FCD XML: {exc}") from None
    trajs = []
    for vid, rec in per.items():
        t = np.array(rec["t"])
        xy = np.array(rec["xy"], dtype=float)
        vel = np.array(rec["v"], dtype=float)
        if geo_origin is not None:
            e, n, _ = pymap3d.geodetic2enu(xy[:, 1], xy[:, 0], np.full(len(t), geo_origin[2]), *geo_origin)
            pos = np.column_stack([np.atleast_1d(e), np.atleast_1d(n)])
        else:
            pos = xy + np.asarray(offset_xy, dtype=float)
        labels = np.array(rec["lane"], dtype=object)
        trajs.append(Trajectory(vid, t, pos, vel, finite_difference(t, vel), labels))
    return Traffic(trajs), report


def lane_changes(trajectory: Trajectory) -> list[tuple[float, str, str]]:
    """(t, from_lane, to_lane) where the lane label changes and the edge stays the same
    (SUMO lane id = edge id + "_" + lane index; internal junction lanes start with ':')."""
    out = []
    lab = trajectory.labels
    for k in range(1, len(lab)):
        a, b = str(lab[k - 1]), str(lab[k])
        if a == b or a.startswith(":") or b.startswith(":"):
            continue
        ea, _, ia = a.rpartition("_")
        eb, _, ib = b.rpartition("_")
        if ea and ea == eb and ia.isdigit() and ib.isdigit():
            out.append((float(trajectory.t_s[k]), a, b))
    return out
