"""The live picture the operator view shows, and its compact JSON (pure state; thread-safe).

Written by the ground link's loop (tracks of each fused batch, the modes it decides, alerts, tracks
closed, acknowledgements) and by its MAVLink service thread (UAV poses); read by the web thread. All
positions are kept in WGS-84 (the page's map) converted once here from ENU about ``origin``.

One **update** (:meth:`Picture.update`, a JSON object, the WebSocket's ``"picture"`` message) holds
every open track as ``[label, lat, lon, mode, level]`` (lat/lon 6 decimals, ~0.1 m; mode 0-8 or -1
not yet classified; level 0 none, 1 suspicious, 2 worrying: the highest alerted on the track) and the
UAVs with their footprints (a track not in an update has closed): about 35 bytes a track, a
few kB per hundred tracks. The page draws each track's trail from the positions it received; a
**snapshot** (:meth:`Picture.snapshot`, on connect) adds the trails of the last ``trail_s`` and the
alert list. Alerts go to the pages as their own message (``"alert"``) the moment they are raised.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pymap3d

from groundlink.alerts import track_label
from groundlink.web.words import evidence_words

__all__ = ["AlertView", "Picture", "UavView", "level_code"]

LEVEL_CODE = {"suspicious": 1, "worrying": 2}
MODE_CHANGES_KEPT = 2000  # per open track, for its history panel


def level_code(level: str | None) -> int:
    return LEVEL_CODE.get(level or "", 0)


@dataclass
class _TrackView:
    track_id: int
    label: str
    lat: float
    lon: float
    t_s: float
    x_m: float = 0.0
    y_m: float = 0.0
    mode: int = -1
    level: int = 0
    trail: deque = field(default_factory=deque)  # (t_s, lat, lon)
    changes: deque = field(default_factory=lambda: deque(maxlen=MODE_CHANGES_KEPT))  # (t_s, mode)


@dataclass(frozen=True)
class UavView:
    """One UAV as last heard: position, height above the ground, heading, and its footprint polygon
    ``[[lat, lon], ...]`` (empty without a gimbal attitude)."""

    sysid: int
    lat: float
    lon: float
    height_m: float
    heading_deg: float
    footprint: tuple[tuple[float, float], ...]
    wall_s: float
    enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def as_json(self) -> dict:
        return {"id": self.sysid, "lat": round(self.lat, 6), "lon": round(self.lon, 6),
                "h": round(self.height_m, 1), "hdg": round(self.heading_deg, 1),
                "fp": [[round(a, 6), round(b, 6)] for a, b in self.footprint]}


@dataclass
class AlertView:
    """One alert of the list (newest first in the page)."""

    seq: int
    track_id: int
    t_s: float
    wall_s: float
    level: str
    behaviour: str
    lat: float
    lon: float
    text: str
    evidence: str
    acked_by: str | None = None
    acked_wall_s: float | None = None

    def as_json(self) -> dict:
        return {"seq": self.seq, "track": track_label(self.track_id), "t_s": round(self.t_s, 2),
                "wall_s": round(self.wall_s, 3), "level": self.level, "behaviour": self.behaviour,
                "lat": round(self.lat, 6), "lon": round(self.lon, 6), "text": self.text,
                "evidence": self.evidence, "acked_by": self.acked_by, "acked_wall_s": self.acked_wall_s}


class Picture:
    """The live picture (module doc). ``origin`` (lat_deg, lon_deg, alt_m) of the ENU frame."""

    def __init__(self, origin: tuple[float, float, float], *, trail_s: float = 30.0, alerts_kept: int = 500,
                 wall: Callable[[], float] = time.time):
        self.origin = origin
        self.trail_s = float(trail_s)
        self.alerts_kept = int(alerts_kept)
        self.wall = wall
        self._lock = threading.Lock()
        self._tracks: dict[int, _TrackView] = {}
        self._by_label: dict[str, int] = {}
        self._uavs: dict[int, UavView] = {}
        self._alerts: deque[AlertView] = deque(maxlen=self.alerts_kept)
        self.t_s: float | None = None
        self.version = 0  # +1 at every change the pages should see
        self._listeners: list[Callable[[str, dict], None]] = []

    def add_listener(self, fn: Callable[[str, dict], None]) -> None:
        """``fn(kind, payload)`` on every change: ``("picture", {})`` (an update is due),
        ``("alert", alert json)``, ``("ack", {...})``; called on the writer's thread, must not block."""
        self._listeners.append(fn)

    def _tell(self, kind: str, payload: dict) -> None:
        for fn in self._listeners:
            fn(kind, payload)

    # --- writers (the loop) -------------------------------------------------------------------------
    def enu_to_latlon(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lat0, lon0, alt0 = self.origin
        lat, lon, _ = pymap3d.enu2geodetic(np.asarray(x_m, float), np.asarray(y_m, float), 0.0,
                                           lat0, lon0, alt0)
        return np.asarray(lat), np.asarray(lon)

    def on_tracks(self, t_s: float, track_ids: Sequence[int], xy_m: np.ndarray) -> None:
        """The tracks of one fused batch at ``t_s``: ids (n,), ENU positions (n, 2)."""
        xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        if not len(xy):
            return
        lat, lon = self.enu_to_latlon(xy[:, 0], xy[:, 1])
        t = float(t_s)
        with self._lock:
            for tid, la, lo, (x, y) in zip(track_ids, lat.tolist(), lon.tolist(), xy.tolist(), strict=True):
                tid = int(tid)
                tv = self._tracks.get(tid)
                if tv is None:
                    label = track_label(tid)
                    tv = self._tracks[tid] = _TrackView(tid, label, la, lo, t)
                    self._by_label[label] = tid
                tv.lat, tv.lon, tv.t_s, tv.x_m, tv.y_m = la, lo, t, x, y
                tv.trail.append((t, la, lo))
                while tv.trail and tv.trail[0][0] < t - self.trail_s:
                    tv.trail.popleft()
            if self.t_s is None or t > self.t_s:
                self.t_s = t
            self.version += 1
        self._tell("picture", {})

    def on_modes(self, track_id: int, t_s: np.ndarray, modes: np.ndarray) -> None:
        """Decided samples of a track (times (k,), modes 0-8 (k,)): the newest is the mode in force; the
        changes are kept (the last MODE_CHANGES_KEPT) for its history, whose record lags behind."""
        with self._lock:
            tv = self._tracks.get(int(track_id))
            if tv is None:
                return
            for t, m in zip(np.asarray(t_s).tolist(), np.asarray(modes).tolist(), strict=True):
                if m != tv.mode:
                    tv.changes.append((t, int(m)))
                tv.mode = int(m)

    def mode_changes(self, track_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(t_s (k,), mode (k,)) of the mode changes of an open track held here (empty if closed)."""
        with self._lock:
            tv = self._tracks.get(int(track_id))
            rows = list(tv.changes) if tv is not None else []
        if not rows:
            return np.zeros(0), np.zeros(0, dtype=int)
        t, m = zip(*rows, strict=True)
        return np.array(t, dtype=float), np.array(m, dtype=int)

    def on_closed(self, track_ids: Sequence[int]) -> None:
        with self._lock:
            for tid in track_ids:
                tv = self._tracks.pop(int(tid), None)
                if tv is not None:
                    self._by_label.pop(tv.label, None)
            self.version += 1
        self._tell("picture", {})

    def on_alert(self, seq: int, track_id: int, t_s: float, level: str, behaviour: str, lat: float,
                 lon: float, text: str, evidence: Mapping[str, object]) -> AlertView:
        a = AlertView(int(seq), int(track_id), float(t_s), self.wall(), level, behaviour, float(lat),
                      float(lon), text, evidence_words(evidence))
        with self._lock:
            self._alerts.append(a)
            tv = self._tracks.get(int(track_id))
            if tv is not None:
                tv.level = max(tv.level, level_code(level))
            self.version += 1
        self._tell("alert", a.as_json())
        return a

    def on_ack(self, seq: int, who: str, wall_s: float) -> bool:
        """Mark alert ``seq`` acknowledged (the record has it already); False if not in the list."""
        with self._lock:
            a = next((x for x in self._alerts if x.seq == seq), None)
            if a is not None:
                a.acked_by, a.acked_wall_s = who, wall_s
        self._tell("ack", {"seq": int(seq), "acked_by": who, "acked_wall_s": wall_s})
        return a is not None

    # --- writers (the MAVLink service thread) --------------------------------------------------------
    def on_uav(self, uav: UavView) -> None:
        with self._lock:
            self._uavs[uav.sysid] = uav
            self.version += 1

    # --- readers (the web thread) ---------------------------------------------------------------------
    def track_id_of(self, label: str) -> int | None:
        with self._lock:
            return self._by_label.get(label)

    def alert(self, seq: int) -> AlertView | None:
        with self._lock:
            return next((x for x in self._alerts if x.seq == seq), None)

    def update(self) -> dict:
        """The update message (module doc)."""
        with self._lock:
            tracks = [[tv.label, round(tv.lat, 6), round(tv.lon, 6), tv.mode, tv.level]
                      for tv in self._tracks.values()]
            uavs = [u.as_json() for u in self._uavs.values()]
            return {"type": "picture", "t_s": self.t_s, "version": self.version, "tracks": tracks,
                    "uavs": uavs}

    def snapshot(self) -> dict:
        """What a page gets first: an update, every open track's trail, the alert list (newest first)."""
        msg = self.update()
        with self._lock:
            msg["type"] = "snapshot"
            msg["trails"] = {tv.label: [[round(a, 6), round(b, 6)] for _, a, b in tv.trail]
                             for tv in self._tracks.values()}
            msg["alerts"] = [a.as_json() for a in reversed(self._alerts)]
        return msg

    def tracks_now(self) -> tuple[float | None, list[tuple[str, float, float, float, float, int, int]]]:
        """(t_s, [(label, lat, lon, x_m, y_m, mode, level), ...]) of every open track."""
        with self._lock:
            return self.t_s, [(tv.label, tv.lat, tv.lon, tv.x_m, tv.y_m, tv.mode, tv.level)
                              for tv in self._tracks.values()]

    def uavs_now(self) -> list[UavView]:
        with self._lock:
            return list(self._uavs.values())

    def counts(self) -> dict[str, int]:
        with self._lock:
            return {"tracks": len(self._tracks), "uavs": len(self._uavs), "alerts": len(self._alerts)}
