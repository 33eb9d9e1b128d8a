"""The road map of the payload and the ground link: a SUMO network read with sumolib, placed in ENU.

:func:`load_road_map` reads a SUMO network (``.net.xml``; an OpenStreetMap extract becomes one with
``netconvert --osm-files map.osm -o map.net.xml --geometry.remove --ramps.guess --junctions.join
--tls.guess-signals --tls.discard-simple --tls.join``) and places it in the swarm's ENU frame
(DESIGN.md, "The road map"):

- a network **without geo-reference** (as ``netgenerate`` makes): ENU = network (x, y) + ``offset_enu_m``,
  the convention of ``groundwatch-sitl run --traffic-offset``; the offset is then required;
- a **geo-referenced** network (``<location projParameter=...>``, as ``netconvert`` makes from OSM): by
  its own projection, network (x, y) -> lon, lat (sumolib, pyproj) -> ENU about the swarm origin
  (pymap3d), fitted once as an affine map over a 5 x 5 grid of the network's extent (a conformal
  projection over a town is affine to well under a centimetre; the fit's residual is kept and a
  residual over ``MAX_FIT_RESIDUAL_M`` is refused).

Every lane's centre line (its shape, in the driving direction), width, speed limit and connections
become a :class:`payload.maths.lanes.Lanes` with its spatial index. A file that is missing, not a
SUMO network, has no lane, or lies farther than ``MAX_MAP_DISTANCE_M`` from the origin (a mismatched
map: another town, or a network placed without its offset) raises :class:`MapError` with the reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from payload.maths.lanes import Lanes

__all__ = [
    "MAX_FIT_RESIDUAL_M",
    "MAX_MAP_DISTANCE_M",
    "MapError",
    "Placement",
    "RoadMap",
    "load_road_map",
    "read_network",
    "placement_of",
]

MAX_MAP_DISTANCE_M = 50_000.0  # a map whose nearest point is farther from the ENU origin is not this swarm's
MAX_FIT_RESIDUAL_M = 0.05


class MapError(ValueError):
    """A road map refused: ``path`` and ``reason``."""

    def __init__(self, path: str | Path, reason: str):
        super().__init__(f"map.file={str(path)!r}: {reason}")
        self.path, self.reason = str(path), reason


@dataclass(frozen=True)
class Placement:
    """ENU = ``matrix`` @ (x, y) + ``offset_m``. ``geo``: placed by the network's projection (else by
    the given offset, ``matrix`` = I); ``bounds_net`` (xmin, ymin, xmax, ymax) in network coordinates;
    ``fit_residual_m`` of the projection's affine fit (0 for an offset)."""

    matrix: np.ndarray
    offset_m: np.ndarray
    geo: bool
    bounds_net: tuple[float, float, float, float]
    fit_residual_m: float = 0.0

    def to_enu(self, xy: np.ndarray) -> np.ndarray:
        return np.asarray(xy, dtype=float) @ self.matrix.T + self.offset_m

    def as_json(self) -> dict:
        return {
            "geo": self.geo,
            "bounds_net_m": list(self.bounds_net),
            "enu_from_net_matrix": np.round(self.matrix, 9).tolist(),
            "enu_from_net_offset_m": np.round(self.offset_m, 4).tolist(),
            "projection_fit_residual_m": self.fit_residual_m,
            "rule": "ENU = matrix @ (x, y) + offset",
        }


def read_network(path: str | Path):
    """The sumolib network of ``path`` (MapError: missing, or not a SUMO network)."""
    import sumolib

    p = Path(path)
    if not p.is_file():
        raise MapError(path, "no such file")
    try:
        return sumolib.net.readNet(str(p), withInternal=False)
    except Exception as exc:  # sumolib raises what its XML parser raises
        raise MapError(path, f"not a SUMO network ({type(exc).__name__}: {exc})") from None


def placement_of(
    net, origin: tuple[float, float, float] | None, offset_enu_m: tuple[float, float] | None
) -> Placement:
    """The placement of a sumolib network (module doc): by ``offset_enu_m`` when given, else by its
    projection about ``origin`` (lat, lon, alt); ValueError when neither applies."""
    xmin, ymin, xmax, ymax = (float(v) for v in net.getBoundary())
    bounds = (xmin, ymin, xmax, ymax)
    if offset_enu_m is not None:
        return Placement(np.eye(2), np.asarray(offset_enu_m, dtype=float), False, bounds)
    if not net.hasGeoProj():
        raise ValueError("the network has no geo-reference: give its offset (ENU = network + offset)")
    if origin is None:
        raise ValueError("a geo-referenced network needs the swarm's geodetic origin")
    import pymap3d

    gx, gy = np.meshgrid(np.linspace(xmin, xmax, 5), np.linspace(ymin, ymax, 5))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    lonlat = np.array([net.convertXY2LonLat(float(x), float(y)) for x, y in pts])
    e, n, _ = pymap3d.geodetic2enu(lonlat[:, 1], lonlat[:, 0], np.full(len(pts), origin[2]), *origin)
    M = np.column_stack([pts, np.ones(len(pts))])
    enu = np.column_stack([e, n])
    sol, *_ = np.linalg.lstsq(M, enu, rcond=None)
    resid = float(np.abs(M @ sol - enu).max())
    return Placement(sol[:2].T.copy(), sol[2].copy(), True, bounds, resid)


@dataclass(frozen=True)
class RoadMap:
    """A placed road network: its ``lanes`` in ENU, its ``placement``, the ``path`` it was read from."""

    lanes: Lanes
    placement: Placement
    path: str

    def describe(self) -> str:
        """One line for the start-up log: the file, the lanes and their extent in ENU, the placement."""
        x0, y0, x1, y1 = self.lanes.bounds
        how = "its projection" if self.placement.geo else "placed by map.offset_enu_m"
        return (f"map {self.path}: {len(self.lanes)} lanes over ENU x {x0:.0f}..{x1:.0f} m, "
                f"y {y0:.0f}..{y1:.0f} m ({how})")

    def covers(self, xy_enu: np.ndarray, margin_m: float = 0.0) -> bool:
        """Whether the ENU points (n, 2) lie inside the lanes' bounding box grown by ``margin_m``."""
        x0, y0, x1, y1 = self.lanes.bounds
        p = np.asarray(xy_enu, dtype=float).reshape(-1, 2)
        return bool(
            np.all(
                (p[:, 0] >= x0 - margin_m)
                & (p[:, 0] <= x1 + margin_m)
                & (p[:, 1] >= y0 - margin_m)
                & (p[:, 1] <= y1 + margin_m)
            )
        )


def load_road_map(
    path: str | Path,
    origin: tuple[float, float, float] | None = None,
    offset_enu_m: tuple[float, float] | None = None,
) -> RoadMap:
    """Read and place a SUMO network (module doc); MapError with the reason when it is refused."""
    net = read_network(path)
    if offset_enu_m is not None and net.hasGeoProj():
        raise MapError(
            path,
            "the network is geo-referenced: it is placed by its own projection; give no "
            "offset (map.offset_enu_m)",
        )
    try:
        placement = placement_of(net, origin, offset_enu_m)
    except ValueError as exc:
        raise MapError(path, str(exc)) from None
    if placement.fit_residual_m > MAX_FIT_RESIDUAL_M:
        raise MapError(
            path,
            f"its projection is not affine over its extent (residual "
            f"{placement.fit_residual_m:.3f} m > {MAX_FIT_RESIDUAL_M} m): too large an area",
        )
    ids, edges, index, width, speed = [], [], [], [], []
    seg_lane, seg_a, seg_b, seg_s0 = [], [], [], []
    where: dict[str, int] = {}
    for edge in net.getEdges():
        for lane in edge.getLanes():
            shape = np.asarray(lane.getShape(), dtype=float)
            if len(shape) < 2:
                continue
            k = len(ids)
            where[lane.getID()] = k
            ids.append(lane.getID())
            edges.append(edge.getID())
            index.append(lane.getIndex())
            width.append(float(lane.getWidth()))
            speed.append(float(lane.getSpeed()))
            enu = placement.to_enu(shape[:, :2])
            steps = np.hypot(*np.diff(enu, axis=0).T)
            seg_lane += [k] * (len(enu) - 1)
            seg_a.append(enu[:-1])
            seg_b.append(enu[1:])
            seg_s0.append(np.concatenate([[0.0], np.cumsum(steps)[:-1]]))
    if not ids:
        raise MapError(path, "the network has no lane with a shape")
    successors: dict[int, tuple[int, ...]] = {}
    for edge in net.getEdges():
        for lane in edge.getLanes():
            k = where.get(lane.getID())
            if k is None:
                continue
            nxt = [where[c.getToLane().getID()] for c in lane.getOutgoing() if c.getToLane().getID() in where]
            successors[k] = tuple(sorted(set(nxt)))
    lanes = Lanes(
        np.array(ids, dtype=object),
        np.array(edges, dtype=object),
        np.array(index),
        np.array(width),
        np.array(speed),
        np.array(seg_lane),
        np.vstack(seg_a),
        np.vstack(seg_b),
        np.concatenate(seg_s0),
        successors,
    )
    x0, y0, x1, y1 = lanes.bounds
    nearest = math.hypot(max(x0, 0.0, -x1), max(y0, 0.0, -y1))  # origin to the box, 0 inside
    if nearest > MAX_MAP_DISTANCE_M:
        raise MapError(
            path,
            f"it lies {nearest / 1000:.0f} km from the swarm origin (more than "
            f"{MAX_MAP_DISTANCE_M / 1000:.0f} km): another place, or a wrong offset",
        )
    return RoadMap(lanes, placement, str(path))
