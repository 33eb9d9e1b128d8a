"""Alert: one behaviour alert of the ground link, encoded as a strict UTF-8 JSON object.

JSON rather than the binary layout because alerts are few (a handful a minute), read by people
and by other tools (logs, the record, ``classify --alerts`` writes the same fields one object a
line), and carry free text; a self-describing object costs nothing at that rate. Strict all the
same: exactly these members, no others, no duplicates, no NaN/Infinity, at most 4096 bytes::

    {"type": "alert", "v": 1, "seq": 7, "track_id": 42, "t_s": 123.5, "behaviour": "weaving",
     "level": "worrying", "lat_deg": 51.35, "lon_deg": -1.99, "text": "track 42 weaving"}

``seq`` is the ground link's alert sequence number (an int >= 0, < 2**63) so a receiver sees gaps
and repeats; ``track_id`` is the fused track id (uint64).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Literal

from payload.wire.errors import Reason, WireError
from payload.wire.header import MAX_T_S

ALERT_TYPE = "alert"
ALERT_VERSION = 1
MAX_ALERT_BYTES = 4096
MAX_TEXT_CHARS = 500
LEVELS = ("suspicious", "worrying")
MAX_ALERT_SEQ = 2**63 - 1
_BEHAVIOUR_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")
_CONTROL_RE = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")
_FIELDS = ("type", "v", "seq", "track_id", "t_s", "behaviour", "level", "lat_deg", "lon_deg", "text")

AlertLevel = Literal["suspicious", "worrying"]


def _int(name: str, value: object, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise WireError(Reason.BAD_FIELD, f"alert.{name}", f"{value!r} is not an integer")
    if not 0 <= value <= hi:
        raise WireError(Reason.OUT_OF_RANGE, f"alert.{name}", f"{value} outside [0, {hi}]")
    return value


def _real(name: str, value: object, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise WireError(Reason.BAD_FIELD, f"alert.{name}", f"{value!r} is not a number")
    x = float(value)
    if not math.isfinite(x):
        raise WireError(Reason.NOT_FINITE, f"alert.{name}", f"{x!r} is not finite")
    if not lo <= x <= hi:
        raise WireError(Reason.OUT_OF_RANGE, f"alert.{name}", f"{x!r} outside [{lo}, {hi}]")
    return x


@dataclass(frozen=True, slots=True)
class Alert:
    """One alert about fused track ``track_id`` at time ``t_s`` (s) at (``lat_deg``, ``lon_deg``).

    ``behaviour``: 1-64 chars of ``[A-Za-z0-9_.-]`` (the behaviour rule's name); ``level``:
    ``"suspicious"`` or ``"worrying"``; ``text``: 1-500 characters for the operator, no control
    characters (they would reach consoles and STATUSTEXT); ``seq`` >= 0.
    Construction validates and raises :class:`~payload.wire.errors.WireError` naming the field.
    """

    track_id: int
    t_s: float
    behaviour: str
    level: AlertLevel
    lat_deg: float
    lon_deg: float
    text: str
    seq: int = 0

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "track_id", _int("track_id", self.track_id, 2**64 - 1))
        s(self, "seq", _int("seq", self.seq, MAX_ALERT_SEQ))
        s(self, "t_s", _real("t_s", self.t_s, 0.0, MAX_T_S))
        s(self, "lat_deg", _real("lat_deg", self.lat_deg, -90.0, 90.0))
        s(self, "lon_deg", _real("lon_deg", self.lon_deg, -180.0, 180.0))
        if not isinstance(self.behaviour, str) or not _BEHAVIOUR_RE.fullmatch(self.behaviour):
            raise WireError(
                Reason.BAD_TEXT, "alert.behaviour", f"{self.behaviour!r}: need 1-64 of [A-Za-z0-9_.-]"
            )
        if self.level not in LEVELS:
            raise WireError(Reason.BAD_FIELD, "alert.level", f"{self.level!r} is not one of {LEVELS}")
        if not isinstance(self.text, str) or not 1 <= len(self.text) <= MAX_TEXT_CHARS:
            shown = self.text if not isinstance(self.text, str) else f"{len(self.text)} characters"
            raise WireError(Reason.BAD_TEXT, "alert.text", f"{shown!r}: need 1-{MAX_TEXT_CHARS} characters")
        bad = _CONTROL_RE.search(self.text)
        if bad is not None:
            raise WireError(
                Reason.BAD_TEXT, "alert.text", f"control character {bad.group()!r} at {bad.start()}"
            )

    def to_dict(self) -> dict[str, object]:
        """The JSON object's members (``type`` and ``v`` included)."""
        return {
            "type": ALERT_TYPE,
            "v": ALERT_VERSION,
            "seq": self.seq,
            "track_id": self.track_id,
            "t_s": self.t_s,
            "behaviour": self.behaviour,
            "level": self.level,
            "lat_deg": self.lat_deg,
            "lon_deg": self.lon_deg,
            "text": self.text,
        }


def encode_alert(alert: Alert) -> bytes:
    """Compact UTF-8 JSON of ``alert`` (module doc)."""
    if not isinstance(alert, Alert):
        raise WireError(Reason.BAD_TYPE, "alert", f"{type(alert).__name__} is not an Alert")
    data = json.dumps(alert.to_dict(), ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode()
    if len(data) > MAX_ALERT_BYTES:
        raise WireError(Reason.TOO_LARGE, "alert", f"{len(data)} bytes > {MAX_ALERT_BYTES}")
    return data


def _refuse_constant(name: str) -> float:
    raise WireError(Reason.NOT_FINITE, "alert", f"JSON constant {name} is not allowed")


def _no_duplicates(pairs: list[tuple[str, object]]) -> dict[str, object]:
    out: dict[str, object] = {}
    for k, v in pairs:
        if k in out:
            raise WireError(Reason.BAD_JSON, f"alert.{k}", "member given twice")
        out[k] = v
    return out


def decode_alert(data: bytes | bytearray | memoryview) -> Alert:
    """Parse and validate an alert; raise WireError with the reason otherwise."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(Reason.NOT_BYTES, "payload", f"{type(data).__name__} is not bytes-like")
    if len(data) > MAX_ALERT_BYTES:
        raise WireError(Reason.TOO_LARGE, "alert", f"{len(data)} bytes > {MAX_ALERT_BYTES}")
    try:
        text = bytes(data).decode("utf-8")
        obj = json.loads(text, parse_constant=_refuse_constant, object_pairs_hook=_no_duplicates)
    except WireError:
        raise
    except (ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise WireError(
            Reason.BAD_JSON, "alert", f"not UTF-8 JSON ({type(exc).__name__}: {exc})"[:200]
        ) from None
    if not isinstance(obj, dict):
        raise WireError(Reason.BAD_JSON, "alert", f"a JSON {type(obj).__name__}, not an object")
    if obj.get("type") != ALERT_TYPE:
        raise WireError(Reason.BAD_TYPE, "alert.type", f"{obj.get('type')!r} is not {ALERT_TYPE!r}")
    if obj.get("v") != ALERT_VERSION or isinstance(obj.get("v"), bool):
        raise WireError(
            Reason.BAD_VERSION, "alert.v", f"{obj.get('v')!r}, this decoder speaks {ALERT_VERSION}"
        )
    missing = [f for f in _FIELDS if f not in obj]
    if missing:
        raise WireError(Reason.BAD_FIELD, f"alert.{missing[0]}", "missing")
    extra = sorted(set(obj) - set(_FIELDS))
    if extra:
        raise WireError(Reason.BAD_FIELD, f"alert.{extra[0][:40]}", "unknown member")
    return Alert(
        track_id=obj["track_id"],
        t_s=obj["t_s"],
        behaviour=obj["behaviour"],
        level=obj["level"],
        lat_deg=obj["lat_deg"],
        lon_deg=obj["lon_deg"],
        text=obj["text"],
        seq=obj["seq"],
    )
