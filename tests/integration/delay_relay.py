"""Userspace relays between network namespaces, optionally delaying (test support, not a test module).

Why userspace: this kernel has no ``sch_netem`` (nor ``act_gact``), so ``tc qdisc ... netem delay``
cannot add latency; nftables can drop packets but not hold them. The 200 ms link delay of the fault
tests is therefore a TCP relay that sits between two payloads' Zenoh endpoints and releases every
chunk it read ``delay_s`` after it arrived, in order, each direction on its own.

- :class:`TcpRelay` accepts on ``listen`` and joins each connection to a new one to ``upstream``; the
  two addresses may be in different namespaces (tests.integration.netns.socket_in_netns), which is
  also how the test process reaches a payload inside a UAV namespace (``delay_s`` 0: a plain bridge).
- :class:`UdpBridge` forwards datagrams between a sender in one namespace and a receiver in another
  (MAVLink from the emulated vehicles in the root namespace to a payload in its UAV namespace).

Bounded: each direction of a connection buffers at most ``max_chunks`` reads of up to 64 KiB (a full
buffer stops reading: TCP back-pressure, as a slow link). Stops by itself: every thread ends at
:meth:`close`, when either side of a connection closes (the other is shut down after what was in
flight), or ``lifetime_s`` wall seconds after start, whichever comes first. Delays are wall-clock
seconds: in a simulation sped up K times they are K times longer in message time.
"""

from __future__ import annotations

import contextlib
import queue
import select
import socket
import threading
import time
from typing import NamedTuple

from tests.integration.netns import socket_in_netns

CHUNK_BYTES = 64 * 1024
DEFAULT_LIFETIME_S = 600.0


class NsAddr(NamedTuple):
    """An IPv4 address in a network namespace (``netns`` None: the test process's own)."""

    netns: str | None
    host: str
    port: int


class TcpRelay:
    """Accepts on ``listen`` (port 0: a free one, see :attr:`port`) and relays each connection to
    ``upstream``, every chunk released ``delay_s`` wall seconds after it was read (module doc).

    :attr:`delay_s` may be changed while running (order is kept: one FIFO per direction)."""

    def __init__(self, listen: NsAddr, upstream: NsAddr, delay_s: float = 0.0, max_chunks: int = 256,
                 lifetime_s: float = DEFAULT_LIFETIME_S, name: str = "relay"):
        if not delay_s >= 0.0:
            raise ValueError(f"delay_s={delay_s!r}: must be >= 0 (s)")
        if max_chunks < 1:
            raise ValueError(f"max_chunks={max_chunks!r}: must be >= 1")
        self.delay_s = float(delay_s)
        self.upstream = upstream
        self.max_chunks = max_chunks
        self.name = name
        self.connections = 0
        self.bytes_relayed = 0
        self.failures: list[str] = []
        self._deadline = time.monotonic() + lifetime_s
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._socks: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self._server = socket_in_netns(listen.netns)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind((listen.host, listen.port))
        self._server.listen(16)
        self._server.settimeout(0.2)
        self.host, self.port = self._server.getsockname()
        self._spawn(self._accept, f"{name}-accept")

    @property
    def endpoint(self) -> str:
        """The Zenoh endpoint of the listening side, ``tcp/HOST:PORT``."""
        return f"tcp/{self.host}:{self.port}"

    def close(self) -> None:
        self._stop.set()
        with self._lock:
            socks = [self._server, *self._socks]
        for s in socks:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()
        for t in list(self._threads):
            t.join(2.0)

    # ------------------------------------------------------------------ threads

    def _running(self) -> bool:
        if time.monotonic() > self._deadline:
            self._stop.set()
        return not self._stop.is_set()

    def _spawn(self, target, name: str, *args) -> None:
        t = threading.Thread(target=target, args=args, name=name, daemon=True)
        with self._lock:
            self._threads.append(t)
        t.start()

    def _accept(self) -> None:
        while self._running():
            try:
                down, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            down.settimeout(None)  # blocking: the writer's sendall waits for the peer, never times out
            try:
                up = socket_in_netns(self.upstream.netns)
                up.settimeout(5.0)
                up.connect((self.upstream.host, self.upstream.port))
                up.settimeout(None)
            except OSError as exc:
                self.failures.append(f"connect {self.upstream}: {exc}")
                down.close()
                continue
            for s in (down, up):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._socks += [down, up]
                self.connections += 1
            for src, dst, tag in ((down, up, "up"), (up, down, "down")):
                chunks: queue.Queue[tuple[float, bytes] | None] = queue.Queue(self.max_chunks)
                self._spawn(self._read, f"{self.name}-{tag}-read", src, chunks)
                self._spawn(self._write, f"{self.name}-{tag}-write", dst, chunks)

    def _read(self, src: socket.socket, chunks: queue.Queue) -> None:
        """Chunks in with their arrival time; None at EOF or error."""
        try:
            while self._running():
                ready, _, _ = select.select([src], [], [], 0.2)
                if not ready:
                    continue
                data = src.recv(CHUNK_BYTES)
                if not data:
                    break
                item = (time.monotonic(), data)
                while self._running():
                    try:
                        chunks.put(item, timeout=0.2)
                        break
                    except queue.Full:
                        continue
        except OSError:
            pass
        finally:
            with contextlib.suppress(queue.Full):
                chunks.put(None, timeout=1.0)

    def _write(self, dst: socket.socket, chunks: queue.Queue) -> None:
        """Each chunk sent ``delay_s`` after its arrival, in order; the write side shut at the end."""
        try:
            while self._running():
                try:
                    item = chunks.get(timeout=0.2)
                except queue.Empty:
                    continue
                if item is None:
                    break
                t_arrival, data = item
                wait = t_arrival + self.delay_s - time.monotonic()
                if wait > 0 and self._stop.wait(wait):
                    break
                dst.sendall(data)
                self.bytes_relayed += len(data)
        except OSError:
            pass
        finally:
            with contextlib.suppress(OSError):
                dst.shutdown(socket.SHUT_WR)


class UdpBridge:
    """Datagrams to ``listen`` go to ``target`` (from a socket in the target's namespace); datagrams
    back from ``target`` go to whoever sent last to ``listen``. Stops at :meth:`close` or after
    ``lifetime_s``."""

    def __init__(self, listen: NsAddr, target: NsAddr, lifetime_s: float = DEFAULT_LIFETIME_S):
        self.target = target
        self.forwarded = 0
        self._a = socket_in_netns(listen.netns, socket.SOCK_DGRAM)
        self._a.bind((listen.host, listen.port))
        self._b = socket_in_netns(target.netns, socket.SOCK_DGRAM)
        self._b.bind((target.host, 0))
        self._sender: tuple[str, int] | None = None
        self._deadline = time.monotonic() + lifetime_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-bridge", daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the bridge receives on (port 0 at construction: the one the system chose)."""
        return self._a.getsockname()

    def _run(self) -> None:
        while not self._stop.is_set() and time.monotonic() < self._deadline:
            try:
                ready, _, _ = select.select([self._a, self._b], [], [], 0.2)
                for s in ready:
                    data, addr = s.recvfrom(65535)
                    if s is self._a:
                        self._sender = addr
                        self._b.sendto(data, (self.target.host, self.target.port))
                    elif self._sender is not None:
                        self._a.sendto(data, self._sender)
                    self.forwarded += 1
            except OSError:
                if self._stop.is_set():
                    return  # closed under us

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._a.close()
        self._b.close()
