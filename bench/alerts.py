"""``python -m bench.alerts``: the project's yardstick -- the whole system's alerts scored against the truth.

Each run is the whole system as real processes on loopback, as ``python -m sitl.demo`` starts them
(Zenoh on 127.0.0.1 with multicast scouting off, free ports, READY lines, every child stopped by PID
in ``finally``): the alert console (``groundwatch-groundlink console --plain``), three payloads
(``groundwatch-payload``: uav1 listens, uav2 connects to uav1, uav3 to both), the ground link
(``groundwatch-groundlink run``, connected to all three, STATUSTEXT to the console and the autopilots)
and the emulator with live SUMO traffic::

    groundwatch-sitl run --scenario town --sumo-net KIND --vehicles N --seed S --inject SPEC
        --noise paper|eo-lrf --bias on --pd P --clutter C --uavs 3 --speedup K --duration D --record DIR

on networks the emulator generates (``grid``, ``spider``, ``rand``) for several seeds, each at both
sensor profiles (``paper``, Section 6.1, and ``eo-lrf``: sigma_r 1 m, 0.5 mrad), sensor bias on, with
and without missed detections (``--pd 0.9``) and clutter (:data:`DEGRADED`). The runs
(:data:`NETWORK_SEEDS`) fall in the development set (``grid``, seeds 1-3: the only data future tuning
may look at) or the held-out set (other network kinds, seeds >= 100): bench.alert_scoring.split_of.

Each run is scored (bench.alert_scoring, whose docstring defines every figure; bench.alert_records
reads the records): the emulator's record (truth, the injected behaviours, clocks), the ground link's
SQLite record (alerts, fused track samples) and the console's lines with their arrival times.

An emulator without that interface (``groundwatch-sitl run --help`` without ``--sumo-net``,
``--inject``, ``--bias`` or the ``eo-lrf`` profile) is refused (exit 2).

A run ends when the emulator's ``--duration`` is up; the ground link is then given up to
:data:`DRAIN_MAX_S` wall seconds, until :data:`SETTLE_STATUS` of its status lines in a row show no new
batch, nothing queued and no new alert, and the console has shown every alert of the record, before
every process is stopped. Each run also reports what the processes lost (``dropped``, bench.load's
counters: detection batches not received, refusals, scans without a pose once a payload had its
first, Zenoh overflows) and ``fused_all_uavs_share`` (the smallest share of a payload's fusions that
had all three UAVs' batches): a speed-up the machine does not sustain shows there first.

**Speed-up.** x10 by default (600 sim s in ~70 s of wall time a run, 40 vehicles): measured on the
2-core machine (2026-12-24, ``--match paper-grid-s2 --speedup K``, pd 0.9 and clutter: the heaviest
setting), x10 and x20 both dropped nothing, but at x20 only 98 % of a payload's fusions had all three
UAVs (99.9 % at x10), so x10 keeps a margin for a machine shared with other work.

Output: progress on stderr; on stdout a table per run, then per profile and behaviour, then as the
last line one JSON object: the figures at the ``paper`` profile (``weaving_recall``,
``false_alarms_per_vehicle_hour``, ``worrying_false_alarms_per_vehicle_hour``, ``precision``,
``latency_s_p50``/``p95``, ``tracks_per_vehicle``, ``hops_per_track_minute``, ``position_error_m``,
``vehicle_hours``, ``by_behaviour``, ``runs``, ...), its ``held_out`` and ``dev`` subsets with the same
keys, and ``eo_lrf``: the same at the ``eo-lrf`` profile; ``run_details`` one entry per run.

The figures, each with its command, date and history: docs/benchmarks.md ("bench.alerts").

Exit status 0; 1 when a run failed (a component exited early or was not READY in time: the other
runs are still made and scored, the JSON's ``failed_runs`` names it); 2 for bad arguments or an
emulator without the interface; 130 when interrupted.

``--map``: the payloads and the ground link get the run's network as their ``[map]`` (made by this
bench before the emulator starts and handed to it as a file, so that all read the same; the offset the
emulator's: its centre on the orbit centre). ``--quick``: one short run per profile (for the test
suite); ``--keep DIR``: keep each run's configs,
records and process logs in ``DIR/<run>/``; ``--score DIR``: score runs kept before, without running;
``--match TEXT``: only the runs whose name holds it; ``--only dev|held_out``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from bench.alert_records import load_run, read_console_log, write_console_log
from bench.alert_scoring import BEHAVIOURS, RunScore, aggregate, score_run, split_of
from bench.load import Counters, parse_status
from sitl.demo import groundlink_toml, map_toml, payload_toml
from sitl.demo_procs import ChildError, Children, free_tcp_base, free_tcp_port, free_udp_base, script

__all__ = ["DEGRADED", "NETWORK_SEEDS", "PROFILES", "RunSpec", "build_parser", "emulator_missing", "main",
           "plan", "run_one", "sitl_args", "summarise"]

PROFILES = ("paper", "eo-lrf")
INJECT = "weaving=2,turn-back=1,circling=1,loitering=1,erratic-speed=1"
DEGRADED = {"pd": 0.9, "clutter": 0.05}  # clutter per km^2 in view per scan: ~4 a scan to 5 km range
CLEAN = {"pd": 1.0, "clutter": 0.0}
# (network, seed, degraded?): the development set first (bench.alert_scoring.DEV_*), then the held-out one
NETWORK_SEEDS = (
    ("grid", 1, False), ("grid", 2, True), ("grid", 3, False),
    ("spider", 100, False), ("spider", 101, True), ("rand", 102, False), ("rand", 103, True),
)
DEFAULTS = {"vehicles": 40, "duration": 600.0, "speedup": 10.0, "inject": INJECT}
QUICK = {"vehicles": 20, "duration": 150.0, "speedup": 10.0, "inject": "weaving=1,turn-back=1"}
STATUS_S = 1.0  # status interval of the payloads and the ground link (their counters, parsed here)
DRAIN_MAX_S = 30.0  # wall seconds after the emulator's end for the ground link and the console to finish
SETTLE_STATUS = 3  # ground link status lines with no new batch and nothing queued: drained


def _say(msg: str) -> None:
    print(f"alerts: {msg}", file=sys.stderr, flush=True)


@dataclass(frozen=True)
class RunSpec:
    network: str
    seed: int
    profile: str
    pd: float
    clutter: float
    vehicles: int
    duration_s: float
    speedup: float
    inject: str
    road_map: bool = False  # the payloads and the ground link are given the network as their [map]

    @property
    def name(self) -> str:
        net = Path(self.network).stem if ("/" in self.network or "." in self.network) else self.network
        return f"{self.profile}-{net}-s{self.seed}-pd{self.pd:g}-c{self.clutter:g}"

    @property
    def split(self) -> str:
        return split_of(self.network, self.seed)


def plan(args: argparse.Namespace) -> list[RunSpec]:
    """The runs to make (module doc), both profiles of each network and seed."""
    if args.quick:
        nets = [("grid", 1, False)]
    else:
        nets = [n for n in NETWORK_SEEDS if args.only in ("all", split_of(n[0], n[1]))]
    out = []
    for profile in args.profiles:
        for net, seed, degraded in nets:
            q = DEGRADED if degraded else CLEAN
            out.append(RunSpec(net, seed, profile, q["pd"], q["clutter"], args.vehicles, args.duration,
                               args.speedup, args.inject, bool(getattr(args, "map", False))))
    match = getattr(args, "match", None)
    return [s for s in out if not match or match in s.name]


def emulator_missing() -> list[str]:
    """The live-SUMO interface's flags that ``groundwatch-sitl run --help`` does not show."""
    out = subprocess.run([script("groundwatch-sitl"), "run", "--help"], capture_output=True, text=True,
                         timeout=60)
    wanted = ("--sumo-net", "--traffic-model", "--inject", "--bias", "eo-lrf")
    return [f for f in wanted if f not in out.stdout]


def road_map_of(spec: RunSpec, work: Path) -> tuple[Path, tuple[float, float]]:
    """The run's network, made here before the emulator starts (the emulator's own NetworkSpec defaults
    and the run's seed, so that it is the network ``--sumo-net KIND`` would make) and handed to it as a
    file, and its ENU offset (the emulator's: the network's centre on the paper's orbit centre)."""
    from payload.adapters.road_map import read_network
    from sitl.traffic.scenarios import ORBIT_CENTRE_XY_M
    from sitl.traffic.sumo_net import NetworkSpec, centring_offset, make_network

    net = make_network(NetworkSpec(kind=spec.network, seed=spec.seed), work / "net")
    return net, centring_offset(read_network(net), ORBIT_CENTRE_XY_M)


def sitl_args(spec: RunSpec, network: str | None = None) -> list[str]:
    """The emulator's flags for ``spec`` (module doc; ports, Zenoh and the record are added by
    :func:`run_one`); ``network``: a file to run on instead of ``spec.network``."""
    return ["--scenario", "town", "--traffic-model", "sumo", "--sumo-net", network or spec.network,
            "--vehicles", str(spec.vehicles), "--seed", str(spec.seed), "--inject", spec.inject,
            "--noise", spec.profile, "--bias", "on", "--pd", f"{spec.pd:g}", "--clutter", f"{spec.clutter:g}",
            "--uavs", "3", "--speedup", f"{spec.speedup:g}", "--duration", f"{spec.duration_s:g}"]


class _Lines:
    """Every child's lines to Counters (bench.load's status parsing); the console's kept with their
    arrival wall time."""

    def __init__(self):
        self.counters = Counters()
        self.console: list[tuple[float, str]] = []
        self.lock = threading.Lock()
        self._gl_status = threading.Condition()
        self._n_gl_status = 0
        self.stale_at_start: dict[str, int] = {}  # a payload's stale_pose when its first scan was used

    def on_line(self, name: str, line: str, wall_s: float) -> None:
        self.counters.on_line(name, line, wall_s)
        if name.startswith("payload") and name not in self.stale_at_start:
            st = parse_status(line)
            if st is not None and _int(st.get("scans", "0")) > 0:
                self.stale_at_start[name] = _int(st.get("stale_pose", "0"))
        if name == "console":
            with self.lock:
                self.console.append((wall_s, line))
        elif name == "groundlink" and " status: " in line:
            with self._gl_status:
                self._n_gl_status += 1
                self._gl_status.notify_all()

    def groundlink_status_count(self) -> int:
        with self._gl_status:
            return self._n_gl_status

    def wait_groundlink_status(self, seen: int, timeout_s: float) -> int:
        """Wait (at most ``timeout_s``) for a ground link status line after the ``seen`` first."""
        with self._gl_status:
            self._gl_status.wait_for(lambda: self._n_gl_status > seen, max(0.0, timeout_s))
            return self._n_gl_status

    def console_alerts(self) -> int:
        with self.lock:
            return sum(" level=suspicious " in ln or " level=worrying " in ln for _, ln in self.console)


def _int(v: str) -> int:
    m = re.match(r"-?\d+", v)
    return int(m.group(0)) if m else 0


def _db_alerts(db: Path) -> int:
    if not db.exists():
        return 0
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=2.0)
        try:
            return int(con.execute("SELECT COUNT(*) FROM alerts").fetchone()[0])
        finally:
            con.close()
    except sqlite3.Error:
        return -1


def run_one(spec: RunSpec, work: Path, ready_timeout_s: float, k: int = 1, n: int = 1) -> dict:
    """Run ``spec`` (module doc) in ``work``; returns the notes the scoring needs (``run.json``)."""
    work.mkdir(parents=True, exist_ok=True)
    swarm = f"alerts{os.getpid() % 100000}r{k}"
    lines = _Lines()
    children = Children(lines.on_line)
    udp_base, tcp_base, console_port = free_udp_base(3), free_tcp_base(3), free_udp_base(1)
    eps = [f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(5)]  # payloads 1-3, sitl, ground link
    payloads = [f"payload{i}" for i in (1, 2, 3)]
    db = work / "record.db"
    record = work / "sitl"
    t_wall0 = time.monotonic()

    def start(name: str, cmd: list[str], ready: str):
        c = children.start(name, cmd)
        c.wait_line(ready, ready_timeout_s)
        return c

    notes: dict = {"spec": asdict(spec)}
    net_file, extra = None, ""
    if spec.road_map:
        net_file, offset = road_map_of(spec, work)
        extra = map_toml(net_file, offset)
        notes["map"] = {"file": str(net_file), "offset_enu_m": list(offset)}
    try:
        start("console", [script("groundwatch-groundlink"), "console", "--plain", "--mavlink",
                          f"udpin:127.0.0.1:{console_port}"], r"console: listening on")
        for i in range(3):
            cfg = work / f"payload{i + 1}.toml"
            cfg.write_text(payload_toml(i + 1, swarm, udp_base + 10 * i, eps[i], eps[:i],
                                        work / f"state{i + 1}", status_interval_s=STATUS_S) + extra)
            start(payloads[i], [script("groundwatch-payload"), "--config", str(cfg)], r"READY uav=\d+")
        gl = work / "groundlink.toml"
        gl.write_text(groundlink_toml(swarm, eps[4], eps[:3], console_port, tcp_base, db, n_uavs=3,
                                      status_interval_s=STATUS_S) + extra)
        start("groundlink", [script("groundwatch-groundlink"), "run", "--config", str(gl)], r"READY swarm=")
        net_arg = None if net_file is None else str(net_file)
        sitl = start("sitl", [script("groundwatch-sitl"), "run", *sitl_args(spec, net_arg),
                              "--base-port", str(tcp_base), "--udp-base-port", str(udp_base),
                              "--swarm", swarm,
                              "--zenoh-listen", eps[3], *sum((["--zenoh-connect", e] for e in eps[:3]), []),
                              "--record", str(record)], r"^READY uavs=3")
        _say(f"run {k}/{n} {spec.name} ({spec.split}): {spec.duration_s:g} sim s at x{spec.speedup:g} "
             f"(~{spec.duration_s / spec.speedup:.0f} s wall), pids {json.dumps(children.pids())}")
        deadline = time.monotonic() + spec.duration_s / spec.speedup + ready_timeout_s + 60.0
        last = time.monotonic()
        while sitl.running():
            bad = [c.name for c in children.failed() if c is not sitl]
            if bad:
                raise ChildError(f"exited during the run: {bad}:\n"
                                 + "\n".join(c.tail() for c in children.children if c.name in bad))
            if time.monotonic() > deadline:
                raise ChildError("the emulator did not end in time")
            if time.monotonic() - last >= 10.0:
                last = time.monotonic()
                c = lines.counters
                _say(f"  ... {spec.name}: ground link t_last {c.t_last('groundlink')}, tracks "
                     f"{c.get('payload1', 'tracks_fused', final=False)}, alerts {lines.console_alerts()}")
            with contextlib.suppress(subprocess.TimeoutExpired):
                sitl.popen.wait(0.5)
        if sitl.popen.returncode != 0:
            raise ChildError(f"sitl exited {sitl.popen.returncode}:\n{sitl.tail()}")
        # drain: the ground link idle for SETTLE_STATUS status lines, and the console showing every alert
        drain_end = time.monotonic() + DRAIN_MAX_S
        seen, quiet, n_status = None, 0, lines.groundlink_status_count()
        while time.monotonic() < drain_end:
            n_status = lines.wait_groundlink_status(n_status, min(2.0, drain_end - time.monotonic()))
            c = lines.counters
            with c.lock:
                st = dict(c.status.get("groundlink", {}))
            key = (st.get("batches_in"), st.get("alerts"))
            quiet = quiet + 1 if key == seen and st.get("zenoh_queued", "0") == "0" else 0
            seen = key
            if quiet >= SETTLE_STATUS and lines.console_alerts() >= _db_alerts(db):
                break
        notes["drain_wall_s"] = round(time.monotonic() - drain_end + DRAIN_MAX_S, 1)
        for name in ["groundlink", *reversed(payloads), "console"]:
            for ch in children.children:
                if ch.name == name:
                    ch.stop()
    finally:
        codes = children.close()
        for ch in children.children:
            (work / f"{ch.name}.log").write_text("\n".join(ch.lines) + "\n")
        write_console_log(work / "console.log", lines.console)
    notes["exit_codes"] = codes
    notes["pids"] = children.pids()
    notes["wall_s"] = round(time.monotonic() - t_wall0, 1)
    notes["dropped_by"] = _dropped(lines.counters, payloads, lines.stale_at_start)
    notes["dropped"] = sum(notes["dropped_by"].values())
    shares = []
    for p in payloads:  # fusions of all three UAVs' batches (bench.load's fusion completeness)
        fu = lines.counters.reasons(p, "fused_uavs")
        if sum(fu.values()):
            shares.append(fu.get("3", 0) / sum(fu.values()))
    notes["fused_all_uavs_share"] = round(min(shares), 4) if shares else None
    (work / "run.json").write_text(json.dumps(notes, indent=1) + "\n")
    return notes


def _dropped(c: Counters, payloads: list[str], stale_at_start: dict[str, int]) -> dict[str, int]:
    """Every loss the processes count (bench.load's counters): detection batches published and not
    received, refusals, scans left without a pose once a payload had used its first (before that it
    is still connecting to its autopilot), Zenoh receive overflows."""
    out = {}
    pub = c.sitl_stats or {}
    for i, p in enumerate(payloads):
        sent = int(pub.get(f"uav{i + 1}", {}).get("published", 0))
        out[f"{p}_detection_batches_lost"] = max(0, sent - c.get(p, "batches_in") - c.get(p, "refused", True))
        out[f"{p}_refused"] = c.get(p, "refused", summary=True)
        out[f"{p}_stale_pose"] = max(0, c.get(p, "stale_pose") - stale_at_start.get(p, 0))
        out[f"{p}_peer_refused"] = c.get(p, "peer_refused", summary=True)
        out[f"{p}_zenoh_dropped"] = c.bus(p, "zenoh_dropped")
    out["groundlink_refused"] = c.get("groundlink", "refused", summary=True)
    out["groundlink_zenoh_dropped"] = c.bus("groundlink", "zenoh_dropped")
    out["sitl_scans_without_pose"] = sum(int(v.get("scans_without_pose", 0)) for v in pub.values())
    return out


# ----------------------------------------------------------------------------------- scoring, output


def score_dir(work: Path) -> tuple[RunScore, dict]:
    """One kept run's score (bench.alert_scoring) and how its records were read."""
    console = read_console_log(work / "console.log")
    inp, read = load_run(work / "sitl", work / "record.db", console)
    return score_run(inp), read


def _f(v, nd: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def _run_detail(spec: dict, notes: dict, sc: RunScore, read: dict) -> dict:
    a = aggregate([sc])
    return {"run": RunSpec(**spec).name, "split": split_of(spec["network"], spec["seed"]), **spec,
            "dropped": notes.get("dropped"), "wall_s": notes.get("wall_s"),
            "fused_all_uavs_share": notes.get("fused_all_uavs_share"),
            "clock_anchors": read.get("clock_anchors"), "clock_anchor_spread_sim_s": read.get(
                "clock_anchor_spread_sim_s"),
            **{k: a[k] for k in ("weaving_recall", "false_alarms_per_vehicle_hour",
                                 "worrying_false_alarms_per_vehicle_hour", "precision", "latency_s_p50",
                                 "tracks_per_vehicle", "hops_per_track_minute", "position_error_m",
                                 "vehicle_hours", "alerts", "true_alerts", "cross_alerts", "false_alarms",
                                 "unassociated_alerts", "alerts_not_at_console")},
            "cases": sum(b["cases"] for b in a["by_behaviour"].values()),
            "caught": sum(b["caught"] for b in a["by_behaviour"].values())}


def _table(details: list[dict], by_profile: dict[str, dict]) -> None:
    cols = ("run", "split", "alerts", "true", "cross", "FA", "FA/vh", "wFA/vh", "prec", "caught", "lat50",
            "trk/veh", "hop/min", "err m", "veh h", "drop")
    print(" ".join(f"{c:>8}" if i else f"{c:<34}" for i, c in enumerate(cols)))
    for d in details:
        row = (d["run"], d["split"], d["alerts"], d["true_alerts"], d["cross_alerts"], d["false_alarms"],
               _f(d["false_alarms_per_vehicle_hour"]), _f(d["worrying_false_alarms_per_vehicle_hour"]),
               _f(d["precision"]), f"{d['caught']}/{d['cases']}", _f(d["latency_s_p50"], 1),
               _f(d["tracks_per_vehicle"]), _f(d["hops_per_track_minute"]), _f(d["position_error_m"]),
               _f(d["vehicle_hours"]), _f(d["dropped"]))
        print(" ".join(f"{v!s:>8}" if i else f"{v!s:<34}" for i, v in enumerate(row)))
    for profile, agg in by_profile.items():
        for subset in ("all", "dev", "held_out"):
            a = agg if subset == "all" else agg.get(subset)
            if not a or not a["runs"]:
                continue
            print(f"\n{profile} profile, {subset} runs ({a['runs']}): {a['vehicle_hours']} ordinary "
                  "vehicle-hours"
                  f" in view; precision {_f(a['precision'])}, FA/vh {_f(a['false_alarms_per_vehicle_hour'])}"
                  f" (worrying {_f(a['worrying_false_alarms_per_vehicle_hour'])}), latency p50/p95 "
                  f"{_f(a['latency_s_p50'], 1)}/{_f(a['latency_s_p95'], 1)} s, tracks/vehicle "
                  f"{_f(a['tracks_per_vehicle'])}, hops/track-min {_f(a['hops_per_track_minute'], 3)}, "
                  f"position error median {_f(a['position_error_m'])} m "
                  f"(RMS {_f(a['position_error_rms_m'])})")
            print(f"  {'behaviour':<18} {'recall':>7} {'caught':>8} {'FA':>5} {'FA/vh':>7} {'wFA/vh':>7} "
                  f"{'lat50':>7} {'lat95':>7}")
            for b, v in a["by_behaviour"].items():
                counts = v["cases"] + v["false_alarms"] + v["true_alerts"] + v["cross_alerts"]
                if not counts and b not in BEHAVIOURS:
                    continue
                print(f"  {b:<18} {_f(v['recall']):>7} {v['caught']:>4}/{v['cases']:<3} "
                      f"{v['false_alarms']:>5} "
                      f"{_f(v['false_alarms_per_vehicle_hour']):>7} "
                      f"{_f(v['worrying_false_alarms_per_vehicle_hour']):>7} {_f(v['latency_s_p50'], 1):>7} "
                      f"{_f(v['latency_s_p95'], 1):>7}")


def summarise(results: list[tuple[dict, dict, RunScore, dict]]) -> dict:
    """The JSON of the module doc from (spec, notes, score, read notes) of every run."""
    details = [_run_detail(s, n, sc, rd) for s, n, sc, rd in results]
    by_profile = {}
    for profile in PROFILES:
        mine = [(s, sc) for s, _, sc, _ in results if s["profile"] == profile]
        agg = aggregate([sc for _, sc in mine])
        for subset in ("held_out", "dev"):
            agg[subset] = aggregate([sc for s, sc in mine if split_of(s["network"], s["seed"]) == subset])
        by_profile[profile] = agg
    _table(details, by_profile)
    out = dict(by_profile["paper"])
    out["eo_lrf"] = by_profile["eo-lrf"]
    out["dropped"] = sum(int(n.get("dropped") or 0) for _, n, _, _ in results)
    out["run_details"] = details
    return out


# ----------------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m bench.alerts", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"one short run per profile (grid, seed 1, {QUICK['vehicles']} vehicles, "
                         f"{QUICK['duration']:g} sim s, inject {QUICK['inject']}; explicit flags still win)")
    ap.add_argument("--only", choices=("all", "dev", "held_out"), default="all",
                    help="which runs (default all)")
    ap.add_argument("--profiles", default=",".join(PROFILES), help="sensor profiles (default paper,eo-lrf)")
    ap.add_argument("--match", metavar="TEXT", help="only the runs whose name holds TEXT (e.g. grid-s2)")
    ap.add_argument("--vehicles", type=int, default=DEFAULTS["vehicles"], help="vehicles (default 40)")
    ap.add_argument("--duration", type=float, default=DEFAULTS["duration"], metavar="S",
                    help="sim seconds a run (default 600)")
    ap.add_argument("--speedup", type=float, default=DEFAULTS["speedup"],
                    help="sim clock speed-up (default 10)")
    ap.add_argument("--inject", default=DEFAULTS["inject"], help=f"behaviours injected (default {INJECT})")
    ap.add_argument("--ready-timeout", type=float, default=90.0, metavar="S", help="wall s to READY (90)")
    ap.add_argument("--keep", metavar="DIR", help="keep every run's files in DIR/<run>/")
    ap.add_argument("--map", action="store_true",
                    help="give the payloads and the ground link the run's network as their [map]")
    ap.add_argument("--score", metavar="DIR", help="score the runs kept in DIR (by --keep), without running")
    return ap


def _apply_quick(args: argparse.Namespace, argv: list[str]) -> None:
    given = {a.split("=")[0] for a in argv if a.startswith("--")}
    for k, v in QUICK.items():
        if f"--{k}" not in given:
            setattr(args, k, v)


def _interrupt(signum: int, frame: object) -> None:
    """SIGTERM as Ctrl-C: the run unwinds through its ``finally`` (children stopped by PID)."""
    raise KeyboardInterrupt


def _score_kept(root: Path) -> list[tuple[dict, dict, RunScore, dict]]:
    out = []
    for rj in sorted(root.glob("*/run.json")):
        notes = json.loads(rj.read_text())
        sc, read = score_dir(rj.parent)
        out.append((notes["spec"], notes, sc, read))
    if not out:
        raise ValueError(f"{root}: no */run.json (runs kept by --keep)")
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    if args.quick:
        _apply_quick(args, argv)
    args.profiles = [p.strip() for p in args.profiles.split(",") if p.strip()]
    bad = [p for p in args.profiles if p not in PROFILES]
    checks = {"profiles": not bad and bool(args.profiles), "vehicles": args.vehicles >= 1,
              "duration": args.duration > 0, "speedup": args.speedup > 0,
              "ready_timeout": args.ready_timeout > 0}
    for k, ok in checks.items():
        if not ok:
            print(f"bench.alerts: --{k.replace('_', '-')}={getattr(args, k)!r}: out of range",
                  file=sys.stderr)
            return 2
    if args.score:
        try:
            results = _score_kept(Path(args.score))
        except (OSError, ValueError, KeyError) as exc:
            print(f"bench.alerts: --score {args.score}: {exc}", file=sys.stderr)
            return 2
        print(json.dumps(summarise(results)))
        return 0
    missing = emulator_missing()
    if missing:
        print(f"bench.alerts: the emulator lacks {', '.join(missing)} (groundwatch-sitl run --help): "
              "bench.alerts needs its live SUMO traffic", file=sys.stderr)
        return 2
    specs = plan(args)
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="groundwatch-alerts-"))
    root.mkdir(parents=True, exist_ok=True)
    old_term = signal.signal(signal.SIGTERM, _interrupt)
    results, failed = [], []
    try:
        for k, spec in enumerate(specs, 1):
            work = root / spec.name
            if work.exists():
                shutil.rmtree(work)
            try:
                notes = run_one(spec, work, args.ready_timeout, k, len(specs))
            except ChildError as exc:  # every child of the run is stopped; the other runs still count
                failed.append({"run": spec.name, "error": str(exc).splitlines()[0][:300]})
                print(f"bench.alerts: run {spec.name}: a component failed: {exc}", file=sys.stderr)
                continue
            sc, read = score_dir(work)
            results.append((asdict(spec), notes, sc, read))
            a = aggregate([sc])
            _say(f"run {k}/{len(specs)} {spec.name} done in {notes['wall_s']:g} s: {a['alerts']} alerts "
                 f"({a['true_alerts']} true, {a['false_alarms']} false), cases caught "
                 f"{sum(b['caught'] for b in a['by_behaviour'].values())}/"
                 f"{sum(b['cases'] for b in a['by_behaviour'].values())}, dropped {notes['dropped']}")
    except KeyboardInterrupt:
        print("bench.alerts: interrupted; every component stopped", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, old_term)
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    if not results:
        print("bench.alerts: no run completed", file=sys.stderr)
        return 1
    out = summarise(results)
    out["failed_runs"] = failed
    print(json.dumps(out))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
