"""Many vehicles, three UAVs: one fused track per vehicle, few id switches, and a peer killed mid-run
leaves the others fusing on (issue 5's multi-vehicle test).

``groundwatch-sitl run --scenario town --vehicles 30 --uavs 3`` and three payload processes in a
full mesh of Zenoh peers; the third payload is killed (SIGKILL, no goodbye: its liveliness token
goes when its TCP links close) half way. Figures (error, id switches, duplicates, misses) are
printed for the report.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from tests.integration.procs import (
    SPEEDUP_SLACK,
    SPEEDUP_SLACK_MAVLINK,
    TrackRecorder,
    free_tcp_port,
    free_udp_base,
    loopback,
    payload_cmd,
    payload_config,
    read_record,
    sitl_cmd,
)
from tests.integration.scoring import score_batches

SPEEDUP = 10.0
DURATION_S = 115.0
VEHICLES = 30
KILL_AT_S = 65.0  # traffic time at which payload 3 is killed
SETTLE_S = 25.0
pytestmark = pytest.mark.timeout(240)


def test_town_three_uavs_one_fused_track_per_vehicle_and_a_peer_killed(procs, tmp_path):
    swarm = f"town{os.getpid() % 100000}"
    n = 3
    udp_base = free_udp_base(n)
    eps = [loopback(free_tcp_port()) for _ in range(n)]
    payloads = []
    for i in range(n):
        cfg = payload_config(
            tmp_path / f"p{i + 1}.toml",
            i + 1,
            swarm,
            f"udpin:127.0.0.1:{udp_base + 10 * i}",
            [eps[i]],
            eps[:i],
            tmp_path / f"state{i + 1}",
            extra=SPEEDUP_SLACK,
            mavlink_extra=SPEEDUP_SLACK_MAVLINK,
        )
        payloads.append(procs.start(f"payload{i + 1}", payload_cmd(cfg)))
    for p in payloads:
        p.wait_line(r"READY uav=\d", 30.0)
    recorder = TrackRecorder(swarm, eps)
    record = tmp_path / "record"
    try:
        sitl = procs.start(
            "sitl",
            sitl_cmd(
                "--scenario",
                "town",
                "--traffic-model",
                "synthetic",
                "--vehicles",
                str(VEHICLES),
                "--uavs",
                str(n),
                "--speedup",
                str(SPEEDUP),
                "--duration",
                str(DURATION_S),
                "--traffic-duration",
                str(DURATION_S + 10),
                "--seed",
                "2",
                "--base-port",
                "0",
                "--udp-base-port",
                str(udp_base),
                "--swarm",
                swarm,
                "--zenoh-listen",
                loopback(free_tcp_port()),
                *sum((["--zenoh-connect", e] for e in eps), []),
                "--record",
                str(record),
            ),
        )
        sitl.wait_line(r"^READY uavs=3", 30.0)
        traffic, meta = read_record(record)
        offset = meta["uavs"][0]["clock_offset_s"]

        def fused_time(r, u):
            b = r.batches[(u, "fused")]
            return b[-1].t_s - offset if b else -1.0

        recorder.wait_for(lambda r: fused_time(r, 1) >= KILL_AT_S, 60.0, "fused tracks up to the kill time")
        mark = payloads[0].mark()
        payloads[2].kill()
        payloads[0].wait_line(r"peer uav 3 left", 20.0, since=mark)
        assert sitl.wait(DURATION_S / SPEEDUP + 60.0) == 0, sitl.tail()
        recorder.pump()
    finally:
        recorder.close()
    for p in payloads[:2]:
        assert p.stop() == 0, p.tail()

    lines, checks = [], []
    for u in (1, 2):
        fused = recorder.batches[(u, "fused")]
        before = score_batches(fused, traffic, offset, SETTLE_S, KILL_AT_S - 1.0)
        after = score_batches(fused, traffic, offset, KILL_AT_S + 5.0, DURATION_S - 1.0)
        whole = score_batches(fused, traffic, offset, SETTLE_S, DURATION_S - 1.0)
        local = score_batches(recorder.batches[(u, "local")], traffic, offset, SETTLE_S, DURATION_S - 1.0)
        switches, lasting = whole.id_switches(), whole.id_switches(hold=10)
        unexplained = whole.id_switches(hold=10, close_m=25.0)
        odd = [
            (v, t, hex(a), hex(b)) for v, t, a, b, d, held in whole.switch_events() if d > 25 and held >= 10
        ]
        lines.append(
            f"uav{u} fused: vehicles {len(whole.ids)}, mean |dx|,|dy| before kill "
            f"{before.mean_error().round(2).tolist()} after {after.mean_error().round(2).tolist()} m, "
            f"id switches {switches} (lasting {lasting}, lasting without a vehicle passing within 25 m "
            f"{unexplained}; its local tracks: {local.id_switches()}, lasting {local.id_switches(hold=10)}, "
            f"without a pass {local.id_switches(hold=10, close_m=25.0)}), "
            f"missed {whole.missed}/{whole.paired + whole.missed}, "
            f"extra tracks {whole.unpaired_tracks}; lasting switches without a close pass: {odd}"
        )
        for name, sc in (("before", before), ("after", after)):
            present = sc.paired + sc.missed
            # one fused track per vehicle: nearly every vehicle paired, hardly any extra track
            checks.append((f"uav{u} {name}: missed {sc.missed} of {present}", sc.missed <= 0.05 * present))
            checks.append(
                (f"uav{u} {name}: extra tracks {sc.unpaired_tracks}", sc.unpaired_tracks <= 0.05 * present)
            )
            checks.append(
                (f"uav{u} {name}: mean error {sc.mean_error()}", bool((sc.mean_error() < 6.0).all()))
            )
        # fused tracks after the kill come from uavs 1 and 2 only, and still from both
        late = [b for b in fused if b.t_s - offset > KILL_AT_S + 5.0]
        masks = int(np.bitwise_or.reduce(np.concatenate([b.contributors for b in late])))
        checks.append((f"uav{u} contributors after the kill {bin(masks)}", masks == 0b011))
        # few id switches (figures printed for the report). The town's vehicles do not interact: they
        # overtake and cross through each other at the paper's 5-10 m measurement noise, and every lasting
        # switch of the local tracks is such a close pass. The fusion adds lasting renamings of its own
        # (after a one-scan split of a cluster, the merge takes the smaller originator's id:
        # payload.tracking.track_fusion's rule; a synchronised offline replay of the same local batches
        # shows the same), and their number varies from run to run with the processes' timing on a
        # loaded machine (2-7 of 31 vehicles seen); the bounds catch ids that do not hold, not that.
        n_veh = len(whole.ids)
        checks.append((f"uav{u} id switches {switches} of {n_veh}", switches <= 1.5 * n_veh))
        checks.append((f"uav{u} lasting switches {lasting}", lasting <= 0.8 * n_veh))
        checks.append((f"uav{u} lasting switches without a close pass {odd}", unexplained <= 0.3 * n_veh))
    # both survivors name the vehicles alike
    d1 = score_batches(
        recorder.batches[(1, "fused")], traffic, offset, KILL_AT_S + 5, DURATION_S - 1
    ).dominant_ids()
    d2 = score_batches(
        recorder.batches[(2, "fused")], traffic, offset, KILL_AT_S + 5, DURATION_S - 1
    ).dominant_ids()
    agree = sum(d1[v] == d2.get(v) for v in d1)
    lines.append(f"dominant fused ids agree between uav1 and uav2 for {agree}/{len(d1)} vehicles")
    checks.append((f"ids agree for {agree}/{len(d1)}", agree >= 0.9 * len(d1)))
    print("\n".join(lines))
    failed = [what for what, ok in checks if not ok]
    assert not failed, failed
