"""MAVLink 2 message signing: the secret key file, the signing set-up of a link, the refusal counters.

MAVLink 2 signing (the MAVLink "Message Signing" specification, pymavlink ``MAVLinkSigning``): each
frame carries a link id, a 48-bit timestamp (10 us units since 2015-01-01 00:00 UTC, strictly
increasing per (link id, system, component) stream) and the first 6 bytes of
SHA-256(key + header + payload + CRC + link id + timestamp). pymavlink checks each signed frame;
a frame whose timestamp is not newer than the last one of its stream (a replay) or whose signature
does not match (another key) is a bad signature. Frames that fail, and unsigned frames, go to the
``allow_unsigned_callback``: :class:`SigningGate` is that callback; it refuses them unless
``allow_unsigned`` and counts them (``signing_refused_replayed``, ``signing_refused_bad_signature``
-- another key or a forged frame -- and ``signing_refused_unsigned``). A refused frame becomes
pymavlink's BAD_DATA ("Invalid signature").

pymavlink records a stream's timestamp before it checks the signature, so one forged frame with a
far-future timestamp would make every genuine frame after it look old (a denial of service), and
forged stream ids would grow its table without bound. :func:`apply_signing` wraps the check: a frame
that fails leaves the stream's timestamp as it was.

The key: 32 bytes, in a file of exactly 32 raw bytes or 64 hex characters (white space around them
ignored), readable by its owner only (mode 0600 or 0400): :func:`load_key` refuses anything else
with the file, its mode or length and the reason. The same 32 bytes go into the autopilot
(ArduPilot: MAVProxy ``signing setup``, which stores SHA-256 of its pass phrase; PX4: the
``/mavlink/mavlink-key`` file on the SD card) and into the ground station (README "MAVLink signing").
"""

from __future__ import annotations

import hashlib
import os
import stat
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "KEY_LEN",
    "SIGNING_EPOCH_UNIX_S",
    "SigningGate",
    "SigningSettings",
    "apply_signing",
    "load_key",
    "sign_frame",
    "signing_timestamp",
]

KEY_LEN = 32
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC, the MAVLink signing epoch


def load_key(path: str | os.PathLike, field_name: str = "key_file") -> bytes:
    """The 32-byte secret key in ``path`` (32 raw bytes or 64 hex characters).

    Raises:
        ValueError: the file is missing, group- or world-accessible (mode & 0o077), or not 32 raw
            bytes / 64 hex characters; the message names the field, the file, its mode or length.
    """
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise ValueError(
            f"{field_name}={str(p)!r}: cannot read the signing key file: {exc.strerror}"
        ) from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{field_name}={str(p)!r}: the signing key must be a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise ValueError(
            f"{field_name}={str(p)!r}: mode {mode:04o} lets group or others read the signing key; "
            f"it must be readable by its owner only (chmod 600 {p})"
        )
    raw = p.read_bytes()
    if len(raw) == KEY_LEN:
        return raw
    text = raw.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise ValueError(
        f"{field_name}={str(p)!r}: {len(raw)} bytes; a signing key file holds exactly {KEY_LEN} raw bytes "
        f"or {2 * KEY_LEN} hex characters"
    )


def signing_timestamp(unix_s: float | None = None) -> int:
    """MAVLink signing timestamp of ``unix_s`` (default now): 10 us units since 2015-01-01 UTC."""
    t = time.time() if unix_s is None else unix_s
    return int(max(t - SIGNING_EPOCH_UNIX_S, 0.0) * 100_000)


@dataclass(frozen=True)
class SigningSettings:
    """One link's signing: ``key`` (32 bytes), ``link_id`` 0..255 of our outgoing frames,
    ``allow_unsigned`` (accept, still counting, frames unsigned or with a bad signature)."""

    key: bytes
    link_id: int = 0
    allow_unsigned: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes) or len(self.key) != KEY_LEN:
            n = len(self.key) if isinstance(self.key, bytes) else type(self.key).__name__
            raise ValueError(f"key: {n}: a MAVLink signing key is exactly {KEY_LEN} bytes")
        if (
            isinstance(self.link_id, bool)
            or not isinstance(self.link_id, int)
            or not 0 <= self.link_id <= 255
        ):
            raise ValueError(f"link_id={self.link_id!r}: must be an integer 0..255")

    @classmethod
    def from_file(
        cls,
        path: str | os.PathLike,
        link_id: int = 0,
        allow_unsigned: bool = False,
        field_name: str = "key_file",
    ) -> SigningSettings:
        """Settings with the key of :func:`load_key` (its errors name ``field_name``)."""
        return cls(load_key(path, field_name), link_id, allow_unsigned)


class SigningGate:
    """pymavlink's ``allow_unsigned_callback(mav, msg_id) -> bool``: called for each frame that is
    unsigned or failed its signature check (wrong key, or a timestamp not newer than its stream's:
    a replay). Refuses (False) unless ``allow_unsigned``; counts ``signing_refused_<kind>`` or
    ``signing_accepted_<kind>``, kind ``replayed``, ``bad_signature`` or ``unsigned`` (a failed
    check is told from an unsigned frame by pymavlink's ``badsig_count`` moving since the previous
    call; replayed from bad by the check wrapper of :func:`apply_signing`). ``on_refusal(kind)``, if
    set, is called (outside the gate's lock, on the parsing thread) for every refused frame: the
    link's owner reports it (payload.security_events: told once, counted always)."""

    def __init__(self, allow_unsigned: bool = False):
        self.allow_unsigned = bool(allow_unsigned)
        self.counts: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._badsig_seen: dict[int, int] = {}
        self._failed_kind: dict[int, str] = {}  # id(mav) -> why its last signature check failed
        self.on_refusal: Callable[[str], None] | None = None

    def track(self, mav) -> None:
        """Start counting for ``mav`` from its present state (a new parser may reuse an old id())."""
        with self._lock:
            self._badsig_seen[id(mav)] = int(mav.signing.badsig_count)
            self._failed_kind.pop(id(mav), None)

    def note_failure(self, mav, kind: str) -> None:
        """Record why ``mav``'s signature check just failed (``replayed`` or ``bad_signature``)."""
        with self._lock:
            self._failed_kind[id(mav)] = kind

    def __call__(self, mav, msg_id: int) -> bool:
        bad = int(mav.signing.badsig_count)
        with self._lock:
            if bad != self._badsig_seen.get(id(mav), 0):
                kind = self._failed_kind.pop(id(mav), "bad_signature")
            else:
                kind = "unsigned"
            self._badsig_seen[id(mav)] = bad
            self.counts[f"signing_{'accepted' if self.allow_unsigned else 'refused'}_{kind}"] += 1
        if not self.allow_unsigned and self.on_refusal is not None:
            self.on_refusal(kind)
        return self.allow_unsigned

    def snapshot(self) -> dict[str, int]:
        """A copy of the counts."""
        with self._lock:
            return dict(self.counts)


def apply_signing(
    mav, settings: SigningSettings, gate: SigningGate, initial_timestamp: int | None = None
) -> None:
    """Sign ``mav``'s (a pymavlink ``MAVLink``) outgoing frames and check incoming ones with
    ``settings``; ``gate`` decides on and counts the frames that fail. The timestamp starts at
    ``initial_timestamp`` (default now, :func:`signing_timestamp`) and only grows."""
    s = mav.signing
    s.secret_key = settings.key
    s.link_id = settings.link_id
    s.sign_outgoing = True
    s.allow_unsigned_callback = gate
    gate.track(mav)
    check = type(mav).check_signature

    def check_signature(msgbuf, src_system: int, src_component: int) -> bool:
        stream = (msgbuf[-13], src_system, src_component)
        tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        last = s.stream_timestamps.get(stream)
        ok = check(mav, msgbuf, src_system, src_component)
        if not ok:
            if last is None:
                s.stream_timestamps.pop(stream, None)
            else:
                s.stream_timestamps[stream] = last  # a failed frame moves nothing (module doc)
            replay = last is not None and tlow + (thigh << 32) <= last
            gate.note_failure(mav, "replayed" if replay else "bad_signature")
        return ok

    mav.check_signature = check_signature
    s.timestamp = max(
        int(s.timestamp), signing_timestamp() if initial_timestamp is None else initial_timestamp
    )


def sign_frame(frame: bytes, mav) -> bytes:
    """``frame`` (one packed, unsigned MAVLink 2 frame) signed with ``mav``'s (pymavlink ``MAVLink``
    after :func:`apply_signing`) key, link id and next timestamp, as pymavlink's ``sign_packet``:
    the "signed" incompatibility flag set, the CRC recomputed (it covers that flag), then link id,
    48-bit timestamp and SHA-256(key + frame + link id + timestamp)[:6]. A signed frame is returned
    as it is; a frame packed once can so be signed per link with each link's key.

    Raises:
        ValueError: not a whole MAVLink 2 frame of a known message.
    """
    from payload._mavlink2 import mavlink  # the MAVLink 2 dialect (CRC extras)

    b = bytes(frame)
    if len(b) < 12 or b[0] != 0xFD or len(b) < 12 + b[1]:
        raise ValueError(f"frame of {len(b)} bytes: not a whole MAVLink 2 frame")
    if b[2] & mavlink.MAVLINK_IFLAG_SIGNED:
        return b
    s = mav.signing
    if s.secret_key is None:
        raise ValueError("sign_frame: the parser has no signing key (apply_signing first)")
    body = bytearray(b[: 10 + b[1]])
    body[2] |= mavlink.MAVLINK_IFLAG_SIGNED
    msg_id = body[7] | body[8] << 8 | body[9] << 16
    msg_type = mavlink.mavlink_map.get(msg_id)
    if msg_type is None:
        raise ValueError(f"frame of message id {msg_id}: not a message of the dialect")
    crc = mavlink.x25crc(body[1:])
    crc.accumulate(bytes([msg_type.crc_extra]))
    body += struct.pack("<H", crc.crc)
    body += struct.pack("<BQ", s.link_id, s.timestamp)[:7]
    body += hashlib.sha256(bytes(s.secret_key) + bytes(body)).digest()[:6]
    s.timestamp += 1
    return bytes(body)
