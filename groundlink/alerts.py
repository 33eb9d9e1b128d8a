"""Alerts of the ground link: text a person can act on, severity, STATUSTEXT chunking, repeat suppression.

Pure: no I/O, no clock (time is the message clock ``t_s`` of the raised behaviour, or a ``now_s`` the
caller passes), no MAVLink library (the numbers below are MAVLink's, from common.xml).

**Text.** One line, ASCII, for the operator::

    GW WORRYING trk 1.3.42 weaving 51.35012,-1.99871

``GW`` (groundwatch) then the level in capitals, the track's label (:func:`track_label`), the behaviour
rule's name and the vehicle's position as latitude,longitude in degrees with 5 decimals (~1.1 m).
:func:`parse_alert_text` reads it back (the console does).

**Severity** (MAV_SEVERITY, common.xml): ``suspicious`` -> WARNING (4), ``worrying`` -> CRITICAL (2).
QGroundControl shows WARNING in orange and pops up ERROR (3) or worse (AUTOPILOTS.md): a worrying
vehicle interrupts the commander, a suspicious one is noted. ALERT (1) and EMERGENCY (0) are left to
the aircraft's own failures.

**Chunking** (MAVLink 2 STATUSTEXT, common.xml): ``text`` is char[50]. A text of at most 50 characters
is one message with ``id`` 0. A longer one is sent as chunks of 50 characters with one shared non-zero
``id`` and ``chunk_seq`` 0, 1, ...; the last chunk is shorter than 50 characters (NUL-padded on the
wire) and so marks the end; a text whose length is a multiple of 50 gets an extra empty chunk as its
terminator. Receivers reassemble per (system, component, id) with a time-out (QGroundControl: 1 s),
as :class:`StatusTextAssembler` does.

**Repeat suppression** (:class:`RepeatFilter`): the same behaviour on the same track is not sent again
while ``|t_s - t_last_sent| < interval_s`` on the message clock; a higher level than the one last sent
(suspicious -> worrying) is sent at once. A clock that went back by more than the interval (a replay,
a restarted simulation) counts as the interval having passed.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field

from payload.tracking.ids import format_track_id
from payload.wire.alert import LEVELS, MAX_TEXT_CHARS, Alert

__all__ = [
    "CHUNK_LEN",
    "LEVEL_RANK",
    "MAX_CHUNKS",
    "SEVERITY_BY_LEVEL",
    "SEVERITY_CRITICAL",
    "SEVERITY_NAMES",
    "SEVERITY_WARNING",
    "AckText",
    "AlertText",
    "AssembledText",
    "RaisedBehaviour",
    "RepeatFilter",
    "SendResult",
    "StatusTextAssembler",
    "StatusTextChunk",
    "StatusTextIds",
    "ack_text",
    "alert_statustext_id",
    "alert_text",
    "chunk_statustext",
    "make_alert",
    "parse_ack_text",
    "parse_alert_text",
    "severity_name",
    "severity_of",
    "track_label",
]

# MAV_SEVERITY (common.xml)
SEVERITY_NAMES = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")
SEVERITY_CRITICAL = 2
SEVERITY_WARNING = 4
SEVERITY_BY_LEVEL = {"suspicious": SEVERITY_WARNING, "worrying": SEVERITY_CRITICAL}
LEVEL_RANK = {"suspicious": 1, "worrying": 2}

CHUNK_LEN = 50  # STATUSTEXT.text is char[50]
MAX_CHUNKS = MAX_TEXT_CHARS // CHUNK_LEN + 1  # the longest Alert.text, plus a terminating empty chunk
MAX_STATUSTEXT_ID = 2**16 - 1  # STATUSTEXT.id is uint16; 0 means "not chunked"
MAX_TRACK_ID = 2**64 - 1
_BEHAVIOUR_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")
_PRINTABLE_ASCII_RE = re.compile(r"[\x20-\x7e]*")
_ALERT_TEXT_RE = re.compile(
    r"GW (?P<level>SUSPICIOUS|WORRYING) trk (?P<track>[0-9.]+) (?P<behaviour>[A-Za-z0-9_.-]{1,64}) "
    r"(?P<lat>-?[0-9]{1,2}\.[0-9]+),(?P<lon>-?[0-9]{1,3}\.[0-9]+)"
)


def severity_of(level: str) -> int:
    """MAV_SEVERITY of an alert ``level``: suspicious -> WARNING (4), worrying -> CRITICAL (2)."""
    try:
        return SEVERITY_BY_LEVEL[level]
    except (KeyError, TypeError):
        raise ValueError(f"level={level!r}: must be one of {LEVELS}") from None


def severity_name(severity: int) -> str:
    """'CRITICAL' for 2, ... (MAV_SEVERITY names); the number as text when outside 0..7."""
    return SEVERITY_NAMES[severity] if 0 <= severity < len(SEVERITY_NAMES) else str(severity)


def track_label(track_id: int) -> str:
    """A short label for a fused track id, for people: ``uav.boot.seq`` for the swarm's ids
    (payload.tracking.ids layout: uav 8 bits, boot 24 bits, seq 32 bits), the decimal id when it is
    below 2**32 (ids of files and tests that do not use the layout)."""
    if isinstance(track_id, bool) or not isinstance(track_id, int) or not 0 <= track_id <= MAX_TRACK_ID:
        raise ValueError(f"track_id={track_id!r}: must be an integer in 0..2**64-1")
    if track_id < 2**32:
        return str(track_id)
    return format_track_id(track_id)


@dataclass(frozen=True)
class RaisedBehaviour:
    """A behaviour recognised on a fused track (what behaviour recognition hands to the alerting).

    ``track_id`` fused track id (uint64); ``t_s`` message-clock time (s) of the sample that raised it;
    ``behaviour`` the rule's name (1-64 of ``[A-Za-z0-9_.-]``); ``level`` ``suspicious`` | ``worrying``;
    ``x_m``, ``y_m`` the vehicle's ENU position (m) at ``t_s`` and ``lat_deg``, ``lon_deg`` the same
    point in WGS-84; ``evidence`` what made the rule fire (counts, distances, feature values: str keys,
    JSON-serialisable values), kept in the record. Construction validates, ValueError naming the field.
    """

    track_id: int
    t_s: float
    behaviour: str
    level: str
    x_m: float
    y_m: float
    lat_deg: float
    lon_deg: float
    evidence: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        tid = self.track_id
        if isinstance(tid, bool) or not isinstance(tid, int) or not 0 <= tid <= MAX_TRACK_ID:
            raise ValueError(f"track_id={tid!r}: must be an integer in 0..2**64-1")
        for name, lo, hi in (("t_s", 0.0, math.inf), ("x_m", -math.inf, math.inf),
                             ("y_m", -math.inf, math.inf), ("lat_deg", -90.0, 90.0),
                             ("lon_deg", -180.0, 180.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name}={v!r}: must be a finite number")
            if not lo <= v <= hi:
                raise ValueError(f"{name}={v!r}: outside [{lo}, {hi}]")
            object.__setattr__(self, name, float(v))
        if not isinstance(self.behaviour, str) or not _BEHAVIOUR_RE.fullmatch(self.behaviour):
            raise ValueError(f"behaviour={self.behaviour!r}: need 1-64 characters of [A-Za-z0-9_.-]")
        if self.level not in LEVELS:
            raise ValueError(f"level={self.level!r}: must be one of {LEVELS}")
        if not isinstance(self.evidence, Mapping) or not all(isinstance(k, str) for k in self.evidence):
            raise ValueError(f"evidence={self.evidence!r}: must be a mapping with str keys")


def alert_text(raised: RaisedBehaviour) -> str:
    """The operator's line for ``raised`` e.g. ``GW WORRYING trk 1.3.42 weaving 51.35012,-1.99871``."""
    return (
        f"GW {raised.level.upper()} trk {track_label(raised.track_id)} {raised.behaviour} "
        f"{raised.lat_deg:.5f},{raised.lon_deg:.5f}"
    )


def make_alert(raised: RaisedBehaviour, seq: int = 0) -> Alert:
    """The structured :class:`~payload.wire.alert.Alert` of ``raised`` with sequence number ``seq``."""
    return Alert(
        track_id=raised.track_id,
        t_s=raised.t_s,
        behaviour=raised.behaviour,
        level=raised.level,  # type: ignore[arg-type]
        lat_deg=raised.lat_deg,
        lon_deg=raised.lon_deg,
        text=alert_text(raised),
        seq=seq,
    )


@dataclass(frozen=True)
class AlertText:
    """What :func:`parse_alert_text` reads back from an alert's text."""

    level: str
    severity: int
    track: str
    behaviour: str
    lat_deg: float
    lon_deg: float


def parse_alert_text(text: str) -> AlertText | None:
    """The fields of a ground-link alert text (module doc), or None for any other text."""
    # " ".join(split()): a text sent in word chunks comes back with the padding of its first chunks
    m = _ALERT_TEXT_RE.fullmatch(" ".join(text.split())) if isinstance(text, str) else None
    if m is None:
        return None
    level = m["level"].lower()
    lat, lon = float(m["lat"]), float(m["lon"])
    if abs(lat) > 90.0 or abs(lon) > 180.0:
        return None
    return AlertText(level, SEVERITY_BY_LEVEL[level], m["track"], m["behaviour"], lat, lon)


_ACK_TEXT_RE = re.compile(
    r"GW ACK trk (?P<track>[0-9.]+) (?P<behaviour>[A-Za-z0-9_.-]{1,64}) #(?P<seq>[0-9]{1,19}) "
    r"by (?P<who>[A-Za-z0-9_.@-]{1,64})"
)


def ack_text(seq: int, track_id: int, behaviour: str, who: str) -> str:
    """The line the ground link sends when an operator acknowledged alert ``seq`` (the operator view,
    groundlink.web), e.g. ``GW ACK trk 1.3.42 weaving #7 by cmdr``: every console sees who did."""
    return f"GW ACK trk {track_label(track_id)} {behaviour} #{int(seq)} by {who}"


@dataclass(frozen=True)
class AckText:
    """What :func:`parse_ack_text` reads back."""

    track: str
    behaviour: str
    seq: int
    who: str


def parse_ack_text(text: str) -> AckText | None:
    """The fields of an acknowledgement line (:func:`ack_text`), or None for any other text."""
    m = _ACK_TEXT_RE.fullmatch(text.strip()) if isinstance(text, str) else None
    return None if m is None else AckText(m["track"], m["behaviour"], int(m["seq"]), m["who"])


@dataclass(frozen=True)
class SendResult:
    """What one sender did with an alert: ``delivered`` link names, ``failed`` (link, reason) pairs."""

    delivered: tuple[str, ...] = ()
    failed: tuple[tuple[str, str], ...] = ()


# --- chunking ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StatusTextChunk:
    """One STATUSTEXT message: ``text`` (0-50 ASCII characters; the wire pads it with NULs)."""

    severity: int
    text: str
    id: int
    chunk_seq: int


def chunk_statustext(
    text: str, severity: int, msg_id: int, *, word_chunks: bool = False, always_id: bool = False
) -> list[StatusTextChunk]:
    """The STATUSTEXT messages carrying ``text`` (module doc, MAVLink 2 chunking).

    ``text``: 1 to 500 printable ASCII characters; ``severity`` 0..7; ``msg_id`` 1..65535, used only
    when the text needs more than one chunk (a single chunk has id 0) or with ``always_id`` (a single
    chunk with a non-zero id is a complete text to every receiver: the id then names the text, so a
    receiver that hears it over two links can tell one text from two). ``word_chunks``: every chunk
    but the last ends at a word and is padded with spaces to 50 characters, so that no word (a track
    label, a position) is cut between two chunks: a receiver that does not reassemble (ArduPilot's
    dataflash log, Mission Planner) shows whole facts in each, the first words in the first. A word
    longer than a chunk is cut. Returns (n,) chunks in order.
    """
    if not isinstance(text, str) or not 1 <= len(text) <= MAX_TEXT_CHARS:
        shown = f"{len(text)} characters" if isinstance(text, str) else repr(text)
        raise ValueError(f"text={shown}: need 1-{MAX_TEXT_CHARS} characters")
    if not _PRINTABLE_ASCII_RE.fullmatch(text):
        bad = next(c for c in text if not " " <= c <= "~")
        raise ValueError(f"text: character {bad!r} at {text.index(bad)} is not printable ASCII")
    if isinstance(severity, bool) or not isinstance(severity, int) or not 0 <= severity <= 7:
        raise ValueError(f"severity={severity!r}: must be a MAV_SEVERITY 0..7")
    if len(text) <= CHUNK_LEN and not always_id:
        return [StatusTextChunk(severity, text, 0, 0)]
    if isinstance(msg_id, bool) or not isinstance(msg_id, int) or not 1 <= msg_id <= MAX_STATUSTEXT_ID:
        raise ValueError(f"msg_id={msg_id!r}: a chunked STATUSTEXT needs an id in 1..{MAX_STATUSTEXT_ID}")
    if len(text) < CHUNK_LEN:
        return [StatusTextChunk(severity, text, msg_id, 0)]
    if word_chunks:
        parts = _word_parts(text)
    else:
        parts = [text[i : i + CHUNK_LEN] for i in range(0, len(text), CHUNK_LEN)]
    if len(parts[-1]) == CHUNK_LEN:
        parts.append("")  # a full last chunk would not say it is the last
    return [StatusTextChunk(severity, p, msg_id, seq) for seq, p in enumerate(parts)]


def _word_parts(text: str) -> list[str]:
    """``text`` cut at words into pieces of at most 50 characters, every one but the last padded to 50."""
    parts, rest = [], text
    while len(rest) > CHUNK_LEN:
        cut = rest.rfind(" ", 0, CHUNK_LEN + 1)
        if cut <= 0:  # one word longer than a chunk
            head, rest = rest[:CHUNK_LEN], rest[CHUNK_LEN:]
        else:
            head, rest = rest[:cut], rest[cut + 1 :]
        parts.append(head.ljust(CHUNK_LEN))
    parts.append(rest)
    return parts


def alert_statustext_id(alert_seq: int) -> int:
    """The STATUSTEXT id of the alert numbered ``alert_seq`` (>= 0): 1..65535, the same on every link."""
    if isinstance(alert_seq, bool) or not isinstance(alert_seq, int) or alert_seq < 0:
        raise ValueError(f"alert_seq={alert_seq!r}: must be an integer >= 0")
    return alert_seq % MAX_STATUSTEXT_ID + 1


class StatusTextIds:
    """Allocates STATUSTEXT ids for chunked texts: 1, 2, ..., 65535, 1, ... (never 0)."""

    def __init__(self, start: int = 1):
        if isinstance(start, bool) or not isinstance(start, int) or not 1 <= start <= MAX_STATUSTEXT_ID:
            raise ValueError(f"start={start!r}: must be in 1..{MAX_STATUSTEXT_ID}")
        self._next = start

    def next(self) -> int:
        out = self._next
        self._next = 1 if out == MAX_STATUSTEXT_ID else out + 1
        return out


@dataclass(frozen=True)
class AssembledText:
    """A reassembled STATUSTEXT from (``src_system``, ``src_component``); ``id`` 0 when unchunked;
    ``chunks`` received; ``complete`` False when emitted by the time-out with chunks missing
    (missing chunks show as ``...``)."""

    src_system: int
    src_component: int
    severity: int
    text: str
    id: int
    chunks: int
    complete: bool


@dataclass
class _Pending:
    severity: int
    first_s: float
    parts: dict[int, str] = field(default_factory=dict)
    last_seq: int | None = None


class StatusTextAssembler:
    """Reassembles chunked STATUSTEXT per (system, component, id), like QGroundControl (1 s time-out).

    Feed every received STATUSTEXT to :meth:`add` with the receiver's clock ``now_s`` (wall or
    monotonic seconds: the time-out is about the link, not the message clock) and call
    :meth:`expire` now and then; both return the texts they completed. A chunk heard again (the same
    sender, id, sequence number and text, within the time-out: one text over two paths, as ArduPilot
    routes it) is taken once.
    """

    def __init__(self, timeout_s: float = 1.0):
        if not (isinstance(timeout_s, int | float) and timeout_s > 0 and math.isfinite(timeout_s)):
            raise ValueError(f"timeout_s={timeout_s!r}: must be a finite time > 0 s")
        self.timeout_s = float(timeout_s)
        self._pending: dict[tuple[int, int, int], _Pending] = {}
        # texts completed in the last time-out: a copy of one of their chunks is not a new text
        self._done: dict[tuple[int, int, int], tuple[float, dict[int, str]]] = {}

    def add(
        self, src_system: int, src_component: int, severity: int, text: str, id: int, chunk_seq: int,
        now_s: float,
    ) -> list[AssembledText]:
        """Take one STATUSTEXT (``text`` with its NUL padding already stripped)."""
        out = self.expire(now_s)
        text = text.split("\x00", 1)[0]
        if id == 0:
            out.append(AssembledText(src_system, src_component, severity, text, 0, 1, True))
            return out
        key = (src_system, src_component, id)
        pend = self._pending.get(key)
        if pend is not None and pend.parts.get(chunk_seq) == text:
            return out  # the same chunk again (one text heard over two paths): nothing new
        done = self._done.get(key)
        late = done is not None and now_s - done[0] < self.timeout_s and done[1].get(chunk_seq) == text
        if pend is None and late:
            return out  # a late copy of a chunk of the text just completed
        if pend is not None and chunk_seq in pend.parts:  # a new text reusing the id: flush the old
            out.append(self._assemble(key, self._pending.pop(key), complete=False))
            pend = None
        if pend is None:
            pend = self._pending[key] = _Pending(severity=severity, first_s=now_s)
        pend.parts[chunk_seq] = text
        if len(text) < CHUNK_LEN:
            pend.last_seq = chunk_seq if pend.last_seq is None else min(pend.last_seq, chunk_seq)
        if pend.last_seq is not None and all(s in pend.parts for s in range(pend.last_seq + 1)):
            out.append(self._assemble(key, self._pending.pop(key), complete=True))
            self._done[key] = (now_s, pend.parts)
        return out

    def expire(self, now_s: float) -> list[AssembledText]:
        """Texts whose first chunk is ``timeout_s`` old or older, emitted incomplete."""
        out = []
        for key, (t_done, _) in list(self._done.items()):
            if now_s - t_done >= self.timeout_s:
                del self._done[key]
        for key, pend in list(self._pending.items()):
            if now_s - pend.first_s >= self.timeout_s:
                out.append(self._assemble(key, self._pending.pop(key), complete=False))
        return out

    def __len__(self) -> int:
        return len(self._pending)

    @staticmethod
    def _assemble(key: tuple[int, int, int], pend: _Pending, complete: bool) -> AssembledText:
        last = pend.last_seq if pend.last_seq is not None else max(pend.parts)
        seqs = [s for s in sorted(pend.parts) if s <= last]
        pieces, expect = [], 0
        for s in seqs:
            if s != expect:
                pieces.append("...")
            pieces.append(pend.parts[s])
            expect = s + 1
        return AssembledText(key[0], key[1], pend.severity, "".join(pieces), key[2], len(seqs), complete)


# --- repeat suppression --------------------------------------------------------------------------
class RepeatFilter:
    """Decides whether a raised behaviour is alerted (module doc); state per (track_id, behaviour).

    ``interval_s`` (message clock): the least time between two alerts of the same behaviour on the
    same track at the same or a lower level.
    """

    def __init__(self, interval_s: float = 60.0):
        if not (isinstance(interval_s, int | float) and math.isfinite(interval_s) and interval_s >= 0):
            raise ValueError(f"interval_s={interval_s!r}: must be a finite time >= 0 s")
        self.interval_s = float(interval_s)
        self._last: dict[tuple[int, str], tuple[float, int]] = {}  # -> (t_s sent, level rank)
        self.suppressed = 0

    def admit(self, track_id: int, behaviour: str, level: str, t_s: float) -> bool:
        """True (and remember it as sent) when this alert is to be sent; False when it repeats one."""
        rank = LEVEL_RANK.get(level)
        if rank is None:
            raise ValueError(f"level={level!r}: must be one of {LEVELS}")
        if not math.isfinite(t_s):
            raise ValueError(f"t_s={t_s!r}: must be finite")
        key = (track_id, behaviour)
        last = self._last.get(key)
        if last is not None and abs(t_s - last[0]) < self.interval_s and rank <= last[1]:
            self.suppressed += 1
            return False
        self._last[key] = (float(t_s), rank)
        return True

    def would_admit(self, track_id: int, behaviour: str, level: str, t_s: float) -> bool:
        """:meth:`admit` without remembering anything."""
        last = self._last.get((track_id, behaviour))
        rank = LEVEL_RANK.get(level, 0)
        return last is None or abs(t_s - last[0]) >= self.interval_s or rank > last[1]

    def seed(self, track_id: int, behaviour: str, level: str, t_s: float) -> None:
        """Remember an alert already sent (e.g. read back from the record after a restart)."""
        rank = LEVEL_RANK.get(level)
        if rank is None:
            raise ValueError(f"level={level!r}: must be one of {LEVELS}")
        key = (track_id, behaviour)
        last = self._last.get(key)
        if last is None or t_s >= last[0]:
            self._last[key] = (float(t_s), rank)

    def forget_track(self, track_id: int) -> None:
        """Drop the memory of a track that ended."""
        for key in [k for k in self._last if k[0] == track_id]:
            del self._last[key]

    def prune(self, t_s: float) -> int:
        """Forget entries older than ``interval_s`` before ``t_s`` (they no longer suppress anything
        except after a clock reset); returns how many were dropped."""
        old = [k for k, (t, _) in self._last.items() if t_s - t >= self.interval_s]
        for k in old:
            del self._last[k]
        return len(old)

    def __len__(self) -> int:
        return len(self._last)
