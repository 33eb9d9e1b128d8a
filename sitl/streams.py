"""Per-link message schedule on the sim clock: which messages a link streams, and when each is due.

A message's interval is, in order of precedence: its SET_MESSAGE_INTERVAL override (which may
disable it), the rate of its ArduPilot stream group (REQUEST_DATA_STREAM / SRn_* parameters, when
> 0), or its base rate (HEARTBEAT; PX4's default set; configured initial rates). Due times advance
by whole intervals (``due += interval``), so the mean rate is exact however coarse the loop's tick;
a link that falls more than one interval behind restarts from now instead of bursting.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping


def _interval_from_hz(name: str, hz: float) -> float | None:
    hz = float(hz)
    if not math.isfinite(hz) or hz < 0.0:
        raise ValueError(f"rate of {name}={hz!r} Hz: must be a finite number >= 0 (0 = off)")
    return None if hz == 0.0 else 1.0 / hz


class StreamSchedule:
    """The schedule of one link.

    ``base_rates_hz`` maps message name -> Hz (0 = off); ``groups`` maps a MAV_DATA_STREAM id to
    the message names in it; ``group_rates_hz`` the initial group rates (Hz, 0 = off).
    """

    def __init__(
        self,
        base_rates_hz: Mapping[str, float],
        groups: Mapping[int, Iterable[str]] | None = None,
        group_rates_hz: Mapping[int, float] | None = None,
        now_s: float = 0.0,
    ):
        self._base = {m: _interval_from_hz(m, hz) for m, hz in base_rates_hz.items()}
        self._groups = {int(g): tuple(ms) for g, ms in (groups or {}).items()}
        self._group_of = {m: g for g, ms in self._groups.items() for m in ms}
        self._group_interval: dict[int, float | None] = {g: None for g in self._groups}
        for g, hz in (group_rates_hz or {}).items():
            if int(g) not in self._groups:
                raise ValueError(
                    f"group_rates_hz: stream id {g!r} is not a known group {sorted(self._groups)}"
                )
            self._group_interval[int(g)] = _interval_from_hz(f"stream group {g}", hz)
        self._override: dict[str, float | None] = {}
        self._interval: dict[str, float] = {}
        self._due: dict[str, float] = {}
        self._recompute(now_s)

    @property
    def known_messages(self) -> frozenset[str]:
        """Every message this schedule can stream (base set and group members)."""
        return frozenset(self._base) | frozenset(self._group_of)

    def interval_s(self, message: str) -> float | None:
        """Current interval of ``message`` in sim seconds (None = not streamed)."""
        return self._interval.get(message)

    def rates_hz(self) -> dict[str, float]:
        """Every streamed message and its rate in Hz."""
        return {m: 1.0 / iv for m, iv in self._interval.items()}

    def group_rate_hz(self, stream_id: int) -> float:
        iv = self._group_interval.get(int(stream_id))
        return 0.0 if iv is None else 1.0 / iv

    def set_group_rate(self, stream_id: int, hz: float, now_s: float) -> None:
        """Set one stream group's rate (REQUEST_DATA_STREAM, SRn_*); 0 turns it off."""
        if int(stream_id) not in self._groups:
            raise ValueError(
                f"stream_id={stream_id!r}: not a stream group of this flavour {sorted(self._groups)}"
            )
        self._group_interval[int(stream_id)] = _interval_from_hz(f"stream group {stream_id}", hz)
        self._recompute(now_s)

    def stream_groups(self) -> tuple[int, ...]:
        return tuple(self._groups)

    def set_interval(self, message: str, interval_s: float | None, now_s: float) -> None:
        """Override ``message``'s interval (SET_MESSAGE_INTERVAL); ``None`` disables it."""
        if interval_s is not None and (not math.isfinite(interval_s) or interval_s <= 0.0):
            raise ValueError(f"interval_s={interval_s!r} for {message}: must be a finite number > 0, or None")
        self._override[message] = interval_s
        self._recompute(now_s)

    def reset_interval(self, message: str, now_s: float) -> None:
        """Drop ``message``'s override: back to its group or default rate (SET_MESSAGE_INTERVAL 0)."""
        self._override.pop(message, None)
        self._recompute(now_s)

    def _effective(self, message: str) -> float | None:
        if message in self._override:
            return self._override[message]
        g = self._group_of.get(message)
        if g is not None and self._group_interval[g] is not None:
            return self._group_interval[g]
        return self._base.get(message)

    def _recompute(self, now_s: float) -> None:
        names = set(self._base) | set(self._group_of) | set(self._override)
        new = {m: iv for m in names if (iv := self._effective(m)) is not None}
        for m, iv in new.items():
            if self._interval.get(m) != iv:
                self._due[m] = now_s
        for m in list(self._due):
            if m not in new:
                del self._due[m]
        self._interval = new

    def next_due_s(self) -> float:
        """Sim time at which the next message falls due (``inf`` if nothing streams)."""
        return min(self._due.values(), default=math.inf)

    def due(self, now_s: float) -> list[str]:
        """Messages due at ``now_s``, in name order; each one's due time moves on by its interval."""
        out = []
        for m in sorted(self._due):
            d = self._due[m]
            if d <= now_s:
                out.append(m)
                iv = self._interval[m]
                d += iv
                self._due[m] = d if d > now_s - iv else now_s + iv
        return out
