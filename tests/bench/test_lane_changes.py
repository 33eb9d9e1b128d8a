"""bench.lane_changes: the scaled weave timings (--timing-scale) and a tiny run of that option."""

from __future__ import annotations

import inspect
import json

import numpy as np
import pytest

from bench import lane_changes
from bench.lane_changes import scaled_timing
from sitl.traffic.scenarios import weaving


def test_scale_one_is_section_63_and_the_weaving_scenarios_defaults():
    opts, within = scaled_timing(1.0)
    defaults = inspect.signature(weaving).parameters
    for name, value in opts.items():
        assert defaults[name].default == pytest.approx(value), name
    assert within == 15.0


def test_scaled_timings_stretch_dwell_gap_and_the_window():
    opts, within = scaled_timing(1.5)
    assert opts["back_after_s"] == pytest.approx(6.0)
    assert opts["right_at_s"] == pytest.approx(31.5 + 6.0 + 5.25)
    # the weave ends at 50.75 s: window to its end + 1.5 s, the abrupt change moved 5 s after it
    assert within == pytest.approx(50.75 + 1.5 - 31.5)
    assert opts["abrupt_at_s"] == pytest.approx(55.75)
    opts, within = scaled_timing(0.6)
    assert within == 15.0 and opts["abrupt_at_s"] == 50.0 and opts["back_after_s"] == pytest.approx(2.4)
    tr = weaving(3, heading_rad=0.0, dt_s=0.1, **opts)  # East: y is the lateral offset
    y = tr.pos[:, 1] - tr.pos[0, 1]

    def at(t: float) -> float:
        return float(y[int(np.argmin(np.abs(tr.t_s - t)))])

    # left 31.5-33.5 s, back at 33.9, right at 31.5 + 2.4 + 2.1 = 36.0 (ends 38.0), back at 38.4
    assert [at(x) for x in (31.0, 33.7, 35.95, 38.2, 41.0)] == pytest.approx([0.0, 3.5, 0.0, -3.5, 0.0],
                                                                             abs=0.05)
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match="timing_scale"):
            scaled_timing(bad)


def test_tiny_run_with_timing_scales_reports_a_row_per_scale_and_speed(capsys):
    rc = lane_changes.main(["--seeds", "1", "--normal", "1", "--timing-scale", "0.6,1.5"])
    assert rc == 0
    out = capsys.readouterr().out.strip().splitlines()
    last = json.loads(out[-1])
    rows = last["weaving"]
    assert [(r["timing_scale"], r["speed_mps"]) for r in rows] == [(0.6, 12.0), (0.6, 18.0), (1.5, 12.0),
                                                                   (1.5, 18.0)]
    assert [r["within_s"] for r in rows] == pytest.approx([15.0, 15.0, 20.75, 20.75])
    for r in rows:
        assert r["runs"] == 1 and 0.0 <= r["detection_rate"] <= 1.0
        assert r["latency_s"] is None or 0.0 <= r["latency_s"] <= r["within_s"]
    assert any("weaving x1.5" in line for line in out)
    with pytest.raises(SystemExit):
        lane_changes.main(["--timing-scale", "0"])
