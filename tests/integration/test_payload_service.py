"""The payload as systemd runs it: Type=notify (READY=1, WATCHDOG=1 at half WATCHDOG_USEC, STATUS=,
STOPPING=1 on SIGTERM, exit 0), journal priorities on its lines, and exit 1 when it cannot start (so
that Restart=on-failure restarts it). No autopilot and no sensor are needed for any of it."""

from __future__ import annotations

import os
import signal
import socket
import time

import pytest

from tests.integration.procs import (
    free_tcp_port,
    free_udp_base,
    loopback,
    payload_cmd,
    payload_config,
)

pytestmark = pytest.mark.timeout(60)


def _config(tmp_path, listen: str):
    return payload_config(
        tmp_path / "p.toml",
        1,
        f"svc{os.getpid() % 100000}",
        f"udpin:127.0.0.1:{free_udp_base(1)}",
        [listen],
        [],
        tmp_path / "state",
    )


def test_notify_protocol_watchdog_and_clean_stop(procs, tmp_path):
    sock_path = tmp_path / "notify.sock"
    rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.bind(str(sock_path))
    rx.settimeout(20.0)
    env = {"NOTIFY_SOCKET": str(sock_path), "WATCHDOG_USEC": "1000000", "JOURNAL_STREAM": "8:1234"}
    p = procs.start("payload", payload_cmd(_config(tmp_path, loopback(free_tcp_port()))), env=env)
    try:
        got: list[str] = []

        def until(pred, what: str) -> None:
            deadline = time.monotonic() + 20.0
            while not pred():
                assert time.monotonic() < deadline, f"no {what}: {got}\n{p.tail()}"
                got.append(rx.recv(4096).decode())

        until(lambda: any(m.startswith("READY=1") for m in got), "READY=1")
        t_ready = time.monotonic()
        until(lambda: sum(m == "WATCHDOG=1" for m in got) >= 3, "three WATCHDOG=1")
        assert time.monotonic() - t_ready < 5.0  # every 0.5 s, not every status interval
        until(lambda: any(m.startswith("STATUS=uav=1 ") for m in got), "a STATUS= line")
        p.signal(signal.SIGTERM)
        until(lambda: any(m.startswith("STOPPING=1") for m in got), "STOPPING=1")
        assert p.wait(15.0) == 0, p.tail()
    finally:
        rx.close()
    # under the journal each line carries its syslog priority: <6> info, <4> warning
    lines = [ln for ln in p.lines if ln]
    assert lines and all(ln[:3] in ("<6>", "<4>", "<3>", "<7>") for ln in lines), lines[:5]
    assert any(ln.startswith("<6>READY uav=1") for ln in lines)


def test_start_up_failure_exits_1_for_a_restart(procs, tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        p = procs.start("payload", payload_cmd(_config(tmp_path, loopback(port))))
        assert p.wait(30.0) == 1, p.tail()
    assert "start-up failed" in p.text()


def test_client_mode_through_a_router(procs, tmp_path):
    """No zenohd here: a zenoh-python session in router mode stands in for it (README: zenohd in
    deployments). The payload, a client, is seen joining and leaving through the router."""
    import sys

    from payload import keys
    from payload.adapters.zenoh_bus import Bus, ZenohSettings

    router_ep = loopback(free_tcp_port())
    router = procs.start(
        "router",
        [sys.executable, "-m", "tests.payload.zenoh_peer_helper", "router", "--listen", router_ep],
        stdin_pipe=True,
    )
    router.wait_line(r"^READY ", 30.0)
    swarm = f"rtr{os.getpid() % 100000}"
    cfg = payload_config(
        tmp_path / "p.toml",
        4,
        swarm,
        f"udpin:127.0.0.1:{free_udp_base(1)}",
        [],
        [router_ep],
        tmp_path / "state",
    )
    text = cfg.read_text().replace('mode = "peer"', 'mode = "client"')
    cfg.write_text(text)
    with Bus(ZenohSettings(mode="client", connect=(router_ep,))) as bus:
        alive = bus.watch_alive(keys.alive_expr(swarm, "payload"))
        p = procs.start("payload", payload_cmd(cfg))
        p.wait_line(r"READY uav=4 .*zenoh=client", 30.0)
        ev = alive.get(20.0)
        assert ev is not None and ev.alive and ev.key == keys.alive_key(swarm, "payload", "uav4")
        assert p.stop() == 0, p.tail()
        ev = alive.get(20.0)
        assert ev is not None and not ev.alive
