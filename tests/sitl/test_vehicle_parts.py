"""The emulated vehicle's pure parts: stream schedule, parameter encoding, STATUSTEXT reassembly."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from sitl._mavlink2 import mavlink
from sitl.flavours import ARDUPILOT_FLAVOUR, FIXED_WING, MULTIROTOR, PX4_FLAVOUR
from sitl.params import Param, ParamStore, default_params
from sitl.statustext_log import StatusTextLog
from sitl.streams import StreamSchedule

GROUPS = {10: ("ATTITUDE",), 6: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED")}


def _run(sched: StreamSchedule, t0: float, t1: float, tick_s: float, rng=None) -> dict[str, list[float]]:
    """Emission times per message when the loop ticks every ``tick_s`` (jittered with ``rng``)."""
    out: dict[str, list[float]] = {}
    t = t0
    while t < t1:
        for m in sched.due(t):
            out.setdefault(m, []).append(t)
        t += tick_s * (1.0 if rng is None else rng.uniform(0.2, 1.8))
    return out


def test_mean_rate_is_exact_whatever_the_tick():
    rng = np.random.default_rng(3)
    sched = StreamSchedule({"HEARTBEAT": 1.0, "ATTITUDE": 15.0})
    sent = _run(sched, 0.0, 100.0, 0.013, rng)
    assert len(sent["ATTITUDE"]) == pytest.approx(1500, abs=1)
    assert len(sent["HEARTBEAT"]) == pytest.approx(100, abs=1)


def test_precedence_override_then_group_then_base():
    sched = StreamSchedule({"HEARTBEAT": 1.0, "ATTITUDE": 2.0}, GROUPS, {10: 0.0})
    assert sched.interval_s("ATTITUDE") == 0.5 and sched.interval_s("GLOBAL_POSITION_INT") is None
    sched.set_group_rate(10, 4.0, now_s=0.0)
    sched.set_group_rate(6, 4.0, now_s=0.0)
    assert sched.interval_s("ATTITUDE") == 0.25 and sched.interval_s("LOCAL_POSITION_NED") == 0.25
    sched.set_interval("ATTITUDE", 0.1, now_s=0.0)
    sched.set_interval("LOCAL_POSITION_NED", None, now_s=0.0)
    assert sched.interval_s("ATTITUDE") == 0.1 and sched.interval_s("LOCAL_POSITION_NED") is None
    sched.reset_interval("ATTITUDE", now_s=0.0)
    assert sched.interval_s("ATTITUDE") == 0.25
    sched.set_group_rate(10, 0.0, now_s=0.0)
    assert sched.interval_s("ATTITUDE") == 0.5  # back to its base rate
    assert sched.rates_hz() == {"HEARTBEAT": 1.0, "ATTITUDE": 2.0, "GLOBAL_POSITION_INT": 4.0}


def test_a_stalled_link_restarts_instead_of_bursting():
    sched = StreamSchedule({"ATTITUDE": 10.0})
    assert sched.due(0.0) == ["ATTITUDE"]
    assert sched.due(5.0) == ["ATTITUDE"]  # 5 s late: one message, not fifty
    assert sched.due(5.05) == [] and sched.next_due_s() == pytest.approx(5.1)


def test_bad_rates_name_the_message():
    with pytest.raises(ValueError, match="ATTITUDE"):
        StreamSchedule({"ATTITUDE": -1.0})
    with pytest.raises(ValueError, match="stream_id"):
        StreamSchedule({}, GROUPS).set_group_rate(99, 1.0, 0.0)
    with pytest.raises(ValueError, match="interval_s"):
        StreamSchedule({}).set_interval("ATTITUDE", 0.0, 0.0)


def test_param_encodings_round_trip():
    ints = [Param("A8", -5, mavlink.MAV_PARAM_TYPE_INT8), Param("B32", 4001, mavlink.MAV_PARAM_TYPE_INT32),
            Param("C16", -32768, mavlink.MAV_PARAM_TYPE_INT16)]
    for bytewise in (False, True):
        store = ParamStore([Param(p.name, p.value, p.ptype) for p in ints], bytewise=bytewise)
        for p in store:
            wire = store.encode(p)
            if bytewise:  # the integer's own bytes inside the float (PX4)
                fmt = {mavlink.MAV_PARAM_TYPE_INT8: "<b", mavlink.MAV_PARAM_TYPE_INT16: "<h",
                       mavlink.MAV_PARAM_TYPE_INT32: "<i"}[p.ptype]
                size = struct.calcsize(fmt)
                assert struct.unpack(fmt, struct.pack("<f", wire)[:size])[0] == p.value
            else:  # a plain cast (ArduPilot)
                assert wire == float(p.value)
            assert store.decode(wire, p.ptype) == p.value
    px4 = ParamStore([Param("MAV_SYS_ID", 1, mavlink.MAV_PARAM_TYPE_INT32)], bytewise=True)
    wire = struct.unpack("<f", struct.pack("<i", 7))[0]
    assert px4.set_from_wire("MAV_SYS_ID", wire, mavlink.MAV_PARAM_TYPE_INT32).value == 7


def test_param_set_refuses_unknown_and_out_of_range():
    store = default_params(ARDUPILOT_FLAVOUR, FIXED_WING, sysid=3)
    assert store.get("SYSID_THISMAV").value == 3
    assert store.set_from_wire("NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32) is None
    assert store.set_from_wire("MNT1_TYPE", 300.0, mavlink.MAV_PARAM_TYPE_INT8) is None  # INT8
    assert store.get("MNT1_TYPE").value == 1
    assert store.set_from_wire("AIRSPEED_CRUISE", float("nan"), mavlink.MAV_PARAM_TYPE_REAL32) is None
    with pytest.raises(ValueError, match="duplicate"):
        ParamStore([Param("X", 1, 9), Param("X", 2, 9)], bytewise=False)
    copter = default_params(ARDUPILOT_FLAVOUR, MULTIROTOR, sysid=1)
    assert copter.get("CIRCLE_RADIUS") is not None and copter.get("AIRSPEED_CRUISE") is None
    px4 = default_params(PX4_FLAVOUR, FIXED_WING, sysid=2)
    assert px4.get("MAV_SYS_ID").value == 2 and all(len(p.name) <= 16 for p in px4)


class FakeWall:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_statustext_chunks_reassemble_per_sender_and_id():
    wall = FakeWall()
    log = StatusTextLog(timeout_s=1.0, wall=wall)
    text = "A" * 50 + "B" * 50 + "C" * 7
    assert log.add_chunk(1.0, 5, 191, 3, text[50:100], id=1, chunk_seq=1) is None
    assert log.add_chunk(1.0, 6, 191, 2, "other sender, same id", id=1, chunk_seq=0).text.startswith("other")
    assert log.add_chunk(1.1, 5, 191, 3, text[100:], id=1, chunk_seq=2) is None  # chunk 0 still missing
    rec = log.add_chunk(1.2, 5, 191, 3, text[:50], id=1, chunk_seq=0)
    assert (rec.text, rec.chunks, rec.complete, rec.t_s, rec.severity_name) == (text, 3, True, 1.2, "ERROR")
    assert log.add_chunk(2.0, 5, 191, 6, "x" * 50, id=0).complete  # id 0: complete even at 50 chars
    log.add_chunk(3.0, 5, 191, 6, "y" * 50, id=2, chunk_seq=0)
    assert log.flush(3.1) == []
    wall.t += 1.5
    (stale,) = log.flush(4.0)
    assert (stale.text, stale.complete) == ("y" * 50, False)
    assert [r.id for r in log.records()] == [1, 1, 0, 2] and log.chunks_received == 6
    assert log.wait_for(lambda r: r.id == 99, timeout_s=0.01) is None
    assert math.isfinite(log.records()[0].wall_time_s)
