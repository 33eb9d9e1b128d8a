"""The process-start counter that keeps track ids unique across restarts (payload.tracking.ids).

A file ``boot`` in the state directory (the systemd unit's ``StateDirectory=``) holds the last
counter as a decimal number; each start reads it, adds one modulo 2**16 and writes it back
atomically (temporary file, fsync, rename) before any id is handed out.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from payload.tracking.ids import MAX_BOOT

FILE_NAME = "boot"


def next_boot(state_directory: Path | None) -> tuple[int, str]:
    """The boot counter for this run and a note for the log.

    Without a directory, or when it cannot be written, the counter comes from the wall clock
    (seconds modulo 2**16: unique across restarts more than a second apart, unless 18 h apart to the
    second) and the note says why.
    """
    if state_directory is None:
        return int(time.time()) & MAX_BOOT, "no state directory: boot number from the wall clock"
    path = state_directory / FILE_NAME
    previous = -1
    try:
        text = path.read_text(encoding="ascii").strip()
        previous = int(text) if text.isdigit() else -1
    except FileNotFoundError:
        pass
    except OSError as exc:
        return int(time.time()) & MAX_BOOT, f"cannot read {path} ({exc}): boot number from the wall clock"
    boot = (previous + 1) & MAX_BOOT
    tmp = path.with_name(f".{FILE_NAME}.{os.getpid()}")
    try:
        state_directory.mkdir(parents=True, exist_ok=True)
        with open(tmp, "w", encoding="ascii") as fh:
            fh.write(f"{boot}\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        return int(time.time()) & MAX_BOOT, f"cannot write {path} ({exc}): boot number from the wall clock"
    return boot, f"boot {boot} ({path})"
