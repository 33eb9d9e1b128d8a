"""bench.weaving_report: the Figures 9-14 report of the weaving scenario through the full chain."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench import weaving_report as wr


@pytest.fixture(scope="module")
def seed0():
    run = wr.simulate(0, 12.0)
    return run, wr.analyse(run)


def test_the_chain_at_the_papers_noise(seed0):
    run, _ = seed0
    err = np.abs(run.track.xy - run.pos).mean(axis=0)
    assert np.all((err > 0.2) & (err < 2.5)), err  # smoothed CI: Table 1's order (1.6 m), not raw (5-10 m)
    raw = np.abs(run.z1 - run.pos).mean(axis=0)
    assert np.all(raw > 2 * err)
    assert run.t_s[0] == 1.0 and len(run.track) == run.t_s.size  # the filter starts at the third sample


def test_summary_reproduces_figures_13_14_on_truth_and_errata_11(seed0):
    run, res = seed0
    s = wr.summarise(run, res)
    truth = s["paper on truth"]
    # Fig. 13-14: near the abrupt lane change the exact '4742' finds nothing, the approximate one does
    assert not truth["exact_4742_near_abrupt"] and truth["approx_4742_near_abrupt"]
    # the abrupt change is seen by the paper's classifier on the truth, and declared weaving afterwards
    assert truth["lane_change_symbols"] >= 2
    assert truth["worrying"] and truth["first_worrying_s"] >= wr.ABRUPT_S[0]
    # ERRATA 11: the paper's approximate rule also holds on a large share of ordinary samples
    assert s["paper"]["approx_4742_share_elsewhere"] > 0.05
    assert s["default"]["approx_4742_share_elsewhere"] < s["paper"]["approx_4742_share_elsewhere"]
    for name in wr.SETTINGS:
        for _, level, t in s[name]["alerts"]:
            assert level in ("suspicious", "worrying") and run.t_s[0] <= t <= run.t_s[-1]


def test_report_writes_png_and_json(tmp_path, capsys):
    rc = wr.main(["--seed", "0", "--out", str(tmp_path)])
    assert rc == 0
    png = tmp_path / "weaving_seed0.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 50_000
    summary = json.loads((tmp_path / "weaving_seed0.json").read_text())
    assert set(wr.SETTINGS) <= set(summary) and summary["seed"] == 0
    out = capsys.readouterr().out
    assert "paper on truth" in out and str(png) in out
