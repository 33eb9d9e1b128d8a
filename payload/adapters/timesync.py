"""The autopilot's clock (time since boot) mapped onto the detections' clock.

Autopilot messages are stamped in time since its boot (``time_boot_ms``, uint32 ms, wrapping
after 49.7 days; TIMESYNC nanoseconds). Detections carry ``t_s`` on the detection clock, and the
pose buffer keeps poses on that clock. :class:`ClockMapper` holds ``offset_s`` with
``t_detection = t_boot + offset_s``, from one of three sources (DESIGN.md "Time"):

- ``"system_time"`` (default): SYSTEM_TIME pairs ``time_unix_usec`` with ``time_boot_ms`` taken at
  the same instant, so each message gives ``offset = unix - boot`` with only the millisecond
  quantisation of ``time_boot_ms`` as noise; the estimate is the median of the last ``window``.
  The detection clock is then UNIX time as the autopilot knows it (GPS time; in the emulator the
  sim clock's UNIX time, which runs at the sim speed-up). ``time_unix_usec`` 0 (no GPS time yet)
  or before 2000 is refused.
- ``"timesync"``: TIMESYNC round trips (MAVLink timesync protocol): we send ``ts1`` = our clock,
  the autopilot answers ``tc1`` = its boot clock, and with ``rtt = t_recv - ts1`` the offset is
  ``(ts1 + t_recv) / 2 - tc1``, good to ``rtt / 2``; the estimate is the offset of the
  smallest-rtt sample of the last ``window``. The detection clock is then the companion's own
  clock, which must run at the autopilot's rate (not with a sped-up simulation).
- ``"boot"``: the detection clock is the autopilot's boot clock itself (offset 0).

A reboot shows as boot time running backwards by more than ``reboot_tolerance_s`` (any stamped
message: :meth:`ClockMapper.observe_boot_s`); the offset is then forgotten until the next
SYSTEM_TIME / TIMESYNC sample. An offset that moves by more than ``jump_tolerance_s`` (the
autopilot's UNIX time was set or corrected) is taken only when a second sample confirms it; a
lone outlier is refused. Each reboot and each accepted jump increments :attr:`ClockMapper.epoch`:
times mapped in an earlier epoch are not comparable with later ones (the link clears the pose
buffer). Pure logic: no clock is read here, every time comes in as an argument.
"""

from __future__ import annotations

import math
from collections import Counter, deque

import numpy as np

__all__ = ["MIN_UNIX_S", "SOURCES", "ClockMapper"]

SOURCES = ("system_time", "timesync", "boot")
MIN_UNIX_S = 946_684_800.0  # 2000-01-01T00:00:00Z: an autopilot's UNIX time before this is not set
_MS_WRAP = 1 << 32
_WRAP_WINDOW_MS = 60_000  # a uint32 ms wrap shows as a step from the last minute before 2**32 into the first


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name}={value!r}: must be a finite number > 0")
    return value


class ClockMapper:
    """Autopilot boot time -> detection clock (module docstring).

    Args:
        source: ``"system_time"``, ``"timesync"`` or ``"boot"``.
        window: samples the offset estimate is taken over.
        reboot_tolerance_s: boot time may run backwards by this much (reordered packets) before it
            counts as a reboot, s.
        jump_tolerance_s: largest change of the offset taken as noise, s.
        timesync_max_rtt_s: TIMESYNC round trips longer than this are refused, s.
    """

    def __init__(
        self,
        source: str = "system_time",
        window: int = 16,
        reboot_tolerance_s: float = 1.0,
        jump_tolerance_s: float = 0.05,
        timesync_max_rtt_s: float = 0.5,
    ):
        if source not in SOURCES:
            raise ValueError(f"source={source!r}: must be one of {SOURCES}")
        if not isinstance(window, int) or window < 1:
            raise ValueError(f"window={window!r}: must be an integer >= 1")
        self.source = source
        self.window = window
        self.reboot_tolerance_s = _positive("reboot_tolerance_s", reboot_tolerance_s)
        self.jump_tolerance_s = _positive("jump_tolerance_s", jump_tolerance_s)
        self.timesync_max_rtt_s = _positive("timesync_max_rtt_s", timesync_max_rtt_s)
        self.epoch = 0
        self.counters: Counter[str] = Counter()
        self._samples: deque[tuple[float, float]] = deque(maxlen=window)  # (rtt or 0, offset)
        self._offset: float | None = 0.0 if source == "boot" else None
        self._candidate: float | None = None
        self._max_boot_s: float | None = None
        self._last_ms: int | None = None
        self._wraps = 0

    # --- state ---------------------------------------------------------------------------------
    @property
    def offset_s(self) -> float | None:
        """``t_detection - t_boot`` (None until a sample has been taken, and after a reboot)."""
        return self._offset

    @property
    def synced(self) -> bool:
        return self._offset is not None

    # --- boot time -----------------------------------------------------------------------------
    def boot_seconds(self, time_boot_ms: int) -> float:
        """Seconds since boot of a uint32 ``time_boot_ms``, unwrapped across its 2**32 ms wrap.

        Raises:
            ValueError: not an integer in [0, 2**32).
        """
        if isinstance(time_boot_ms, bool) or not isinstance(time_boot_ms, int | np.integer):
            raise ValueError(f"time_boot_ms={time_boot_ms!r}: must be an integer (ms since boot)")
        ms = int(time_boot_ms)
        if not 0 <= ms < _MS_WRAP:
            raise ValueError(f"time_boot_ms={ms}: must be in [0, 2**32) (uint32 ms)")
        # A wrap is the stamp going from just below 2**32 ms to just above 0; any other large
        # backward step is a reboot, which observe_boot_s must see as one (49.7 days of uptime).
        if (self._last_ms is not None and self._last_ms > _MS_WRAP - _WRAP_WINDOW_MS
                and ms < _WRAP_WINDOW_MS):
            self._wraps += 1
        elif (self._last_ms is not None and self._last_ms < _WRAP_WINDOW_MS
              and ms > _MS_WRAP - _WRAP_WINDOW_MS and self._wraps > 0):
            self._wraps -= 1  # a late packet from before the wrap
        self._last_ms = ms
        return (ms + self._wraps * _MS_WRAP) * 1e-3

    def observe_boot_s(self, boot_s: float) -> bool:
        """Note a boot-time stamp (s); True if it reveals a reboot (the mapping is then reset)."""
        if self._max_boot_s is None or boot_s > self._max_boot_s:
            self._max_boot_s = boot_s
            return False
        if boot_s < self._max_boot_s - self.reboot_tolerance_s:
            self.counters["reboots"] += 1
            self.epoch += 1
            self._max_boot_s = boot_s
            self._wraps = 0
            self._samples.clear()
            self._candidate = None
            if self.source != "boot":
                self._offset = None
            return True
        return False

    # --- samples -------------------------------------------------------------------------------
    def on_system_time(self, time_unix_usec: int, time_boot_ms: int) -> str | None:
        """Take one SYSTEM_TIME; returns None if it was used, else the reason it was not
        (``ignored`` when the source is not ``system_time``, ``no_unix_time``,
        ``unix_time_implausible``, ``offset_outlier``)."""
        boot_s = self.boot_seconds(time_boot_ms)
        self.observe_boot_s(boot_s)
        if self.source != "system_time":
            return "ignored"
        if int(time_unix_usec) == 0:
            return self._refuse("system_time", "no_unix_time")
        unix_s = int(time_unix_usec) * 1e-6
        if unix_s < MIN_UNIX_S:
            return self._refuse("system_time", "unix_time_implausible")
        return self._take("system_time", 0.0, unix_s - boot_s, self.jump_tolerance_s)

    def on_timesync(self, local_sent_s: float, local_recv_s: float, remote_boot_s: float) -> str | None:
        """Take one TIMESYNC reply: our send and receive times (our clock, s) and the autopilot's
        ``tc1`` (its boot clock, s). Returns None if used, else ``ignored``, ``not_finite``,
        ``rtt_negative``, ``rtt_too_long`` or ``offset_outlier``."""
        vals = (float(local_sent_s), float(local_recv_s), float(remote_boot_s))
        if not all(math.isfinite(v) for v in vals):
            return self._refuse("timesync", "not_finite")
        sent, recv, remote = vals
        self.observe_boot_s(remote)
        if self.source != "timesync":
            return "ignored"
        rtt = recv - sent
        if rtt < 0.0:
            return self._refuse("timesync", "rtt_negative")
        if rtt > self.timesync_max_rtt_s:
            return self._refuse("timesync", "rtt_too_long")
        return self._take("timesync", rtt, 0.5 * (sent + recv) - remote, self.jump_tolerance_s + rtt)

    def _refuse(self, kind: str, reason: str) -> str:
        self.counters[f"{kind}_refused_{reason}"] += 1
        return reason

    def _estimate(self) -> float:
        if self.source == "timesync":
            return min(self._samples)[1]  # the sample with the shortest round trip
        return float(np.median([off for _, off in self._samples]))

    def _take(self, kind: str, rtt: float, offset: float, tolerance: float) -> str | None:
        if self._offset is None:
            self._samples.clear()
            self._samples.append((rtt, offset))
            self._offset = offset
            self._candidate = None
            self.counters[f"{kind}_samples"] += 1
            self.counters["syncs"] += 1
            return None
        if abs(offset - self._offset) <= tolerance:
            self._samples.append((rtt, offset))
            self._offset = self._estimate()
            self._candidate = None
            self.counters[f"{kind}_samples"] += 1
            return None
        if self._candidate is not None and abs(offset - self._candidate) <= tolerance:
            self._samples.clear()
            self._samples.append((rtt, self._candidate))
            self._samples.append((rtt, offset))
            self._offset = self._estimate()
            self._candidate = None
            self.epoch += 1
            self.counters["clock_jumps"] += 1
            self.counters[f"{kind}_samples"] += 1
            return None
        self._candidate = offset
        return self._refuse(kind, "offset_outlier")

    # --- mapping -------------------------------------------------------------------------------
    def to_detection_s(self, boot_s: float) -> float | None:
        """Detection-clock time of boot time ``boot_s`` (s), or None while not synced."""
        if self._offset is None:
            self.counters["unmapped"] += 1
            return None
        return boot_s + self._offset

    def map_boot_ms(self, time_boot_ms: int) -> float | None:
        """A message's ``time_boot_ms`` on the detection clock: unwraps it, watches it for a reboot,
        maps it (None while not synced, or when this very stamp revealed a reboot)."""
        boot_s = self.boot_seconds(time_boot_ms)
        self.observe_boot_s(boot_s)
        return self.to_detection_s(boot_s)
