"""``python -m bench.latency``: from a detection's publication to the alert's arrival at the console.

The real chain, each part its own process on loopback (as ``python -m sitl.demo`` starts them):
``groundwatch-sitl run`` (two UAVs, paper noise; the sensors publish DetectionBatch on Zenoh) ->
two ``groundwatch-payload`` (track, fuse, publish fused tracks) -> ``groundwatch-groundlink run``
(recognition, STATUSTEXT) -> ``groundwatch-groundlink console --plain`` (MAVLink UDP on 127.0.0.1).

Why it stays on synthetic traffic: it measures the chain's latency from the moment the rule's evidence
is complete on the true trajectory, which needs a manoeuvre whose feature can be computed exactly on
the truth and repeated at known times; SUMO traffic would add association errors to a timing figure.
The latency of alerts in real traffic, from the end of an injected behaviour to the console, is
``bench.alerts``' ``latency_s_p50``/``latency_s_p95``.

Traffic (written as a truth CSV, read by the emulator): ``--vehicles`` cars, each on its own
stadium-shaped circuit near the orbit centre (straight legs East and West joined by left U-turns of
radius 15 m at 8 m/s), starts staggered; each makes ``--turns`` U-turns 70 s apart (beyond the ground
link's 60 s repeat interval, so each U-turn is alerted afresh). The rule is the default behaviours'
``turn-back`` (groundlink/behaviours/default.toml: u_turn_deg >= 150 over a 60-sample window).

What is measured, per alert: the console's own arrival stamp (its ``--plain`` line's UTC time) minus
the wall time at which this process received (on Zenoh, loopback) the first detection batch -- of
either UAV -- measured at or after t*, where t* is the traffic time at which the rule's evidence is
complete on the TRUE trajectory: the first sample after the U-turn began at which the rule's feature
(groundlink.behaviours.features, the same code and parameters, on the truth at the scan rate) reaches
the rule's minimum. The behaviour's window (30 s of driving that must elapse anyway) is therefore not
in the figure; what is: the sensor's publication, tracking, fusion and the exchange between payloads,
the ground link's fixed-lag smoothing and decision lag (sim time, so divided by the speed-up) and its
every-N-samples recognition, and the STATUSTEXT to the console. The sim-time parts shrink with the
speed-up. The table splits each latency: "waited msg s", the message time from t* to the newest
detection published before the alert arrived (what the ground link's lags and cadence make the chain
wait for, in sim seconds -- and any backlog of a process that does not keep up with the speed-up), and
"after last det ms", the wall time from that detection's publication to the arrival.

Measured (2 cores, shared; 2026-12-23): at x1, 12 cars x 2 U-turns, 23 of 24 U-turns alerted: p50
22.5 s, p99 26.2 s, max 26.5 s, almost all of it message time the ground link waits (the default
profile's decision lag of 39 samples + smoother_lag_samples 4 = 21.5 s, and its every_samples = 8
cadence, up to 3.5 s more); 28 ms after the last detection. With every_samples = 4 in the same run
(another tree): p50 22.5 s, p99 24.2 s, max 24.5 s. (Earlier figures, p50 ~12.6 s, were of a profile
with a decision lag of 16 samples.) At x5 the message-time part shrinks 5x, but the ground link fell
behind on later U-turns (waited up to ~26 message s; measured with that earlier profile).

The operator view (``[web]``, groundlink.web) is on and open in a headless Chromium (bench.browser) for
the whole run (``--no-page``: not): for every alert, of any rule, the time from its commit in the record
(``written_wall_s``, just before it is sent) to its row in the page (the page's ``Date.now()`` when it
inserted it; one machine, one clock): ``page_p50_ms``, ``page_p99_ms``. Measured (2026-12-24, x1, 12 cars
x 2 U-turns, beside other benches): 41 alerts, p50 11.2 ms, p99 51.2 ms, max 56.7 ms.

Each alert is matched to the U-turn of its vehicle (its fused track paired with the truth,
sitl.demo_score) whose t* is nearest the alert's own message time; alerts matching none (further
than 15 s) are counted as unmatched. Last line: one JSON object with ``p50_ms``, ``p99_ms``,
``alerts`` (matched alerts), ``page_p50_ms``, ``page_p99_ms``, and more.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import re
import shutil
import sys
import tempfile
import time
import tomllib
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundlink.behaviours.features import FeatureParams, Kinematics, compute
from payload import keys, wire
from sitl.demo import Listener, groundlink_toml, payload_toml
from sitl.demo_procs import ChildError, Children, free_tcp_base, free_tcp_port, free_udp_base, script
from sitl.demo_score import score_fused, track_label
from sitl.traffic.scenarios import ORBIT_CENTRE_XY_M
from sitl.traffic.truth import Traffic, trajectory_from_positions, write_truth_csv

__all__ = ["UTurn", "build_traffic", "circuit", "evidence_times", "main", "match_alerts", "percentile_ms"]

RULES = Path(__file__).resolve().parents[1] / "groundlink" / "behaviours" / "default.toml"
SPEED_MPS = 8.0
RADIUS_M = 15.0
FIRST_LEG_S = 25.0
LEG_S = 66.0  # + the U-turn's pi r / v = 5.9 s: U-turns 71.9 s apart
STAGGER_S = 2.5
LANE_GAP_M = 2 * RADIUS_M + 25.0
DT_S = 0.1  # truth sampling
SCAN_DT_S = 0.5  # the sensor's 2 Hz: the ground link's samples
MATCH_S = 15.0
LAST_LEG_S = 30.0  # after the last U-turn: t* (~10 s) and the ground link's ~15 s decision lag


@dataclass(frozen=True)
class UTurn:
    """One U-turn: vehicle id, its index, the traffic time it begins and t* (evidence complete)."""

    vehicle_id: str
    index: int
    t_begin_s: float
    t_star_s: float


def turn_back_rule(path: Path = RULES) -> tuple[int, float, FeatureParams, str]:
    """(window samples, minimum degrees, feature parameters, feature name) of the ``turn-back`` rule
    (its feature condition: ``u_turn_deg`` in the default library, ``turn_back_deg`` before it)."""
    doc = tomllib.loads(path.read_text())
    rule = next(r for r in doc["rule"] if r["name"] == "turn-back")
    cond = next(c for c in rule["when"] if "feature" in c)
    fp = doc.get("features", {})
    return int(rule["window"]), float(cond["min"]), FeatureParams(**fp), str(cond["feature"])


def circuit(vehicle_id: str, t0_s: float, y0_m: float, turns: int
            ) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Positions (n, 2) at times (n,) of one car from ``t0_s``: East from x = 700 m at ``y0_m``, then
    ``turns`` left U-turns joined by legs of LEG_S; returns (t, pos, the U-turns' begin times)."""
    t_turn = math.pi * RADIUS_M / SPEED_MPS
    segs: list[tuple[str, float]] = [("line", FIRST_LEG_S)]
    for k in range(turns):
        segs.append(("turn", t_turn))
        segs.append(("line", LEG_S if k < turns - 1 else LAST_LEG_S))
    total = sum(d for _, d in segs)
    t = np.arange(0.0, total + 1e-9, DT_S)
    pos = np.empty((t.size, 2))
    begins = []
    p = np.array([700.0, y0_m])
    heading = 0.0  # East
    t_acc = 0.0
    for kind, dur in segs:
        if kind == "turn":
            begins.append(t0_s + t_acc)
        sel = (t >= t_acc - 1e-9) & (t < t_acc + dur - 1e-9) if t_acc + dur < total else t >= t_acc - 1e-9
        tau = t[sel] - t_acc
        if kind == "line":
            d = np.array([math.cos(heading), math.sin(heading)])
            pos[sel] = p + SPEED_MPS * tau[:, None] * d
            p = p + SPEED_MPS * dur * d
        else:  # left turn about the centre on the left
            c = p + RADIUS_M * np.array([-math.sin(heading), math.cos(heading)])
            a0 = heading - math.pi / 2
            a = a0 + SPEED_MPS * tau / RADIUS_M
            pos[sel] = c + RADIUS_M * np.stack([np.cos(a), np.sin(a)], axis=1)
            heading += math.pi
            p = c + RADIUS_M * np.array([math.cos(a0 + math.pi), math.sin(a0 + math.pi)])
        t_acc += dur
    return t + t0_s, pos, begins


def evidence_times(t_s: np.ndarray, pos: np.ndarray, begins: list[float], window: int, min_deg: float,
                   params: FeatureParams, feature: str = "u_turn_deg") -> list[float]:
    """t* of each U-turn: the first scan-rate sample at or after its begin at which the rule's
    ``feature`` of the truth reaches ``min_deg`` (NaN when never)."""
    ts = np.arange(t_s[0], t_s[-1] + 1e-9, SCAN_DT_S)
    xy = np.stack([np.interp(ts, t_s, pos[:, 0]), np.interp(ts, t_s, pos[:, 1])], axis=1)
    vel = np.gradient(xy, ts, axis=0)
    f = compute(feature, Kinematics(ts, xy, vel), window, params)
    out = []
    for b in begins:
        hit = np.nonzero((ts >= b) & (f >= min_deg))[0]
        out.append(float(ts[hit[0]]) if hit.size else float("nan"))
    return out


def build_traffic(vehicles: int, turns: int) -> tuple[Traffic, list[UTurn], float]:
    """The traffic, its U-turns with t*, and its duration (traffic s)."""
    window, min_deg, params, feature = turn_back_rule()
    trajs, uturns = [], []
    y_first = ORBIT_CENTRE_XY_M[1] - LANE_GAP_M * (vehicles - 1) / 2
    end = 0.0
    for k in range(vehicles):
        vid = f"uturn{k:02d}"
        t, pos, begins = circuit(vid, k * STAGGER_S, y_first + k * LANE_GAP_M, turns)
        trajs.append(trajectory_from_positions(vid, t, pos))
        stars = evidence_times(t, pos, begins, window, min_deg, params, feature)
        for i, (b, ts) in enumerate(zip(begins, stars, strict=True)):
            uturns.append(UTurn(vid, i, b, ts))
        end = max(end, float(t[-1]))
    return Traffic(trajs), uturns, end


def _utc_s(stamp: str) -> float:
    return dt.datetime.strptime(stamp, "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=dt.UTC).timestamp()


def percentile_ms(lat_s: list[float], q: float) -> float:
    """The ``q`` percentile (0..100, linear interpolation) of latencies in s, in ms (NaN if none)."""
    return float(np.percentile(np.asarray(lat_s) * 1e3, q)) if lat_s else float("nan")


def match_alerts(alerts: list[tuple[str, float]], uturns: list[UTurn]) -> list[tuple[int, UTurn | None]]:
    """For each alert (vehicle id, traffic time), the U-turn of that vehicle whose t* is nearest
    (within MATCH_S; None otherwise); each U-turn at most once."""
    used: set[tuple[str, int]] = set()
    out = []
    for i, (vid, t) in enumerate(alerts):
        cands = [u for u in uturns if u.vehicle_id == vid and math.isfinite(u.t_star_s)
                 and (u.vehicle_id, u.index) not in used and abs(u.t_star_s - t) <= MATCH_S]
        best = min(cands, key=lambda u: abs(u.t_star_s - t), default=None)
        if best is not None:
            used.add((best.vehicle_id, best.index))
        out.append((i, best))
    return out


def _page_latencies(browser, db: Path) -> list[float]:
    """Seconds from each alert's commit in the record (``written_wall_s``, just before it is sent) to its
    row in the operator view's page (the page's own ``Date.now()`` when it inserted it; one clock)."""
    from groundlink.record import Record

    shown = browser.js("return gw.alertShownMs")
    with Record(db, readonly=True) as rec:
        rows = rec.alerts()
    return [shown[str(r.alert.seq)] / 1e3 - r.written_wall_s for r in rows if str(r.alert.seq) in shown]


def run_once(args: argparse.Namespace, work: Path, rep: int, page: list[float] | None = None) -> list[dict]:
    """One run of the chain; a row per console alert of the turn-back rule. With ``page`` (a list), the
    operator view is on and open in a headless browser, and each alert's record -> page time is added."""
    traffic, uturns, end_s = build_traffic(args.vehicles, args.turns)
    write_truth_csv(traffic, work / "traffic.csv")
    swarm = "latency"
    udp_base, tcp_base, console_port = free_udp_base(2), free_tcp_base(2), free_udp_base(1)
    eps = [f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(4)]
    arrivals: list[tuple[float, str, str]] = []  # console stamp, track label, behaviour
    rx = re.compile(r"^(\S+Z) \S+ level=\S+ track=(\S+) behaviour=(\S+)")

    def on_line(name: str, line: str, wall_s: float) -> None:
        m = rx.match(line)
        if name == "console" and m:
            arrivals.append((_utc_s(m.group(1)), m.group(2), m.group(3)))

    children = Children(on_line)
    listener = browser = None
    detections: list[tuple[float, float]] = []  # (traffic t, wall rx)
    mono_to_wall = time.time() - time.monotonic()
    try:
        def start(name, cmd, ready):
            c = children.start(name, cmd)
            c.wait_line(ready, args.ready_timeout)
            return c

        start("console", [script("groundwatch-groundlink"), "console", "--plain", "--mavlink",
                          f"udpin:127.0.0.1:{console_port}"], r"console: listening on")
        for i in (1, 2):
            cfg = work / f"payload{i}.toml"
            cfg.write_text(payload_toml(i, swarm, udp_base + 10 * (i - 1), eps[i - 1], eps[: i - 1],
                                        work / f"state{i}"))
            start(f"payload{i}", [script("groundwatch-payload"), "--config", str(cfg)], r"READY uav=\d+")
        gl = work / "groundlink.toml"
        gl.write_text(groundlink_toml(swarm, eps[3], eps[:2], console_port, tcp_base, work / "record.db")
                      + ("\n[web]\nenabled = true\nport = 0\n" if page is not None else ""))
        glc = start("groundlink", [script("groundwatch-groundlink"), "run", "--config", str(gl)],
                    r"READY swarm=")
        if page is not None:  # the operator view open in a headless browser for the whole run
            from bench.browser import Browser

            url = glc.wait_line(r"READY swarm=\S+.* web=(\S+)", args.ready_timeout).group(1)
            browser = Browser(work / "browser-profile")
            browser.driver.get(url)
            browser.wait_js("window.gw && gw.ready && gw.connected", 30.0, "the operator view")
        listener = Listener(swarm, [eps[0], eps[1], eps[3]])
        det_rx = listener.bus.subscribe(keys.all_detections_expr(swarm), capacity=100_000)
        record = work / "sitl"
        sitl = start("sitl", [
            script("groundwatch-sitl"), "run", "--traffic", str(work / "traffic.csv"),
            "--orbit-centre", f"{ORBIT_CENTRE_XY_M[0]},{ORBIT_CENTRE_XY_M[1]}", "--uavs", "2",
            "--speedup", str(args.speedup), "--duration", str(end_s), "--seed", str(args.seed + rep),
            "--base-port", str(tcp_base), "--udp-base-port", str(udp_base), "--swarm", swarm,
            "--zenoh-listen", eps[2], "--zenoh-connect", eps[0], "--zenoh-connect", eps[1],
            "--record", str(record)], r"^READY uavs=2")
        offset = json.loads((record / "meta.json").read_text())["uavs"][0]["clock_offset_s"]
        deadline = time.monotonic() + end_s / args.speedup + 120.0
        while sitl.running() and time.monotonic() < deadline:
            listener.pump(0.2)
            for s in det_rx.drain():
                b = wire.decode(s.payload, expect=wire.DetectionBatch)
                detections.append((b.t_s - offset, s.rx_monotonic_s + mono_to_wall))
            bad = [c.name for c in children.failed() if c is not sitl]
            if bad:
                raise ChildError(f"exited during the run: {bad}")
        drain_end = time.monotonic() + 3.0
        while time.monotonic() < drain_end:
            listener.pump(0.2)
        if browser is not None:
            page.extend(_page_latencies(browser, work / "record.db"))
    finally:
        if browser is not None:
            browser.close()
        children.close()
        if listener is not None:
            listener.close()
    # vehicles of the alerted tracks, and each alert's message time (Zenoh alerts, same order per track)
    sc = {u: score_fused(listener.fused.get(u, []), traffic, offset, 0.0) for u in (1, 2)}
    vehicle_of = {track_label(t): v for s in sc.values() for t, v in s.vehicle_of().items()}
    z_times: dict[tuple[str, str], list[float]] = defaultdict(list)
    for a in listener.alerts:
        z_times[(track_label(a.track_id), a.behaviour)].append(a.t_s - offset)
    taken: dict[tuple[str, str], int] = defaultdict(int)
    alerts, rows = [], []
    for wall, label, beh in arrivals:
        k = taken[(label, beh)]
        taken[(label, beh)] += 1
        ts = z_times[(label, beh)]
        alerts.append((wall, label, beh, vehicle_of.get(label, "?"), ts[k] if k < len(ts) else float("nan")))
    det = sorted(detections)
    det_t = np.array([d[0] for d in det])
    det_w = np.array([d[1] for d in det])
    by_w = np.argsort(det_w)
    det_w_sorted, det_by_w_t = det_w[by_w], det_t[by_w]
    turn_alerts = [a for a in alerts if a[2] == "turn-back"]
    for (_, u), a in zip(match_alerts([(a[3], a[4]) for a in turn_alerts], uturns), turn_alerts, strict=True):
        row = {"run": rep, "track": a[1], "vehicle": a[3], "t_alert_s": a[4], "uturn": None,
               "latency_s": None}
        if u is not None:
            j = int(np.searchsorted(det_t, u.t_star_s - 1e-6))
            if j < det_t.size:
                first = det_w[j:][det_t[j:] <= det_t[j] + 1e-6].min()  # either UAV's first batch at >= t*
                row.update(uturn=u.index, t_star_s=u.t_star_s, latency_s=a[0] - float(first))
                # split: message time the chain waited past t* (the newest detection published before the
                # arrival) and the wall time from that detection's publication to the arrival
                last = int(np.searchsorted(det_w_sorted, a[0])) - 1
                if last >= 0:
                    row.update(wait_msg_s=float(det_by_w_t[last]) - u.t_star_s,
                               after_last_s=a[0] - float(det_w_sorted[last]))
        rows.append(row)
    others = [a for a in alerts if a[2] != "turn-back"]
    if others:
        print(f"run {rep}: {len(others)} other alerts: " + ", ".join(f"{a[2]} on {a[3]}" for a in others))
    print(f"run {rep}: {len(uturns)} U-turns, {len(turn_alerts)} turn-back alerts at the console", flush=True)
    return rows


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m bench.latency", description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", type=int, default=12, help="cars, each U-turning (default 12)")
    ap.add_argument("--turns", type=int, default=2, help="U-turns per car (default 2)")
    ap.add_argument("--repeats", type=int, default=1, help="runs of the whole chain (default 1)")
    ap.add_argument("--speedup", type=float, default=1.0,
                    help="sim clock speed-up (default 1: real time, what an operator sees)")
    ap.add_argument("--seed", type=int, default=0, help="sensor noise seed of the first run (default 0)")
    ap.add_argument("--ready-timeout", type=float, default=60.0, metavar="S", help="wall s to READY (60)")
    ap.add_argument("--no-page", dest="page", action="store_false",
                    help="no operator view in a browser (the alert -> page figure is left out)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    for name in ("vehicles", "turns", "repeats"):
        if getattr(args, name) < 1:
            print(f"bench.latency: --{name}={getattr(args, name)}: must be >= 1", file=sys.stderr)
            return 2
    if not args.speedup > 0:
        print(f"bench.latency: --speedup={args.speedup}: must be > 0", file=sys.stderr)
        return 2
    rows, page = [], ([] if args.page else None)
    for rep in range(args.repeats):
        work = Path(tempfile.mkdtemp(prefix="groundwatch-latency-"))
        try:
            rows += run_once(args, work, rep, page)
        except ChildError as exc:
            print(f"bench.latency: a component failed: {exc}", file=sys.stderr)
            return 1
        finally:
            shutil.rmtree(work, ignore_errors=True)
    print(f"{'run':>3} {'vehicle':<8} {'track':<9} {'uturn':>5} {'t* s':>7} {'alert t s':>9} "
          f"{'latency ms':>10} {'waited msg s':>12} {'after last det ms':>17}")
    nan = float("nan")
    for r in rows:
        lat = r["latency_s"]
        print(f"{r['run']:>3} {r['vehicle']:<8} {r['track']:<9} {str(r['uturn']):>5} "
              f"{r.get('t_star_s', nan):>7.1f} {r['t_alert_s']:>9.1f} "
              f"{'-' if lat is None else f'{lat * 1e3:.0f}':>10} {r.get('wait_msg_s', nan):>12.2f} "
              f"{r.get('after_last_s', nan) * 1e3:>17.0f}")
    lat = [r["latency_s"] for r in rows if r["latency_s"] is not None]
    n_turns = args.vehicles * args.turns * args.repeats
    summary = {
        "p50_ms": round(percentile_ms(lat, 50), 1), "p99_ms": round(percentile_ms(lat, 99), 1),
        "alerts": len(lat), "unmatched_alerts": len(rows) - len(lat), "uturns": n_turns,
        "max_ms": round(max(lat) * 1e3, 1) if lat else None, "speedup": args.speedup,
        "p50_waited_msg_s": round(
            percentile_ms([r["wait_msg_s"] for r in rows if "wait_msg_s" in r], 50) / 1e3, 3),
        "p50_after_last_detection_ms": round(
            percentile_ms([r["after_last_s"] for r in rows if "after_last_s" in r], 50), 1),
        "measured": "console arrival wall time - wall time of the first detection published at or after the "
                    "truth's evidence time t* of the turn-back rule (the rule's 30 s window excluded)",
    }
    if page is not None:  # every alert (any rule): the record's commit -> its row in the operator view
        summary.update(page_alerts=len(page), page_p50_ms=round(percentile_ms(page, 50), 1),
                       page_p99_ms=round(percentile_ms(page, 99), 1),
                       page_max_ms=round(max(page) * 1e3, 1) if page else None)
        print(f"alert raised -> shown in the operator view (headless Chromium), {len(page)} alerts: "
              f"p50 {summary['page_p50_ms']} ms, p99 {summary['page_p99_ms']} ms")
    print(f"{len(lat)} alerts matched of {n_turns} U-turns: p50 {summary['p50_ms']} ms, "
          f"p99 {summary['p99_ms']} ms at x{args.speedup:g}")
    summary = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in summary.items()}
    print(json.dumps(summary))  # strict JSON: no NaN
    return 0


if __name__ == "__main__":
    sys.exit(main())
