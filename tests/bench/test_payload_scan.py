"""bench.payload_scan: a tiny run's split and JSON; the baseline comparison on this same checkout."""

from __future__ import annotations

import json

from bench.payload_scan import REPO, main


def _last_json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_tiny_run_splits_the_cpu_of_a_uav_scan(capsys):
    assert main(["--vehicles", "30", "--scans", "6", "--warmup", "2"]) == 0
    r = _last_json(capsys)
    ms = r["ms_per_uav_scan"]
    assert set(ms) == {"tracker", "wire", "fusion", "total"}
    assert all(v > 0 for v in ms.values())
    assert abs(ms["total"] - (ms["tracker"] + ms["wire"] + ms["fusion"])) < 0.02
    assert r["core_share_2hz"] == round(2 * ms["total"] / 1e3, 3)
    assert all(n >= 20 for n in r["fused_tracks"].values())  # 30 vehicles, most tracked and fused


def test_a_checkout_against_itself_computes_the_same_fused_tracks(capsys):
    assert main(["--vehicles", "30", "--scans", "6", "--warmup", "2", "--baseline", str(REPO)]) == 0
    r = _last_json(capsys)
    assert r["same_fused_tracks"] is True
    assert set(r["ratio"]) == {"tracker", "wire", "fusion", "total"} and r["ratio"]["total"] > 0


def test_bad_arguments_are_refused(capsys, tmp_path):
    assert main(["--scans", "5", "--warmup", "5"]) == 2
    assert main(["--sigma", "0"]) == 2
    assert main(["--baseline", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "out of range" in err and "not a groundwatch checkout" in err
