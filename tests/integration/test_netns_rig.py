"""The fault tests' own tools: the delaying TCP relay (loopback, no privileges) and the namespace rig
(root and nftables: marked ``long`` with the fault tests that use it).

- TcpRelay: each chunk is released ``delay_s`` after it arrived, in order, both ways; closing the
  client closes the upstream side; the relay stops at close().
- NetnsRig: UAV namespaces reach each other through the hub; 30 % loss drops about 30 % of the
  datagrams (binomial bounds), a partition drops all of them between the groups and none inside one,
  heal restores delivery; every namespace is gone after the context, also after a failure inside it;
  each UAV namespace has the companion computer's deployed sysctls (systemd/60-groundwatch-tcp.conf),
  the root namespace keeps its own.
"""

from __future__ import annotations

import re
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from tests.integration.delay_relay import NsAddr, TcpRelay, UdpBridge
from tests.integration.netns import (
    DEPLOYED_SYSCTLS,
    NetnsRig,
    RigError,
    deployed_sysctls,
    require_tools,
    socket_in_netns,
)

pytestmark = pytest.mark.timeout(60)


def echo_server(sock: socket.socket) -> threading.Thread:
    """Echo every byte back on the first connection accepted on ``sock`` (listening)."""

    def serve() -> None:
        conn, _ = sock.accept()
        with conn:
            while data := conn.recv(4096):
                conn.sendall(data)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    return t


def test_relay_delays_each_chunk_both_ways_in_order():
    srv = socket.create_server(("127.0.0.1", 0))
    echo = echo_server(srv)
    relay = TcpRelay(NsAddr(None, "127.0.0.1", 0), NsAddr(None, "127.0.0.1", srv.getsockname()[1]), 0.2)
    try:
        with socket.create_connection(("127.0.0.1", relay.port), timeout=5.0) as c:
            rtts, got = [], b""
            for k in range(5):
                t0 = time.monotonic()
                msg = f"chunk{k};".encode()
                c.sendall(msg)
                while not got.endswith(msg):
                    got += c.recv(4096)
                rtts.append(time.monotonic() - t0)
            assert got == b"".join(f"chunk{k};".encode() for k in range(5))  # order kept
            assert min(rtts) >= 0.4 - 0.01, rtts  # 0.2 s each way
            assert max(rtts) < 1.5, rtts
            relay.delay_s = 0.0  # changed while running: released at once from now on
            t0 = time.monotonic()
            c.sendall(b"fast")
            assert c.recv(4096) == b"fast"
            assert time.monotonic() - t0 < 0.3
        echo.join(5.0)  # the client's close reached the server through the relay
        assert not echo.is_alive()
        assert relay.connections == 1 and relay.bytes_relayed == 2 * (len(got) + 4)
    finally:
        relay.close()
        srv.close()
    assert not any(t.is_alive() for t in relay._threads)


def test_relay_refuses_a_negative_delay():
    with pytest.raises(ValueError, match="delay_s=-0.1"):
        TcpRelay(NsAddr(None, "127.0.0.1", 0), NsAddr(None, "127.0.0.1", 9), -0.1)


def _delivered(rig: NetnsRig, src: int, dst: int, n: int) -> int:
    """Datagrams of ``n`` sent from UAV ``src`` that UAV ``dst`` received (through the hub), the
    neighbours resolved first (a datagram to an unresolved neighbour may be dropped) and the receive
    buffer large enough for all of them."""
    rx = socket_in_netns(rig.netns(dst), socket.SOCK_DGRAM)
    tx = socket_in_netns(rig.netns(src), socket.SOCK_DGRAM)
    with rx, tx:
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        rx.bind((rig.uav_address(dst), 0))
        for ns in (rig.netns(src), rig.netns(dst)):
            subprocess.run(["ip", "netns", "exec", ns, "ping", "-c", "1", "-W", "1",
                            rig.hub_address(rig.uavs.index(ns) + 1)], capture_output=True, timeout=10)
        rx.settimeout(0.3)
        for k in range(n):
            tx.sendto(k.to_bytes(4, "big"), rx.getsockname())
        got = 0
        try:
            while True:
                rx.recv(16)
                got += 1
        except TimeoutError:
            return got


def test_deployed_sysctls_read_as_systemd_sysctl_reads_them(tmp_path):
    assert ("net.ipv4.tcp_rto_max_ms", "1000", True) in deployed_sysctls(DEPLOYED_SYSCTLS)
    f = tmp_path / "x.conf"
    f.write_text("# comment\n; also\n\nnet.core.somaxconn=64\n-net.ipv4.tcp_x = 2\n")
    assert deployed_sysctls(f) == [("net.core.somaxconn", "64", False), ("net.ipv4.tcp_x", "2", True)]
    f.write_text("net.core.somaxconn\n")
    with pytest.raises(RigError, match="not 'key = value'"):
        deployed_sysctls(f)


@pytest.mark.long
def test_rig_loss_partition_heal_and_cleanup():
    require_tools()
    root_rto_max = Path("/proc/sys/net/ipv4/tcp_rto_max_ms").read_text().strip()
    with NetnsRig(3) as rig:
        names = [rig.hub, *rig.uavs]
        assert [rig.sysctl(k, "net.ipv4.tcp_rto_max_ms") for k in (1, 2, 3)] == ["1000"] * 3
        assert Path("/proc/sys/net/ipv4/tcp_rto_max_ms").read_text().strip() == root_rto_max
        assert _delivered(rig, 1, 2, 500) == 500
        rig.set_loss(30)
        got = _delivered(rig, 1, 2, 2000)
        assert 1300 <= got <= 1500, got  # 70 % of 2000, +-5.5 standard deviations
        rig.set_loss(0)
        rig.partition([[1, 2], [3]])
        assert _delivered(rig, 1, 3, 200) == 0
        assert _delivered(rig, 3, 2, 200) == 0
        assert _delivered(rig, 2, 1, 200) == 200
        assert sum(int(m) for m in re.findall(r"counter packets (\d+)", rig.ruleset())) == 400
        rig.heal()
        assert _delivered(rig, 1, 3, 200) == 200
        # a UDP bridge from this namespace into UAV 3's
        inner = socket_in_netns(rig.netns(3), socket.SOCK_DGRAM)
        inner.bind(("127.0.0.1", 0))
        bridge = UdpBridge(NsAddr(None, "127.0.0.1", 0),
                           NsAddr(rig.netns(3), "127.0.0.1", inner.getsockname()[1]))
        try:
            out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            out.settimeout(2.0)
            out.sendto(b"ping", bridge.address)
            inner.settimeout(2.0)
            data, back = inner.recvfrom(16)
            assert data == b"ping"
            inner.sendto(b"pong", back)
            assert out.recv(16) == b"pong"
            out.close()
        finally:
            bridge.close()
            inner.close()
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True).stdout
    assert not any(n in listed for n in names), listed
    # made half way and failed: still cleaned up
    rig = NetnsRig(2)
    with pytest.raises(RuntimeError, match="boom"), rig:
        names = [rig.hub, *rig.uavs]
        raise RuntimeError("boom")
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True).stdout
    assert not any(n in listed for n in names), listed
