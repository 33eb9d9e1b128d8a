"""Transports of the emulated autopilot: a TCP server, a UDP output and a UDP input (non-blocking).

As ArduPilot SITL (AUTOPILOTS.md): SERIAL0 is a TCP server on 5760 + 10 * instance that accepts
ground stations and companions; ``--serial1 udpclient:HOST:PORT`` sends UDP to a ground station
(here :class:`UdpOutput`, which also takes the replies that come back to its port, like
mavutil's ``udpout``); a UDP input (:class:`UdpInput`, mavutil's ``udpin``) learns its peers from
the datagrams they send. Each TCP connection and each UDP peer is one :class:`Link` with its own
parser, its own sequence numbers and its own stream schedule, as every MAVLink channel of a real
autopilot has. Sockets never block; a TCP peer that cannot keep up loses frames (counted).
"""

from __future__ import annotations

import contextlib
import socket
from collections.abc import Callable

from payload.adapters.mavlink_signing import SigningGate, SigningSettings, apply_signing
from sitl._mavlink2 import mavlink
from sitl.streams import StreamSchedule

TCP_OUT_LIMIT_BYTES = 1 << 20  # per-connection backlog before frames are dropped
MAX_UDP_PEERS = 16
_UDP_MAX = 65535


class _Sink:
    """The file-like object pymavlink's encoder writes frames to."""

    def __init__(self, send: Callable[[bytes], None]):
        self._send = send

    def write(self, buf: bytes) -> None:
        self._send(bytes(buf))


class Link:
    """One MAVLink channel: encoder/parser (own ``seq``), a :class:`StreamSchedule`, counters.

    ``channel`` is the ArduPilot serial channel it stands for (0 TCP, 1 udpout, 2 udpin);
    ``enabled`` False holds its output (the udpout link until a TCP client appears, if configured).
    With ``signing`` its frames are signed (link id = ``signing.link_id``) and frames failing the
    signature check are refused unless allowed, counted by ``signing_gate`` (BAD_DATA: malformed too).
    """

    def __init__(
        self,
        name: str,
        channel: int,
        sysid: int,
        compid: int,
        send: Callable[[bytes], None],
        schedule: StreamSchedule,
        signing: SigningSettings | None = None,
        signing_gate: SigningGate | None = None,
    ):
        self.name = name
        self.channel = channel
        self.schedule = schedule
        self.mav = mavlink.MAVLink(_Sink(send), srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if signing_gate is None:
            signing_gate = SigningGate(signing.allow_unsigned if signing is not None else False)
        self.signing_gate = signing_gate  # counts refused (or allowed) unsigned / bad-signature frames
        if signing is not None:  # MAVLink 2 signing as ArduPilot does it per channel
            apply_signing(self.mav, signing, self.signing_gate)
        self.enabled = True
        self.closed = False
        self.frames_received = 0
        self.frames_malformed = 0
        self.frames_sent = 0
        self.last_sender: tuple[int, int] | None = None  # (sysid, compid) of the last peer frame

    def send(self, msg) -> None:
        """Encode and send one message (nothing while disabled or closed)."""
        if self.enabled and not self.closed:
            self.mav.send(msg)
            self.frames_sent += 1

    def feed(self, data: bytes) -> list:
        """Parse received bytes; returns the good messages, counts the malformed ones."""
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 -- a parser error must never stop the vehicle
            self.frames_malformed += 1
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            return []
        good = []
        for m in msgs:
            if m.get_type() in ("BAD_DATA", "UNKNOWN") or m.get_type().startswith("UNKNOWN_"):
                self.frames_malformed += 1
                continue
            self.frames_received += 1
            self.last_sender = (m.get_srcSystem(), m.get_srcComponent())
            good.append(m)
        return good


def _bind(kind: int, host: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, kind)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise OSError(
            exc.errno,
            f"cannot bind {'TCP' if kind == socket.SOCK_STREAM else 'UDP'} {host}:{port}: {exc.strerror}",
        ) from exc
    sock.setblocking(False)
    return sock


class TcpServer:
    """Listening TCP socket (SERIAL0). ``port`` 0 picks a free one (see :attr:`port`)."""

    def __init__(self, host: str, port: int):
        self.sock = _bind(socket.SOCK_STREAM, host, port)
        self.sock.listen(8)
        self.host, self.port = self.sock.getsockname()[:2]

    def fileno(self) -> int:
        return self.sock.fileno()

    def accept(self) -> list[TcpConnection]:
        out = []
        while True:
            try:
                s, addr = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                return out
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            out.append(TcpConnection(s, addr))

    def close(self) -> None:
        self.sock.close()


class TcpConnection:
    """One accepted TCP client: buffered non-blocking writes, reads until EOF."""

    def __init__(self, sock: socket.socket, addr: tuple[str, int]):
        self.sock = sock
        self.addr = addr
        self._out = bytearray()
        self.closed = False
        self.bytes_dropped = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    def write(self, data: bytes) -> None:
        if self.closed:
            return
        if len(self._out) + len(data) > TCP_OUT_LIMIT_BYTES:
            self.bytes_dropped += len(data)
            return
        self._out += data
        self.flush()

    def flush(self) -> None:
        while self._out and not self.closed:
            try:
                n = self.sock.send(self._out)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.close()
                return
            del self._out[:n]

    def receive(self) -> bytes:
        """Bytes available now (b'' if none); closes on EOF or error."""
        chunks = []
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.close()
                break
            if not data:
                self.close()
                break
            chunks.append(data)
        return b"".join(chunks)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.sock.close()


class UdpOutput:
    """UDP to a fixed ``target`` (ArduPilot ``udpclient``), taking replies on the same socket."""

    def __init__(self, host: str, target: tuple[str, int]):
        self.sock = _bind(socket.SOCK_DGRAM, host, 0)
        self.target = target
        self.local_port = self.sock.getsockname()[1]
        self.datagrams_lost = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    def write(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.target)
        except OSError:  # nobody listening yet (ECONNREFUSED), a full buffer: the datagram is lost
            self.datagrams_lost += 1

    def receive(self) -> list[bytes]:
        out = []
        while True:
            try:
                data, _ = self.sock.recvfrom(_UDP_MAX)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:  # ICMP port unreachable reported on a later call: ignore
                return out
            out.append(data)

    def close(self) -> None:
        self.sock.close()


class UdpInput:
    """UDP server socket (mavutil ``udpin``): each new peer address becomes a link via ``make_link``."""

    def __init__(
        self, host: str, port: int, make_link: Callable[[tuple[str, int], Callable[[bytes], None]], Link]
    ):
        self.sock = _bind(socket.SOCK_DGRAM, host, port)
        self.host, self.port = self.sock.getsockname()[:2]
        self._make_link = make_link
        self.peers: dict[tuple[str, int], Link] = {}
        self.datagrams_refused = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    def _sender(self, addr: tuple[str, int]) -> Callable[[bytes], None]:
        def send(data: bytes) -> None:
            with contextlib.suppress(OSError):  # peer gone: the datagram is lost, as on a radio link
                self.sock.sendto(data, addr)

        return send

    def receive(self) -> list[tuple[Link, bytes]]:
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(_UDP_MAX)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                return out
            link = self.peers.get(addr)
            if link is None:
                if len(self.peers) >= MAX_UDP_PEERS:
                    self.datagrams_refused += 1
                    continue
                link = self.peers[addr] = self._make_link(addr, self._sender(addr))
            out.append((link, data))

    def close(self) -> None:
        self.sock.close()
