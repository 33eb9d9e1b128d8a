"""An emulated MAVLink 2 autopilot (ArduPilot or PX4 flavour) flying a pose provider on the sim clock.

The process layer of the emulator's vehicle: one thread per vehicle runs a non-blocking loop over
its sockets (sitl.links), answers what it receives (parameters, commands via sitl.commands,
missions, TIMESYNC, STATUSTEXT into sitl.statustext_log) and sends each link's due messages
(sitl.streams schedule, sitl.telemetry builders) built from the pose of ``flight.pose(t_s)`` at the
clock's sim time and the gimbal's attitude. Wire behaviour per AUTOPILOTS.md / sitl.flavours.

Typical use::

    from sitl.vehicle import Vehicle, VehicleConfig
    with Vehicle(VehicleConfig(instance=0, flavour="ardupilot"), OrbitFlight((1000, 700), 500, 25, 500),
                 clock=SimClock(speedup=5)) as v:
        print(v.addresses)           # ['tcp:127.0.0.1:5760', ...]
        v.statustexts.records()     # STATUSTEXTs received so far

Received frames that fail to parse are counted (``stats['frames_malformed']``) and dropped; an
exception while handling a message is counted (``stats['handler_errors']``) and logged, never fatal.
With ``VehicleConfig.signing_key`` every link signs (link id = its channel) and refuses unsigned,
wrongly signed and replayed frames, counted in ``signing_gate`` (``signing_refused_<kind>``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import selectors
import socket
import threading
import time
from collections import deque
from typing import Protocol

import numpy as np

from payload.adapters.mavlink_signing import SigningGate, SigningSettings
from sitl._mavlink2 import mavlink
from sitl.clock import SimClock
from sitl.commands import CommandHandler, CommandRequest
from sitl.flavours import flavour_named
from sitl.flight import FlightPose
from sitl.gimbal import Gimbal, default_mount
from sitl.links import Link, TcpConnection, TcpServer, UdpInput, UdpOutput
from sitl.params import ARDUPILOT_SERIAL_CHANNELS, Param, default_params, sr_param_name
from sitl.statustext_log import StatusTextLog
from sitl.streams import StreamSchedule
from sitl.telemetry import TelemetryEncoder, VehicleState
from sitl.vehicle_config import VehicleConfig, parse_host_port

__all__ = ["FlightModel", "Vehicle", "VehicleConfig"]

_LOG = logging.getLogger("sitl.vehicle")
CHANNEL_TCP, CHANNEL_UDPOUT, CHANNEL_UDPIN = 0, 1, 2
MAX_POLL_S = 0.02  # longest wall-clock sleep of the loop (keeps a manual clock and stop() responsive)


class FlightModel(Protocol):
    """Anything with ``pose(t_s) -> FlightPose`` (sitl.flight.OrbitFlight, WaypointFlight)."""

    def pose(self, t_s: float) -> FlightPose: ...


class Vehicle:
    """One emulated UAV autopilot. :meth:`start` binds its sockets and starts its thread;
    :meth:`stop` (or leaving the ``with`` block) joins the thread and closes every socket."""

    def __init__(
        self,
        config: VehicleConfig,
        flight: FlightModel,
        clock: SimClock | None = None,
        gimbal: Gimbal | None = None,
    ):
        if not callable(getattr(flight, "pose", None)):
            raise ValueError(f"flight={flight!r}: must have a pose(t_s) -> FlightPose method")
        self.config = config
        self.flight = flight
        self.clock = clock if clock is not None else SimClock()
        # ArduPilot's mount of its SITL is the servo mount (MNT1_TYPE 1; sitl.gimbal, AUTOPILOTS.md)
        self.gimbal = gimbal if gimbal is not None else Gimbal(mount=default_mount(config.flavour))
        self.flavour = flavour_named(config.flavour)
        self.sysid = config.system_id
        self.encoder = TelemetryEncoder(self.flavour, config.frame, self.sysid, self.gimbal)
        self.params = default_params(self.flavour, config.frame, self.sysid)
        for ch in range(ARDUPILOT_SERIAL_CHANNELS) if not self.flavour.param_bytewise else ():
            for sid, hz in config.sr_group_rates().items():
                self.params.get(sr_param_name(ch, sid)).value = int(round(hz))
        self.statustexts = StatusTextLog(config.statustext_jsonl, config.statustext_timeout_s, self.sysid)
        self.commands = CommandHandler(self)
        self.home_enu = np.asarray(config.home_enu, dtype=float)
        self.home_geo = config.origin.enu_to_geodetic(self.home_enu)
        self.ready = threading.Event()
        self.stats = {
            "frames_received": 0,
            "frames_malformed": 0,
            "handler_errors": 0,
            "commands": 0,
            "tcp_clients": 0,
        }
        self._signing = (
            None
            if config.signing_key is None
            else SigningSettings(config.signing_key, 0, config.signing_allow_unsigned)
        )
        self.signing_gate = SigningGate(config.signing_allow_unsigned)  # every link's refusals
        self.commands_log: deque[tuple[float, int, int]] = deque(maxlen=1000)  # (t_s, command, result)
        self._lock = threading.Lock()
        self._state: VehicleState | None = None
        self._links: list[Link] = []
        self._tcp_links: dict[TcpConnection, Link] = {}
        self._tcp_server: TcpServer | None = None
        self._udpout: UdpOutput | None = None
        self._udpin: UdpInput | None = None
        self._sel: selectors.BaseSelector | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._tcp_client_seen = False
        self.tcp_port: int | None = None
        self.udpin_port: int | None = None
        self.udpout_local_port: int | None = None

    # --- lifecycle -----------------------------------------------------------------------------
    def start(self, timeout_s: float = 5.0) -> Vehicle:
        """Bind the sockets (raising OSError naming the port if one is taken), start the loop thread
        and wait until it runs (``ready`` is set). Returns ``self``."""
        if self._thread is not None:
            raise RuntimeError("start: vehicle already started")
        cfg = self.config
        self._sel = selectors.DefaultSelector()
        try:
            self._wake_r, self._wake_w = socket.socketpair()
            self._wake_r.setblocking(False)
            self._sel.register(self._wake_r, selectors.EVENT_READ, ("wake", None))
            if cfg.tcp_enabled:
                self._tcp_server = TcpServer(cfg.host, cfg.tcp_listen_port)
                self.tcp_port = self._tcp_server.port
                self._sel.register(self._tcp_server.sock, selectors.EVENT_READ, ("tcp_server", None))
            if cfg.udpout is not None:
                self._udpout = UdpOutput(cfg.host, parse_host_port("udpout", cfg.udpout))
                self.udpout_local_port = self._udpout.local_port
                link = self._new_link(f"udpout:{cfg.udpout}", CHANNEL_UDPOUT, self._udpout.write)
                link.enabled = not cfg.hold_udp_until_tcp_client
                self._sel.register(self._udpout.sock, selectors.EVENT_READ, ("udpout", link))
            if cfg.udpin is not None:
                host, port = parse_host_port("udpin", cfg.udpin)
                self._udpin = UdpInput(host, port, self._udpin_link)
                self.udpin_port = self._udpin.port
                self._sel.register(self._udpin.sock, selectors.EVENT_READ, ("udpin", None))
        except Exception:
            self._close_sockets()
            raise
        self._update_state(self.clock.now_s())
        self._thread = threading.Thread(target=self._run, name=f"sitl-vehicle-{self.sysid}", daemon=True)
        self._thread.start()
        if not self.ready.wait(timeout_s):
            self.stop()
            raise RuntimeError(f"vehicle {self.sysid}: loop did not start within {timeout_s} s")
        _LOG.info("vehicle %d (%s %s) listening on %s", self.sysid, cfg.flavour, cfg.frame, self.addresses)
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the loop, join its thread, close every socket, flush pending STATUSTEXT chunks."""
        self._stop.set()
        if self._wake_w is not None:
            with contextlib.suppress(OSError):
                self._wake_w.send(b"x")
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        self._close_sockets()
        self.statustexts.flush(self.clock.now_s(), force=True)

    def __enter__(self) -> Vehicle:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _close_sockets(self) -> None:
        for conn in list(self._tcp_links):
            conn.close()
        self._tcp_links.clear()
        for obj in (self._tcp_server, self._udpout, self._udpin, self._wake_r, self._wake_w):
            if obj is not None:
                with contextlib.suppress(OSError):
                    obj.close()
        if self._sel is not None:
            self._sel.close()
            self._sel = None

    @property
    def running(self) -> bool:
        """True while the loop thread runs."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def addresses(self) -> list[str]:
        """How a client reaches this vehicle, in pymavlink URL form (``udpin:`` for our udpout target)."""
        out = []
        if self.tcp_port is not None:
            out.append(f"tcp:{self.config.host}:{self.tcp_port}")
        if self._udpout is not None:
            out.append(f"udpin:{self.config.udpout}")
        if self.udpin_port is not None:
            out.append(f"udpout:{parse_host_port('udpin', self.config.udpin)[0]}:{self.udpin_port}")
        return out

    # --- state ---------------------------------------------------------------------------------
    def state(self) -> VehicleState:
        """The most recent state the vehicle reported from (thread-safe)."""
        with self._lock:
            assert self._state is not None, "state() before start()"
            return self._state

    def truth(self, t_s: float) -> FlightPose:
        """The flight model's pose at sim time ``t_s`` (the emulator's truth)."""
        return self.flight.pose(t_s)

    def links(self) -> list[Link]:
        with self._lock:
            return list(self._links)

    def _update_state(self, t_s: float) -> VehicleState:
        t_s = self.clock.quantise_ms(t_s)
        pose = self.flight.pose(t_s)
        lat, lon, alt = self.config.origin.enu_to_geodetic(pose.pos_enu)
        g = self.gimbal.update(pose)
        c = self.clock
        st = VehicleState(
            t_s=t_s,
            time_boot_ms=c.time_boot_ms(t_s),
            time_usec=c.time_usec(t_s),
            time_unix_usec=c.unix_usec(t_s),
            pose=pose,
            lat_deg=lat,
            lon_deg=lon,
            alt_m=alt,
            home_enu=self.home_enu,
            home_geo=self.home_geo,
            origin=self.config.origin,
            gimbal=g,
        )
        with self._lock:
            self._state = st
        return st

    # --- links ---------------------------------------------------------------------------------
    def _new_schedule(self, channel: int, now_s: float) -> StreamSchedule:
        base = {"HEARTBEAT": self.config.heartbeat_hz, **self.flavour.default_rates_hz}
        if self.flavour.timesync_interval_s:
            base["TIMESYNC"] = 1.0 / self.flavour.timesync_interval_s
        groups = {sid: members for sid, (_, members) in self.flavour.stream_groups.items()}
        group_rates = {}
        if groups and channel < ARDUPILOT_SERIAL_CHANNELS:
            group_rates = {sid: float(self.params.get(sr_param_name(channel, sid)).value) for sid in groups}
        sched = StreamSchedule(base, groups, group_rates, now_s)
        for name, hz in self.config.initial_rates_hz.items():
            if name not in self.encoder.names:
                raise ValueError(
                    f"initial_rates_hz key {name!r}: not a message this vehicle sends "
                    f"({sorted(self.encoder.names)})"
                )
            sched.set_interval(name, None if hz == 0 else 1.0 / hz, now_s)
        return sched

    def _new_link(self, name: str, channel: int, send) -> Link:
        link = Link(
            name,
            channel,
            self.sysid,
            self.config.compid,
            send,
            self._new_schedule(channel, self.clock.now_s()),
            None if self._signing is None else dataclasses.replace(self._signing, link_id=channel),
            self.signing_gate,
        )
        with self._lock:
            self._links.append(link)
        return link

    def _udpin_link(self, addr: tuple[str, int], send) -> Link:
        _LOG.info("vehicle %d: UDP peer %s:%d", self.sysid, *addr)
        return self._new_link(f"udpin:{addr[0]}:{addr[1]}", CHANNEL_UDPIN, send)

    def _drop_link(self, link: Link) -> None:
        with self._lock:
            if link in self._links:
                self._links.remove(link)

    # --- loop ----------------------------------------------------------------------------------
    def _run(self) -> None:
        self.ready.set()
        try:
            while not self._stop.is_set():
                now = self.clock.now_s()
                self._tick(now)
                nxt = min((ln.schedule.next_due_s() for ln in self._links if ln.enabled), default=math.inf)
                timeout = min(self.clock.wall_s_until(nxt), MAX_POLL_S)
                for key, _ in self._sel.select(max(timeout, 0.0)):
                    self._on_readable(*key.data)
                for conn in self._tcp_links:
                    conn.flush()
        except Exception:  # noqa: BLE001 -- report, then let stop() clean up
            _LOG.exception("vehicle %d: loop crashed", self.sysid)
            raise

    def _tick(self, now: float) -> None:
        st = self._update_state(now)
        for link in list(self._links):
            if not link.enabled:
                continue
            for name in link.schedule.due(now):
                link.send(self.encoder.build(name, st))
        self.statustexts.flush(now)

    def _on_readable(self, kind: str, obj) -> None:
        if kind == "wake":
            with contextlib.suppress(OSError):
                self._wake_r.recv(64)
        elif kind == "tcp_server":
            for conn in self._tcp_server.accept():
                link = self._new_link(f"tcp:{conn.addr[0]}:{conn.addr[1]}", CHANNEL_TCP, conn.write)
                self._tcp_links[conn] = link
                self._sel.register(conn.sock, selectors.EVENT_READ, ("tcp", conn))
                self.stats["tcp_clients"] += 1
                _LOG.info("vehicle %d: TCP client %s:%d", self.sysid, *conn.addr)
                if not self._tcp_client_seen:
                    self._tcp_client_seen = True
                    for ln in self._links:
                        ln.enabled = True
        elif kind == "tcp":
            link = self._tcp_links[obj]
            data = obj.receive()
            if data:
                self._feed(link, data)
            if obj.closed:
                self._sel.unregister(obj.sock)
                del self._tcp_links[obj]
                link.closed = True
                self._drop_link(link)
                _LOG.info("vehicle %d: TCP client %s:%d gone", self.sysid, *obj.addr)
        elif kind == "udpout":
            for data in self._udpout.receive():
                self._feed(obj, data)
        elif kind == "udpin":
            for link, data in self._udpin.receive():
                self._feed(link, data)

    def _feed(self, link: Link, data: bytes) -> None:
        bad_before = link.frames_malformed
        msgs = link.feed(data)
        self.stats["frames_malformed"] += link.frames_malformed - bad_before
        for msg in msgs:
            self.stats["frames_received"] += 1
            try:
                self._handle(link, msg)
            except Exception:  # noqa: BLE001 -- a bad message must not stop the vehicle
                self.stats["handler_errors"] += 1
                _LOG.exception("vehicle %d: error handling %s", self.sysid, msg.get_type())

    # --- handlers ------------------------------------------------------------------------------
    def _for_me(self, msg, component: bool = True) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and (not component or tc in (0, self.config.compid))

    def _handle(self, link: Link, msg) -> None:
        t = msg.get_type()
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            if self._for_me(msg):
                self._command(link, msg)
        elif t == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
            self.statustexts.add_chunk(
                self.clock.now_s(),
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                msg.severity,
                text,
                getattr(msg, "id", 0),
                getattr(msg, "chunk_seq", 0),
            )
        elif t == "TIMESYNC":
            if msg.tc1 == 0:
                link.send(mavlink.MAVLink_timesync_message(self.clock.time_ns(), msg.ts1))
        elif t == "REQUEST_DATA_STREAM":
            if self._for_me(msg):
                self._request_data_stream(link, msg)
        elif t == "PARAM_REQUEST_LIST":
            if self._for_me(msg):
                for i in range(len(self.params)):
                    link.send(self._param_value(self.params.at(i), i))
        elif t == "PARAM_REQUEST_READ":
            if self._for_me(msg):
                self._param_read(link, msg)
        elif t == "PARAM_SET":
            if self._for_me(msg):
                self._param_set(msg)
        elif t == "MISSION_REQUEST_LIST":
            if self._for_me(msg):
                link.send(
                    mavlink.MAVLink_mission_count_message(
                        msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
                    )
                )
        elif t == "MISSION_CLEAR_ALL":
            if self._for_me(msg):
                link.send(self._mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED))
        elif t == "MISSION_COUNT" and self._for_me(msg):
            link.send(
                self._mission_ack(
                    msg, mavlink.MAV_MISSION_ACCEPTED if msg.count == 0 else mavlink.MAV_MISSION_UNSUPPORTED
                )
            )

    def _mission_ack(self, msg, result: int):
        return mavlink.MAVLink_mission_ack_message(
            msg.get_srcSystem(), msg.get_srcComponent(), result, getattr(msg, "mission_type", 0)
        )

    def _command(self, link: Link, msg) -> None:
        req = CommandRequest.from_message(msg)
        result, replies = self.commands.handle(link, req)
        now = self.clock.now_s()
        self.stats["commands"] += 1
        self.commands_log.append((now, req.command, result))
        _LOG.debug(
            "vehicle %d: command %d from %d/%d -> %d",
            self.sysid,
            req.command,
            req.src_system,
            req.src_component,
            result,
        )
        link.send(
            mavlink.MAVLink_command_ack_message(req.command, result, 0, 0, req.src_system, req.src_component)
        )
        for r in replies:
            link.send(r)

    def _request_data_stream(self, link: Link, msg) -> None:
        """ArduPilot: set one stream group's rate (or all but PARAMS for MAV_DATA_STREAM_ALL) on this
        channel, as the SRn_* parameter; PX4 matches stream ids to message ids and so ignores groups."""
        groups = link.schedule.stream_groups()
        if not groups:
            return
        hz = float(msg.req_message_rate) if msg.start_stop else 0.0
        ids = (
            groups
            if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL
            else ((msg.req_stream_id,) if msg.req_stream_id in groups else ())
        )
        now = self.clock.now_s()
        for sid in ids:
            link.schedule.set_group_rate(sid, hz, now)
            if link.channel < ARDUPILOT_SERIAL_CHANNELS:
                self.params.get(sr_param_name(link.channel, sid)).value = int(round(hz))

    # --- parameters ----------------------------------------------------------------------------
    def _param_value(self, p: Param, index: int):
        return mavlink.MAVLink_param_value_message(
            p.name.encode(), self.params.encode(p), p.ptype, len(self.params), index
        )

    def _param_read(self, link: Link, msg) -> None:
        if msg.param_index >= 0:
            p = self.params.at(msg.param_index)
        else:
            pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
            p = self.params.get(pid)
        if p is not None:
            link.send(self._param_value(p, self.params.index_of(p.name)))

    def _param_set(self, msg) -> None:
        pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
        p = self.params.set_from_wire(pid, msg.param_value, msg.param_type)
        if p is None:
            _LOG.info("vehicle %d: PARAM_SET %r refused (unknown or out of range)", self.sysid, pid)
            return
        if pid.startswith("SR") and pid[2:3].isdigit() and self.flavour.stream_groups:
            ch = int(pid[2])
            suffix = pid[4:]
            sid = next(s for s, (suf, _) in self.flavour.stream_groups.items() if suf == suffix)
            now = self.clock.now_s()
            for link in self._links:
                if link.channel == ch:
                    link.schedule.set_group_rate(sid, float(p.value), now)
        pv = self._param_value(p, self.params.index_of(p.name))
        for link in list(self._links):  # PARAM_VALUE of a change goes to every channel, as ArduPilot
            link.send(pv)


def wait_until(predicate, timeout_s: float, poll_s: float = 0.005) -> bool:
    """Poll ``predicate`` until true or ``timeout_s`` wall seconds pass (for tests and tools)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return bool(predicate())
