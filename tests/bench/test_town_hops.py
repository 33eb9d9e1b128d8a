"""bench.town_hops: the clear-hop count on made-up tracks, and a tiny run's JSON."""

from __future__ import annotations

import json

import numpy as np

from bench.town_hops import STEP_SCANS, clear_hops, main


def _truth(K: int) -> np.ndarray:
    """Two vehicles 100 m apart driving East at 10 m/s (0.5 s scans): (K, 2, 2)."""
    x = 5.0 * np.arange(K)
    return np.stack([np.column_stack([x, np.zeros(K)]), np.column_stack([x, np.full(K, 100.0)])], axis=1)


def test_a_track_that_moves_to_another_vehicle_hops_once_one_that_stays_not_at_all():
    K = 6 * STEP_SCANS
    truth = _truth(K)
    stays = {k: truth[k, 0] + 2.0 for k in range(K)}
    jumps = {k: truth[k, 0 if k < 3 * STEP_SCANS else 1] + 2.0 for k in range(K)}
    hops, minutes = clear_hops({1: stays, 2: jumps}, truth)
    assert hops == 1
    assert minutes == 2 * (5 * STEP_SCANS * 0.5) / 60.0
    # a vehicle driving through another (both within FAR_M): an ambiguity, not a clear hop
    side = truth.copy()
    side[:, 1, 1] = 6.0
    near = {k: side[k, 0 if k < 3 * STEP_SCANS else 1] for k in range(K)}
    assert clear_hops({3: near}, side)[0] == 0


def test_tiny_run_reports_rates_per_sigma(capsys):
    assert main(["--vehicles", "40", "--duration", "20", "--sigma", "1,4"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(r["by_sigma"]) == {"1", "4"}
    for v in r["by_sigma"].values():
        assert v["local_ids"] >= 30 and v["fused_ids"] >= 30  # 40 vehicles, most tracked
        assert v["local_track_min"] > 0 and v["local_hops"] >= 0 and v["local_hops_per_track_min"] >= 0


def test_bad_arguments_are_refused(capsys):
    assert main(["--sigma", "x"]) == 2
    assert main(["--sigma", "0"]) == 2
    assert main(["--duration", "1"]) == 2
    assert "out of range" in capsys.readouterr().err
