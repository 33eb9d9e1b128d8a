"""bench.groundlink_throughput: a tiny run keeps the output contract (no speed asserted)."""

from __future__ import annotations

import json

import pytest

from bench import groundlink_throughput as gt


def test_tiny_run_prints_a_table_and_the_json_last_line(capsys):
    assert gt.main(["--tracks", "2", "--ages-min", "0.2", "0.4", "--measure-s", "3", "--concurrent", "3",
                    "--concurrent-age-min", "0.2", "--concurrent-measure-s", "2"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    last = json.loads(out[-1])
    assert set(last) >= {"ms_per_estimate", "tracks_per_core_at_2hz", "by_age_min"}
    ms = last["ms_per_estimate"]
    # ms_per_estimate is printed to 1 us: at ~0.08 ms that alone is up to 0.6 % of the rate derived from it
    assert ms > 0 and last["tracks_per_core_at_2hz"] == pytest.approx(1000 / (2 * ms), rel=0.5e-3 / ms + 1e-3)
    assert set(last["by_age_min"]) == {"0.2", "0.4"}
    assert last["by_age_min"]["0.4"]["estimates"] >= 2 * 6  # 2 tracks, 3 s at 2 Hz timed
    assert last["by_age_min"]["0.4"]["kept_samples"] > last["by_age_min"]["0.2"]["kept_samples"]
    assert set(last["concurrent"]) == {"3"} and last["concurrent"]["3"]["identical"] is True


def test_bad_arguments_are_refused():
    with pytest.raises(SystemExit):
        gt.main(["--tracks", "0"])
