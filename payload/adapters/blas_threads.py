"""One BLAS thread per process (adapter: the BLAS libraries numpy and scipy loaded, via threadpoolctl).

numpy's OpenBLAS starts a pool of one thread per core, and after a call that used the pool its
workers keep spinning, waiting for more work, for a while before they sleep (OpenBLAS
``THREAD_TIMEOUT``). The payload's and the ground link's matrices are small (stacks of 6 x 6 or
4 x 4, a few thousand at most), so the pool speeds nothing up, but the spinning counts as the
process's CPU whenever a core is idle: the payload's scans cost a third more CPU on a machine with
room to spare than on a saturated one (the spinners then lose the core to real work).

Measured (``/work/notes/session6/fuse.py``: 3 UAVs x 1,000 targets in one process, each UAV its
tracker and its fusion with hints, 40 scans, 2-core machine, nothing else running): 122.7 ms of CPU
per UAV-scan with OpenBLAS's default pool, 90.8 ms with one thread (``OPENBLAS_NUM_THREADS=1``), the
same fused tracks.

:func:`limit_blas_threads` caps every BLAS pool at ``threads`` at run time (threadpoolctl, so it
works whatever imported numpy first), unless the operator chose a size in the environment
(``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS`` or ``MKL_NUM_THREADS``), which is then left alone.
"""

from __future__ import annotations

import os

from threadpoolctl import threadpool_info, threadpool_limits

__all__ = ["BLAS_THREADS", "ENVIRONMENT_KEYS", "limit_blas_threads"]

BLAS_THREADS = 1
ENVIRONMENT_KEYS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def limit_blas_threads(threads: int = BLAS_THREADS) -> str:
    """Cap the BLAS thread pools at ``threads`` (module doc); returns what was done, for the log."""
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads={threads!r}: must be an integer >= 1")
    chosen = [f"{k}={os.environ[k]}" for k in ENVIRONMENT_KEYS if os.environ.get(k, "").strip()]
    if chosen:
        how = "as set in the environment (" + ", ".join(chosen) + ")"
    else:
        threadpool_limits(limits=threads, user_api="blas")
        how = f"limited to {threads}"
    pools = [f"{p['internal_api']} {p['num_threads']}" for p in threadpool_info() if p["user_api"] == "blas"]
    return f"BLAS threads {how}: " + (", ".join(pools) if pools else "no BLAS library loaded")
