"""Lanes of a road map in the swarm's ENU frame, and the nearest lane of many points at once (pure).

A :class:`Lanes` holds every lane's centre line as straight segments ``a -> b`` (ENU metres, in the
lane's driving direction), its width, speed limit, edge and index, and the lanes each one connects
to. :meth:`Lanes.nearest` projects points onto the segments near them and returns, per point, the
nearest lane's centre-line offset (the point's **lateral offset**: positive to the left of the
driving direction, as SUMO counts it), the distance **along** the lane from its start, the lane's
**heading** there (radians clockwise from North, as the sensor's azimuth) and the distance to the
centre line; points farther than ``radius_m`` from every lane get lane -1 (off the road).

The segments are indexed by a uniform grid of ``cell_m`` cells holding every segment whose bounding
box grown by ``index_radius_m`` touches the cell: a segment within that radius of a point is then
registered in the point's own cell, so a point's candidates are the segments of one cell -- a few a
point, whatever the map's size. Projection of p on a segment: ``u = clip(((p - a) . d) / |d|^2,
0, 1)``, foot ``a + u d``, lateral ``cross(d, p - a) / |d|`` with ``cross(d, v) = d_x v_y - d_y v_x``
(positive left of d in x East, y North).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["LaneMatch", "Lanes"]


@dataclass(frozen=True)
class LaneMatch:
    """Per point (n,): ``lane`` index (-1 off the road), ``lateral_m``, ``along_m``, ``heading_rad``,
    ``distance_m`` (to the centre line; inf off the road)."""

    lane: np.ndarray
    lateral_m: np.ndarray
    along_m: np.ndarray
    heading_rad: np.ndarray
    distance_m: np.ndarray


@dataclass(frozen=True)
class Lanes:
    """Lane centre lines as segments (module doc). ``lane_ids`` (L,) ``"edge_index"``; ``edge_ids`` (L,);
    ``index`` (L,) lane index on its edge (0 rightmost); ``width_m``, ``speed_mps`` (L,); segments
    ``seg_lane`` (S,), ``seg_a``, ``seg_b`` (S, 2) ENU, ``seg_s0`` (S,) along-lane distance at ``a``;
    ``successors``: lane -> indices of the lanes it connects to; ``cell_m`` the index's cell size."""

    lane_ids: np.ndarray
    edge_ids: np.ndarray
    index: np.ndarray
    width_m: np.ndarray
    speed_mps: np.ndarray
    seg_lane: np.ndarray
    seg_a: np.ndarray
    seg_b: np.ndarray
    seg_s0: np.ndarray
    successors: dict[int, tuple[int, ...]] = field(default_factory=dict)
    cell_m: float = 25.0
    index_radius_m: float = 25.0
    _grid: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        s = len(self.seg_lane)
        for name, shape in (("seg_a", (s, 2)), ("seg_b", (s, 2)), ("seg_s0", (s,))):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"{name} shape={np.shape(getattr(self, name))}: must be {shape}")
        if self.cell_m < self.index_radius_m:
            raise ValueError(f"cell_m={self.cell_m}: must be >= index_radius_m={self.index_radius_m}")
        self._grid.update(self._build_grid())

    def __len__(self) -> int:
        return len(self.lane_ids)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of every centre line, ENU metres."""
        if not len(self.seg_a):
            return (0.0, 0.0, 0.0, 0.0)
        pts = np.vstack([self.seg_a, self.seg_b])
        return (
            float(pts[:, 0].min()),
            float(pts[:, 1].min()),
            float(pts[:, 0].max()),
            float(pts[:, 1].max()),
        )

    def _cells(self, xy: np.ndarray) -> np.ndarray:
        return np.floor(xy / self.cell_m).astype(np.int64)

    def _build_grid(self) -> dict:
        """CSR over cells: every segment registered in each cell its box grown by the radius touches."""
        if not len(self.seg_a):
            return {
                "keys": np.zeros(0, np.int64),
                "start": np.zeros(1, np.int64),
                "segs": np.zeros(0, np.int64),
            }
        r = self.index_radius_m
        lo = self._cells(np.minimum(self.seg_a, self.seg_b) - r)
        hi = self._cells(np.maximum(self.seg_a, self.seg_b) + r)
        span = hi - lo + 1
        counts = span[:, 0] * span[:, 1]
        seg = np.repeat(np.arange(len(self.seg_a)), counts)
        k = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        w = np.repeat(span[:, 0], counts)
        cx = np.repeat(lo[:, 0], counts) + k % w
        cy = np.repeat(lo[:, 1], counts) + k // w
        key = _cell_key(cx, cy)
        order = np.argsort(key, kind="stable")
        key, seg = key[order], seg[order]
        keys, first = np.unique(key, return_index=True)
        return {"keys": keys, "start": np.append(first, len(key)), "segs": seg}

    def nearest(self, points: np.ndarray, radius_m: float | None = None) -> LaneMatch:
        """The nearest lane of each point (n, 2) within ``radius_m`` (default the index radius)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        n = len(p)
        r = self.index_radius_m if radius_m is None else float(radius_m)
        if r > self.index_radius_m:
            raise ValueError(f"radius_m={r}: beyond the index radius {self.index_radius_m}")
        out = LaneMatch(np.full(n, -1), np.zeros(n), np.zeros(n), np.zeros(n), np.full(n, np.inf))
        g = self._grid
        if not n or not len(g["keys"]):
            return out
        c = self._cells(p)
        key = _cell_key(c[:, 0], c[:, 1])
        pos = np.searchsorted(g["keys"], key)
        pos_ok = np.minimum(pos, len(g["keys"]) - 1)
        hit = g["keys"][pos_ok] == key
        lo = np.where(hit, g["start"][pos_ok], 0)
        cnt = np.where(hit, g["start"][pos_ok + 1] - g["start"][pos_ok], 0)
        if not cnt.any():
            return out
        pt = np.repeat(np.arange(n), cnt)
        k = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        seg = g["segs"][np.repeat(lo, cnt) + k]
        a, b = self.seg_a[seg], self.seg_b[seg]
        d = b - a
        v = p[pt] - a
        dd = np.maximum((d * d).sum(axis=1), 1e-12)
        u = np.clip((v * d).sum(axis=1) / dd, 0.0, 1.0)
        foot = a + u[:, None] * d
        dist = np.hypot(*(p[pt] - foot).T)
        # the nearest candidate per point: sort by (point, distance), take each point's first
        order = np.lexsort((dist, pt))
        first = order[np.r_[True, pt[order][1:] != pt[order][:-1]]]
        ok = dist[first] <= r
        first, who = first[ok], pt[first[ok]]
        s = seg[first]
        length = np.sqrt(dd[first])
        out.lane[who] = self.seg_lane[s]
        out.lateral_m[who] = (d[first, 0] * v[first, 1] - d[first, 1] * v[first, 0]) / length
        out.along_m[who] = self.seg_s0[s] + u[first] * length
        out.heading_rad[who] = np.arctan2(d[first, 0], d[first, 1])
        out.distance_m[who] = dist[first]
        return out


def _cell_key(cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
    """One int64 a cell (cells within +-2^31 of the origin)."""
    return (np.asarray(cx, np.int64) << 32) + (np.asarray(cy, np.int64) & 0xFFFFFFFF)
