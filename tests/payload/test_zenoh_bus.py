"""Zenoh bus adapter: config builder, receivers, and real sessions in separate processes over loopback TCP.

Readiness is a ``READY`` line from the helper (tests/payload/zenoh_peer_helper.py) plus event-driven
waits (liveliness, matching listeners, receivers), each bounded by a timeout; never a sleep.
"""

from __future__ import annotations

import itertools
import json
import os
import selectors
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from payload import keys, wire
from payload.adapters.zenoh_bus import (
    CONNECT_RETRY,
    TX_QUEUE_BATCHES,
    AliveEvent,
    Bus,
    BusError,
    Received,
    Receiver,
    ZenohSettings,
    build_config,
)
from sitl.demo_procs import free_tcp_port as free_port

HELPER = Path(__file__).with_name("zenoh_peer_helper.py")
REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 20.0
_swarm_counter = itertools.count()


def new_swarm() -> str:
    return f"t{os.getpid()}-{next(_swarm_counter)}"


def loopback(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


class Helper:
    """One helper process: started with the venv's python, read for its READY line, killed by PID."""

    def __init__(self, *args: str):
        self.stderr = tempfile.TemporaryFile()  # noqa: SIM115 - closed in stop(), after the process
        self.proc = subprocess.Popen(
            [sys.executable, str(HELPER), *args],
            cwd=REPO,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.stderr,
        )
        self._buf = b""

    def wait_ready(self, timeout_s: float = TIMEOUT_S) -> str:
        """The zid from the helper's ``READY <zid>`` line; fails on timeout, exit or another line."""
        deadline = time.monotonic() + timeout_s
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            while b"\n" not in self._buf:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    pytest.fail(f"helper not ready in {timeout_s} s: {self.diagnostics()}")
                chunk = os.read(self.proc.stdout.fileno(), 4096)
                if not chunk:
                    pytest.fail(f"helper exited before READY: {self.diagnostics()}")
                self._buf += chunk
        line = self._buf.split(b"\n", 1)[0].decode()
        assert line.startswith("READY "), f"{line!r}: {self.diagnostics()}"
        return line.split()[1]

    def diagnostics(self) -> str:
        self.stderr.seek(0)
        return f"rc={self.proc.poll()} stdout={self._buf[-500:]!r} stderr={self.stderr.read()[-2000:]!r}"

    def kill(self) -> None:
        """SIGKILL by PID: no clean shutdown, the kernel closes its sockets."""
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=TIMEOUT_S)

    def stop(self) -> None:
        """Close stdin (clean exit); SIGKILL by PID if it does not exit in time."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
                self.proc.wait(timeout=5)
            except (subprocess.TimeoutExpired, BrokenPipeError):
                self.kill()
        self.proc.stdout.close()
        self.stderr.close()


@pytest.fixture
def helpers():
    started: list[Helper] = []

    def start(*args: str) -> Helper:
        h = Helper(*args)
        started.append(h)
        return h

    try:
        yield start
    finally:
        for h in started:
            h.stop()


def echo_args(swarm: str, mode: str, connect: str, ident: str = "helper") -> tuple[list[str], dict[str, str]]:
    k = {
        "sub": f"gwtest/{swarm}/in",
        "pub": f"gwtest/{swarm}/out",
        "refused": f"gwtest/{swarm}/refused",
        "alive": keys.alive_key(swarm, "payload", ident),
    }
    args = ["echo", "--mode", mode, "--connect", connect, "--timeout", str(TIMEOUT_S)]
    for name, value in k.items():
        args += [f"--{name}", value]
    return args, k


def sample_messages() -> list[bytes]:
    rng = np.random.default_rng(17)
    n = 1000  # 256 kB: larger than a zenoh batch (64 kB), so it crosses fragmented
    A = rng.normal(size=(n, 6, 6))
    tracks = wire.TrackBatch(
        uav_id=2,
        kind="local",
        t_s=12.5,
        track_id=np.arange(n, dtype=np.uint64) + np.uint64(2**40),
        state=rng.normal(size=(n, 6)) * 100,
        covariance=A @ np.swapaxes(A, 1, 2) + np.eye(6),
        seq=9,
    )
    dets = wire.DetectionBatch(
        uav_id=2,
        t_s=12.5,
        range_m=rng.uniform(100, 900, 30),
        azimuth_rad=rng.uniform(-3, 3, 30),
        elevation_rad=rng.uniform(-1.5, 0, 30),
        sigma_range_m=np.full(30, 10.0),
        sigma_azimuth_rad=np.full(30, 5e-3),
        sigma_elevation_rad=np.full(30, 5e-3),
    )
    alert = wire.Alert(
        track_id=2**40 + 3,
        t_s=12.5,
        behaviour="weaving",
        level="suspicious",
        lat_deg=51.35,
        lon_deg=-1.99,
        text="track weaving",
        seq=1,
    )
    return [wire.encode(dets), wire.encode(tracks), wire.encode(alert)]


def exchange_and_refuse(
    bus: Bus, k: dict[str, str], out: Receiver, refused: Receiver, helper: Helper | None = None
) -> None:
    """Messages cross to the helper process, are decoded there and come back re-encoded identically;
    malformed ones come back as the helper's refusal reason."""
    assert bus.wait_for_subscribers(k["sub"], TIMEOUT_S), "the helper's subscriber never matched"
    for data in sample_messages():
        bus.publish(k["sub"], data)
        got = out.get(TIMEOUT_S)
        assert got is not None, f"no echo from the helper: {helper.diagnostics() if helper else '?'}"
        assert got.key == k["pub"] and got.payload == data
    good = sample_messages()[1]
    for bad, reason in (
        (b"garbage-garbage", b"bad_magic"),
        (good[:-3], b"truncated"),
        (good[:6] + b"\x07" + good[7:], b"bad_type"),
    ):
        bus.publish(k["sub"], bad)
        got = refused.get(TIMEOUT_S)
        assert got is not None and got.payload == reason


def next_alive(rx: Receiver[AliveEvent]) -> AliveEvent:
    ev = rx.get(TIMEOUT_S)
    assert ev is not None, "no liveliness event"
    return ev


# ---------------------------------------------------------------- two processes, peer to peer


def test_peer_to_peer_across_processes_with_liveliness(helpers):
    swarm, port = new_swarm(), free_port()
    settings = ZenohSettings(mode="peer", listen=(loopback(port),), gossip_scouting=False)
    with Bus(settings) as bus:
        args, k = echo_args(swarm, "peer", loopback(port))
        out, refused = bus.subscribe(k["pub"]), bus.subscribe(k["refused"])
        alive = bus.watch_alive(keys.alive_expr(swarm))
        helper = helpers(*args)
        zid = helper.wait_ready()
        assert zid != bus.zid()
        assert next_alive(alive)[:2] == (k["alive"], True)
        exchange_and_refuse(bus, k, out, refused, helper)
        helper.kill()
        assert next_alive(alive)[:2] == (k["alive"], False)
        assert bus.stats()["dropped"] == 0


# ---------------------------------------------------------------- three processes, through a router


def test_clients_through_a_router_process(helpers):
    swarm, port = new_swarm(), free_port()
    router = helpers("router", "--listen", loopback(port))
    router.wait_ready()
    settings = ZenohSettings(mode="client", connect=(loopback(port),), gossip_scouting=False)
    with Bus(settings) as bus:
        args, k = echo_args(swarm, "client", loopback(port))
        out, refused = bus.subscribe(k["pub"]), bus.subscribe(k["refused"])
        helper = helpers(*args)
        helper.wait_ready()
        # declared after the helper's token exists: history reports it as a join
        alive = bus.watch_alive(keys.alive_expr(swarm, "payload"), history=True)
        assert next_alive(alive)[:2] == (k["alive"], True)
        exchange_and_refuse(bus, k, out, refused, helper)
        helper.kill()
        assert next_alive(alive)[:2] == (k["alive"], False)
    assert router.proc.poll() is None, "the router died"


def test_bus_refuses_bad_key_expressions_and_use_when_closed():
    bus = Bus(ZenohSettings(mode="peer", gossip_scouting=False))
    with pytest.raises(BusError, match="not open"):
        bus.publish("gwtest/x", b"1")
    with bus:
        for bad in ("gwtest//x", "gwtest/x/"):
            with pytest.raises(BusError, match="declare_subscriber"):
                bus.subscribe(bad)
        with pytest.raises(ValueError, match="priority"):
            bus.declare_publisher("gwtest/x", priority="urgent")
    assert not bus.is_open
    bus.close()  # idempotent


def test_client_refuses_to_open_without_its_router():
    bus = Bus(ZenohSettings(mode="client", connect=(loopback(free_port()),)))
    with pytest.raises(BusError, match="zenoh.open"):
        bus.open()
    assert not bus.is_open


# ---------------------------------------------------------------- one session: bounded receivers


@pytest.mark.parametrize(("drop", "kept"), [("oldest", range(45, 50)), ("newest", range(0, 5))])
def test_subscription_is_bounded_and_counts_drops(drop, kept):
    with Bus(ZenohSettings(mode="peer", gossip_scouting=False)) as bus:
        key = f"gwtest/{new_swarm()}/burst"
        rx = bus.subscribe(key, capacity=5, drop=drop)
        for i in range(50):
            bus.publish(key, i.to_bytes(2, "little"))
        deadline = time.monotonic() + TIMEOUT_S
        while rx.received < 50:  # each wait returns at the next delivery
            assert time.monotonic() < deadline, f"only {rx.received} of 50 delivered"
            bus.wait(1.0)
        assert (rx.received, rx.dropped, len(rx)) == (50, 45, 5)
        assert [int.from_bytes(m.payload, "little") for m in rx.drain()] == list(kept)
        assert bus.stats() == {"received": 50, "dropped": 45, "refused": 0, "queued": 0}


def test_oversize_payload_refused_in_the_callback():
    with Bus(ZenohSettings(mode="peer", gossip_scouting=False), max_payload_bytes=100) as bus:
        key = f"gwtest/{new_swarm()}/size"
        rx = bus.subscribe(key)
        bus.publish(key, b"x" * 101)
        bus.publish(key, b"y" * 100)
        got = rx.get(TIMEOUT_S)
        assert got is not None and got.payload == b"y" * 100
        assert rx.refused == 1 and rx.received == 1


def test_liveliness_token_undeclared_in_the_same_process():
    swarm = new_swarm()
    with Bus(ZenohSettings(mode="peer", gossip_scouting=False)) as bus:
        watch = bus.watch_alive(keys.alive_expr(swarm))
        token = bus.declare_alive(keys.alive_key(swarm, "groundlink", "g1"))
        assert next_alive(watch)[:2] == (token.key, True)
        token.undeclare()
        assert next_alive(watch)[:2] == (token.key, False)


def _received_after_retries(rx: Receiver[object], send, attempts: int = 20) -> bytes:
    """Send (``send()``) until ``rx`` gets something, a second's wait each: a reopened session's
    subscriptions reach the other side shortly after its token does, not at the same instant."""
    for _ in range(attempts):
        send()
        got = rx.get(1.0)
        if got is not None:
            return got.payload
    raise AssertionError(f"nothing received after {attempts} sends")


def test_reopen_declares_everything_again_on_a_new_session_and_keeps_the_receivers():
    """Bus.reopen (the way out of a session a partition left split): the peer sees the token leave and
    come back; the reopened bus's subscription, publisher and token work on the new session; the
    receivers' handles and counters carry on; a receiver closed before stays closed."""
    swarm, port = new_swarm(), free_port()
    key_in, key_out = f"gwtest/{swarm}/in", f"gwtest/{swarm}/out"
    token_key = keys.alive_key(swarm, "payload", "uav1")
    a = Bus(ZenohSettings(mode="peer", listen=(loopback(port),), gossip_scouting=False)).open()
    b = Bus(ZenohSettings(mode="peer", connect=(loopback(port),), gossip_scouting=False)).open()
    try:
        rx_a = a.subscribe(key_in)
        closed = a.subscribe(f"gwtest/{swarm}/closed")
        a.declare_publisher(key_out)
        a.declare_alive(token_key)
        watch = b.watch_alive(keys.alive_expr(swarm))
        rx_b = b.subscribe(key_out)
        assert next_alive(watch)[:2] == (token_key, True)
        assert b.wait_for_subscribers(key_in, TIMEOUT_S)
        assert _received_after_retries(rx_a, lambda: b.publish(key_in, b"before")) == b"before"
        rx_a.drain()
        closed.close()
        zid = a.zid()

        a.reopen()

        assert a.reopened == 1 and a.zid() != zid
        assert [next_alive(watch)[:2] for _ in range(2)] == [(token_key, False), (token_key, True)]
        assert _received_after_retries(rx_a, lambda: b.publish(key_in, b"after")) == b"after"
        assert _received_after_retries(rx_b, lambda: a.publish(key_out, b"out")) == b"out"
        assert rx_a.received >= 2 and closed._undeclare is None
    finally:
        b.close()
        a.close()


def test_fragmented_messages_fit_the_send_queue_without_waiting_on_the_send_thread():
    """Bursts of two 256 kB messages (four to five 64 kB batches each, a 1,000-track batch's size) put
    with congestion control DROP all arrive with the send thread given no time at all to drain the
    queue (both drop waits 0: a CPU too busy to run it). zenoh's default queue of 2 batches lost one
    to two messages of 40 (build_config's TX_QUEUE_BATCHES). Two, not three: a burst's batches must
    fit beside those of the previous burst the send thread has written but not yet handed back (three
    lost one in 60 now and then with both cores busy)."""
    port = free_port()
    no_wait = {f"transport/link/tx/queue/congestion_control/drop/{name}": 0
               for name in ("wait_before_drop", "max_wait_before_drop_fragments")}
    key, bursts, burst, size = f"gwtest/{new_swarm()}/big", 20, 2, 256_000
    with Bus(ZenohSettings(listen=(loopback(port),), gossip_scouting=False)) as rx_bus, \
            Bus(ZenohSettings(connect=(loopback(port),), gossip_scouting=False, extra=no_wait)) as tx_bus:
        rx = rx_bus.subscribe(key)
        assert tx_bus.wait_for_subscribers(key, TIMEOUT_S)
        got = []
        for b in range(bursts):
            for j in range(burst):
                tx_bus.publish(key, bytes([b, j]) * (size // 2))
            got += [item.payload[:2] for item in (rx.get(2.0) for _ in range(burst)) if item is not None]
        assert got == [bytes([b, j]) for b in range(bursts) for j in range(burst)]


def test_receiver_hands_items_across_threads_without_blocking_the_producer():
    rx: Receiver[int] = Receiver(capacity=3)
    assert rx.poll() is None and rx.get(0.01) is None
    producer = threading.Thread(target=lambda: [rx.push(i) for i in range(10)])
    producer.start()
    producer.join(TIMEOUT_S)
    assert not producer.is_alive(), "push blocked"
    assert (rx.received, rx.dropped) == (10, 7)
    assert rx.drain(max_items=2) == [7, 8] and rx.drain() == [9] and rx.drain() == []
    later = threading.Timer(0.05, rx.push, args=(42,))
    later.start()
    assert rx.get(TIMEOUT_S) == 42
    later.join()
    for bad in (dict(capacity=0), dict(capacity=True), dict(drop="middle")):
        with pytest.raises(ValueError):
            Receiver(**bad)


@pytest.mark.parametrize("drop", ["oldest", "newest"])
def test_receiver_bounds_its_backlog_in_bytes(drop):
    """max_bytes: at most that many bytes queued by size_of; drop="oldest" evicts as many of the oldest
    as the new item needs, "newest" refuses it; an item alone larger than the bound is kept; every
    eviction counted; the byte count follows polls and drains."""
    rx: Receiver[bytes] = Receiver(capacity=100, drop=drop, max_bytes=10, size_of=len)
    for item in (b"aaaa", b"bbbb", b"cc"):  # 10 bytes: full
        rx.push(item)
    assert rx.queued_bytes == 10 and rx.dropped == 0
    rx.push(b"dddddd")  # 6 more bytes
    if drop == "oldest":
        assert rx.drain() == [b"cc", b"dddddd"] and rx.dropped == 2
    else:
        assert rx.drain() == [b"aaaa", b"bbbb", b"cc"] and rx.dropped == 1
    assert rx.queued_bytes == 0
    rx.push(b"x" * 25)  # larger than the bound, into an empty queue: kept
    assert len(rx) == 1 and rx.queued_bytes == 25
    rx.push(b"y")
    assert rx.dropped == (3 if drop == "oldest" else 2)
    assert rx.poll() == (b"y" if drop == "oldest" else b"x" * 25)
    assert rx.queued_bytes == 0 and len(rx) == 0
    for bad in (dict(max_bytes=0, size_of=len), dict(max_bytes=10), dict(max_bytes=1.5, size_of=len)):
        with pytest.raises(ValueError, match="max_bytes"):
            Receiver(**bad)


def test_subscription_bounded_in_bytes_counts_the_payloads():
    with Bus(ZenohSettings(mode="peer", gossip_scouting=False)) as bus:
        rx = bus.subscribe(f"gwtest/{new_swarm()}/bytes", max_bytes=3000)
        for i in range(4):
            rx.push(Received("k", bytes([i]) * 1000, 0.0))
        assert [r.payload[0] for r in rx.drain()] == [1, 2, 3] and rx.dropped == 1


# ---------------------------------------------------------------- config builder


def test_config_builder_writes_the_plain_values():
    cfg = build_config(
        ZenohSettings(
            mode="peer",
            listen=("tcp/127.0.0.1:7447",),
            connect=("tcp/127.0.0.1:7448",),
            extra={"transport/unicast/max_sessions": 12},
        )
    )
    assert json.loads(cfg.get_json("mode")) == "peer"
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7448"]
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("scouting/gossip/enabled")) is True
    assert json.loads(cfg.get_json("transport/unicast/max_sessions")) == 12
    assert json.loads(cfg.get_json("transport/link/tx/queue/size/data")) == TX_QUEUE_BATCHES
    retry = json.loads(cfg.get_json("connect/retry"))
    assert retry["period_max_ms"] == CONNECT_RETRY["period_max_ms"] <= 1000
    # a peer given no listen endpoint listens nowhere (zenoh's default would be tcp/[::]:0, all interfaces)
    quiet = build_config(ZenohSettings(mode="peer", gossip_scouting=False))
    assert json.loads(quiet.get_json("listen/endpoints")) == []
    assert json.loads(quiet.get_json("scouting/gossip/enabled")) is False
    router = build_config(ZenohSettings(mode="router", listen=("tcp/[::1]:0",), multicast_scouting=True))
    assert json.loads(router.get_json("mode")) == "router"
    assert json.loads(router.get_json("scouting/multicast/enabled")) is True


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        (dict(mode="bogus"), "mode"),
        (dict(listen="tcp/127.0.0.1:7447"), "listen"),
        (dict(listen=("nonsense",)), "listen[0]"),
        (dict(listen=("tcp/127.0.0.1",)), "listen[0]"),
        (dict(listen=("tcp/127.0.0.1:70000",)), "listen[0]"),
        (dict(connect=("tcp/127.0.0.1:0",)), "connect[0]"),
        (dict(connect=("serial/ttyS0:1",)), "connect[0]"),
        (dict(connect=(7447,)), "connect[0]"),
        (dict(multicast_scouting="no"), "multicast_scouting"),
        (dict(gossip_scouting=1), "gossip_scouting"),
        (dict(mode="router"), "listen"),
        (dict(mode="client"), "connect"),
        (dict(mode="client", listen=("tcp/127.0.0.1:7447",), connect=("tcp/127.0.0.1:7448",)), "listen"),
        (dict(extra={"scouting/multicast/enabled": True}), "extra.scouting/multicast/enabled"),
        (dict(extra={"Bad Key": 1}), "extra"),
        (dict(extra={"transport/x": float("nan")}), "extra.transport/x"),
    ],
)
def test_bad_settings_refused_naming_the_field(kwargs, field):
    with pytest.raises(ValueError) as info:
        ZenohSettings(**kwargs)
    assert str(info.value).startswith(f"zenoh.{field}="), str(info.value)


def test_value_zenoh_itself_refuses_is_reported_with_its_path():
    with pytest.raises(ValueError, match=r"^zenoh\.transport/unicast/max_sessions="):
        build_config(ZenohSettings(extra={"transport/unicast/max_sessions": "many"}))
