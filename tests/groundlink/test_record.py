"""groundlink.record and groundlink.alerting: WAL, write-before-send, carry on after reopen, kill -9."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from groundlink.alerting import Alerter
from groundlink.alerts import RaisedBehaviour, RepeatFilter, SendResult
from groundlink.record import SCHEMA_VERSION, Record, RecordError
from payload.tracking.ids import make_track_id

ROOT = Path(__file__).resolve().parents[2]
BIG_ID = 2**64 - 5  # above 2**63: stored as a negative SQLite integer


def raised(t_s=10.0, track_id=7, level="worrying", behaviour="weaving", **ev) -> RaisedBehaviour:
    return RaisedBehaviour(track_id, t_s, behaviour, level, 100.0, 200.0, 51.35, -1.99, ev or {"n": 4})


class ListSender:
    name = "list"

    def __init__(self):
        self.got = []

    def send_alert(self, alert):
        self.got.append(alert)
        return SendResult(delivered=("gcs", "uav1"), failed=(("uav2", "tcp down"),))


class RaisingSender:
    name = "boom"

    def __init__(self, record_path: Path):
        self.record_path = record_path
        self.seen_in_db = None

    def send_alert(self, alert):
        with Record(self.record_path, readonly=True) as other:  # another connection sees it committed
            self.seen_in_db = [(r.alert.seq, r.sent) for r in other.alerts()]
        raise ConnectionError("link exploded")


def test_wal_mode_schema_version_and_meta(tmp_path):
    with Record(tmp_path / "r.db") as rec:
        assert rec.journal_mode() == "wal"
        assert rec.meta()["schema_version"] == str(SCHEMA_VERSION)
        rec.set_meta("origin", {"lat_deg": 51.35, "lon_deg": -1.99, "alt_m": 120.0})
        assert rec.integrity_check() == "ok"
    with Record(tmp_path / "r.db", readonly=True) as ro:
        assert '"alt_m":120.0' in ro.meta()["origin"]


def test_alert_is_committed_before_it_is_sent(tmp_path):
    path = tmp_path / "r.db"
    rec = Record(path)
    boom = RaisingSender(path)
    alerter = Alerter(rec, [boom])
    alert = alerter.on_raised(raised())
    assert alert is not None and alert.seq == 1
    assert boom.seen_in_db == [(1, False)]  # in the file, committed, not yet sent, while sending
    row = rec.alerts()[0]
    assert not row.sent and row.failed == [["boom", "ConnectionError: link exploded"]]
    assert [r.alert.seq for r in rec.pending_alerts()] == [1]
    rec.close()


def test_an_alert_and_its_behaviour_are_one_durable_commit_and_the_sent_mark_another(tmp_path):
    rec = Record(tmp_path / "r.db")
    statements: list[str] = []
    rec._db.set_trace_callback(statements.append)
    sender = ListSender()
    Alerter(rec, [sender]).on_raised(raised())
    rec._db.set_trace_callback(None)
    commits = [i for i, q in enumerate(statements) if q == "COMMIT"]
    assert len(commits) == 2
    first = statements[: commits[0]]
    assert "PRAGMA synchronous=FULL" in first  # fsync'd, with both rows in it
    assert any(q.startswith("INSERT INTO behaviours") for q in first)
    assert any(q.startswith("INSERT INTO alerts") for q in first)
    second = statements[commits[0] + 1: commits[1]]
    assert "PRAGMA synchronous=NORMAL" in second
    assert any(q.startswith("UPDATE alerts SET sent") for q in second)
    assert rec.alerts()[0].sent and [b.alerted for b in rec.behaviours()] == [True]
    rec.close()


@pytest.mark.parametrize("where", ["wire", "database"])
def test_an_alert_refused_by_the_wire_or_the_database_leaves_its_behaviour_recorded(tmp_path, monkeypatch,
                                                                                     where):
    import sqlite3

    import groundlink.record as record

    def refuse_text(raised, seq=0):
        raise ValueError("text: not ASCII")

    def refuse_insert(self, raised, behaviour_id=None):
        raise sqlite3.OperationalError("disk I/O error")

    if where == "wire":
        monkeypatch.setattr(record, "make_alert", refuse_text)
    else:
        monkeypatch.setattr(record.Record, "write_alert", refuse_insert)
    rec = Record(tmp_path / "r.db")
    sender = ListSender()
    with pytest.raises((ValueError, sqlite3.OperationalError)):
        Alerter(rec, [sender]).on_raised(raised())
    assert [b.alerted for b in rec.behaviours()] == [True] and rec.alerts() == [] and sender.got == []
    rec.close()


def test_a_durable_write_inside_a_non_durable_transaction_is_refused(tmp_path):
    rec = Record(tmp_path / "r.db")
    with pytest.raises(RuntimeError, match="would not be fsync'd"), rec.transaction(durable=False):
        rec.write_alert(raised())
    assert rec.alerts() == []  # rolled back
    with rec.transaction(durable=True):  # and the record is usable after it
        rec.write_alert(raised())
    assert [r.alert.seq for r in rec.alerts()] == [1]
    rec.close()


def test_sent_status_and_repeat_suppression_through_the_alerter(tmp_path):
    rec = Record(tmp_path / "r.db")
    sender = ListSender()
    alerter = Alerter(rec, [sender], RepeatFilter(interval_s=30.0))
    assert alerter.on_raised(raised(t_s=10.0, level="suspicious")) is not None
    assert alerter.on_raised(raised(t_s=12.0, level="suspicious")) is None  # a repeat
    assert alerter.on_raised(raised(t_s=13.0, level="worrying")) is not None  # raised level
    rows = rec.alerts()
    assert [(r.alert.level, r.severity, r.sent) for r in rows] == [
        ("suspicious", 4, True), ("worrying", 2, True)]
    assert rows[0].delivered == ["gcs", "uav1"] and rows[0].failed == [["uav2", "tcp down"]]
    assert [b.alerted for b in rec.behaviours()] == [True, False, True]
    assert rec.behaviours()[0].evidence == {"n": 4}
    assert [a.seq for a in sender.got] == [1, 2]
    rec.close()


def test_reopen_carries_on_seq_history_and_repeat_memory(tmp_path):
    path = tmp_path / "r.db"
    with Record(path, decimate_s=1.0) as rec:
        a1 = Alerter(rec, [ListSender()], RepeatFilter(30.0)).on_raised(raised(t_s=5.0))
        assert rec.add_track_samples(7, np.array([0.0, 0.5, 1.0, 1.5, 2.0]), np.ones((5, 2))) == 3
        assert rec.add_modes(7, np.array([0.0, 0.5, 1.0]), np.array([4, 4, 7])) == 2
    with Record(path, decimate_s=1.0) as rec:
        assert rec.run_id == 2 and [r["run_id"] for r in rec.runs()] == [1, 2]
        alerter = Alerter(rec, [ListSender()], RepeatFilter(30.0))
        assert alerter.on_raised(raised(t_s=6.0)) is None  # the previous run already said it
        a2 = alerter.on_raised(raised(t_s=6.0, track_id=8))
        assert (a1.seq, a2.seq) == (1, 2)
        # decimation resumes from the last sample kept before the restart (t = 2.0)
        assert rec.add_track_samples(7, np.array([2.0, 2.5, 3.0]), np.zeros((3, 2))) == 1
        h = rec.track_history(7)
        assert h.t_s.tolist() == [0.0, 1.0, 2.0, 3.0]
        assert h.mode.tolist() == [4, 7, 7, 7]
        assert rec.tracks()[0].n_samples == 4 and rec.tracks()[0].n_alerts == 1
        assert rec.alerted_track_ids() == [7, 8]


def test_uint64_track_ids_and_fused_batches_round_trip(tmp_path):
    swarm_id = int(make_track_id(2, 1, 9))
    with Record(tmp_path / "r.db", decimate_s=0.0) as rec:
        kept = rec.add_fused_batch(1.0, [BIG_ID, swarm_id], np.array([[1.0, 2.0], [3.0, 4.0]]),
                                   np.array([[3.0, 4.0], [0.0, 1.0]]))
        assert kept == 2
        rec.write_alert(raised(track_id=BIG_ID))
        rec.close_track(swarm_id, 5.0)
        tracks = {t.track_id: t for t in rec.tracks()}
        assert set(tracks) == {BIG_ID, swarm_id} and tracks[swarm_id].closed_t_s == 5.0
        assert rec.track_history(BIG_ID).speed_mps.tolist() == [5.0]
        assert rec.alerts(track_id=BIG_ID)[0].alert.track_id == BIG_ID


def test_fused_batches_keep_the_rows_of_per_track_samples(tmp_path):
    """add_fused_batch (one executemany per batch) keeps what add_track_samples per track keeps:
    decimation, NaN velocities, tracks appearing late, the track table's counts."""
    rng = np.random.default_rng(3)
    ids = [BIG_ID, 7, 8, 9]
    with Record(tmp_path / "a.db", decimate_s=1.0) as a, Record(tmp_path / "b.db", decimate_s=1.0) as b:
        for k in range(12):
            t = 0.5 * k
            present = [i for j, i in enumerate(ids) if k >= 2 * j]
            xy = rng.normal(size=(len(present), 2))
            vel = rng.normal(size=(len(present), 2))
            vel[rng.random(len(present)) < 0.3] = np.nan
            kept = a.add_fused_batch(t, present, xy, vel)
            assert kept == sum(b.add_track_samples(i, np.array([t]), xy[j : j + 1], vel[j : j + 1])
                               for j, i in enumerate(present))
        assert a.tracks() == b.tracks() and len(a.tracks()) == 4
        for i in ids:
            ha, hb = a.track_history(i), b.track_history(i)
            assert ha.t_s.size >= 2
            for f in ("t_s", "x_m", "y_m", "vx_mps", "vy_mps", "speed_mps"):
                np.testing.assert_array_equal(getattr(ha, f), getattr(hb, f))
        with pytest.raises(ValueError, match="track 8: t_s and xy_m must be finite"):
            a.add_fused_batch(9.0, [7, 8], np.array([[0.0, 0.0], [np.nan, 1.0]]))
        assert a.track_history(7).t_s[-1] < 9.0  # nothing of the refused batch was written


def test_bad_input_and_foreign_files_are_refused(tmp_path):
    with Record(tmp_path / "r.db") as rec:
        with pytest.raises(ValueError, match=r"xy_m shape \(3,\)"):
            rec.add_track_samples(1, np.array([0.0]), np.zeros(3))
        with pytest.raises(ValueError, match="strictly increasing"):
            rec.add_track_samples(1, np.array([1.0, 1.0]), np.zeros((2, 2)))
        with pytest.raises(ValueError, match="0..8"):
            rec.add_modes(1, np.array([0.0]), np.array([9]))
        with pytest.raises(ValueError, match="seq=99"):
            rec.mark_sent(99, ["x"])
    db = sqlite3.connect(tmp_path / "r.db")
    db.execute("UPDATE meta SET value='99' WHERE key='schema_version'")
    db.commit()
    db.close()
    with pytest.raises(RecordError, match="schema_version 99 is newer"):
        Record(tmp_path / "r.db")
    other = sqlite3.connect(tmp_path / "other.db")
    other.execute("CREATE TABLE x (a)")
    other.close()
    with pytest.raises(RecordError, match="not a record"):
        Record(tmp_path / "other.db")


def test_kill_9_at_random_moments_never_loses_a_sent_alert(tmp_path):
    rng = np.random.default_rng(20240607)
    path = tmp_path / "killed.db"
    reported: set[int] = set()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for round_ in range(10):
        proc = subprocess.Popen(
            [sys.executable, "-m", "tests.groundlink.record_writer_helper", str(path), str(round_)],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True,
        )
        try:
            assert proc.stdout.readline().startswith("RUN ")
            for _ in range(int(rng.integers(1, 25))):
                line = proc.stdout.readline()
                assert line.startswith("SENT "), line
                reported.add(int(line.split()[1]))
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
            rest = proc.stdout.read().splitlines()
            reported.update(int(ln.split()[1]) for ln in rest if ln.startswith("SENT"))
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
        with Record(path, readonly=True) as rec:
            assert rec.integrity_check() == "ok"
            seqs = rec.alert_seqs()
            assert reported <= seqs, sorted(reported - seqs)
            assert len(rec.runs()) == round_ + 1
    assert proc.returncode == -signal.SIGKILL
    with Record(path) as rec:  # and a writer carries on after all that
        assert rec.next_seq() == max(rec.alert_seqs()) + 1 > max(reported)
