"""The Zenoh key space of a groundwatch swarm: build and parse keys (the contract between processes).

Every key starts with ``groundwatch/<swarm>``::

    groundwatch/<swarm>/uav/<uav_id>/detections       DetectionBatch (payload.wire), sensor -> payload
    groundwatch/<swarm>/uav/<uav_id>/tracks/local     TrackBatch kind "local", payload -> peers, ground
    groundwatch/<swarm>/uav/<uav_id>/tracks/fused     TrackBatch kind "fused", payload -> peers, ground
    groundwatch/<swarm>/alerts                        Alert (JSON), ground link -> anyone
    groundwatch/<swarm>/alive/<role>/<ident>          liveliness token of one process

Segments:

- ``swarm``: 1-32 characters of ``[a-z0-9_-]``, starting with a letter or digit.
- ``uav_id``: decimal integer 1..64, no leading zero (one canonical key per UAV; the same number is
  the UAV's bit ``1 << (uav_id - 1)`` in a fused track's contributor mask, see payload.wire).
- ``role``: 1-32 characters of ``[a-z0-9_-]`` starting with a letter (e.g. ``payload``,
  ``groundlink``, ``sensor``, ``sitl``).
- ``ident``: 1-64 characters of ``[A-Za-z0-9_-]``.

None of them can hold Zenoh's reserved characters (``/ * $ ? #``), so a built key is always a
plain (wildcard-free) key expression and a key received from the network that does not parse is
refused with :class:`KeySpaceError` (reason code ``bad_key``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

ROOT = "groundwatch"
MIN_UAV_ID = 1
MAX_UAV_ID = 64

TrackKind = Literal["local", "fused"]
KeyKind = Literal["detections", "tracks", "alerts", "alive"]

_SWARM_RE = re.compile(r"[a-z0-9][a-z0-9_-]{0,31}")
_ROLE_RE = re.compile(r"[a-z][a-z0-9_-]{0,31}")
_IDENT_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
_UAV_RE = re.compile(r"[1-9][0-9]?")
_TRACK_KINDS = ("local", "fused")
_MAX_KEY_LEN = 512


class KeySpaceError(ValueError):
    """A key or key segment outside the groundwatch key space.

    ``reason`` is always ``"bad_key"`` (for refusal counters); the message names the field and value.
    """

    reason = "bad_key"

    def __init__(self, field: str, value: object, why: str):
        self.field = field
        self.value = value
        self.why = why
        super().__init__(f"{field}={value!r}: {why} [bad_key]")


@dataclass(frozen=True, slots=True)
class ParsedKey:
    """A key of the groundwatch key space, split into its parts.

    ``uav_id`` is set for ``detections`` and ``tracks``; ``track_kind`` for ``tracks``;
    ``role`` and ``ident`` for ``alive``.
    """

    swarm: str
    kind: KeyKind
    uav_id: int | None = None
    track_kind: TrackKind | None = None
    role: str | None = None
    ident: str | None = None


def _check_swarm(swarm: str) -> str:
    if not isinstance(swarm, str) or not _SWARM_RE.fullmatch(swarm):
        raise KeySpaceError("swarm", swarm, "must be 1-32 chars of [a-z0-9_-] starting with [a-z0-9]")
    return swarm


def _check_uav_id(uav_id: int) -> int:
    if isinstance(uav_id, bool) or not isinstance(uav_id, int) or not MIN_UAV_ID <= uav_id <= MAX_UAV_ID:
        raise KeySpaceError("uav_id", uav_id, f"must be an integer in [{MIN_UAV_ID}, {MAX_UAV_ID}]")
    return uav_id


def _check_role(role: str) -> str:
    if not isinstance(role, str) or not _ROLE_RE.fullmatch(role):
        raise KeySpaceError("role", role, "must be 1-32 chars of [a-z0-9_-] starting with a letter")
    return role


def _check_ident(ident: str) -> str:
    if not isinstance(ident, str) or not _IDENT_RE.fullmatch(ident):
        raise KeySpaceError("ident", ident, "must be 1-64 chars of [A-Za-z0-9_-]")
    return ident


def _check_track_kind(kind: str) -> TrackKind:
    if kind not in _TRACK_KINDS:
        raise KeySpaceError("track_kind", kind, "must be 'local' or 'fused'")
    return kind  # type: ignore[return-value]


def swarm_prefix(swarm: str) -> str:
    """``groundwatch/<swarm>``: the prefix every key of one swarm starts with."""
    return f"{ROOT}/{_check_swarm(swarm)}"


def detections_key(swarm: str, uav_id: int) -> str:
    """``groundwatch/<swarm>/uav/<uav_id>/detections``: one UAV's sensor detections."""
    return f"{swarm_prefix(swarm)}/uav/{_check_uav_id(uav_id)}/detections"


def tracks_key(swarm: str, uav_id: int, kind: TrackKind) -> str:
    """``groundwatch/<swarm>/uav/<uav_id>/tracks/<kind>``, kind ``local`` or ``fused``."""
    return f"{swarm_prefix(swarm)}/uav/{_check_uav_id(uav_id)}/tracks/{_check_track_kind(kind)}"


def alerts_key(swarm: str) -> str:
    """``groundwatch/<swarm>/alerts``: the ground link's alerts."""
    return f"{swarm_prefix(swarm)}/alerts"


def alive_key(swarm: str, role: str, ident: str) -> str:
    """``groundwatch/<swarm>/alive/<role>/<ident>``: the liveliness token of one process."""
    return f"{swarm_prefix(swarm)}/alive/{_check_role(role)}/{_check_ident(ident)}"


def all_detections_expr(swarm: str) -> str:
    """Key expression matching every UAV's detections: ``groundwatch/<swarm>/uav/*/detections``."""
    return f"{swarm_prefix(swarm)}/uav/*/detections"


def all_tracks_expr(swarm: str, kind: TrackKind | None = None) -> str:
    """Key expression matching every UAV's tracks of ``kind`` (both kinds when None)."""
    tail = "*" if kind is None else _check_track_kind(kind)
    return f"{swarm_prefix(swarm)}/uav/*/tracks/{tail}"


def alive_expr(swarm: str, role: str | None = None) -> str:
    """Liveliness key expression for every process of ``role`` (every role when None)."""
    if role is None:
        return f"{swarm_prefix(swarm)}/alive/*/*"
    return f"{swarm_prefix(swarm)}/alive/{_check_role(role)}/*"


def parse_key(key: str) -> ParsedKey:
    """Split a concrete key of the groundwatch key space; refuse anything else.

    Raises :class:`KeySpaceError` (reason ``bad_key``) for a key that is not a string, too long,
    outside ``groundwatch/``, has an unknown layout, or a segment outside its grammar (module doc).
    """
    if not isinstance(key, str):
        raise KeySpaceError("key", key, "not a string")
    if len(key) > _MAX_KEY_LEN:
        raise KeySpaceError("key", key[:64] + "...", f"longer than {_MAX_KEY_LEN} characters")
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise KeySpaceError("key", key, f"does not start with '{ROOT}/<swarm>/'")
    swarm = _check_swarm(parts[1])
    rest = parts[2:]
    if rest == ["alerts"]:
        return ParsedKey(swarm=swarm, kind="alerts")
    if len(rest) == 3 and rest[0] == "alive":
        return ParsedKey(swarm=swarm, kind="alive", role=_check_role(rest[1]), ident=_check_ident(rest[2]))
    if len(rest) >= 3 and rest[0] == "uav":
        if not _UAV_RE.fullmatch(rest[1]):
            raise KeySpaceError("uav_id", rest[1], "not a canonical decimal UAV id")
        uav_id = _check_uav_id(int(rest[1]))
        if rest[2:] == ["detections"]:
            return ParsedKey(swarm=swarm, kind="detections", uav_id=uav_id)
        if len(rest) == 4 and rest[2] == "tracks":
            return ParsedKey(swarm=swarm, kind="tracks", uav_id=uav_id, track_kind=_check_track_kind(rest[3]))
    raise KeySpaceError("key", key, "unknown key layout")
