"""Make tests/data/classify_small.csv, the fixture of tests/groundlink/test_classify.py, and its expected
outputs (``classify_small.modes.csv``, ``classify_small.alerts.jsonl``: the ``paper`` profile and library,
``--sigma-m 6``).

    .venv/bin/python -m tests.data.make_classify_small        # rewrites the three files

Two tracks, seeded: ``weaver`` (Section 6.3's weaving at 5 m/s, where the paper's 0.8 rad/s yaw-rate
threshold can see lane changes; positions with 0.1 m noise and a ``sigma`` column of 0.1) and ``car`` (an
ordinary drive, 2 m noise, empty ``sigma`` cells: the default applies; a 1 s gap bridged and a 6 s gap
that splits the track). Times jittered by up to 20 ms, written with 3 decimals; a few rows out of order;
an ignored ``note`` column; and six bad rows (see BAD_LINES, their line numbers and reasons).
Regenerate the expected outputs only after checking that a change of the chain is meant.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from sitl.traffic.scenarios import normal_drive, weaving

HERE = Path(__file__).parent
CSV = HERE / "classify_small.csv"
MODES = HERE / "classify_small.modes.csv"
ALERTS = HERE / "classify_small.alerts.jsonl"
BAD = [  # (text, reason fragment); inserted at fixed data positions below
    ("weaver,abc,1.0,2.0,0.3,x", "t='abc': not a number"),
    ("car,12.0,5.0", "3 fields, the header has 6"),
    (",13.0,1.0,2.0,,x", "track_id: empty"),
    ("car,14.0,nan,3.0,,x", "x='nan': not finite"),
    ("weaver,20.0,1.0,1.0,-1,x", "sigma=-1.0: a standard deviation must be > 0"),
]
SIGMA_M = 6.0  # m/s^2: a filter that follows the weave (at 0.9 the paper's classifier is blind, ERRATA 10)
DUPLICATE_OF = 40  # a copy of this data row of `car`, 0.1 s later: refused as too close


def rows() -> list[str]:
    rng = np.random.default_rng(2024)
    out = []
    w = weaving(3, speed_mps=5.0)
    pw = w.pos + rng.normal(0, 0.1, w.pos.shape)
    for t, (x, y) in zip(w.t_s, pw, strict=True):
        out.append(f"weaver,{t + rng.uniform(-0.02, 0.02):.3f},{x:.3f},{y:.3f},0.1,w")
    c = normal_drive(5, duration_s=90.0, max_speed_mps=12.0)
    pc = c.pos + rng.normal(0, 2.0, c.pos.shape)
    car = []
    for k, (t, (x, y)) in enumerate(zip(c.t_s, pc, strict=True)):
        if k in (60, 61) or 100 <= k < 112:  # 1.5 s bridged, 6.5 s splits
            continue
        car.append(f"car,{t + rng.uniform(-0.02, 0.02):.3f},{x:.3f},{y:.3f},,c")
    dup = car[DUPLICATE_OF].split(",")
    dup[1] = f"{float(dup[1]) + 0.1:.3f}"
    car.insert(DUPLICATE_OF + 1, ",".join(dup))
    car[10], car[11] = car[11], car[10]  # out of order
    merged = []
    for i in range(max(len(out), len(car))):  # interleave the tracks as a recorder would
        merged += [r[i] for r in (out, car) if i < len(r)]
    for j, (text, _) in enumerate(BAD):
        merged.insert(15 + 37 * j, text)
    return merged


def main() -> int:
    lines = ["track_id,t,x,y,sigma,note"] + rows()
    CSV.write_text("\n".join(lines) + "\n", encoding="utf-8")
    cmd = [sys.executable, "-m", "groundlink.classify", "--input", str(CSV), "--output", str(MODES),
           "--alerts", str(ALERTS), "--profile", "paper", "--behaviours", "paper", "--sigma-m", str(SIGMA_M),
           "--quiet"]
    return subprocess.call(cmd)


if __name__ == "__main__":
    raise SystemExit(main())
