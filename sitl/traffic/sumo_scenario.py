"""Make and run a SUMO scenario (an adapter: runs SUMO's programs), with the optional ``sumo`` extra.

SUMO (Eclipse SUMO, the open microscopic traffic simulator standing where the paper used S-Paramics)
ships its binaries in the ``eclipse-sumo`` PyPI package (the project's ``sumo`` extra); nothing is
downloaded. :func:`make_sumo_scenario` runs, in ``out_dir``:

1. ``netgenerate --grid`` (a ``grid`` x ``grid`` junction grid, ``block_m`` apart, ``lanes`` lanes each
   way, traffic lights guessed) -> ``grid.net.xml``;
2. SUMO's ``tools/randomTrips.py`` (``vehicles`` trips departing evenly over the first half of the
   run, seeded, validated into routes) -> ``trips.trips.xml``, ``routes.rou.xml``;
3. ``sumo`` with ``--fcd-output`` at ``step_s`` for ``duration_s`` (seeded) -> ``fcd.xml``,

and returns the FCD path, which sitl.traffic.sumo_fcd reads (``groundwatch-sitl run --traffic``).
Each program's failure raises :class:`SumoError` with its command and the end of its output.
References: SUMO documentation, "netgenerate", "Tools/Trip" (randomTrips.py), "FCDOutput".
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

__all__ = ["SumoError", "check_range", "make_sumo_scenario", "run_sumo_tool", "sumo_available", "sumo_env",
           "sumo_home"]

RUN_TIMEOUT_S = 300.0


class SumoError(RuntimeError):
    """SUMO is not installed, or one of its programs failed."""


def sumo_home() -> Path:
    """SUMO_HOME of the installed ``eclipse-sumo`` package; SumoError if it is not installed."""
    try:
        import sumo  # the eclipse-sumo wheel
    except ImportError:
        raise SumoError(
            "SUMO is not installed: install the sumo extra (pip install 'groundwatch[sumo]', "
            "which brings eclipse-sumo)"
        ) from None
    return Path(sumo.SUMO_HOME)


def sumo_available() -> bool:
    try:
        sumo_home()
    except SumoError:
        return False
    return True


def check_range(name: str, value, lo: float, hi: float, integer: bool = False):
    """``value`` if it is a finite number (an integer with ``integer``) in [lo, hi]; else a ValueError
    naming the field, the value and the range."""
    ok = isinstance(value, int) and not isinstance(value, bool) if integer else isinstance(value, int | float)
    if not ok or not math.isfinite(value) or not lo <= value <= hi:
        kind = "an integer" if integer else "a number"
        raise ValueError(f"{name}={value!r}: must be {kind} in [{lo}, {hi}]")
    return value


def sumo_env() -> dict[str, str]:
    """This process's environment with SUMO_HOME set to the installed SUMO."""
    return dict(os.environ, SUMO_HOME=str(sumo_home()))


def run_sumo_tool(cmd: list[str], cwd: Path, env: dict[str, str]) -> None:
    """Run one of SUMO's programs; SumoError with the command and the end of its output on failure."""
    try:
        proc = subprocess.run(
            cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S, check=False
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise SumoError(f"{' '.join(cmd)}: {exc}") from None
    if proc.returncode != 0:
        tail = (proc.stdout + proc.stderr).strip()[-800:]
        raise SumoError(f"{' '.join(cmd)}: exit {proc.returncode}: {tail}")


def make_sumo_scenario(
    out_dir: str | Path,
    *,
    grid: int = 3,
    block_m: float = 200.0,
    lanes: int = 2,
    vehicles: int = 20,
    duration_s: float = 60.0,
    step_s: float = 0.5,
    seed: int = 0,
) -> Path:
    """Generate a grid network, random trips and a SUMO run in ``out_dir``; return the FCD file's path."""
    check_range("grid", grid, 2, 30, integer=True)
    check_range("block_m", block_m, 20.0, 2000.0)
    check_range("lanes", lanes, 1, 4, integer=True)
    check_range("vehicles", vehicles, 1, 10000, integer=True)
    check_range("duration_s", duration_s, 1.0, 86400.0)
    check_range("step_s", step_s, 0.01, 10.0)
    check_range("seed", seed, 0, 2**31 - 1, integer=True)
    home = sumo_home()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, SUMO_HOME=str(home))
    net, trips, routes, fcd = "grid.net.xml", "trips.trips.xml", "routes.rou.xml", "fcd.xml"
    run_sumo_tool(
        [
            str(home / "bin" / "netgenerate"),
            "--grid",
            "--grid.number",
            str(grid),
            "--grid.length",
            str(block_m),
            "--default.lanenumber",
            str(lanes),
            "--tls.guess",
            "true",
            "--seed",
            str(seed),
            "-o",
            net,
        ],
        out,
        env,
    )
    window = duration_s / 2.0
    run_sumo_tool(
        [
            sys.executable,
            str(home / "tools" / "randomTrips.py"),
            "-n",
            net,
            "-o",
            trips,
            "-r",
            routes,
            "-b",
            "0",
            "-e",
            repr(window),
            "-p",
            repr(window / vehicles),
            "--seed",
            str(seed),
            "--validate",
        ],
        out,
        env,
    )
    run_sumo_tool(
        [
            str(home / "bin" / "sumo"),
            "-n",
            net,
            "-r",
            routes,
            "--fcd-output",
            fcd,
            "--step-length",
            repr(step_s),
            "--begin",
            "0",
            "--end",
            repr(float(duration_s)),
            "--seed",
            str(seed),
            "--no-step-log",
            "true",
        ],
        out,
        env,
    )
    path = out / fcd
    if not path.is_file():
        raise SumoError(f"sumo ran but wrote no {path}")
    return path
