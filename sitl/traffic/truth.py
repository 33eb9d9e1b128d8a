"""Ground-truth trajectories of ground vehicles, and the truth CSV every run can be scored against.

A :class:`Trajectory` is one vehicle sampled in time: ``t_s`` (K,), ``pos`` (K, 2) ENU metres,
``vel`` (K, 2) m/s, ``acc`` (K, 2) m/s^2 and a manoeuvre label per sample (``"cruise"``,
``"accelerate"``, ``"decelerate"``, ``"stop"``, ``"turn_left"``, ``"turn_right"``, ``"u_turn"``,
``"lane_change_left"``, ``"lane_change_right"``, ``"weave"``, or a source's own labels such as SUMO
lane ids). ``events`` name intervals of interest (e.g. ``Event("weave", 31.5, 45.0)``).

A :class:`Traffic` holds many trajectories and gives every present vehicle's state at a time
(linear interpolation between samples), vectorised over vehicles.

Truth CSV: header ``vehicle_id,t,x,y,vx,vy,label`` (optionally ``ax,ay`` before ``label``).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TRUTH_COLUMNS = ("vehicle_id", "t", "x", "y", "vx", "vy", "label")
TRUTH_COLUMNS_ACC = ("vehicle_id", "t", "x", "y", "vx", "vy", "ax", "ay", "label")


@dataclass(frozen=True)
class Event:
    """A named interval of a trajectory, ``t_start_s <= t <= t_end_s`` (a weave, an abrupt lane change)."""

    name: str
    t_start_s: float
    t_end_s: float


def _arr(name: str, value, shape_tail: tuple[int, ...], k: int | None) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail or (k is not None and a.shape[0] != k):
        want = ("K",) + shape_tail if k is None else (k,) + shape_tail
        raise ValueError(f"{name} shape={a.shape}: must be {want}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite")
    return a


@dataclass(frozen=True)
class Trajectory:
    """One vehicle's truth: ``t_s`` (K,) strictly increasing, ``pos``/``vel``/``acc`` (K, 2) ENU,
    ``labels`` (K,), and named ``events``."""

    vehicle_id: str
    t_s: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    labels: np.ndarray
    events: tuple[Event, ...] = field(default=())

    def __post_init__(self):
        t = _arr("t_s", self.t_s, (), None)
        k = t.shape[0]
        if k < 1:
            raise ValueError(f"t_s length={k}: a trajectory needs at least one sample")
        if k > 1 and not np.all(np.diff(t) > 0):
            i = int(np.argmin(np.diff(t) > 0))
            raise ValueError(f"t_s[{i + 1}]={t[i + 1]!r}: times must be strictly increasing "
                             f"(previous {t[i]!r})")
        object.__setattr__(self, "t_s", t)
        for name in ("pos", "vel", "acc"):
            object.__setattr__(self, name, _arr(name, getattr(self, name), (2,), k))
        labels = np.asarray(self.labels, dtype=object)
        if labels.shape != (k,):
            raise ValueError(f"labels shape={labels.shape}: must be ({k},)")
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "vehicle_id", str(self.vehicle_id))
        object.__setattr__(self, "events", tuple(self.events))

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def speed(self) -> np.ndarray:
        """Speed |vel| (K,) m/s."""
        return np.hypot(self.vel[:, 0], self.vel[:, 1])

    @property
    def t_start_s(self) -> float:
        return float(self.t_s[0])

    @property
    def t_end_s(self) -> float:
        return float(self.t_s[-1])

    def state_at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linear interpolation of (pos, vel, acc), each (n, 2), at times ``t_s`` (n,) (clamped)."""
        t = np.asarray(t_s, dtype=float).reshape(-1)
        out = []
        for a in (self.pos, self.vel, self.acc):
            out.append(np.column_stack([np.interp(t, self.t_s, a[:, 0]), np.interp(t, self.t_s, a[:, 1])]))
        return out[0], out[1], out[2]

    def label_at(self, t_s: float) -> str:
        """The label of the sample nearest ``t_s``."""
        i = int(np.clip(np.searchsorted(self.t_s, t_s), 0, len(self) - 1))
        if i > 0 and abs(self.t_s[i - 1] - t_s) <= abs(self.t_s[i] - t_s):
            i -= 1
        return str(self.labels[i])

    def resampled(self, t_s: np.ndarray) -> Trajectory:
        """The trajectory at new times (n,) inside [t_start, t_end], labels from the nearest sample."""
        t = np.asarray(t_s, dtype=float).reshape(-1)
        if t.size and (t[0] < self.t_s[0] - 1e-9 or t[-1] > self.t_s[-1] + 1e-9):
            raise ValueError(f"t_s=[{t[0]}, {t[-1]}]: outside the trajectory [{self.t_s[0]}, {self.t_s[-1]}]")
        pos, vel, acc = self.state_at(t)
        idx = np.clip(np.rint(np.interp(t, self.t_s, np.arange(len(self)))).astype(int), 0, len(self) - 1)
        return Trajectory(self.vehicle_id, t, pos, vel, acc, self.labels[idx], self.events)


@dataclass(frozen=True)
class TrafficState:
    """Vehicles present at one time: ``vehicle_ids`` (n,), ``pos``/``vel``/``acc`` (n, 2) ENU,
    ``labels`` (n,)."""

    t_s: float
    vehicle_ids: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    labels: np.ndarray

    def positions_enu(self, z_m: float = 0.0) -> np.ndarray:
        """Positions (n, 3) with the ground height ``z_m``."""
        return np.column_stack([self.pos, np.full(len(self.pos), z_m)])


class Traffic:
    """Many vehicles' truth, with their states at any time vectorised over vehicles.

    All samples are packed into flat arrays; the time of vehicle ``j`` is shifted by ``j * span``
    so that one ``searchsorted`` serves every vehicle at once.
    """

    def __init__(self, trajectories: Iterable[Trajectory]):
        trajs = list(trajectories)
        ids = [tr.vehicle_id for tr in trajs]
        if len(set(ids)) != len(ids):
            dup = next(i for i in ids if ids.count(i) > 1)
            raise ValueError(f"vehicle_id={dup!r}: appears in more than one trajectory")
        self._trajs: dict[str, Trajectory] = {tr.vehicle_id: tr for tr in trajs}
        self.vehicle_ids = np.array(ids, dtype=object)
        n = len(trajs)
        if n == 0:
            self._span = 1.0
            self._t = np.zeros(0)
            self._packed = np.zeros((0, 6))
            self._labels = np.zeros(0, dtype=object)
            self._start = np.zeros(0, dtype=int)
            self._len = np.zeros(0, dtype=int)
            self._t0 = self._t1 = np.zeros(0)
            return
        self._t0 = np.array([tr.t_start_s for tr in trajs])
        self._t1 = np.array([tr.t_end_s for tr in trajs])
        lo, hi = float(self._t0.min()), float(self._t1.max())
        self._span = (hi - lo) + 10.0
        self._lo = lo
        self._len = np.array([len(tr) for tr in trajs])
        self._start = np.concatenate([[0], np.cumsum(self._len)[:-1]])
        self._t = np.concatenate([tr.t_s - lo + j * self._span for j, tr in enumerate(trajs)])
        self._packed = np.concatenate([np.hstack([tr.pos, tr.vel, tr.acc]) for tr in trajs])
        self._labels = np.concatenate([tr.labels for tr in trajs])

    def __len__(self) -> int:
        return len(self._trajs)

    def __iter__(self):
        return iter(self._trajs.values())

    def __getitem__(self, vehicle_id: str) -> Trajectory:
        return self._trajs[vehicle_id]

    def __contains__(self, vehicle_id: object) -> bool:
        return vehicle_id in self._trajs

    @property
    def t_start_s(self) -> float:
        return float(self._t0.min()) if len(self) else 0.0

    @property
    def t_end_s(self) -> float:
        return float(self._t1.max()) if len(self) else 0.0

    def state_at(self, t_s: float) -> TrafficState:
        """Every vehicle present at ``t_s`` (t_start <= t <= t_end), linearly interpolated."""
        t = float(t_s)
        present = np.flatnonzero((self._t0 <= t + 1e-9) & (self._t1 >= t - 1e-9))
        if present.size == 0:
            z = np.zeros((0, 2))
            none = np.zeros(0, dtype=object)
            return TrafficState(t, none, z, z.copy(), z.copy(), none.copy())
        key = t - self._lo + present * self._span
        i = np.searchsorted(self._t, key, side="right") - 1
        first, last = self._start[present], self._start[present] + self._len[present] - 1
        i = np.clip(i, first, last)
        j = np.minimum(i + 1, last)
        dt = self._t[j] - self._t[i]
        w = np.where(dt > 0, (key - self._t[i]) / np.where(dt > 0, dt, 1.0), 0.0)
        w = np.clip(w, 0.0, 1.0)
        vals = self._packed[i] * (1 - w)[:, None] + self._packed[j] * w[:, None]
        lab = np.where(w < 0.5, self._labels[i], self._labels[j])
        return TrafficState(t, self.vehicle_ids[present], vals[:, 0:2], vals[:, 2:4], vals[:, 4:6], lab)

    def with_trajectories(self, extra: Iterable[Trajectory]) -> Traffic:
        """A new Traffic with ``extra`` trajectories added."""
        return Traffic(list(self._trajs.values()) + list(extra))


def write_truth_csv(traffic: Traffic | Iterable[Trajectory] | Trajectory, path: str | Path | io.TextIOBase,
                    include_acc: bool = False) -> int:
    """Write truth rows ``vehicle_id,t,x,y,vx,vy[,ax,ay],label``; returns the number of rows written."""
    trajs = [traffic] if isinstance(traffic, Trajectory) else list(traffic)
    cols = TRUTH_COLUMNS_ACC if include_acc else TRUTH_COLUMNS
    own = not hasattr(path, "write")
    fh = open(path, "w", newline="") if own else path  # noqa: SIM115
    try:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(cols)
        n = 0
        for tr in trajs:
            for k in range(len(tr)):
                row = [tr.vehicle_id, f"{tr.t_s[k]:.3f}", f"{tr.pos[k, 0]:.4f}", f"{tr.pos[k, 1]:.4f}",
                       f"{tr.vel[k, 0]:.4f}", f"{tr.vel[k, 1]:.4f}"]
                if include_acc:
                    row += [f"{tr.acc[k, 0]:.4f}", f"{tr.acc[k, 1]:.4f}"]
                row.append(tr.labels[k])
                w.writerow(row)
                n += 1
        return n
    finally:
        if own:
            fh.close()


def read_truth_csv(path: str | Path | io.TextIOBase) -> Traffic:
    """Read a truth CSV written by :func:`write_truth_csv`; any bad row raises ValueError (line, reason)."""
    from sitl.traffic.csv_source import read_traffic_csv  # the one CSV parser

    traffic, report = read_traffic_csv(path, strict=True)
    del report
    return traffic


def finite_difference(t_s: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Time derivative (K, d) of samples (K, d) at (K,) by second-order central differences
    (one-sided at the ends; zero for a single sample)."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(values, dtype=float)
    if len(t) < 2:
        return np.zeros_like(v)
    if len(t) == 2:
        d = (v[1] - v[0]) / (t[1] - t[0])
        return np.vstack([d, d])
    return np.gradient(v, t, axis=0, edge_order=2)


def trajectory_from_positions(vehicle_id: str, t_s: np.ndarray, pos: np.ndarray,
                              labels: Iterable[str] | None = None,
                              vel: np.ndarray | None = None) -> Trajectory:
    """A trajectory from sampled positions (K, 2): velocity (unless given) and acceleration by
    finite differences."""
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(pos, dtype=float)
    v = finite_difference(t, p) if vel is None else np.asarray(vel, dtype=float)
    a = finite_difference(t, v)
    lab = np.array(list(labels), dtype=object) if labels is not None else np.full(len(t), "", dtype=object)
    return Trajectory(vehicle_id, t, p, v, a, lab)


def position_error(traffic: Traffic | Mapping[str, Trajectory], vehicle_id: str, t_s: np.ndarray,
                   est_xy: np.ndarray) -> np.ndarray:
    """Estimate minus truth (n, 2) for one vehicle at times (n,) (truth linearly interpolated)."""
    tr = traffic[vehicle_id]
    pos, _, _ = tr.state_at(t_s)
    return np.asarray(est_xy, dtype=float) - pos
