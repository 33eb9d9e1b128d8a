"""The alert console: listens like a ground control station and shows the ground link's alerts.

``groundwatch-groundlink console --mavlink URL [--plain]`` (default URL ``udpin:127.0.0.1:14550``, where
ground stations listen). It is a GCS on the wire: system 255, component 190 (MAV_COMP_ID_MISSIONPLANNER),
a MAV_TYPE_GCS heartbeat at 1 Hz (which also lets a ``udpin`` peer learn where it is).

What it does with what it hears (:class:`ConsoleState`, filled by :class:`MavlinkListener`'s thread):

- STATUSTEXT is reassembled per (system, component, id) with a 1 s time-out, as QGroundControl does
  (groundlink.alerts.StatusTextAssembler); a text that parses as a ground-link alert
  (groundlink.alerts.parse_alert_text) becomes an alert row: receipt time, severity, level, track,
  behaviour, position, sender. A security report (``GW SECURITY ...``, payload.security_events: a
  process refused forged, replayed or impersonating traffic, told once per kind and source) is a
  security row. Other STATUSTEXT (autopilots' own) is kept as a message row.
- HEARTBEATs make the table of systems heard, each with its role (UAV autopilot: an autopilot
  other than MAV_AUTOPILOT_INVALID; ground link: ``--groundlink-sysid``, 250; payload: another
  MAV_TYPE_ONBOARD_CONTROLLER; GCS) and the age of its last heartbeat.
- ``--signing-key-file FILE`` (MAVLink 2 signing, payload.adapters.mavlink_signing): our frames are
  signed, and frames unsigned, wrongly signed or replayed are refused before any of the above and
  counted (``listener.endpoint.stats['signing_refused_<kind>']``); the first refusal of each kind is
  shown as a security row of the console's own (``GW SECURITY console: ...``, system 0), once.

Front ends:

- ``--plain``: exactly one line per alert on stdout, flushed, for logs and scripts::

      2025-06-07T10:31:02.513Z CRITICAL level=worrying track=2.1.42 behaviour=weaving \
          pos=51.35012,-1.99871 from=250/191          (one line; wrapped here)

  and one ``level=security text="GW SECURITY ..."`` line per security report
  (``--all-statustext`` adds one ``level=- text="..."`` line per other STATUSTEXT); systems first heard
  go to stderr. ``--exit-after N`` stops after N alert lines.
- otherwise a textual TUI: the alerts table (severity coloured: CRITICAL and worse red, WARNING orange),
  the systems table with heartbeat ages, and keys ``a`` (acknowledge the highlighted alert), ``A``
  (acknowledge all), ``q`` (quit). Acknowledgement is the operator's, kept in the console.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import signal
import sys
import threading
import time
from dataclasses import dataclass, replace

import groundlink._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink

# isort: split
from groundlink._mavlink2 import mavlink
from groundlink.adapters.mavlink_links import Endpoint
from groundlink.alerts import (
    AssembledText,
    StatusTextAssembler,
    parse_ack_text,
    parse_alert_text,
    severity_name,
)
from payload.adapters.mavlink_signing import SigningSettings
from payload.security_events import TEXT_PREFIX as SECURITY_PREFIX
from payload.security_events import SecurityEvent, SecurityReporter

__all__ = ["ConsoleAlert", "ConsoleState", "HeardRow", "MavlinkListener", "format_plain", "main", "role_of"]

DEFAULT_URL = "udpin:127.0.0.1:14550"
GCS_SYSID = 255
GCS_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190
GROUNDLINK_SYSID = 250
DUPLICATE_WINDOW_S = 60.0  # a text heard again within this (wall s), same sender and id: the same one


@dataclass(frozen=True)
class ConsoleAlert:
    """One row: receipt wall time, sender, severity, text; the alert's fields when it is one
    (``level`` None for another STATUSTEXT); ``acked_wall_s`` once the operator acknowledged it."""

    index: int
    wall_s: float
    src_system: int
    src_component: int
    severity: int
    text: str
    complete: bool
    level: str | None = None
    track: str | None = None
    behaviour: str | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    acked_wall_s: float | None = None
    acked_by: str | None = None  # who, when the acknowledgement came from the ground link (GW ACK)

    @property
    def is_alert(self) -> bool:
        return self.level is not None

    @property
    def is_ack(self) -> bool:
        """An acknowledgement from the operator view (``GW ACK ...``, groundlink.alerts.ack_text)."""
        return self.level is None and parse_ack_text(self.text) is not None

    @property
    def is_security(self) -> bool:
        """A security report (module doc)."""
        return self.level is None and self.text.startswith(SECURITY_PREFIX)


@dataclass(frozen=True)
class HeardRow:
    sysid: int
    compid: int
    role: str
    mav_type: int
    autopilot: int
    last_heartbeat_mono_s: float


def role_of(sysid: int, mav_type: int, autopilot: int, groundlink_sysid: int = GROUNDLINK_SYSID) -> str:
    """'UAV autopilot', 'ground link', 'payload', 'GCS' or the MAV_TYPE name (module doc)."""
    if mav_type == mavlink.MAV_TYPE_GCS:
        return "GCS"
    if sysid == groundlink_sysid:
        return "ground link"
    if autopilot != mavlink.MAV_AUTOPILOT_INVALID:
        return "UAV autopilot"
    if mav_type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER:
        return "payload"
    enum = mavlink.enums["MAV_TYPE"].get(mav_type)
    return enum.name.removeprefix("MAV_TYPE_").lower() if enum is not None else f"type {mav_type}"


class ConsoleState:
    """Alerts and systems heard (thread-safe); the listener writes, the front ends read."""

    def __init__(self, groundlink_sysid: int = GROUNDLINK_SYSID):
        self.groundlink_sysid = groundlink_sysid
        self._lock = threading.Lock()
        self._rows: list[ConsoleAlert] = []
        self._heard: dict[tuple[int, int], HeardRow] = {}
        self._by_id: dict[tuple[int, int, int, str], int] = {}  # (sender, id, text) -> row, for duplicates
        self.duplicates = 0
        self._cond = threading.Condition(self._lock)

    def add_text(self, t: AssembledText, wall_s: float) -> ConsoleAlert:
        """One received text as a new row, or, when it repeats a text of the same sender and non-zero
        STATUSTEXT id heard within :data:`DUPLICATE_WINDOW_S` (the same alert heard directly and routed
        by an autopilot: ArduPilot forwards it out of every port), the first row again (counted in
        ``duplicates``, no new row)."""
        parsed = parse_alert_text(t.text)
        ack = parse_ack_text(t.text)
        key = (t.src_system, t.src_component, t.id, " ".join(t.text.split()))
        with self._lock:
            if t.id != 0 and t.complete:
                seen = self._by_id.get(key)
                if seen is not None and wall_s - self._rows[seen].wall_s <= DUPLICATE_WINDOW_S:
                    self.duplicates += 1
                    return self._rows[seen]
            if ack is not None:  # acknowledged in the operator view (groundlink.web): its alert rows too
                for i, r in enumerate(self._rows):
                    if r.is_alert and r.acked_wall_s is None and (r.track, r.behaviour) == (ack.track,
                                                                                            ack.behaviour):
                        self._rows[i] = replace(r, acked_wall_s=wall_s, acked_by=ack.who)
            text = key[3] if parsed is not None else t.text  # an alert without its word chunks' padding
            row = ConsoleAlert(len(self._rows), wall_s, t.src_system, t.src_component, t.severity, text,
                               t.complete)
            if parsed is not None:
                row = replace(row, level=parsed.level, track=parsed.track, behaviour=parsed.behaviour,
                              lat_deg=parsed.lat_deg, lon_deg=parsed.lon_deg)
            self._rows.append(row)
            if t.id != 0 and t.complete:
                self._by_id[key] = row.index
            self._cond.notify_all()
            return row

    def heartbeat(self, sysid: int, compid: int, mav_type: int, autopilot: int, mono_s: float) -> bool:
        """Note a heartbeat; True when this component is heard for the first time."""
        with self._lock:
            new = (sysid, compid) not in self._heard
            self._heard[(sysid, compid)] = HeardRow(
                sysid, compid, role_of(sysid, mav_type, autopilot, self.groundlink_sysid), mav_type,
                autopilot, mono_s,
            )
            return new

    def rows(self, start: int = 0) -> list[ConsoleAlert]:
        with self._lock:
            return self._rows[start:]

    def alerts(self) -> list[ConsoleAlert]:
        return [r for r in self.rows() if r.is_alert]

    def heard(self) -> list[HeardRow]:
        with self._lock:
            return sorted(self._heard.values(), key=lambda h: (h.sysid, h.compid))

    def acknowledge(self, index: int, wall_s: float) -> bool:
        """Acknowledge row ``index``; False when it does not exist or was acknowledged already."""
        with self._lock:
            if not 0 <= index < len(self._rows) or self._rows[index].acked_wall_s is not None:
                return False
            self._rows[index] = replace(self._rows[index], acked_wall_s=wall_s)
            return True

    def unacknowledged(self) -> int:
        with self._lock:
            return sum(1 for r in self._rows if r.is_alert and r.acked_wall_s is None)

    def wait_rows(self, start: int, timeout_s: float) -> list[ConsoleAlert]:
        """Rows from ``start`` on, waiting up to ``timeout_s`` for one to arrive."""
        with self._cond:
            self._cond.wait_for(lambda: len(self._rows) > start, timeout=timeout_s)
            return self._rows[start:]


class MavlinkListener:
    """Listens on one MAVLink URL as a GCS (module doc), filling a :class:`ConsoleState`."""

    def __init__(self, url: str, state: ConsoleState, *, sysid: int = GCS_SYSID, compid: int = GCS_COMPID,
                 heartbeat_hz: float = 1.0, reassembly_timeout_s: float = 1.0, on_new_system=None,
                 signing: SigningSettings | None = None):
        self.endpoint = Endpoint(url, signing=signing)  # signing: refuses unsigned/bad frames, counted
        self.state = state
        self.security = SecurityReporter("console")  # its own refusals, shown once per kind
        self.security.add_sink(self._show_security)
        self.endpoint.signing_gate.on_refusal = lambda kind: self.security.report(
            f"mavlink_{kind}", self.endpoint.name, f"{kind} frame refused")
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._asm = StatusTextAssembler(reassembly_timeout_s)
        self._period = 1.0 / heartbeat_hz
        self._on_new_system = on_new_system
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> MavlinkListener:
        self._thread = threading.Thread(target=self._run, name="console-listener", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.endpoint.close()

    def _show_security(self, event: SecurityEvent) -> None:
        self.state.add_text(AssembledText(0, 0, event.severity, event.text, 0, 1, True), event.wall_s)

    def _heartbeat(self) -> None:
        msg = self._mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavlink.MAV_STATE_ACTIVE)
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self.endpoint.write(bytes(buf))

    def _run(self) -> None:
        import select

        next_hb = 0.0
        ep = self.endpoint
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + self._period
                self._heartbeat()
            ep.service()
            for msg in ep.receive():
                self.handle(msg, time.monotonic(), time.time())
            for t in self._asm.expire(time.monotonic()):
                self.state.add_text(t, time.time())
            sock = ep.sock
            try:
                select.select([sock] if sock is not None and ep.state == "up" else [],
                              [sock] if sock is not None and ep.wants_write() else [], [], 0.05)
            except (OSError, ValueError):
                continue

    def handle(self, msg, mono_s: float, wall_s: float) -> list[ConsoleAlert]:
        """Take one received message (public for tests and replays)."""
        t = msg.get_type()
        out = []
        if t == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
            for done in self._asm.add(msg.get_srcSystem(), msg.get_srcComponent(), msg.severity, text,
                                      getattr(msg, "id", 0), getattr(msg, "chunk_seq", 0), mono_s):
                out.append(self.state.add_text(done, wall_s))
        elif t == "HEARTBEAT":
            sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
            if sysid == GCS_SYSID and compid == GCS_COMPID:
                return out  # ourselves echoed (a shared udp port)
            if self.state.heartbeat(sysid, compid, msg.type, msg.autopilot, mono_s) and self._on_new_system:
                self._on_new_system(self.state.heard(), sysid, compid)
        return out


# --- plain -----------------------------------------------------------------------------------------
def _utc(wall_s: float) -> str:
    return dt.datetime.fromtimestamp(wall_s, dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def format_plain(row: ConsoleAlert) -> str:
    """The ``--plain`` line of one row (module doc)."""
    head = f"{_utc(row.wall_s)} {severity_name(row.severity)}"
    src = f"from={row.src_system}/{row.src_component}"
    if row.is_alert:
        return (f"{head} level={row.level} track={row.track} behaviour={row.behaviour} "
                f"pos={row.lat_deg:.5f},{row.lon_deg:.5f} {src}")
    text = row.text.replace("\\", "\\\\").replace('"', '\\"')
    level = "security" if row.is_security else "ack" if row.is_ack else "-"
    return f'{head} level={level} text="{text}" {src}' + ("" if row.complete else " incomplete")


def run_plain(listener: MavlinkListener, all_statustext: bool, exit_after: int | None, out=sys.stdout) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    listener.start()
    print(f"console: listening on {listener.endpoint.name}", file=sys.stderr, flush=True)
    seen, printed = 0, 0
    try:
        while not stop.is_set():
            rows = listener.state.wait_rows(seen, 0.2)
            seen += len(rows)
            for row in rows:
                if row.is_alert or row.is_security or row.is_ack or all_statustext:
                    out.write(format_plain(row) + "\n")
                    out.flush()
                    printed += row.is_alert
                if exit_after is not None and printed >= exit_after:
                    return 0
    finally:
        listener.stop()
    return 0


# --- CLI -------------------------------------------------------------------------------------------
def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="groundwatch-groundlink console",
                                          description=__doc__.split("\n")[0])
    p.add_argument("--mavlink", default=DEFAULT_URL, metavar="URL",
                   help=f"where to listen: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT ({DEFAULT_URL})")
    p.add_argument("--plain", action="store_true", help="one line per alert on stdout instead of the TUI")
    p.add_argument("--all-statustext", action="store_true", help="--plain: also print other STATUSTEXT")
    p.add_argument("--exit-after", type=int, default=None, metavar="N", help="--plain: stop after N alerts")
    p.add_argument("--groundlink-sysid", type=int, default=GROUNDLINK_SYSID,
                   help=f"system id of the ground link, for the systems table ({GROUNDLINK_SYSID})")
    p.add_argument("--sysid", type=int, default=GCS_SYSID, help=f"the console's own system id ({GCS_SYSID})")
    p.add_argument("--signing-key-file", default=None, metavar="FILE",
                   help="MAVLink 2 signing key (32 raw bytes or 64 hex, mode 0600): sign our frames and "
                        "refuse (and count) unsigned, wrongly signed or replayed ones")
    return p


def main(argv: list[str] | None = None, parsed: argparse.Namespace | None = None) -> int:
    args = parsed if parsed is not None else build_parser().parse_args(argv)
    if args.exit_after is not None and args.exit_after < 1:
        print(f"console: --exit-after={args.exit_after}: must be >= 1", file=sys.stderr)
        return 2
    state = ConsoleState(args.groundlink_sysid)

    def new_system(heard, sysid, compid):
        row = next(h for h in heard if (h.sysid, h.compid) == (sysid, compid))
        print(f"console: heard {sysid}/{compid} ({row.role})", file=sys.stderr, flush=True)

    try:
        signing = None
        if getattr(args, "signing_key_file", None):
            signing = SigningSettings.from_file(args.signing_key_file, field_name="--signing-key-file")
        listener = MavlinkListener(args.mavlink, state, sysid=args.sysid,
                                   on_new_system=new_system if args.plain else None, signing=signing)
    except (ValueError, OSError) as exc:
        print(f"console: {exc}", file=sys.stderr)
        return 2
    if args.plain:
        return run_plain(listener, args.all_statustext, args.exit_after)
    from groundlink.console_tui import ConsoleApp  # textual only for the TUI

    listener.start()
    try:
        ConsoleApp(state, listener.endpoint.name).run()
    finally:
        with contextlib.suppress(Exception):
            listener.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
