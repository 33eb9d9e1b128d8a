"""sitl.demo_procs.free_tcp_port (the demo's, the load bench's and the tests' loopback ports): every
port it returns is free when returned and never returned twice in one process (the kernel may hand the
same ephemeral port to consecutive binds; the demo once gave both payloads one Zenoh port)."""

from __future__ import annotations

import socket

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
