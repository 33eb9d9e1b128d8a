"""The process-start number that keeps track ids unique across restarts (payload.tracking.ids).

A file ``boot`` in the state directory (the systemd unit's ``StateDirectory=``) holds the last start's
number as a decimal. Each start takes

    boot = later_of(previous + 1, clock)      clock = floor(wall time / 0.1 s) mod 2**24

(serial-number order modulo 2**24, RFC 1982) and writes it back atomically and durably (temporary file,
fsync, rename, fsync of the directory) before any id is handed out: a hybrid of a counter and the wall
clock (S. Kulkarni et al., "Logical physical clocks", OPODIS 2014). The counter keeps the numbers
increasing when the clock steps back; the clock keeps them increasing when the file is lost or torn: a
start whose number is the clock's tick or just ahead of it waits (at most 0.3 s) until the clock has
passed it, and one UAV's starts are sequential, so every earlier start's number is below the clock now.
Numbers repeat only after 2**24 tenths of a second (19.4 days) of a clock that is never set, or when the
file is lost while the wall clock is set back.

A state directory that cannot be written refuses the start (:class:`BootCounterError`): with no
memory of the last number, two starts in one tenth of a second or a clock set back would give two runs
the same ids. Without a state directory at all (a development run, ``process.state_directory = ""``)
the number is the clock alone and the note says so.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from payload.tracking.ids import MAX_BOOT

FILE_NAME = "boot"
TICK_S = 0.1
"""The clock's unit in the boot number (s)."""

__all__ = ["BootCounterError", "FILE_NAME", "TICK_S", "clock_boot", "later_boot", "next_boot"]

_HALF = (MAX_BOOT + 1) // 2


class BootCounterError(RuntimeError):
    """The state directory cannot keep the boot number: refusing to start (module docstring)."""


def clock_boot(wall_time_s: float) -> int:
    """``floor(wall_time_s / TICK_S) mod 2**24``."""
    return int(wall_time_s / TICK_S) & MAX_BOOT


def later_boot(a: int, b: int) -> int:
    """The later of two boot numbers in serial-number order modulo 2**24 (RFC 1982)."""
    return b if 0 < ((b - a) & MAX_BOOT) < _HALF else a


def next_boot(state_directory: Path | None) -> tuple[int, str]:
    """The boot number of this start and a note for the log (module docstring).

    Raises:
        BootCounterError: the state directory or its file cannot be read or written (names the path
            and the reason).
    """
    clock = clock_boot(time.time())
    if state_directory is None:
        return clock, "no state directory: boot number from the wall clock alone"
    path = state_directory / FILE_NAME
    previous: int | None = None
    why = "first start"
    try:
        text = path.read_text(encoding="ascii").strip()
        if text.isdigit() and int(text) <= MAX_BOOT:
            previous = int(text)
        else:
            why = f"{path} held {text[:20]!r}, not a boot number"
    except (FileNotFoundError, NotADirectoryError):
        pass  # a first start, or the directory lost: the clock is later than every earlier start
    except (OSError, UnicodeDecodeError) as exc:
        why = f"{path} unreadable ({exc})"
    boot = clock if previous is None else later_boot((previous + 1) & MAX_BOOT, clock)
    tmp = path.with_name(f".{FILE_NAME}.{os.getpid()}")
    try:
        state_directory.mkdir(parents=True, exist_ok=True)
        with open(tmp, "w", encoding="ascii") as fh:
            fh.write(f"{boot}\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        dir_fd = os.open(state_directory, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(dir_fd)  # the rename itself durable: a power cut now keeps the new number
        finally:
            os.close(dir_fd)
    except OSError as exc:
        raise BootCounterError(f"state directory {state_directory}: cannot write {path} ({exc}); "
                               "refusing to start: track ids could repeat an earlier run's") from exc
    lead = (boot - clock) & MAX_BOOT
    if lead <= 2:
        time.sleep((lead + 1) * TICK_S)  # the next start's clock is then later than this number
    if previous is None:
        return boot, f"boot {boot} from the wall clock ({why}; {path})"
    return boot, f"boot {boot} ({path})"
