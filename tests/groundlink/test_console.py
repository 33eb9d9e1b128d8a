"""groundlink.console: reassembly and rows, --plain in a subprocess, the TUI driven in tmux.

Processes are started here and ended by PID; tmux runs on a private socket (-L) whose sessions are
killed at the end. Readiness is read from the processes (the port they print, the screen they draw),
each wait bounded by a time-out.
"""

from __future__ import annotations

import os
import re
import selectors
import shutil
import subprocess
import sys
import time
from pathlib import Path

import groundlink._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink

# isort: split
import pytest

from groundlink._mavlink2 import mavlink
from groundlink.adapters.mavlink_out import MavlinkOut, MavlinkOutConfig
from groundlink.alerts import RaisedBehaviour, chunk_statustext, make_alert
from groundlink.console import ConsoleState, MavlinkListener, format_plain, role_of
from payload.tracking.ids import make_track_id
from sitl.clock import SimClock
from sitl.flight import OrbitFlight
from sitl.vehicle import Vehicle, VehicleConfig

ROOT = Path(__file__).resolve().parents[2]
WAIT_S = 15.0
TRACK = int(make_track_id(2, 1, 4242))


def alerts():
    a1 = make_alert(RaisedBehaviour(TRACK, 50.0, "weaving", "worrying", 0, 0, 51.350123, -1.998711, {}), 1)
    a2 = make_alert(RaisedBehaviour(77, 52.0, "circling_the_block_slowly_twice", "suspicious", 0, 0,
                                    51.36, -1.97, {}), 2)
    assert len(a2.text) > 50  # chunked on the wire
    return a1, a2


def frame(mav, msg):
    """A message as received: packed by ``mav`` (the sender) and decoded."""
    buf = msg.pack(mav)
    return mavlink.MAVLink(None).parse_char(buf)


# --- the state and the listener, in process --------------------------------------------------------
def test_listener_reassembles_alerts_and_lists_systems_by_role():
    state = ConsoleState(groundlink_sysid=250)
    lst = MavlinkListener("udpin:127.0.0.1:0", state)
    try:
        gl = mavlink.MAVLink(None, srcSystem=250, srcComponent=191)
        _, a2 = alerts()
        rows = []
        for c in chunk_statustext(a2.text, 4, 9):
            msg = gl.statustext_encode(c.severity, c.text.encode(), c.id, c.chunk_seq)
            rows += lst.handle(frame(gl, msg), mono_s=1.0, wall_s=1000.0)
        assert len(rows) == 1 and rows[0].is_alert
        r = rows[0]
        assert (r.level, r.track, r.behaviour, r.severity) == ("suspicious", "77",
                                                               "circling_the_block_slowly_twice", 4)
        ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        other = lst.handle(frame(ap, ap.statustext_encode(3, b"PreArm: Need Position Estimate")), 2.0, 1001.0)
        assert not other[0].is_alert and 'text="PreArm: Need Position Estimate"' in format_plain(other[0])
        for mav, t, a in ((ap, mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA),
                          (gl, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID)):
            lst.handle(frame(mav, mav.heartbeat_encode(t, a, 0, 0, 4)), 3.0, 1002.0)
        pl = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
        lst.handle(frame(pl, pl.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 4)), 3.0, 1.0)
        assert [(h.sysid, h.compid, h.role) for h in state.heard()] == [
            (1, 1, "UAV autopilot"), (1, 191, "payload"), (250, 191, "ground link")]
        assert state.unacknowledged() == 1
        assert state.acknowledge(r.index, 1003.0) and not state.acknowledge(r.index, 1004.0)
        assert state.unacknowledged() == 0
    finally:
        lst.stop()
    assert role_of(255, mavlink.MAV_TYPE_GCS, 8) == "GCS"


def test_plain_line_has_severity_level_track_behaviour_position_and_sender():
    state = ConsoleState()
    a1, _ = alerts()
    from groundlink.alerts import AssembledText

    row = state.add_text(AssembledText(250, 191, 2, a1.text, 0, 1, True), wall_s=0.0)
    assert format_plain(row) == ("1970-01-01T00:00:00.000Z CRITICAL level=worrying track=2.1.4242 "
                                 "behaviour=weaving pos=51.35012,-1.99871 from=250/191")


# --- --plain in a subprocess ----------------------------------------------------------------------
def read_line(proc, stream, timeout_s=WAIT_S) -> str:
    sel = selectors.DefaultSelector()
    sel.register(stream, selectors.EVENT_READ)
    try:
        if not sel.select(timeout_s):
            pytest.fail(f"no line from the console within {timeout_s} s (rc={proc.poll()})")
        return stream.readline()
    finally:
        sel.close()


def console_port(proc) -> int:
    line = read_line(proc, proc.stderr)
    m = re.search(r"listening on udpin:127\.0\.0\.1:(\d+)", line)
    assert m, line
    return int(m.group(1))


def test_plain_console_prints_one_line_per_alert_sent_by_mavlink_out():
    proc = subprocess.Popen(
        [sys.executable, "-m", "groundlink.console", "--mavlink", "udpin:127.0.0.1:0", "--plain",
         "--exit-after", "2"],
        cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, bufsize=1,
    )
    try:
        port = console_port(proc)
        a1, a2 = alerts()
        with MavlinkOut(MavlinkOutConfig(gcs_urls=(f"udpout:127.0.0.1:{port}",))) as out:
            assert not out.send_alert(a1).failed and not out.send_alert(a2).failed
            lines = [read_line(proc, proc.stdout), read_line(proc, proc.stdout)]
        assert proc.wait(WAIT_S) == 0  # --exit-after 2
        assert proc.stdout.read() == ""  # exactly one line per alert
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(WAIT_S)
    def pattern(sev, level, track, behaviour, pos):
        return (r"\d\d\d\d-\d\d-\d\dT\d\d:\d\d:\d\d\.\d\d\dZ " + f"{sev} level={level} track={track} "
                f"behaviour={behaviour} pos={pos} from=250/191\n")

    assert re.fullmatch(pattern("CRITICAL", "worrying", r"2\.1\.4242", "weaving", r"51\.35012,-1\.99871"),
                        lines[0]), lines[0]
    assert re.fullmatch(pattern("WARNING", "suspicious", "77", "circling_the_block_slowly_twice",
                                r"51\.36000,-1\.97000"), lines[1]), lines[1]


def test_console_refuses_a_bad_url():
    proc = subprocess.run(
        [sys.executable, "-m", "groundlink.console", "--mavlink", "serial:/dev/x", "--plain"],
        cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True, timeout=WAIT_S,
    )
    assert proc.returncode == 2 and "url='serial:/dev/x'" in proc.stderr


# --- the TUI in tmux ------------------------------------------------------------------------------
class Tmux:
    """One tmux session on a private server socket."""

    def __init__(self, command: str, width=150, height=40):
        self.socket = f"gwtest-{os.getpid()}"
        self.session = "console"
        self._tmux("new-session", "-d", "-s", self.session, "-x", str(width), "-y", str(height),
                   "-c", str(ROOT), command)
        self.socket_path = Path(self._tmux("display-message", "-p", "#{socket_path}").strip())

    def _tmux(self, *args: str) -> str:
        return subprocess.run(["tmux", "-L", self.socket, "-f", "/dev/null", *args], check=True,
                              capture_output=True, text=True, timeout=10).stdout

    def screen(self) -> str:
        return self._tmux("capture-pane", "-p", "-t", self.session)

    def wait_for(self, pred, timeout_s=WAIT_S) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            s = self.screen()
            if pred(s):
                return s
            time.sleep(0.1)
        pytest.fail(f"screen never matched within {timeout_s} s:\n{self.screen()}")

    def keys(self, *keys: str) -> None:
        self._tmux("send-keys", "-t", self.session, *keys)

    def pane_pid(self) -> int:
        return int(self._tmux("display-message", "-p", "-t", self.session, "#{pane_pid}").strip())

    def kill(self) -> None:
        for cmd in (["kill-session", "-t", self.session], ["kill-server"]):  # our private server only
            subprocess.run(["tmux", "-L", self.socket, *cmd], capture_output=True, timeout=10)
        self.socket_path.unlink(missing_ok=True)


def alert_line(screen: str, behaviour: str) -> str:
    return next((ln for ln in screen.splitlines() if behaviour in ln), "")


def test_tui_in_tmux_shows_alerts_systems_and_acknowledgement():
    assert shutil.which("tmux"), "tmux is needed for this test (apt-get install tmux)"
    # COLUMNS/LINES: the pane's size, for the app's first look (tmux may size the pane after the start)
    cmd = (f"env PYTHONPATH={ROOT} TERM=xterm-256color COLUMNS=150 LINES=40 {sys.executable} "
           "-m groundlink.console --mavlink udpin:127.0.0.1:0")
    tmux = Tmux(cmd, width=150, height=40)
    vehicle = None
    try:
        pid = tmux.pane_pid()
        assert b"groundlink.console" in Path(f"/proc/{pid}/cmdline").read_bytes()  # the app, not a shell
        screen = tmux.wait_for(lambda s: re.search(r"listening on udpin:127\.0\.0\.1:\d+", s))
        port = int(re.search(r"listening on udpin:127\.0\.0\.1:(\d+)", screen).group(1))
        vehicle = Vehicle(VehicleConfig(instance=0, tcp_enabled=False, udpout=f"127.0.0.1:{port}"),
                          OrbitFlight((1000.0, 700.0), 500.0, 25.0, 500.0), clock=SimClock(speedup=4)).start()
        a1, a2 = alerts()
        with MavlinkOut(MavlinkOutConfig(gcs_urls=(f"udpout:127.0.0.1:{port}",))) as out:
            out.send_alert(a1)
            cells = ("CRITICAL", "WORRYING", "2.1.4242", "weaving", "51.35012,-1.99871", "250/191", "NEW")
            uav = re.compile(r"\b1\s+1\s+UAV autopilot\s+\d+\.\d s")
            gl = re.compile(r"\b250\s+191\s+ground link\s+\d+\.\d s")

            def shown(s: str) -> bool:  # the screen is drawn in pieces: wait for all of it
                row, systems = alert_line(s, "weaving"), s.split("Systems heard", 1)[-1]
                return all(c in row for c in cells) and bool(uav.search(systems) and gl.search(systems))

            screen = tmux.wait_for(shown)
            assert "1 alert, 1 unacknowledged" in screen
            tmux.keys("a")
            tmux.wait_for(lambda s: "ACK " in alert_line(s, "weaving") and "0 unacknowledged" in s)
            out.send_alert(a2)
            row2 = ("WARNING", "SUSPICIOUS", "77", "circling_the_block_slowly_twice", "51.36000,-1.97000",
                    "NEW")
            tmux.wait_for(lambda s: all(c in alert_line(s, "circling_the_block") for c in row2)
                          and "ACK " in alert_line(s, "weaving"))  # the first stays acknowledged
        tmux.keys("q")
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline and _alive(pid):
            time.sleep(0.05)
        assert not _alive(pid), "the console did not quit on q"
    finally:
        if vehicle is not None:
            vehicle.stop()
        tmux.kill()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True
