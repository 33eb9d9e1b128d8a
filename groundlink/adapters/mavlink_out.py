"""The ground link on MAVLink: heartbeat, STATUSTEXT alerts to the GCS and every UAV, ROI commands.

Adapter layer (pymavlink, MAVLink 2). Identity (DESIGN.md "MAVLink identities"):

- **System id** ``system_id`` (default 250): the ground link's own system, configurable, never 255
  (ground control stations use 255) and not a UAV's (1..64 in this swarm).
- **Component** ``component_id`` (default 191, MAV_COMP_ID_ONBOARD_COMPUTER): the ground link is an
  application computer, the only component of its system; 191 is what MAVLink tools expect of "a
  computer running an application" and cannot clash with the payloads (191 of *their* UAV's system).
  190 (MISSIONPLANNER) is avoided: tools take it for a ground control station.
- **Heartbeat** at ``heartbeat_hz`` (1 Hz): ``MAV_TYPE_ONBOARD_CONTROLLER`` (18), ``MAV_AUTOPILOT_INVALID``
  (8), state ``MAV_STATE_ACTIVE``. Not MAV_TYPE_GCS: it is not a GCS, and an autopilot treats a GCS
  heartbeat as the GCS link's liveness (failsafes). MAVProxy and QGroundControl do not take an
  AUTOPILOT_INVALID heartbeat for a vehicle.

Alerts: :meth:`MavlinkOut.send_alert` sends the alert's text as STATUSTEXT (severity from its level,
groundlink.alerts; chunked beyond 50 characters with a fresh non-zero id) on every link: the ground
control station links (``gcs_urls``) and every UAV's autopilot link (``uavs``). The frames are packed
once and written to each link (signed there with the link's own key when it has one: MAVLink 2
signing, groundlink.adapters.mavlink_links), without waiting: a link that is down or full is reported in the
:class:`~groundlink.alerts.SendResult`, never waited for.

ROI (optional, ``roi_enabled``): :meth:`MavlinkOut.send_roi` tells one UAV's autopilot to point its
gimbal at a location: COMMAND_INT ``MAV_CMD_DO_SET_ROI_LOCATION`` (195), frame ``MAV_FRAME_GLOBAL``
(altitude AMSL; x, y latitude and longitude in degE7), param1 gimbal device 0 (all). It is re-sent
every ``roi_ack_timeout_s`` until a COMMAND_ACK comes back, at most ``roi_attempts`` times; the
outcome is in :meth:`MavlinkOut.roi_results`.

Security (issue 7, payload.security_events): the first frame of each kind (unsigned, wrongly signed,
replayed) a link refuses is reported to the ground link's reporter (default the process's, named
``groundlink``) with the link as its source; every report of that reporter (also rogue tracks and
alerts seen on Zenoh, groundlink.adapters.zenoh_in) goes out once as STATUSTEXT on every link (the
GCS links, where the alert console listens, and every UAV), from the service thread
(``stats['security_reports']``). Later refusals are only counted, in :meth:`MavlinkOut.link_stats`.

A service thread sends the heartbeats, reads every link (heartbeats heard, COMMAND_ACKs), reconnects
TCP links and flushes their buffers. Every call from the process loop takes one short lock and does
only non-blocking socket work.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import groundlink._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink

# isort: split
from groundlink._mavlink2 import mavlink
from groundlink.adapters.mavlink_links import Endpoint, parse_mavlink_url
from groundlink.alerts import (
    MAX_TEXT_CHARS,
    SendResult,
    StatusTextIds,
    alert_statustext_id,
    chunk_statustext,
    severity_of,
)
from payload.adapters.mavlink_signing import SigningSettings
from payload.security_events import SecurityEvent, SecurityReporter, process_reporter
from payload.wire.alert import Alert

__all__ = ["HeardSystem", "MavlinkOut", "MavlinkOutConfig", "RoiResult", "UavEndpoint"]

_LOG = logging.getLogger("groundlink.mavlink_out")
DEFAULT_SYSTEM_ID = 250
DEFAULT_COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
GCS_SYSTEM_ID = 255
MAX_WAIT_S = 0.05  # longest select() of the service thread
TELEMETRY_MESSAGES = ("GLOBAL_POSITION_INT", "GIMBAL_DEVICE_ATTITUDE_STATUS")  # watch_telemetry
TELEMETRY_REQUEST_S = 5.0  # SET_MESSAGE_INTERVAL again after this long without them (wall s)


@dataclass(frozen=True)
class UavEndpoint:
    """One UAV's autopilot link: its MAVLink ``sysid``, autopilot ``compid`` (1) and ``url``;
    ``signing`` the link's MAVLink 2 signing (its own key; None = unsigned)."""

    sysid: int
    url: str
    compid: int = 1
    signing: SigningSettings | None = None

    def __post_init__(self) -> None:
        if isinstance(self.sysid, bool) or not isinstance(self.sysid, int) or not 1 <= self.sysid <= 254:
            raise ValueError(f"uavs.sysid={self.sysid!r}: must be a MAVLink system id 1..254")
        if isinstance(self.compid, bool) or not isinstance(self.compid, int) or not 1 <= self.compid <= 255:
            raise ValueError(f"uavs.compid={self.compid!r}: must be 1..255 (1 = MAV_COMP_ID_AUTOPILOT1)")
        parse_mavlink_url(self.url, f"uavs[{self.sysid}].url")


@dataclass(frozen=True)
class MavlinkOutConfig:
    """Links and identity (module doc). ``gcs_urls``: ground control station links; ``uavs``: one
    :class:`UavEndpoint` per UAV; ``roi_enabled``: whether :meth:`MavlinkOut.send_roi` sends;
    ``gcs_signing``: MAVLink 2 signing of the GCS links (None = unsigned)."""

    gcs_urls: tuple[str, ...] = ()
    uavs: tuple[UavEndpoint, ...] = ()
    system_id: int = DEFAULT_SYSTEM_ID
    component_id: int = DEFAULT_COMPONENT_ID
    heartbeat_hz: float = 1.0
    roi_enabled: bool = False
    roi_attempts: int = 3
    roi_ack_timeout_s: float = 1.0
    udp_peer_timeout_s: float = 10.0
    gcs_signing: SigningSettings | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "gcs_urls", tuple(self.gcs_urls))
        object.__setattr__(self, "uavs", tuple(self.uavs))
        for i, url in enumerate(self.gcs_urls):
            parse_mavlink_url(url, f"gcs_urls[{i}]")
        sysids = [u.sysid for u in self.uavs]
        if len(set(sysids)) != len(sysids):
            raise ValueError(f"uavs={sysids}: each UAV system id once")
        sid = self.system_id
        if isinstance(sid, bool) or not isinstance(sid, int) or not 1 <= sid <= 254:
            raise ValueError(f"system_id={sid!r}: must be 1..254 (255 is the ground control station's)")
        if sid in sysids:
            raise ValueError(f"system_id={sid}: is a UAV's system id")
        cid = self.component_id
        if isinstance(cid, bool) or not isinstance(cid, int) or not 1 <= cid <= 255:
            raise ValueError(f"component_id={cid!r}: must be 1..255")
        if not (math.isfinite(self.heartbeat_hz) and 0 < self.heartbeat_hz <= 50):
            raise ValueError(f"heartbeat_hz={self.heartbeat_hz!r}: must be in (0, 50] Hz")
        n = self.roi_attempts
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"roi_attempts={self.roi_attempts!r}: must be an integer >= 1")
        if not (math.isfinite(self.roi_ack_timeout_s) and self.roi_ack_timeout_s > 0):
            raise ValueError(f"roi_ack_timeout_s={self.roi_ack_timeout_s!r}: must be > 0 s")
        if not self.gcs_urls and not self.uavs:
            raise ValueError("gcs_urls and uavs are both empty: alerts would go nowhere")


@dataclass(frozen=True)
class HeardSystem:
    """A MAVLink component heard on some link: its last HEARTBEAT and when (monotonic seconds)."""

    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    system_status: int
    last_heartbeat_s: float
    link: str


@dataclass
class RoiResult:
    """One ROI command: target, location, attempts so far, COMMAND_ACK result (None: none yet / never)."""

    uav_sysid: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    attempts: int = 0
    result: int | None = None
    done: bool = False
    last_sent_s: float = field(default=-math.inf, repr=False)


class MavlinkOut:
    """The ground link's MAVLink side (module doc). Also an :class:`groundlink.alerting.AlertSender`."""

    name = "mavlink"

    def __init__(
        self, config: MavlinkOutConfig, clock=time.monotonic, security: SecurityReporter | None = None
    ):
        self.config = config
        self.security = security if security is not None else process_reporter()
        self.security.adopt("groundlink", logging.getLogger("groundlink.security"))
        self._security_out: deque[SecurityEvent] = deque(maxlen=64)  # told from the service thread
        self._remove_sink = lambda: None
        self._clock = clock
        self._mav = mavlink.MAVLink(None, srcSystem=config.system_id, srcComponent=config.component_id)
        self._ids = StatusTextIds()
        self._lock = threading.Lock()
        self._gcs: list[Endpoint] = []
        self._uav: dict[int, Endpoint] = {}
        self._heard: dict[tuple[int, int], HeardSystem] = {}
        self._roi: deque[RoiResult] = deque(maxlen=256)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._next_heartbeat = 0.0
        self.stats = {"statustext_frames": 0, "alerts": 0, "heartbeats": 0, "roi_sent": 0, "acks": 0,
                      "security_reports": 0}
        self._telemetry = None  # (callback, interval_s, {sysid: next request s}): watch_telemetry

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self) -> MavlinkOut:
        """Open every link (udp binds now, raising OSError naming the URL; TCP connects in the
        background) and start the service thread."""
        if self._thread is not None:
            raise RuntimeError("MavlinkOut already started")
        kw = {"peer_timeout_s": self.config.udp_peer_timeout_s, "clock": self._clock}
        try:
            self._gcs = [Endpoint(u, signing=self.config.gcs_signing, **kw) for u in self.config.gcs_urls]
            self._uav = {u.sysid: Endpoint(u.url, signing=u.signing, **kw) for u in self.config.uavs}
        except Exception:
            self._close_links()
            raise
        for sysid, ep in self._uav.items():
            self._watch_signing(ep, f"uav {sysid} link ({ep.name})")
        for ep in self._gcs:
            self._watch_signing(ep, f"GCS link ({ep.name})")
        self._remove_sink = self.security.add_sink(self._on_security_event)
        with self._lock:
            for ep in self.endpoints():
                ep.service()
        self._thread = threading.Thread(target=self._run, name="groundlink-mavlink-out", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the service thread, close the links; logs every link's signing refusals, if any."""
        self._remove_sink()
        for name, st in self.link_stats().items():
            refused = {k: v for k, v in st.items() if k.startswith("signing_") and v}
            if refused:
                _LOG.info("MAVLink link %s closed: %s", name,
                          " ".join(f"{k}={v}" for k, v in sorted(refused.items())))
        if self._thread is not None and self.security.counts():
            _LOG.info("security: refusals so far (each told once): %s", self.security.summary())
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        if self._thread is not None:
            self._thread.join(timeout_s)
        self._close_links()
        for s in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                s.close()

    def __enter__(self) -> MavlinkOut:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _close_links(self) -> None:
        for ep in self.endpoints():
            ep.close()

    def endpoints(self) -> list[Endpoint]:
        return [*self._gcs, *self._uav.values()]

    # --- security --------------------------------------------------------------------------------
    def _watch_signing(self, ep: Endpoint, source: str) -> None:
        def refused(kind: str) -> None:  # on the service thread, inside the parse: only report
            self.security.report(f"mavlink_{kind}", source, f"{ep.name}: {kind} frame refused")

        ep.signing_gate.on_refusal = refused

    def _on_security_event(self, event: SecurityEvent) -> None:
        """A sink of the reporter: queued (any thread, perhaps one holding our lock), sent by the service
        thread."""
        self._security_out.append(event)
        self._wake()

    def _tell_security(self) -> None:
        while self._security_out:  # service thread, lock held
            event = self._security_out.popleft()
            text = "".join(c if " " <= c <= "~" else "?" for c in event.text)[:MAX_TEXT_CHARS]
            self._statustext_locked(text, event.severity)
            self.stats["security_reports"] += 1

    # --- sending ---------------------------------------------------------------------------------
    def _pack(self, msg) -> bytes:
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return bytes(buf)

    def _write_all(self, frames: Sequence[bytes], endpoints: Sequence[Endpoint]) -> SendResult:
        delivered, failed = [], []
        for ep in endpoints:
            ok, why = True, ""
            for f in frames:
                ok, why = ep.write(f)
                if not ok:
                    break
            if ok:
                delivered.append(ep.name)
            else:
                failed.append((ep.name, why))
        return SendResult(tuple(delivered), tuple(failed))

    def send_statustext(self, text: str, severity: int) -> SendResult:
        """``text`` as STATUSTEXT (chunked beyond 50 characters) on every link."""
        with self._lock:
            return self._statustext_locked(text, severity)

    def _statustext_locked(self, text: str, severity: int, alert_seq: int | None = None) -> SendResult:
        """:meth:`send_statustext` with the lock already held; an alert's text (``alert_seq``) goes in
        word chunks with the alert's own id (:func:`alert_statustext_id`), even in one chunk."""
        if alert_seq is None:
            chunks = chunk_statustext(text, severity, self._ids.next() if len(text) > 50 else 1)
        else:
            chunks = chunk_statustext(text, severity, alert_statustext_id(alert_seq), word_chunks=True,
                                      always_id=True)
        frames = [
            self._pack(self._mav.statustext_encode(c.severity, c.text.encode("ascii"), c.id, c.chunk_seq))
            for c in chunks
        ]
        self.stats["statustext_frames"] += len(frames)
        return self._write_all(frames, self.endpoints())

    def send_alert(self, alert: Alert) -> SendResult:
        """The alert's text as STATUSTEXT, severity by level, to the GCS links and every UAV: STATUSTEXT
        id the alert's own (its seq), so that a ground station hearing it both directly and routed by an
        autopilot (ArduPilot forwards it out of every other port) shows it once; in word chunks, so that
        level, track and behaviour are whole in the first chunk (ArduPilot logs chunk by chunk)."""
        with self._lock:
            result = self._statustext_locked(alert.text, severity_of(alert.level), alert.seq)
        self.stats["alerts"] += 1
        return result

    def send_roi(self, uav_sysid: int, lat_deg: float, lon_deg: float, alt_m: float) -> RoiResult | None:
        """Point UAV ``uav_sysid``'s gimbal at (lat, lon, alt AMSL m) (module doc); None when ROI is
        not enabled. The command is (re)sent from the service thread until ACKed."""
        if not self.config.roi_enabled:
            return None
        if uav_sysid not in self._uav:
            raise ValueError(f"uav_sysid={uav_sysid!r}: not one of the configured UAVs {sorted(self._uav)}")
        if not (abs(lat_deg) <= 90 and abs(lon_deg) <= 180 and math.isfinite(alt_m)):
            raise ValueError(f"location=({lat_deg}, {lon_deg}, {alt_m}): out of range or not finite")
        roi = RoiResult(uav_sysid, float(lat_deg), float(lon_deg), float(alt_m))
        with self._lock:
            for old in self._roi:  # a new ROI for a UAV supersedes the one still waiting
                if old.uav_sysid == uav_sysid and not old.done:
                    old.done = True
            self._roi.append(roi)
            self._send_roi_now(roi)
        self._wake()
        return roi

    def _send_roi_now(self, roi: RoiResult) -> None:
        uav = next(u for u in self.config.uavs if u.sysid == roi.uav_sysid)
        msg = self._mav.command_int_encode(
            roi.uav_sysid, uav.compid, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_DO_SET_ROI_LOCATION, 0, 0,
            0.0, 0.0, 0.0, 0.0, int(round(roi.lat_deg * 1e7)), int(round(roi.lon_deg * 1e7)), roi.alt_m,
        )
        ok, why = self._uav[roi.uav_sysid].write(self._pack(msg))
        roi.attempts += 1
        roi.last_sent_s = self._clock()
        self.stats["roi_sent"] += 1
        if not ok:
            _LOG.info("ROI to UAV %d not sent: %s", roi.uav_sysid, why)

    def roi_results(self) -> list[RoiResult]:
        with self._lock:
            return [dataclasses.replace(r) for r in self._roi]

    # --- what we hear ------------------------------------------------------------------------------
    def heard(self) -> dict[tuple[int, int], HeardSystem]:
        """(sysid, compid) -> the last heartbeat heard from that component, on any link."""
        with self._lock:
            return dict(self._heard)

    def link_stats(self) -> dict[str, dict[str, int]]:
        """Link name -> a copy of its counters (frames_in, bad_data, ..., signing_refused_<kind>)."""
        with self._lock:
            return {ep.name: dict(ep.stats) for ep in self.endpoints()}

    def link_states(self) -> dict[str, bool]:
        """Link name -> whether a write now reaches someone."""
        with self._lock:
            return {ep.name: ep.up for ep in self.endpoints()}

    # --- service thread ------------------------------------------------------------------------------
    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    def _run(self) -> None:
        period = 1.0 / self.config.heartbeat_hz
        while not self._stop.is_set():
            now = self._clock()
            with self._lock:
                if now >= self._next_heartbeat:
                    self._next_heartbeat = now + period
                    hb = self._pack(self._mav.heartbeat_encode(
                        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                        mavlink.MAV_STATE_ACTIVE,
                    ))
                    self._write_all([hb], self.endpoints())
                    self.stats["heartbeats"] += 1
                for ep in self.endpoints():
                    ep.service()
                    for msg in ep.receive():
                        self._on_message(ep, msg, now)
                self._tell_security()
                self._service_roi(now)
                self._service_telemetry(now)
                rd = [ep.sock for ep in self.endpoints() if ep.sock is not None and ep.state == "up"]
                wr = [ep.sock for ep in self.endpoints() if ep.sock is not None and ep.wants_write()]
            timeout = max(0.0, min(MAX_WAIT_S, self._next_heartbeat - self._clock()))
            try:
                r, _, _ = select.select([self._wake_r, *rd], wr, [], timeout)
            except (OSError, ValueError):  # a socket closed under us: go round again
                continue
            if self._wake_r in r:
                with contextlib.suppress(OSError):
                    self._wake_r.recv(4096)

    # --- UAV telemetry (the operator view, groundlink.web) -----------------------------------------------
    def watch_telemetry(self, callback, rate_hz: float) -> None:
        """Hand every TELEMETRY_MESSAGES message heard from a UAV's autopilot (its ``sysid``, component
        ``compid``) to ``callback(sysid, msg)`` on the service thread; with ``rate_hz`` > 0 also ask each
        UAV link for them at that rate (SET_MESSAGE_INTERVAL, per link: the payload's own streams are
        not touched), again every TELEMETRY_REQUEST_S until they come."""
        with self._lock:
            self._telemetry = (callback, 1e6 / rate_hz if rate_hz > 0 else 0.0, {})

    def _service_telemetry(self, now: float) -> None:
        if self._telemetry is None or not self._telemetry[1]:
            return
        _, interval_us, next_s = self._telemetry
        for sysid, ep in self._uav.items():
            if not ep.up or now < next_s.get(sysid, 0.0):
                continue
            next_s[sysid] = now + TELEMETRY_REQUEST_S
            compid = next(u.compid for u in self.config.uavs if u.sysid == sysid)
            for name in TELEMETRY_MESSAGES:
                ep.write(self._pack(self._mav.command_long_encode(
                    sysid, compid, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                    getattr(mavlink, f"MAVLINK_MSG_ID_{name}"), interval_us, 0, 0, 0, 0, 0)))

    def _on_message(self, ep: Endpoint, msg, now: float) -> None:
        t = msg.get_type()
        if self._telemetry is not None and t in TELEMETRY_MESSAGES:
            sysid = msg.get_srcSystem()
            uav = next((u for u in self.config.uavs if u.sysid == sysid), None)
            # the position from the autopilot; the gimbal's status from any component of that system
            if uav is not None and (t != "GLOBAL_POSITION_INT" or msg.get_srcComponent() == uav.compid):
                self._telemetry[2][sysid] = now + TELEMETRY_REQUEST_S * 6  # heard: ask again less often
                try:
                    self._telemetry[0](sysid, msg)
                except Exception as exc:  # noqa: BLE001 -- the view's failure must not stop the links
                    _LOG.warning("telemetry of uav %d: %s: %s", sysid, type(exc).__name__, exc)
            return
        if t == "HEARTBEAT":
            key = (msg.get_srcSystem(), msg.get_srcComponent())
            self._heard[key] = HeardSystem(key[0], key[1], msg.type, msg.autopilot, msg.system_status, now,
                                           ep.name)
        elif t == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_DO_SET_ROI_LOCATION:
            if getattr(msg, "target_system", 0) not in (0, self.config.system_id):
                return
            self.stats["acks"] += 1
            for roi in self._roi:
                if roi.uav_sysid == msg.get_srcSystem() and not roi.done and roi.attempts:
                    roi.result = int(msg.result)
                    roi.done = True

    def _service_roi(self, now: float) -> None:
        for roi in self._roi:
            if roi.done or now - roi.last_sent_s < self.config.roi_ack_timeout_s:
                continue
            if roi.attempts >= self.config.roi_attempts:
                roi.done = True
                _LOG.warning("ROI to UAV %d: no COMMAND_ACK after %d attempts", roi.uav_sysid, roi.attempts)
            else:
                self._send_roi_now(roi)

