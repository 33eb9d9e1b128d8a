"""Lane changes and weaving through the real estimation chain (issue 3; ERRATA point 10).

Two UAVs on the paper's orbits measure the vehicle, Kalman per UAV, CI fusion, RTS smoothing
(bench.lane_changes.estimate, the chain of bench.table1), then groundlink.recognition.recognise with
the smoothed states and covariances. What holds today: no false worrying alert on straight driving at
the paper's noise, and the right lane-change direction at a fifth of it. The weaving at the paper's noise
is not asserted: ``python -m bench.lane_changes --limit`` measures the whole weave's ideal matched-filter
SNR in the smoothed track at ~2.7 (positions) to ~3.0 (with velocities and accelerations), below what
95% detection at a low false-alarm rate needs (see the issue 3 report).
"""

from __future__ import annotations

import numpy as np
import pytest

from bench.lane_changes import weaving_runs, worrying_times
from groundlink.maths.modes import LEFT_LANE_CHANGE, RIGHT_LANE_CHANGE
from groundlink.recognition import recognise

NO_CHANGES = {"left_at_s": 1e3, "right_at_s": 1e3, "abrupt_at_s": None}  # changes after the end: none


@pytest.mark.parametrize("speed", [12.0, 18.0])
def test_straight_driving_at_the_papers_noise_raises_no_worrying_alert(speed):
    _, est = weaving_runs(6, speed, first_seed=100, **NO_CHANGES)
    for i in range(6):
        rec = recognise(est.t_s, est.xy[i], "default", "default", est.states[i], est.covs[i])
        assert worrying_times(rec, est.t_s).size == 0
        assert not np.isin(rec.modes, [LEFT_LANE_CHANGE, RIGHT_LANE_CHANGE]).any()


@pytest.mark.parametrize(("direction", "mode", "other"), [("left", LEFT_LANE_CHANGE, RIGHT_LANE_CHANGE),
                                                          ("right", RIGHT_LANE_CHANGE, LEFT_LANE_CHANGE)])
def test_lane_change_direction_through_the_chain_at_a_fifth_of_the_papers_noise(direction, mode, other):
    n = 8
    _, est = weaving_runs(n, 12.0, first_seed=200, noise_scale=0.2, left_at_s=1e3, right_at_s=1e3,
                          abrupt_at_s=30.0, abrupt_s=2.0, abrupt_direction=direction)
    seen = only_wrong = 0
    for i in range(n):
        m = recognise(est.t_s, est.xy[i], "default", "default", est.states[i], est.covs[i]).modes
        seen += bool((m == mode).any())
        only_wrong += bool((m == other).any() and not (m == mode).any())
        assert not np.isin(m[est.t_s < 25.0], [LEFT_LANE_CHANGE, RIGHT_LANE_CHANGE]).any()  # before it: none
    assert seen >= 5
    assert only_wrong == 0
