"""Security refusals told to the operator once: the first refusal of a kind from a source is reported,
the rest only counted.

Who refuses what (issue 7, README "Security"): a MAVLink link refuses frames unsigned, wrongly signed
or replayed (payload.adapters.mavlink_signing); a Zenoh receiver refuses a track or detection batch
whose body names a UAV other than its key's (:func:`identity_mismatch`, payload.adapters.zenoh_bus),
and the ground link refuses alerts published by anyone but itself (groundlink.adapters.zenoh_in).
Each refusal calls :meth:`SecurityReporter.report` with a kind (:data:`KINDS`), a source (the link
or the key's publisher) and a detail. The first call of a (kind, source) pair makes one
:class:`SecurityEvent`: one WARNING log line and one call of every sink (the payload's STATUSTEXT to
its autopilot, the ground link's STATUSTEXT to the GCS links and the UAVs, the record). Later calls
only count; a summary of the counts is logged at most once per ``summary_interval_s`` while they grow
(never one line per refused frame).

Refusals happen on several threads (MAVLink polling threads, the process loop): the reporter takes
one short lock, and calls its sinks outside it (a sink that raises is counted in ``sink_errors``).
A sink must not block, and must not take a lock its caller may hold (queue instead).

One reporter per process, as ``logging`` has one logger tree: :func:`process_reporter` is the one the
adapters use unless given their own (tests give their own). Its ``who`` (``uav2``, ``groundlink``:
the first words of the text) is set once by whoever knows the process's name (:meth:`adopt`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from payload import keys
from payload.wire.header import HEADER_DTYPE, MAGIC, MSG_DETECTIONS, MSG_TRACKS

__all__ = [
    "KINDS",
    "SEVERITY_ALERT",
    "SEVERITY_WARNING",
    "SecurityEvent",
    "SecurityReporter",
    "identity_mismatch",
    "process_reporter",
]

SEVERITY_ALERT = 1  # MAV_SEVERITY_ALERT: someone is attacking (forged, replayed, impersonating)
SEVERITY_WARNING = 4  # MAV_SEVERITY_WARNING: possibly a peer left unconfigured (unsigned)
TEXT_PREFIX = "GW SECURITY"

# kind -> (what was refused, preposition before the source, MAV_SEVERITY of the report)
KINDS: dict[str, tuple[str, str, int]] = {
    "mavlink_unsigned": ("unsigned MAVLink frames refused", "on", SEVERITY_WARNING),
    "mavlink_bad_signature": ("wrongly signed MAVLink frames refused", "on", SEVERITY_ALERT),
    "mavlink_replayed": ("replayed MAVLink frames refused", "on", SEVERITY_ALERT),
    "tracks_foreign_uav": ("tracks naming another UAV refused", "from", SEVERITY_ALERT),
    "detections_foreign_uav": ("detections naming another UAV refused", "from", SEVERITY_ALERT),
    "alert_foreign": ("alerts not from this ground link refused", "on", SEVERITY_ALERT),
}


@dataclass(frozen=True)
class SecurityEvent:
    """The first refusal of ``kind`` from ``source``: ``text`` for the operator (STATUSTEXT, at most a
    few 50-character chunks), its MAV_SEVERITY ``severity``, ``detail`` (for the log and the record),
    ``wall_s`` (Unix time)."""

    kind: str
    source: str
    detail: str
    text: str
    severity: int
    wall_s: float


Sink = Callable[[SecurityEvent], None]


class SecurityReporter:
    """Reports each (kind, source) once, counts every refusal (module doc).

    Args:
        who: the process's name in the texts (``uav2``, ``groundlink``); None until :meth:`adopt`.
        logger: where the WARNING and the summaries go (None until :meth:`adopt`: ``payload.security``).
        summary_interval_s: least wall time between two summary lines.
        clock: monotonic wall clock of the summaries (injectable); ``wall``: Unix time of events.
    """

    def __init__(
        self,
        who: str | None = None,
        *,
        logger: logging.Logger | None = None,
        summary_interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
    ):
        if not (isinstance(summary_interval_s, int | float) and summary_interval_s > 0):
            raise ValueError(f"summary_interval_s={summary_interval_s!r}: must be a time > 0 s")
        self.who = who
        self.log = logger
        self.summary_interval_s = float(summary_interval_s)
        self._clock = clock
        self._wall = wall
        self._lock = threading.Lock()
        self._counts: dict[tuple[str, str], int] = {}
        self._events: list[SecurityEvent] = []
        self._sinks: list[Sink] = []
        self._last_summary: float | None = None
        self._summarised = 0  # total count at the last summary
        self.sink_errors = 0

    def adopt(self, who: str, logger: logging.Logger | None = None) -> None:
        """Name the process (and its logger) unless already named."""
        with self._lock:
            if self.who is None:
                self.who = who
            if self.log is None and logger is not None:
                self.log = logger

    def add_sink(self, sink: Sink) -> Callable[[], None]:
        """Call ``sink(event)`` for every later first report; returns the function that removes it."""
        if not callable(sink):
            raise ValueError(f"sink={sink!r}: must be callable with a SecurityEvent")
        with self._lock:
            self._sinks.append(sink)

        def remove() -> None:
            with self._lock:
                if sink in self._sinks:
                    self._sinks.remove(sink)

        return remove

    def text_of(self, kind: str, source: str) -> str:
        """``GW SECURITY uav2: replayed MAVLink frames refused on autopilot link``."""
        what, prep, _ = KINDS[kind]
        who = f" {self.who}" if self.who else ""
        return f"{TEXT_PREFIX}{who}: {what} {prep} {source}"

    def report(self, kind: str, source: str, detail: str = "") -> bool:
        """Count one refusal; True (and the event told: log, sinks) if it is the first of (kind, source).

        Raises:
            ValueError: ``kind`` not one of :data:`KINDS`, or ``source`` not a non-empty str.
        """
        if kind not in KINDS:
            raise ValueError(f"kind={kind!r}: not one of {sorted(KINDS)}")
        if not isinstance(source, str) or not source:
            raise ValueError(f"source={source!r}: must be a non-empty string (a link or a key's publisher)")
        summary = None
        with self._lock:
            n = self._counts.get((kind, source), 0) + 1
            self._counts[(kind, source)] = n
            event = None
            if n == 1:
                event = SecurityEvent(kind, source, str(detail), self.text_of(kind, source), KINDS[kind][2],
                                      self._wall())
                self._events.append(event)
                sinks = list(self._sinks)
            else:
                now = self._clock()
                total = sum(self._counts.values())
                due = self._last_summary is None or now - self._last_summary >= self.summary_interval_s
                if due and total > self._summarised:
                    self._last_summary, self._summarised = now, total
                    summary = self._summary_locked()
            log = self.log if self.log is not None else logging.getLogger("payload.security")
        if summary is not None:
            log.info("security: refusals so far (each told once): %s", summary)
        if event is None:
            return False
        log.warning("%s (%s); later ones are only counted", event.text, event.detail or "no detail")
        for sink in sinks:
            try:
                sink(event)
            except Exception as exc:  # noqa: BLE001 -- a sink must never stop the refusal
                with self._lock:
                    self.sink_errors += 1
                log.warning("security report not delivered by %r: %s", sink, exc)
        return True

    def _summary_locked(self) -> str:
        items = sorted(self._counts.items())
        return " ".join(f"{k}@{s}={n}" for (k, s), n in items) if items else "0"

    def summary(self) -> str:
        """``mavlink_replayed@autopilot link=57 tracks_foreign_uav@uav2=3`` (sorted), or ``0``."""
        with self._lock:
            return self._summary_locked()

    def totals(self) -> str:
        """Refusals per kind for a status line, without spaces: ``mavlink_replayed=57,tracks_foreign_uav=3``
        (sorted), or ``0``."""
        with self._lock:
            per: dict[str, int] = {}
            for (kind, _), n in self._counts.items():
                per[kind] = per.get(kind, 0) + n
        return ",".join(f"{k}={n}" for k, n in sorted(per.items())) if per else "0"

    def counts(self) -> dict[tuple[str, str], int]:
        """(kind, source) -> refusals counted."""
        with self._lock:
            return dict(self._counts)

    def events(self) -> list[SecurityEvent]:
        """The events reported, in order (one per (kind, source))."""
        with self._lock:
            return list(self._events)


_PROCESS: SecurityReporter | None = None
_PROCESS_LOCK = threading.Lock()


def process_reporter() -> SecurityReporter:
    """This process's reporter (module doc), made on first use."""
    global _PROCESS
    with _PROCESS_LOCK:
        if _PROCESS is None:
            _PROCESS = SecurityReporter()
        return _PROCESS


_UAV_ID_OFFSET = HEADER_DTYPE.fields["uav_id"][1]  # where the header names its UAV (u16)
_MSG_TYPE_OFFSET = HEADER_DTYPE.fields["msg_type"][1]


def identity_mismatch(key: str, payload: bytes) -> tuple[str, str, str] | None:
    """``(kind, source, detail)`` when ``payload`` received on ``key`` is a track or detection batch
    naming a UAV other than the key's (the check of payload.wire.check_source, on the header alone);
    None for anything else (other keys, bodies too short or not groundwatch messages: the decoder
    refuses those with their own reason). ``source`` is the key's UAV (``uav2``): under access control
    (payload.adapters.zenoh_acl) the only process that may publish there."""
    parts = key.split("/") if isinstance(key, str) else ()
    if len(parts) < 5 or parts[2] != "uav" or parts[4] not in ("tracks", "detections"):
        return None
    if len(payload) < _UAV_ID_OFFSET + 2 or bytes(payload[:4]) != MAGIC:
        return None
    try:
        parsed = keys.parse_key(key)
    except keys.KeySpaceError:
        return None
    msg_type = payload[_MSG_TYPE_OFFSET]
    named = int.from_bytes(payload[_UAV_ID_OFFSET:_UAV_ID_OFFSET + 2], "little")
    expect = MSG_TRACKS if parsed.kind == "tracks" else MSG_DETECTIONS
    if msg_type != expect or named == parsed.uav_id:
        return None
    what = "tracks" if parsed.kind == "tracks" else "detections"
    return (f"{what}_foreign_uav", f"uav{parsed.uav_id}",
            f"{key} carries {what} naming uav {named}")
