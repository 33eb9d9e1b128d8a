"""Tests of payload.adapters.heap (glibc's mmap threshold pinned, heaps trimmed)."""

from __future__ import annotations

import json
import platform
import subprocess
import sys

import pytest

from payload.adapters import heap

GLIBC = platform.libc_ver()[0] == "glibc"

# A backlog in a child process: a 4 MB buffer freed (glibc's dynamic threshold rises to it), then 400
# buffers of 256 KB alive at once and freed, all but the newest (which pins the heap's top). Prints
# the resident kB kept afterwards, then after heap.trim().
_CHILD = """
import json, sys
from payload.adapters import heap
def rss_kb():
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
if sys.argv[1] == "fixed":
    heap.fix_mmap_threshold()
big = bytearray(4 * 1024 * 1024)
del big
before = rss_kb()
blocks = [bytearray(256 * 1024) for _ in range(400)]
last = blocks[-1]
del blocks
kept = rss_kb() - before
heap.trim()
print(json.dumps([kept, rss_kb() - before]))
"""


def _kept_kb(mode: str) -> list[int]:
    out = subprocess.run([sys.executable, "-c", _CHILD, mode], capture_output=True, text=True, timeout=60,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_refuses_a_threshold_out_of_range_naming_the_value():
    for bad in (0, 100, 64 * 1024 * 1024, 1.5, "128k", True):
        with pytest.raises(ValueError, match="threshold_bytes"):
            heap.fix_mmap_threshold(bad)


@pytest.mark.skipif(not GLIBC, reason="glibc only: elsewhere the functions are no-ops")
def test_freed_big_buffers_go_back_with_the_threshold_pinned_or_a_trim():
    assert heap.fix_mmap_threshold() is True
    (kept_default, trimmed_default), (kept_fixed, _) = _kept_kb("default"), _kept_kb("fixed")
    assert kept_default > 50_000  # glibc's dynamic threshold: ~100 MB freed but kept in the heap ...
    assert trimmed_default < 5_000  # ... until a trim
    assert kept_fixed < 5_000  # pinned: each buffer was mmapped and went back when freed
