"""The ground link's input on Zenoh: every UAV's fused tracks, decoded and checked against their key.

Adapter layer. Subscribes to ``groundwatch/<swarm>/uav/*/tracks/fused`` (payload.keys.all_tracks_expr)
with a bounded, counting queue (payload.adapters.zenoh_bus.Receiver: the zenoh callback only queues);
the process loop drains it and decodes each sample with :func:`decode_fused`, which refuses anything
that is not a fused :class:`~payload.wire.TrackBatch` of this swarm published on its own UAV's key.

The bus inspects every sample's identity as it is drained (payload.adapters.zenoh_bus): a batch whose
body names a UAV other than its key's is told to the operator once (payload.security_events) and
refused here (``key_mismatch``). The ground link is the only publisher of the swarm's alerts (its
access control, payload.adapters.zenoh_acl, lets no one else): :class:`FusedTracksIn` also watches
the alerts key for other sessions' samples, and each is a rogue alert, refused (never taken) and
reported once (``alert_foreign``) as :meth:`FusedTracksIn.drain` runs.

:func:`peek_fused` reads a fused batch's header and track ids without decoding or validating its
records, so that the ground link can drop the estimates another UAV already gave (the same global
ids at the same time) before paying for their decoding; :func:`select_records` keeps the others.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from payload import keys, wire
from payload.adapters.zenoh_bus import Bus, Received
from payload.security_events import SecurityReporter
from payload.wire.errors import Reason, WireError
from payload.wire.header import HEADER_DTYPE, HEADER_SIZE, MAX_T_S, MSG_TRACKS, as_buffer, parse_header
from payload.wire.tracks import KIND_FUSED, MAX_TRACKS, TRACK_DTYPE, TRACK_RECORD_SIZE

__all__ = ["FusedHead", "FusedTracksIn", "decode_fused", "peek_fused", "select_records"]


@dataclass(frozen=True)
class FusedHead:
    """What :func:`peek_fused` reads: the publishing UAV, the batch time and ``track_id`` (n,) uint64
    (a read-only view of the payload)."""

    uav_id: int
    t_s: float
    track_id: np.ndarray


def peek_fused(key: str, payload: bytes, swarm: str) -> FusedHead | None:
    """The header and track ids of the fused batch in ``payload`` on ``key``, its records neither
    decoded nor validated (module doc); None when the key, the header or the length is not that of a
    fused batch of ``swarm`` published by its own UAV (then :func:`decode_fused` says why)."""
    try:
        parsed = keys.parse_key(key)
        buf = as_buffer(payload)
        header = parse_header(buf, MSG_TRACKS, TRACK_RECORD_SIZE, MAX_TRACKS, "track")
    except (WireError, keys.KeySpaceError):
        return None
    uav, t = int(header["uav_id"]), float(header["t_s"])
    if (int(header["flags"]) != 0 or int(header["aux"]) != KIND_FUSED or parsed.swarm != swarm
            or parsed.kind != "tracks" or parsed.track_kind != "fused" or parsed.uav_id != uav
            or not 0.0 <= t <= MAX_T_S):
        return None
    ids = np.frombuffer(buf, dtype=TRACK_DTYPE, count=int(header["count"]), offset=HEADER_SIZE)["track_id"]
    return FusedHead(uav, t, ids)


def select_records(payload: bytes, rows: np.ndarray) -> bytes:
    """The track batch ``payload`` (its header already read by :func:`peek_fused`) with only its records
    ``rows`` (k,) (indices, in order), the header's count set to k: the same message as publishing
    those tracks alone, to decode and validate just them."""
    buf = as_buffer(payload)
    header = np.frombuffer(buf, dtype=HEADER_DTYPE, count=1).copy()
    recs = np.frombuffer(buf, dtype=TRACK_DTYPE, count=int(header[0]["count"]), offset=HEADER_SIZE)
    header[0]["count"] = len(rows)
    return header.tobytes() + recs[np.asarray(rows, dtype=np.intp)].tobytes()


def decode_fused(key: str, payload: bytes, swarm: str) -> wire.TrackBatch:
    """The fused batch in ``payload`` received on ``key``.

    Raises:
        payload.keys.KeySpaceError: a key outside the key space (reason ``bad_key``).
        payload.wire.WireError: undecodable or invalid bytes, or a message that does not belong on
            ``key`` or is not a fused batch of ``swarm`` (reason ``key_mismatch``).
    """
    parsed = keys.parse_key(key)
    msg = wire.decode(payload, expect=wire.TrackBatch)
    wire.check_source(parsed, msg)
    assert isinstance(msg, wire.TrackBatch)
    if parsed.swarm != swarm or msg.kind != "fused":
        raise wire.WireError(Reason.KEY_MISMATCH, "message",
                             f"{key}: a {msg.kind} batch of swarm {parsed.swarm}, "
                             f"not fused tracks of {swarm}")
    return msg


class FusedTracksIn:
    """The subscription to the fused tracks of ``swarm`` on an open ``bus`` (``capacity`` samples and
    ``max_bytes`` of payload queued; beyond, the oldest are dropped and counted in ``bus.stats()`` and
    :attr:`dropped`), and the watch on the alerts key
    (module doc) reporting to ``security`` (default the bus's reporter). ``rogue_alerts`` counts the
    alerts of other sessions refused."""

    def __init__(self, bus: Bus, swarm: str, capacity: int = 8192, security: SecurityReporter | None = None,
                 max_bytes: int | None = None):
        self.swarm = swarm
        self.key_expr = keys.all_tracks_expr(swarm, "fused")
        self.rx = bus.subscribe(self.key_expr, capacity=capacity, max_bytes=max_bytes)
        self.security = security if security is not None else bus.security
        self.alerts_key = keys.alerts_key(swarm)
        self.rx_alerts = bus.subscribe(self.alerts_key, capacity=64, remote_only=True)
        self.rogue_alerts = 0

    @property
    def dropped(self) -> int:
        """Fused batches dropped from the backlog (over ``capacity`` or ``max_bytes``)."""
        return self.rx.dropped

    def drain(self, max_items: int | None = None) -> list[Received]:
        """The queued samples, oldest first (at most ``max_items``); refuses and reports rogue alerts."""
        for s in self.rx_alerts.drain():
            self.rogue_alerts += 1
            self.security.report("alert_foreign", s.key,
                                 f"{len(s.payload)} bytes on {s.key} from another Zenoh session")
        return self.rx.drain(max_items)
