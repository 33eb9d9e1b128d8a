"""The wire schema of groundwatch: the messages every process exchanges over Zenoh (version 1).

- :class:`DetectionBatch` (binary, msg_type 1): one sensor scan, 28 + 56 n bytes.
- :class:`TrackBatch` (binary, msg_type 2): local or fused tracks, 28 + 256 n bytes.
- :class:`Alert` (strict JSON): one behaviour alert, low rate.

Binary messages are fixed little-endian layouts (numpy structured dtypes; header in
:mod:`payload.wire.header`), encoded and decoded vectorised over records. Every decoder validates
everything and raises :class:`WireError` (a ValueError) carrying a :class:`Reason` code and the
field; :class:`Refusals` counts them per reason. Random bytes never raise anything else.

Typical receiving loop::

    refusals = Refusals()
    msg = decode_or_count(sample_bytes, refusals, expect=TrackBatch)
    if msg is not None and source_matches(parse_key(key), msg, refusals): ...
"""

from __future__ import annotations

from payload.keys import ParsedKey
from payload.wire.alert import (
    LEVELS,
    MAX_ALERT_BYTES,
    MAX_TEXT_CHARS,
    Alert,
    decode_alert,
    encode_alert,
)
from payload.wire.detections import (
    DETECTION_HEADER_SIZE,
    DETECTION_RECORD_SIZE,
    MAX_DETECTIONS,
    DetectionBatch,
    decode_detection_batch,
    encode_detection_batch,
)
from payload.wire.errors import Reason, Refusals, WireError
from payload.wire.header import MAGIC, MSG_DETECTIONS, MSG_TRACKS, WIRE_VERSION, as_buffer, peek_type
from payload.wire.tracks import (
    MAX_TRACKS,
    PSD_TOLERANCE,
    STATE_NAMES,
    TRACK_HEADER_SIZE,
    TRACK_RECORD_SIZE,
    TrackBatch,
    decode_track_batch,
    encode_track_batch,
    uav_bit,
)

Message = DetectionBatch | TrackBatch | Alert

__all__ = [
    "Alert",
    "DetectionBatch",
    "TrackBatch",
    "Message",
    "WireError",
    "Reason",
    "Refusals",
    "encode",
    "decode",
    "decode_or_count",
    "check_source",
    "source_matches",
    "encode_detection_batch",
    "decode_detection_batch",
    "encode_track_batch",
    "decode_track_batch",
    "encode_alert",
    "decode_alert",
    "uav_bit",
    "MAGIC",
    "WIRE_VERSION",
    "MSG_DETECTIONS",
    "MSG_TRACKS",
    "DETECTION_HEADER_SIZE",
    "DETECTION_RECORD_SIZE",
    "TRACK_HEADER_SIZE",
    "TRACK_RECORD_SIZE",
    "MAX_DETECTIONS",
    "MAX_TRACKS",
    "MAX_ALERT_BYTES",
    "MAX_TEXT_CHARS",
    "LEVELS",
    "PSD_TOLERANCE",
    "STATE_NAMES",
]


def encode(msg: Message) -> bytes:
    """Bytes of any message (dispatch on its class)."""
    if isinstance(msg, DetectionBatch):
        return encode_detection_batch(msg)
    if isinstance(msg, TrackBatch):
        return encode_track_batch(msg)
    if isinstance(msg, Alert):
        return encode_alert(msg)
    raise WireError(Reason.BAD_TYPE, "message", f"{type(msg).__name__} is not a wire message")


def decode(data: bytes | bytearray | memoryview, expect: type | None = None) -> Message:
    """Decode any message; with ``expect`` (DetectionBatch, TrackBatch or Alert) refuse other types.

    A payload starting with ``{`` is an alert; anything else must carry the binary magic.
    """
    buf = as_buffer(data)
    if len(buf) and buf[0] == ord("{"):
        kind: type = Alert
    else:
        msg_type = peek_type(buf)
        if msg_type == MSG_DETECTIONS:
            kind = DetectionBatch
        elif msg_type == MSG_TRACKS:
            kind = TrackBatch
        else:
            raise WireError(Reason.BAD_TYPE, "header.msg_type", f"{msg_type} is not a known message type")
    if expect is not None and kind is not expect:
        raise WireError(Reason.BAD_TYPE, "message", f"a {kind.__name__}, expected a {expect.__name__}")
    if kind is Alert:
        return decode_alert(buf)
    if kind is DetectionBatch:
        return decode_detection_batch(buf)
    return decode_track_batch(buf)


def decode_or_count(
    data: bytes | bytearray | memoryview, refusals: Refusals, expect: type | None = None
) -> Message | None:
    """:func:`decode`, returning None and counting the reason in ``refusals`` on refusal."""
    try:
        return decode(data, expect)
    except WireError as err:
        refusals.note(err)
        return None


def check_source(key: ParsedKey, msg: Message) -> None:
    """Refuse (``key_mismatch``) a message that does not belong on ``key``: a detection batch only on
    its own UAV's detections key, a track batch only on its own UAV's tracks key of its kind, an
    alert only on the alerts key. (Transport access control, issue 7, decides who may publish where.)
    """
    if isinstance(msg, DetectionBatch):
        ok = key.kind == "detections" and key.uav_id == msg.uav_id
    elif isinstance(msg, TrackBatch):
        ok = key.kind == "tracks" and key.uav_id == msg.uav_id and key.track_kind == msg.kind
    elif isinstance(msg, Alert):
        ok = key.kind == "alerts"
    else:
        raise WireError(Reason.BAD_TYPE, "message", f"{type(msg).__name__} is not a wire message")
    if not ok:
        raise WireError(
            Reason.KEY_MISMATCH,
            "message",
            f"{type(msg).__name__} (uav_id={getattr(msg, 'uav_id', None)}) does not belong on {key}",
        )


def source_matches(key: ParsedKey, msg: Message, refusals: Refusals) -> bool:
    """:func:`check_source` as a predicate that counts ``key_mismatch`` in ``refusals``."""
    try:
        check_source(key, msg)
    except WireError as err:
        refusals.note(err)
        return False
    return True
