"""``python -m sitl.demo`` (``make demo``): the whole system on one machine, each part its own process.

Started, in this order, over real MAVLink UDP/TCP and Zenoh on loopback (127.0.0.1, free ports,
multicast scouting off everywhere):

1. the alert console, ``groundwatch-groundlink console --plain --mavlink udpin:127.0.0.1:P``;
2. two payloads, ``groundwatch-payload --config payloadN.toml`` (uav 1 listens on Zenoh, uav 2 listens
   and connects to uav 1; MAVLink ``udpin`` where its emulated vehicle sends);
3. the ground link, ``groundwatch-groundlink run --config groundlink.toml`` (connects to both payloads,
   STATUSTEXT to the console and to both emulated autopilots over their TCP ports);
4. the SITL emulator, ``groundwatch-sitl run --scenario town`` (two UAVs on the paper's orbits, paper
   noise) with ``--record``: live SUMO traffic (sitl.traffic.sumo_live) on a small town grid with
   traffic lights (4 x 4 junctions 220 m apart, two lanes each way), ``--vehicles`` vehicles of the mix
   kept on it, and one weaving vehicle injected through TraCI (``weaving0``); its truth, the lane
   changes and the weave's interval are written beside the record when the emulator stops.

The ground link serves the operator view (``[web]`` on 127.0.0.1, groundlink.web, with the town's road
network as ``[map]``): its URL is printed (``demo: operator view: URL``); with ``--keep-running`` the
ground link and the page stay up after the summary until Ctrl-C (exit 0 then).

Each waits for its ``READY`` line (bounded: ``--ready-timeout``). While the run lasts, the console's
alert lines are printed as they arrive, prefixed ``ALERT``; this process also listens on Zenoh to the
fused tracks and the structured alerts. When the emulator ends (``--duration`` sim s at
``--speedup``), the rest are stopped and a summary printed: fused tracks seen, fused error against the
recorded truth (sitl.demo_score), alerts by behaviour and level (console, Zenoh, SQLite record, and the
STATUSTEXTs the emulated autopilots logged), how many alerts were raised and on how many vehicles,
``worrying alerts: M, on the weaving vehicle: K``, and whether the weaving vehicle was caught -- as it
was: on real traffic most alerts are false (``python -m bench.alerts`` measures how many).

Exit code 0; 1 if a component failed (exited early, not READY in time, or a non-zero exit when
stopped); 130 on SIGINT/SIGTERM. Every child runs in its own process group and is stopped by PID in
``finally`` (SIGTERM, then SIGKILL), so none is left behind; the PIDs are printed (``demo: pids``).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

from payload import keys, wire
from payload.adapters.zenoh_bus import Bus, ZenohSettings
from sitl.demo_procs import Child, ChildError, Children, free_tcp_base, free_tcp_port, free_udp_base, script
from sitl.demo_score import score_fused, track_label
from sitl.traffic.scenarios import ORBIT_CENTRE_XY_M
from sitl.traffic.truth import read_truth_csv

__all__ = ["Listener", "build_parser", "groundlink_toml", "main", "payload_toml", "weaving_vehicles"]

SETTLE_S = 20.0  # traffic seconds before the fused error is scored (initiation, confirmation, fusion)
DRAIN_S = 3.0  # wall seconds after the emulator ends for the last alerts to arrive
ALERT_RX = r"level=(?P<level>\S+) track=(?P<track>\S+) behaviour=(?P<behaviour>\S+)"


def _say(msg: str) -> None:
    print(f"demo: {msg}", flush=True)


TOWN_SIZE, TOWN_BLOCK_M = 4, 220.0  # the demo's town: 4 x 4 junctions, 220 m blocks (~660 m a side)


def weaving_vehicles(record: Path) -> dict[str, tuple[float, float] | None]:
    """The injected weavers of a live SUMO record (``behaviours.csv``): id -> (t_start, t_end) of the
    weave, None when it did not happen in full."""
    import csv

    out: dict[str, tuple[float, float] | None] = {}
    path = record / "behaviours.csv"
    if not path.exists():
        return out
    with path.open() as fh:
        for r in csv.DictReader(fh):
            if r["behaviour"] == "weaving":
                done = r["status"] == "done" and r["t_start_s"] and r["t_end_s"]
                out[r["vehicle_id"]] = (float(r["t_start_s"]), float(r["t_end_s"])) if done else None
    return out


def town_network(work: Path) -> tuple[Path, tuple[float, float]]:
    """The demo town's network, made here and handed to the emulator as a file (so that the page draws the
    roads the traffic drives on), and its ENU offset (the emulator's placement: its centre on the orbit
    centre)."""
    from payload.adapters.road_map import read_network
    from sitl.traffic.sumo_net import NetworkSpec, centring_offset, make_network

    net = make_network(NetworkSpec(kind="grid", size=TOWN_SIZE, block_m=TOWN_BLOCK_M, seed=0), work / "map")
    return net, centring_offset(read_network(net), ORBIT_CENTRE_XY_M)


def map_toml(net: Path, offset: tuple[float, float]) -> str:
    """The ``[map]`` section of a payload's or the ground link's configuration."""
    return f'\n[map]\nfile = "{net}"\noffset_enu_m = [{offset[0]!r}, {offset[1]!r}]\n'


def operator_view_toml(net: Path, offset: tuple[float, float], port: int = 0) -> str:
    """``[map]`` (``net`` placed at ``offset``) and ``[web]`` (the operator view on 127.0.0.1, no login: the
    loopback default)."""
    return (map_toml(net, offset)
            + f"\n[web]\nenabled = true\nbind = \"127.0.0.1\"\nport = {int(port)}\n"
            "sensor_fov_deg = [360.0, 180.0]\nsensor_max_range_m = 5000.0\n")  # the emulator's radar


def payload_toml(uav: int, swarm: str, udp_port: int, listen: str, connect: list[str], state: Path,
                 status_interval_s: float = 5.0) -> str:
    # sped-up runs multiply wall-clock jitter: the same slack as tests/integration/procs.SPEEDUP_SLACK
    return f"""
[uav]
id = {uav}
swarm = "{swarm}"
[mavlink]
url = "udpin:127.0.0.1:{udp_port}"
statustext_interval_s = 5.0
stream_hz = 5.0
[zenoh]
mode = "peer"
listen = ["{listen}"]
connect = {json.dumps(connect)}
multicast_scouting = false
[fusion]
peer_timeout_s = 4.0
[pose]
max_gap_s = 1.5
max_wait_s = 2.0
[gimbal]
attitude = "body"
[process]
status_interval_s = {status_interval_s}
state_directory = "{state}"
"""


def groundlink_toml(swarm: str, listen: str, connect: list[str], console_port: int, tcp_base: int,
                     db: Path, n_uavs: int = 2, status_interval_s: float = 5.0, *,
                     uav_urls: list[str] | None = None, origin: tuple[float, float, float] | None = None,
                     roi_level: str | None = None) -> str:
    """The ground link's configuration for ``n_uavs`` emulated UAVs (TCP ``tcp_base + 10 i``; or the
    MAVLink ``uav_urls`` of systems 1, 2, ...), the console on UDP ``console_port``, Zenoh on loopback
    with multicast scouting off; ``origin`` (lat, lon, alt) when not the default; ``roi_level``: ROI
    commands from that level on (default none)."""
    urls = uav_urls if uav_urls is not None else [f"tcp:127.0.0.1:{tcp_base + 10 * i}" for i in range(n_uavs)]
    uavs = "".join(f'  {{ sysid = {i + 1}, url = "{u}" }},\n' for i, u in enumerate(urls))
    origin_toml = ("" if origin is None else
                   f"[origin]\nlat_deg = {origin[0]}\nlon_deg = {origin[1]}\nalt_m = {origin[2]}\n")
    roi_toml = "" if roi_level is None else f'roi = true\nroi_level = "{roi_level}"\n'
    return f"""
[swarm]
name = "{swarm}"
{origin_toml}[zenoh]
mode = "peer"
listen = ["{listen}"]
connect = {json.dumps(connect)}
multicast_scouting = false
[mavlink]
gcs_urls = ["udpout:127.0.0.1:{console_port}"]
uavs = [
{uavs}]
{roi_toml}[record]
path = "{db}"
[process]
status_interval_s = {status_interval_s}
"""


class Listener:
    """This process's Zenoh peer: every fused batch of both UAVs and every structured alert."""

    def __init__(self, swarm: str, connect: list[str]):
        self.bus = Bus(ZenohSettings(mode="peer", connect=tuple(connect), multicast_scouting=False)).open()
        self.rx = self.bus.subscribe(keys.all_tracks_expr(swarm, "fused"), capacity=200_000)
        self.rx_alerts = self.bus.subscribe(keys.alerts_key(swarm))
        self.fused: dict[int, list] = {1: [], 2: []}
        self.alerts: list = []
        self.refused = 0

    def pump(self, wait_s: float = 0.0) -> None:
        if wait_s > 0:
            self.bus.wait(wait_s)
        for s in self.rx.drain():
            try:
                b = wire.decode(s.payload, expect=wire.TrackBatch)
            except wire.WireError:
                self.refused += 1
                continue
            self.fused.setdefault(b.uav_id, []).append(b)
        for s in self.rx_alerts.drain():
            try:
                self.alerts.append(wire.decode_alert(s.payload))
            except wire.WireError:
                self.refused += 1

    def close(self) -> None:
        self.pump()
        self.bus.close()


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m sitl.demo", description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=300.0, metavar="S",
                    help="sim seconds (default 300: the paper's route)")
    ap.add_argument("--speedup", type=float, default=5.0, help="sim clock speed-up (default 5)")
    ap.add_argument("--vehicles", type=int, default=30,
                    help="vehicles SUMO keeps on the town's roads (default 30), the weaver besides")
    ap.add_argument("--seed", type=int, default=1, help="seed of the traffic and the sensors (default 1)")
    ap.add_argument("--ready-timeout", type=float, default=60.0, metavar="S",
                    help="wall seconds each process has to print READY (default 60)")
    ap.add_argument("--keep", metavar="DIR",
                    help="keep configs, record and logs in DIR (default: a temp dir, removed)")
    ap.add_argument("--keep-running", action="store_true",
                    help="after the summary, keep the ground link and its operator view up until Ctrl-C")
    ap.add_argument("--web-port", type=int, default=0, metavar="PORT",
                    help="the operator view's port on 127.0.0.1 (default 0: a free one, printed)")

    return ap


def _check_args(args: argparse.Namespace) -> None:
    for name in ("duration", "speedup", "ready_timeout"):
        v = getattr(args, name)
        if not v > 0:
            raise ValueError(f"--{name.replace('_', '-')}={v!r}: must be > 0")
    if args.vehicles < 0:
        raise ValueError(f"--vehicles={args.vehicles!r}: must be >= 0")


class Demo:
    """One run (module doc); :meth:`run` returns the exit code."""

    def __init__(self, args: argparse.Namespace, work: Path):
        self.args = args
        self.work = work
        self.swarm = "demo"
        self.stop = threading.Event()
        self.interrupted = False
        self.console_alerts: list[tuple[str, str, str]] = []  # (level, track label, behaviour)
        self._lock = threading.Lock()
        self.children = Children(self._on_line)
        self.failures: list[str] = []
        self.ready_match: re.Match | None = None
        self.web_url = "-"

    def _on_line(self, name: str, line: str, wall_s: float) -> None:
        if name == "console":
            m = re.search(ALERT_RX, line)
            if m:
                with self._lock:
                    self.console_alerts.append((m["level"], m["track"], m["behaviour"]))
                print(f"ALERT {line}", flush=True)
            elif line.startswith("console: heard"):
                _say(line)

    def _start(self, name: str, args: list[str], ready: str) -> Child:
        c = self.children.start(name, args)
        _say(f"starting {name} (pid {c.pid}) ...")
        m = c.wait_line(ready, self.args.ready_timeout, abort=self.stop)
        _say(f"{name} ready: {m.group(0)[:110]}")
        self.ready_match = m
        return c

    def run(self) -> int:
        a, w = self.args, self.work
        t_wall0 = time.monotonic()
        _say(f"traffic: live SUMO, a {TOWN_SIZE} x {TOWN_SIZE} town grid with lights, {a.vehicles} vehicles "
             f"kept on it and one weaver injected; work dir {w}")
        udp_base, tcp_base = free_udp_base(2), free_tcp_base(2)
        zp = [free_tcp_port() for _ in range(4)]  # payload1, payload2, sitl, ground link
        eps = [f"tcp/127.0.0.1:{p}" for p in zp]
        console_port = free_udp_base(1)
        listener = None
        try:
            self._start("console", [script("groundwatch-groundlink"), "console", "--plain",
                                    "--mavlink", f"udpin:127.0.0.1:{console_port}"], r"console: listening on")
            for i in (1, 2):
                cfg = w / f"payload{i}.toml"
                cfg.write_text(payload_toml(i, self.swarm, udp_base + 10 * (i - 1), eps[i - 1], eps[: i - 1],
                                             w / f"state{i}"))
                self._start(f"payload{i}", [script("groundwatch-payload"), "--config", str(cfg)],
                            r"READY uav=\d+")
            gl_cfg = w / "groundlink.toml"
            db = w / "record.db"
            net, offset = town_network(w)
            gl_cfg.write_text(groundlink_toml(self.swarm, eps[3], eps[:2], console_port, tcp_base, db)
                              + operator_view_toml(net, offset, a.web_port))
            gl = self._start("groundlink", [script("groundwatch-groundlink"), "run", "--config", str(gl_cfg)],
                             r"READY swarm=\S+.* web=(\S+)")
            self.web_url = self.ready_match.group(1)
            _say(f"operator view: {self.web_url} (the live map, alerts and acknowledgements)")
            listener = Listener(self.swarm, [eps[0], eps[1], eps[3]])
            record = w / "sitl"
            sitl = self._start("sitl", [
                script("groundwatch-sitl"), "run", "--scenario", "town", "--sumo-net", str(net),
                "--vehicles", str(a.vehicles),
                "--inject", "weaving=1",
                "--orbit-centre", f"{ORBIT_CENTRE_XY_M[0]},{ORBIT_CENTRE_XY_M[1]}", "--uavs", "2",
                "--speedup", str(a.speedup), "--duration", str(a.duration), "--seed", str(a.seed),
                "--base-port", str(tcp_base), "--udp-base-port", str(udp_base), "--swarm", self.swarm,
                "--zenoh-listen", eps[2], "--zenoh-connect", eps[0], "--zenoh-connect", eps[1],
                "--record", str(record)], r"^READY uavs=2")
            _say(f"pids {json.dumps(self.children.pids(), sort_keys=True)}")
            _say(f"running {a.duration:g} sim s at x{a.speedup:g} (~{a.duration / a.speedup:.0f} s wall) ...")
            deadline = time.monotonic() + a.duration / a.speedup + 120.0
            last_progress = time.monotonic()
            while not self.stop.is_set():
                listener.pump(0.2)
                failed = [c for c in self.children.failed() if c is not sitl]
                if failed:
                    for c in failed:
                        code = c.popen.returncode
                        self.failures.append(f"{c.name} exited ({code}) during the run:\n{c.tail()}")
                    break
                if not sitl.running():
                    break
                if time.monotonic() > deadline:
                    self.failures.append("sitl did not end in time")
                    break
                if time.monotonic() - last_progress >= 10.0:
                    last_progress = time.monotonic()
                    b = listener.fused.get(1) or []
                    _say(f"... fused batches {sum(len(v) for v in listener.fused.values())}, tracks now "
                         f"{len(b[-1].track_id) if b else 0}, alerts {len(self.console_alerts)}")
            if not self.stop.is_set() and not self.failures:
                code = sitl.stop(30.0)
                if code != 0:
                    self.failures.append(f"sitl exited {code}:\n{sitl.tail()}")
                drain_end = time.monotonic() + DRAIN_S
                while time.monotonic() < drain_end and not self.stop.is_set():
                    listener.pump(0.2)
            for c in reversed(self.children.children):
                if a.keep_running and c is gl and not (self.failures or self.stop.is_set()):
                    continue  # stays up for the operator view (module doc)
                if c.running() or not c.stopping:
                    was_running = c.running()
                    code = c.stop()
                    if self.failures or self.stop.is_set():
                        continue
                    if not was_running or code != 0:
                        self.failures.append(f"{c.name} exit code {code}:\n{c.tail()}")
            listener.close()
            try:
                self._summary(listener, record, db, time.monotonic() - t_wall0)
            except (OSError, ValueError, KeyError) as exc:
                self.failures.append(f"no summary: {exc!r}")
            if a.keep_running and not (self.failures or self.stop.is_set()):
                _say(f"the operator view stays up at {self.web_url} (the ground link pid {gl.pid}); "
                     "Ctrl-C to stop")
                self.stop.wait()
                self.interrupted = False  # the Ctrl-C that ends --keep-running is the normal end
        except ChildError as exc:
            if not self.interrupted:
                self.failures.append(str(exc))
        finally:
            codes = self.children.close()
            if listener is not None:
                listener.close()
        _say(f"stopped {json.dumps(codes, sort_keys=True)}")
        if self.failures:
            for f in self.failures:
                print(f"demo: FAILED: {f}", file=sys.stderr, flush=True)
            _say("FAILED (a component failed)")
            return 1
        if self.interrupted:
            _say("interrupted")
            return 130
        return 0

    def _summary(self, listener: Listener, record: Path, db: Path, wall_s: float) -> None:
        meta = json.loads((record / "meta.json").read_text())
        offset = meta["uavs"][0]["clock_offset_s"]
        traffic = read_truth_csv(record / "truth.csv")
        print("=" * 78, flush=True)
        cut = " -- INTERRUPTED, figures so far" if self.interrupted else ""
        print(f"SUMMARY (wall {wall_s:.0f} s, sim {self.args.duration:g} s at x{self.args.speedup:g}{cut})")
        scores = {u: score_fused(listener.fused.get(u, []), traffic, offset, SETTLE_S) for u in (1, 2)}
        ids = scores[1].track_ids | scores[2].track_ids
        paired_ids = {t for sc in scores.values() for c in sc.pairs.values() for t in c}
        print(f"tracks: {len(ids)} fused track ids seen for {len(traffic)} vehicles (uav1 "
              f"{len(scores[1].track_ids)}, uav2 {len(scores[2].track_ids)}); {len(paired_ids)} of them "
              f"paired with a vehicle after t={SETTLE_S:g} s")
        for u, sc in scores.items():
            mx, my = sc.mean_abs_xy()
            present = sc.paired + sc.missed
            print(f"fused error uav{u} (t >= {SETTLE_S:g} s, {sc.scans} batches): mean |dx| {mx:.2f} m, "
                  f"|dy| {my:.2f} m, RMS {sc.rms_m():.2f} m; paired {sc.paired}/{present} vehicle-scans, "
                  f"tracks matching no vehicle {sc.unpaired}")
        by = Counter((lv, beh) for lv, _, beh in self.console_alerts)
        recorded = _record_alert_count(db)
        uav_heard = [_statustext_alerts(record / f"statustext_uav{u}.jsonl") for u in (1, 2)]
        print(f"alerts: {len(self.console_alerts)} at the console, {len(listener.alerts)} on Zenoh, "
              f"{recorded} in the SQLite record, STATUSTEXT alerts logged by the emulated autopilots "
              f"uav1/uav2 {uav_heard[0]}/{uav_heard[1]}")
        for (lv, beh), k in sorted(by.items()):
            print(f"  {lv:<10} {beh:<18} {k}")
        vehicle_of = {}
        for sc in scores.values():
            vehicle_of.update(sc.vehicle_of())
        label_vehicle = {track_label(t): v for t, v in vehicle_of.items()}
        on_vehicle = Counter(label_vehicle.get(tr, "no vehicle") for _, tr, _ in self.console_alerts)
        if on_vehicle:
            print("  by vehicle (the fused track's truth): "
                  + ", ".join(f"{v} {k}" for v, k in on_vehicle.most_common(12))
                  + (", ..." if len(on_vehicle) > 12 else ""))
        alerted = {v for v in on_vehicle if v != "no vehicle"}
        print(f"alerts raised: {len(self.console_alerts)}, on {len(alerted)} of the {len(traffic)} vehicles "
              f"({on_vehicle.get('no vehicle', 0)} on tracks paired with no vehicle)")
        weavers = weaving_vehicles(record)
        weaver_tracks = sorted(track_label(t) for t, v in vehicle_of.items() if v in weavers)
        worrying = [x for x in self.console_alerts if x[0] == "worrying"]
        print(f"worrying alerts: {len(worrying)}, on the weaving vehicle: "
              f"{sum(1 for x in worrying if x[1] in weaver_tracks)}")
        weaving = [x for x in self.console_alerts if x[1] in weaver_tracks and x[2] == "weaving"]
        other = [x for x in self.console_alerts if x[1] in weaver_tracks and x[2] != "weaving"]
        weaves = [iv for iv in weavers.values() if iv is not None]
        if not weavers:
            verdict = "NO (no weaver in the traffic)"
        elif not weaves:
            verdict = "NO (its weave did not happen in full in this run: behaviours.csv)"
        elif not weaver_tracks:
            verdict = "NO (no fused track of it)"
        elif weaving:
            verdict = f"YES: {weaving[0][0]} weaving alert on track {weaving[0][1]}"
        else:
            others = ", ".join(sorted({b for *_, b in other}))
            verdict = (f"NO: its track(s) {', '.join(weaver_tracks)} raised no weaving alert"
                       + (f" (other alerts on it: {others})" if other else ""))
        if weaves:
            print("weave (SUMO's lane changes): " + ", ".join(f"{t0:.1f}-{t1:.1f} s" for t0, t1 in weaves))
        scans = "; ".join(
            f"uav{u} " + ", ".join(f"{track_label(t)} x{n}" for w in weavers
                                   for t, n in sc.pairs.get(w, Counter()).most_common())
            for u, sc in scores.items() if any(sc.pairs.get(w) for w in weavers))
        print(f"weaving vehicle's fused tracks (scans paired): {scans or 'none'}")
        print(f"weaving vehicle caught: {verdict}")
        print("=" * 78, flush=True)


def _record_alert_count(db: Path) -> int:
    import sqlite3

    if not db.exists():
        return 0
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return int(con.execute("SELECT COUNT(*) FROM alerts").fetchone()[0])
    except sqlite3.Error:
        return -1
    finally:
        con.close()


def _statustext_alerts(path: Path) -> int:
    if not path.exists():
        return 0
    n = 0
    for line in path.read_text().splitlines():
        try:
            n += json.loads(line).get("text", "").startswith("GW ")
        except json.JSONDecodeError:
            continue
    return n


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        _check_args(args)
    except ValueError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 2
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="groundwatch-demo-"))
    work.mkdir(parents=True, exist_ok=True)
    demo = Demo(args, work)

    def on_signal(signum, frame) -> None:
        demo.interrupted = True
        demo.stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return demo.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
