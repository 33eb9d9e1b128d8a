"""Bare Zenoh peers across a partition that heals (issue 7): no direction may stay silent afterwards.

Three peers configured as the payloads are (payload.adapters.zenoh_bus.build_config: peer mode, UAV k
listens on ``tcp/10.231.k.2:7447`` in its namespace of a tests.integration.netns rig and connects to
the lower-numbered UAVs, multicast scouting off, gossip on) and an observer in the root namespace that
reaches each through a relay (as the test's recorder and emulator do) publish a counter at 10 Hz and
print how many samples they got from each other. UAV 3 is cut off from 1 and 2 for each of ``CUTS_S``
(8.5 s: about zenoh's default lease, 10 s, the case that leaves one side's lease running; 20 s) and
healed; after each heal every direction between UAVs must carry samples again within ``RECOVER_S``
and keep carrying them for ``HOLD_S`` (>= half the 10 Hz rate).

Measured (2026-12-13, eclipse-zenoh 1.10.2, default settings; /tmp drivers of this reproduction, one
cut per run): after a 30 s cut 0 of 4 runs left a direction silent; after an 8-10 s cut 1 of 21 (UAV 2
and 3 silent both ways for good, UAV 2 still holding UAV 3's liveliness token) and 2 more splits that
mended themselves within 3 s ("Route data with unknown scope" in zenoh's log): a reconnect merged into
a transport still open on the other side (eclipse-zenoh/zenoh#2806, open). This test (3 cuts), 6 runs
(3 default settings, gossip off, gossip auto-connecting to routers only, a 3 s lease): 2 split for
good (one default; the 3 s lease, UAV 2 and 3 both ways). No Zenoh setting tried mended it (module report,
issue 7): hence ``xfail`` (not strict, and only for a split with every peer alive) until one does; it runs,
and an XPASS is the usual outcome.

``GW_HEAL_ZENOH``: JSON of ``ZenohSettings.extra`` paths (plus ``"gossip": false``) for the peers, to try
a setting against this reproduction, e.g. ``'{"transport/link/tx/lease": 3000}'``.

``python -m tests.integration.test_zenoh_heal peer NAME LISTEN CONNECT_JSON SWARM`` is the peer.
"""

from __future__ import annotations

import json
import re
import sys
import threading
import time

import pytest

from payload.adapters.zenoh_bus import ZenohSettings, build_config
from tests.integration.delay_relay import NsAddr, TcpRelay
from tests.integration.netns import NetnsRig, require_tools
from tests.integration.procs import ProcGroup, free_tcp_port, loopback

PORT = 7447
RATE_HZ = 10.0
CUTS_S = (8.5, 20.0, 8.5)  # wall seconds cut off (module doc)
RECOVER_S = 30.0  # heal to every direction carrying samples again: lease 10 s + reconnect back-off
HOLD_S = 10.0  # after the recovery, every direction keeps >= half the rate for this long
START_S = 30.0
BODY = bytes(4000)  # a track batch's size: a partition leaves tens of kB unsent in TCP
_RX = re.compile(r"^RX (\S+) (.*)$")


@pytest.fixture
def rig():
    require_tools()
    with NetnsRig(3) as r:
        yield r


@pytest.fixture
def procs(rig):  # after rig: torn down first, no process holds a namespace being deleted
    group = ProcGroup()
    yield group
    group.close()


@pytest.fixture
def relays():
    made: list[TcpRelay] = []
    yield made
    for r in made:
        r.close()


def _peer_cmd(name: str, listen: str, connect: list[str], swarm: str) -> list[str]:
    return [sys.executable, "-u", "-m", "tests.integration.test_zenoh_heal", "peer", name, listen,
            json.dumps(connect), swarm]


def _totals(proc) -> dict[str, int]:
    """The newest cumulative counts per source printed by a peer (``RX <t> src=n ...``)."""
    for line in reversed(proc.text().splitlines()):
        m = _RX.match(line)
        if m:
            return {k: int(v) for k, v in (kv.split("=") for kv in m[2].split())}
    return {}


def _wait_counts(peers: dict[str, object], need: dict[tuple[str, str], int], timeout_s: float) -> bool:
    """Wait (on the peers' output lines) until every (source, receiver) count reaches ``need``."""
    deadline = time.monotonic() + timeout_s
    while True:
        short = [(s, r) for (s, r), n in need.items() if _totals(peers[r]).get(s, 0) < n]
        if not short:
            return True
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        p = peers[short[0][1]]
        try:
            p.wait_line(r"^RX ", min(left, 2.0), since=p.mark())
        except AssertionError:
            if p.popen.poll() is not None:
                raise


class ZenohSplitError(AssertionError):
    """Every peer process alive, yet a direction stays silent after the heal: the upstream bug."""


@pytest.mark.long
@pytest.mark.timeout(400)
@pytest.mark.xfail(raises=ZenohSplitError, strict=False,
                   reason="eclipse-zenoh/zenoh#2806: a session split after a cut about as long as the lease "
                   "(rare; module doc); any other failure fails")
def test_every_direction_carries_again_after_each_heal(rig, procs, relays):
    swarm = f"heal{free_tcp_port()}"
    uavs = ("uav1", "uav2", "uav3")
    peers = {}
    for k, name in enumerate(uavs, start=1):
        connect = [f"tcp/{rig.uav_address(j)}:{PORT}" for j in range(1, k)]
        peers[name] = procs.start(name, rig.exec_args(k, _peer_cmd(
            name, f"tcp/{rig.uav_address(k)}:{PORT}", connect, swarm)))
    for k in (1, 2, 3):
        relays.append(TcpRelay(NsAddr(None, "127.0.0.1", 0), NsAddr(rig.netns(k), rig.uav_address(k), PORT),
                               name=f"access{k}"))
    peers["obs"] = procs.start("obs", _peer_cmd("obs", loopback(free_tcp_port()),
                                                [r.endpoint for r in relays], swarm))
    pairs = [(s, r) for s in uavs for r in uavs if s != r]
    assert _wait_counts(peers, {p: 1 for p in pairs}, START_S), {n: _totals(p) for n, p in peers.items()}
    lines = []
    for cycle, cut_s in enumerate(CUTS_S):
        rig.partition([[1, 2], [3]])
        time.sleep(cut_s)  # the fault's length, not a readiness wait
        rig.heal()
        at_heal = {(s, r): _totals(peers[r]).get(s, 0) for s, r in pairs}
        t_heal = time.monotonic()
        recovered = _wait_counts(peers, {p: n + 1 for p, n in at_heal.items()}, RECOVER_S)
        t_rec = time.monotonic() - t_heal
        at_rec = {(s, r): _totals(peers[r]).get(s, 0) for s, r in pairs}
        want = int(0.5 * RATE_HZ * HOLD_S)
        held = _wait_counts(peers, {p: n + want for p, n in at_rec.items()}, HOLD_S + 5.0)
        got = {f"{s}->{r}": _totals(peers[r]).get(s, 0) - at_rec[(s, r)] for s, r in pairs}
        lines.append(f"cycle {cycle} (cut {cut_s} s): recovered={recovered} after {t_rec:.1f} s, "
                     f"held={held}, samples in the hold: {got}")
        print(lines[-1])
        if not (recovered and held):
            report = "\n".join(lines) + "\n" + rig.ruleset()
            if all(p.popen.poll() is None for p in peers.values()):
                raise ZenohSplitError(report)
            raise AssertionError("a peer process died\n" + report)


def _peer_main(name: str, listen: str, connect: list[str], swarm: str) -> None:
    """The peer: the payloads' Zenoh configuration, a counter at RATE_HZ, counts printed each second."""
    import os

    import zenoh

    exp = json.loads(os.environ.get("GW_HEAL_ZENOH", "{}"))
    gossip = exp.pop("gossip", True)
    session = zenoh.open(build_config(ZenohSettings(mode="peer", listen=(listen,), connect=tuple(connect),
                                                    gossip_scouting=gossip, extra=exp)))
    counts: dict[str, int] = {}
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        src = str(sample.key_expr).rsplit("/", 1)[-1]
        with lock:
            counts[src] = counts.get(src, 0) + 1

    session.declare_subscriber(f"gwheal/{swarm}/*", on_sample)
    pub = session.declare_publisher(f"gwheal/{swarm}/{name}", congestion_control=zenoh.CongestionControl.DROP,
                                    reliability=zenoh.Reliability.RELIABLE)
    print(f"READY {name}", flush=True)
    t0 = time.monotonic()
    n = 0
    next_print = t0 + 1.0
    while True:
        n += 1
        pub.put(n.to_bytes(8, "big") + BODY)
        now = time.monotonic()
        if now >= next_print:
            with lock:
                text = " ".join(f"{k}={v}" for k, v in sorted(counts.items()))
            print(f"RX {now - t0:.1f} {text}", flush=True)
            next_print += 1.0
        time.sleep(max(0.0, t0 + n / RATE_HZ - time.monotonic()))


if __name__ == "__main__":
    if len(sys.argv) != 6 or sys.argv[1] != "peer":
        raise SystemExit("usage: python -m tests.integration.test_zenoh_heal peer NAME LISTEN CONNECT SWARM")
    _peer_main(sys.argv[2], sys.argv[3], json.loads(sys.argv[4]), sys.argv[5])
