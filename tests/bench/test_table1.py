"""bench.table1: the paper's Table 1 claims hold on a few seeds, and the output contract is kept."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench import table1


@pytest.fixture(scope="module")
def figures() -> dict:
    return table1.run(seeds=4, sigma_m=0.9)["figures"]


def test_fusion_beats_each_tracker(figures):
    ci = np.array(figures["ci_mean"])
    assert np.all(ci < np.array(figures["kf1_mean"]))
    assert np.all(ci < np.array(figures["kf2_mean"]))


def test_smoothing_at_most_055_of_uav1_tracker(figures):
    ratio = np.array(figures["smoothed_mean"]) / np.array(figures["kf1_mean"])
    assert np.all(ratio <= 0.55), ratio


def test_errors_of_the_papers_order(figures):
    # the paper reports 3.5 m mean per axis for one tracker: a broken conversion or filter is far off
    assert np.all((np.array(figures["kf1_mean"]) > 1.0) & (np.array(figures["kf1_mean"]) < 6.0))


def test_tracker_nees_near_its_dimension(figures):
    # six-state NEES averages 6 for a consistent filter; 4 seeds leave a wide but meaningful band
    assert 4.0 < figures["nees_mean"] < 8.5
    assert 0.0 <= figures["nees_in_bounds"] <= 1.0


def test_main_prints_table_png_and_json_last(tmp_path, capsys):
    assert table1.main(["--seeds", "2", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0].startswith("Table 1 side by side")
    last = json.loads(out[-1])
    for key in ("kf1_mean", "kf1_max", "kf2_mean", "kf2_max", "ci_mean", "ci_max", "smoothed_mean",
                "smoothed_max"):
        assert len(last[key]) == 2 and all(v > 0 for v in last[key])
    assert last["seeds"] == 2 and isinstance(last["nees_mean"], float)
    assert (tmp_path / "table1_trajectory.png").stat().st_size > 10_000


def test_ground_conversion_tightens_every_row_and_names_itself():
    # the ground constraint conditions each detection on the target's height: errors fall in every row
    ground = table1.run(seeds=4, sigma_m=0.9, conversion="ground")["figures"]
    paper = table1.run(seeds=4, sigma_m=0.9)["figures"]
    assert ground["conversion"] == "ground" and paper["conversion"] == "paper"
    for key in ("kf1_mean", "kf2_mean", "ci_mean", "smoothed_mean"):
        assert np.all(np.array(ground[key]) < np.array(paper[key])), key


def test_ground_measurements_refuses_an_unknown_conversion():
    _, series = table1.paper_measurements(seed=0, n_uavs=1)
    with pytest.raises(ValueError, match="conversion='flat'"):
        table1.ground_measurements(series, "flat")
