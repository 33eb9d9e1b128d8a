"""bench.recognition: the figures' arithmetic, and a tiny run keeping the output contract."""

from __future__ import annotations

import json

import pytest

from bench import recognition
from bench.recognition import RunResult, figures


def _run(kind, label, alerts_paper, alerts_default, hours=65 / 3600):
    return RunResult(kind, label, 0, hours, {"paper": alerts_paper, "default": alerts_default})


def test_figures_count_detections_in_the_window_latency_and_alarms_per_hour():
    w = "worrying"
    results = [
        _run("weaving", "town", [("weaving", w, 40.0)], [("weaving", w, 50.0)]),  # default: too late
        _run("weaving", "town", [("x", "suspicious", 35.0), ("weaving", w, 45.5)], []),
        _run("weaving", "arterial", [("weaving", w, 20.0)], [("weaving", w, 33.5), ("weaving", w, 36.0)]),
        _run("weaving", "arterial", [], []),
        _run("normal", "normal", [("a", "suspicious", 1.0), ("b", w, 2.0)], [], hours=0.5),
        _run("normal", "normal", [("a", "suspicious", 9.0)], [("c", "suspicious", 3.0)], hours=1.5),
    ]
    f = figures(results)
    p, d = f["paper"], f["default"]
    assert p["runs"] == d["runs"] == 4 and p["hours"] == d["hours"] == 2.0
    assert p["detection_rate"] == 0.5  # 40.0 and 45.5 are within 31.5..46.5; 20.0 is before the start
    assert p["latency_s"] == pytest.approx((8.5 + 14.0) / 2)
    assert p["detected_by_class"] == {"town": "2/2", "arterial": "0/2"}
    assert d["detection_rate"] == 0.25 and d["latency_s"] == 2.0
    assert d["detected_at_all_rate"] == 0.5
    assert d["latency_at_all_median_s"] == pytest.approx((18.5 + 2.0) / 2)
    assert p["false_alarms_per_hour"] == 1.5 and p["worrying_per_hour"] == 0.5
    assert d["false_alarms_per_hour"] == 0.5 and d["worrying_per_hour"] == 0.0
    assert p["normal_alerts_by_behaviour"] == {"a": 2, "b": 1}
    assert figures(results, within_s=20.0)["default"]["detection_rate"] == 0.5


def test_tiny_run_prints_a_table_and_the_json_contract_last(capsys):
    rc = recognition.main(["--runs", "1", "--hours", "0.1", "--duration", "180", "--jobs", "1"])
    assert rc == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert any("weaving detected within 15 s" in line for line in out)
    last = json.loads(out[-1])
    assert set(last) == {"paper", "default"}
    for name in ("paper", "default"):
        d = last[name]
        assert {"detection_rate", "false_alarms_per_hour", "latency_s", "runs"} <= set(d)
        assert d["runs"] == 2 and 0.0 <= d["detection_rate"] <= 1.0
        assert d["hours"] == pytest.approx(0.1, abs=0.01)
        assert d["false_alarms_per_hour"] >= d["worrying_per_hour"] >= 0.0
        assert d["latency_s"] is None or 0.0 <= d["latency_s"] <= 15.0
    # ERRATA 11: the paper's approximate '4742' rule fires on ordinary driving, the default's does not
    assert last["paper"]["false_alarms_per_hour"] > last["default"]["false_alarms_per_hour"]
    # each setting on its own chain: eq. 5 for the paper's, the ground constraint for the project's
    assert last["paper"]["conversion"] == "paper" and last["default"]["conversion"] == "ground"
    assert recognition.CONVERSION == {"paper": "paper", "default": "ground"}


def test_fused_tracks_differ_by_conversion_only_in_the_measurement_model():
    from sitl.traffic.scenarios import weaving

    truth = weaving(0)
    out = recognition.fused_tracks([truth], [0])
    assert set(out) == {"paper", "ground"}
    (xp, Pp), (xg, Pg) = out["paper"], out["ground"]
    k = slice(recognition.FIRST_STEP, None)
    # the ground constraint shrinks the fused position covariance at every step
    tr_p = Pp[0, k][:, [0, 3], [0, 3]].sum(axis=1)
    tr_g = Pg[0, k][:, [0, 3], [0, 3]].sum(axis=1)
    assert (tr_g < tr_p).all()
    assert abs(xg[0, k][:, [0, 3]] - truth.pos[k]).mean() < abs(xp[0, k][:, [0, 3]] - truth.pos[k]).mean()
