"""STATUSTEXT messages received by the emulated autopilot: reassembled, kept, logged, written as JSONL.

MAVLink 2 STATUSTEXT carries at most 50 characters; a longer text is sent as chunks with one
non-zero ``id`` and ``chunk_seq`` 0, 1, ...; a chunk holding a NUL (shorter than 50 characters
once decoded) is the last one. ``id`` 0 is a complete single message. Chunks are collected per
(sender system, sender component, id), as QGroundControl does; a sequence not terminated within
``timeout_s`` of wall time (1 s, QGC's time-out) is emitted with what arrived and
``complete=False``. A real ArduPilot writes received STATUSTEXT to its dataflash log
(AUTOPILOTS.md); here the log is this object, the ``sitl.statustext`` logger and an optional
JSONL file, one object a line.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

CHUNK_LEN = 50
SEVERITY_NAMES = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")
_LOG = logging.getLogger("sitl.statustext")


@dataclass(frozen=True)
class ReceivedStatusText:
    """One (reassembled) STATUSTEXT: sim time ``t_s`` of its last chunk, wall time, sender ids,
    severity (0 EMERGENCY .. 7 DEBUG), text, ``id`` (0 = unchunked), number of chunks, and whether
    every chunk up to a terminating one arrived."""

    t_s: float
    wall_time_s: float
    src_system: int
    src_component: int
    severity: int
    text: str
    id: int
    chunks: int
    complete: bool

    @property
    def severity_name(self) -> str:
        return (
            SEVERITY_NAMES[self.severity] if 0 <= self.severity < len(SEVERITY_NAMES) else str(self.severity)
        )


@dataclass
class _Pending:
    severity: int
    first_wall_s: float
    parts: dict[int, str] = field(default_factory=dict)
    last_seq: int | None = None


class StatusTextLog:
    """Collects STATUSTEXT chunks into :class:`ReceivedStatusText` records (thread-safe).

    ``jsonl_path``: append each record as one JSON line; ``vehicle_sysid`` tags log lines and records.
    """

    def __init__(
        self,
        jsonl_path: str | Path | None = None,
        timeout_s: float = 1.0,
        vehicle_sysid: int | None = None,
        wall: Callable[[], float] = time.time,
    ):
        if not timeout_s > 0.0:
            raise ValueError(f"timeout_s={timeout_s!r}: must be > 0 seconds")
        self.jsonl_path = Path(jsonl_path) if jsonl_path is not None else None
        self.timeout_s = float(timeout_s)
        self.vehicle_sysid = vehicle_sysid
        self._wall = wall
        self._cond = threading.Condition()
        self._records: list[ReceivedStatusText] = []
        self._pending: dict[tuple[int, int, int], _Pending] = {}
        self.chunks_received = 0
        if self.jsonl_path is not None:
            self.jsonl_path.parent.mkdir(parents=True, exist_ok=True)

    # --- input ---------------------------------------------------------------------------------
    def add_chunk(
        self,
        t_s: float,
        src_system: int,
        src_component: int,
        severity: int,
        text: str,
        id: int = 0,
        chunk_seq: int = 0,
    ) -> ReceivedStatusText | None:
        """Take one received STATUSTEXT; returns the record if this chunk completed a message."""
        wall = self._wall()
        with self._cond:
            self.chunks_received += 1
            if id == 0:
                rec = ReceivedStatusText(t_s, wall, src_system, src_component, severity, text, 0, 1, True)
                self._emit(rec)
                return rec
            key = (src_system, src_component, id)
            pend = self._pending.get(key)
            if pend is None:
                pend = self._pending[key] = _Pending(severity=severity, first_wall_s=wall)
            pend.parts[chunk_seq] = text
            if len(text) < CHUNK_LEN:
                pend.last_seq = chunk_seq if pend.last_seq is None else min(pend.last_seq, chunk_seq)
            if pend.last_seq is not None and all(s in pend.parts for s in range(pend.last_seq + 1)):
                del self._pending[key]
                rec = self._assemble(t_s, wall, key, pend, complete=True)
                self._emit(rec)
                return rec
            return None

    def flush(self, t_s: float, force: bool = False) -> list[ReceivedStatusText]:
        """Emit chunk sequences older than ``timeout_s`` (all of them with ``force``), incomplete."""
        wall = self._wall()
        out = []
        with self._cond:
            for key, pend in list(self._pending.items()):
                if force or wall - pend.first_wall_s >= self.timeout_s:
                    del self._pending[key]
                    rec = self._assemble(t_s, wall, key, pend, complete=False)
                    self._emit(rec)
                    out.append(rec)
        return out

    def _assemble(
        self, t_s: float, wall: float, key: tuple[int, int, int], pend: _Pending, complete: bool
    ) -> ReceivedStatusText:
        last = pend.last_seq if pend.last_seq is not None else max(pend.parts)
        text = "".join(pend.parts[s] for s in sorted(pend.parts) if s <= last)
        return ReceivedStatusText(
            t_s,
            wall,
            key[0],
            key[1],
            pend.severity,
            text,
            key[2],
            len([s for s in pend.parts if s <= last]),
            complete,
        )

    def _emit(self, rec: ReceivedStatusText) -> None:
        """Store, log and write one record (caller holds the lock)."""
        self._records.append(rec)
        _LOG.info(
            "vehicle %s got STATUSTEXT from %d/%d [%s]%s %s",
            self.vehicle_sysid,
            rec.src_system,
            rec.src_component,
            rec.severity_name,
            "" if rec.complete else " (incomplete)",
            rec.text,
        )
        if self.jsonl_path is not None:
            row = asdict(rec) | {"severity_name": rec.severity_name, "vehicle_sysid": self.vehicle_sysid}
            with self.jsonl_path.open("a", encoding="utf-8") as fh:
                fh.write(json.dumps(row) + "\n")
        self._cond.notify_all()

    # --- output --------------------------------------------------------------------------------
    def records(self) -> list[ReceivedStatusText]:
        """Every record so far, oldest first (a copy)."""
        with self._cond:
            return list(self._records)

    def wait_for(
        self, predicate: Callable[[ReceivedStatusText], bool], timeout_s: float, start: int = 0
    ) -> ReceivedStatusText | None:
        """Block until a record from index ``start`` on satisfies ``predicate`` (wall ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for rec in self._records[start:]:
                    if predicate(rec):
                        return rec
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return None
                self._cond.wait(remaining)
