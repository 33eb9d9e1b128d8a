"""The ground link's alerts on Zenoh, for machines: the structured Alert (payload.wire) on the alerts key.

Adapter layer. ``groundwatch/<swarm>/alerts`` (payload.keys.alerts_key) carries one strict-JSON
:class:`~payload.wire.alert.Alert` per sample. The publisher is declared with congestion control BLOCK
(payload.adapters.zenoh_bus: never drop; alerts are a handful a minute, so a put never waits long) and
RELIABLE delivery. Receivers decode with :func:`payload.wire.decode_alert` and see gaps in ``seq``.
"""

from __future__ import annotations

from payload.adapters.zenoh_bus import Bus
from payload.keys import alerts_key
from payload.wire.alert import Alert, encode_alert

__all__ = ["ZenohAlerts"]


class ZenohAlerts:
    """Publishes alerts of swarm ``swarm`` on ``bus`` (an open :class:`Bus`). An
    :class:`groundlink.alerting.AlertSender` (``name`` is ``zenoh:<key>``)."""

    def __init__(self, bus: Bus, swarm: str):
        self.bus = bus
        self.key = alerts_key(swarm)
        self.name = f"zenoh:{self.key}"
        bus.declare_publisher(self.key, block=True, priority="interactive_high")
        self.published = 0

    def send_alert(self, alert: Alert) -> None:
        """Publish ``alert`` (raises WireError for a non-Alert, BusError if the bus is closed)."""
        self.bus.publish(self.key, encode_alert(alert))
        self.published += 1
