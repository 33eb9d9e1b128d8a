"""payload.adapters.blas_threads: the BLAS pool capped at one thread unless the environment chose.

Each case runs in a fresh interpreter: a pool's size is the process's, and pytest's own must not
change under the other tests.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from payload.adapters.blas_threads import ENVIRONMENT_KEYS, limit_blas_threads

PROBE = """
import json
import numpy  # loaded first, as in the processes: the cap must work after the import
from threadpoolctl import threadpool_info
from payload.adapters.blas_threads import limit_blas_threads
before = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
line = limit_blas_threads()
after = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
print(json.dumps({"before": before, "after": after, "line": line}))
"""


def _probe(**env: str) -> dict:
    clean = {k: v for k, v in os.environ.items() if k not in ENVIRONMENT_KEYS}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**clean, **env}, capture_output=True,
                         text=True, timeout=60, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_the_pool_is_capped_at_one_thread() -> None:
    got = _probe()
    assert got["after"], "numpy loaded no BLAS library that threadpoolctl sees"
    assert got["after"] == [1] * len(got["after"])
    assert "limited to 1" in got["line"]


def test_a_size_chosen_in_the_environment_is_left_alone() -> None:
    got = _probe(OPENBLAS_NUM_THREADS="2")
    assert got["after"] == got["before"] == [2] * len(got["after"])
    assert "as set in the environment (OPENBLAS_NUM_THREADS=2)" in got["line"]


@pytest.mark.parametrize("threads", [0, -1, 1.0, True, "1"])
def test_a_bad_thread_count_is_refused(threads: object) -> None:
    with pytest.raises(ValueError, match="threads="):
        limit_blas_threads(threads)  # type: ignore[arg-type]
