"""payload.adapters.sd_notify: datagrams to NOTIFY_SOCKET (path and abstract), watchdog interval, no-op."""

from __future__ import annotations

import os
import socket

import pytest

from payload.adapters.sd_notify import Notifier


def _receiver(address: str) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(address)
    s.settimeout(5.0)
    return s


@pytest.mark.parametrize("abstract", [False, True])
def test_messages_arrive_as_key_value_lines(tmp_path, abstract):
    name = f"gw-test-{os.getpid()}-{id(tmp_path)}"
    env_value, bind = (f"@{name}", "\0" + name) if abstract else (str(tmp_path / "n.sock"),) * 2
    rx = _receiver(bind)
    n = Notifier({"NOTIFY_SOCKET": env_value})
    try:
        assert n.enabled
        assert n.ready("tracks 0")
        assert rx.recv(4096) == b"READY=1\nSTATUS=tracks 0"
        assert n.watchdog()
        assert rx.recv(4096) == b"WATCHDOG=1"
        assert n.status("two\nlines")
        assert rx.recv(4096) == b"STATUS=two lines"
        assert n.stopping()
        assert rx.recv(4096) == b"STOPPING=1\nSTATUS=stopping"
        assert n.sent == 4 and n.errors == 0
    finally:
        n.close()
        rx.close()


def test_without_socket_every_call_is_a_noop():
    n = Notifier({})
    assert not n.enabled
    assert not n.ready() and not n.watchdog() and not n.status("x")
    assert n.watchdog_interval_s is None and n.sent == 0


def test_send_failure_is_counted_not_raised(tmp_path):
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens.sock")})
    assert not n.ready()
    assert n.errors == 1


def test_watchdog_interval_is_half_of_watchdog_usec_for_this_pid():
    assert Notifier({"WATCHDOG_USEC": "20000000"}).watchdog_interval_s == 10.0
    mine = {"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid())}
    assert Notifier(mine).watchdog_interval_s == 2.0
    other = {"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid() + 1)}
    assert Notifier(other).watchdog_interval_s is None
    assert Notifier({"WATCHDOG_USEC": "0"}).watchdog_interval_s is None
