"""bench.alert_scoring and bench.alert_records on small hand-made truths and records: each metric's
definition (bench.alert_scoring's module doc) checked on a case where a wrong count would show."""

from __future__ import annotations

import datetime as dt
import json
import math

import numpy as np
import pytest

from bench.alert_records import load_run, pair_console, parse_console_lines, read_cases, read_groundlink
from bench.alert_scoring import (
    ASSOC_RADIUS_M,
    GRACE_S,
    LEAD_S,
    MIN_TAIL_S,
    AlertRow,
    Case,
    RunInput,
    TruthTable,
    aggregate,
    associate_alerts,
    interval_seconds,
    nearest_vehicles,
    score_run,
    split_of,
    traffic_time_of_message,
    view_intervals,
    wall_to_uav_intercept,
)
from groundlink.alerts import RaisedBehaviour, track_label
from groundlink.record import Record

T_END = 600.0


def _truth() -> TruthTable:
    """Vehicle A drives East along y = 0 at 10 m/s, W along y = 200 (300 m away from A's road): 0-600 s."""
    t = np.arange(0.0, T_END + 0.5, 0.5)
    return TruthTable(("A", "W"), (t, t.copy()),
                      (np.column_stack([10.0 * t, np.zeros_like(t)]),
                       np.column_stack([10.0 * t, np.full_like(t, 200.0)])))


def _follow(truth: TruthTable, vehicle: int, t0: float, t1: float, off=(2.0, 0.0)
            ) -> tuple[np.ndarray, np.ndarray]:
    """A fused track 1 s apart following ``vehicle`` at offset ``off`` from t0 to t1."""
    t = np.arange(t0, t1 + 1e-9, 1.0)
    return t, truth.positions(t)[:, vehicle, :] + np.asarray(off)


# ----------------------------------------------------------------------------------- clocks, sets


def test_message_time_to_traffic_time_takes_off_both_offsets():
    assert traffic_time_of_message(1_700_000_100.5, 1_700_000_000.0, 2.0) == pytest.approx(98.5)
    np.testing.assert_allclose(traffic_time_of_message(np.array([10.0, 20.0]), 5.0), [5.0, 15.0])


def test_wall_to_uav_intercept_is_the_median_of_the_anchors():
    k, c = 10.0, -17_000_000_000.0
    wall = 1_700_000_000.0 + np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    uav = k * wall + c
    uav[2] += 50.0  # one anchor stamped late: the median ignores it
    assert wall_to_uav_intercept(uav, wall, k) == pytest.approx(c)
    with pytest.raises(ValueError, match="no anchor"):
        wall_to_uav_intercept([], [], k)


def test_dev_and_held_out_sets():
    assert split_of("grid", 1) == "dev" and split_of("grid", 3) == "dev"
    assert split_of("spider", 100) == "held_out" and split_of("rand", 250) == "held_out"
    assert split_of("grid", 4) == "other" and split_of("grid", 100) == "other"
    assert split_of("spider", 5) == "other"


# ----------------------------------------------------------------------------------- truth, association


def test_truth_positions_interpolate_and_are_nan_when_absent():
    tt = TruthTable.from_rows(["a", "a", "b"], [10.0, 0.0, 5.0], [10.0, 0.0, 1.0], [0.0, 0.0, 1.0])
    p = tt.positions([0.0, 5.0, 10.0, 11.0])
    np.testing.assert_allclose(p[:, 0, 0], [0.0, 5.0, 10.0, np.nan])
    assert np.isnan(p[0, 1]).all() and p[1, 1].tolist() == [1.0, 1.0] and np.isnan(p[2, 1]).all()


def test_nearest_vehicle_within_the_radius_only():
    truth = _truth()
    idx, d = nearest_vehicles(truth, np.array([10.0, 10.0, 10.0]),
                              np.array([[100.0, 3.0], [100.0, 190.0], [100.0, 100.0]]))
    assert idx.tolist() == [0, 1, -1]
    assert d[0] == pytest.approx(3.0) and d[1] == pytest.approx(10.0) and math.isinf(d[2])


def test_alert_goes_to_the_vehicle_its_track_followed_in_the_last_window():
    truth = _truth()
    # track 7 followed A until 100 s and W from 101 s (a hop): at 106 s the window [96, 106] holds 5
    # samples near A and 6 near W (W's); at 105 s, 6 near A and 5 near W (A's)
    ta, xa = _follow(truth, 0, 0.0, 100.0)
    tw, xw = _follow(truth, 1, 101.0, 200.0)
    samples = {7: (np.concatenate([ta, tw]), np.concatenate([xa, xw])),
               8: _follow(truth, 0, 0.0, 200.0, off=(0.0, 60.0))}  # 60 m off: follows no one
    alerts = [AlertRow(1, 7, 106.0, "weaving", "worrying"), AlertRow(2, 7, 105.0, "weaving", "worrying"),
              AlertRow(3, 8, 150.0, "weaving", "worrying"),
              AlertRow(4, 99, 50.0, "weaving", "worrying", x_m=500.0, y_m=201.0),  # no samples: its position
              AlertRow(5, 99, 50.0, "weaving", "worrying")]  # no samples, no position
    assert associate_alerts(alerts, truth, samples) == ["W", "A", None, "W", None]


# ----------------------------------------------------------------------------------- one run


def _run(**over) -> RunInput:
    """W weaves 100-120 s and turns back 560-580 s (too late to be scored: the run ends at 600 s)."""
    truth = _truth()
    samples = {1: _follow(truth, 0, 0.0, 590.0), 2: _follow(truth, 1, 0.0, 590.0, off=(0.0, -4.0))}
    cases = (Case("W", "weaving", 100.0, 120.0), Case("W", "turn-back", 560.0, 580.0))
    alerts = (
        AlertRow(1, 2, 130.0, "weaving", "worrying", console_t_s=145.0),  # true, latency 25
        AlertRow(2, 2, 150.0, "weaving", "worrying", console_t_s=160.0),  # true again (a repeat)
        AlertRow(3, 2, 112.0, "rapid-lane-change", "suspicious", console_t_s=130.0),  # cross
        AlertRow(4, 1, 300.0, "weaving", "worrying", console_t_s=310.0),  # false alarm, worrying
        AlertRow(5, 1, 400.0, "circling-again", "worrying"),  # false alarm of circling; not at the console
        AlertRow(6, 2, 121.0 + GRACE_S, "weaving", "suspicious", console_t_s=200.0),  # after the grace: FA
        AlertRow(7, 2, 570.0, "turn-back", "suspicious", console_t_s=590.0),  # the unscored case's: true
    )
    kw = {"truth": truth, "cases": cases, "alerts": alerts, "samples": samples, "t_end_s": T_END,
          "view": {"A": [(0.0, 600.0)], "W": [(0.0, 300.0), (400.0, 600.0)]}}
    kw.update(over)
    return RunInput(**kw)


def test_every_alert_is_true_cross_or_false_and_counted_so():
    sc = score_run(_run())
    assert sc.alert_kinds == ["true", "true", "cross", "false", "false", "false", "true"]
    assert (sc.alerts, sc.true_alerts, sc.cross_alerts, sc.false_alarms) == (7, 3, 1, 3)
    assert sc.worrying_false_alarms == 2 and sc.unassociated == 0 and sc.alerts_not_at_console == 1
    w, tb = sc.by_behaviour["weaving"], sc.by_behaviour["turn-back"]
    assert (w.cases, w.caught, w.unscored, w.latencies_s) == (1, 1, 0, [25.0])
    assert (tb.cases, tb.caught, tb.unscored) == (0, 0, 1)  # ended 20 s before the run's end < MIN_TAIL_S
    assert sc.by_behaviour["circling"].false_alarms == 1 and sc.by_behaviour["weaving"].false_alarms == 2
    # ordinary time in view: A all 600 s; W its 500 s in view less its cases' windows inside them:
    # weaving [95, 180] (85 s) and turn-back [555, 640] clipped to the view's 600 (45 s)
    assert MIN_TAIL_S > 20.0 and LEAD_S == 5.0
    assert sc.ordinary_vehicle_s == pytest.approx(600.0 + 500.0 - (120.0 + GRACE_S - 95.0) - (600.0 - 555.0))
    assert sc.in_view_vehicle_s == pytest.approx(1100.0)


def test_a_behaviour_alerted_only_after_the_grace_is_missed():
    alerts = (AlertRow(1, 2, 120.0 + GRACE_S + 5.0, "weaving", "worrying", console_t_s=200.0),)
    sc = score_run(_run(alerts=alerts))
    assert sc.by_behaviour["weaving"].caught == 0 and sc.false_alarms == 1


def test_an_alert_on_the_wrong_vehicle_does_not_catch_the_case():
    alerts = (AlertRow(1, 1, 110.0, "weaving", "worrying", console_t_s=130.0),)  # track 1 is A's
    sc = score_run(_run(alerts=alerts))
    assert sc.by_behaviour["weaving"].caught == 0 and sc.false_alarms == 1


def test_latency_is_from_the_first_true_alert_at_the_console():
    alerts = (AlertRow(1, 2, 100.0, "weaving", "worrying", console_t_s=None),
              AlertRow(2, 2, 130.0, "weaving", "worrying", console_t_s=150.0),
              AlertRow(3, 2, 125.0, "weaving", "worrying", console_t_s=140.0))
    sc = score_run(_run(alerts=alerts))
    assert sc.by_behaviour["weaving"].latencies_s == [20.0]
    only_unheard = score_run(_run(alerts=alerts[:1]))
    w = only_unheard.by_behaviour["weaving"]
    assert w.caught == 1 and w.latencies_s == [] and w.caught_not_at_console == 1


def test_tracks_per_vehicle_position_error_and_clear_hops():
    truth = _truth()
    ta, xa = _follow(truth, 0, 0.0, 100.0, off=(3.0, 4.0))  # 5 m off A
    tw, xw = _follow(truth, 1, 101.0, 200.0, off=(0.0, 1.0))  # then 1 m off W: a clear hop
    samples = {
        1: (np.concatenate([ta, tw]), np.concatenate([xa, xw])),
        2: _follow(truth, 0, 150.0, 200.0, off=(0.0, 0.0)),  # a second track of A, 0 m off
        3: _follow(truth, 1, 50.0, 51.0),  # 2 samples near W: passing by, not one of its tracks
    }
    sc = score_run(_run(samples=samples, alerts=()))
    assert sc.tracks_by_vehicle == {"A": 2, "W": 1}
    assert sc.hops == 1
    # track 1 looked at every 5 s from 0 to 200 s, track 2 from 150 to 200 (track 3 too short)
    assert sc.track_minutes == pytest.approx((200.0 + 50.0) / 60.0)
    errs = np.sort(sc.errors_m)
    assert errs.size == 101 + 100 + 51 + 2
    assert np.median(sc.errors_m) == pytest.approx(1.0) and errs[-1] == pytest.approx(5.0)


def test_aggregate_pools_counts_over_runs():
    a = score_run(_run())
    b = score_run(_run(alerts=(), cases=()))
    r = aggregate([a, b])
    hours = (a.ordinary_vehicle_s + b.ordinary_vehicle_s) / 3600.0
    assert r["runs"] == 2 and r["vehicle_hours"] == pytest.approx(hours, abs=1e-3)
    assert r["false_alarms_per_vehicle_hour"] == pytest.approx(3 / hours, rel=1e-3)
    assert r["worrying_false_alarms_per_vehicle_hour"] == pytest.approx(2 / hours, rel=1e-3)
    assert r["precision"] == pytest.approx(3 / 7, abs=1e-3)
    assert r["weaving_recall"] == 1.0 and r["by_behaviour"]["turn-back"]["recall"] is None
    circling = r["by_behaviour"]["circling"]
    assert circling["false_alarms_per_vehicle_hour"] == pytest.approx(1 / hours, rel=1e-3)
    assert r["latency_s_p50"] == 25.0 and r["latency_s_p95"] == 25.0
    assert r["tracks_per_vehicle"] == 1.0 and r["position_error_m"] == pytest.approx(3.0)
    assert set(r["by_behaviour"]) >= {"weaving", "turn-back", "circling", "loitering", "erratic-speed",
                                      "rapid-lane-change"}
    assert r["by_behaviour"]["rapid-lane-change"]["cross_alerts"] == 1
    empty = aggregate([])
    assert empty["runs"] == 0 and empty["weaving_recall"] is None and empty["precision"] is None


def test_intervals():
    v = view_intervals({"a": [3.0, 0.0, 1.0, 20.0, 25.0], "b": [7.0]}, gap_s=10.0)
    assert v == {"a": [(0.0, 3.0), (20.0, 25.0)], "b": [(7.0, 7.0)]}
    assert interval_seconds([(0.0, 10.0), (5.0, 20.0)], minus=[(15.0, 30.0)]) == 15.0
    assert interval_seconds([(0.0, 10.0)], minus=[(2.0, 4.0), (3.0, 5.0)], within=(1.0, 9.0)) == 5.0


# ----------------------------------------------------------------------------------- records


def test_console_lines_pair_with_the_record_in_order():
    tid = (1 << 56) | (5 << 32) | 42
    label = track_label(tid)
    lines = [(100.0, "console: listening on udpin:127.0.0.1:1"),
             (101.0, f"2026-01-01T00:00:01.250Z CRITICAL level=worrying track={label} behaviour=weaving "
                     "pos=51.35,-2.00000 from=250/191"),
             (102.0, f"2026-01-01T00:00:02.500Z CRITICAL level=worrying track={label} behaviour=weaving "
                     "pos=51.35,-2.00000 from=250/191"),
             (103.0, f"bad-stamp WARNING level=suspicious track={label} behaviour=loitering pos=1,2 "
                     "from=1/1")]
    con = parse_console_lines(lines)
    assert len(con) == 2  # the last one is not a console alert line
    t0 = con[0].wall_s
    assert con[1].wall_s - t0 == pytest.approx(1.25)  # the console's own stamp
    rows = [(1, tid, 10.0, "weaving", "worrying", 0.0, 0.0), (2, tid, 11.0, "loitering", "suspicious", 0, 0),
            (3, tid, 12.0, "weaving", "worrying", 0.0, 0.0), (4, tid, 13.0, "weaving", "worrying", 0.0, 0.0)]
    assert pair_console(rows, con) == [t0, None, t0 + 1.25, None]


def _write_record(tmp_path, speedup: float = 10.0):
    """A tiny emulator record, a real ground link record and the console's lines for them."""
    rec = tmp_path / "sitl"
    rec.mkdir()
    unix0 = 1_800_000_000.0
    (rec / "meta.json").write_text(json.dumps({"speedup": speedup, "uavs": [
        {"uav_id": 1, "clock_offset_s": unix0, "traffic_offset_s": 0.0},
        {"uav_id": 2, "clock_offset_s": unix0, "traffic_offset_s": 0.0}]}))
    t = np.arange(0.0, 200.5, 0.5)
    with (rec / "truth.csv").open("w") as fh:
        fh.write("vehicle_id,t,x,y,vx,vy,ax,ay,label\n")
        for ti in t:
            fh.write(f"A,{ti:.3f},{10 * ti:.4f},0.0,10,0,0,0,e1_0\n")
            fh.write(f"W,{ti:.3f},{10 * ti:.4f},200.0,10,0,0,0,e2_0\n")
    (rec / "behaviours.csv").write_text('vehicle_id,behaviour,t_start_s,t_end_s,params\n'
                                        'W,weaving,100.0,120.0,"{""lane_changes"": 4}"\n')
    with (rec / "detections.csv").open("w") as fh:
        fh.write("uav_id,sensor_id,seq,t_s,t_pub_s,traffic_t_s,range_m,azimuth_rad,elevation_rad,sigma_range_m,"
                 "sigma_azimuth_rad,sigma_elevation_rad,vehicle_id,is_clutter,truth_x,truth_y,truth_z\n")
        for ti in t:
            fh.write(f"1,0,0,{unix0 + ti},{unix0 + ti},{ti},1,0,0,1,1,1,A,0,0,0,0\n")
            if ti <= 150.0:
                fh.write(f"1,0,0,{unix0 + ti},{unix0 + ti},{ti},1,0,0,1,1,1,W,0,0,0,0\n")
            fh.write(f"1,0,0,{unix0 + ti},{unix0 + ti},{ti},1,0,0,1,1,1,,1,,,\n")
    # the sim clock: uav = speedup * (wall - wall0); the autopilot logged the alert at uav 140 s
    wall0 = 1_900_000_000.0
    (rec / "statustext_uav1.jsonl").write_text(json.dumps(
        {"t_s": 140.0, "wall_time_s": wall0 + 14.0, "complete": True, "text": "GW ..."}) + "\n" + "{cut\n")
    db = tmp_path / "record.db"
    tid = (2 << 56) | (7 << 32) | 3
    r = Record(db)
    try:
        tw = np.arange(0.0, 190.0, 0.5)
        xy = np.column_stack([10 * tw, np.full_like(tw, 198.0)])
        r.add_track_samples(tid, unix0 + tw, xy)
        r.write_alert(RaisedBehaviour(tid, unix0 + 130.0, "weaving", "worrying", 1300.0, 198.0, 51.0, -2.0))
        r.write_alert(RaisedBehaviour(tid, unix0 + 150.0, "weaving", "worrying", 1500.0, 198.0, 51.0, -2.0))
    finally:
        r.close()
    stamp = dt.datetime.fromtimestamp(wall0 + 15.0, dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"
    # the console's receipt: wall0 + 15 s, uav 150 s
    console = [(wall0 + 15.1, f"{stamp} CRITICAL level=worrying track={track_label(tid)} behaviour=weaving "
                              "pos=51.00000,-2.00000 from=250/191")]
    return rec, db, tid, console


def test_load_run_reads_a_record_onto_the_traffic_clock(tmp_path):
    rec, db, tid, console = _write_record(tmp_path)
    alerts, samples = read_groundlink(db)
    assert [a[1] for a in alerts] == [tid, tid] and set(samples) == {tid}  # unsigned ids
    inp, notes = load_run(rec, db, console)
    assert inp.t_end_s == 200.0  # the last detection
    assert inp.cases == (Case("W", "weaving", 100.0, 120.0),)
    assert inp.view == {"A": [(0.0, 200.0)], "W": [(0.0, 150.0)]}
    assert [a.t_s for a in inp.alerts] == pytest.approx([130.0, 150.0])
    assert inp.alerts[0].console_t_s == pytest.approx(150.0) and inp.alerts[1].console_t_s is None
    t, xy = inp.samples[tid]
    assert t[0] == pytest.approx(0.0) and np.diff(t).min() >= 1.0 - 1e-9  # decimated to 1 s
    assert notes["clock_anchors"] == 1
    sc = score_run(inp)
    w = sc.by_behaviour["weaving"]
    assert (w.cases, w.caught, w.latencies_s) == (1, 1, [pytest.approx(30.0)])
    assert sc.true_alerts == 2 and sc.false_alarms == 0
    assert ASSOC_RADIUS_M >= 2.0  # the track runs 2 m off W


def test_behaviours_csv_statuses(tmp_path):
    p = tmp_path / "behaviours.csv"
    p.write_text("vehicle_id,behaviour,t_start_s,t_end_s,status,params\n"
                 'weaving0,weaving,24.9,41.2,done,"{}"\n'
                 'weaving1,weaving,60.0,63.0,partial,"{}"\n'
                 'circling0,circling,100.0,,active,"{}"\n'
                 'loitering0,loitering,,,failed,"{}"\n')
    cases = read_cases(p)
    assert cases == [Case("weaving0", "weaving", 24.9, 41.2, "done"),
                     Case("weaving1", "weaving", 60.0, 63.0, "partial"),
                     Case("circling0", "circling", 100.0, math.inf, "partial")]
    assert read_cases(tmp_path / "none.csv") == []
    # a partial case is not scored, but its window is no ordinary traffic and its alerts are no false alarms
    truth = _truth()
    inp = RunInput(truth, (Case("W", "weaving", 100.0, 120.0, "partial"),),
                   (AlertRow(1, 2, 130.0, "weaving", "worrying", console_t_s=140.0),),
                   {2: _follow(truth, 1, 0.0, 590.0)}, T_END, {"W": [(0.0, 600.0)]})
    sc = score_run(inp)
    w = sc.by_behaviour["weaving"]
    assert (w.cases, w.unscored, w.caught, sc.true_alerts, sc.false_alarms) == (0, 1, 0, 1, 0)
    assert sc.ordinary_vehicle_s == pytest.approx(600.0 - (120.0 + GRACE_S - 95.0))
