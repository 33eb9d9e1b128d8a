"""The records ``bench.alerts`` scores, read into bench.alert_scoring's inputs (an adapter: files, SQLite).

- the emulator's ``--record DIR`` (sitl/record.py and the live-SUMO additions): ``meta.json`` (clocks:
  ``uavs[0].clock_offset_s``, ``uavs[0].traffic_offset_s``, ``speedup``), ``truth.csv``
  (``vehicle_id,t,x,y,...``, traffic time, ENU m), ``behaviours.csv``
  (``vehicle_id,behaviour,t_start_s,t_end_s,params``, traffic time), ``detections.csv`` (the
  vehicles' times in view: ``vehicle_id``, ``traffic_t_s``, ``is_clutter``) and
  ``statustext_uav<N>.jsonl`` (each STATUSTEXT an emulated autopilot received, with ``t_s`` UAV time
  and ``wall_time_s`` UNIX time read together: the anchors of the wall-to-sim mapping);
- the ground link's SQLite record (groundlink/record.py): ``alerts`` and ``track_samples`` (message
  clock; track ids stored as signed 64-bit, turned back to unsigned here);
- the console's ``--plain`` lines with the wall time they arrived (``console.log``, one ``WALL<TAB>LINE``
  a line, as bench.alerts keeps them); an alert line's own UTC stamp (the console's receipt, ms) is
  used when it parses, the arrival wall time otherwise.

Console lines are paired with the record's alerts per (track label, behaviour, level) in order: the
ground link sends its alerts in ``seq`` order, one STATUSTEXT each, to the console.

Every time handed on is on the traffic clock (bench.alert_scoring's module doc).
"""

from __future__ import annotations

import contextlib
import csv
import datetime as dt
import json
import math
import re
import sqlite3
from collections import defaultdict, deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.alert_scoring import (
    AlertRow,
    Case,
    RunInput,
    TruthTable,
    traffic_time_of_message,
    view_intervals,
    wall_to_uav_intercept,
)
from groundlink.alerts import track_label

__all__ = [
    "ConsoleAlertLine",
    "RunClocks",
    "load_run",
    "pair_console",
    "parse_console_lines",
    "read_anchors",
    "read_cases",
    "read_clocks",
    "read_console_log",
    "read_detection_times",
    "read_groundlink",
    "read_truth",
    "write_console_log",
]

CONSOLE_ALERT_RX = re.compile(
    r"^(?P<stamp>\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d+Z) \S+ level=(?P<level>suspicious|worrying) "
    r"track=(?P<track>\S+) behaviour=(?P<behaviour>\S+)")


@dataclass(frozen=True)
class RunClocks:
    """``clock_offset_s`` (message t_s = UAV time + it), ``traffic_offset_s`` (traffic = UAV time - it),
    ``speedup``."""

    clock_offset_s: float
    traffic_offset_s: float
    speedup: float

    def traffic_of_message(self, t_s):
        return traffic_time_of_message(t_s, self.clock_offset_s, self.traffic_offset_s)


@dataclass(frozen=True)
class ConsoleAlertLine:
    wall_s: float
    level: str
    track: str
    behaviour: str


def read_clocks(record_dir: Path) -> RunClocks:
    meta = json.loads((Path(record_dir) / "meta.json").read_text())
    u = meta["uavs"]
    if not u:
        raise ValueError(f"{record_dir}/meta.json: no UAV")
    offs = {float(x["clock_offset_s"]) for x in u}
    if len(offs) != 1:
        raise ValueError(f"{record_dir}/meta.json: UAVs on different clocks {sorted(offs)}")
    return RunClocks(offs.pop(), float(u[0].get("traffic_offset_s", 0.0)), float(meta["speedup"]))


def read_truth(path: Path) -> TruthTable:
    """``truth.csv`` (or any CSV with ``vehicle_id,t,x,y``)."""
    ids, t, x, y = [], [], [], []
    with Path(path).open(newline="", encoding="utf-8") as fh:
        r = csv.reader(fh)
        head = next(r)
        iv, it, ix, iy = (head.index(c) for c in ("vehicle_id", "t", "x", "y"))
        for row in r:
            if not row:
                continue
            ids.append(row[iv])
            t.append(float(row[it]))
            x.append(float(row[ix]))
            y.append(float(row[iy]))
    return TruthTable.from_rows(ids, t, x, y)


def read_cases(path: Path) -> list[Case]:
    """``behaviours.csv``; [] when the file does not exist. A row without a start (``failed``: it never
    happened) is left out; one without an end was still going: ``t_end_s`` inf, ``partial``; a status
    column missing reads ``done`` (bench.alert_scoring.Case)."""
    p = Path(path)
    if not p.exists():
        return []
    out = []
    with p.open(newline="", encoding="utf-8") as fh:
        for r in csv.DictReader(fh):
            status = (r.get("status") or "done").strip()
            if status == "failed" or not (r.get("t_start_s") or "").strip():
                continue
            end = (r.get("t_end_s") or "").strip()
            if not end:
                status = "partial"
            out.append(Case(r["vehicle_id"], r["behaviour"], float(r["t_start_s"]),
                            float(end) if end else math.inf, status if status == "done" else "partial"))
    return out


def read_detection_times(path: Path) -> dict[str, list[float]]:
    """Traffic times at which each vehicle was detected (``detections.csv``, clutter left out)."""
    out: dict[str, list[float]] = defaultdict(list)
    with Path(path).open(newline="", encoding="utf-8") as fh:
        r = csv.reader(fh)
        head = next(r)
        iv, it, ic = head.index("vehicle_id"), head.index("traffic_t_s"), head.index("is_clutter")
        for row in r:
            if row and row[ic] == "0" and row[iv]:
                out[row[iv]].append(float(row[it]))
    return dict(out)


def read_anchors(record_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(UAV time, wall time) of every complete STATUSTEXT the emulated autopilots logged."""
    u, w = [], []
    for p in sorted(Path(record_dir).glob("statustext_uav*.jsonl")):
        for line in p.read_text(encoding="utf-8").splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill
            if row.get("complete", True) and "t_s" in row and "wall_time_s" in row:
                u.append(float(row["t_s"]))
                w.append(float(row["wall_time_s"]))
    return np.array(u), np.array(w)


def _uid(sid: int) -> int:
    return int(sid) & 0xFFFFFFFFFFFFFFFF


def read_groundlink(db: Path) -> tuple[list[tuple], dict[int, tuple[np.ndarray, np.ndarray]]]:
    """The record's alerts as (seq, track_id, t_s, behaviour, level, x_m, y_m) in ``seq`` order (message
    clock) and its track samples {track id: (t_s (k,), xy_m (k, 2))} (message clock)."""
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        alerts = [(int(r[0]), _uid(r[1]), float(r[2]), r[3], r[4],
                   math.nan if r[5] is None else float(r[5]), math.nan if r[6] is None else float(r[6]))
                  for r in con.execute("SELECT seq, track_id, t_s, behaviour, level, x_m, y_m FROM alerts "
                                       "ORDER BY seq")]
        by: dict[int, list[tuple[float, float, float]]] = defaultdict(list)
        q = "SELECT track_id, t_s, x_m, y_m FROM track_samples ORDER BY track_id, t_s"
        for tid, t, x, y in con.execute(q):
            by[_uid(tid)].append((t, x, y))
    finally:
        con.close()
    samples = {}
    for tid, rows in by.items():
        a = np.array(rows, dtype=float)
        samples[tid] = (a[:, 0], a[:, 1:3])
    return alerts, samples


def _utc_stamp(s: str) -> float:
    return dt.datetime.strptime(s, "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=dt.UTC).timestamp()


def parse_console_lines(lines: Iterable[tuple[float, str]]) -> list[ConsoleAlertLine]:
    """The alert lines of the console's ``--plain`` output, given as (arrival wall time, line)."""
    out = []
    for wall, line in lines:
        m = CONSOLE_ALERT_RX.search(line)
        if m is None:
            continue
        with contextlib.suppress(ValueError):
            wall = _utc_stamp(m["stamp"])
        out.append(ConsoleAlertLine(float(wall), m["level"], m["track"], m["behaviour"]))
    return out


def pair_console(alerts: Sequence[tuple], console: Sequence[ConsoleAlertLine]) -> list[float | None]:
    """The console wall time of each record alert (``read_groundlink``'s rows, ``seq`` order), None when
    the console did not show it (module doc)."""
    queues: dict[tuple[str, str, str], deque[float]] = defaultdict(deque)
    for c in sorted(console, key=lambda c: c.wall_s):
        queues[(c.track, c.behaviour, c.level)].append(c.wall_s)
    out: list[float | None] = []
    for a in alerts:
        q = queues.get((track_label(a[1]), a[3], a[4]))
        out.append(q.popleft() if q else None)
    return out


def write_console_log(path: Path, lines: Iterable[tuple[float, str]]) -> None:
    with Path(path).open("w", encoding="utf-8") as fh:
        for wall, line in lines:
            fh.write(f"{wall!r}\t{line}\n")


def read_console_log(path: Path) -> list[tuple[float, str]]:
    out = []
    p = Path(path)
    if not p.exists():
        return out
    for raw in p.read_text(encoding="utf-8").splitlines():
        wall, _, line = raw.partition("\t")
        try:
            out.append((float(wall), line))
        except ValueError:
            continue
    return out


def load_run(record_dir: Path, db: Path, console_lines: Iterable[tuple[float, str]],
             t_end_s: float | None = None, cases: Sequence[Case] | None = None) -> tuple[RunInput, dict]:
    """One run's scoring input (traffic clock) and notes on how it was read: ``t_end_s`` the traffic
    time the run ended (default: the last detection's, else the truth's end); ``cases`` instead of
    ``behaviours.csv`` (a run without it)."""
    record_dir = Path(record_dir)
    clocks = read_clocks(record_dir)
    truth = read_truth(record_dir / "truth.csv")
    if cases is None:
        cases = read_cases(record_dir / "behaviours.csv")
    det = record_dir / "detections.csv"
    times = read_detection_times(det) if det.exists() else None
    view = view_intervals(times) if times is not None else None
    if t_end_s is None:
        ends = [max(v) for v in times.values()] if times else [float(t[-1]) for t in truth.t_s]
        t_end_s = max(ends) if ends else 0.0
    raw_alerts, raw_samples = read_groundlink(db)
    console = parse_console_lines(console_lines)
    walls = pair_console(raw_alerts, console)
    notes: dict = {"clock_offset_s": clocks.clock_offset_s, "speedup": clocks.speedup,
                   "console_alert_lines": len(console)}
    anchors_u, anchors_w = read_anchors(record_dir)
    intercept = None
    if anchors_u.size:
        intercept = wall_to_uav_intercept(anchors_u, anchors_w, clocks.speedup)
        resid = anchors_u - (clocks.speedup * anchors_w + intercept)
        notes["clock_anchors"] = int(anchors_u.size)
        notes["clock_anchor_spread_sim_s"] = round(float(np.max(np.abs(resid))), 3)
    alerts = []
    for a, w in zip(raw_alerts, walls, strict=True):
        console_t = None
        if w is not None and intercept is not None:
            console_t = clocks.speedup * w + intercept - clocks.traffic_offset_s
        t = clocks.traffic_of_message(a[2])
        alerts.append(AlertRow(a[0], a[1], t, a[3], a[4], a[5], a[6], console_t))
    samples = {tid: (clocks.traffic_of_message(t), xy) for tid, (t, xy) in raw_samples.items()}
    return RunInput(truth, tuple(cases), tuple(alerts), samples, float(t_end_s), view), notes
