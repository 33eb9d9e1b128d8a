"""Giving freed heap memory back to the system, so a long-running process's resident size stays flat
(adapter: glibc's ``malloc_trim`` via ctypes).

The payload handles, every scan, buffers of a few hundred KB (a 1,000-track batch is 256 KB on the
wire and ~290 KB as a (n, 6, 6) covariance array), allocated on zenoh's threads and on the loop's.
glibc serves blocks above its mmap threshold (128 KiB at first) with mmap, but its *dynamic*
threshold rises to the size of each such block freed, after which blocks of that size come from the
heaps (one arena per thread) and stay there when freed: a momentary backlog (a stalled loop with a
few dozen batches queued) leaves the heaps grown, and the resident size steps up and stays although
nothing is leaked (bench.load measured 224-229 -> 241-270 MB over 10 minutes at 1,000 vehicles).

:func:`trim` (``malloc_trim(0)``, which also releases free pages inside the heaps) gives that memory
back; the payload calls it once per status interval. Pinning the mmap threshold instead (every big
buffer mmapped and unmapped) keeps the size flat too but costs a page fault per 4 KiB of every buffer:
+13 ms of system time per 1,000-vehicle scan, measured; one trim a second costs well under 1 ms.
A no-op (False) where the C library is not glibc.
"""

from __future__ import annotations

import ctypes
import ctypes.util

__all__ = ["trim"]

_libc: ctypes.CDLL | None | bool = None


def _glibc() -> ctypes.CDLL | None:
    global _libc
    if _libc is None:
        try:
            lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            _libc = lib if hasattr(lib, "malloc_trim") else False
        except OSError:
            _libc = False
    return _libc or None


def trim() -> bool:
    """Give the heaps' free memory back to the system (``malloc_trim(0)``); True if any was."""
    lib = _glibc()
    return bool(lib is not None and lib.malloc_trim(0))
