"""The operator view inside the ground link: what its loop calls, and the server it runs (wiring).

Why in the ground link's process rather than a ``groundwatch-groundlink web`` process of its own: the
picture the commander wants -- every open track with the mode the chain decided for it and the alerts
the moment they are raised -- exists only in the ground link's memory; modes are not on Zenoh, and a
second process would have to run the chain again or poll the record (seconds late, at the record's
decimation). Inside, an alert reaches the page within milliseconds of being committed. The risk of
that choice, a web fault stopping the alerts, is kept out: the server runs on its own thread and event
loop (groundlink.web.server), the loop only hands it numbers under a short lock (groundlink.web.picture)
and never waits for it, and every hook below catches and counts its own errors.

Thread rules: the ground link's loop calls :meth:`WebView.on_tracks`, :meth:`on_decided`,
:meth:`on_alert`, :meth:`on_closed` and :meth:`service`; the MAVLink service thread calls the
telemetry callback; the web thread asks for acknowledgements (queued, carried out by :meth:`service`
on the loop's thread: the record has one writer) and reads the record through read-only connections
of its own (a vehicle's history).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d

from groundlink.alerts import SEVERITY_NAMES, ack_text, track_label
from groundlink.maths.modes import MODE_NAMES
from groundlink.record import Record
from groundlink.web.config import WebSection
from groundlink.web.footprint import footprint_enu
from groundlink.web.picture import Picture, UavView
from groundlink.web.server import WebServer
from payload.maths.frames import euler_to_quaternion, sensor_rotation_to_enu
from payload.tracking.ids import BOOT_SHIFT, MAX_BOOT, MAX_SEQ, UAV_SHIFT

__all__ = ["MODE_COLOURS", "WebView", "label_to_track_id"]

# ERRATA point 1 numbering, as groundlink.report draws them
MODE_COLOURS = ("#000000", "#1f77b4", "#17becf", "#2ca02c", "#98df8a", "#bcbd22", "#9467bd", "#ff7f0e",
                "#d62728")
POSE_RECORD_S = 1.0  # UAV poses into the record at most once a second per UAV
_INFO = SEVERITY_NAMES.index("INFO")
_LOG = logging.getLogger("groundlink.web")


def label_to_track_id(label: str) -> int | None:
    """The fused track id of a label (groundlink.alerts.track_label), None when it is not one."""
    try:
        parts = [int(p) for p in label.split(".")]
    except ValueError:
        return None
    if len(parts) == 1 and 0 <= parts[0] < 2**32:
        return parts[0]
    if len(parts) == 3 and 0 <= parts[0] <= 255 and 0 <= parts[1] <= MAX_BOOT and 0 <= parts[2] <= MAX_SEQ:
        tid = (parts[0] << UAV_SHIFT) | (parts[1] << BOOT_SHIFT) | parts[2]
        return tid if tid >= 2**32 else None
    return None


class WebView:
    """The operator view of one ground link (module doc).

    Args:
        web: the ``[web]`` section; ``origin`` (lat, lon, alt) of the ENU frame; ``record_path`` of the
        SQLite record (read-only here); ``roads``: ``{"lines": ...}`` of the map (groundlink.web.roads;
        None: no map); ``send_statustext(text, severity)``: how an acknowledgement is told to the
        consoles (the MAVLink side), or None.
    """

    def __init__(self, web: WebSection, origin: tuple[float, float, float], record_path: str | Path, *,
                 roads: dict | None = None, send_statustext=None, logger: logging.Logger | None = None):
        self.cfg = web
        self.origin = origin
        self.log = logger if logger is not None else _LOG
        self.picture = Picture(origin, trail_s=web.trail_s, alerts_kept=web.alerts_kept)
        self.record_path = Path(record_path)
        self._roads = roads if roads is not None else {"lines": [], "lanes": 0}
        self.send_statustext = send_statustext
        self._acks: queue.SimpleQueue = queue.SimpleQueue()
        self._poses: dict[int, dict] = {}  # newest pose per UAV, for the record (loop thread writes)
        self._pose_lock = threading.Lock()
        self._pose_recorded: dict[int, float] = {}
        self._gimbal: dict[int, tuple[list[float], int]] = {}
        self.errors = 0
        self.foxglove = None  # groundlink.adapters.foxglove_live.FoxgloveLive, started by start_view
        self.server = WebServer(web, self.picture, on_ack=self.request_ack, history=self.history,
                                roads=lambda: self._roads, page_config=self._page_config())

    def _page_config(self) -> dict[str, Any]:
        return {"origin": list(self.origin), "tile_url": self.cfg.tile_url,
                "tile_attribution": self.cfg.tile_attribution, "trail_s": self.cfg.trail_s,
                "modes": [MODE_NAMES[m] for m in range(9)], "mode_colours": list(MODE_COLOURS),
                "roads": bool(self._roads["lines"])}

    # --- lifecycle (the loop's thread) ----------------------------------------------------------------
    def start(self) -> str:
        """Start the web server when ``[web]`` is on; returns its URL ("" when off)."""
        return self.server.start() if self.cfg.enabled else ""

    def stop(self) -> None:
        if self.foxglove is not None:
            self.foxglove.stop()
        self.server.stop()
        while not self._acks.empty():  # answer what is left: the ground link is going
            _, _, _, _, fut = self._acks.get_nowait()
            if not fut.done():
                fut.set_exception(TimeoutError("the ground link is stopping"))

    # --- hooks of the ground link's loop -------------------------------------------------------------------
    def _guard(self, what: str, fn, *args) -> None:
        try:
            fn(*args)
        except Exception as exc:  # noqa: BLE001 -- the view must never stop the alerts
            self.errors += 1
            if self.errors <= 5 or self.errors % 1000 == 0:
                self.log.warning("web %s failed (%d so far): %s: %s", what, self.errors,
                                 type(exc).__name__, exc)

    def on_tracks(self, t_s: float, track_ids: np.ndarray, xy_m: np.ndarray) -> None:
        self._guard("tracks", self.picture.on_tracks, t_s, [int(i) for i in track_ids.tolist()], xy_m)

    def on_decided(self, track_id: int, t_s: np.ndarray, modes: np.ndarray) -> None:
        """The samples a chain run decided for a track (times, modes): the newest classified one is the
        track's mode; the changes go to its live timeline."""
        m = np.asarray(modes)
        ok = np.flatnonzero(m >= 0)
        if ok.size:
            self._guard("modes", self.picture.on_modes, track_id, np.asarray(t_s)[ok], m[ok])

    def on_alert(self, alert, evidence) -> None:
        """An alert the ground link raised and recorded (payload.wire.Alert with the record's seq)."""
        self._guard("alert", self.picture.on_alert, alert.seq, alert.track_id, alert.t_s, alert.level,
                    alert.behaviour, alert.lat_deg, alert.lon_deg, alert.text, dict(evidence))

    def on_closed(self, track_ids) -> None:
        self._guard("closed", self.picture.on_closed, list(track_ids))

    def service(self, record: Record | None) -> None:
        """On the loop's thread: carry out the acknowledgements asked for, write UAV poses."""
        while True:
            try:
                seq, who, via, peer, fut = self._acks.get_nowait()
            except queue.Empty:
                break
            self._do_ack(record, seq, who, via, peer, fut)
        if record is not None:
            with self._pose_lock:
                poses, self._poses = self._poses, {}
            for sysid, p in poses.items():
                if p["wall_s"] - self._pose_recorded.get(sysid, -math.inf) < POSE_RECORD_S:
                    continue
                self._pose_recorded[sysid] = p["wall_s"]
                t = self.picture.t_s if self.picture.t_s is not None else 0.0
                self._guard("pose record", record.add_uav_pose, sysid, t, p["lat"], p["lon"], p["alt"],
                            p["xyz"], p["hdg"], p["gimbal"])

    def _do_ack(self, record: Record | None, seq: int, who: str, via: str, peer: str, fut: Future) -> None:
        if record is None:
            fut.set_exception(TimeoutError("no record"))
            return
        try:
            row = record.acknowledge(seq, who, via, peer)
            alert = self.picture.alert(seq)
            if alert is None:  # older than the page's list: the record has it
                alert = next((r.alert for r in record.alerts() if r.alert.seq == seq), None)
        except KeyError as exc:
            fut.set_exception(exc)
            return
        except Exception as exc:  # noqa: BLE001
            self.errors += 1
            fut.set_exception(exc)
            return
        self.picture.on_ack(seq, row.who, row.wall_s)
        if self.send_statustext is not None and alert is not None and row.who == who:
            try:
                self.send_statustext(ack_text(seq, alert.track_id, alert.behaviour, row.who), _INFO)
            except Exception as exc:  # noqa: BLE001 -- the record has it; the consoles miss one line
                self.log.warning("web: acknowledgement of alert %d not told on MAVLink: %s", seq, exc)
        self.log.info("alert seq=%d acknowledged by %s (%s, %s)", seq, row.who, row.via, row.peer)
        fut.set_result({"seq": row.seq, "acked_by": row.who, "acked_wall_s": row.wall_s, "via": row.via,
                        "peer": row.peer})

    # --- the web thread ----------------------------------------------------------------------------------
    def request_ack(self, seq: int, who: str, via: str, peer: str) -> Future:
        fut: Future = Future()
        self._acks.put((seq, who, via, peer, fut))
        return fut

    def history(self, label: str) -> dict | None:
        """A vehicle's history from the record: positions with speed and mode, the mode timeline, its
        alerts with their acknowledgements; None for a label the record does not know."""
        tid = label_to_track_id(label)
        if tid is None:
            return None
        # a read-only connection of its own per request: the web server's executor threads may differ
        # (an SQLite connection stays on its thread), and WAL lets it read beside the loop's writes
        with Record(self.record_path, readonly=True) as rec:
            h = rec.track_history(tid)
            mt, mm = rec.mode_timeline(tid)
            alerts = rec.alerts(tid)
            acks = rec.acks()
        if not h.t_s.size and not alerts:
            return None
        live_t, live_m = self.picture.mode_changes(tid)  # decided since the record's last mode entry
        after = live_t > (mt[-1] if mt.size else -math.inf)
        mt, mm = np.concatenate([mt, live_t[after]]), np.concatenate([mm, live_m[after]]).astype(int)
        lat, lon, _ = pymap3d.enu2geodetic(h.x_m, h.y_m, 0.0, *self.origin)
        speed = np.where(np.isfinite(h.speed_mps), np.round(h.speed_mps, 2), -1.0)
        return {
            "track": track_label(tid),
            "samples": {"t_s": np.round(h.t_s, 2).tolist(), "lat": np.round(lat, 6).tolist(),
                        "lon": np.round(lon, 6).tolist(), "speed_mps": speed.tolist(),
                        "mode": h.mode.tolist()},
            "modes": {"t_s": np.round(mt, 2).tolist(), "mode": mm.tolist()},
            "lanes": None,  # the lane timeline: not in the record yet (road-aware tracking, issue 16 note)
            "alerts": [{"seq": r.alert.seq, "t_s": r.alert.t_s, "level": r.alert.level,
                        "behaviour": r.alert.behaviour,
                        "acked_by": acks[r.alert.seq].who if r.alert.seq in acks else None}
                       for r in alerts],
        }

    # --- the MAVLink service thread ----------------------------------------------------------------------
    def on_telemetry(self, sysid: int, msg) -> None:
        """GLOBAL_POSITION_INT or GIMBAL_DEVICE_ATTITUDE_STATUS of a UAV (groundlink.adapters.mavlink_out)."""
        t = msg.get_type()
        if t == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            self._gimbal[sysid] = ([float(v) for v in msg.q], int(msg.flags))
            return
        if t != "GLOBAL_POSITION_INT":
            return
        lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
        hdg = None if msg.hdg == 65535 else msg.hdg * 0.01
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt, *self.origin)
        fp: tuple = ()
        gimbal = self._gimbal.get(sysid)
        if gimbal is not None and all(math.isfinite(v) for v in gimbal[0]):
            yaw = math.radians(hdg or 0.0)
            R = sensor_rotation_to_enu(euler_to_quaternion(0.0, 0.0, yaw), np.array(gimbal[0]), gimbal[1])
            poly = footprint_enu(np.array([e, n, u]), R, self.cfg.sensor_fov_deg, self.cfg.sensor_max_range_m)
            plat, plon, _ = pymap3d.enu2geodetic(poly[:, 0], poly[:, 1], 0.0, *self.origin)
            fp = tuple(zip(np.asarray(plat).tolist(), np.asarray(plon).tolist(), strict=True))
        wall = time.time()
        self._guard("uav", self.picture.on_uav, UavView(sysid, lat, lon, float(u), hdg or 0.0, fp, wall,
                                                          (float(e), float(n), float(u))))
        with self._pose_lock:
            self._poses[sysid] = {"wall_s": wall, "lat": lat, "lon": lon, "alt": alt,
                                  "xyz": (float(e), float(n), float(u)), "hdg": hdg,
                                  "gimbal": None if gimbal is None else {"q": gimbal[0], "flags": gimbal[1]}}


def start_view(config, mavlink=None, logger: logging.Logger | None = None) -> WebView:
    """The view of a ground link's configuration (``[web]``, ``[origin]``, ``[map]``, ``[record]``),
    started; ``mavlink`` (groundlink.adapters.mavlink_out.MavlinkOut) tells acknowledgements to the
    consoles and brings the UAVs' positions and gimbals. Raises what the server's start raises (a port
    taken, a TLS file refused): the ground link then refuses to start."""
    from groundlink.web.roads import road_lines

    log = logger if logger is not None else _LOG
    o = config.origin
    origin = (o.lat_deg, o.lon_deg, o.alt_m)
    roads = None
    m = getattr(config, "map", None)
    if m is not None and m.file:
        roads = road_lines(m.file, origin, m.offset_enu_m)
        log.info("web: road map %s, %d lanes", m.file, roads["lanes"])
    view = WebView(config.web, origin, config.record.path, roads=roads,
                   send_statustext=None if mavlink is None else mavlink.send_statustext, logger=log)
    url = view.start()
    fg = config.foxglove
    if fg.enabled:
        from groundlink.adapters.foxglove_live import FoxgloveLive
        from groundlink.web.roads import lane_lines_enu

        lines = lane_lines_enu(m.file, origin, m.offset_enu_m) if m is not None and m.file else []
        view.foxglove = FoxgloveLive(view.picture, bind=fg.bind, port=fg.port, roads_enu=lines,
                                     update_interval_s=fg.update_interval_s, tls_cert_file=fg.tls_cert_file,
                                     tls_key_file=fg.tls_key_file)
        try:
            log.info("foxglove: the live view at %s", view.foxglove.start())
        except Exception:
            view.stop()
            raise
    if mavlink is not None:
        mavlink.watch_telemetry(view.on_telemetry, config.web.uav_telemetry_hz)
    if url:
        log.info("web: the operator view at %s (%s)", url,
                 "login required" if config.web.login_required else "no login: loopback only")
    return view
