"""Zenoh bus adapter: configuration from plain values, publish, subscribe, liveliness (eclipse-zenoh 1.x).

zenoh-python has no asyncio API and its callbacks run on zenoh's threads, where blocking is
forbidden. So every subscription here is a Python callback that only copies the payload out of
the sample and appends it to a bounded :class:`Receiver` (a short lock, never a wait), counting
what it has to drop; the process loop polls or drains receivers from its own thread, optionally
sleeping in :meth:`Bus.wait` until any receiver has something. No maths, no decoding in callbacks.

Usage::

    settings = ZenohSettings(mode="peer", listen=("tcp/127.0.0.1:7447",))
    with Bus(settings) as bus:
        tracks = bus.subscribe(keys.all_tracks_expr("alpha", "local"), capacity=256)
        peers = bus.watch_alive(keys.alive_expr("alpha", "payload"))
        bus.declare_alive(keys.alive_key("alpha", "payload", "uav3"))
        while running:
            bus.wait(0.1)
            for msg in tracks.drain():      # Received(key, payload, rx_monotonic_s)
                ...
            for ev in peers.drain():        # AliveEvent(key, alive, rx_monotonic_s)
                ...
            bus.publish(keys.tracks_key("alpha", 3, "local"), wire.encode(batch))

Quirks of zenoh-python 1.x this module absorbs (see also the test helper):

- The default config listens on ``tcp/[::]:0`` in peer mode (all interfaces): the builder always
  writes ``listen/endpoints``, empty if none are given.
- A client whose router is down fails in ``zenoh.open`` (``ZError: Unable to connect``); a peer
  whose connect endpoint is down opens anyway (after ~0.5 s) and keeps retrying.
- Bad config values raise ``zenoh.ZError`` from ``insert_json5``; here they are refused earlier
  with a ValueError naming the field.
- ``zenoh.RingChannel`` drops silently and ``zenoh.FifoChannel`` blocks zenoh's thread when full;
  hence the counting Python-side :class:`Receiver`.
- The send queue holds 2 batches of 64 kB per priority by default: a message of four or more
  fragments, put with congestion control DROP, is lost when the send thread is slow to run (a busy
  CPU, not the network); the builder sets :data:`TX_QUEUE_BATCHES`.
- Liveliness: a token's DELETE reaches watchers when its session closes or its process dies (the
  TCP link closes); ``history=True`` reports tokens already present.

Receive-side identity (issue 7): every data subscription looks, as the loop drains it, at each
sample's header: a track or detection batch whose body names a UAV other than its key's
(payload.security_events.identity_mismatch) is reported to the bus's
:class:`~payload.security_events.SecurityReporter` (the operator hears of it once per kind and key's
UAV). The sample is still handed on: the process refuses and counts it (``key_mismatch``).
``subscribe(..., remote_only=True)`` takes only other sessions' samples (a process watching a key it
publishes on itself, for samples that are not its own).
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, Literal, NamedTuple, TypeVar

import zenoh

from payload.security_events import SecurityReporter, identity_mismatch, process_reporter

Mode = Literal["peer", "client", "router"]
DropPolicy = Literal["oldest", "newest"]

MODES = ("peer", "client", "router")
PROTOCOLS = ("tcp", "udp", "tls", "quic")
DEFAULT_CAPACITY = 1024
DEFAULT_MAX_PAYLOAD_BYTES = 8 * 1024 * 1024  # > the largest wire message (20,000 tracks = 5.1 MB)

_ENDPOINT_RE = re.compile(
    r"(?P<proto>[a-z]+)/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(?P<port>[0-9]{1,5})"
)
_EXTRA_KEY_RE = re.compile(r"[a-z_]+(/[a-z_0-9]+)*")
_RESERVED_EXTRA = ("mode", "listen", "connect", "scouting")
TX_QUEUE_BATCHES = 16
"""Batches (of ``transport/link/tx/batch_size``, 64 kB) each priority's send queue holds: zenoh's
limit, against its default of 2. A 1,000-track batch is ~256 kB (four to five batches); with 2 slots
each put waits on the send thread for every further fragment, at most
``congestion_control/drop/max_wait_before_drop_fragments`` (50 ms), and a loaded 2-core machine
missed that: whole batches were dropped, on an idle loopback link. 16 slots take ~1 MB in flight per
priority before DROP publishers drop (memory is allocated lazily). ``extra`` may override it."""
CONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
"""How often a session retries a ``connect`` endpoint that is down (zenoh's default: 1 s, doubling to
4 s). A payload killed and restarted by systemd listens again ~2 s later; its peers and the emulator,
which connect to it, then took up to 4 s more to find it (measured: 3.7 s from its READY to its
first peer and first detections, tests/integration/test_payload_restart.py). At most 1 s here; an
attempt at a dead endpoint costs one refused TCP connection."""
_TX_PRIORITIES = ("control", "real_time", "interactive_high", "interactive_low", "data_high", "data",
                  "data_low", "background")
PLAIN_WARNING = (
    "ZENOH IS PLAIN: no TLS, no authentication, no access control; anyone on the network can join, "
    "inject tracks or alerts and listen (demo only; configure [zenoh.tls], README 'Zenoh TLS and "
    "access control')"
)

T = TypeVar("T")


class BusError(RuntimeError):
    """The bus could not do what was asked (open failed, closed, bad key expression)."""


class Received(NamedTuple):
    """One sample of a data subscription: ``payload`` is a private copy of the bytes."""

    key: str
    payload: bytes
    rx_monotonic_s: float


class AliveEvent(NamedTuple):
    """A liveliness token appeared (``alive=True``) or went away (``alive=False``)."""

    key: str
    alive: bool
    rx_monotonic_s: float


def _bad(field_name: str, value: object, why: str) -> ValueError:
    return ValueError(f"zenoh.{field_name}={value!r}: {why}")


def check_endpoint(field_name: str, endpoint: object, *, listen: bool) -> str:
    """``<proto>/<host>:<port>`` with proto tcp|udp|tls|quic, host a name, IPv4 or [IPv6], port 1..65535
    (0 allowed for listen endpoints: the system picks one). Raises ValueError naming the field."""
    if not isinstance(endpoint, str):
        raise _bad(field_name, endpoint, "an endpoint must be a string like 'tcp/127.0.0.1:7447'")
    m = _ENDPOINT_RE.fullmatch(endpoint)
    if m is None:
        raise _bad(field_name, endpoint, "not of the form <proto>/<host>:<port>, e.g. 'tcp/127.0.0.1:7447'")
    if m["proto"] not in PROTOCOLS:
        raise _bad(field_name, endpoint, f"protocol {m['proto']!r} is not one of {PROTOCOLS}")
    port = int(m["port"])
    if not (0 if listen else 1) <= port <= 65535:
        raise _bad(field_name, endpoint, f"port {port} outside [{0 if listen else 1}, 65535]")
    return endpoint


def _readable_file(field_name: str, value: object) -> str:
    if not isinstance(value, str | Path) or not str(value):
        raise _bad(field_name, value, "must be the path of a PEM file")
    path = Path(value)
    if not path.is_file():
        raise _bad(field_name, str(value), "no such file (see README 'Zenoh TLS and access control')")
    try:
        with path.open("rb") as f:
            head = f.read(64)
    except OSError as exc:
        raise _bad(field_name, str(value), f"cannot be read ({exc.strerror})") from None
    if b"-----BEGIN " not in head:
        raise _bad(field_name, str(value), "not a PEM file (no '-----BEGIN ' line)")
    return str(path)


@dataclass(frozen=True)
class TlsSettings:
    """Zenoh TLS with the swarm CA (payload.adapters.zenoh_certs): ``ca_file`` the CA certificate
    every peer must be signed by, ``cert_file`` / ``key_file`` this process's certificate and key
    (PEM; the certificate's common name is who this process is to access control), ``mtls``: demand
    a CA-signed certificate of every process connecting (mutual authentication; on by default),
    ``verify_name``: check the listener's certificate names the host connected to (off: swarm
    certificates name processes, not hosts). Each file must exist and be readable (ValueError).
    Mapped onto ``transport/link/tls`` (both the listen and the connect side use the same pair).
    """

    ca_file: str
    cert_file: str
    key_file: str
    mtls: bool = True
    verify_name: bool = False

    def __post_init__(self) -> None:
        for name in ("ca_file", "cert_file", "key_file"):
            object.__setattr__(self, name, _readable_file(f"tls.{name}", getattr(self, name)))
        for name in ("mtls", "verify_name"):
            if not isinstance(getattr(self, name), bool):
                raise _bad(f"tls.{name}", getattr(self, name), "must be true or false")

    def config_items(self) -> list[tuple[str, object]]:
        """``(config path, value)`` pairs under ``transport/link/tls``."""
        base = "transport/link/tls/"
        return [
            (base + "root_ca_certificate", self.ca_file),
            (base + "listen_certificate", self.cert_file),
            (base + "listen_private_key", self.key_file),
            (base + "connect_certificate", self.cert_file),
            (base + "connect_private_key", self.key_file),
            (base + "enable_mtls", self.mtls),
            (base + "verify_name_on_connect", self.verify_name),
        ]


@dataclass(frozen=True)
class ZenohSettings:
    """Plain-value Zenoh configuration (from the process's TOML config or flags).

    ``mode``: ``peer`` (UAVs, peer-to-peer), ``client`` (through a router), ``router`` (serves;
    ``zenohd`` in deployments). ``listen`` / ``connect``: endpoints ``tcp/127.0.0.1:7447``.
    ``multicast_scouting``: UDP multicast discovery (off by default; tests keep it off).
    ``gossip_scouting``: peers learn of each other through the peers they connect to (on by
    default, as in zenoh). ``extra``: further config paths -> JSON-serialisable values, inserted
    last (e.g. TLS certificate paths under ``transport/link/tls``), not one of mode, listen,
    connect, scouting. ``tls``: :class:`TlsSettings` (None: plain, unauthenticated Zenoh, for
    the demo; :attr:`is_plain`); with it every endpoint must be ``tls/``.

    Rules: a router must listen somewhere; a client must not listen and must connect somewhere
    unless multicast scouting is on. Refusals are ValueErrors naming the field and the value.
    """

    mode: Mode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    extra: Mapping[str, object] = field(default_factory=dict)
    tls: TlsSettings | None = None

    @property
    def is_plain(self) -> bool:
        """No TLS: anyone on the network can join, publish and listen."""
        return self.tls is None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise _bad("mode", self.mode, f"must be one of {MODES}")
        for name in ("listen", "connect"):
            value = getattr(self, name)
            if isinstance(value, str) or not isinstance(value, tuple | list):
                raise _bad(name, value, "must be a list of endpoints")
            object.__setattr__(self, name, tuple(value))
            for i, ep in enumerate(self.__getattribute__(name)):
                check_endpoint(f"{name}[{i}]", ep, listen=name == "listen")
        for name in ("multicast_scouting", "gossip_scouting"):
            if not isinstance(getattr(self, name), bool):
                raise _bad(name, getattr(self, name), "must be true or false")
        if self.mode == "router" and not self.listen:
            raise _bad("listen", self.listen, "a router must listen on at least one endpoint")
        if self.mode == "client" and self.listen:
            raise _bad("listen", self.listen, "a client does not listen; use mode 'peer' or 'router'")
        if self.mode == "client" and not self.connect and not self.multicast_scouting:
            raise _bad("connect", self.connect, "a client needs a router endpoint (or multicast scouting)")
        if not isinstance(self.extra, Mapping):
            raise _bad("extra", self.extra, "must be a table of config path -> value")
        for key, value in self.extra.items():
            if not isinstance(key, str) or not _EXTRA_KEY_RE.fullmatch(key):
                raise _bad("extra", key, "config paths look like 'transport/link/tls/root_ca_certificate'")
            if key.split("/")[0] in _RESERVED_EXTRA:
                raise _bad(f"extra.{key}", value, "set by the named settings, not through extra")
            try:
                json.dumps(value, allow_nan=False)
            except (TypeError, ValueError) as exc:
                raise _bad(f"extra.{key}", value, f"not JSON-serialisable ({exc})") from None
        if self.tls is not None:
            if not isinstance(self.tls, TlsSettings):
                raise _bad("tls", self.tls, "must be TlsSettings or None")
            for name in ("listen", "connect"):
                for i, ep in enumerate(getattr(self, name)):
                    if not ep.startswith("tls/"):
                        raise _bad(f"{name}[{i}]", ep, "with TLS configured every endpoint must be tls/...")


def build_config(settings: ZenohSettings) -> zenoh.Config:
    """A ``zenoh.Config`` from ``settings`` (validated at their construction)."""
    if not isinstance(settings, ZenohSettings):
        raise TypeError(f"settings must be ZenohSettings, not {type(settings).__name__}")
    cfg = zenoh.Config()
    items: list[tuple[str, object]] = [
        ("mode", settings.mode),
        ("listen/endpoints", list(settings.listen)),
        ("connect/endpoints", list(settings.connect)),
        ("scouting/multicast/enabled", settings.multicast_scouting),
        ("scouting/gossip/enabled", settings.gossip_scouting),
        *((f"transport/link/tx/queue/size/{prio}", TX_QUEUE_BATCHES) for prio in _TX_PRIORITIES),
        ("connect/retry", CONNECT_RETRY),
        *(settings.tls.config_items() if settings.tls is not None else ()),
        *settings.extra.items(),
    ]
    for key, value in items:
        try:
            cfg.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise ValueError(f"zenoh.{key}={value!r}: refused by zenoh ({exc})") from None
    return cfg


class Receiver(Generic[T]):
    """Bounded, thread-safe hand-off from zenoh's callback threads to the process loop.

    ``capacity`` items at most, and with ``max_bytes`` at most that many bytes by ``size_of`` (a
    process that falls behind holds a bounded backlog, not its memory's worth); when full,
    ``drop="oldest"`` evicts the oldest items (keep the freshest data: the default) and
    ``drop="newest"`` refuses the incoming one; either way ``dropped`` counts each. An item larger
    than ``max_bytes`` on its own is kept alone. ``received`` counts every item offered. The loop side
    never blocks unless asked to (:meth:`wait`).
    """

    def __init__(
        self,
        capacity: int = DEFAULT_CAPACITY,
        drop: DropPolicy = "oldest",
        wakeup: threading.Event | None = None,
        *,
        max_bytes: int | None = None,
        size_of: Callable[[T], int] | None = None,
    ):
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity={capacity!r}: must be an integer >= 1")
        if drop not in ("oldest", "newest"):
            raise ValueError(f"drop={drop!r}: must be 'oldest' or 'newest'")
        if max_bytes is not None and (isinstance(max_bytes, bool) or not isinstance(max_bytes, int)
                                      or max_bytes < 1 or size_of is None):
            raise ValueError(f"max_bytes={max_bytes!r}: must be an integer >= 1, with size_of")
        self.capacity = capacity
        self.drop = drop
        self.max_bytes = max_bytes
        self._size_of = size_of
        self._sizes: deque[int] = deque()
        self.queued_bytes = 0
        self._items: deque[T] = deque()
        self._cond = threading.Condition(threading.Lock())
        self._wakeup = wakeup
        self._undeclare: Callable[[], None] | None = None
        self.inspect: Callable[[T], None] | None = None  # run on each item taken, on the loop thread
        self.received = 0
        self.dropped = 0
        self.refused = 0  # offered items refused before queueing (oversize payloads, callback errors)

    def push(self, item: T) -> None:
        """Offer one item (called from zenoh's thread; never blocks beyond a short lock)."""
        size = self._size_of(item) if self.max_bytes is not None else 0
        with self._cond:
            self.received += 1
            if self.drop == "newest" and self._full(size):
                self.dropped += 1
            else:
                while self._items and self._full(size):
                    self._pop()
                    self.dropped += 1
                self._items.append(item)
                self._sizes.append(size)
                self.queued_bytes += size
            self._cond.notify()
        if self._wakeup is not None:  # also on a drop: the loop is behind and should run
            self._wakeup.set()

    def _full(self, size: int) -> bool:
        """No room for one more item of ``size`` bytes (under the lock)."""
        if len(self._items) >= self.capacity:
            return True
        return self.max_bytes is not None and self.queued_bytes + size > self.max_bytes and bool(self._items)

    def _pop(self) -> T:
        """The oldest item, its bytes off the count (under the lock; the queue not empty)."""
        self.queued_bytes -= self._sizes.popleft()
        return self._items.popleft()

    def refuse(self) -> None:
        """Count an item refused before queueing (called from zenoh's thread)."""
        with self._cond:
            self.refused += 1

    def poll(self) -> T | None:
        """The oldest queued item, or None at once when empty."""
        with self._cond:
            item = self._pop() if self._items else None
        if item is not None and self.inspect is not None:
            self.inspect(item)
        return item

    def drain(self, max_items: int | None = None) -> list[T]:
        """Every queued item (at most ``max_items``), oldest first; never blocks."""
        with self._cond:
            if max_items is None or max_items >= len(self._items):
                out = list(self._items)
                self._items.clear()
                self._sizes.clear()
                self.queued_bytes = 0
            else:
                out = [self._pop() for _ in range(max_items)]
        if self.inspect is not None:
            for item in out:
                self.inspect(item)
        return out

    def wait(self, timeout_s: float) -> bool:
        """Block the calling (loop) thread until an item is queued or ``timeout_s`` passes."""
        with self._cond:
            return self._cond.wait_for(lambda: bool(self._items), timeout=timeout_s)

    def get(self, timeout_s: float) -> T | None:
        """:meth:`wait` then :meth:`poll`: the oldest item, or None after ``timeout_s``."""
        return self.poll() if self.wait(timeout_s) else None

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def close(self) -> None:
        """Undeclare the underlying subscription (idempotent); queued items stay readable."""
        undeclare, self._undeclare = self._undeclare, None
        if undeclare is not None:
            undeclare()


def _payload_size(item: Received) -> int:
    return len(item.payload)


class AliveToken:
    """A declared liveliness token; :meth:`undeclare` withdraws it (also done by Bus.close)."""

    def __init__(self, key: str, token: zenoh.LivelinessToken, forget: Callable[[AliveToken], None]):
        self.key = key
        self._token: zenoh.LivelinessToken | None = token
        self._forget = forget

    def undeclare(self) -> None:
        token, self._token = self._token, None
        if token is not None:
            token.undeclare()
            self._forget(self)

    def _redeclare(self, session: zenoh.Session) -> None:
        """The same token on a new session (Bus.reopen; the old session's is gone with it)."""
        self._token = session.liveliness().declare_token(self.key)


class Bus:
    """One Zenoh session: publishers by key, counting receivers, liveliness tokens and watchers.

    Not thread-safe on the loop side: call it from the process loop only (callbacks never touch
    it). :meth:`close` (or leaving the ``with`` block) undeclares everything and closes the session.
    """

    def __init__(
        self,
        settings: ZenohSettings,
        *,
        max_payload_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES,
        security: SecurityReporter | None = None,
    ):
        self.settings = settings
        self.security = security if security is not None else process_reporter()
        self._config = build_config(settings)
        self.max_payload_bytes = max_payload_bytes
        self._session: zenoh.Session | None = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._publisher_options: dict[str, dict[str, object]] = {}
        self._receivers: list[Receiver] = []
        self._subscribers: list[zenoh.Subscriber] = []
        self._declarers: list[Callable[[zenoh.Session], zenoh.Subscriber]] = []  # per receiver, in order
        self._tokens: list[AliveToken] = []
        self.reopened = 0
        self.wakeup = threading.Event()

    # -- lifecycle
    def open(self) -> Bus:
        """Open the session; raises BusError with zenoh's reason (e.g. a client's router is down)."""
        if self._session is not None:
            return self
        try:
            self._session = zenoh.open(self._config)
        except zenoh.ZError as exc:
            raise BusError(
                f"zenoh.open ({self.settings.mode}, connect={list(self.settings.connect)}) failed: {exc}"
            ) from None
        return self

    def close(self) -> None:
        """Undeclare tokens, subscriptions and publishers, then close the session (idempotent)."""
        session, self._session = self._session, None
        if session is None:
            return
        for token in list(self._tokens):
            token.undeclare()
        for rx in self._receivers:
            rx.close()
        for pub in self._publishers.values():
            pub.undeclare()
        self._publishers.clear()
        session.close()

    def reopen(self) -> None:
        """Close the Zenoh session and open a new one with every publisher, subscription and token
        declared again on it; the receivers keep their queues and counters, and the callers' handles
        stay valid. The way out of a session that a partition left split for good (a peer's token
        present, its data gone: eclipse-zenoh/zenoh#2806). Raises BusError as :meth:`open`."""
        old, self._session = self._session, None
        if old is not None:
            for token in self._tokens:
                token._token = None
            old.close()  # undeclares the old session's publishers, subscribers and tokens
        self._publishers.clear()
        self.open()
        session = self.session
        try:
            for key, options in self._publisher_options.items():
                self._publishers[key] = session.declare_publisher(key, **options)
            for i, (rx, declare) in enumerate(zip(self._receivers, self._declarers, strict=True)):
                if rx._undeclare is None:  # closed by its owner: stays closed
                    continue
                self._subscribers[i] = sub = declare(session)
                rx._undeclare = sub.undeclare
            for token in self._tokens:
                token._redeclare(session)
        except zenoh.ZError as exc:
            raise BusError(f"re-declaring on the reopened session: {exc}") from None
        self.reopened += 1

    def __enter__(self) -> Bus:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._session is not None

    @property
    def session(self) -> zenoh.Session:
        """The underlying ``zenoh.Session`` (for what this adapter does not wrap)."""
        if self._session is None:
            raise BusError("the bus is not open")
        return self._session

    def zid(self) -> str:
        """This session's Zenoh id (hex string)."""
        return str(self.session.zid())

    # -- publishing
    def declare_publisher(
        self, key: str, *, block: bool = False, express: bool = False, priority: str = "data"
    ) -> None:
        """Declare (once) the publisher of ``key``. ``block``: congestion control BLOCK (never drop;
        for alerts) instead of DROP (never stall the loop; for tracks and detections). ``priority``:
        a zenoh Priority name in lower case (real_time, interactive_high, ..., data, background)."""
        if key in self._publishers:
            return
        prio = getattr(zenoh.Priority, priority.upper(), None) if isinstance(priority, str) else None
        if prio is None:
            raise ValueError(f"priority={priority!r}: not a zenoh priority name")
        options: dict[str, object] = {
            "congestion_control": zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
            "priority": prio,
            "express": express,
            "reliability": zenoh.Reliability.RELIABLE,
        }
        try:
            self._publishers[key] = self.session.declare_publisher(key, **options)
        except zenoh.ZError as exc:
            raise BusError(f"declare_publisher({key!r}): {exc}") from None
        self._publisher_options[key] = options

    def publish(self, key: str, payload: bytes) -> None:
        """Put ``payload`` on ``key`` (declaring its publisher on first use, with DROP congestion)."""
        if key not in self._publishers:
            self.declare_publisher(key)
        self._publishers[key].put(payload)

    def has_subscribers(self, key: str) -> bool:
        """Whether any subscriber anywhere matches ``key`` (declares its publisher if needed)."""
        if key not in self._publishers:
            self.declare_publisher(key)
        return self._publishers[key].matching_status.matching

    def wait_for_subscribers(self, key: str, timeout_s: float) -> bool:
        """Block the loop until some subscriber matches ``key`` or ``timeout_s`` passes (readiness for
        tests and start-up; event-driven through a matching listener, no polling)."""
        if key not in self._publishers:
            self.declare_publisher(key)
        pub = self._publishers[key]
        matched = threading.Event()

        def on_status(status: zenoh.MatchingStatus) -> None:
            if status.matching:
                matched.set()

        listener = pub.declare_matching_listener(on_status)
        try:
            return pub.matching_status.matching or matched.wait(timeout_s)
        finally:
            listener.undeclare()

    # -- subscribing
    def subscribe(
        self,
        key_expr: str,
        *,
        capacity: int = DEFAULT_CAPACITY,
        drop: DropPolicy = "oldest",
        remote_only: bool = False,
        max_bytes: int | None = None,
    ) -> Receiver[Received]:
        """A :class:`Receiver` of :class:`Received` samples on ``key_expr`` (wildcards allowed).

        Payloads larger than ``max_payload_bytes`` are refused in the callback (``refused``
        counter) before being copied; DELETE samples are ignored. ``remote_only``: samples of other
        sessions only. ``max_bytes``: the queued payloads' bytes at most (:class:`Receiver`). Samples
        are inspected for identity as they are taken (module doc).
        """
        rx: Receiver[Received] = Receiver(capacity, drop, self.wakeup, max_bytes=max_bytes,
                                          size_of=_payload_size)
        security = self.security

        def inspect(item: Received) -> None:
            bad = identity_mismatch(item.key, item.payload)
            if bad is not None:
                security.report(*bad)

        rx.inspect = inspect
        limit = self.max_payload_bytes
        put_kind = zenoh.SampleKind.PUT

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                if sample.kind != put_kind:
                    return
                zbytes = sample.payload
                if len(zbytes) > limit:
                    rx.refuse()
                    return
                rx.push(Received(str(sample.key_expr), zbytes.to_bytes(), time.monotonic()))
            except Exception:  # a callback must never raise into zenoh
                rx.refuse()

        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY

        def declare(session: zenoh.Session) -> zenoh.Subscriber:
            return session.declare_subscriber(key_expr, on_sample, allowed_origin=origin)

        try:
            sub = declare(self.session)
        except zenoh.ZError as exc:
            raise BusError(f"declare_subscriber({key_expr!r}): {exc}") from None
        return self._register(rx, sub, declare)

    # -- liveliness
    def declare_alive(self, key: str) -> AliveToken:
        """Declare a liveliness token on ``key`` (payload.keys.alive_key); peers see it join, and
        leave when it is undeclared, the bus closes or the process dies."""
        try:
            token = self.session.liveliness().declare_token(key)
        except zenoh.ZError as exc:
            raise BusError(f"declare_token({key!r}): {exc}") from None
        handle = AliveToken(key, token, self._tokens.remove)
        self._tokens.append(handle)
        return handle

    def watch_alive(
        self, key_expr: str, *, history: bool = True, capacity: int = DEFAULT_CAPACITY
    ) -> Receiver[AliveEvent]:
        """A :class:`Receiver` of :class:`AliveEvent` for tokens matching ``key_expr``; with
        ``history`` the tokens already present are reported first as joins. Drops nothing
        silently: ``drop="newest"`` keeps the earliest events and counts the rest."""
        rx: Receiver[AliveEvent] = Receiver(capacity, "newest", self.wakeup)
        put_kind = zenoh.SampleKind.PUT

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                rx.push(AliveEvent(str(sample.key_expr), sample.kind == put_kind, time.monotonic()))
            except Exception:  # a callback must never raise into zenoh
                rx.refuse()

        def declare(session: zenoh.Session) -> zenoh.Subscriber:
            return session.liveliness().declare_subscriber(key_expr, on_sample, history=history)

        try:
            sub = declare(self.session)
        except zenoh.ZError as exc:
            raise BusError(f"liveliness subscriber({key_expr!r}): {exc}") from None
        return self._register(rx, sub, declare)

    def _register(self, rx: Receiver, sub: zenoh.Subscriber,
                  declare: Callable[[zenoh.Session], zenoh.Subscriber]) -> Receiver:
        self._subscribers.append(sub)
        self._receivers.append(rx)
        self._declarers.append(declare)
        rx._undeclare = sub.undeclare
        return rx

    # -- the loop side
    def wait(self, timeout_s: float) -> bool:
        """Block until any receiver of this bus got an item since the last call, or ``timeout_s``.

        Clears the flag before returning, so: ``bus.wait(t)`` then drain every receiver; an item
        arriving during the drain sets the flag again and the next wait returns at once.
        """
        got = self.wakeup.wait(timeout_s)
        self.wakeup.clear()
        return got

    def stats(self) -> dict[str, int]:
        """Totals over this bus's receivers: ``received``, ``dropped``, ``refused``, ``queued``."""
        return {
            "received": sum(r.received for r in self._receivers),
            "dropped": sum(r.dropped for r in self._receivers),
            "refused": sum(r.refused for r in self._receivers),
            "queued": sum(len(r) for r in self._receivers),
        }
