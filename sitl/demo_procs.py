"""Child processes of the demo (``python -m sitl.demo``) and of bench.latency: started each in its own
process group, stdout and stderr merged and read line by line by a thread (every line handed to an
optional callback), stopped by PID (SIGTERM to its group, then SIGKILL), free loopback ports.

Readiness is a printed line (``READY ...``) waited for with a bound, never a sleep.
"""

from __future__ import annotations

import contextlib
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

__all__ = ["Child", "ChildError", "Children", "free_tcp_base", "free_tcp_port", "free_udp_base", "script"]

REPO = Path(__file__).resolve().parents[1]


class ChildError(RuntimeError):
    """A child exited early or did not print its ready line in time (the message says which)."""


def script(name: str) -> str:
    """The console script ``name`` beside this interpreter (the venv's), else ``name`` on PATH."""
    p = Path(sys.executable).parent / name
    return str(p) if p.exists() else name


_HANDED_OUT: set[int] = set()  # TCP ports free_tcp_port has returned in this process


def pid_running(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (gone as far as running goes)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def free_tcp_port() -> int:
    """A TCP port free on loopback now and not returned before by this process: the kernel may hand
    the same ephemeral port to consecutive binds, and callers take several before anything listens on
    them (two payloads given one port: the second one's listener fails, "Address already in use")."""
    for _ in range(200):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port not in _HANDED_OUT:
            _HANDED_OUT.add(port)
            return port
    raise RuntimeError("no loopback TCP port not handed out already")


def _free_base(kind: int, n: int, step: int) -> int:
    """A port ``p`` with ``p + step k`` free on loopback for k < n (sitl numbers instances so)."""
    for _ in range(200):
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + step * (n - 1) > 65535:
            continue
        socks = []
        try:
            for k in range(n):
                u = socket.socket(socket.AF_INET, kind)
                socks.append(u)
                u.bind(("127.0.0.1", base + step * k))
            return base
        except OSError:
            continue
        finally:
            for u in socks:
                u.close()
    raise RuntimeError("no free loopback port range")


def free_tcp_base(n: int, step: int = 10) -> int:
    return _free_base(socket.SOCK_STREAM, n, step)


def free_udp_base(n: int, step: int = 10) -> int:
    return _free_base(socket.SOCK_DGRAM, n, step)


class Child:
    """One child process (own session / process group); its output lines are kept and passed to
    ``on_line(name, line, wall_s)`` as they arrive."""

    def __init__(self, name: str, args: list[str], on_line: Callable[[str, str, float], None] | None = None):
        self.name = name
        self.args = args
        env = dict(os.environ)
        for k in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID", "JOURNAL_STREAM"):
            env.pop(k, None)
        env["PYTHONUNBUFFERED"] = "1"
        # the children run this checkout's code, as this process does (not whatever the venv points at)
        env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
        self.popen = subprocess.Popen(
            args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
            bufsize=1, env=env, cwd=REPO, start_new_session=True,
        )
        self.pid = self.popen.pid
        self.lines: list[str] = []
        self.stopping = False
        self._group_killed = False
        self._on_line = on_line
        self._lock = threading.Lock()
        self._new: queue.Queue[str | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, name=f"read-{name}", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for raw in self.popen.stdout:
            line = raw.rstrip("\n")
            with self._lock:
                self.lines.append(line)
            if self._on_line is not None:
                self._on_line(self.name, line, time.time())
            self._new.put(line)
        self._new.put(None)

    def wait_line(self, pattern: str, timeout_s: float, abort: threading.Event | None = None) -> re.Match:
        """The first line matching ``pattern``; ChildError on time-out, exit (with the output's tail) or
        when ``abort`` is set."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        seen = 0
        while True:
            with self._lock:
                current = list(self.lines)
            for line in current[seen:]:
                m = rx.search(line)
                if m:
                    return m
            seen = len(current)
            if abort is not None and abort.is_set():
                raise ChildError(f"{self.name}: interrupted while waiting for {pattern!r}")
            left = deadline - time.monotonic()
            if left <= 0:
                tail = self.tail()
                raise ChildError(f"{self.name}: no line matching {pattern!r} in {timeout_s} s:\n{tail}")
            try:
                got = self._new.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            if got is None:
                self._reader.join(1.0)
                with self._lock:
                    done = len(self.lines) == seen
                if done:
                    code = self.popen.wait(5.0)
                    raise ChildError(f"{self.name} exited ({code}) before {pattern!r}:\n{self.tail()}")

    def tail(self, n: int = 20) -> str:
        with self._lock:
            return "\n".join(self.lines[-n:])

    def running(self) -> bool:
        return self.popen.poll() is None

    def _signal_group(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pid, sig)

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM to its process group, SIGKILL after ``timeout_s``; the exit code."""
        self.stopping = True
        if self.popen.poll() is None:
            self._signal_group(signal.SIGTERM)
            try:
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self._signal_group(signal.SIGKILL)
                self.popen.wait(5.0)
        if not self._group_killed:  # anything it left in its group, once (the group id is not reused)
            self._group_killed = True
            self._signal_group(signal.SIGKILL)
        self._reader.join(2.0)
        return self.popen.returncode


class Children:
    """Every child started, stopped by PID in reverse order at :meth:`close`."""

    def __init__(self, on_line: Callable[[str, str, float], None] | None = None):
        self.children: list[Child] = []
        self.on_line = on_line

    def start(self, name: str, args: list[str]) -> Child:
        c = Child(name, args, self.on_line)
        self.children.append(c)
        return c

    def failed(self) -> list[Child]:
        """Children that exited although not asked to stop."""
        return [c for c in self.children if not c.stopping and not c.running()]

    def pids(self) -> dict[str, int]:
        return {c.name: c.pid for c in self.children}

    def close(self, timeout_s: float = 10.0) -> dict[str, int]:
        """Stop every child (reverse start order); name -> exit code."""
        codes = {}
        for c in reversed(self.children):
            codes[c.name] = c.stop(timeout_s)
        for c in self.children:
            if c.popen.stdout is not None:
                c.popen.stdout.close()
        return codes
