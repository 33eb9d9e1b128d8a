"""Helpers of the integration tests (not a test module): processes killed by PID, their stdout lines,
free loopback ports, a Zenoh recorder of track batches, truth from a sitl record.

Readiness is always a printed line (``READY ...``) or a message seen on the bus, waited for with a
bound; never a sleep.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from payload import keys, wire
from payload.adapters.zenoh_bus import Bus, ZenohSettings
from sitl.demo_procs import free_tcp_port, free_udp_base, pid_running  # noqa: F401 -- the tests' helpers

VENV_BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[2]


def loopback(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


class Proc:
    """A child process whose stdout lines are collected by a thread (stderr merged)."""

    def __init__(
        self, name: str, args: list[str], env: dict[str, str] | None = None, stdin_pipe: bool = False
    ):
        self.name = name
        self.args = args
        full_env = dict(os.environ)
        for name in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID", "JOURNAL_STREAM"):
            full_env.pop(name, None)  # only what the test gives
        full_env.update(env or {})
        self.popen = subprocess.Popen(
            args,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.PIPE if stdin_pipe else subprocess.DEVNULL,  # a pipe: some helpers run until EOF
            text=True,
            bufsize=1,
            env=full_env,
            cwd=REPO,
        )
        self.pid = self.popen.pid
        self.lines: list[str] = []
        self._new: queue.Queue[str | None] = queue.Queue()
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, name=f"read-{name}", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            with self._lock:
                self.lines.append(line.rstrip("\n"))
            self._new.put(line)
        self._new.put(None)

    def mark(self) -> int:
        """The number of lines so far (for :meth:`wait_line`'s ``since``)."""
        with self._lock:
            return len(self.lines)

    def wait_line(self, pattern: str, timeout_s: float, since: int = 0) -> re.Match:
        """The first line from line ``since`` on matching ``pattern``; AssertionError with the output on
        time-out or exit."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        seen = since
        while True:
            with self._lock:
                current = list(self.lines)
            for line in current[seen:]:
                m = rx.search(line)
                if m:
                    return m
            seen = len(current)
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(
                    f"{self.name}: no line matching {pattern!r} in {timeout_s} s:\n{self.tail()}"
                )
            try:
                if self._new.get(timeout=min(left, 0.5)) is None and self.popen.poll() is not None:
                    with self._lock:
                        if len(self.lines) == seen:
                            code, tail = self.popen.returncode, self.tail()
                            raise AssertionError(f"{self.name} exited ({code}) before {pattern!r}:\n{tail}")
            except queue.Empty:
                pass

    def text(self) -> str:
        with self._lock:
            return "\n".join(self.lines)

    def tail(self, n: int = 40) -> str:
        with self._lock:
            return "\n".join(self.lines[-n:])

    def signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, then SIGKILL after ``timeout_s``; returns the exit code."""
        self.signal(signal.SIGTERM)
        try:
            return self.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.signal(signal.SIGKILL)
            return self.popen.wait(5.0)

    def kill(self) -> None:
        self.signal(signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.popen.wait(5.0)

    def wait(self, timeout_s: float) -> int:
        return self.popen.wait(timeout_s)


class ProcGroup:
    """Starts processes and kills every one of them by PID at :meth:`close` (fixture teardown)."""

    def __init__(self) -> None:
        self.procs: list[Proc] = []

    def start(
        self, name: str, args: list[str], env: dict[str, str] | None = None, stdin_pipe: bool = False
    ) -> Proc:
        p = Proc(name, args, env, stdin_pipe)
        self.procs.append(p)
        return p

    def close(self) -> None:
        for p in self.procs:
            if p.popen.poll() is None:
                p.kill()
            for stream in (p.popen.stdout, p.popen.stdin):
                if stream is not None:
                    stream.close()


# --------------------------------------------------------------------------- payload configs


def payload_config(
    path: Path,
    uav_id: int,
    swarm: str,
    mavlink_url: str,
    listen: list[str],
    connect: list[str],
    state_dir: Path,
    extra: str = "",
    mavlink_extra: str = "",
    gimbal_attitude: str = "body",
) -> Path:
    """Write a payload TOML for the tests (scouting off, loopback only). ``extra``: more TOML tables.

    Sped-up runs multiply the wall clock's jitter: at speed-up K, a process stalled 0.1 s by a busy
    CPU is K/10 s late in message time, and an emulated vehicle stalled 50 ms leaves a K/20 s hole in
    its pose streams. Tests pass ``SPEEDUP_SLACK``: the peers' time-out and the pose gap allowed are
    widened to match (liveliness, not the time-out, is what removes a peer that stops; interpolating
    an orbit at 25 m/s over 1.5 s is off by 0.35 m), and a detection waits longer for its pose.

    ``gimbal_attitude``: ``[gimbal] attitude``, ``body`` for the emulated ArduPilot's servo mount (and a
    real ArduPilot SITL's), ``flags`` for PX4's stabilised gimbal (payload.config.GimbalSection)."""
    text = f"""
[uav]
id = {uav_id}
swarm = "{swarm}"
[mavlink]
url = "{mavlink_url}"
statustext_interval_s = 2.0
{mavlink_extra}
[zenoh]
mode = "peer"
listen = {json.dumps(listen)}
connect = {json.dumps(connect)}
multicast_scouting = false
[gimbal]
attitude = "{gimbal_attitude}"
[process]
status_interval_s = 1.0
state_directory = "{state_dir}"
{extra}
"""
    path.write_text(text)
    return path


SPEEDUP_SLACK = "[fusion]\npeer_timeout_s = 4.0\n[pose]\nmax_gap_s = 1.5\nmax_wait_s = 2.0\n"
# ... and the emulator, one Python process for every vehicle, is spared half its telemetry
SPEEDUP_SLACK_MAVLINK = "stream_hz = 5.0\n"


def payload_cmd(config: Path, *flags: str) -> list[str]:
    return [str(VENV_BIN / "groundwatch-payload"), "--config", str(config), *flags]


def sitl_cmd(*flags: str) -> list[str]:
    return [str(VENV_BIN / "groundwatch-sitl"), "run", *flags]


# --------------------------------------------------------------------------- recording tracks


@dataclass
class TrackRecorder:
    """Every track batch on ``groundwatch/<swarm>/uav/*/tracks/*``, decoded, by (uav_id, kind)."""

    swarm: str
    connect: list[str]
    batches: dict[tuple[int, str], list[wire.TrackBatch]] = field(default_factory=lambda: defaultdict(list))
    refused: int = 0

    def __post_init__(self) -> None:
        self.bus = Bus(ZenohSettings(mode="peer", connect=tuple(self.connect), multicast_scouting=False))
        self.bus.open()
        self.rx = self.bus.subscribe(keys.all_tracks_expr(self.swarm), capacity=100_000)
        self.alive = self.bus.watch_alive(keys.alive_expr(self.swarm))
        self.alive_events: list[tuple[str, bool]] = []

    def pump(self) -> None:
        for s in self.rx.drain():
            try:
                msg = wire.decode(s.payload, expect=wire.TrackBatch)
            except wire.WireError:
                self.refused += 1
                continue
            self.batches[(msg.uav_id, msg.kind)].append(msg)
        for ev in self.alive.drain():
            self.alive_events.append((ev.key, ev.alive))

    def wait_for(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.bus.wait(0.2)
            self.pump()
            if predicate(self):
                return
        raise AssertionError(f"not seen within {timeout_s} s: {what} (have {self.counts()})")

    def counts(self) -> dict[str, int]:
        return {f"{u}/{k}": len(v) for (u, k), v in sorted(self.batches.items())}

    def close(self) -> None:
        self.pump()
        self.bus.close()


# --------------------------------------------------------------------------- truth


def read_record(record_dir: Path):
    """(Traffic, meta) of a sitl ``--record`` directory."""
    from sitl.traffic.truth import read_truth_csv

    meta = json.loads((record_dir / "meta.json").read_text())
    return read_truth_csv(record_dir / "truth.csv"), meta


def truth_positions(traffic, vehicle_ids: list[str], t_s: np.ndarray) -> dict[str, np.ndarray]:
    """vehicle id -> (n, 2) true positions at traffic times ``t_s`` (NaN outside its span)."""
    out = {}
    for vid in vehicle_ids:
        tr = traffic[vid]
        p, _, _ = tr.state_at(np.asarray(t_s, dtype=float))
        p = np.array(p[:, :2], dtype=float)
        outside = (t_s < tr.t_start_s) | (t_s > tr.t_end_s)
        p[outside] = np.nan
        out[vid] = p
    return out
