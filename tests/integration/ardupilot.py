"""Real ArduPilot SITL for the integration tests (not a test module): find, start, fly, stop.

The binaries are found through one setting, ``ARDUPILOT_SITL_DIR`` (the Makefile points it at
``../shared/ardupilot`` when that exists), which may be either

- a folder laid out as ``../shared/ardupilot``: ``bin/arducopter``, ``bin/arduplane``, ``params/``; or
- an ArduPilot checkout after ``./waf configure --board sitl && ./waf copter plane``:
  ``build/sitl/bin/arducopter``, ``Tools/autotest/default_params/copter.parm``.

Without one, :func:`require` skips the test with the reason, except under CI (``CI=true``), where a
missing SITL fails it: CI always has the binaries.

Each vehicle runs as its own process in its own work directory (``eeprom.bin``, ``logs/``): a fresh
directory is a fresh vehicle. Its instance number ``I`` shifts every port by ``10 I`` (SERIAL0 TCP
5760 + 10 I, SERIAL1 5762, SERIAL2 5763, SERIAL5 5765 with ``mount-and-serial5.parm``); the instance
is chosen so that all of them are free on loopback. SITL waits at start until a client connects to
SERIAL0: :class:`Gcs` is that client (pymavlink, system 255 / component 190, MAV_TYPE_GCS: the
ground station ArduPilot's GCS failsafe watches). Readiness is a printed line or a message, each
wait bounded; every process is stopped by its PID.
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import socket
import subprocess
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import payload._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink

# isort: split
import pytest
from pymavlink import mavutil

from groundlink.alerts import AssembledText, StatusTextAssembler

M = mavutil.mavlink
ENV = "ARDUPILOT_SITL_DIR"
HERE = Path(__file__).resolve().parent
# mount-and-serial5.parm's settings, for a checkout that has no such file (kept equal to the shared one)
OWN_MOUNT_PARAMS = HERE.parent / "data" / "ardupilot" / "mount-and-serial5.parm"
COPTER_GUIDED, COPTER_CIRCLE = 4, 7
PLANE_TAKEOFF, PLANE_LOITER = 13, 12


@dataclass(frozen=True)
class SitlBuild:
    """Where one vehicle's binary and default parameters are."""

    binary: Path
    defaults: Path
    mount_params: Path
    model: str
    vehicle: str


def _layouts(root: Path, vehicle: str) -> list[tuple[Path, Path]]:
    exe = {"copter": "arducopter", "plane": "arduplane"}[vehicle]
    return [
        (root / "bin" / exe, root / "params" / f"{vehicle}.parm"),
        (root / "build" / "sitl" / "bin" / exe,
         root / "Tools" / "autotest" / "default_params" / f"{vehicle}.parm"),
    ]


def find_build(vehicle: str) -> tuple[SitlBuild | None, str]:
    """(the build, "") or (None, why not) for ``vehicle`` ('copter' or 'plane') under the setting."""
    root_s = os.environ.get(ENV, "").strip()
    if not root_s:
        return None, f"{ENV} is not set (point it at ../shared/ardupilot or an ArduPilot checkout, waf-built)"
    root = Path(root_s).expanduser()
    if not root.is_dir():
        return None, f"{ENV}={root_s!r}: no such directory"
    tried = []
    for binary, defaults in _layouts(root, vehicle):
        tried.append(str(binary))
        if binary.is_file() and os.access(binary, os.X_OK) and defaults.is_file():
            mount = root / "params" / "mount-and-serial5.parm"
            return SitlBuild(
                binary, defaults, mount if mount.is_file() else OWN_MOUNT_PARAMS,
                "+" if vehicle == "copter" else "plane", vehicle,
            ), ""
    return None, f"{ENV}={root_s!r}: no {vehicle} SITL binary with its parameters (tried {', '.join(tried)})"


def require(vehicle: str) -> SitlBuild:
    """The build of ``vehicle``; a skip with the reason when there is none, a failure under CI=true."""
    build, why = find_build(vehicle)
    if build is None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"ArduPilot SITL missing under CI: {why}")
        pytest.skip(f"no ArduPilot SITL: {why}")
    return build


def _ports_free(instance: int) -> bool:
    base = 5760 + 10 * instance
    for port in (base, base + 1, base + 2, base + 3, base + 5):
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def free_instance(taken: set[int] | None = None) -> int:
    """An instance number (10..200) whose SITL ports are free on loopback now and not in ``taken``."""
    taken = taken or set()
    order = list(range(10, 200))
    random.Random(os.getpid() ^ time.monotonic_ns()).shuffle(order)
    for i in order:
        if i not in taken and _ports_free(i):
            return i
    raise RuntimeError("no ArduPilot SITL instance with free loopback ports")


class Sitl:
    """One ArduPilot SITL process (started by :meth:`start`, stopped by PID in :meth:`stop`)."""

    def __init__(self, build: SitlBuild, workdir: Path, instance: int, *, speedup: float = 1.0,
                 home: str = "-35.363261,149.165230,584,353", extra_params: tuple[Path, ...] = ()):
        self.build, self.workdir, self.instance = build, Path(workdir), instance
        self.speedup, self.home = speedup, home
        flight = HERE.parent / "data" / "ardupilot" / f"groundwatch-{build.vehicle}.parm"
        self.params = (build.defaults, build.mount_params, flight, *extra_params)
        self.popen: subprocess.Popen | None = None
        self.lines: list[str] = []
        self._listening = threading.Event()

    def port(self, serial: int) -> int:
        return 5760 + 10 * self.instance + {0: 0, 1: 2, 2: 3, 5: 5}[serial]

    def url(self, serial: int) -> str:
        return f"tcp:127.0.0.1:{self.port(serial)}"

    def start(self, timeout_s: float = 30.0) -> Sitl:
        self.workdir.mkdir(parents=True, exist_ok=True)
        args = [
            str(self.build.binary), "--model", self.build.model, "--speedup", f"{self.speedup:g}",
            "--defaults", ",".join(str(p) for p in self.params), f"-I{self.instance}", "--home", self.home,
        ]
        self.popen = subprocess.Popen(
            args, cwd=self.workdir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, text=True, bufsize=1, start_new_session=True,
        )
        threading.Thread(target=self._read, name=f"sitl-{self.instance}", daemon=True).start()
        if not self._listening.wait(timeout_s):
            self.stop()
            raise AssertionError(f"ArduPilot SITL: SERIAL0 not listening in {timeout_s} s:\n{self.tail()}")
        return self

    def _read(self) -> None:
        assert self.popen is not None and self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.append(line.rstrip("\n"))
            if "Waiting for connection" in line:
                self._listening.set()

    def tail(self, n: int = 30) -> str:
        return "\n".join(self.lines[-n:])

    @property
    def pid(self) -> int:
        assert self.popen is not None
        return self.popen.pid

    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def stop(self) -> None:
        """SIGTERM, then SIGKILL: the SITL process by its PID."""
        p = self.popen
        if p is None:
            return
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGTERM)
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, signal.SIGKILL)
                p.wait(5.0)
        if p.stdout is not None:
            p.stdout.close()

    def dataflash_logs(self) -> list[Path]:
        return sorted((self.workdir / "logs").glob("*.BIN"))


def dataflash_messages(path: Path) -> list[str]:
    """The text of every MSG entry of a dataflash log (what ArduPilot logged of STATUSTEXT)."""
    log = mavutil.mavlink_connection(str(path))
    out = []
    while True:
        m = log.recv_match(type="MSG")
        if m is None:
            return out
        out.append(m.Message)


class Gcs:
    """A pymavlink ground station on a SITL port (255/190, MAV_TYPE_GCS), with a reader thread.

    Every message is counted by type and source; STATUSTEXT is kept raw (``statustext``) and
    reassembled (``texts``, groundlink.alerts' assembler, as QGC and MAVProxy do); the latest message of
    each type from the vehicle is in ``last``. ``on_message`` callbacks run in the reader thread.
    """

    def __init__(self, url: str, *, source_system: int = 255, source_component: int = 190,
                 heartbeat: bool = True, target_system: int = 1):
        self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                               source_component=source_component, autoreconnect=False)
        self.target_system = target_system
        self.heartbeat = heartbeat
        self.counts: Counter[tuple[str, int, int]] = Counter()
        self.last: dict[str, object] = {}
        self.statustext: list[tuple[int, int, object]] = []
        self.texts: list[AssembledText] = []
        self.acks: deque = deque(maxlen=200)
        self.history: dict[str, deque] = {}
        self.keep_history: set[str] = set()
        self.on_message: list[Callable[[object], None]] = []
        self.rc_override: dict[int, int] = {}  # channel (1-8) -> PWM, sent with each heartbeat
        self._asm = StatusTextAssembler(1.0)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name=f"gcs-{url}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.heartbeat and now >= next_hb:
                with self._send_lock, contextlib.suppress(OSError):
                    mav = self.conn.mav
                    mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
                    if self.rc_override:
                        pwm = [self.rc_override.get(ch, 0) for ch in range(1, 9)]  # 0: released to RC
                        self.conn.mav.rc_channels_override_send(self.target_system, 1, *pwm)
                next_hb = now + 0.5
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.1)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                continue
            if m is None:
                continue
            kind = m.get_type()
            src = (m.get_srcSystem(), m.get_srcComponent())
            with self._cond:
                self.counts[(kind, *src)] += 1
                if src[0] == self.target_system and src[1] == 1:
                    self.last[kind] = m
                if kind in self.keep_history:
                    self.history.setdefault(kind, deque(maxlen=5000)).append((time.monotonic(), m))
                if kind == "COMMAND_ACK":
                    self.acks.append(m)
                if kind == "STATUSTEXT":
                    self.statustext.append((*src, m))
                    self.texts += self._asm.add(*src, m.severity, m.text, m.id, m.chunk_seq, time.monotonic())
                self._cond.notify_all()
            for cb in list(self.on_message):
                cb(m)

    def wait(self, pred: Callable[[], bool], timeout_s: float, what: str):
        """Wait (bounded) until ``pred()`` (called with the lock held) is truthy; returns its value."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                v = pred()
                if v:
                    return v
                left = deadline - time.monotonic()
                if left <= 0:
                    heard = sorted({k[1:] for k in self.counts})
                    raise AssertionError(f"GCS: not seen within {timeout_s} s: {what} (heard {heard})")
                self._cond.wait(min(left, 0.5))

    def wait_message(self, kind: str, timeout_s: float, cond: Callable[[object], bool] = lambda m: True):
        return self.wait(lambda: (m := self.last.get(kind)) is not None and cond(m) and m, timeout_s, kind)

    def send(self, fn: Callable[[object], None]) -> None:
        with self._send_lock:
            fn(self.conn.mav)

    def command(self, cmd: int, *params: float, timeout_s: float = 5.0, attempts: int = 3) -> int:
        """COMMAND_LONG to the autopilot; the COMMAND_ACK's result (AssertionError with no ACK)."""
        p = list(params) + [0.0] * (7 - len(params))
        for _ in range(attempts):
            with self._cond:
                self.acks.clear()
            self.send(lambda mav: mav.command_long_send(self.target_system, 1, cmd, 0, *p))
            try:
                ack = self.wait(lambda: next((a for a in self.acks if a.command == cmd), None), timeout_s,
                                f"COMMAND_ACK of {cmd}")
            except AssertionError:
                continue
            return int(ack.result)
        raise AssertionError(f"GCS: no COMMAND_ACK of command {cmd} after {attempts} attempts")

    def set_param(self, name: str, value: float, timeout_s: float = 5.0) -> None:
        for _ in range(3):
            self.send(lambda mav: mav.param_set_send(self.target_system, 1, name.encode(), float(value),
                                                     M.MAV_PARAM_TYPE_REAL32))
            try:
                self.wait(lambda: (pv := self.last.get("PARAM_VALUE")) is not None and pv.param_id == name
                          and abs(pv.param_value - value) < 1e-3 * max(1.0, abs(value)), timeout_s,
                          f"PARAM_VALUE {name}={value}")
                return
            except AssertionError:
                continue
        raise AssertionError(f"GCS: parameter {name} not set to {value}")

    def request_streams(self, rate_hz: int = 4) -> None:
        self.send(lambda mav: mav.request_data_stream_send(self.target_system, 1, M.MAV_DATA_STREAM_ALL,
                                                           rate_hz, 1))

    def set_mode(self, custom_mode: int, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode) == 0:
                self.wait(lambda: (hb := self.last.get("HEARTBEAT")) is not None
                          and hb.custom_mode == custom_mode, 5.0, f"mode {custom_mode}")
                return
        raise AssertionError(f"mode {custom_mode} refused for {timeout_s} s")

    def arm(self, timeout_s: float) -> None:
        """Arm, retrying while pre-arm checks fail (the EKF needs a position first)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0:
                self.wait(lambda: (hb := self.last.get("HEARTBEAT")) is not None
                          and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 5.0, "armed")
                return
            self.wait_message("SYS_STATUS", 2.0)  # paced by the vehicle's own messages, not a sleep
            with self._cond:
                self.last.pop("SYS_STATUS", None)
        tail = [t.text for t in self.texts[-5:]]
        raise AssertionError(f"not armed within {timeout_s} s (last texts: {tail})")

    def relative_alt_m(self) -> float:
        m = self.last.get("GLOBAL_POSITION_INT")
        return m.relative_alt / 1e3 if m is not None else float("nan")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        with contextlib.suppress(OSError):
            self.conn.close()


def wait_position_estimate(gcs: Gcs, timeout_s: float) -> None:
    """Until the EKF reports an absolute horizontal position (what GUIDED and arming need)."""
    ok = M.EKF_POS_HORIZ_ABS | M.EKF_PRED_POS_HORIZ_ABS
    gcs.wait(lambda: (e := gcs.last.get("EKF_STATUS_REPORT")) is not None and (e.flags & ok) == ok
             and (g := gcs.last.get("GPS_RAW_INT")) is not None and g.fix_type >= 3, timeout_s,
             "EKF position estimate")


def copter_take_off(gcs: Gcs, alt_m: float, timeout_s: float = 120.0) -> None:
    """Once the EKF has a position: GUIDED, arm, NAV_TAKEOFF to ``alt_m``; returns at 90 % of it."""
    deadline = time.monotonic() + timeout_s
    gcs.request_streams(4)
    wait_position_estimate(gcs, timeout_s)
    gcs.set_mode(COPTER_GUIDED, timeout_s=30.0)
    gcs.arm(max(5.0, deadline - time.monotonic()))
    result = gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)
    assert result == 0, f"NAV_TAKEOFF refused ({result}; texts {[t.text for t in gcs.texts[-5:]]})"
    gcs.wait(lambda: gcs.relative_alt_m() >= 0.9 * alt_m, max(5.0, deadline - time.monotonic()),
             f"copter at {0.9 * alt_m:.0f} m")


def plane_take_off(gcs: Gcs, alt_m: float, timeout_s: float = 120.0) -> None:
    """TAKEOFF mode (TKOFF_ALT ``alt_m``), armed; returns once loitering near that height."""
    deadline = time.monotonic() + timeout_s
    gcs.request_streams(4)
    gcs.set_param("TKOFF_ALT", alt_m)
    wait_position_estimate(gcs, timeout_s)
    gcs.set_mode(PLANE_TAKEOFF, timeout_s=30.0)
    gcs.arm(max(5.0, deadline - time.monotonic()))
    gcs.wait(lambda: gcs.relative_alt_m() >= 0.85 * alt_m, max(5.0, deadline - time.monotonic()),
             f"plane at {0.85 * alt_m:.0f} m")
