"""The ground picture as Foxglove's well-known messages (adapter: foxglove-sdk's ``foxglove.messages``).

One set of builders for the live server (groundlink.adapters.foxglove_live) and the MCAP export
(groundlink.adapters.mcap_export), so both show the same thing. Topics and what they hold::

    /groundlink/tracks        foxglove.LocationFixes   every fused track at one time (Map panel): frame_id
                                                       the track's label, colour by mode, metadata mode/level
    /groundlink/tracks/scene  foxglove.SceneUpdate     the same tracks as spheres with labels in the ENU
                                                       frame "enu" (3D panel); each entity lives 2 s
    /groundlink/alerts        foxglove.Log             one per alert: WARNING suspicious, ERROR worrying; the
                                                       text, then the evidence in words
    /groundlink/uavs          foxglove.LocationFix     one per UAV pose, frame_id ``uavN``
    /groundlink/uavs/scene    foxglove.SceneUpdate     the UAVs as cubes at their height in "enu"
    /groundlink/roads         foxglove.SceneUpdate     the road map's lanes as lines in "enu" (once)

Times are the message clock (``t_s``), as everywhere in the ground link.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from foxglove import messages as fm

from groundlink.maths.modes import MODE_NAMES

__all__ = ["TOPICS", "alert_log", "road_scene", "timestamp", "track_fixes", "track_scene", "uav_fix",
           "uav_scene"]

TOPICS = {
    "tracks": ("/groundlink/tracks", fm.LocationFixes),
    "tracks_scene": ("/groundlink/tracks/scene", fm.SceneUpdate),
    "alerts": ("/groundlink/alerts", fm.Log),
    "uavs": ("/groundlink/uavs", fm.LocationFix),
    "uavs_scene": ("/groundlink/uavs/scene", fm.SceneUpdate),
    "roads": ("/groundlink/roads", fm.SceneUpdate),
}
ENU_FRAME = "enu"
_MODE_RGB = ((0.0, 0.0, 0.0), (0.12, 0.47, 0.71), (0.09, 0.75, 0.81), (0.17, 0.63, 0.17), (0.6, 0.87, 0.54),
             (0.74, 0.74, 0.13), (0.58, 0.4, 0.74), (1.0, 0.5, 0.05), (0.84, 0.15, 0.16))
_UNKNOWN_RGB = (0.62, 0.62, 0.62)
LEVEL_NAMES = ("", "suspicious", "worrying")
_IDENTITY = fm.Quaternion(x=0, y=0, z=0, w=1)


def timestamp(t_s: float) -> fm.Timestamp:
    sec = int(np.floor(t_s))
    return fm.Timestamp(sec=sec, nsec=min(int(round((t_s - sec) * 1e9)), 999_999_999))


def _colour(mode: int, alpha: float = 1.0) -> fm.Color:
    r, g, b = _MODE_RGB[mode] if 0 <= mode <= 8 else _UNKNOWN_RGB
    return fm.Color(r=r, g=g, b=b, a=alpha)


def track_fixes(t_s: float, labels: Sequence[str], lat: np.ndarray, lon: np.ndarray, modes: Sequence[int],
                levels: Sequence[int], alt_m: float = 0.0) -> fm.LocationFixes:
    ts = timestamp(t_s)
    fixes = []
    for label, la, lo, m, lv in zip(labels, np.asarray(lat).tolist(), np.asarray(lon).tolist(), modes, levels,
                                    strict=True):
        meta = [fm.KeyValuePair(key="mode", value=MODE_NAMES.get(int(m), "not classified")),
                fm.KeyValuePair(key="alert", value=LEVEL_NAMES[int(lv)] or "none")]
        fixes.append(fm.LocationFix(timestamp=ts, frame_id=str(label), latitude=la, longitude=lo,
                                    altitude=alt_m, color=_colour(int(m)), metadata=meta))
    return fm.LocationFixes(fixes=fixes)


def track_scene(t_s: float, labels: Sequence[str], xy_m: np.ndarray, modes: Sequence[int],
                levels: Sequence[int]) -> fm.SceneUpdate:
    ts = timestamp(t_s)
    life = fm.Duration(sec=2, nsec=0)
    ents = []
    for label, (x, y), m, lv in zip(labels, np.asarray(xy_m).tolist(), modes, levels, strict=True):
        pose = fm.Pose(position=fm.Vector3(x=x, y=y, z=1.0), orientation=_IDENTITY)
        size = 6.0 if lv else 4.0
        text_pose = fm.Pose(position=fm.Vector3(x=x, y=y, z=6.0), orientation=_IDENTITY)
        ball = fm.SpherePrimitive(pose=pose, size=fm.Vector3(x=size, y=size, z=size), color=_colour(int(m)))
        ents.append(fm.SceneEntity(
            timestamp=ts, frame_id=ENU_FRAME, id=f"track/{label}", lifetime=life,
            spheres=[ball],
            texts=[fm.TextPrimitive(pose=text_pose, billboard=True, font_size=12.0, scale_invariant=True,
                                    color=fm.Color(r=1, g=1, b=1, a=1), text=str(label))]))
    return fm.SceneUpdate(entities=ents)


def alert_log(t_s: float, level: str, text: str, evidence_words: str = "") -> fm.Log:
    lv = fm.LogLevel.Error if level == "worrying" else fm.LogLevel.Warning
    msg = text + (f" ({evidence_words})" if evidence_words else "")
    return fm.Log(timestamp=timestamp(t_s), level=lv, message=msg, name="groundlink", file="", line=0)


def uav_fix(t_s: float, uav_id: int, lat: float, lon: float, alt_m: float) -> fm.LocationFix:
    return fm.LocationFix(timestamp=timestamp(t_s), frame_id=f"uav{uav_id}", latitude=lat, longitude=lon,
                          altitude=alt_m, color=fm.Color(r=0.2, g=0.55, b=1.0, a=1.0))


def uav_scene(t_s: float, uavs: Sequence[tuple[int, float, float, float]]) -> fm.SceneUpdate:
    """UAVs ``(id, x, y, z)`` ENU as cubes."""
    ts = timestamp(t_s)
    ents = []
    for uid, x, y, z in uavs:
        pose = fm.Pose(position=fm.Vector3(x=x, y=y, z=z), orientation=fm.Quaternion(x=0, y=0, z=0, w=1))
        ents.append(fm.SceneEntity(timestamp=ts, frame_id=ENU_FRAME, id=f"uav/{uid}",
                                   lifetime=fm.Duration(sec=5, nsec=0),
                                   cubes=[fm.CubePrimitive(pose=pose, size=fm.Vector3(x=15, y=15, z=5),
                                                           color=fm.Color(r=0.2, g=0.55, b=1.0, a=1.0))]))
    return fm.SceneUpdate(entities=ents)


def road_scene(t_s: float, lines_enu: Sequence[np.ndarray]) -> fm.SceneUpdate:
    """The road map's lane centre lines (each (k, 2) ENU) as one entity of line strips."""
    origin = fm.Pose(position=fm.Vector3(x=0, y=0, z=0), orientation=fm.Quaternion(x=0, y=0, z=0, w=1))
    grey = fm.Color(r=0.55, g=0.58, b=0.62, a=1.0)
    prims = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=origin, thickness=1.5,
                              scale_invariant=True, color=grey,
                              points=[fm.Point3(x=float(x), y=float(y), z=0.0) for x, y in ln])
             for ln in lines_enu]
    return fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=timestamp(t_s), frame_id=ENU_FRAME, id="roads",
                                                   lines=prims)])
