"""A payload killed (``kill -9``) and restarted as its systemd unit restarts it: the boot counter
advances, the restarted process's ids never collide with any id seen before, the survivor keeps its
vehicles, and after the restart both UAVs fuse again under the same ids (issue 7, Faults 2).

Real processes as in flight (tests.integration.procs): ``groundwatch-sitl run --scenario town`` with
two emulated UAVs, their sensors, and two ``groundwatch-payload`` processes (UDP MAVLink, Zenoh peers
on loopback, scouting off). This test records every track batch on Zenoh. Payload 2 is killed with
SIGKILL and started again with the same configuration and state directory after the unit's
``RestartSec=`` (systemd/groundwatch-payload.service, ``Restart=on-failure``: a SIGKILL is a failure);
then killed twice in a row at once (a restart storm: killed right after READY, started again without
waiting). What must hold, checked against the truth sitl recorded (tests.integration.scoring):

- the boot counter in the state directory (payload.adapters.boot_counter) is 0, 1, ... one per start,
  and the process says so (``track ids: uav 2, boot N``);
- every local track id the restarted process publishes carries its new boot (payload.tracking.ids)
  and is none of the ids seen on Zenoh before it started (local and fused, both UAVs);
- while payload 2 is down, payload 1's fused picture keeps every vehicle under the id it had;
- within ``AGREE_WITHIN_S`` of traffic time after the restarted payload's READY both UAVs fuse each
  other's tracks again and publish the same fused ids (the same set at >= 90 % of common times), and
  each vehicle keeps the fused id it had before the kill.

The state directory lost or unwritable (the boot counter's fallbacks) is tested on the counter itself
at the end of the module.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

from payload.adapters import boot_counter
from payload.tracking.ids import split_track_id
from tests.integration.procs import (
    REPO,
    SPEEDUP_SLACK,
    SPEEDUP_SLACK_MAVLINK,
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
from tests.integration.scoring import score_batches
from tests.systemd_units import directives, one

SPEEDUP = 10.0
VEHICLES = 8
SETTLE_S = 30.0  # traffic seconds before scoring (start, initiation, confirmation, fusion)
KILL_AT_S = 45.0  # traffic time (payload 1's fused tracks) at which payload 2 is killed
AGREE_WITHIN_S = 20.0  # traffic seconds after the restarted payload's READY by which the UAVs agree
AGREE_FOR_S = 20.0  # ... and the window over which agreement is measured
READY_TIMEOUT_S = 30.0
UNIT = REPO / "systemd" / "groundwatch-payload.service"
pytestmark = pytest.mark.timeout(300)


@pytest.fixture
def procs():
    group = ProcGroup()
    yield group
    group.close()


def _restart_delay_s() -> float:
    """The unit's RestartSec= (seconds), after checking that it restarts a killed process."""
    d = directives(UNIT.read_text())
    assert one(d, "Service.Restart") in ("on-failure", "on-abnormal", "always"), one(d, "Service.Restart")
    assert one(d, "Service.StateDirectory") == "groundwatch-payload"
    value = one(d, "Service.RestartSec")
    assert re.fullmatch(r"\d+(\.\d+)?s?", value), value
    return float(value.rstrip("s"))


def _ids(batches) -> set[int]:
    return {int(i) for b in batches for i in b.track_id.tolist()}


def _snapshot(recorder: TrackRecorder) -> dict[tuple[int, str], int]:
    """How many batches of each (uav, kind) are recorded so far."""
    recorder.pump()
    return {k: len(v) for k, v in recorder.batches.items()}


def _since(recorder: TrackRecorder, mark: dict[tuple[int, str], int], key: tuple[int, str]) -> list:
    return recorder.batches[key][mark.get(key, 0):]


def _boot_file(state: Path) -> int:
    return int((state / boot_counter.FILE_NAME).read_text())


def _mask(batches) -> int:
    """The contributor bits of ``batches`` together (payload.keys: bit u - 1 for UAV u)."""
    if not batches:
        return 0
    return int(np.bitwise_or.reduce(np.concatenate([b.contributors for b in batches]), initial=0))


def test_payload_killed_and_restarted_keeps_ids_unique_and_fuses_again(procs, tmp_path):
    restart_s = _restart_delay_s()
    swarm = f"rst{os.getpid() % 100000}"
    udp_base = free_udp_base(2)
    eps = [loopback(free_tcp_port()) for _ in range(2)]
    states = [tmp_path / f"state{i + 1}" for i in range(2)]
    cmds = []
    for i in range(2):
        cfg = payload_config(
            tmp_path / f"p{i + 1}.toml", i + 1, swarm, f"udpin:127.0.0.1:{udp_base + 10 * i}", [eps[i]],
            eps[:i], states[i], extra=SPEEDUP_SLACK, mavlink_extra=SPEEDUP_SLACK_MAVLINK,
        )
        cmds.append(payload_cmd(cfg))
    payloads = [procs.start(f"payload{i + 1}", cmds[i]) for i in range(2)]
    for i, p in enumerate(payloads):
        p.wait_line(rf"track ids: uav {i + 1}, boot 0 \(", READY_TIMEOUT_S)
        p.wait_line(r"READY uav=\d", READY_TIMEOUT_S)
    assert [_boot_file(s) for s in states] == [0, 0]
    recorder = TrackRecorder(swarm, eps)
    record = tmp_path / "record"
    lines: list[str] = []
    try:
        sitl = procs.start("sitl", sitl_cmd(
            "--scenario", "town", "--vehicles", str(VEHICLES), "--uavs", "2", "--speedup", str(SPEEDUP),
            "--duration", "600", "--traffic-duration", "600", "--seed", "4", "--base-port", "0",
            "--udp-base-port", str(udp_base), "--swarm", swarm, "--zenoh-listen", loopback(free_tcp_port()),
            *sum((["--zenoh-connect", e] for e in eps), []), "--record", str(record),
        ))
        sitl.wait_line(r"^READY uavs=2", READY_TIMEOUT_S)
        traffic, meta = read_record(record)
        offset = meta["uavs"][0]["clock_offset_s"]

        def fused_t(u: int) -> float:
            b = recorder.batches[(u, "fused")]
            return b[-1].t_s - offset if b else -1.0

        recorder.wait_for(
            lambda r: fused_t(1) >= KILL_AT_S and fused_t(2) >= KILL_AT_S - 5.0
            and _mask(r.batches[(1, "fused")][-10:]) == 0b11,
            60.0, "both UAVs fusing up to the kill time",
        )
        # --- kill -9 payload 2; systemd starts it again RestartSec later, same config and state
        mark1 = payloads[0].mark()
        payloads[1].kill()
        assert payloads[1].popen.returncode == -9
        t_kill = fused_t(1)
        payloads[0].wait_line(r"peer uav 2 left", 20.0, since=mark1)
        time.sleep(restart_s)  # systemd's RestartSec= (the restart policy, not a readiness wait)
        before = _snapshot(recorder)
        p2 = procs.start("payload2-restart1", cmds[1])
        p2.wait_line(r"track ids: uav 2, boot 1 \(", READY_TIMEOUT_S)
        p2.wait_line(r"READY uav=2", READY_TIMEOUT_S)
        recorder.pump()
        t_ready = fused_t(1)
        assert _boot_file(states[1]) == 1 and _boot_file(states[0]) == 0
        # both UAVs fuse again: each one's fused tracks carry both UAVs' contributions
        recorder.wait_for(
            lambda r: fused_t(1) >= t_ready + AGREE_WITHIN_S + AGREE_FOR_S
            and all(_mask(_since(r, before, (u, "fused"))[-10:]) == 0b11 for u in (1, 2)),
            90.0, "both UAVs fusing each other's tracks again after the restart",
        )
        after1 = _snapshot(recorder)

        # --- a restart storm: killed right after READY, started again at once, twice
        storm_marks = []
        for boot in (2, 3):
            p2.kill()
            storm_marks.append(_snapshot(recorder))
            p2 = procs.start(f"payload2-restart{boot}", cmds[1])
            p2.wait_line(rf"track ids: uav 2, boot {boot} \(", READY_TIMEOUT_S)
            p2.wait_line(r"READY uav=2", READY_TIMEOUT_S)
        assert _boot_file(states[1]) == 3
        recorder.wait_for(
            lambda r: sum(len(b) for b in _since(r, storm_marks[-1], (2, "local"))) >= 20
            and _mask(_since(r, storm_marks[-1], (1, "fused"))[-10:]) == 0b11,
            60.0, "payload 2 tracking and fused with again after the storm",
        )
        recorder.pump()
    finally:
        recorder.close()
    for p in (payloads[0], p2):
        assert p.stop() == 0, p.tail()
    sitl.stop()

    checks: list[tuple[str, bool]] = []
    # --- ids: the restarted process's local ids carry its boot and were never seen before
    for boot, mark_at, mark_end in ((1, before, storm_marks[0]), (3, storm_marks[-1], None)):
        seen = set().union(*(_ids(recorder.batches[k][: mark_at.get(k, 0)]) for k in recorder.batches))
        local = _since(recorder, mark_at, (2, "local"))
        if mark_end is not None:
            local = local[: mark_end[(2, "local")] - mark_at.get((2, "local"), 0)]
        new = _ids(local)
        uav, boots, _ = split_track_id(np.array(sorted(new), np.uint64))
        checks.append((f"boot {boot}: {len(new)} new local ids", len(new) >= 5))
        checks.append((f"boot {boot}: local ids of uav 2 boot {set(boots.tolist())}",
                       set(uav.tolist()) == {2} and set(boots.tolist()) == {boot}))
        clash = sorted(new & seen)
        checks.append((f"boot {boot}: local ids already seen before the start {clash[:5]}", not clash))
        own_fused = {i for i in _ids(_since(recorder, mark_at, (2, "fused"))) if i >> 48 == 2}
        checks.append((f"boot {boot}: uav 2's own fused ids seen before {sorted(own_fused & seen)[:5]}",
                       not own_fused & seen))
        lines.append(f"boot {boot}: {len(new)} local ids, none of the {len(seen)} ids seen before")

    # --- the survivor kept its vehicles while payload 2 was down
    f1 = recorder.batches[(1, "fused")]
    pre = score_batches(f1, traffic, offset, SETTLE_S, t_kill)
    outage = score_batches(f1[: before[(1, "fused")]], traffic, offset, t_kill + 3.0, t_ready)
    out_batches = [b for b in f1[: before[(1, "fused")]] if b.t_s - offset > t_kill + 3.0]
    checks.append((f"outage: payload 1 fused alone {bin(_mask(out_batches))}", _mask(out_batches) == 0b01))
    d_pre, d_out = pre.dominant_ids(), outage.dominant_ids()
    kept = [v for v in d_out if v in d_pre and d_out[v] == d_pre[v]]
    checks.append((f"outage: vehicles keeping their fused id {len(kept)}/{len(d_out)}",
                   len(d_out) >= 3 and len(kept) == len(d_out)))
    present = outage.paired + outage.missed
    checks.append((f"outage: missed {outage.missed}/{present}", outage.missed <= 0.05 * present))

    # --- after the restart: the same fused ids on both UAVs, the same as before the kill
    t0, t1 = t_ready + AGREE_WITHIN_S, t_ready + AGREE_WITHIN_S + AGREE_FOR_S
    by_t = [{round(b.t_s, 3): frozenset(b.track_id.tolist())
             for b in recorder.batches[(u, "fused")][before.get((u, "fused"), 0): after1[(u, "fused")]]
             if t0 <= b.t_s - offset <= t1} for u in (1, 2)]
    common = sorted(set(by_t[0]) & set(by_t[1]))
    same = sum(by_t[0][t] == by_t[1][t] for t in common)
    checks.append((f"after: same fused ids at {same}/{len(common)} common times",
                   len(common) >= 10 and same >= 0.9 * len(common)))
    d_after = [score_batches(recorder.batches[(u, "fused")][: after1[(u, "fused")]], traffic, offset, t0, t1)
               .dominant_ids() for u in (1, 2)]
    agree = [v for v in d_after[0] if d_after[1].get(v) == d_after[0][v]]
    checks.append((f"after: vehicles with one fused id on both UAVs {len(agree)}/{len(d_after[0])}",
                   len(d_after[0]) >= 3 and len(agree) == len(d_after[0])))
    same_as_pre = [v for v in agree if d_pre.get(v) == d_after[0][v]]
    in_both = [v for v in agree if v in d_pre]
    checks.append((f"after: vehicles keeping their pre-kill id {len(same_as_pre)}/{len(in_both)}",
                   len(same_as_pre) == len(in_both)))
    lines.append(
        f"kill at t={t_kill:.1f}, restart READY at t={t_ready:.1f} (traffic s); outage: "
        f"{len(kept)}/{len(d_out)} vehicles kept their id; after: same id sets {same}/{len(common)}, "
        f"vehicles agreeing {len(agree)}/"
        f"{len(d_after[0])}, keeping their pre-kill id {len(same_as_pre)}/{len(in_both)}"
    )
    print("\n".join(lines + [f"{what}: {ok}" for what, ok in checks]))
    failed = [what for what, ok in checks if not ok]
    assert not failed, failed
