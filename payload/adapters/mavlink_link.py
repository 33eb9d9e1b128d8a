"""The payload's MAVLink link to its autopilot (ArduPilot or PX4): identity, streams, pose intake, STATUSTEXT.

The adapter between the autopilot and the pose buffer (DESIGN.md "MAVLink identities", AUTOPILOTS.md):

- **Connection** by a MAVLink URL as mavutil and MAVProxy spell them: ``tcp:HOST:PORT`` (client;
  re-connected after a loss), ``udpin:HOST:PORT`` (listen; port 0 picks a free one, see
  :attr:`MavlinkLink.local_port`), ``udpout:HOST:PORT`` (send to the autopilot's UDP port),
  ``udp:HOST:PORT`` (mavutil's legacy name of udpin) and serial ``/dev/ttyX:BAUD`` (or
  ``/dev/ttyX,BAUD``; ``serial:`` prefix optional). Every connection is opened by
  :func:`open_connection`, the one place where MAVLink 2 signing will be set up (issue 7).
- **Identity**: the payload joins the autopilot's system as MAV_COMP_ID_ONBOARD_COMPUTER (191) with
  a 1 Hz HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID). The system id is the
  configured one, or learned from the autopilot's heartbeat (component 1, ``autopilot`` not
  INVALID); until then heartbeats go out as ``provisional_system_id`` so that a UDP autopilot
  learns where we are. The flavour (``"ardupilot"``, ``"px4"``, ``"generic"``) comes from the
  heartbeat's ``autopilot`` field.
- **Streams**: each wanted message is asked for with MAV_CMD_SET_MESSAGE_INTERVAL, one command in
  flight at a time, retried on no COMMAND_ACK. A message refused, never acknowledged, or not
  arriving within ``stream_timeout_s`` of its request falls back to REQUEST_DATA_STREAM of its
  ArduPilot stream group (ArduPilot: streams are off until asked); a stream that stops for
  ``stream_timeout_s`` is asked for again. Everything is asked again after the link comes (back)
  up and after an autopilot reboot.
- **Intake** (no maths beyond unpacking and units): GLOBAL_POSITION_INT degE7 -> deg, mm -> m
  (or LOCAL_POSITION_NED, NED -> ENU here, once), ATTITUDE_QUATERNION (body -> NED, as MAVLink
  sends it; ATTITUDE's Euler angles are turned into the quaternion when no ATTITUDE_QUATERNION
  comes), GIMBAL_DEVICE_ATTITUDE_STATUS q and flags; each stamp mapped onto the detection clock
  (payload.adapters.timesync, SYSTEM_TIME / TIMESYNC) and handed to the pose buffer, which refuses
  absurd samples (NaN, non-unit quaternion, time running backwards) with a reason; every refusal
  is counted per reason here (``<stream>_refused_<reason>``); frames failing their CRC are
  pymavlink's BAD_DATA (``frames_bad``). A reboot or clock jump (a new mapping epoch) clears the
  pose buffer.
- **STATUSTEXT** to the autopilot: at most 50 characters a frame, longer texts chunked with a
  non-zero ``id`` and ``chunk_seq`` (an empty terminating chunk when the length is a multiple of
  50), at a bounded rate: a token bucket of ``statustext_burst`` frames refilled at
  ``statustext_rate_hz`` frames/s, a text waiting (bounded queue) until all its chunks may go.
- **Security** (issue 7): the first refused frame of each kind (unsigned, wrongly signed, replayed)
  is reported to the link's :class:`~payload.security_events.SecurityReporter` (default the
  process's): one WARNING and one STATUSTEXT to the autopilot (severity ALERT, WARNING for unsigned),
  ``GW SECURITY uav2: replayed MAVLink frames refused on autopilot link``; later ones only count. The
  link is a sink of that reporter: every other security report of the process (tracks naming
  another UAV, payload.adapters.zenoh_bus) goes to the autopilot too, until :meth:`MavlinkLink.close`.
- **Liveness** by the wall clock only: no autopilot heartbeat for ``heartbeat_timeout_s`` is a lost
  link (``link_lost``); TCP and serial are closed and opened again every ``reconnect_interval_s``,
  UDP keeps its socket and resumes when heartbeats return.

Run :meth:`MavlinkLink.poll` from the process loop (never blocks beyond a TCP connect, itself at most
1 s or ``heartbeat_timeout_s``), or
:meth:`MavlinkLink.start` a thread that polls. :meth:`MavlinkLink.send_statustext` may be called
from any thread; every frame is sent from the polling thread.
"""

from __future__ import annotations

import contextlib
import logging
import math
import re
import select
import socket
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from payload._mavlink2 import mavlink, mavutil
from payload.adapters.mavlink_signing import SigningGate, SigningSettings, apply_signing
from payload.adapters.timesync import ClockMapper
from payload.maths.frames import euler_to_quaternion
from payload.pose_buffer import PoseBuffer
from payload.security_events import SecurityEvent, SecurityReporter, process_reporter

__all__ = [
    "DEFAULT_STREAM_RATES_HZ",
    "STATUSTEXT_CHUNK_LEN",
    "MavlinkLink",
    "MavlinkLinkConfig",
    "chunk_statustext",
    "open_connection",
    "parse_url",
]

_LOG = logging.getLogger("payload.mavlink")

MAV_COMP_ID_ONBOARD_COMPUTER = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
STATUSTEXT_CHUNK_LEN = 50
MAX_STATUSTEXT_ID = 0xFFFF

DEFAULT_STREAM_RATES_HZ: Mapping[str, float] = MappingProxyType(
    {
        "GLOBAL_POSITION_INT": 10.0,
        "ATTITUDE_QUATERNION": 10.0,
        "GIMBAL_DEVICE_ATTITUDE_STATUS": 10.0,
        "SYSTEM_TIME": 1.0,
    }
)
# ArduPilot stream group of each message (GCS_Mavlink.cpp STREAM_*_msgs), for REQUEST_DATA_STREAM.
STREAM_GROUP = MappingProxyType(
    {
        "GLOBAL_POSITION_INT": mavlink.MAV_DATA_STREAM_POSITION,
        "LOCAL_POSITION_NED": mavlink.MAV_DATA_STREAM_POSITION,
        "ATTITUDE": mavlink.MAV_DATA_STREAM_EXTRA1,
        "ATTITUDE_QUATERNION": mavlink.MAV_DATA_STREAM_EXTRA1,  # brings ATTITUDE, which also serves
        "SYSTEM_TIME": mavlink.MAV_DATA_STREAM_EXTRA3,
        "GIMBAL_DEVICE_ATTITUDE_STATUS": mavlink.MAV_DATA_STREAM_EXTRA3,
    }
)
# A requested stream counts as arriving when any of these arrives.
_SERVED_BY = MappingProxyType(
    {
        "ATTITUDE_QUATERNION": ("ATTITUDE_QUATERNION", "ATTITUDE"),
        "ATTITUDE": ("ATTITUDE", "ATTITUDE_QUATERNION"),
    }
)
_FLAVOURS = MappingProxyType(
    {mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", mavlink.MAV_AUTOPILOT_PX4: "px4"}
)
POSITION_SOURCES = ("global", "local")
URL_KINDS = ("tcp", "udpin", "udpout", "serial")
_REOPENED = ("tcp", "serial")  # closed and opened again on loss; UDP keeps its socket


# --- URLs and connections ------------------------------------------------------------------------
def parse_url(url: str) -> tuple[str, str, int | None]:
    """``(kind, address, baud)`` of a MAVLink URL: kind in :data:`URL_KINDS`, address ``HOST:PORT``
    or the serial device, baud for serial (None if not given).

    Raises:
        ValueError: not one of the forms in the module docstring (names the url and the reason).
    """
    if not isinstance(url, str) or not url:
        raise ValueError(f"url={url!r}: must be a MAVLink URL such as 'udpin:127.0.0.1:14550'")
    for prefix, kind in (("tcp:", "tcp"), ("udpin:", "udpin"), ("udpout:", "udpout"), ("udp:", "udpin")):
        if url.startswith(prefix):
            host, sep, port = url[len(prefix) :].rpartition(":")
            lo = 0 if kind == "udpin" else 1
            if not sep or not host or not port.isdigit() or not lo <= int(port) <= 65535:
                raise ValueError(f"url={url!r}: {prefix} needs HOST:PORT with a port {lo}..65535")
            return kind, f"{host}:{int(port)}", None
    dev = url[len("serial:") :] if url.startswith("serial:") else url
    if dev.startswith("/dev/") or re.fullmatch(r"COM\d+([:,]\d+)?", dev):
        m = re.fullmatch(r"(.+?)[:,](\d+)", dev)
        if m:
            baud = int(m.group(2))
            if baud <= 0:
                raise ValueError(f"url={url!r}: baud rate {baud} must be > 0")
            return "serial", m.group(1), baud
        return "serial", dev, None
    raise ValueError(
        f"url={url!r}: not a MAVLink URL (tcp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT, /dev/ttyX:BAUD)"
    )


class _BoundedTcp(mavutil.mavtcp):
    """pymavlink's TCP client with a bounded connect: ``mavtcp`` connects with a blocking socket and
    no time-out, so a connect whose SYN goes unanswered (a listener whose accept queue is full, a peer
    gone from the network) holds the calling thread for the kernel's SYN retries (about 2 minutes on
    Linux), and the payload's whole loop with it."""

    def __init__(self, address: str, connect_timeout_s: float, **kw) -> None:
        self.connect_timeout_s = float(connect_timeout_s)
        super().__init__(address, retries=1, **kw)

    def do_connect(self) -> None:
        self.port = socket.create_connection(self.destination_addr, timeout=self.connect_timeout_s)
        self.port.setblocking(False)
        mavutil.set_close_on_exec(self.port.fileno())
        self.port.setsockopt(socket.SOL_TCP, socket.TCP_NODELAY, 1)


def open_connection(
    url: str,
    source_system: int,
    source_component: int,
    baud: int = 57600,
    udp_timeout_s: float = 0.0,
    signing: SigningSettings | None = None,
    gate: SigningGate | None = None,
    connect_timeout_s: float = 1.0,
):
    """Open one MAVLink 2 connection (a pymavlink ``mavfile``) from our identity.

    The single place every (re)connection is made, so a re-connected link is signed too: with
    ``signing`` (payload.adapters.mavlink_signing; key from a file readable by its owner only) every
    outgoing frame is signed, and incoming frames unsigned, wrongly signed or replayed are refused
    (unless ``signing.allow_unsigned``) and counted by ``gate`` (a new :class:`SigningGate` if None).
    TCP is tried once, for at most ``connect_timeout_s`` (no blocking retries); mavutil's own
    auto-reconnect is off, the link re-connects by itself.

    Raises:
        ValueError: a bad URL. OSError: the connection cannot be opened (TCP refused, port taken).
    """
    kind, address, url_baud = parse_url(url)
    common = dict(source_system=source_system, source_component=source_component, autoreconnect=False)
    if kind == "tcp":
        conn = _BoundedTcp(address, connect_timeout_s, **common)
    elif kind == "udpin":
        conn = mavutil.mavlink_connection("udpin:" + address, udp_timeout=udp_timeout_s, **common)
    elif kind == "udpout":
        conn = mavutil.mavlink_connection("udpout:" + address, **common)
    else:
        conn = mavutil.mavlink_connection(address, baud=url_baud or baud, **common)
    if signing is not None:
        apply_signing(conn.mav, signing, gate if gate is not None else SigningGate(signing.allow_unsigned))
    return conn


def chunk_statustext(text: str, max_chunks: int) -> tuple[list[bytes], bool]:
    """STATUSTEXT payloads of ``text``: ASCII (others become '?'), 50 bytes a chunk; a text whose
    length is a non-zero multiple of 50 and needs chunking gets an empty terminating chunk. Texts
    longer than ``max_chunks`` chunks are cut. Returns (chunks, truncated)."""
    raw = text.encode("ascii", "replace")
    limit = max_chunks * STATUSTEXT_CHUNK_LEN - (1 if max_chunks > 1 else 0)
    truncated = len(raw) > max(limit, STATUSTEXT_CHUNK_LEN)
    if len(raw) <= STATUSTEXT_CHUNK_LEN:
        return [raw], False
    raw = raw[:limit]
    chunks = [raw[i : i + STATUSTEXT_CHUNK_LEN] for i in range(0, len(raw), STATUSTEXT_CHUNK_LEN)]
    if len(chunks[-1]) == STATUSTEXT_CHUNK_LEN:
        chunks.append(b"")
    return chunks, truncated


# --- configuration -------------------------------------------------------------------------------
def _pos(name: str, value: float, zero_ok: bool = False) -> None:
    v = float(value)
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not zero_ok):
        raise ValueError(f"{name}={value!r}: must be a finite number {'>=' if zero_ok else '>'} 0")


@dataclass(frozen=True)
class MavlinkLinkConfig:
    """The link's settings (wall-clock seconds for every time-out; rates in Hz of the autopilot's clock).

    ``url``; ``baud`` for a serial URL without one; ``system_id`` of the autopilot (None = learn it
    from its heartbeat), ``provisional_system_id`` for our heartbeats until then;
    ``autopilot_component`` (1); ``component_id`` (191, ours); ``heartbeat_interval_s`` of ours,
    ``heartbeat_timeout_s`` for the autopilot's; ``reconnect_interval_s`` (TCP, serial);
    ``command_timeout_s`` and ``command_attempts`` per SET_MESSAGE_INTERVAL; ``stream_timeout_s``
    before a missing stream falls back or is asked again; ``stream_rates_hz`` message name -> Hz;
    ``statustext_rate_hz`` (frames/s) and ``statustext_burst`` (frames; also the most chunks of
    one text), ``statustext_queue_len`` texts waiting; ``position_source`` ``"global"``
    (GLOBAL_POSITION_INT) or ``"local"`` (LOCAL_POSITION_NED, valid only when the EKF origin is the
    swarm origin); ``timesync_interval_s`` between TIMESYNC requests (None = none; needed for a
    ``"timesync"`` clock mapper); ``gimbal_component`` whose GIMBAL_DEVICE_ATTITUDE_STATUS is used
    (None = the autopilot's, which ArduPilot uses; another component stamps with its own clock) and
    ``gimbal_device_id`` (None = any); ``signing`` MAVLink 2 signing of the link (None = unsigned;
    payload.adapters.mavlink_signing).
    """

    url: str
    baud: int = 57600
    system_id: int | None = None
    provisional_system_id: int = 1
    autopilot_component: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER
    heartbeat_interval_s: float = 1.0
    heartbeat_timeout_s: float = 3.0
    reconnect_interval_s: float = 1.0
    command_timeout_s: float = 0.5
    command_attempts: int = 3
    stream_timeout_s: float = 3.0
    stream_rates_hz: Mapping[str, float] = field(default_factory=lambda: DEFAULT_STREAM_RATES_HZ)
    statustext_rate_hz: float = 2.0
    statustext_burst: int = 10
    statustext_queue_len: int = 32
    position_source: str = "global"
    timesync_interval_s: float | None = None
    gimbal_component: int | None = None
    gimbal_device_id: int | None = None
    signing: SigningSettings | None = None

    def __post_init__(self) -> None:
        parse_url(self.url)
        if self.signing is not None and not isinstance(self.signing, SigningSettings):
            raise ValueError(f"signing={type(self.signing).__name__}: must be a SigningSettings or None")
        if not isinstance(self.baud, int) or self.baud <= 0:
            raise ValueError(f"baud={self.baud!r}: must be a positive integer")
        for name in ("system_id", "provisional_system_id"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or not 1 <= v <= 255):
                raise ValueError(f"{name}={v!r}: must be an integer 1..255")
        for name in ("autopilot_component", "component_id"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 1 <= v <= 255:
                raise ValueError(f"{name}={v!r}: must be an integer 1..255")
        for name in (
            "heartbeat_interval_s",
            "heartbeat_timeout_s",
            "reconnect_interval_s",
            "command_timeout_s",
            "stream_timeout_s",
            "statustext_rate_hz",
        ):
            _pos(name, getattr(self, name))
        if self.timesync_interval_s is not None:
            _pos("timesync_interval_s", self.timesync_interval_s)
        for name in ("command_attempts", "statustext_burst", "statustext_queue_len"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}={v!r}: must be an integer >= 1")
        for name, hz in self.stream_rates_hz.items():
            if not hasattr(mavlink, f"MAVLINK_MSG_ID_{name}"):
                raise ValueError(f"stream_rates_hz key {name!r}: not a MAVLink message name")
            _pos(f"stream_rates_hz[{name!r}]", hz)
        if self.position_source not in POSITION_SOURCES:
            raise ValueError(f"position_source={self.position_source!r}: must be one of {POSITION_SOURCES}")
        for name in ("gimbal_component", "gimbal_device_id"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or not 0 <= v <= 255):
                raise ValueError(f"{name}={v!r}: must be an integer 0..255 or None")


# --- stream requests -----------------------------------------------------------------------------
@dataclass
class _Stream:
    """One wanted message: state ``pending`` -> ``sent`` -> ``accepted`` | ``refused`` | ``no_ack``."""

    name: str
    msg_id: int
    rate_hz: float
    state: str = "pending"
    attempts: int = 0
    sent_at: float = 0.0
    result: int | None = None
    settled_at: float = 0.0  # when the ACK (or its absence) was settled, or the fallback sent
    fallback_sent: bool = False
    last_seen: float | None = None


@dataclass(frozen=True)
class StreamStatus:
    """What :meth:`MavlinkLink.stream_status` reports per wanted message."""

    state: str
    result: int | None
    fallback_sent: bool
    arriving: bool


# --- the link ------------------------------------------------------------------------------------
class MavlinkLink:
    """The link (module docstring).

    Args:
        config: :class:`MavlinkLinkConfig`.
        pose_buffer: where pose samples go (payload.pose_buffer.PoseBuffer).
        clock_mapper: the autopilot clock -> detection clock mapping (default: SYSTEM_TIME).
        wall: monotonic wall clock for liveness, time-outs and rates (injectable).
        local_clock: our clock for TIMESYNC, seconds (default ``time.time``; the detection clock
            when the mapper's source is ``"timesync"``).
        security: where refused frames are reported (default the process's reporter).

    Attributes:
        state: ``"disconnected"`` (no transport: TCP down), ``"waiting"`` (no autopilot heartbeat
            yet), ``"up"``, ``"lost"`` (heartbeats stopped; UDP keeps listening).
        flavour: ``"ardupilot"``, ``"px4"``, ``"generic"`` or None before a heartbeat.
        system_id: our (= the autopilot's) system id, None until known.
        counters: Counter of events and refusals (names in :meth:`counters_snapshot`'s docstring).
    """

    def __init__(
        self,
        config: MavlinkLinkConfig,
        pose_buffer: PoseBuffer,
        clock_mapper: ClockMapper | None = None,
        wall: Callable[[], float] = time.monotonic,
        local_clock: Callable[[], float] = time.time,
        security: SecurityReporter | None = None,
    ):
        self.config = config
        self.pose_buffer = pose_buffer
        self.clock_mapper = clock_mapper if clock_mapper is not None else ClockMapper()
        self._wall = wall
        self._local_clock = local_clock
        self.kind = parse_url(config.url)[0]
        self.state = "disconnected"
        self.flavour: str | None = None
        self.system_id: int | None = config.system_id
        self._last_seq: dict[tuple[int, int], int] = {}  # per sender, for the sequence-gap counts
        self.autopilot_type: int | None = None
        self.counters: Counter[str] = Counter()
        self._conn = None
        self._tcp_closed = False
        self._next_connect = -math.inf
        self._connected_at = 0.0
        self._last_hb_rx: float | None = None
        self._next_hb_tx = -math.inf
        self._next_timesync = -math.inf
        self._timesync_sent: dict[int, float] = {}
        self._streams = [
            _Stream(n, getattr(mavlink, f"MAVLINK_MSG_ID_{n}"), float(hz))
            for n, hz in config.stream_rates_hz.items()
        ]
        self._inflight: _Stream | None = None
        self._group_rate_hz: dict[int, float] = {}
        for st in self._streams:
            g = STREAM_GROUP.get(st.name)
            if g is not None:
                self._group_rate_hz[g] = max(self._group_rate_hz.get(g, 0.0), st.rate_hz)
        self._group_sent_at: dict[int, float] = {}
        self._aq_seen = False
        self._epoch = self.clock_mapper.epoch
        self._text_lock = threading.Lock()
        self._texts: deque[tuple[int, list[bytes]]] = deque()
        self._tokens = float(config.statustext_burst)
        self._tokens_at: float | None = None
        self._text_id = 0
        self._connect_failure_logged = False
        self._feed_parser = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._poll_lock = threading.Lock()
        self.signing_gate = SigningGate(config.signing.allow_unsigned if config.signing else False)
        self.signing_gate.on_refusal = self._on_signing_refusal
        self.security = security if security is not None else process_reporter()
        if config.system_id is not None:
            self.security.adopt(f"uav{config.system_id}", logging.getLogger("payload.security"))
        self._remove_sink = self.security.add_sink(self._on_security_event)

    # --- lifecycle -----------------------------------------------------------------------------
    @property
    def local_port(self) -> int | None:
        """The local UDP/TCP port of the open connection (udpin with port 0: the one picked)."""
        port = getattr(self._conn, "port", None)
        try:
            return int(port.getsockname()[1]) if port is not None else None
        except (OSError, AttributeError, IndexError, TypeError):
            return None

    def start(self) -> MavlinkLink:
        """Run :meth:`poll` in a daemon thread until :meth:`stop`. Returns ``self``."""
        if self._thread is not None:
            raise RuntimeError("start: the link's thread is already running")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="payload-mavlink", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the thread (if started) and close the connection."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        self._thread = None
        self.close()

    def close(self) -> None:
        """Close the connection for good (also stops telling the process's security reports); logs
        the link's counters and the signing refusals counted, if any."""
        self._remove_sink()
        if self.counters:
            counts = self.counters_snapshot()
            _LOG.info("MAVLink link counters: %s", " ".join(f"{k}={v}" for k, v in sorted(counts.items())))
        refused = self.signing_gate.snapshot()
        if refused and self._conn is not None:
            _LOG.info("MAVLink link closed: %s", " ".join(f"{k}={v}" for k, v in sorted(refused.items())))
        if self.security.counts() and self._conn is not None:
            _LOG.info("security: refusals so far (each told once): %s", self.security.summary())
        with self._poll_lock:
            self._close_conn()
            self.state = "disconnected"

    def __enter__(self) -> MavlinkLink:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.poll()
            except Exception:  # noqa: BLE001 -- the link must outlive any one bad moment
                self.counters["poll_errors"] += 1
                _LOG.exception("MAVLink link: poll failed")
            fd = self._fileno()
            if fd is None:
                self._stop.wait(0.02)
                continue
            try:
                select.select([fd], [], [], 0.01)
            except (OSError, ValueError):
                self._stop.wait(0.01)

    def _fileno(self) -> int | None:
        port = getattr(self._conn, "port", None)
        try:
            if port is not None and hasattr(port, "fileno"):
                return port.fileno()
            fd = getattr(self._conn, "fd", None)
            return fd if isinstance(fd, int) and fd >= 0 else None
        except (OSError, ValueError):
            return None

    # --- connection ----------------------------------------------------------------------------
    def _our_sysid(self) -> int:
        return self.system_id if self.system_id is not None else self.config.provisional_system_id

    def _open(self, now: float) -> None:
        cfg = self.config
        self.counters["connect_attempts"] += 1
        try:
            conn = open_connection(
                cfg.url,
                self._our_sysid(),
                cfg.component_id,
                cfg.baud,
                cfg.heartbeat_timeout_s,
                signing=cfg.signing,
                gate=self.signing_gate,
                connect_timeout_s=min(1.0, cfg.heartbeat_timeout_s),
            )
        except (OSError, ImportError) as exc:  # ImportError: pyserial missing for a serial URL
            self.counters["connect_failures"] += 1
            self._next_connect = now + cfg.reconnect_interval_s
            if not self._connect_failure_logged:  # once per outage
                self._connect_failure_logged = True
                _LOG.info(
                    "MAVLink link: cannot connect %s (%s), retrying every %.1f s",
                    cfg.url,
                    exc,
                    cfg.reconnect_interval_s,
                )
            return
        self._connect_failure_logged = False
        if self.kind == "tcp":
            self._tcp_closed = False
            conn.handle_eof = self._on_tcp_closed  # replaces mavutil's print-and-reconnect
            conn.handle_disconnect = self._on_tcp_closed
        self._conn = conn
        self._connected_at = now
        self._last_hb_rx = None
        self._next_hb_tx = now
        self.counters["connects"] += 1
        self._set_state("waiting")
        _LOG.info("MAVLink link: opened %s", cfg.url)

    def _on_tcp_closed(self) -> None:
        self._tcp_closed = True

    def _close_conn(self) -> None:
        if self._conn is not None:
            self._last_seq.clear()  # a new connection starts new sequences
            with contextlib.suppress(Exception):
                self._conn.close()
            self._conn = None

    def _set_state(self, state: str) -> None:
        if state != self.state:
            _LOG.info("MAVLink link: %s -> %s", self.state, state)
            self.state = state

    def _drop_connection(self, now: float, why: str) -> None:
        if self.state == "up":
            self.counters["link_lost"] += 1
        _LOG.warning("MAVLink link: %s, re-connecting every %.1f s", why, self.config.reconnect_interval_s)
        self._close_conn()
        self._next_connect = now + self.config.reconnect_interval_s
        self._set_state("disconnected")

    # --- the loop ------------------------------------------------------------------------------
    def poll(self, max_messages: int = 2000) -> int:
        """One pass: (re)connect if due, take every waiting message, send what is due. Returns the
        number of messages handled. Never blocks (a TCP connect is one attempt, bounded in time)."""
        with self._poll_lock:
            now = self._wall()
            if self._conn is None:
                if now >= self._next_connect:
                    self._open(now)
                if self._conn is None:
                    return 0
            handled = self._receive(now, max_messages)
            if self._conn is None:
                return handled
            self._liveness(now)
            if self._conn is None:
                return handled
            self._send_due(now)
            return handled

    def _receive(self, now: float, max_messages: int) -> int:
        handled = 0
        while handled < max_messages:
            try:
                msg = self._conn.recv_msg()
            except OSError as exc:
                self.counters["io_errors"] += 1
                if self.kind in _REOPENED:
                    self._drop_connection(now, f"{self.kind} error ({exc})")
                    return handled
                break
            except Exception:  # noqa: BLE001 -- a parser exception is a bad frame, never fatal
                self.counters["frames_bad"] += 1
                continue
            if self._tcp_closed:
                self.counters["tcp_closed"] += 1
                if msg is not None:
                    self._handle(msg, now)
                self._drop_connection(now, "TCP connection closed by the autopilot")
                return handled
            if msg is None:
                break
            handled += 1
            self._handle(msg, now)
        return handled

    def feed(self, data: bytes) -> int:
        """Handle raw received bytes as if they had come over the connection (replay, fuzzing:
        issue 7); frames may be split across calls. Returns the messages handled. Never raises on
        bad bytes: they are counted (``frames_bad``)."""
        with self._poll_lock:
            if self._feed_parser is None:
                self._feed_parser = mavlink.MAVLink(None)
                self._feed_parser.robust_parsing = True
                if self.config.signing is not None:
                    apply_signing(self._feed_parser, self.config.signing, self.signing_gate)
            try:
                msgs = self._feed_parser.parse_buffer(bytes(data)) or []
            except Exception:  # noqa: BLE001 -- pymavlink raises on some malformed input
                self.counters["frames_bad"] += 1
                self._feed_parser = None
                return 0
            now = self._wall()
            for msg in msgs:
                self._handle(msg, now)
            return len(msgs)

    def _liveness(self, now: float) -> None:
        cfg = self.config
        ref = self._last_hb_rx if self._last_hb_rx is not None else self._connected_at
        if now - ref <= cfg.heartbeat_timeout_s:
            return
        if self.state == "up":
            self.counters["link_lost"] += 1
            _LOG.warning("MAVLink link: no autopilot heartbeat for %.1f s: link lost", now - ref)
            self._set_state("lost")
        if self.kind in _REOPENED:
            self._drop_connection(now, f"no heartbeat on {self.kind}")

    def _send_due(self, now: float) -> None:
        cfg = self.config
        if now >= self._next_hb_tx:
            self._send(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                    mavlink.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                    3,
                )
            )
            self.counters["heartbeats_sent"] += 1
            self._next_hb_tx = max(self._next_hb_tx + cfg.heartbeat_interval_s, now)
        if self.state == "up":
            self._step_streams(now)
            if cfg.timesync_interval_s is not None and now >= self._next_timesync:
                self._send_timesync_request()
                self._next_timesync = now + cfg.timesync_interval_s
        self._flush_statustext(now)

    def _send(self, msg) -> None:
        if self._conn is None:  # fed bytes (feed(): replay, fuzzing) with no connection to answer on
            return
        try:
            self._conn.mav.send(msg)
        except OSError:
            self.counters["io_errors"] += 1

    # --- receiving -----------------------------------------------------------------------------
    def _handle(self, msg, now: float) -> None:
        t = msg.get_type()
        if t == "BAD_DATA":
            self.counters["frames_bad"] += 1
            return
        self.counters["frames_received"] += 1
        self._count_sequence(msg)
        if t == "HEARTBEAT":
            self._on_heartbeat(msg, now)
            return
        if self.system_id is None or msg.get_srcSystem() != self.system_id:
            self.counters["frames_foreign"] += 1
            return
        comp = msg.get_srcComponent()
        if t == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            want = self.config.gimbal_component
            if comp != (self.config.autopilot_component if want is None else want):
                self.counters["frames_foreign"] += 1
                return
        elif comp != self.config.autopilot_component:
            self.counters["frames_foreign"] += 1
            return
        self._mark_seen(t, now)
        handler = _HANDLERS.get(t)
        if handler is not None:
            handler(self, msg, now)

    def _count_sequence(self, msg) -> None:
        """Sequence gaps per sender (system, component): the autopilot's in ``packets_lost``, every other
        sender's in ``packets_lost_foreign``. ArduPilot routes other ports' frames onto this link with
        their own sequence numbers, and senders that share an identity (two clients as 255/190)
        interleave theirs: their gaps say nothing about this link (AUTOPILOTS.md)."""
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        seq = msg.get_seq()
        last = self._last_seq.get(key)
        self._last_seq[key] = seq
        if last is None:
            return
        gap = (seq - last - 1) % 256
        if gap:
            own = key == (self.system_id, self.config.autopilot_component)
            self.counters["packets_lost" if own else "packets_lost_foreign"] += gap

    def _on_heartbeat(self, msg, now: float) -> None:
        cfg = self.config
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if comp != cfg.autopilot_component or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            return
        if cfg.system_id is not None and src != cfg.system_id:
            self.counters["frames_foreign"] += 1
            return
        if self.system_id is not None and src != self.system_id:
            if self.state == "up":  # another autopilot while ours is alive: not ours
                self.counters["frames_foreign"] += 1
                return
            _LOG.warning("MAVLink link: autopilot system id changed %d -> %d", self.system_id, src)
        if self.system_id != src:
            self.system_id = src
            self.security.adopt(f"uav{src}", logging.getLogger("payload.security"))
            if self._conn is not None:
                self._conn.mav.srcSystem = src
        self.flavour = _FLAVOURS.get(msg.autopilot, "generic")
        self.autopilot_type = msg.type
        self._last_hb_rx = now
        self.counters["heartbeats_received"] += 1
        if self.state != "up":
            self.counters["link_up"] += 1
            _LOG.info(
                "MAVLink link: autopilot %d/%d (%s, type %d) up on %s",
                src,
                comp,
                self.flavour,
                msg.type,
                cfg.url,
            )
            self._set_state("up")
            self._next_hb_tx = now  # introduce ourselves at once
            self._restart_streams()

    def _check_epoch(self, now: float) -> None:
        m = self.clock_mapper
        if m.epoch != self._epoch:
            self._epoch = m.epoch
            self.pose_buffer.clear()
            self.counters["pose_cleared"] += 1
            _LOG.warning("MAVLink link: autopilot clock changed (reboot or jump): pose buffer cleared")
            self._restart_streams()

    def _map(self, time_boot_ms: int, now: float) -> float | None:
        try:
            t = self.clock_mapper.map_boot_ms(int(time_boot_ms))
        except ValueError:
            self.counters["pose_refused_bad_time"] += 1
            return None
        self._check_epoch(now)
        if t is None:
            self.counters["pose_unmapped"] += 1
        return t

    def _count(self, stream: str, reason: str | None) -> None:
        if reason is None:
            self.counters[f"{stream}_samples"] += 1
        else:
            self.counters[f"{stream}_refused_{reason}"] += 1

    def _on_global_position(self, msg, now: float) -> None:
        if self.config.position_source != "global":
            return
        t = self._map(msg.time_boot_ms, now)
        if t is not None:
            self._count(
                "position",
                self.pose_buffer.add_position_geodetic(t, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3),
            )

    def _on_local_position(self, msg, now: float) -> None:
        if self.config.position_source != "local":
            return
        t = self._map(msg.time_boot_ms, now)
        if t is not None:  # NED -> ENU, once, here
            self._count("position", self.pose_buffer.add_position_enu(t, np.array([msg.y, msg.x, -msg.z])))

    def _on_attitude_quaternion(self, msg, now: float) -> None:
        self._aq_seen = True
        t = self._map(msg.time_boot_ms, now)
        if t is not None:
            self._count(
                "attitude", self.pose_buffer.add_attitude(t, np.array([msg.q1, msg.q2, msg.q3, msg.q4]))
            )

    def _on_attitude(self, msg, now: float) -> None:
        if self._aq_seen:
            return  # the quaternion stream is the attitude source; do not mix two streams
        t = self._map(msg.time_boot_ms, now)
        if t is None:
            return
        angles = (msg.roll, msg.pitch, msg.yaw)
        q = euler_to_quaternion(*angles) if all(math.isfinite(a) for a in angles) else np.full(4, np.nan)
        self._count("attitude", self.pose_buffer.add_attitude(t, q))  # NaN angles: refused as not_finite

    def _on_gimbal(self, msg, now: float) -> None:
        dev = self.config.gimbal_device_id
        if dev is not None and getattr(msg, "gimbal_device_id", 0) not in (0, dev):
            self.counters["frames_foreign"] += 1
            return
        t = self._map(msg.time_boot_ms, now)
        if t is not None:
            self._count(
                "gimbal", self.pose_buffer.add_gimbal(t, np.asarray(msg.q, dtype=float), int(msg.flags))
            )

    def _on_system_time(self, msg, now: float) -> None:
        try:
            reason = self.clock_mapper.on_system_time(int(msg.time_unix_usec), int(msg.time_boot_ms))
        except ValueError:
            reason = "bad_time"
        self._check_epoch(now)
        if reason is not None and reason != "ignored":
            self.counters[f"system_time_refused_{reason}"] += 1

    def _on_timesync(self, msg, now: float) -> None:
        if msg.tc1 == 0:  # the autopilot asks (ArduPilot every 10 s): answer with our clock
            self._send(mavlink.MAVLink_timesync_message(int(self._local_clock() * 1e9), msg.ts1))
            return
        sent = self._timesync_sent.pop(int(msg.ts1), None)
        if sent is None:
            return
        reason = self.clock_mapper.on_timesync(sent, self._local_clock(), msg.tc1 * 1e-9)
        self._check_epoch(now)
        if reason is not None and reason != "ignored":
            self.counters[f"timesync_refused_{reason}"] += 1

    def _send_timesync_request(self) -> None:
        t = self._local_clock()
        ns = int(t * 1e9)
        self._timesync_sent[ns] = t
        while len(self._timesync_sent) > 8:
            del self._timesync_sent[next(iter(self._timesync_sent))]
        self._send(mavlink.MAVLink_timesync_message(0, ns))
        self.counters["timesync_sent"] += 1

    def _on_command_ack(self, msg, now: float) -> None:
        if msg.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL or self._inflight is None:
            return
        ts, tc = getattr(msg, "target_system", 0), getattr(msg, "target_component", 0)
        if ts not in (0, self.system_id) or tc not in (0, self.config.component_id):
            return
        s = self._inflight
        if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
            s.sent_at = now
            return
        s.result = int(msg.result)
        s.settled_at = now
        if msg.result == mavlink.MAV_RESULT_ACCEPTED:
            s.state = "accepted"
            self.counters["stream_requests_accepted"] += 1
        else:
            s.state = "refused"
            self.counters["stream_requests_refused"] += 1
            _LOG.info("MAVLink link: SET_MESSAGE_INTERVAL %s refused (result %d)", s.name, msg.result)
        self._inflight = None

    # --- stream requests -----------------------------------------------------------------------
    def _restart_streams(self) -> None:
        self._inflight = None
        self._group_sent_at.clear()
        self._aq_seen = False
        for s in self._streams:
            s.state, s.attempts, s.result, s.fallback_sent, s.last_seen = "pending", 0, None, False, None

    def _mark_seen(self, name: str, now: float) -> None:
        for s in self._streams:
            if name in _SERVED_BY.get(s.name, (s.name,)):
                s.last_seen = now

    def _step_streams(self, now: float) -> None:
        cfg = self.config
        s = self._inflight
        if s is not None and now - s.sent_at > cfg.command_timeout_s:
            if s.attempts < cfg.command_attempts:
                self._send_interval(s, now)
            else:
                s.state, s.settled_at = "no_ack", now
                self.counters["stream_requests_unanswered"] += 1
                _LOG.info("MAVLink link: SET_MESSAGE_INTERVAL %s: no COMMAND_ACK", s.name)
                self._inflight = None
        if self._inflight is None:
            nxt = next((x for x in self._streams if x.state == "pending"), None)
            if nxt is not None:
                self._send_interval(nxt, now)
        groups: set[int] = set()
        for x in self._streams:
            if x.state not in ("accepted", "refused", "no_ack"):
                continue
            arriving = x.last_seen is not None and now - x.last_seen <= cfg.stream_timeout_s
            if arriving:
                continue
            waited = now - x.settled_at
            if not x.fallback_sent and (x.state != "accepted" or waited > cfg.stream_timeout_s):
                group = STREAM_GROUP.get(x.name)
                if group is not None:
                    groups.add(group)
                x.fallback_sent, x.settled_at = True, now
            elif x.fallback_sent and waited > cfg.stream_timeout_s:
                x.state, x.attempts, x.fallback_sent = "pending", 0, False  # ask again from the start
                self.counters["stream_rerequests"] += 1
        for group in sorted(groups):
            last = self._group_sent_at.get(group)
            if last is not None and now - last <= cfg.stream_timeout_s:
                continue  # asked for moments ago (for another of its messages): do not ask again
            self._group_sent_at[group] = now
            hz = max(1, math.ceil(self._group_rate_hz[group]))  # the group's fastest wanted message
            self._send(
                mavlink.MAVLink_request_data_stream_message(
                    self.system_id, cfg.autopilot_component, group, hz, 1
                )
            )
            self.counters["data_stream_requests"] += 1
            _LOG.info("MAVLink link: REQUEST_DATA_STREAM %d at %d Hz (fallback)", group, hz)

    def _send_interval(self, s: _Stream, now: float) -> None:
        cfg = self.config
        self._send(
            mavlink.MAVLink_command_long_message(
                self.system_id,
                cfg.autopilot_component,
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                min(s.attempts, 255),
                float(s.msg_id),
                1e6 / s.rate_hz,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            )
        )
        s.attempts += 1
        s.state, s.sent_at = "sent", now
        self._inflight = s
        self.counters["stream_requests_sent"] += 1

    def stream_status(self) -> dict[str, StreamStatus]:
        """Per wanted message: request state, ACK result, whether the fallback went out, arriving now."""
        now = self._wall()
        return {
            s.name: StreamStatus(
                s.state,
                s.result,
                s.fallback_sent,
                s.last_seen is not None and now - s.last_seen <= self.config.stream_timeout_s,
            )
            for s in self._streams
        }

    # --- security -----------------------------------------------------------------------------
    def _on_signing_refusal(self, kind: str) -> None:
        self.security.report(f"mavlink_{kind}", "autopilot link", f"{self.config.url}: {kind} frame refused")

    def _on_security_event(self, event: SecurityEvent) -> None:
        if self.send_statustext(event.text, event.severity):
            self.counters["security_reports_sent"] += 1

    # --- STATUSTEXT ----------------------------------------------------------------------------
    def send_statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> bool:
        """Queue a STATUSTEXT to the autopilot (any thread). Returns False if the queue is full (the
        text is dropped and counted). Texts longer than ``statustext_burst`` chunks are cut (counted).

        Raises:
            ValueError: ``severity`` not 0..7 (MAV_SEVERITY) or ``text`` not a non-empty str.
        """
        if isinstance(severity, bool) or not isinstance(severity, int) or not 0 <= severity <= 7:
            raise ValueError(f"severity={severity!r}: must be a MAV_SEVERITY 0 (EMERGENCY) .. 7 (DEBUG)")
        if not isinstance(text, str) or not text:
            raise ValueError(f"text={text!r}: must be a non-empty string")
        chunks, truncated = chunk_statustext(text, self.config.statustext_burst)
        with self._text_lock:
            if truncated:
                self.counters["statustext_truncated"] += 1
            if len(self._texts) >= self.config.statustext_queue_len:
                self.counters["statustext_dropped"] += 1
                return False
            self._texts.append((severity, chunks))
            self.counters["statustext_queued"] += 1
            return True

    def _flush_statustext(self, now: float) -> None:
        cfg = self.config
        if self._tokens_at is not None:
            self._tokens = min(
                float(cfg.statustext_burst), self._tokens + (now - self._tokens_at) * cfg.statustext_rate_hz
            )
        self._tokens_at = now
        while True:
            with self._text_lock:
                if not self._texts or self._tokens < len(self._texts[0][1]):
                    return
                severity, chunks = self._texts.popleft()
            self._tokens -= len(chunks)
            text_id = 0
            if len(chunks) > 1:
                self._text_id = self._text_id % MAX_STATUSTEXT_ID + 1
                text_id = self._text_id
            for seq, chunk in enumerate(chunks):
                self._send(mavlink.MAVLink_statustext_message(severity, chunk, text_id, seq))
                self.counters["statustext_frames_sent"] += 1
            self.counters["statustext_sent"] += 1

    def statustext_pending(self) -> int:
        """Texts waiting for the rate limit or the link."""
        with self._text_lock:
            return len(self._texts)

    # --- reporting -----------------------------------------------------------------------------
    def counters_snapshot(self) -> dict[str, int]:
        """A copy of the counters. Names: connect_attempts, connect_failures, connects, link_up,
        link_lost, tcp_closed, io_errors, poll_errors, packets_lost (the autopilot's sequence gaps),
        packets_lost_foreign (other senders' gaps: routed frames, shared ids), frames_received,
        frames_bad (CRC/parse), frames_foreign (other systems/components), heartbeats_sent,
        heartbeats_received, stream_requests_sent / _accepted / _refused / _unanswered,
        stream_rerequests, data_stream_requests, pose_unmapped (no clock mapping yet),
        pose_refused_bad_time, pose_cleared, position_samples, attitude_samples, gimbal_samples,
        <stream>_refused_<reason> (pose_buffer reasons), system_time_refused_<reason>,
        timesync_sent, timesync_refused_<reason>, statustext_queued / _sent / _frames_sent /
        _dropped / _truncated; with signing, signing_refused_bad_signature (another key),
        signing_refused_replayed and signing_refused_unsigned (signing_accepted_* when unsigned
        frames are allowed); a refused frame is also one of frames_bad; security_reports_sent (first
        refusals told as STATUSTEXT, payload.security_events)."""
        with self._poll_lock, self._text_lock:
            out = dict(self.counters)
        out.update(self.signing_gate.snapshot())
        return out


_HANDLERS: dict[str, Callable[[MavlinkLink, object, float], None]] = {
    "GLOBAL_POSITION_INT": MavlinkLink._on_global_position,
    "LOCAL_POSITION_NED": MavlinkLink._on_local_position,
    "ATTITUDE_QUATERNION": MavlinkLink._on_attitude_quaternion,
    "ATTITUDE": MavlinkLink._on_attitude,
    "GIMBAL_DEVICE_ATTITUDE_STATUS": MavlinkLink._on_gimbal,
    "SYSTEM_TIME": MavlinkLink._on_system_time,
    "TIMESYNC": MavlinkLink._on_timesync,
    "COMMAND_ACK": MavlinkLink._on_command_ack,
}
