"""A payload killed (``kill -9``) and restarted as its systemd unit restarts it: the boot counter
advances, the restarted process's ids never collide with any id seen before, the survivor keeps its
vehicles, and after the restart both UAVs fuse again under the same ids (issue 7, Faults 2).

Real processes as in flight (tests.integration.procs): ``groundwatch-sitl run --scenario town`` with
two emulated UAVs, their sensors, and two ``groundwatch-payload`` processes (UDP MAVLink, Zenoh peers
on loopback, scouting off). This test records every track batch on Zenoh. One payload (the victim,
below) is killed with SIGKILL and started again with the same configuration and state directory
after the unit's ``RestartSec=`` (systemd/groundwatch-payload.service, ``Restart=on-failure``: a
SIGKILL is a failure); then killed twice in a row at once (a restart storm: killed right after
READY, started again without waiting). What must hold, checked against the truth sitl recorded
(tests.integration.scoring):

- each start has a new boot number, later than the one before (payload.adapters.boot_counter: serial
  order), the process says which (``track ids: uav U, boot N``) and its state directory keeps it;
- every local track id the restarted process publishes carries its new boot (payload.tracking.ids)
  and is none of the ids seen on Zenoh before it started (local and fused, both UAVs); so is every
  fused id it publishes under its own UAV number (its fused ids under the peer's number are the
  peer's live local ids: the same vehicle keeping its global id, as it must);
- while the victim is down, the survivor's fused picture keeps every vehicle under the id it had;
- within ``AGREE_WITHIN_S`` of traffic time after the restarted payload's READY both UAVs fuse each
  other's tracks again and publish the same fused ids (the same ids of the vehicles checked in >= 90 %
  of uav 1's batches, each against uav 2's nearest in time, within 0.3 s), and each vehicle keeps the
  fused id it had before the kill.

Which UAV is killed matters: a vehicle's fused id is the local id of the UAV whose track of it began
first (payload.tracking.track_fusion, tenure), and that varies with the processes' timing. The test in
``make test`` kills the UAV that named the fewer vehicles and checks agreement on the survivor's; the
same with the UAV that named the more killed, checked on the victim's vehicles, is ``long``: after its
restart the survivor keeps the pre-kill ids it inherited, and the restarted one takes them from the
survivor's fused batches (track_fusion step 5, label hints) instead of naming each vehicle after the
survivor's tracks (which, before the hints, was a lasting disagreement: 0/8 vehicles agreeing).

After its READY the restarted payload waits for its peer and the emulator, which connect to it, to
find it again: with zenoh's default retry (1 s doubling to 4 s) that took 30-38 traffic s (3-4 wall s
at 10x) and the long variant failed 9 of 11 runs (2-9 of the >= 10 common times in the window);
with payload.adapters.zenoh_bus ``CONNECT_RETRY`` (at most 1 s) its first fused batch came 1-7
traffic s after READY (2026-12-23).

The state directory lost, torn or unwritable is tested on the counter itself at the end of the module:
a start is refused or gets a boot no earlier start had.
"""

from __future__ import annotations

import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from payload.adapters import boot_counter
from payload.tracking.ids import UAV_SHIFT, split_track_id
from tests.integration.procs import (
    REPO,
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


def _boot_of(proc, uav: int, since: int = 0) -> int:
    """The boot number the process logged at its start."""
    return int(proc.wait_line(rf"track ids: uav {uav}, boot (\d+) ", READY_TIMEOUT_S, since=since).group(1))


def _mask(batches) -> int:
    """The contributor bits of ``batches`` together (payload.keys: bit u - 1 for UAV u)."""
    if not batches:
        return 0
    return int(np.bitwise_or.reduce(np.concatenate([b.contributors for b in batches]), initial=0))


def _namers(batches) -> dict[int, int]:
    """uav -> how many of the fused ids in ``batches`` are that UAV's local ids (it named the vehicle)."""
    ids = np.array(sorted(_ids(batches)), np.uint64)
    uav, _, _ = split_track_id(ids)
    return {u: int((uav == u).sum()) for u in (1, 2)}


def _kill_and_restart(procs, tmp_path, kill: str, storm: bool) -> list[tuple[str, bool]]:
    """The run of the module doc (and, with ``storm``, the storm); ``kill``: ``"other"`` kills the UAV
    whose local ids name the fewer vehicles, ``"namer"`` the one that names the more (which UAV's track
    ids become a vehicle's fused id depends on whose track of it began first: track_fusion's tenure).
    The agreement after the restart is checked on the vehicles the survivor (``other``) or the victim
    (``namer``) named. Returns the checks (what, passed), printing them and the figures."""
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
    boots = [[_boot_of(p, i + 1)] for i, p in enumerate(payloads)]  # per UAV, one per start
    for p in payloads:
        p.wait_line(r"READY uav=\d", READY_TIMEOUT_S)
    assert [_boot_file(st) for st in states] == [b[0] for b in boots]
    recorder = TrackRecorder(swarm, eps)
    record = tmp_path / "record"
    lines: list[str] = []
    try:
        sitl = procs.start("sitl", sitl_cmd(
            "--scenario", "town", "--traffic-model", "synthetic", "--vehicles", str(VEHICLES), "--uavs", "2",
            "--speedup", str(SPEEDUP),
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
            and all(_mask(r.batches[(u, "fused")][-10:]) == 0b11 for u in (1, 2)),
            60.0, "both UAVs fusing up to the kill time",
        )
        named = _namers(recorder.batches[(1, "fused")][-10:])
        v = (1 if named[1] < named[2] else 2) if kill == "other" else (1 if named[1] >= named[2] else 2)
        s = 3 - v  # the victim and the survivor (uav ids)
        lines.append(f"fused ids named after uav 1's / uav 2's tracks: {named[1]}/{named[2]}: uav {v} killed")
        # --- kill -9 the victim; systemd starts it again RestartSec later, same config and state
        mark1 = payloads[s - 1].mark()
        payloads[v - 1].kill()
        died = time.monotonic()
        assert payloads[v - 1].popen.returncode == -9
        t_kill = fused_t(s)
        payloads[s - 1].wait_line(rf"peer uav {v} left", 20.0, since=mark1)
        # the survivor's fused tracks after its first status line fusing alone have no part of the
        # victim's (its batches are dropped when it leaves); t_last is that line's latest scan
        alone_line = payloads[s - 1].wait_line(rf"status: .* t_last=([\d.]+) .* fusing=\[{s}\] ", 20.0,
                                               since=mark1)
        t_left = float(alone_line.group(1)) - offset + 1.0
        # systemd's RestartSec= after the death (the restart policy, not a readiness wait)
        time.sleep(max(0.0, restart_s - (time.monotonic() - died)))
        before = _snapshot(recorder)
        pv = procs.start(f"payload{v}-restart1", cmds[v - 1])
        boots[v - 1].append(_boot_of(pv, v))
        pv.wait_line(rf"READY uav={v}", READY_TIMEOUT_S)
        recorder.pump()
        t_ready = fused_t(s)
        pv1, mark_s = pv, payloads[s - 1].mark()
        assert _boot_file(states[v - 1]) == boots[v - 1][-1] and _boot_file(states[s - 1]) == boots[s - 1][0]
        # both UAVs fuse again: each one's fused tracks carry both UAVs' contributions
        recorder.wait_for(
            lambda r: fused_t(s) >= t_ready + AGREE_WITHIN_S + AGREE_FOR_S
            and all(_mask(_since(r, before, (u, "fused"))[-10:]) == 0b11 for u in (1, 2)),
            90.0, "both UAVs fusing each other's tracks again after the restart",
        )
        after1 = _snapshot(recorder)

        # --- a restart storm: killed right after READY, started again at once, twice
        storm_marks = []
        for k in (2, 3) if storm else ():
            pv.kill()
            storm_marks.append(_snapshot(recorder))
            pv = procs.start(f"payload{v}-restart{k}", cmds[v - 1])
            boots[v - 1].append(_boot_of(pv, v))
            pv.wait_line(rf"READY uav={v}", READY_TIMEOUT_S)
        if storm:
            assert _boot_file(states[v - 1]) == boots[v - 1][-1]
            recorder.wait_for(
                lambda r: sum(len(b) for b in _since(r, storm_marks[-1], (v, "local"))) >= 20
                and _mask(_since(r, storm_marks[-1], (s, "fused"))[-10:]) == 0b11,
                60.0, f"payload {v} tracking and fused with again after the storm",
            )
        recorder.pump()
    finally:
        recorder.close()
    for p in (payloads[s - 1], pv):
        assert p.stop() == 0, p.tail()
    sitl.stop()

    checks: list[tuple[str, bool]] = []
    bv = boots[v - 1]
    later = all(boot_counter.later_boot(a, b) == b != a for a, b in zip(bv, bv[1:], strict=False))
    checks.append((f"uav {v} boots {bv}: each later than the one before", later))
    lines.append(f"boot numbers of uav {v}: {bv}, of uav {s}: {boots[s - 1]}")
    # --- ids: the restarted process's local ids carry its boot and were never seen before
    epochs = [(bv[1], before, storm_marks[0] if storm else None)]
    epochs += [(bv[3], storm_marks[-1], None)] if storm else []
    for boot, mark_at, mark_end in epochs:
        seen = set().union(*(_ids(recorder.batches[k][: mark_at.get(k, 0)]) for k in recorder.batches))
        local = _since(recorder, mark_at, (v, "local"))
        if mark_end is not None:
            local = local[: mark_end[(v, "local")] - mark_at.get((v, "local"), 0)]
        new = _ids(local)
        uav, boots, _ = split_track_id(np.array(sorted(new), np.uint64))
        checks.append((f"boot {boot}: {len(new)} new local ids", len(new) >= 5))
        checks.append((f"boot {boot}: local ids of uav {set(uav.tolist())} boot {set(boots.tolist())}",
                       set(uav.tolist()) == {v} and set(boots.tolist()) == {boot}))
        clash = sorted(new & seen)
        checks.append((f"boot {boot}: local ids already seen before the start {clash[:5]}", not clash))
        own_fused = {i for i in _ids(_since(recorder, mark_at, (v, "fused"))) if i >> UAV_SHIFT == v}
        # an old id under its own number only as the survivor still names a vehicle with it (its label
        # hint, track_fusion step 5), never one it made up again
        hinted = _ids(_since(recorder, mark_at, (s, "fused")))
        again = sorted(own_fused & seen - hinted)
        checks.append((f"boot {boot}: uav {v}'s own fused ids seen before, not the survivor's {again[:5]}",
                       not again))
        lines.append(f"boot {boot}: {len(new)} local ids, none of the {len(seen)} ids seen before")

    # --- the survivor kept its vehicles while the victim was down
    fs = recorder.batches[(s, "fused")]
    pre = score_batches(fs, traffic, offset, SETTLE_S, t_kill)
    outage = score_batches(fs[: before[(s, "fused")]], traffic, offset, t_left, t_ready)
    out_batches = [b for b in fs[: before[(s, "fused")]] if b.t_s - offset > t_left]
    alone = 1 << (s - 1)
    checks.append((f"outage: payload {s} fused alone {bin(_mask(out_batches))}", _mask(out_batches) == alone))
    d_pre, d_out = pre.dominant_ids(), outage.dominant_ids()
    kept = [veh for veh in d_out if veh in d_pre and d_out[veh] == d_pre[veh]]
    checks.append((f"outage: vehicles keeping their fused id {len(kept)}/{len(d_out)}",
                   len(d_out) >= 3 and len(kept) == len(d_out)))
    present = outage.paired + outage.missed
    checks.append((f"outage: missed {outage.missed}/{present}", outage.missed <= 0.05 * present))

    # --- after the restart: the same fused ids on both UAVs, the same as before the kill, for the
    # vehicles the survivor ("other") or the victim ("namer") named
    namer = s if kill == "other" else v
    subset = {veh for veh, i in d_pre.items() if i >> UAV_SHIFT == namer}
    ids_of = frozenset(d_pre[veh] for veh in subset)
    checks.append((f"vehicles named by uav {namer} before the kill: {len(subset)}", len(subset) >= 3))
    t0, t1 = t_ready + AGREE_WITHIN_S, t_ready + AGREE_WITHIN_S + AGREE_FOR_S
    by_t = [{round(b.t_s, 3): frozenset(b.track_id.tolist()) & ids_of
             for b in recorder.batches[(u, "fused")][before.get((u, "fused"), 0): after1[(u, "fused")]]
             if t0 <= b.t_s - offset <= t1} for u in (1, 2)]
    # each of uav 1's batches against uav 2's nearest in time (the UAVs fuse at their own scan times)
    t2 = np.array(sorted(by_t[1]))
    common = []
    for t in sorted(by_t[0]):
        near = float(t2[np.argmin(np.abs(t2 - t))]) if t2.size else np.inf
        if abs(near - t) <= 0.3:
            common.append((t, near))
    same = sum(by_t[0][ta] == by_t[1][tb] for ta, tb in common)
    checks.append((f"after: same fused ids at {same}/{len(common)} times (within 0.3 s)",
                   len(common) >= 10 and same >= 0.9 * len(common)))
    d_after = [score_batches(recorder.batches[(u, "fused")][: after1[(u, "fused")]], traffic, offset, t0, t1)
               .dominant_ids() for u in (1, 2)]
    d_after = [{veh: i for veh, i in d.items() if veh in subset} for d in d_after]
    agree = [veh for veh in d_after[0] if d_after[1].get(veh) == d_after[0][veh]]
    if len(agree) < len(d_after[0]):  # what each process said while it went wrong
        said = ((f"restarted uav {v}", pv1, 0), (f"survivor uav {s}", payloads[s - 1], mark_s))
        for who, proc, since in said:
            status = [ln for ln in proc.lines[since:] if "status: " in ln][:8]
            lines += [f"{who}: {ln[:60]} ... {ln[ln.find('tracks_local'):][:120]}" for ln in status]
    lines.append("after: dominant fused ids by vehicle (uav 1 / uav 2): " + ", ".join(
        f"{veh} {d_after[0][veh]:#x}/{d_after[1].get(veh, 0):#x}" for veh in sorted(d_after[0])))
    checks.append((f"after: vehicles with one fused id on both UAVs {len(agree)}/{len(d_after[0])}",
                   len(d_after[0]) >= 3 and len(agree) == len(d_after[0])))
    same_as_pre = [veh for veh in agree if d_pre.get(veh) == d_after[0][veh]]
    in_both = [veh for veh in agree if veh in d_pre]
    checks.append((f"after: vehicles keeping their pre-kill id {len(same_as_pre)}/{len(in_both)}",
                   len(same_as_pre) == len(in_both)))
    lines.append(
        f"kill at t={t_kill:.1f}, restart READY at t={t_ready:.1f} (traffic s); outage: "
        f"{len(kept)}/{len(d_out)} vehicles kept their id; after: same id sets {same}/{len(common)}, "
        f"vehicles agreeing {len(agree)}/"
        f"{len(d_after[0])}, keeping their pre-kill id {len(same_as_pre)}/{len(in_both)}"
    )
    print("\n".join(lines + [f"{what}: {ok}" for what, ok in checks]))
    return checks


def test_payload_killed_restarted_and_stormed_keeps_ids_unique_and_fuses_again(procs, tmp_path):
    checks = _kill_and_restart(procs, tmp_path, kill="other", storm=True)
    failed = [what for what, ok in checks if not ok]
    assert not failed, failed


@pytest.mark.long
def test_payload_that_named_the_vehicles_killed_and_restarted(procs, tmp_path):
    """As the storm test (no storm), the other UAV killed: the one whose track ids name the vehicles."""
    checks = _kill_and_restart(procs, tmp_path, kill="namer", storm=False)
    failed = [what for what, ok in checks if not ok]
    assert not failed, failed


# --------------------------------------------------------------------------- the state directory lost
# What must hold whatever happens to the state directory: a start either is refused (an error that
# says why) or gets a boot number no earlier start of that UAV had, so that its ids cannot collide
# (payload.tracking.ids). Each case below is a sequence of starts through the counter the process
# calls first thing (payload.app: ``next_boot(config.state_path)``).

def _boots(steps) -> list[int | None]:
    """Run ``steps`` (callables returning next_boot's result); None where a start was refused."""
    out: list[int | None] = []
    for step in steps:
        try:
            boot, note = step()
        except (OSError, ValueError, RuntimeError) as exc:  # refused: it must say why
            assert str(exc), step
            out.append(None)
            continue
        assert isinstance(note, str) and note
        out.append(boot)
    return out


def _distinct(boots: list[int | None]) -> bool:
    got = [b for b in boots if b is not None]
    return len(got) == len(set(got))


def test_boot_counter_one_number_per_start_in_its_state_directory(tmp_path):
    state = tmp_path / "state"
    boots = _boots([lambda: boot_counter.next_boot(state)] * 5)
    pairs = zip(boots, boots[1:], strict=False)
    assert _distinct(boots) and all(boot_counter.later_boot(a, b) == b for a, b in pairs)
    assert _boot_file(state) == boots[-1]
    assert sorted(p.name for p in state.iterdir()) == ["boot"]  # no temporary file left behind


def _lost(tmp_path, monkeypatch):
    state = tmp_path / "state"

    def wiped():
        shutil.rmtree(state)  # the state directory lost between two starts
        return boot_counter.next_boot(state)

    return [lambda: boot_counter.next_boot(state)] * 2 + [wiped]


def _corrupt(tmp_path, monkeypatch):
    state = tmp_path / "state"

    def torn():
        (state / boot_counter.FILE_NAME).write_text("")  # an empty or foreign file where the counter was
        return boot_counter.next_boot(state)

    return [lambda: boot_counter.next_boot(state)] * 2 + [torn]


def _unwritable_same_second(tmp_path, monkeypatch):
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    monkeypatch.setattr(boot_counter.time, "time", lambda: 1_797_130_000.25)
    return [lambda: boot_counter.next_boot(blocker / "state")] * 2  # killed and restarted within 1 s


def _unwritable_after_file(tmp_path, monkeypatch):
    state = tmp_path / "state"
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")

    def clock_fallback():  # the directory unusable now, at a wall-clock time whose seconds modulo 2**16
        # (the fallback before 7ce7f3e) land on a boot the counter had handed out
        monkeypatch.setattr(boot_counter.time, "time", lambda: 65536.0 * 27_421 + 2.5)
        return boot_counter.next_boot(blocker / "state")

    return [lambda: boot_counter.next_boot(state)] * 4 + [clock_fallback]


@pytest.mark.parametrize("case", [
    pytest.param(_lost, id="lost"),
    pytest.param(_corrupt, id="corrupt"),
    pytest.param(_unwritable_same_second, id="unwritable-same-second"),
    pytest.param(_unwritable_after_file, id="unwritable-after-counter"),
])
def test_boot_counter_fallbacks_never_reuse_a_boot(tmp_path, monkeypatch, case):
    boots = _boots(case(tmp_path, monkeypatch))
    assert _distinct(boots), boots


def test_payload_with_an_unusable_state_directory_refuses_or_says_how_it_numbers(procs, tmp_path):
    """The real process: a state directory it cannot create (under a regular file). Either it refuses
    to start naming the directory, or it starts and its log says where its boot number came from."""
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    cfg = payload_config(tmp_path / "p.toml", 1, f"sd{os.getpid() % 100000}",
                         f"udpin:127.0.0.1:{free_udp_base(1)}", [loopback(free_tcp_port())], [],
                         blocker / "state")
    p = procs.start("payload", payload_cmd(cfg))
    m = p.wait_line(r"track ids: uav 1, (.*)$|start-up failed: (.*)$", READY_TIMEOUT_S)
    if m.group(2) is not None:
        assert "state" in m.group(2), m.string
        assert p.wait(20.0) != 0
        return
    assert str(blocker / "state") in m.group(1) and "wall clock" in m.group(1), m.string
    p.wait_line(r"READY uav=1", READY_TIMEOUT_S)
    assert p.stop() == 0, p.tail()
