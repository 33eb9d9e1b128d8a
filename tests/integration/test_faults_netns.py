"""The network between UAVs degraded (issue 7, faults item 1): 30 % packet loss, 200 ms delay, a
partition that heals. Every payload runs in its own network namespace (tests.integration.netns); the
UAVs' Zenoh sessions cross a hub namespace where nftables drops packets; the delay is a userspace
relay (tests.integration.delay_relay: the kernel has no netem).

What runs where: ``groundwatch-payload`` k inside ``gw-<pid>-<n>-uav<k>`` listens on
``tcp/10.231.k.2:7447`` and connects to the lower-numbered UAVs' addresses (for the delay: to a
delaying relay in the hub each, the direct paths cut); scouting off. The emulator (``groundwatch-sitl
run --scenario town``, 8 vehicles and the weaver, one process for every UAV) and the test's recorder
stay in the root namespace and reach each payload through relays without delay (MAVLink over a UDP
bridge, Zenoh over a TCP bridge): that traffic never crosses the hub, so only the UAV-to-UAV links are
degraded -- the sensor and the autopilot are on board. The recorder also hears the emulator's
detections: their newest time is the simulation's time when a fault is switched (:meth:`NsSwarm.sim_time`).

The simulation runs ``SPEEDUP`` times the wall clock (real time for the loss, 5x delay and partition);
the waits are on the traffic time of recorded batches, never sleeps. A wall-clock fault is ``SPEEDUP``
times longer in message time: the 200 ms delay is 1 s of track time at 5x (harsher than the fault
named). The loss runs at real time: TCP's retransmission clock is the wall's, so at 4x every 1 s
retransmission time-out was 4 s of track time, the whole peer time-out, and the test measured that
compression rather than the loss (2026-12-23, 4x with the deployed sysctl: 2 of 12 runs failed, one
at 10/69 batches fused both with every batch arriving, late).

Every UAV namespace has the companion computer's deployed sysctls (tests.integration.netns,
systemd/60-groundwatch-tcp.conf: TCP's retransmission time-out capped at 1 s). Without it a few
losses in a row stalled the link past Zenoh's 10 s lease: the session closed and its queued batches
were lost (loss at real time: 2 of 4 runs failed, 83-106 of 118 peer batches arrived), and a cut about
as long as the lease left the session split after the heal (eclipse-zenoh/zenoh#2806; partition: 5 of
8 runs failed). With it, measured 2026-12-23: loss 4 of 4 passed, partition 5 of 5.
Marked ``long``: the three take ~120 s wall on a quiet machine.

Must hold (figures measured on this machine, 2026-12-13, in the report lines each test prints):

- loss (30 % each way on every UAV-to-UAV packet), delay (200 ms each way): every UAV keeps its whole
  own picture (missed <= 5 %); the fused picture is still formed (``FUSED_BOTH_MIN`` of the batches hold
  both UAVs' tracks; measured: loss 90-100 %, delay 80-100 %); nearly every peer batch reaches the
  payload (>= 90 %, in time or late; measured 100 %); the fused error stays below
  ``FUSED_ERROR_BOUND_M`` (measured mean |dx|, |dy| 2.4-2.9 m with loss, 2.5-2.9 m with the delay,
  ~2 m clean); one global id per vehicle (below).
- partition (UAV 3 cut off from 1 and 2 for >= 40 s of traffic time, longer than
  ``fusion.forget_after_s``, then healed): from ``PEER_TIMEOUT_S`` + 2 s after the cut (the emulator's
  time then) to the heal (the time every payload had fused by then; ``CUT_WINDOW_S`` at least), UAV
  3's fused batches hold its own tracks only and still every vehicle (measured 0 missed, mean error
  3.1/2.5 m), UAVs 1 and 2 never fuse UAV 3's tracks and fuse each other in ``FUSED_ALL_MIN`` of the
  batches (measured 79-100 %); after the heal every UAV fuses all three again within ``RECOVER_S``
  (measured 4-5 traffic s, ~1 wall s: the next retransmission, at most 1 s after the heal) and no
  vehicle carries two global ids.

One global id per vehicle, defined: from ``SETTLE_IDS_S`` after the recovery (loss, delay: from
``SETTLE_S``) to the end, at every time all UAVs published fused tracks, each truth vehicle is paired
(tests.integration.scoring: assignment, gate ``GATE_M``) with one fused track on each UAV; the vehicle
carries one global id when those tracks have the same id. Asserted: every vehicle's dominant id is the
same on all UAVs and distinct between vehicles, >= 97 % of the (time, vehicle) samples carry one id,
and on each UAV a second fused track within ``GATE_M`` of a vehicle (left over by the assignment) in
<= 1 % of the paired samples.
"""

from __future__ import annotations

import os
import re
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from payload import keys, wire
from payload.adapters.zenoh_bus import Receiver
from tests.integration.delay_relay import NsAddr, TcpRelay, UdpBridge
from tests.integration.netns import NetnsRig, require_tools
from tests.integration.procs import (
    SPEEDUP_SLACK,
    SPEEDUP_SLACK_MAVLINK,
    Proc,
    ProcGroup,
    TrackRecorder,
    free_tcp_port,
    free_udp_base,
    loopback,
    payload_cmd,
    payload_config,
    read_record,
    sitl_cmd,
)
from tests.integration.scoring import Score, score_batches

SPEEDUP = {"loss": 1.0, "delay": 5.0, "partition": 5.0}  # sim time / wall time, by test (module doc)
VEHICLES = 8
ZENOH_PORT = 7447  # inside each UAV namespace (its own port space)
MAVLINK_PORT = 14550  # the payload's udpin, on the UAV namespace's loopback
LOSS_PERCENT = 30
DELAY_S = 0.2  # wall seconds (module doc: SPEEDUP times that in track time)
SETTLE_S = 25.0  # traffic seconds before scoring (start, initiation, confirmation, first fusion)
PEER_TIMEOUT_S = 4.0  # fusion.peer_timeout_s of SPEEDUP_SLACK
FUSED_ERROR_BOUND_M = 6.0  # mean |dx|, |dy| of fused tracks (measured figures: see the report lines)
# share of fused batches holding both UAVs' tracks. Under 30 % loss TCP stalls: a segment lost again
# on retransmission doubles the time-out (0.2, 0.4, 0.8, then 1 s, the deployed ceiling), the peer's
# batches then arrive in a burst, some too late to count. Measured at real time 90-100 % of the batches
# fused both; with the delay 80-100 % (2 s of track time late, a loaded machine's lag on top, against
# a 4 s time-out).
FUSED_BOTH_MIN = {"loss": 0.6, "delay": 0.6}
# share of fused batches holding every UAV still connected (partition test: 1 and 2 while 3 is cut off,
# all three after the heal). Measured 100 % on a quiet machine, 79-100 % at a load average of 18 on two
# cores (a starved payload's peer batches come later than the time-out).
FUSED_ALL_MIN = 0.6
RECOVER_S = 45.0  # traffic seconds from the heal to every UAV fusing all three again (test doc)
CUT_WINDOW_S = 25.0  # traffic seconds of the partition scored (the heal waits for them)
SETTLE_IDS_S = 10.0  # traffic seconds after the recovery before the one-id-per-vehicle check
READY_TIMEOUT_S = 30.0
GATE_M = 30.0  # track-vehicle pairing gate (tests.integration.scoring's default)
# together ~85 s wall on a quiet machine, ~125 s at a load average of 18: over make test's budget
pytestmark = [pytest.mark.long, pytest.mark.timeout(300)]


@pytest.fixture
def rigs():
    """Namespace rigs made by the test; every one deleted at teardown (after the processes stopped)."""
    made: list[NetnsRig] = []

    def make(n: int) -> NetnsRig:
        require_tools()  # fails (not skips) naming the package when nft is missing
        rig = NetnsRig(n)
        made.append(rig)
        return rig.__enter__()

    yield make
    for rig in made:
        rig.close()


@pytest.fixture
def procs(rigs):  # after rigs: torn down first, so no process holds a namespace being deleted
    group = ProcGroup()
    yield group
    group.close()


@pytest.fixture
def closers():
    """Relays, bridges and the recorder of a test, closed at teardown (closing twice is harmless)."""
    made: list[TcpRelay | UdpBridge | TrackRecorder] = []
    yield made
    for r in reversed(made):
        r.close()


@dataclass
class NsSwarm:
    """Payloads in namespaces, the emulator and the recorder (module doc), with the truth."""

    rig: NetnsRig
    payloads: list[Proc]
    sitl: Proc
    recorder: TrackRecorder
    traffic: object
    offset_s: float
    duration_s: float
    speedup: float
    delayed: list[TcpRelay] = field(default_factory=list)
    detections: Receiver | None = None
    newest_detection_s: float = -1.0
    dropped: int = 0  # packets the hub's rules dropped, read at finish()

    def sim_time(self) -> float:
        """The emulator's traffic time now, as far as seen: the newest detection batch's (the sensor's
        stream reaches the recorder straight from the emulator, ahead of any payload's processing)."""
        self.recorder.pump()
        for s in self.detections.drain():
            t = wire.decode(s.payload, expect=wire.DetectionBatch).t_s - self.offset_s
            self.newest_detection_s = max(self.newest_detection_s, t)
        return self.newest_detection_s

    def fused_time(self, u: int) -> float:
        """Traffic time of UAV ``u``'s newest recorded fused batch (-1 if none)."""
        b = self.recorder.batches[(u, "fused")]
        return b[-1].t_s - self.offset_s if b else -1.0

    def wait_traffic_time(self, t_s: float, timeout_s: float) -> tuple[float, float]:
        """Wait until every UAV published fused tracks of traffic time ``t_s``; then (:meth:`sim_time`,
        the oldest of the UAVs' newest fused times): every batch made so far is older than the first,
        every payload has come at least as far as the second (a loaded machine keeps them apart)."""
        uavs = range(1, len(self.payloads) + 1)
        self.recorder.wait_for(lambda r: all(self.fused_time(u) >= t_s for u in uavs), timeout_s,
                               f"fused tracks of every UAV up to traffic time {t_s} s")
        now = self.sim_time()
        assert now >= t_s - 1.0, f"the emulator's detections not heard (newest at traffic time {now} s)"
        return now, min(self.fused_time(u) for u in uavs)

    def finish(self) -> None:
        """Wait for the emulator's end, close the recorder, lift the loss, stop the payloads cleanly.

        The loss goes first: under it a payload's stop can outlast Proc.stop's 10 s (its Zenoh session
        closes only when a connection attempt to the stopped peer, SYNs dropped, times out)."""
        try:
            assert self.sitl.wait(self.duration_s / self.speedup + 60.0) == 0, self.sitl.tail()
            self.recorder.pump()
        finally:
            self.recorder.close()
        self.dropped = dropped_packets(self.rig.ruleset())
        self.rig.set_loss(0)
        for p in self.payloads:
            assert p.stop() == 0, p.tail()


def start_swarm(rig: NetnsRig, procs: ProcGroup, closers: list, tmp_path: Path, duration_s: float,
                speedup: float, delay_s: float | None = None, loss_percent: int = 0) -> NsSwarm:
    """Start ``rig.n_uavs`` payloads (UAV k connects to every j < k: directly, or with ``delay_s`` through
    a delaying relay in the hub, direct paths then cut), wait for the full mesh, set the loss, then start
    the recorder and the emulator."""
    n = rig.n_uavs
    swarm = f"ns{os.getpid() % 100000}{rig.prefix.rsplit('-', 1)[1]}"
    udp_base = free_udp_base(n)
    access = []  # the root namespace's way to each payload's Zenoh listener
    delayed = []
    for k in range(1, n + 1):
        ns = rig.netns(k)
        closers.append(UdpBridge(NsAddr(None, "127.0.0.1", udp_base + 10 * (k - 1)),
                                NsAddr(ns, "127.0.0.1", MAVLINK_PORT)))
        bridge = TcpRelay(NsAddr(None, "127.0.0.1", 0), NsAddr(ns, rig.uav_address(k), ZENOH_PORT),
                          name=f"access{k}")
        closers.append(bridge)
        access.append(bridge.endpoint)
    if delay_s is not None:
        rig.partition([[k] for k in range(1, n + 1)])  # only the relays carry UAV-to-UAV traffic
    payloads = []
    for k in range(1, n + 1):
        connect = []
        for j in range(1, k):
            if delay_s is None:
                connect.append(f"tcp/{rig.uav_address(j)}:{ZENOH_PORT}")
                continue
            relay = TcpRelay(NsAddr(rig.hub, rig.hub_address(k), 0),
                             NsAddr(rig.hub, rig.uav_address(j), ZENOH_PORT), delay_s, name=f"delay{k}to{j}")
            closers.append(relay)
            delayed.append(relay)
            connect.append(relay.endpoint)
        cfg = payload_config(
            tmp_path / f"payload{k}.toml", k, swarm, f"udpin:127.0.0.1:{MAVLINK_PORT}",
            [f"tcp/{rig.uav_address(k)}:{ZENOH_PORT}"], connect, tmp_path / f"state{k}",
            extra=SPEEDUP_SLACK, mavlink_extra=SPEEDUP_SLACK_MAVLINK,
        )
        payloads.append(procs.start(f"payload{k}", rig.exec_args(k, payload_cmd(cfg))))
    for p in payloads:
        p.wait_line(r"READY uav=\d", READY_TIMEOUT_S)
    for k, p in enumerate(payloads, start=1):  # the full mesh of UAV sessions, through the namespaces
        for j in range(1, n + 1):
            if j != k:
                p.wait_line(rf"peer uav {j} joined", READY_TIMEOUT_S)
    if loss_percent:
        rig.set_loss(loss_percent)
    sitl_endpoint = loopback(free_tcp_port())
    recorder = TrackRecorder(swarm, [*access, sitl_endpoint])
    closers.append(recorder)
    detections = recorder.bus.subscribe(keys.all_detections_expr(swarm), capacity=100_000)
    record = tmp_path / "record"
    sitl = procs.start("sitl", sitl_cmd(
        "--scenario", "town", "--traffic-model", "synthetic", "--vehicles", str(VEHICLES), "--uavs", str(n),
        "--speedup", str(speedup),
        "--duration", str(duration_s), "--traffic-duration", str(duration_s + 10), "--seed", "4",
        "--base-port", "0", "--udp-base-port", str(udp_base), "--swarm", swarm,
        "--zenoh-listen", sitl_endpoint, *sum((["--zenoh-connect", e] for e in access), []),
        "--record", str(record),
    ))
    sitl.wait_line(rf"^READY uavs={n}", READY_TIMEOUT_S)
    traffic, meta = read_record(record)
    return NsSwarm(rig, payloads, sitl, recorder, traffic, meta["uavs"][0]["clock_offset_s"], duration_s,
                   speedup, delayed, detections)


# --------------------------------------------------------------------------- checks


def contributor_masks(batches, offset_s: float, t_from: float, t_to: float) -> list[int]:
    """The OR of the contributor masks of each fused batch in traffic time [t_from, t_to]."""
    return [int(np.bitwise_or.reduce(b.contributors, initial=0)) for b in batches
            if t_from <= b.t_s - offset_s <= t_to]


def id_samples(scores: dict[int, Score]) -> dict[tuple[str, float], dict[int, int]]:
    """(vehicle, traffic time) -> {uav: fused id paired with the vehicle then}."""
    out: dict[tuple[str, float], dict[int, int]] = defaultdict(dict)
    for u, sc in scores.items():
        for vid, seq in sc.ids.items():
            for t, tid in seq:
                out[(vid, round(t, 3))][u] = tid
    return out


def second_tracks(batches, traffic, offset_s: float, t_from: float, t_to: float,
                  gate_m: float = GATE_M) -> tuple[int, int]:
    """(fused tracks left over by the track-vehicle assignment within ``gate_m`` of a vehicle present --
    a vehicle's second track --, vehicles paired) over the batches in traffic time [t_from, t_to]."""
    trajs = list(traffic)
    second = paired = 0
    for b in batches:
        t = b.t_s - offset_s
        if not t_from <= t <= t_to or len(b.track_id) == 0:
            continue
        present = [tr for tr in trajs if tr.t_start_s <= t <= tr.t_end_s]
        if not present:
            continue
        truth = np.array([tr.state_at(np.array([t]))[0][0][:2] for tr in present])
        d = np.linalg.norm(b.state[:, [0, 3]][:, None, :] - truth[None, :, :], axis=2)
        rows, cols = linear_sum_assignment(np.where(d <= gate_m, d, 1e6))
        ok = d[rows, cols] <= gate_m
        paired += int(ok.sum())
        left = np.setdiff1d(np.arange(len(b.track_id)), rows[ok])
        second += int((d[left].min(axis=1) <= gate_m).sum()) if left.size else 0
    return second, paired


def one_id_per_vehicle(scores: dict[int, Score], duplicates: dict[int, tuple[int, int]],
                       what: str) -> tuple[list[tuple[str, bool]], str]:
    """The module doc's one-global-id checks over UAVs' scores of the same window (and their
    :func:`second_tracks`): (checks, figures)."""
    uavs = sorted(scores)
    dominant = {u: scores[u].dominant_ids() for u in uavs}
    vehicles = sorted(set().union(*(d.keys() for d in dominant.values())))
    per_vehicle = {v: {u: dominant[u].get(v) for u in uavs} for v in vehicles}
    differing = {v: {u: hex(i) if i else None for u, i in ids.items()}
                 for v, ids in per_vehicle.items() if len(set(ids.values())) != 1}
    first = [dominant[uavs[0]][v] for v in vehicles if v in dominant[uavs[0]]]
    samples = [ids for ids in id_samples(scores).values() if len(ids) == len(uavs)]
    one = sum(len(set(ids.values())) == 1 for ids in samples)
    checks = [
        (f"{what}: vehicles whose dominant fused id differs between UAVs: {differing}", not differing),
        (f"{what}: one dominant id per vehicle, distinct between vehicles {first}",
         len(set(first)) == len(first)),
        (f"{what}: samples with one id {one}/{len(samples)}",
         len(samples) > 0 and one >= 0.97 * len(samples)),
    ]
    for u in uavs:
        dup, paired = duplicates[u]
        checks.append((f"{what}: uav{u} second fused tracks of a vehicle {dup} in {paired} vehicle samples",
                       dup <= 0.01 * paired))
    return checks, (f"{what}: one id in {one}/{len(samples)} (time, vehicle) samples, second tracks "
                    f"{ {u: d for u, (d, _) in duplicates.items()} }, dominant ids {[hex(i) for i in first]}")


def status_count(proc: Proc, name: str) -> int:
    """Counter ``name`` of the payload's last status line (its ``stopped:`` line after a stop)."""
    found = [m for ln in proc.lines if (m := re.search(rf"\b{name}=(\d+)", ln))]
    assert found, f"{proc.name}: no {name}= in its status lines:\n{proc.tail()}"
    return int(found[-1].group(1))


def dropped_packets(ruleset: str) -> int:
    return sum(int(m) for m in re.findall(r"counter packets (\d+)", ruleset))


def report_and_assert(lines: list[str], checks: list[tuple[str, bool]]) -> None:
    print("\n".join(lines))
    failed = [what for what, ok in checks if not ok]
    assert not failed, failed


# --------------------------------------------------------------------------- tests


@pytest.mark.parametrize("fault", ["loss", "delay"])
def test_two_uavs_fuse_through_a_lossy_or_delayed_network(fault, rigs, procs, closers, tmp_path):
    duration = 60.0
    rig = rigs(2)
    run = start_swarm(rig, procs, closers, tmp_path, duration, SPEEDUP[fault],
                      delay_s=DELAY_S if fault == "delay" else None,
                      loss_percent=LOSS_PERCENT if fault == "loss" else 0)
    run.finish()
    t_end = duration - 1.0
    lines, checks = [f"{fault}: hub nft drops {run.dropped} packets"], []
    if fault == "loss":
        checks.append((f"packets dropped by the loss rule {run.dropped}", run.dropped > 50))
    else:
        relayed = sum(r.bytes_relayed for r in run.delayed)
        lines.append(f"delay: {relayed} bytes relayed {DELAY_S} s late")
        checks.append((f"UAV traffic through the delaying relay {relayed} B", relayed > 10_000))
    scores = {}
    for u in (1, 2):
        fused = run.recorder.batches[(u, "fused")]
        sc = score_batches(fused, run.traffic, run.offset_s, SETTLE_S, t_end)
        scores[u] = sc
        masks = contributor_masks(fused, run.offset_s, SETTLE_S, t_end)
        both = sum(m == 0b11 for m in masks)
        present = sc.paired + sc.missed
        err = sc.mean_error()
        fused_both = [x for x in fused if int(np.bitwise_or.reduce(x.contributors, initial=0)) == 0b11]
        err_both = score_batches(fused_both, run.traffic, run.offset_s, SETTLE_S, t_end).mean_error()
        peer = 3 - u
        # reached the payload: kept, or refused as older than the batches it keeps (a burst after a stall)
        me = run.payloads[u - 1]
        got = status_count(me, "peer_batches") + status_count(me, "peer_refused")
        sent = status_count(run.payloads[peer - 1], "published_local")
        lines.append(f"{fault}: uav{u} fused: mean |dx|,|dy| {err.round(2).tolist()} m (batches fusing both "
                     f"{err_both.round(2).tolist()} m), both UAVs in {both}/{len(masks)} batches, missed "
                     f"{sc.missed}/{present}, id switches {sc.id_switches()}; got {got} of uav{peer}'s "
                     f"{sent} local batches")
        checks += [
            (f"uav{u} fused batches {len(masks)}", len(masks) >= 0.8 * 2.0 * (t_end - SETTLE_S)),
            (f"uav{u} batches fusing both UAVs {both}/{len(masks)}",
             both >= FUSED_BOTH_MIN[fault] * len(masks)),
            (f"uav{u} missed {sc.missed}/{present}", sc.missed <= 0.05 * present),
            (f"uav{u} mean error {err}", bool((err < FUSED_ERROR_BOUND_M).all())),
            (f"uav{u} mean error fusing both {err_both}", bool((err_both < FUSED_ERROR_BOUND_M).all())),
            (f"uav{u} got {got} of uav{peer}'s {sent} local batches", got >= 0.9 * sent > 0),
        ]
    dups = {u: second_tracks(run.recorder.batches[(u, "fused")], run.traffic, run.offset_s, SETTLE_S, t_end)
            for u in (1, 2)}
    id_checks, id_line = one_id_per_vehicle(scores, dups, fault)
    lines.append(id_line)
    report_and_assert(lines, checks + id_checks)


def test_partition_keeps_local_tracks_then_heals_to_one_id_per_vehicle(rigs, procs, closers, tmp_path):
    duration = 130.0
    t_cut_at, t_heal_at = 30.0, 70.0  # traffic seconds: >= 40 s cut off (> fusion.forget_after_s, 30 s)
    rig = rigs(3)
    run = start_swarm(rig, procs, closers, tmp_path, duration, SPEEDUP["partition"])
    t_cut, _ = run.wait_traffic_time(t_cut_at, 60.0)
    rig.partition([[1, 2], [3]])
    # a batch made before the cut (older than t_cut) counts no longer than PEER_TIMEOUT_S after it
    cut_from = t_cut + PEER_TIMEOUT_S + 2.0
    t_heal, reached = run.wait_traffic_time(max(t_heal_at, cut_from + CUT_WINDOW_S), 60.0)
    cut_drops = dropped_packets(rig.ruleset())
    rig.heal()
    # batches kept back by the cut arrive after the heal: only times every payload had fused by then
    cut_to = reached - 1.0
    run.finish()
    t_end = duration - 1.0
    b = run.recorder.batches
    off = run.offset_s
    lines = [f"partition: cut at traffic {t_cut:.1f} s, healed at {t_heal:.1f} s "
             f"(every payload past {reached:.1f} s)"]
    checks: list[tuple[str, bool]] = [(f"the cut dropped packets ({cut_drops})", cut_drops > 0)]
    # cut off: UAV 3 fuses its own tracks only, and still tracks every vehicle; 1 and 2 fuse without it
    m3 = contributor_masks(b[(3, "fused")], off, cut_from, cut_to)
    alone = score_batches(b[(3, "fused")], run.traffic, off, cut_from, cut_to)
    local3 = [x for x in b[(3, "local")] if cut_from <= x.t_s - off <= cut_to]
    present = alone.paired + alone.missed
    lines.append(f"cut off: uav3 fused masks {sorted(set(m3))} in {len(m3)} batches, mean |dx|,|dy| "
                 f"{alone.mean_error().round(2).tolist()} m, missed {alone.missed}/{present}; "
                 f"local batches {len(local3)}")
    checks += [
        (f"uav3 fused batches while cut off {len(m3)}", len(m3) >= 0.8 * 2.0 * (cut_to - cut_from)),
        (f"uav3 fused only its own tracks while cut off: masks {sorted(set(m3))}", set(m3) == {0b100}),
        (f"uav3 local batches while cut off {len(local3)}", len(local3) >= 0.8 * 2.0 * (cut_to - cut_from)),
        (f"uav3 tracks every vehicle while cut off: missed {alone.missed}/{present}",
         alone.missed <= 0.05 * present),
        (f"uav3 local-only error {alone.mean_error()}",
         bool((alone.mean_error() < FUSED_ERROR_BOUND_M).all())),
    ]
    for u in (1, 2):
        masks = contributor_masks(b[(u, "fused")], off, cut_from, cut_to)
        pair = sum(m == 0b011 for m in masks)
        sc = score_batches(b[(u, "fused")], run.traffic, off, cut_from, cut_to)
        lines.append(f"cut off: uav{u} fused masks {sorted(set(masks))}, both 1 and 2 in "
                     f"{pair}/{len(masks)}, missed {sc.missed}/{sc.paired + sc.missed}")
        checks += [
            (f"uav{u} tracks every vehicle while 3 is cut off: missed {sc.missed}/{sc.paired + sc.missed}",
             sc.missed <= 0.05 * (sc.paired + sc.missed)),
            (f"uav{u} fused no track of uav3 while it was cut off: {sorted(set(masks))}",
             all(m & 0b100 == 0 for m in masks)),
            (f"uav{u} fused 1 and 2 while 3 was cut off: {pair}/{len(masks)}",
             pair >= FUSED_ALL_MIN * len(masks)),
        ]
    # healed: every UAV fuses all three again within RECOVER_S
    recovered = []
    for u in (1, 2, 3):
        t_all = [x.t_s - off for x in b[(u, "fused")]
                 if x.t_s - off > t_heal and int(np.bitwise_or.reduce(x.contributors, initial=0)) == 0b111]
        recovered.append(t_all[0] - t_heal if t_all else np.inf)
    lines.append(f"healed: all three fused again after {np.round(recovered, 1).tolist()} traffic s")
    checks.append((f"recovery within {RECOVER_S} s: {recovered}", max(recovered) <= RECOVER_S))
    t_ids = t_heal + max(min(max(recovered), RECOVER_S), 0.0) + SETTLE_IDS_S
    scores = {u: score_batches(b[(u, "fused")], run.traffic, off, t_ids, t_end) for u in (1, 2, 3)}
    for u in (1, 2, 3):
        masks = contributor_masks(b[(u, "fused")], off, t_ids, t_end)
        full = sum(m == 0b111 for m in masks)
        sc = scores[u]
        lines.append(f"after the heal: uav{u} all three in {full}/{len(masks)} (masks "
                     f"{dict(sorted(Counter(masks).items()))}), mean |dx|,|dy| "
                     f"{sc.mean_error().round(2).tolist()} m, missed {sc.missed}/{sc.paired + sc.missed}")
        checks += [
            (f"uav{u} fuses all three after the heal: {full}/{len(masks)}",
             len(masks) > 0 and full >= FUSED_ALL_MIN * len(masks)),
            (f"uav{u} error after the heal {sc.mean_error()}",
             bool((sc.mean_error() < FUSED_ERROR_BOUND_M).all())),
        ]
    dups = {u: second_tracks(b[(u, "fused")], run.traffic, off, t_ids, t_end) for u in (1, 2, 3)}
    id_checks, id_line = one_id_per_vehicle(scores, dups, "after the heal")
    lines.append(id_line)
    report_and_assert(lines, checks + id_checks)
