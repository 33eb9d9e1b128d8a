"""The ground link's input on Zenoh: every UAV's fused tracks, decoded and checked against their key.

Adapter layer. Subscribes to ``groundwatch/<swarm>/uav/*/tracks/fused`` (payload.keys.all_tracks_expr)
with a bounded, counting queue (payload.adapters.zenoh_bus.Receiver: the zenoh callback only queues);
the process loop drains it and decodes each sample with :func:`decode_fused`, which refuses anything
that is not a fused :class:`~payload.wire.TrackBatch` of this swarm published on its own UAV's key.
"""

from __future__ import annotations

from payload import keys, wire
from payload.adapters.zenoh_bus import Bus, Received
from payload.wire.errors import Reason

__all__ = ["FusedTracksIn", "decode_fused"]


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
    """The subscription to the fused tracks of ``swarm`` on an open ``bus`` (``capacity`` samples queued;
    beyond, the oldest are dropped and counted in ``bus.stats()``)."""

    def __init__(self, bus: Bus, swarm: str, capacity: int = 8192):
        self.swarm = swarm
        self.key_expr = keys.all_tracks_expr(swarm, "fused")
        self.rx = bus.subscribe(self.key_expr, capacity=capacity)

    def drain(self, max_items: int | None = None) -> list[Received]:
        """The queued samples, oldest first (at most ``max_items``)."""
        return self.rx.drain(max_items)
