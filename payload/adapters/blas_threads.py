"""One BLAS thread per process (adapter: the BLAS libraries numpy and scipy loaded, via threadpoolctl).

numpy's OpenBLAS starts a pool of one thread per core, and after a call that used the pool its
workers keep spinning, waiting for more work, for a while before they sleep (OpenBLAS
``THREAD_TIMEOUT``). The payload's matrices are small (stacks of 6 x 6 or 4 x 4, a few thousand
at most), so the pool speeds nothing up there, and its spinning is CPU the process is charged for
whenever a core is idle. The ground link's largest product is larger (the weave rival's windows x
46 samples against 1,488 templates, groundlink.behaviours.features) and was not measured with and
without the pool; capped, it keeps up with 1,000 tracks at real time (bench.load) and leaves the
other core to the payloads it shares a machine with in the tests and the demo.

Measured (2026-12-23, 2-core machine, nothing else running): in process (3 UAVs x 1,000 targets,
each UAV its tracker and its fusion with hints, 40 scans; alternate runs) 83.2 and 90.7 ms of CPU a
UAV-scan with OpenBLAS's default pool, 76.0 and 77.8 with one thread (``OPENBLAS_NUM_THREADS=1``),
the same fused tracks. In ``python -m bench.load --speedup 1 --sim-minutes 5`` with one payload
given ``OPENBLAS_NUM_THREADS=2`` and its two peers the cap, in the same run: 174 ms a scan against
166 and 185, within the payloads' spread: not measurable there.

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
