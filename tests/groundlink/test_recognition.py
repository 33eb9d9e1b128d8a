"""The recognition chain from positions onward (groundlink.recognition.recognise)."""

from __future__ import annotations

import numpy as np
import pytest

from groundlink.recognition import recognise
from tests.groundlink.synthetic import road_truth, smoothed_estimate

DT = 0.5
T = np.arange(0, 70, DT)
# Section 6.3: left lane change at 31.5 s and back 4 s later, right at 39 s and back 4 s later, then an
# abrupt right-left near 50 s
WEAVING = [(31.5, 2.5, 3.5), (35.5, 2.5, -3.5), (39, 2.5, -3.5), (43, 2.5, 3.5),
           (48, 1.5, -3.5), (50, 1.5, 3.5)]


def _worrying(rec, k0: int = 0, k1: int | None = None) -> set[str]:
    return {r.name for per in rec.raised[k0:k1] for r in per if r.level == "worrying"}


def test_result_shapes_and_names():
    tr = road_truth(T, 10.0, heading_rad=0.2)
    rec = recognise(T, tr.xy[0], "paper", "paper")
    assert rec.modes.shape == T.shape and len(rec.symbols) == T.size and len(rec.raised) == T.size
    assert rec.symbols[:3] == "..." and set(rec.symbols[3:]) <= set("012345678")
    with pytest.raises(ValueError):
        recognise(T, tr.xy[0][:-1])


def test_default_chain_flags_weaving_and_not_normal_driving_at_low_noise():
    """sigma_meas 0.7 m at 2 Hz through Kalman + RTS: smoothed error ~0.25 m."""
    rng = np.random.default_rng(11)
    n = 10
    tr = road_truth(T, rng.uniform(5, 15, n), lane_changes=WEAVING, heading_rad=rng.uniform(0, 2 * np.pi, n))
    est = smoothed_estimate(tr, 0.7, rng)
    flagged = sum("weaving" in _worrying(recognise(T, est.xy[i], "default", "default", est.state[i], est.cov),
                                         60, 120) for i in range(n))
    assert flagged >= 8
    tn = np.arange(0, 200, DT)
    normal = [(40, 4.0, 3.5), (120, 5.0, -3.5), (132, 5.0, 3.5)]  # a lane change, later an overtake
    trn = road_truth(tn, rng.uniform(5, 20, n), lane_changes=normal, heading_rad=rng.uniform(0, 2 * np.pi, n))
    en = smoothed_estimate(trn, 0.7, rng)
    alarms = [_worrying(recognise(tn, en.xy[i], "default", "default", en.state[i], en.cov)) for i in range(n)]
    # the default's weaving is the joint weave test (weave_z: template and noise model of the
    # project's chain at the paper's noise, groundlink.maths.weave) sees this test smoother's response to a
    # 5 s lane change at 19 m/s as a ~2.7 m wiggle in 2 of the 10 drives (the real chain at 0.3 of the
    # paper's noise raises nothing: tests/groundlink/test_lateral_detection.py)
    assert all(a <= {"weaving"} for a in alarms)
    assert sum(bool(a) for a in alarms) <= 2


def test_paper_chain_is_blind_on_smoothed_tracks_and_fires_on_noise_without_smoothing():
    """ERRATA 10 measured: 0.8 rad/s is not reached by a smoothed lane change, but is by filter noise."""
    rng = np.random.default_rng(12)
    n = 5
    tr = road_truth(T, np.full(n, 8.0), lane_changes=WEAVING, heading_rad=rng.uniform(0, 2 * np.pi, n))
    smoothed = smoothed_estimate(tr, 5.0, rng)
    assert all(not _worrying(recognise(T, smoothed.xy[i], "paper", "paper")) for i in range(n))
    straight = road_truth(T, np.full(n, 8.0), heading_rad=rng.uniform(0, 2 * np.pi, n))
    filtered = smoothed_estimate(straight, 5.0, rng, smooth=False)
    assert all("weaving" in _worrying(recognise(T, filtered.xy[i], "paper", "paper")) for i in range(n))
