"""Alerts as a real ArduPilot passes them on (issue 17): it logs a chunked STATUSTEXT chunk by chunk and
forwards every alert out of each of its other ports, so a ground station hearing the ground link directly
and through the vehicle gets each alert twice.

- word chunks: level, track and behaviour whole in the first chunk, the position whole in the second;
- each alert's STATUSTEXT id is its own (its seq), on every link, even in one chunk;
- the assembler takes a chunk heard twice once, and the console shows an alert heard twice once."""

from __future__ import annotations

from groundlink.alerts import (
    CHUNK_LEN,
    AssembledText,
    RaisedBehaviour,
    StatusTextAssembler,
    alert_statustext_id,
    chunk_statustext,
    make_alert,
    parse_alert_text,
)
from groundlink.console import ConsoleState
from payload.tracking.ids import make_track_id


def _southern_alert(seq=7):
    tid = int(make_track_id(2, 12447443, 1))  # a boot number as the payload's clock-hybrid counter makes them
    r = RaisedBehaviour(tid, 100.0, "weaving", "worrying", 10.0, 20.0, -35.36397, 149.16043, {})
    return make_alert(r, seq=seq)


def test_word_chunks_keep_level_track_and_behaviour_in_the_first_chunk():
    a = _southern_alert()
    assert a.text == "GW WORRYING trk 2.12447443.1 weaving -35.36397,149.16043" and len(a.text) > CHUNK_LEN
    plain = chunk_statustext(a.text, 2, 5)
    assert plain[1].text == ".16043"  # cut by characters: the position split between two log lines
    words = chunk_statustext(a.text, 2, 5, word_chunks=True)
    assert [c.text.rstrip() for c in words] == ["GW WORRYING trk 2.12447443.1 weaving", "-35.36397,149.16043"]
    assert len(words[0].text) == CHUNK_LEN and len(words[1].text) < CHUNK_LEN  # the protocol's end mark
    first = parse_alert_text(words[0].text + " 0.0,0.0")  # what a device showing chunk 1 alone tells
    assert (first.level, first.track, first.behaviour) == ("worrying", "2.12447443.1", "weaving")
    asm = StatusTextAssembler()
    got = [t for c in words for t in asm.add(250, 191, c.severity, c.text, c.id, c.chunk_seq, 0.0)]
    assert len(got) == 1 and got[0].complete
    back = parse_alert_text(got[0].text)
    assert (back.lat_deg, back.lon_deg, back.behaviour) == (-35.36397, 149.16043, "weaving")
    # a word longer than a chunk is cut; short texts stay one chunk (id 0 unless always_id)
    long_word = chunk_statustext("x" * 60 + " y", 4, 9, word_chunks=True)
    assert [c.text for c in long_word] == ["x" * 50, "x" * 10 + " y"]
    assert chunk_statustext("short", 4, 9, word_chunks=True)[0].id == 0
    assert chunk_statustext("short", 4, 9, always_id=True)[0].id == 9
    # a text of exactly 50 characters with an id needs the empty chunk that ends it
    assert [c.text for c in chunk_statustext("z" * 50, 4, 9, always_id=True)] == ["z" * 50, ""]


def test_alert_ids_are_the_alerts_own():
    assert [alert_statustext_id(s) for s in (0, 1, 65534, 65535)] == [1, 2, 65535, 1]


def test_a_chunk_heard_twice_is_taken_once():
    words = chunk_statustext(_southern_alert().text, 2, 8, word_chunks=True)
    asm = StatusTextAssembler()
    out = []
    for c in (words[0], words[0], words[1], words[1]):  # direct and routed copies interleaved
        out += asm.add(250, 191, c.severity, c.text, c.id, c.chunk_seq, 0.0)
    out += asm.expire(5.0)
    complete = [t for t in out if t.complete]
    assert len(complete) >= 1 and all(t.text == complete[0].text for t in complete)
    assert not [t for t in out if not t.complete]


def test_console_shows_an_alert_heard_over_two_paths_once():
    a = _southern_alert(seq=3)
    state = ConsoleState()
    text = AssembledText(250, 191, 2, a.text, alert_statustext_id(3), 2, True)
    first = state.add_text(text, 100.0)
    again = state.add_text(text, 100.4)  # the copy ArduPilot forwarded
    assert again is first and len(state.rows()) == 1 and state.duplicates == 1
    other = state.add_text(AssembledText(250, 191, 2, a.text, alert_statustext_id(4), 2, True), 101.0)
    assert other.index == 1  # another alert (its own id) with the same words is shown
    later = state.add_text(text, 100.0 + 3600.0)
    assert later.index == 2  # an hour later the id may be reused: a new row
    unchunked = AssembledText(1, 1, 6, "PreArm: Need Position Estimate", 0, 1, True)
    state.add_text(unchunked, 5000.0)
    state.add_text(unchunked, 5000.1)
    assert len(state.rows()) == 5  # texts without an id are never merged
