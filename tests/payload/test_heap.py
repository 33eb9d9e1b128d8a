"""Tests of payload.adapters.heap (freed heap memory given back to the system)."""

from __future__ import annotations

import json
import platform
import subprocess
import sys

import pytest

GLIBC = platform.libc_ver()[0] == "glibc"

# A backlog in a child process: a 4 MB buffer freed (glibc's dynamic mmap threshold rises to it),
# then 400 buffers of 256 KB alive at once and freed, all but the newest (which pins the heap's top).
# Prints the resident kB kept afterwards, then after heap.trim().
_CHILD = """
import json
from payload.adapters import heap
def rss_kb():
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
big = bytearray(4 * 1024 * 1024)
del big
before = rss_kb()
blocks = [bytearray(256 * 1024) for _ in range(400)]
last = blocks[-1]
del blocks
kept = rss_kb() - before
trimmed = heap.trim()
print(json.dumps([kept, rss_kb() - before, trimmed]))
"""


@pytest.mark.skipif(not GLIBC, reason="glibc only: elsewhere trim() is a no-op")
def test_trim_gives_a_backlog_s_freed_buffers_back():
    out = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True, timeout=60,
                         check=True)
    kept, after_trim, trimmed = json.loads(out.stdout.strip().splitlines()[-1])
    assert kept > 50_000  # without it: ~100 MB freed but kept in the heap
    assert trimmed is True and after_trim < 5_000  # given back
