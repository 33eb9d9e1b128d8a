"""MAVLink transports of the ground link and the console: pymavlink-style URLs over non-blocking sockets.

Adapter layer. One :class:`Endpoint` per URL, in pymavlink's spelling (``mavutil.mavlink_connection``):

- ``udpout:HOST:PORT`` -- send to HOST:PORT from an ephemeral port; replies come back on that port.
- ``udpin:HOST:PORT``  -- listen on HOST:PORT; send to every peer heard in the last ``peer_timeout_s``
  (pymavlink sends to the last one only; a GCS port shared by several peers wants them all).
- ``tcp:HOST:PORT``    -- TCP client (ArduPilot SITL's SERIAL0 on 5760 is the server); connects without
  blocking, and after a loss reconnects with a back-off of ``retry_min_s`` doubling to ``retry_max_s``.

Every socket is non-blocking: :meth:`Endpoint.write` either hands the frame to the kernel (or, for TCP,
to a bounded output buffer flushed by :meth:`Endpoint.service`) or refuses it at once with a reason, so
the caller's loop never waits on the network. Received bytes are parsed by the endpoint's own pymavlink
parser (robust parsing: garbage becomes BAD_DATA, counted, never raised).

MAVLink 2 signing (issue 7, payload.adapters.mavlink_signing): an endpoint with ``signing`` signs every
frame it writes with the link's own key (frames are packed once, unsigned, by the caller and signed
here per link) and refuses received frames unsigned, wrongly signed or replayed, counted in ``stats``
(``signing_refused_bad_signature``, ``signing_refused_unsigned``) as well as ``bad_data``.
"""

from __future__ import annotations

import contextlib
import errno
import re
import socket
import time
from dataclasses import dataclass

import groundlink._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink

# isort: split
from groundlink._mavlink2 import mavlink
from payload.adapters.mavlink_signing import SigningGate, SigningSettings, apply_signing, sign_frame

__all__ = ["SCHEMES", "Endpoint", "LinkUrl", "parse_mavlink_url"]

SCHEMES = ("udpout", "udpin", "tcp")
_URL_RE = re.compile(r"(?P<scheme>[a-z]+):(?P<host>[A-Za-z0-9.\-]+|\[[0-9A-Fa-f:]+\]):(?P<port>[0-9]{1,5})")
MAX_DATAGRAM = 65535


@dataclass(frozen=True)
class LinkUrl:
    scheme: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.scheme}:{self.host}:{self.port}"


def parse_mavlink_url(url: str, field: str = "url") -> LinkUrl:
    """``udpout:HOST:PORT`` | ``udpin:HOST:PORT`` | ``tcp:HOST:PORT`` -> :class:`LinkUrl`; a ValueError
    naming ``field``, the value and the reason otherwise."""
    m = _URL_RE.fullmatch(url) if isinstance(url, str) else None
    if m is None:
        raise ValueError(f"{field}={url!r}: not a MAVLink URL like 'udpout:127.0.0.1:14550', 'tcp:HOST:5760'")
    if m["scheme"] not in SCHEMES:
        raise ValueError(f"{field}={url!r}: scheme {m['scheme']!r} is not one of {SCHEMES}")
    port = int(m["port"])
    if not 1 <= port <= 65535 and not (m["scheme"] == "udpin" and port == 0):
        raise ValueError(f"{field}={url!r}: port {port} outside 1..65535")
    return LinkUrl(m["scheme"], m["host"].strip("[]"), port)


class Endpoint:
    """One MAVLink link (module doc). Not thread-safe: the owner serialises calls.

    ``url``: the link; ``peer_timeout_s``: udpin peers silent longer are no longer sent to;
    ``max_buffer_bytes``: TCP output buffer (frames beyond it are refused, counted in ``dropped``).
    """

    def __init__(
        self,
        url: str,
        *,
        peer_timeout_s: float = 10.0,
        retry_min_s: float = 0.2,
        retry_max_s: float = 5.0,
        max_buffer_bytes: int = 65536,
        clock=time.monotonic,
        signing: SigningSettings | None = None,
    ):
        self.url = parse_mavlink_url(url)
        self.name = str(self.url)  # udpin:HOST:0 becomes udpin:HOST:<bound port> once bound
        self.peer_timeout_s = peer_timeout_s
        self.retry_min_s = retry_min_s
        self.retry_max_s = retry_max_s
        self.max_buffer_bytes = max_buffer_bytes
        self._clock = clock
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.signing = signing
        self.signing_gate = SigningGate(signing.allow_unsigned if signing is not None else False)
        if signing is not None:
            apply_signing(self._parser, signing, self.signing_gate)
        self.sock: socket.socket | None = None
        self.state = "down"  # tcp: down | connecting | up; udp: up once bound
        self.peers: dict[tuple[str, int], float] = {}
        self._out = bytearray()
        self._retry_s = retry_min_s
        self._next_try = 0.0
        self.last_error = ""
        self.stats = {"frames_in": 0, "bad_data": 0, "bytes_out": 0, "dropped": 0, "reconnects": 0}
        if self.url.scheme != "tcp":
            self._open_udp()

    # --- sockets ---------------------------------------------------------------------------------
    def _open_udp(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        try:
            if self.url.scheme == "udpin":
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((self.url.host, self.url.port))
            else:
                s.bind(("127.0.0.1" if self.url.host.startswith("127.") else "", 0))
        except OSError as exc:
            s.close()
            raise OSError(exc.errno, f"{self.name}: cannot bind ({exc.strerror})") from None
        self.sock = s
        self.state = "up"
        if self.url.scheme == "udpin" and self.url.port == 0:  # name the port the system chose
            self.name = f"udpin:{self.url.host}:{s.getsockname()[1]}"

    @property
    def local_port(self) -> int | None:
        return self.sock.getsockname()[1] if self.sock is not None else None

    def _tcp_try_connect(self, now: float) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        err = s.connect_ex((self.url.host, self.url.port))
        if err not in (0, errno.EINPROGRESS, errno.EAGAIN, errno.EWOULDBLOCK):
            s.close()
            self._tcp_down(now, f"connect: {errno.errorcode.get(err, err)}")
            return
        self.sock = s
        self.state = "up" if err == 0 else "connecting"

    def _tcp_down(self, now: float, why: str) -> None:
        if self.sock is not None:
            with contextlib.suppress(OSError):
                self.sock.close()
        was_up = self.state == "up"
        self.sock = None
        self.state = "down"
        self._out.clear()
        self.last_error = why
        self._next_try = now + self._retry_s
        self._retry_s = min(self._retry_s * 2.0, self.retry_max_s)
        if was_up:
            self._retry_s = self.retry_min_s
            self._next_try = now + self.retry_min_s

    @property
    def up(self) -> bool:
        """Whether a write now can reach someone (TCP connected, udpin with a live peer, udpout)."""
        if self.url.scheme == "udpin":
            return self.sock is not None and bool(self._live_peers())
        return self.state == "up"

    def _live_peers(self) -> list[tuple[str, int]]:
        now = self._clock()
        return [a for a, t in self.peers.items() if now - t <= self.peer_timeout_s]

    # --- the loop side -----------------------------------------------------------------------------
    def service(self) -> None:
        """Connect / reconnect TCP when due, finish a pending connect, flush the TCP output buffer."""
        if self.url.scheme != "tcp":
            return
        now = self._clock()
        if self.state == "down" and now >= self._next_try:
            self._tcp_try_connect(now)
        if self.state == "connecting":
            err = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err:
                self._tcp_down(now, f"connect: {errno.errorcode.get(err, err)}")
                return
            try:
                self.sock.getpeername()
            except OSError:
                return  # still connecting
            self.state = "up"
            self.stats["reconnects"] += 1
            self._retry_s = self.retry_min_s
        if self.state == "up" and self._out:
            self._flush(now)

    def wants_write(self) -> bool:
        return self.url.scheme == "tcp" and (self.state == "connecting" or bool(self._out))

    def _flush(self, now: float) -> None:
        try:
            n = self.sock.send(self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._tcp_down(now, f"send: {exc.strerror or exc}")
            return
        self.stats["bytes_out"] += n
        del self._out[:n]

    def write(self, frame: bytes) -> tuple[bool, str]:
        """Send one packed frame (signed here with a ``signing`` link's key); (True, '') when handed
        on, else (False, reason). Never blocks."""
        if self.signing is not None:
            frame = sign_frame(frame, self._parser)
        if self.url.scheme == "tcp":
            if self.state != "up":
                return False, f"tcp {self.state}" + (f" ({self.last_error})" if self.last_error else "")
            if len(self._out) + len(frame) > self.max_buffer_bytes:
                self.stats["dropped"] += 1
                return False, "tcp output buffer full"
            self._out += frame
            self._flush(self._clock())
            return (True, "") if self.state == "up" else (False, f"tcp lost ({self.last_error})")
        targets = self._live_peers() if self.url.scheme == "udpin" else [(self.url.host, self.url.port)]
        if not targets:
            return False, "udpin: no peer heard yet"
        ok = False
        why = ""
        for addr in targets:
            try:
                self.sock.sendto(frame, addr)
                self.stats["bytes_out"] += len(frame)
                ok = True
            except (BlockingIOError, InterruptedError):
                self.stats["dropped"] += 1
                why = "udp send buffer full"
            except OSError as exc:
                why = f"udp send: {exc.strerror or exc}"
        return ok, why

    def receive(self) -> list:
        """Every message readable now (non-blocking), parsed; BAD_DATA counted and dropped."""
        if self.sock is None or self.state != "up":
            return []
        chunks: list[bytes] = []
        now = self._clock()
        while True:
            try:
                if self.url.scheme == "tcp":
                    data = self.sock.recv(65536)
                    if not data:
                        self._tcp_down(now, "closed by peer")
                        break
                else:
                    data, addr = self.sock.recvfrom(MAX_DATAGRAM)
                    if self.url.scheme == "udpin":
                        self.peers[addr] = now
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if self.url.scheme == "tcp":
                    self._tcp_down(now, f"recv: {exc.strerror or exc}")
                break  # udp: ICMP errors (port unreachable) are not fatal
            chunks.append(data)
        out = []
        for data in chunks:
            msgs = self._parser.parse_buffer(data) or []
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.stats["bad_data"] += 1
                else:
                    self.stats["frames_in"] += 1
                    out.append(m)
        if self.signing is not None:
            self.stats.update(self.signing_gate.snapshot())
        return out

    def close(self) -> None:
        if self.sock is not None:
            with contextlib.suppress(OSError):
                self.sock.close()
        self.sock = None
        self.state = "closed"
