"""The fixed little-endian header every binary groundwatch message starts with, and its checks.

Layout (numpy structured dtypes, packed, little-endian), 28 bytes::

    offset size  field      meaning
    0      4     magic      b"GWAT"
    4      2     version    u16, WIRE_VERSION (1)
    6      1     msg_type   u8, MSG_DETECTIONS (1) or MSG_TRACKS (2)
    7      1     flags      u8, message-specific flag bits (unknown bits refused)
    8      4     count      u32, number of records that follow
    12     2     uav_id     u16, 1..64 (payload.keys)
    14     2     aux        u16, detections: sensor_id; tracks: kind (0 local, 1 fused)
    16     4     seq        u32, the publisher's batch sequence number (wraps)
    20     8     t_s        f64, batch time, seconds on the swarm clock, >= 0
    28     ...   count packed records (detections.py, tracks.py)

The total length must be exactly ``28 + count * record_size``.
"""

from __future__ import annotations

import numpy as np

from payload.keys import MAX_UAV_ID, MIN_UAV_ID
from payload.wire.errors import Reason, WireError

MAGIC = b"GWAT"
WIRE_VERSION = 1
MSG_DETECTIONS = 1
MSG_TRACKS = 2
MAX_T_S = 1.0e11  # seconds: sim clocks from 0 and Unix time (1.7e9) both fit; beyond is garbage
MAX_SEQ = 2**32 - 1

HEADER_DTYPE = np.dtype(
    [
        ("magic", "S4"),
        ("version", "<u2"),
        ("msg_type", "u1"),
        ("flags", "u1"),
        ("count", "<u4"),
        ("uav_id", "<u2"),
        ("aux", "<u2"),
        ("seq", "<u4"),
        ("t_s", "<f8"),
    ]
)
HEADER_SIZE = HEADER_DTYPE.itemsize  # 28
_PREFIX_SIZE = 8  # magic + version + msg_type + flags: enough to tell what a message is


def as_buffer(data: object) -> memoryview:
    """A flat byte view of ``data`` (bytes, bytearray, memoryview), or WireError ``not_bytes``."""
    if isinstance(data, bytes | bytearray):
        return memoryview(data)
    if isinstance(data, memoryview):
        if data.format == "B" and data.ndim == 1 and data.c_contiguous:
            return data
        return memoryview(data.tobytes())  # any other shape or item format: its raw bytes
    raise WireError(Reason.NOT_BYTES, "payload", f"{type(data).__name__} is not bytes-like")


def peek_type(buf: memoryview) -> int:
    """Check magic and version of a binary message and return its msg_type."""
    head = bytes(buf[:4])
    if head != MAGIC[: len(head)]:
        raise WireError(Reason.BAD_MAGIC, "header.magic", f"{head!r} is not {MAGIC!r}")
    if len(buf) < _PREFIX_SIZE:
        raise WireError(Reason.TRUNCATED, "header", f"{len(buf)} bytes, a header needs {HEADER_SIZE}")
    version = int.from_bytes(buf[4:6], "little")
    if version != WIRE_VERSION:
        raise WireError(
            Reason.BAD_VERSION, "header.version", f"{version}, this decoder speaks {WIRE_VERSION}"
        )
    return int(buf[6])


def parse_header(buf: memoryview, msg_type: int, record_size: int, max_records: int, name: str) -> np.void:
    """Validate the header of a ``msg_type`` message and its exact length; return the header record."""
    got = peek_type(buf)
    if got != msg_type:
        raise WireError(Reason.BAD_TYPE, "header.msg_type", f"{got}, expected {msg_type} ({name})")
    if len(buf) < HEADER_SIZE:
        raise WireError(Reason.TRUNCATED, "header", f"{len(buf)} bytes, a header needs {HEADER_SIZE}")
    header = np.frombuffer(buf, dtype=HEADER_DTYPE, count=1)[0]
    count = int(header["count"])
    if count > max_records:
        raise WireError(Reason.TOO_MANY_RECORDS, "header.count", f"{count} > {max_records} {name} records")
    expected = HEADER_SIZE + count * record_size
    if len(buf) < expected:
        raise WireError(Reason.TRUNCATED, "payload", f"{len(buf)} bytes, header says {expected}")
    if len(buf) > expected:
        raise WireError(Reason.TRAILING_BYTES, "payload", f"{len(buf)} bytes, header says {expected}")
    uav_id = int(header["uav_id"])
    if not MIN_UAV_ID <= uav_id <= MAX_UAV_ID:
        raise WireError(
            Reason.OUT_OF_RANGE, "header.uav_id", f"{uav_id} outside [{MIN_UAV_ID}, {MAX_UAV_ID}]"
        )
    return header


def pack_header(msg_type: int, flags: int, count: int, uav_id: int, aux: int, seq: int, t_s: float) -> bytes:
    """The 28 header bytes (values already validated by the message class)."""
    h = np.zeros(1, dtype=HEADER_DTYPE)
    h[0] = (MAGIC, WIRE_VERSION, msg_type, flags, count, uav_id, aux, seq, t_s)
    return h.tobytes()
