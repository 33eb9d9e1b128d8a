"""groundlink.alerts: text, severity, STATUSTEXT chunking and reassembly, repeat suppression."""

from __future__ import annotations

import numpy as np
import pytest

from groundlink.alerts import (
    CHUNK_LEN,
    SEVERITY_CRITICAL,
    SEVERITY_WARNING,
    RaisedBehaviour,
    RepeatFilter,
    StatusTextAssembler,
    StatusTextIds,
    alert_text,
    chunk_statustext,
    make_alert,
    parse_alert_text,
    severity_name,
    severity_of,
    track_label,
)
from payload.tracking.ids import make_track_id
from payload.wire import decode_alert, encode_alert


def raised(level="worrying", track_id=1234, behaviour="weaving", t_s=100.0, **kw) -> RaisedBehaviour:
    base = dict(x_m=120.0, y_m=-40.0, lat_deg=51.350123, lon_deg=-1.998711, evidence={"count_27": 5})
    base.update(kw)
    return RaisedBehaviour(track_id, t_s, behaviour, level, **base)


# --- severity and text ---------------------------------------------------------------------------
def test_severity_mapping_is_warning_for_suspicious_and_critical_for_worrying():
    assert severity_of("suspicious") == SEVERITY_WARNING == 4
    assert severity_of("worrying") == SEVERITY_CRITICAL == 2
    assert severity_name(2) == "CRITICAL" and severity_name(4) == "WARNING" and severity_name(9) == "9"
    with pytest.raises(ValueError, match="level='alarming'"):
        severity_of("alarming")


def test_alert_text_names_level_track_behaviour_and_position_and_parses_back():
    text = alert_text(raised())
    assert text == "GW WORRYING trk 1234 weaving 51.35012,-1.99871"
    back = parse_alert_text(text)
    assert back is not None
    assert (back.level, back.severity, back.track, back.behaviour) == ("worrying", 2, "1234", "weaving")
    assert back.lat_deg == pytest.approx(51.35012) and back.lon_deg == pytest.approx(-1.99871)
    assert parse_alert_text("PreArm: Need Position Estimate") is None
    assert parse_alert_text("GW WORRYING trk 1 weaving 95.00000,1.00000") is None  # latitude > 90


def test_track_label_splits_swarm_ids_and_keeps_small_ids():
    tid = int(make_track_id(3, 7, 42))
    assert track_label(tid) == "3.7.42"
    assert track_label(42) == "42"
    assert track_label(2**64 - 1) == "255.16777215.4294967295"
    with pytest.raises(ValueError, match="track_id=-1"):
        track_label(-1)


def test_make_alert_is_a_valid_wire_alert():
    a = make_alert(raised(level="suspicious", track_id=int(make_track_id(1, 2, 3))), seq=9)
    assert a.seq == 9 and a.level == "suspicious" and a.text.startswith("GW SUSPICIOUS trk 1.2.3 ")
    assert decode_alert(encode_alert(a)) == a


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [("t_s", float("nan"), "t_s=nan"), ("lat_deg", 91.0, "lat_deg=91.0"),
     ("behaviour", "we aving", "behaviour="), ("level", "bad", "level='bad'"),
     ("track_id", 2**64, "track_id="), ("evidence", {1: 2}, "evidence=")],
)
def test_raised_behaviour_refuses_bad_fields(field, value, match):
    with pytest.raises(ValueError, match=match):
        raised(**{field: value})


# --- chunking ------------------------------------------------------------------------------------
def reassemble(chunks, src=(250, 191), now_s=0.0):
    asm = StatusTextAssembler(timeout_s=1.0)
    out = []
    for c in chunks:
        out += asm.add(*src, c.severity, c.text, c.id, c.chunk_seq, now_s)
    return out, asm


@pytest.mark.parametrize("n", [1, 49, 50])
def test_up_to_50_characters_is_one_message_with_id_0(n):
    chunks = chunk_statustext("x" * n, SEVERITY_WARNING, msg_id=7)
    assert [(c.id, c.chunk_seq, len(c.text)) for c in chunks] == [(0, 0, n)]


@pytest.mark.parametrize(("n", "lengths"), [(51, [50, 1]), (99, [50, 49]), (100, [50, 50, 0]),
                                             (150, [50, 50, 50, 0]), (500, [50] * 10 + [0])])
def test_longer_texts_are_chunked_with_one_id_and_a_short_last_chunk(n, lengths):
    text = "".join(chr(ord("a") + i % 26) for i in range(n))
    chunks = chunk_statustext(text, SEVERITY_CRITICAL, msg_id=513)
    assert [len(c.text) for c in chunks] == lengths
    assert {c.id for c in chunks} == {513}
    assert [c.chunk_seq for c in chunks] == list(range(len(lengths)))
    assert all(c.severity == SEVERITY_CRITICAL for c in chunks)
    assert len(chunks[-1].text) < CHUNK_LEN and all(len(c.text) == CHUNK_LEN for c in chunks[:-1])
    done, asm = reassemble(chunks)
    assert len(done) == 1 and done[0].text == text and done[0].complete and len(asm) == 0
    assert done[0].chunks == len(lengths) and done[0].id == 513


def test_reassembly_round_trip_out_of_order_and_interleaved_senders():
    rng = np.random.default_rng(11)
    asm = StatusTextAssembler(timeout_s=1.0)
    texts = {}
    frames = []
    for src_comp, mid in ((1, 5), (191, 5), (191, 6)):  # the same id from two components is two texts
        n = int(rng.integers(51, 260))
        text = "".join(chr(c) for c in rng.integers(0x20, 0x7F, n))
        texts[(src_comp, mid)] = text
        frames += [(src_comp, c) for c in chunk_statustext(text, 3, mid)]
    order = rng.permutation(len(frames))
    done = []
    for i in order:
        comp, c = frames[i]
        done += asm.add(9, comp, c.severity, c.text, c.id, c.chunk_seq, now_s=0.1)
    assert {(d.src_component, d.id): d.text for d in done} == texts
    assert all(d.complete for d in done) and len(asm) == 0


def test_missing_chunk_times_out_incomplete_after_one_second():
    chunks = chunk_statustext("y" * 120, SEVERITY_WARNING, msg_id=3)
    asm = StatusTextAssembler(timeout_s=1.0)
    assert asm.add(1, 1, 4, chunks[0].text, 3, 0, now_s=10.0) == []
    assert asm.add(1, 1, 4, chunks[2].text, 3, 2, now_s=10.2) == []
    assert asm.expire(10.9) == []
    late = asm.expire(11.0)
    assert len(late) == 1 and not late[0].complete and late[0].text == "y" * 50 + "..." + "y" * 20


def test_chunking_refuses_non_ascii_long_texts_without_id_and_bad_severity():
    with pytest.raises(ValueError, match="not printable ASCII"):
        chunk_statustext("caf\u00e9", 4, 1)
    with pytest.raises(ValueError, match="msg_id=0"):
        chunk_statustext("z" * 60, 4, 0)
    with pytest.raises(ValueError, match="severity=8"):
        chunk_statustext("z", 8, 1)
    with pytest.raises(ValueError, match="501 characters"):
        chunk_statustext("z" * 501, 4, 1)


def test_statustext_ids_are_never_zero_and_wrap():
    ids = StatusTextIds(start=65534)
    assert [ids.next() for _ in range(4)] == [65534, 65535, 1, 2]


# --- repeat suppression --------------------------------------------------------------------------
def test_repeat_within_interval_is_suppressed_on_the_message_clock():
    f = RepeatFilter(interval_s=30.0)
    assert f.admit(7, "weaving", "suspicious", 100.0)
    assert not f.admit(7, "weaving", "suspicious", 110.0)
    assert not f.admit(7, "weaving", "suspicious", 129.9)
    assert f.admit(7, "weaving", "suspicious", 130.0)  # 30 s after the last one *sent*
    assert f.admit(8, "weaving", "suspicious", 131.0)  # another track
    assert f.admit(7, "u_turn", "suspicious", 131.0)  # another behaviour
    assert f.suppressed == 2


def test_raised_level_is_sent_at_once_and_lower_level_is_not():
    f = RepeatFilter(interval_s=30.0)
    assert f.admit(7, "weaving", "suspicious", 0.0)
    assert f.admit(7, "weaving", "worrying", 1.0)
    assert not f.admit(7, "weaving", "worrying", 2.0)
    assert not f.admit(7, "weaving", "suspicious", 3.0)
    assert f.admit(7, "weaving", "suspicious", 31.0)


def test_clock_going_back_beyond_the_interval_counts_as_passed_and_seed_restores():
    f = RepeatFilter(interval_s=30.0)
    f.seed(7, "weaving", "worrying", 500.0)
    assert not f.would_admit(7, "weaving", "worrying", 510.0)
    assert not f.admit(7, "weaving", "worrying", 490.0)  # reordered a little: still a repeat
    assert f.admit(7, "weaving", "worrying", 5.0)  # replay restarted the clock
    f.forget_track(7)
    assert len(f) == 0 and f.admit(7, "weaving", "suspicious", 6.0)
    assert f.prune(36.0) == 1 and len(f) == 0
    with pytest.raises(ValueError, match="interval_s=-1"):
        RepeatFilter(-1)
