"""glibc heap settings that keep a long-running process's resident memory flat (adapter: libc via ctypes).

The payload handles, every scan, buffers of a few hundred KB (a 1,000-track batch is 256 KB on the
wire and ~290 KB as a (n, 6, 6) covariance array), allocated on zenoh's threads and on the loop's.
glibc serves blocks above ``M_MMAP_THRESHOLD`` (128 KiB) with mmap and gives them back on free, but
its *dynamic* threshold rises to the size of each such block freed, after which blocks of that size
come from the heaps (one arena per thread): a momentary backlog (a stalled loop with a few dozen
batches queued) then leaves the heaps grown, and the resident size steps up and stays there although
nothing is leaked.

:func:`fix_mmap_threshold` pins the threshold (``mallopt(M_MMAP_THRESHOLD, 128 KiB)`` also turns the
dynamic adjustment off), so large buffers always go back to the system when freed; :func:`trim`
(``malloc_trim(0)``) returns the heaps' free pages. Both are no-ops (False) where the C library is
not glibc.

Measured (bench.load, 1,000 vehicles, 3 UAVs, 10 sim min at x2): without either, payload RSS
224-229 -> 241-270 MB; with :func:`trim` once a second only, 224-272 MB up and down; with both,
213-238 -> 213-225 MB, flat. The price of the pinned threshold is a page fault per 4 KiB of every big
buffer: +13 ms of system time per 1,000-vehicle scan in an in-process replay (44.6 -> 58.2 ms), i.e.
+0.026 of a core at the sensor's 2 Hz.
"""

from __future__ import annotations

import ctypes
import ctypes.util

__all__ = ["MMAP_THRESHOLD_BYTES", "fix_mmap_threshold", "trim"]

M_MMAP_THRESHOLD = -3  # glibc malloc.h
MMAP_THRESHOLD_BYTES = 128 * 1024  # glibc's default, kept fixed

_libc: ctypes.CDLL | None | bool = None


def _glibc() -> ctypes.CDLL | None:
    global _libc
    if _libc is None:
        try:
            lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            _libc = lib if hasattr(lib, "mallopt") and hasattr(lib, "malloc_trim") else False
        except OSError:
            _libc = False
    return _libc or None


def fix_mmap_threshold(threshold_bytes: int = MMAP_THRESHOLD_BYTES) -> bool:
    """Pin glibc's mmap threshold at ``threshold_bytes`` (module doc); True if applied."""
    if isinstance(threshold_bytes, bool) or not isinstance(threshold_bytes, int) or not (
            4096 <= threshold_bytes <= 32 * 1024 * 1024):
        raise ValueError(f"threshold_bytes={threshold_bytes!r}: must be an integer in 4096..33554432")
    lib = _glibc()
    return bool(lib is not None and lib.mallopt(M_MMAP_THRESHOLD, threshold_bytes) == 1)


def trim() -> bool:
    """Give the heaps' free memory back to the system (``malloc_trim(0)``); True if any was."""
    lib = _glibc()
    return bool(lib is not None and lib.malloc_trim(0))
