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


def test_ids_per_vehicle_counts_the_tracks_each_vehicle_was_given():
    from bench.town_hops import ids_per_vehicle

    K = 6 * STEP_SCANS
    truth = _truth(K)
    first = {k: truth[k, 0] + 1.0 for k in range(3 * STEP_SCANS)}  # vehicle 0's first track, then lost
    second = {k: truth[k, 0] - 1.0 for k in range(3 * STEP_SCANS, K)}  # and a new one on it
    whole = {k: truth[k, 1] for k in range(K)}  # vehicle 1: one track throughout
    assert ids_per_vehicle({1: first, 2: second, 3: whole}, truth) == 1.5
    far = {k: truth[k, 1] + 50.0 for k in range(K)}  # near no vehicle: given to none
    assert ids_per_vehicle({3: whole, 4: far}, truth) == 1.0


def test_sumo_truth_and_a_run_on_it(tmp_path):
    from bench.town_hops import ABSENT_M, T, run, sumo_truth

    t = np.arange(0.0, 30.0, T)
    truth, lo, hi = sumo_truth("grid", 0, 12, t, str(tmp_path))
    assert truth.shape[0] == len(t) and truth.shape[1] >= 12
    on_road = truth[..., 0] < ABSENT_M / 2
    assert on_road.sum(axis=1).min() >= 10  # the vehicles SUMO keeps on the roads at every scan
    assert np.all(lo < hi) and np.all(truth[on_road] >= lo - 1e-9) and np.all(truth[on_road] <= hi + 1e-9)
    r = run(12, 30.0, 1.0, 2, 0, (truth, lo, hi))
    assert r["local_ids"] >= 8 and r["local_hops_per_track_min"] is not None
    assert 1.0 <= r["local_ids_per_vehicle"] <= 3.0
