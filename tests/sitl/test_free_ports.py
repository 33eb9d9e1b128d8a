"""sitl.demo_procs.free_tcp_port (the demo's, the load bench's and the tests' loopback ports): every
port it returns is free when returned and never returned twice in one process (the kernel may hand the
same ephemeral port to consecutive binds; the demo once gave both payloads one Zenoh port)."""

from __future__ import annotations

import socket

from sitl import demo_procs
from sitl.demo_procs import free_tcp_port


def test_ports_are_distinct_and_free() -> None:
    ports = [free_tcp_port() for _ in range(64)]
    assert len(set(ports)) == len(ports)
    held = []
    try:
        for p in ports:  # all free at once: each binds
            s = socket.socket()
            held.append(s)
            s.bind(("127.0.0.1", p))
    finally:
        for s in held:
            s.close()


class _KernelGivingBack:
    """A socket whose bind to port 0 gets the ports of ``offers`` in turn, as a kernel may hand back
    the port just closed."""

    offers: list[int] = []

    def __init__(self, *args: object) -> None:
        self.port = 0

    def __enter__(self) -> _KernelGivingBack:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def bind(self, addr: tuple[str, int]) -> None:
        self.port = self.offers.pop(0)

    def getsockname(self) -> tuple[str, int]:
        return ("127.0.0.1", self.port)


def test_a_port_offered_again_is_not_returned_twice(monkeypatch) -> None:
    monkeypatch.setattr(demo_procs, "_HANDED_OUT", set())
    monkeypatch.setattr(demo_procs.socket, "socket", _KernelGivingBack)
    _KernelGivingBack.offers = [40001, 40001, 40001, 40002]
    assert [demo_procs.free_tcp_port(), demo_procs.free_tcp_port()] == [40001, 40002]
