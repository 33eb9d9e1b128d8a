"""The simulation clock: sim time runs ``speedup`` times faster than the wall clock, or is stepped.

Sim time ``t_s`` is seconds since the emulated autopilot booted:
``t_s = start_s + speedup * (wall_monotonic - wall_at_start)`` (free-running), or advanced only by
:meth:`SimClock.step` / :meth:`SimClock.set` (manual, for tests). Every timestamp the emulated
vehicle emits comes from here: ``time_boot_ms``, ``time_usec`` (since boot, as ArduPilot's
``AP_HAL::micros64()``), TIMESYNC nanoseconds, and SYSTEM_TIME's ``time_unix_usec`` =
``unix_at_boot_s + t_s`` (DESIGN.md "Time": algorithms take time from message timestamps; a
speeded-up run and a replay then give the same answer).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable


class SimClock:
    """Sim time since boot in seconds; thread-safe to read from any thread.

    ``speedup`` > 0 scales the wall clock; ``manual=True`` freezes time between :meth:`step` calls.
    ``unix_at_boot_s`` is the UNIX time of sim time 0 (default: the wall clock when constructed,
    rounded down to a whole second). ``wall`` is the monotonic wall-clock source (injectable).
    """

    def __init__(
        self,
        speedup: float = 1.0,
        start_s: float = 0.0,
        manual: bool = False,
        unix_at_boot_s: float | None = None,
        wall: Callable[[], float] = time.monotonic,
    ):
        speedup = float(speedup)
        if not math.isfinite(speedup) or speedup <= 0.0:
            raise ValueError(f"speedup={speedup!r}: must be a finite number > 0")
        start_s = float(start_s)
        if not math.isfinite(start_s) or start_s < 0.0:
            raise ValueError(f"start_s={start_s!r}: must be a finite number >= 0 (seconds since boot)")
        if unix_at_boot_s is None:
            unix_at_boot_s = float(math.floor(time.time()))
        elif not math.isfinite(float(unix_at_boot_s)) or float(unix_at_boot_s) < 0.0:
            raise ValueError(f"unix_at_boot_s={unix_at_boot_s!r}: must be a finite UNIX time >= 0")
        self.speedup = speedup
        self.manual = bool(manual)
        self.unix_at_boot_s = float(unix_at_boot_s)
        self._wall = wall
        self._lock = threading.Lock()
        self._start_s = start_s
        self._wall0 = wall()

    # --- reading -------------------------------------------------------------------------------
    def now_s(self) -> float:
        """Sim seconds since boot."""
        if self.manual:
            return self._start_s
        with self._lock:
            return self._start_s + self.speedup * (self._wall() - self._wall0)

    def time_boot_ms(self, t_s: float | None = None) -> int:
        """``time_boot_ms`` (uint32, wraps at 2**32) at sim time ``t_s`` (default now)."""
        t = self.now_s() if t_s is None else t_s
        # truncated, as ArduPilot's millis(); the 1e-6 absorbs the float error of k / 1000
        return int(math.floor(t * 1e3 + 1e-6)) & 0xFFFFFFFF

    def time_usec(self, t_s: float | None = None) -> int:
        """Microseconds since boot at ``t_s`` (default now), to the nearest microsecond."""
        t = self.now_s() if t_s is None else t_s
        return int(round(t * 1e6))

    def time_ns(self, t_s: float | None = None) -> int:
        """Nanoseconds since boot at ``t_s`` (default now), the TIMESYNC time base."""
        t = self.now_s() if t_s is None else t_s
        return int(round(t * 1e9))

    def unix_usec(self, t_s: float | None = None) -> int:
        """UNIX epoch microseconds at ``t_s`` (default now), SYSTEM_TIME ``time_unix_usec``."""
        t = self.now_s() if t_s is None else t_s
        return int(round((self.unix_at_boot_s + t) * 1e6))

    @staticmethod
    def quantise_ms(t_s: float) -> float:
        """``t_s`` truncated to a whole millisecond, the resolution of ``time_boot_ms``: a state
        computed at this time is exactly the state at the time it is stamped with."""
        return math.floor(t_s * 1e3 + 1e-6) / 1e3

    def wall_s_until(self, t_s: float) -> float:
        """Wall seconds until sim time ``t_s`` arrives (0 if past; ``inf`` on a manual clock)."""
        dt = t_s - self.now_s()
        if dt <= 0.0:
            return 0.0
        return math.inf if self.manual else dt / self.speedup

    # --- driving -------------------------------------------------------------------------------
    def step(self, dt_s: float) -> float:
        """Advance a manual clock by ``dt_s`` >= 0 sim seconds; returns the new time."""
        dt_s = float(dt_s)
        if not self.manual:
            raise ValueError("step: the clock is free-running (manual=False); only a manual clock steps")
        if not math.isfinite(dt_s) or dt_s < 0.0:
            raise ValueError(f"dt_s={dt_s!r}: must be a finite number >= 0 (time never runs back)")
        with self._lock:
            self._start_s += dt_s
            return self._start_s

    def set(self, t_s: float) -> None:
        """Move a manual clock to ``t_s`` (not earlier than now)."""
        self.step(float(t_s) - self.now_s())
