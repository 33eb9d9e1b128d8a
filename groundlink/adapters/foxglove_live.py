"""The live picture for Foxglove: foxglove-sdk's WebSocket server (adapter; ``[foxglove]``, off by default).

Open ``ws://127.0.0.1:8765`` in Foxglove (Open connection -> Foxglove WebSocket): the Map panel shows
``/groundlink/tracks`` (LocationFixes) and ``/groundlink/uavs`` (LocationFix), the 3D panel
``/groundlink/tracks/scene``, ``/groundlink/uavs/scene`` and ``/groundlink/roads`` in the frame ``enu``,
the Log panel ``/groundlink/alerts`` (the messages of groundlink.adapters.foxglove_messages).

It reads the same picture as the web view (groundlink.web.picture) on a thread of its own, woken by the
picture's changes and at most every ``update_interval_s``, so the ground link's loop never builds a
Foxglove message; an alert is logged the moment it is raised. The server binds ``bind`` (127.0.0.1 by
default; anything else needs ``tls_cert_file``/``tls_key_file``: the SDK then accepts ``wss://`` only,
groundlink.web.config). Log times are the wall clock (the SDK's rule: ns from the Unix epoch).
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from groundlink.adapters import foxglove_messages as fx
from groundlink.web.picture import Picture

__all__ = ["FoxgloveLive"]

_LOG = logging.getLogger("groundlink.foxglove")
ROADS_EVERY_S = 5.0


class FoxgloveLive:
    """The server and its channels on a context of their own; :meth:`start` returns the URL."""

    def __init__(self, picture: Picture, *, bind: str = "127.0.0.1", port: int = 8765,
                 update_interval_s: float = 0.25, roads_enu: list | None = None,
                 tls_cert_file: str = "", tls_key_file: str = ""):
        import foxglove
        from foxglove import channels as fc

        self.picture = picture
        self.bind, self.port = bind, int(port)
        self.update_interval_s = float(update_interval_s)
        self.roads_enu = roads_enu or []
        self.tls = (tls_cert_file, tls_key_file) if tls_cert_file else None
        self.ctx = foxglove.Context()
        t = fx.TOPICS
        self.ch = {
            "tracks": fc.LocationFixesChannel(t["tracks"][0], context=self.ctx),
            "tracks_scene": fc.SceneUpdateChannel(t["tracks_scene"][0], context=self.ctx),
            "alerts": fc.LogChannel(t["alerts"][0], context=self.ctx),
            "uavs": fc.LocationFixChannel(t["uavs"][0], context=self.ctx),
            "uavs_scene": fc.SceneUpdateChannel(t["uavs_scene"][0], context=self.ctx),
            "roads": fc.SceneUpdateChannel(t["roads"][0], context=self.ctx),
        }
        self.server = None
        self.url = ""
        self.sent = 0
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        picture.add_listener(self._on_event)

    def start(self) -> str:
        import foxglove

        kw = {}
        if self.tls is not None:
            with open(self.tls[0], "rb") as c, open(self.tls[1], "rb") as k:
                kw = {"tls_cert": c.read(), "tls_key": k.read()}
        self.server = foxglove.start_server(name="groundwatch-groundlink", host=self.bind, port=self.port,
                                            context=self.ctx, **kw)
        self.port = int(self.server.port)
        host = self.bind if ":" not in self.bind else f"[{self.bind}]"
        self.url = f"{'wss' if self.tls else 'ws'}://{host}:{self.port}"
        self._thread = threading.Thread(target=self._run, name="groundlink-foxglove", daemon=True)
        self._thread.start()
        return self.url

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self.server is not None:
            self.server.stop()
            self.server = None

    def _on_event(self, kind: str, payload: dict) -> None:  # the writer's thread: only note it
        if kind == "alert":
            try:
                self.ch["alerts"].log(fx.alert_log(payload["t_s"], payload["level"], payload["text"],
                                                   payload["evidence"]), log_time=time.time_ns())
                self.sent += 1
            except Exception as exc:  # noqa: BLE001 -- a viewer must not stop the alerts
                _LOG.warning("foxglove: alert not logged: %s", exc)
        self._wake.set()

    def _run(self) -> None:
        roads_at = -1e18
        while not self._stop.is_set():
            self._wake.wait(1.0)  # the roads and UAVs at least every second for newly joined clients
            self._wake.clear()
            if self._stop.is_set():
                break
            try:
                roads_at = self._publish(roads_at)
            except Exception as exc:  # noqa: BLE001
                _LOG.warning("foxglove: picture not logged: %s: %s", type(exc).__name__, exc)
            self._stop.wait(self.update_interval_s)

    def _publish(self, roads_at: float) -> float:
        """One picture on every channel; the roads again every ROADS_EVERY_S (for clients that join)."""
        now = time.time_ns()
        t_s, rows = self.picture.tracks_now()
        t = t_s if t_s is not None else 0.0
        if rows:
            labels = [r[0] for r in rows]
            lat, lon = np.array([r[1] for r in rows]), np.array([r[2] for r in rows])
            xy = np.array([[r[3], r[4]] for r in rows])
            modes, levels = [r[5] for r in rows], [r[6] for r in rows]
            self.ch["tracks"].log(fx.track_fixes(t, labels, lat, lon, modes, levels), log_time=now)
            self.ch["tracks_scene"].log(fx.track_scene(t, labels, xy, modes, levels), log_time=now)
            self.sent += 2
        uavs = self.picture.uavs_now()
        for u in uavs:
            self.ch["uavs"].log(fx.uav_fix(t, u.sysid, u.lat, u.lon, u.height_m), log_time=now)
        if uavs:
            self.ch["uavs_scene"].log(fx.uav_scene(t, [(u.sysid, *u.enu_m) for u in uavs]), log_time=now)
        if self.roads_enu and self.ch["roads"].has_sinks() and time.monotonic() - roads_at >= ROADS_EVERY_S:
            self.ch["roads"].log(fx.road_scene(t, self.roads_enu), log_time=now)
            roads_at = time.monotonic()
        return roads_at
