"""``python -m bench.load``: the whole system under the town's load -- CPU, memory, latency, drops.

Every part is its own real process on loopback (Zenoh on 127.0.0.1, multicast scouting off), as
``python -m sitl.demo`` starts them: the alert console (``groundwatch-groundlink console --plain``),
``--uavs`` payloads (``groundwatch-payload``, a full mesh of Zenoh peers), the ground link
(``groundwatch-groundlink run``, STATUSTEXT to the console and to every emulated autopilot) and the
SITL emulator (``groundwatch-sitl run --scenario town --traffic-model synthetic --vehicles N --uavs U``:
the synthetic town's non-interacting drives, the paper's orbits, sensors all round to 5 km, so every UAV
sees every vehicle of the 2 km town; detections at 2 Hz),
``--sim-minutes`` of sim time at ``--speedup``. This process is a Zenoh peer too: it hears every
detection, local and fused batch (headers only: time and sequence number) and every structured alert.

What is measured:

- **CPU** of each payload as a share of one core: (utime + stime) from ``/proc/PID/stat`` over the
  measured interval (from the end of the warm-up, ``--warmup-s`` sim seconds after the first
  detection, to the emulator's end) divided by the wall time of that interval. At a speed-up K the
  payload does K seconds of sim work a wall second; ``payload_cpu_share`` (the largest, as run) is
  also given divided by K, ``payload_cpu_share_realtime``, which is not the cost at real time (the x2
  and x1 runs in docs/benchmarks.md, bench.load). Measure with ``--speedup 1`` for that. The
  ground link's and the emulator's shares are given too.
- **Fusion completeness**: of each payload's fusions over the measured interval, the share that
  fused all UAVs' batches (its status line's ``fused_uavs`` counts; ``fused_all_uavs_share``: the
  smallest). A payload short of CPU fuses before its peers' batches are in: its picture is then not
  the swarm's, whatever its CPU share.
- **Memory**: VmRSS (``/proc/PID/status``) of each payload at the end of the warm-up and at the end;
  ``rss_mb_start`` / ``rss_mb_end`` are the largest over the payloads.
- **Alert latency**, per alert heard on Zenoh (the ground link's structured Alert, ``t_s`` = the
  fused sample at which the behaviour was first raised): the wall time this process received the
  alert minus the wall time it received the first detection batch (of any UAV) with ``t_s`` >= the
  alert's ``t_s`` + ``fusion.delay_s`` (0 here) -- the scan whose fused sample raised the alert. Both
  stamps are taken in this process's Zenoh callbacks (same monotonic clock). It includes the
  payloads' tracking and fusion, the exchange, the ground link's queue, its fixed-lag smoother and
  decision lag (sim seconds, divided by K) and the alert's publication; ``p99_latency_ms`` is the 99th
  percentile (linear interpolation; null when no alert came). Console STATUSTEXT alerts are counted.
- **Dropped** (``dropped``: their sum; ``dropped_by``: each), every counter the processes have:
  sensor scans without a pose; detection batches published by the emulator and not received by the
  payload (its ``batches_in`` + refusals); payload refusals of detections and of peers' tracks, its
  Zenoh receive overflows, its scans left unused for want of a pose after the warm-up; peers' local
  batches published and not received; fused batches published and not received by the ground link,
  its refusals and its Zenoh receive overflow; alerts sent and not heard at the console; and this
  listener's sequence-number gaps (Zenoh delivery to a subscriber). The ground link's backlog at the
  emulator's end (queued batches, and the sim seconds its newest processed estimate lags the newest
  fused one) is reported, and the run waits up to ``--drain-s`` wall seconds for it to clear.

Progress goes to stderr; a table and, last, one JSON object to stdout.

Figures, with the command, machine and date of each run, and their history: docs/benchmarks.md
(bench.load).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from payload import keys, wire
from payload.adapters.zenoh_bus import Bus, ZenohSettings
from payload.wire.header import HEADER_DTYPE, HEADER_SIZE
from sitl.demo import groundlink_toml, payload_toml
from sitl.demo_procs import ChildError, Children, free_tcp_base, free_tcp_port, free_udp_base, script

__all__ = ["Counters", "Listener", "build_parser", "cpu_s", "main", "parse_status", "rss_mb"]

CLK_TCK = os.sysconf("SC_CLK_TCK")
STATUS_S = 1.0  # status interval of the payloads and the ground link (their counters, parsed here)
QUICK = {"vehicles": 30, "sim_minutes": 1.0, "speedup": 4.0, "warmup_s": 20.0, "drain_s": 20.0}


def _say(msg: str) -> None:
    print(f"load: {msg}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------- /proc


def cpu_s(pid: int) -> float:
    """utime + stime of ``pid`` in seconds (``/proc/PID/stat`` fields 14 and 15)."""
    text = Path(f"/proc/{pid}/stat").read_text()
    rest = text[text.rindex(")") + 2:].split()  # after "pid (comm) ": field 3 onwards
    return (int(rest[11]) + int(rest[12])) / CLK_TCK


def rss_mb(pid: int) -> float:
    """VmRSS of ``pid`` in MiB (``/proc/PID/status``)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise ValueError(f"pid {pid}: no VmRSS in /proc/{pid}/status")


# ----------------------------------------------------------------------------------- status lines

_STATUS_RX = re.compile(r"(?:status|stopped): ((?:uav|swarm)=.*)$")
_FIELD_RX = re.compile(r"(\w+)=(\S+)")


def _int_prefix(v: str) -> int:
    m = re.match(r"-?\d+", v)
    return int(m.group(0)) if m else 0


def _summary_total(v: str) -> int:
    """Total of a ``reason=n,reason=n`` (or ``0``) summary."""
    return sum(int(p.rpartition("=")[2]) for p in v.split(",") if p and p.rpartition("=")[2].isdigit())


def parse_status(line: str) -> dict[str, str] | None:
    """The ``key=value`` fields of a payload's or the ground link's status (or final ``stopped:``)
    line; None if ``line`` is not one."""
    m = _STATUS_RX.search(line)
    if m is None:
        return None
    return dict(_FIELD_RX.findall(m.group(1)))


@dataclass
class Counters:
    """The newest status fields of each child, and what the console and the emulator said."""

    status: dict[str, dict[str, str]] = field(default_factory=dict)
    running: dict[str, dict[str, str]] = field(default_factory=dict)  # the last status before stopping
    final: dict[str, dict[str, str]] = field(default_factory=dict)
    console_alerts: int = 0
    sitl_stats: dict | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_line(self, name: str, line: str, wall_s: float) -> None:
        st = parse_status(line)
        with self.lock:
            if st is not None:
                self.status[name] = st
                if "stopped:" in line:
                    self.final[name] = st
                else:
                    self.running[name] = st
            elif name == "console" and re.search(r"level=\S+ track=\S+ behaviour=\S+", line):
                self.console_alerts += 1
            elif name == "sitl" and line.startswith("STOPPED "):
                self.sitl_stats = json.loads(line.partition("stats=")[2])

    def get(self, name: str, key: str, summary: bool = False, final: bool = True) -> int:
        with self.lock:
            st = (self.final if final and name in self.final else self.status).get(name, {})
        v = st.get(key, "0")
        return _summary_total(v) if summary else _int_prefix(v)

    def bus(self, name: str, key: str) -> int:
        """A Zenoh counter (``zenoh_dropped``, ``zenoh_queued``) from the last status line while running
        (the final ``stopped:`` line is written after the bus has closed, when they read 0)."""
        with self.lock:
            st = self.running.get(name, {})
        return _int_prefix(st.get(key, "0"))

    def reasons(self, name: str, key: str, final: bool = True) -> dict[str, int]:
        """The ``reason=n`` summary ``key`` of the final status line (``final``, when there is one)
        or of the newest, as a dict."""
        with self.lock:
            st = (self.final if final and name in self.final else self.status).get(name, {})
        v = st.get(key, "0").split("[", 1)[-1].rstrip("]")
        return {k: int(n) for k, _, n in (p.partition("=") for p in v.split(",")) if n.isdigit()}

    def t_last(self, name: str) -> float | None:
        with self.lock:
            v = self.status.get(name, {}).get("t_last", "-")
        try:
            return float(v)
        except ValueError:
            return None


# ----------------------------------------------------------------------------------- listener


class Listener:
    """This process's Zenoh peer: detection, local and fused batch headers (time, seq) with their
    receive stamps, and the structured alerts."""

    def __init__(self, swarm: str, connect: list[str]):
        self.bus = Bus(ZenohSettings(mode="peer", connect=tuple(connect), multicast_scouting=False)).open()
        pre = keys.swarm_prefix(swarm)
        self.rx = self.bus.subscribe(f"{pre}/uav/**", capacity=1_000_000)
        self.rx_alerts = self.bus.subscribe(keys.alerts_key(swarm), capacity=100_000)
        self.first_det: dict[float, float] = {}  # scan t_s -> first receive (monotonic), any UAV
        self.newest: dict[tuple[int, str], float] = {}  # (uav, kind) -> newest t_s
        self.count: dict[tuple[int, str], int] = defaultdict(int)
        self.seq_gaps: dict[tuple[int, str], int] = defaultdict(int)
        self._last_seq: dict[tuple[int, str], int] = {}
        self.det_rx: list[tuple[float, float]] = []  # (receive monotonic, t_s) of every detection batch
        self.alerts: list[tuple[float, wire.Alert]] = []  # (receive monotonic, alert)
        self.refused = 0

    def pump(self, wait_s: float = 0.0) -> None:
        if wait_s > 0:
            self.bus.wait(wait_s)
        for s in self.rx.drain():
            if len(s.payload) < HEADER_SIZE:
                self.refused += 1
                continue
            h = np.frombuffer(s.payload, HEADER_DTYPE, count=1)[0]
            kind = "detections" if s.key.endswith("/detections") else s.key.rpartition("/")[2]
            k = (int(h["uav_id"]), kind)
            t, seq = float(h["t_s"]), int(h["seq"])
            self.count[k] += 1
            last = self._last_seq.get(k)
            if last is not None and seq > last + 1:
                self.seq_gaps[k] += seq - last - 1
            self._last_seq[k] = seq if last is None else max(seq, last)
            self.newest[k] = max(t, self.newest.get(k, -math.inf))
            if kind == "detections":
                self.det_rx.append((s.rx_monotonic_s, t))
                if t not in self.first_det:
                    self.first_det[t] = s.rx_monotonic_s
        for s in self.rx_alerts.drain():
            try:
                self.alerts.append((s.rx_monotonic_s, wire.decode_alert(s.payload)))
            except wire.WireError:
                self.refused += 1

    def first_detection_t(self) -> float | None:
        return min(self.first_det) if self.first_det else None

    def newest_detection_t(self) -> float | None:
        ts = [t for (_, kind), t in self.newest.items() if kind == "detections"]
        return max(ts) if ts else None

    def latencies_s(self, delay_s: float = 0.0) -> list[float]:
        """Each alert's latency (module doc): its receive time minus the first receive of the scan at
        or after its ``t_s + delay_s``."""
        ts = np.array(sorted(self.first_det))
        rx = np.array([self.first_det[t] for t in ts])
        out = []
        for when, a in self.alerts:
            j = int(np.searchsorted(ts, a.t_s + delay_s - 1e-6))
            if j < ts.size:
                out.append(when - float(rx[j]))
        return out

    def split_s(self) -> list[tuple[float, float]]:
        """Per alert: (message seconds from its ``t_s`` to the newest scan received before it -- what
        the ground link's smoothing and decision lags, and any backlog, made it wait --, wall seconds
        from that scan's receipt to the alert's)."""
        if not self.det_rx:
            return []
        arr = np.array(sorted(self.det_rx))  # by receive time; scans arrive in time order
        out = []
        for when, a in self.alerts:
            j = int(np.searchsorted(arr[:, 0], when)) - 1
            if j >= 0:
                out.append((float(arr[j, 1]) - a.t_s, when - float(arr[j, 0])))
        return out

    def close(self) -> None:
        self.pump()
        self.bus.close()


# ----------------------------------------------------------------------------------- configs


# ----------------------------------------------------------------------------------- the run


@dataclass
class Sample:
    wall_s: float
    cpu_s: dict[str, float]
    rss_mb: dict[str, float]


def _sample(children: Children, names: list[str], prev: Sample | None = None) -> Sample:
    """CPU and RSS of the children ``names`` now; a child that has exited keeps its values in ``prev``."""
    pids = children.pids()
    s = Sample(time.monotonic(), {}, {})
    for n in names:
        try:
            s.cpu_s[n], s.rss_mb[n] = cpu_s(pids[n]), rss_mb(pids[n])
        except (OSError, ValueError):
            if prev is None or n not in prev.cpu_s:
                raise
            s.cpu_s[n], s.rss_mb[n] = prev.cpu_s[n], prev.rss_mb[n]
    return s


def run(args: argparse.Namespace, work: Path) -> dict:
    n = args.uavs
    duration = 60.0 * args.sim_minutes
    swarm = f"load{os.getpid() % 100000}"
    counters = Counters()
    children = Children(counters.on_line)
    udp_base, tcp_base, console_port = free_udp_base(n), free_tcp_base(n), free_udp_base(1)
    eps = [f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(n + 2)]  # payloads, sitl, ground link
    payloads = [f"payload{i + 1}" for i in range(n)]
    listener = None

    def start(name: str, cmd: list[str], ready: str):
        c = children.start(name, cmd)
        c.wait_line(ready, args.ready_timeout)
        _say(f"{name} ready (pid {c.pid})")
        return c

    try:
        start("console", [script("groundwatch-groundlink"), "console", "--plain", "--mavlink",
                          f"udpin:127.0.0.1:{console_port}"], r"console: listening on")
        for i in range(n):
            cfg = work / f"payload{i + 1}.toml"
            cfg.write_text(payload_toml(i + 1, swarm, udp_base + 10 * i, eps[i], eps[:i],
                                        work / f"state{i + 1}", status_interval_s=STATUS_S))
            start(payloads[i], [script("groundwatch-payload"), "--config", str(cfg)], r"READY uav=\d+")
        gl = work / "groundlink.toml"
        gl.write_text(groundlink_toml(swarm, eps[n + 1], eps[:n], console_port, tcp_base, work / "record.db",
                                      n_uavs=n, status_interval_s=STATUS_S))
        start("groundlink", [script("groundwatch-groundlink"), "run", "--config", str(gl)], r"READY swarm=")
        listener = Listener(swarm, [*eps[:n], eps[n + 1]])
        _say(f"emulator: town of {args.vehicles} vehicles + the weaver, {n} UAVs, {duration:g} sim s "
             f"at x{args.speedup:g} (~{duration / args.speedup:.0f} s wall)")
        sitl = start("sitl", [
            script("groundwatch-sitl"), "run", "--scenario", "town", "--traffic-model", "synthetic",
            "--vehicles", str(args.vehicles),
            "--traffic-duration", str(duration + 10.0), "--uavs", str(n), "--speedup", str(args.speedup),
            "--duration", str(duration), "--seed", str(args.seed), "--base-port", str(tcp_base),
            "--udp-base-port", str(udp_base), "--swarm", swarm, "--zenoh-listen", eps[n],
            *sum((["--zenoh-connect", e] for e in eps[:n]), [])], rf"^READY uavs={n}")
        procs = [*payloads, "groundlink", "sitl"]
        deadline = time.monotonic() + duration / args.speedup + args.ready_timeout + 60.0
        warm: Sample | None = None
        warm_stale: dict[str, int] = {}
        warm_scans: dict[str, int] = {}
        warm_fused: dict[str, dict[str, int]] = {p: {} for p in payloads}
        last_progress = time.monotonic()
        latest: Sample | None = None
        while sitl.running():
            listener.pump(0.2)
            latest = _sample(children, procs, latest)
            bad = [c.name for c in children.failed() if c is not sitl]
            if bad:
                raise ChildError(f"exited during the run: {bad}")
            if time.monotonic() > deadline:
                raise ChildError("the emulator did not end in time")
            t0, tn = listener.first_detection_t(), listener.newest_detection_t()
            sim = 0.0 if t0 is None else tn - t0
            if warm is None and sim >= args.warmup_s:
                warm = _sample(children, procs)
                warm_stale = {p: counters.get(p, "stale_pose", final=False) for p in payloads}
                warm_scans = {p: counters.get(p, "scans", final=False) for p in payloads}
                warm_fused = {p: counters.reasons(p, "fused_uavs", final=False) for p in payloads}
                _say(f"warm-up done at sim {sim:.0f} s: rss MB "
                     + ", ".join(f"{p} {warm.rss_mb[p]:.0f}" for p in procs))
            now = time.monotonic()
            if now - last_progress >= args.progress_s:
                last_progress = now
                s = latest
                share = ({p: (s.cpu_s[p] - warm.cpu_s[p]) / max(s.wall_s - warm.wall_s, 1e-9) for p in procs}
                         if warm is not None else {})
                gl_t = counters.t_last("groundlink")
                fused_t = max((t for (_, k), t in listener.newest.items() if k == "fused"), default=None)
                lag = "-" if gl_t is None or fused_t is None else f"{fused_t - gl_t:.1f}"
                queued = counters.get("groundlink", "zenoh_queued", final=False)
                cpu = " ".join(f"{p}={v:.2f}" for p, v in share.items())
                _say(f"sim {sim:6.1f}/{duration:g} s | cpu {cpu}"
                     + " | rss MB " + " ".join(f"{p}={s.rss_mb[p]:.0f}" for p in procs)
                     + f" | tracks {counters.get(payloads[0], 'tracks_fused', final=False)}"
                     f" | groundlink lag {lag} sim s, queued {queued} | alerts {len(listener.alerts)}")
        end = _sample(children, procs, latest)
        scans = {p: counters.get(p, "scans", final=False) - warm_scans.get(p, 0) for p in payloads}
        if warm is None:
            raise ChildError(f"the run ended before the warm-up of {args.warmup_s} sim s")
        if sitl.popen.returncode != 0:
            raise ChildError(f"sitl exited {sitl.popen.returncode}:\n{sitl.tail()}")
        # the backlog: how far the ground link is behind when the detections stop; wait for it to clear
        listener.pump(0.5)
        fused_pub = sum(listener.count[(i + 1, "fused")] for i in range(n))
        gl_behind = fused_pub - counters.get("groundlink", "batches_in", final=False)
        fused_t = max((t for (_, k), t in listener.newest.items() if k == "fused"), default=math.nan)
        gl_t = counters.t_last("groundlink")
        gl_lag_s = fused_t - gl_t if gl_t is not None else math.nan
        _say(f"emulator done; ground link behind by {gl_behind} batches ({gl_lag_s:.1f} sim s): draining")
        drain_end = time.monotonic() + args.drain_s
        drained_at = None
        while time.monotonic() < drain_end:
            listener.pump(0.5)
            got = counters.get("groundlink", "batches_in", final=False) + counters.get(
                "groundlink", "zenoh_dropped", final=False) + counters.get(
                "groundlink", "refused", summary=True, final=False)
            idle = all(counters.get(p, "batches_in", final=False) >= (counters.sitl_stats or {}).get(
                f"uav{i + 1}", {}).get("published", 0) for i, p in enumerate(payloads))
            if got >= sum(listener.count[(i + 1, "fused")] for i in range(n)) and idle:
                drained_at = time.monotonic()
                break
        drain_wall = (drained_at - end.wall_s) if drained_at is not None else None
        time.sleep(2 * STATUS_S)  # let one more status line of each come (figures only, not readiness)
        listener.pump(0.2)
        for name in ["groundlink", *reversed(payloads)]:
            for c in children.children:
                if c.name == name:
                    c.stop()
        listener.pump(0.5)
    finally:
        children.close()
        if listener is not None:
            listener.close()
        if args.keep:
            keep = Path(args.keep)
            keep.mkdir(parents=True, exist_ok=True)
            for c in children.children:
                (keep / f"{c.name}.log").write_text("\n".join(c.lines) + "\n")
            for part in sorted(work.glob("record.db*")):  # the ground link's record (and its WAL, if left)
                shutil.copy2(part, keep / part.name)
    r = summarise(args, counters, listener, warm, end, payloads, warm_stale, gl_behind, gl_lag_s, drain_wall)
    # CPU per scan used: a figure that does not shrink when scans are dropped or the loop lags
    r["scans_measured_by_payload"] = scans
    r["fused_all_uavs_share_by_payload"] = {
        p: fused_all_uavs_share(warm_fused[p], counters.reasons(p, "fused_uavs"), len(payloads))
        for p in payloads}
    shares = [v for v in r["fused_all_uavs_share_by_payload"].values() if v is not None]
    r["fused_all_uavs_share"] = min(shares) if shares else None
    r["cpu_ms_per_scan_by_payload"] = {
        p: round(1e3 * (end.cpu_s[p] - warm.cpu_s[p]) / scans[p], 1) if scans[p] > 0 else None
        for p in payloads}
    return r


def fused_all_uavs_share(warm: dict[str, int], end: dict[str, int], n_uavs: int) -> float | None:
    """Of a payload's fusions over the measured interval (its ``fused_uavs`` counts by how many UAVs'
    batches counted, at the warm-up's end and at the end), the share that fused all ``n_uavs``; None
    when it fused nothing. A payload that cannot keep up fuses before its peers' batches are in."""
    total = sum(end.values()) - sum(warm.values())
    if total <= 0:
        return None
    key = str(n_uavs)
    return round((end.get(key, 0) - warm.get(key, 0)) / total, 3)


def summarise(args, counters: Counters, listener: Listener, warm: Sample, end: Sample, payloads: list[str],
              warm_stale: dict[str, int], gl_behind: int, gl_lag_s: float, drain_wall: float | None) -> dict:
    """The figures of one run (module doc) as the JSON object's fields."""
    n = len(payloads)
    wall = end.wall_s - warm.wall_s
    share = {p: (end.cpu_s[p] - warm.cpu_s[p]) / wall for p in end.cpu_s}
    stats = counters.sitl_stats or {}
    c = counters
    drop: dict[str, int] = {}
    drop["sensor_scans_without_pose"] = sum(s.get("scans_without_pose", 0) for s in stats.values())
    det_lost = det_refused = peer_refused = p_overflow = p_errors = stale_after = local_lost = 0
    total_local = sum(c.get(p, "published_local") for p in payloads)
    for i, p in enumerate(payloads):
        pub = stats.get(f"uav{i + 1}", {}).get("published", 0)
        got = c.get(p, "batches_in")
        refused = c.get(p, "refused", summary=True)
        det_lost += max(pub - got - refused, 0)
        det_refused += refused
        peer_refused += c.get(p, "peer_refused", summary=True)
        p_overflow += c.bus(p, "zenoh_dropped")
        p_errors += c.get(p, "errors", summary=True)
        stale_after += max(c.get(p, "stale_pose") - warm_stale.get(p, 0), 0)
        expected_peer = total_local - c.get(p, "published_local")
        peer_got = c.get(p, "peer_batches") + c.get(p, "peer_refused", summary=True)
        local_lost += max(expected_peer - peer_got, 0)
    drop["detections_not_received_by_payloads"] = det_lost
    drop["detections_refused_by_payloads"] = det_refused
    drop["payload_zenoh_overflow"] = p_overflow
    drop["payload_errors"] = p_errors
    drop["payload_scans_without_pose"] = stale_after
    drop["peer_local_batches_not_received"] = local_lost
    drop["peer_local_batches_refused"] = peer_refused
    fused_pub = sum(c.get(p, "published_fused") for p in payloads)
    gl_in, gl_ref = c.get("groundlink", "batches_in"), c.get("groundlink", "refused", summary=True)
    gl_over, gl_q = c.bus("groundlink", "zenoh_dropped"), c.bus("groundlink", "zenoh_queued")
    # published, not taken in, not refused, not counted as overflow, not queued: lost on the way (or in
    # flight when the ground link stopped: at most a status interval's worth)
    drop["fused_batches_not_received_by_groundlink"] = max(fused_pub - gl_in - gl_ref - gl_over - gl_q, 0)
    drop["groundlink_refused"] = gl_ref
    drop["groundlink_zenoh_overflow"] = gl_over
    drop["groundlink_errors"] = c.get("groundlink", "errors", summary=True)
    gl_alerts = c.get("groundlink", "alerts")
    drop["alerts_not_heard_at_console"] = max(gl_alerts - c.console_alerts, 0)
    drop["listener_seq_gaps"] = sum(listener.seq_gaps.values())
    lat = listener.latencies_s()
    p99 = float(np.percentile(np.asarray(lat) * 1e3, 99)) if lat else None
    p50 = float(np.percentile(np.asarray(lat) * 1e3, 50)) if lat else None
    split = listener.split_s()
    rss_w = {p: warm.rss_mb[p] for p in payloads}
    rss_e = {p: end.rss_mb[p] for p in payloads}
    top = max(payloads, key=lambda p: share[p])
    out = {
        "payload_cpu_share": round(share[top], 3),
        "rss_mb_start": round(max(rss_w.values()), 1),
        "rss_mb_end": round(max(rss_e.values()), 1),
        "p99_latency_ms": None if p99 is None else round(p99, 1),
        "dropped": int(sum(drop.values())),
        "dropped_by": drop,
        "payload_cpu_share_realtime": round(share[top] / args.speedup, 3),
        "cpu_share_by_process": {p: round(v, 3) for p, v in share.items()},
        "rss_mb_start_by_payload": {p: round(v, 1) for p, v in rss_w.items()},
        "rss_mb_end_by_payload": {p: round(v, 1) for p, v in rss_e.items()},
        "groundlink_rss_mb": [round(warm.rss_mb["groundlink"], 1), round(end.rss_mb["groundlink"], 1)],
        "p50_latency_ms": None if p50 is None else round(p50, 1),
        "p50_waited_msg_s": round(float(np.median([w for w, _ in split])), 2) if split else None,
        "p99_after_newest_detection_ms": (round(float(np.percentile([a for _, a in split], 99)) * 1e3, 1)
                                          if split else None),
        "alerts_zenoh": len(listener.alerts),
        "alerts_with_latency": len(lat),
        "alerts_console": c.console_alerts,
        "alerts_sent_by_groundlink": gl_alerts,
        "tracks_fused": c.get(payloads[0], "tracks_fused"),
        "tracks_local": c.get(payloads[0], "tracks_local"),
        "groundlink_behind_at_end_batches": gl_behind,
        "groundlink_backlog_at_stop_batches": gl_q,
        "fused_batches_published": fused_pub,
        "groundlink_batches_processed": gl_in,
        "reasons": {p: {k: c.reasons(p, k) for k in ("refused", "stale_pose", "peer_refused", "errors")}
                    for p in payloads},
        "groundlink_lag_at_end_sim_s": None if not math.isfinite(gl_lag_s) else round(gl_lag_s, 1),
        "groundlink_drain_wall_s": None if drain_wall is None else round(drain_wall, 1),
        "payload_loop_max_ms": max(c.get(p, "loop_max_ms", final=False) for p in payloads),
        "measured_wall_s": round(wall, 1),
        "vehicles": args.vehicles, "uavs": n, "sim_minutes": args.sim_minutes, "speedup": args.speedup,
        "warmup_s": args.warmup_s,
        "latency": "alert received on Zenoh - first detection batch (any UAV) received with t_s >= the "
                   "alert's t_s (the scan of the fused sample that raised it); both stamped in this "
                   "process's Zenoh callbacks",
    }
    return out


def _table(r: dict) -> None:
    print(f"load: {r['vehicles']} vehicles, {r['uavs']} UAVs, {r['sim_minutes']:g} sim min at "
          f"x{r['speedup']:g}, measured over {r['measured_wall_s']} wall s after {r['warmup_s']:g} sim s")
    print(f"{'process':<12} {'cpu share':>9} {'per x1':>7} {'rss MB warm':>11} {'rss MB end':>10}")
    for p, v in r["cpu_share_by_process"].items():
        rs = r["rss_mb_start_by_payload"].get(p, "")
        re_ = r["rss_mb_end_by_payload"].get(p, "")
        if p == "groundlink":
            rs, re_ = r["groundlink_rss_mb"]
        print(f"{p:<12} {v:>9.3f} {v / r['speedup']:>7.3f} {rs!s:>11} {re_!s:>10}")
    per_scan = r["cpu_ms_per_scan_by_payload"]
    print("payload CPU ms per scan used: " + ", ".join(
        f"{p} {v} ({r['scans_measured_by_payload'][p]} scans)" for p, v in per_scan.items()))
    print(f"fusions of all {r['uavs']} UAVs' batches: " + ", ".join(
        f"{p} {v}" for p, v in r["fused_all_uavs_share_by_payload"].items()))
    print(f"alerts: {r['alerts_zenoh']} on Zenoh ({r['alerts_console']} at the console), latency p50 "
          f"{r['p50_latency_ms']} ms, p99 {r['p99_latency_ms']} ms (of it: the chain waited p50 "
          f"{r['p50_waited_msg_s']} message s for newer scans; p99 {r['p99_after_newest_detection_ms']} ms "
          "from the newest scan to the alert)")
    print(f"ground link at the emulator's end: {r['groundlink_behind_at_end_batches']} batches behind, "
          f"{r['groundlink_lag_at_end_sim_s']} sim s; drained in {r['groundlink_drain_wall_s']} wall s; "
          f"processed {r['groundlink_batches_processed']} of {r['fused_batches_published']} fused batches, "
          f"{r['groundlink_backlog_at_stop_batches']} still queued when stopped (not counted as dropped)")
    print(f"dropped {r['dropped']}: " + ", ".join(f"{k}={v}" for k, v in r["dropped_by"].items()))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m bench.load", description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", type=int, default=1000, help="ordinary town vehicles (default 1000)")
    ap.add_argument("--sim-minutes", type=float, default=10.0, help="sim minutes (default 10)")
    ap.add_argument("--speedup", type=float, default=2.0, help="sim clock speed-up (default 2)")
    ap.add_argument("--uavs", type=int, default=3, help="UAVs, each with its payload (default 3)")
    ap.add_argument("--warmup-s", type=float, default=60.0, metavar="S",
                    help="sim seconds after the first detection before measuring (default 60)")
    ap.add_argument("--drain-s", type=float, default=120.0, metavar="S",
                    help="wall seconds to wait after the emulator's end for the ground link (default 120)")
    ap.add_argument("--seed", type=int, default=0, help="traffic and sensor seed (default 0)")
    ap.add_argument("--progress-s", type=float, default=10.0, metavar="S", help="progress every S wall s")
    ap.add_argument("--ready-timeout", type=float, default=90.0, metavar="S", help="wall s to READY (90)")
    ap.add_argument("--keep", metavar="DIR",
                    help="write each process's output lines to DIR/NAME.log and the ground link's record "
                         "to DIR/record.db (for groundwatch-groundlink report)")
    ap.add_argument("--quick", action="store_true",
                    help="a tiny run for tests: 30 vehicles, 1 sim minute at x4, 20 s warm-up "
                         "(explicit flags still win)")
    return ap


def _apply_quick(args: argparse.Namespace, argv: list[str]) -> None:
    given = {a.split("=")[0] for a in argv if a.startswith("--")}
    for k, v in QUICK.items():
        if f"--{k.replace('_', '-')}" not in given:
            setattr(args, k, v)


def _interrupt(signum: int, frame: object) -> None:
    """SIGTERM as Ctrl-C: the run unwinds through its ``finally`` (children stopped by PID)."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    if args.quick:
        _apply_quick(args, argv)
    checks = {"vehicles": args.vehicles >= 0, "uavs": 1 <= args.uavs <= 64,
              "sim_minutes": args.sim_minutes > 0, "speedup": args.speedup > 0,
              "warmup_s": 0 <= args.warmup_s < 60 * args.sim_minutes, "drain_s": args.drain_s >= 0}
    for k, ok in checks.items():
        if not ok:
            print(f"bench.load: --{k.replace('_', '-')}={getattr(args, k)!r}: out of range "
                  "(warm-up must end before the run)", file=sys.stderr)
            return 2
    work = Path(tempfile.mkdtemp(prefix="groundwatch-load-"))
    old_term = signal.signal(signal.SIGTERM, _interrupt)  # unwind: run()'s finally stops every child
    try:
        r = run(args, work)
    except ChildError as exc:
        print(f"bench.load: a component failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("bench.load: interrupted; every component stopped", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, old_term)
        shutil.rmtree(work, ignore_errors=True)
    _table(r)
    print(json.dumps(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
