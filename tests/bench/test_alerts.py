"""bench.alerts: the emulator command line it builds, re-scoring kept runs, and one ``--quick`` run of the
whole system (emulator with live SUMO, three payloads, ground link, console) whose last line holds the
contract's keys (DESIGN.md: ``weaving_recall``, ``false_alarms_per_vehicle_hour``, ``held_out``,
``eo_lrf``) with sane values. No figure is asserted: that is the benchmark's business."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

from bench.alerts import PROFILES, RunSpec, emulator_missing, main, plan, sitl_args
from tests.bench.test_alert_scoring import _write_record
from tests.integration.procs import pid_running

REPO = Path(__file__).resolve().parents[2]
KEYS = ("weaving_recall", "false_alarms_per_vehicle_hour", "worrying_false_alarms_per_vehicle_hour",
        "precision", "latency_s_p50", "latency_s_p95", "tracks_per_vehicle", "hops_per_track_minute",
        "position_error_m", "vehicle_hours", "by_behaviour", "runs")


def _args(**kw) -> argparse.Namespace:
    base = {"quick": False, "only": "all", "profiles": list(PROFILES), "vehicles": 40, "duration": 600.0,
            "speedup": 10.0, "inject": "weaving=2"}
    base.update(kw)
    return argparse.Namespace(**base)


def test_the_plan_covers_both_profiles_dev_and_held_out_and_degraded_sensing():
    specs = plan(_args())
    assert {s.profile for s in specs} == set(PROFILES)
    assert {s.split for s in specs} == {"dev", "held_out"}
    assert {s.network for s in specs if s.split == "held_out"} >= {"spider", "rand"}
    assert any(s.pd < 1 and s.clutter > 0 for s in specs) and any(s.pd == 1 and s.clutter == 0 for s in specs)
    assert len({s.name for s in specs}) == len(specs)
    assert {s.split for s in plan(_args(only="held_out"))} == {"held_out"}
    quick = plan(_args(quick=True))
    assert [s.profile for s in quick] == list(PROFILES) and {s.network for s in quick} == {"grid"}


def test_the_emulator_command_line_follows_the_live_sumo_interface():
    spec = RunSpec("spider", 100, "eo-lrf", 0.9, 0.05, 40, 600.0, 10.0, "weaving=2,turn-back=1")
    a = sitl_args(spec)
    pairs = dict(zip(a[::2], a[1::2], strict=True))
    assert pairs == {"--scenario": "town", "--traffic-model": "sumo", "--sumo-net": "spider",
                     "--vehicles": "40", "--seed": "100", "--inject": "weaving=2,turn-back=1",
                     "--noise": "eo-lrf", "--bias": "on", "--pd": "0.9", "--clutter": "0.05", "--uavs": "3",
                     "--speedup": "10", "--duration": "600"}
    # every flag is one the emulator has (its --help)
    assert emulator_missing() == []


def test_kept_runs_are_scored_again_without_running(tmp_path, capsys):
    for profile in PROFILES:
        run = tmp_path / "keep" / f"{profile}-grid-s1"
        run.mkdir(parents=True)
        rec, db, _, console = _write_record(run)
        assert rec == run / "sitl" and db == run / "record.db"
        (run / "console.log").write_text("".join(f"{w!r}\t{line}\n" for w, line in console))
        spec = RunSpec("grid", 1, profile, 1.0, 0.0, 2, 200.0, 10.0, "weaving=1")
        (run / "run.json").write_text(json.dumps({"spec": asdict(spec), "dropped": 0}))
    assert main(["--score", str(tmp_path / "keep")]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    r = json.loads(out[-1])
    assert any(line.startswith("paper-grid-s1-pd1-c0") for line in out)  # the table, one row a run
    for block in (r, r["eo_lrf"], r["dev"], r["eo_lrf"]["dev"]):
        got = {k: block[k] for k in ("weaving_recall", "precision", "runs", "false_alarms_per_vehicle_hour")}
        assert got == {"weaving_recall": 1.0, "precision": 1.0, "runs": 1,
                       "false_alarms_per_vehicle_hour": 0.0}
        assert block["latency_s_p50"] == pytest.approx(30.0)
    assert r["held_out"]["runs"] == 0 and r["held_out"]["weaving_recall"] is None
    assert main(["--score", str(tmp_path / "nothing")]) == 2


@pytest.mark.timeout(420)
def test_quick_run_reports_the_contract_keys_for_both_profiles(tmp_path):
    keep = tmp_path / "keep"
    out = subprocess.run([sys.executable, "-m", "bench.alerts", "--quick", "--keep", str(keep)], cwd=REPO,
                         capture_output=True, text=True, timeout=400)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "alerts: run 1/2" in out.stderr  # progress on stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    for block in (r, r["held_out"], r["eo_lrf"], r["eo_lrf"]["held_out"]):
        for k in KEYS:
            assert k in block, k
    for block in (r, r["eo_lrf"]):
        assert block["runs"] == 1 and block["vehicle_hours"] > 0
        assert block["weaving_recall"] is None or 0.0 <= block["weaving_recall"] <= 1.0
        assert block["by_behaviour"]["weaving"]["cases"] >= 1  # the quick run's weave ends in time
        assert block["false_alarms_per_vehicle_hour"] >= 0 and block["tracks_per_vehicle"] >= 1.0
        assert 0.0 < block["position_error_m"] < 20.0
    assert len(r["run_details"]) == 2
    # every child was stopped, and the kept records score again to the same figures
    for rj in keep.glob("*/run.json"):
        notes = json.loads(rj.read_text())
        assert set(notes["pids"]) == {"console", "payload1", "payload2", "payload3", "groundlink", "sitl"}
        assert not [n for n, pid in notes["pids"].items() if pid_running(pid)]
        assert (rj.parent / "sitl" / "behaviours.csv").exists()
    again = subprocess.run([sys.executable, "-m", "bench.alerts", "--score", str(keep)], cwd=REPO,
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr[-3000:]
    r2 = json.loads(again.stdout.strip().splitlines()[-1])
    assert {k: r2[k] for k in KEYS} == {k: r[k] for k in KEYS}


def test_with_map_the_configs_name_the_network_the_emulator_runs_on(tmp_path):
    import tomllib

    from bench.alerts import RunSpec, road_map_of, sitl_args
    from payload.config import MapSection, OriginSection
    from sitl.demo import map_toml, payload_toml

    spec = RunSpec("spider", 100, "paper", 1.0, 0.0, 10, 60.0, 10.0, "weaving=1", road_map=True)
    net, offset = road_map_of(spec, tmp_path)
    args = sitl_args(spec, str(net))
    assert args[args.index("--sumo-net") + 1] == str(net)
    text = payload_toml(1, "s", 14550, "tcp/127.0.0.1:7447", [], tmp_path / "st") + map_toml(net, offset)
    section = tomllib.loads(text)["map"]
    rm = MapSection(**section).load(OriginSection())
    x0, y0, x1, y1 = rm.lanes.bounds
    assert abs((x0 + x1) / 2 - 1000.0) < 10.0 and abs((y0 + y1) / 2 - 700.0) < 10.0  # on the orbit centre
