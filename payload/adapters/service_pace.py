"""The cadence of a service's main loop: the systemd watchdog ping and the periodic status line.

Shared by the payload and the ground link (payload.app, groundlink.app): after each pass of its loop a
process calls :meth:`ServicePace.tick`, which pings the watchdog every ``WatchdogSec / 2`` (the
notifier's interval), and every ``status_interval_s`` logs the status line and hands its first 200
characters to systemd (``STATUS=``). The longest pass since the previous status line is kept in
:attr:`ServicePace.loop_max_s`, so a stall shows on the status line. Wall clock only: this is process
supervision, not an algorithm.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from payload.adapters.sd_notify import Notifier

__all__ = ["ServicePace"]


class ServicePace:
    """Watchdog and status timing of one loop (module docstring)."""

    def __init__(self, notifier: Notifier, wall: Callable[[], float], status_interval_s: float,
                 log: logging.Logger) -> None:
        self.notifier, self.wall, self.log = notifier, wall, log
        self.status_interval_s = status_interval_s
        self.loop_max_s = 0.0
        self._last: float | None = None
        self._next_status: float | None = None
        self._next_watchdog: float | None = None

    def start(self) -> None:
        """The loop begins now: the first status line one interval later, the watchdog at once."""
        now = self.wall()
        self._last, self._next_watchdog = now, now
        self._next_status = now + self.status_interval_s

    def tick(self, status_line: Callable[[], str]) -> bool:
        """After one pass: ping the watchdog when due; log and publish ``status_line()`` when due
        (True then)."""
        if self._last is None:
            self.start()
        now = self.wall()
        self.loop_max_s = max(self.loop_max_s, now - self._last)
        self._last = now
        wd = self.notifier.watchdog_interval_s
        if wd is not None and now >= self._next_watchdog:
            self.notifier.watchdog()
            self._next_watchdog = now + wd
        if now < self._next_status:
            return False
        line = status_line()
        self.log.info("status: %s", line)
        self.notifier.status(line[:200])
        self._next_status = now + self.status_interval_s
        self.loop_max_s = 0.0
        return True
