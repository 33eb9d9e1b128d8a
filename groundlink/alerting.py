"""From a raised behaviour to an alert said: repeat suppression, the record first, then every sender.

Process layer (wires groundlink.alerts, groundlink.record and the senders; no maths). For each
:class:`~groundlink.alerts.RaisedBehaviour`, :meth:`Alerter.on_raised`:

1. asks the :class:`~groundlink.alerts.RepeatFilter` whether it repeats an alert already sent;
2. records the behaviour (``alerted`` 0 or 1) and, when alerted, the alert with it
   (:meth:`groundlink.record.Record.write_alert`), both in one durable commit (fsync'd) -- before
   anything is sent;
3. hands the alert to each sender in turn (MAVLink out, Zenoh alerts, ...); a sender that raises is
   noted as failed and the others still run;
4. marks the alert sent with where it went (:meth:`groundlink.record.Record.mark_sent`; not fsync'd:
   a power cut may lose the mark, and the restarted ground link then sends the alert again).

One fsync per alert, not three: the town's 1,000 ordinary vehicles raise 15-18 alerts a sim second
(bench.load at x1: 4,514 in 5 sim minutes, 10,908 in 10).

A restarted ground link seeds the filter from the record's last alerts, so it does not repeat what
its previous run said. ROI commands to the UAVs are the process's own decision (not here).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from groundlink.alerts import RaisedBehaviour, RepeatFilter, SendResult
from groundlink.record import Record
from payload.wire.alert import Alert

__all__ = ["Alerter", "AlertSender"]


class AlertSender(Protocol):
    """Anything that sends an alert: ``name`` for the record, ``send_alert`` returning a
    :class:`SendResult` (or None: delivered to ``name``), raising on failure."""

    name: str

    def send_alert(self, alert: Alert) -> SendResult | None: ...


class Alerter:
    """Alerts raised behaviours (module doc). ``seed_from_record``: restore the repeat filter from
    the record's latest alert of each (track, behaviour)."""

    def __init__(
        self,
        record: Record,
        senders: Sequence[AlertSender],
        repeat: RepeatFilter | None = None,
        seed_from_record: bool = True,
    ):
        self.record = record
        self.senders = list(senders)
        self.repeat = repeat if repeat is not None else RepeatFilter()
        if seed_from_record:
            for track_id, behaviour, level, t_s in record.last_alerts():
                self.repeat.seed(track_id, behaviour, level, t_s)
        self.alerts_sent = 0
        self.send_failures = 0

    def on_raised(self, raised: RaisedBehaviour) -> Alert | None:
        """Record ``raised``; alert it unless it repeats. Returns the alert sent, or None."""
        alerted = self.repeat.admit(raised.track_id, raised.behaviour, raised.level, raised.t_s)
        if not alerted:
            self.record.write_behaviour(raised, alerted)
            return None
        try:
            with self.record.transaction(durable=True):
                alert = self.record.write_alert(raised, self.record.write_behaviour(raised, alerted))
        except Exception:  # an alert the wire or the database refused: the behaviour is still recorded
            self.record.write_behaviour(raised, alerted)
            raise
        self.send(alert)
        return alert

    def send(self, alert: Alert) -> SendResult:
        """Hand a recorded alert to every sender and mark where it went."""
        delivered: list[str] = []
        failed: list[tuple[str, str]] = []
        for sender in self.senders:
            name = getattr(sender, "name", type(sender).__name__)
            try:
                result = sender.send_alert(alert)
            except Exception as exc:  # noqa: BLE001 -- one link down must not silence the others
                failed.append((name, f"{type(exc).__name__}: {exc}"[:300]))
                continue
            if result is None:
                delivered.append(name)
            else:
                delivered.extend(result.delivered)
                failed.extend(result.failed)
        self.send_failures += len(failed)
        self.record.mark_sent(alert.seq, delivered, failed)
        if delivered:
            self.alerts_sent += 1
        return SendResult(tuple(delivered), tuple(failed))

    def resend_pending(self) -> list[Alert]:
        """Send again the alerts a previous run wrote but never marked sent (at-least-once)."""
        out = []
        for row in self.record.pending_alerts():
            self.send(row.alert)
            out.append(row.alert)
        return out
