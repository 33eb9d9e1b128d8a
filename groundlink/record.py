"""The ground link's record: one SQLite file (WAL) of alerts, behaviours raised and tracks' history.

Adapter layer (SQLite). What it guarantees:

- **Nothing said is lost.** An alert is inserted and committed (:meth:`Record.write_alert`) before
  anyone sends it; :meth:`Record.mark_sent` records afterwards where it went. A crash between the two
  leaves the alert in the record with ``sent = 0`` (:meth:`Record.pending_alerts`).
- **Killed at any moment, it opens again.** WAL journal (``journal_mode=WAL``): a commit is an append
  to the ``-wal`` file, readers never block the writer, and a process killed mid-transaction leaves
  a WAL whose uncommitted frames are ignored on the next open; the database always passes
  ``PRAGMA integrity_check``.
- **Durability, chosen per write.** Alert commits (and those of the behaviours they come from) run
  with ``synchronous=FULL``: the WAL
  is fsync'd at each of those commits, so a committed alert survives a power cut, not just a crash
  of the process (groundlink.alerting writes an alert and its behaviour in one such commit). Marking
  an alert sent (:meth:`Record.mark_sent`) runs with NORMAL: a power cut may lose the mark, and the
  alert is then sent again by the restarted ground link (at least once). Track history commits run
  with ``synchronous=NORMAL``: in WAL mode NORMAL is still safe against a crash of the process (the
  committed frames are in the OS's page cache and reach the file), it only skips the fsync, so a
  power cut may lose the history written since the last checkpoint or FULL commit. History comes at
  the fused-track rate (2 Hz x every track), where an fsync per commit would cost real I/O.
- **A restarted ground link carries on.** Opening an existing record checks its schema version,
  adds a row to ``runs`` and continues: alert ``seq`` numbers go on from the largest one, histories
  append. A record of a newer schema is refused (:class:`RecordError`).

Schema (version 1; ``track_id`` is the fused track id, a uint64 stored as the signed 64-bit
integer with the same bits; times ``t_s`` are the message clock, ``*_wall_s`` Unix wall time)::

    meta(key TEXT PRIMARY KEY, value TEXT)             schema_version, created_wall_s, app, + set_meta
    runs(run_id INTEGER PRIMARY KEY, started_wall_s, pid, note)
    tracks(track_id PRIMARY KEY, first_t_s, last_t_s, n_samples, closed_t_s)
    track_samples(track_id, t_s, x_m, y_m, vx_mps, vy_mps, speed_mps)   PRIMARY KEY (track_id, t_s)
    track_modes(track_id, t_s, mode)                   mode 0-8 (ERRATA 1) in force from t_s on
    behaviours(id INTEGER PRIMARY KEY, run_id, track_id, t_s, behaviour, level, x_m, y_m,
               lat_deg, lon_deg, evidence JSON, alerted 0|1, written_wall_s)
    alerts(seq INTEGER PRIMARY KEY, run_id, behaviour_id -> behaviours.id, track_id, t_s, behaviour,
           level, severity, lat_deg, lon_deg, x_m, y_m, text, written_wall_s,
           sent 0|1, sent_wall_s, delivered JSON [link...], failed JSON [[link, reason]...])
    security_events(run_id, kind, source, first_wall_s, text, detail, severity, count, updated_wall_s)
                                                       PRIMARY KEY (run_id, kind, source)

    alert_acks(seq PRIMARY KEY -> alerts.seq, run_id, who, via, peer, wall_s)
    uav_poses(uav_id, t_s, wall_s, lat_deg, lon_deg, alt_m, x_m, y_m, z_m, heading_deg, gimbal JSON)
                                                       PRIMARY KEY (uav_id, t_s, wall_s)

``alert_acks`` (issue 16): who acknowledged an alert, when (wall), through what (``via``: ``web``
with a login, ``web-nologin`` on the loopback without one) and from where (``peer``); one per alert,
the first. ``uav_poses`` (issue 16): each UAV's position as its autopilot reported it to the ground link
(GLOBAL_POSITION_INT) and its gimbal's attitude (GIMBAL_DEVICE_ATTITUDE_STATUS ``{"q": [w,x,y,z],
"flags": N}``), at most one a second per UAV; ``t_s`` is the ground link's message clock when heard (its
newest fused batch's time), for one timeline with the tracks. Both tables came after version 1 like
``security_events``.

``security_events`` (payload.security_events, issue 7): one row per (kind, source) a run refused
(forged, replayed or impersonating traffic), written when it is first told to the operator, its
``count`` of refusals brought up to date by :meth:`Record.write_security`. The table came after
version 1 and is made by ``CREATE TABLE IF NOT EXISTS`` on open: older records gain it, older
ground links ignore it.

**Decimation.** Track positions are kept at most one per ``decimate_s`` of message time per track
(default 1 s; the fused tracks come at 2 Hz); modes are kept when they change, and otherwise at most
one per ``decimate_s``, so the mode timeline is exact at its changes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import sqlite3
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundlink.alerts import RaisedBehaviour, make_alert, severity_of
from payload.security_events import SecurityEvent, SecurityReporter, process_reporter
from payload.wire.alert import Alert

__all__ = [
    "SCHEMA_VERSION",
    "AckRow",
    "AlertRow",
    "BehaviourRow",
    "Record",
    "RecordError",
    "TrackHistory",
    "TrackSummary",
]

SCHEMA_VERSION = 1
APP = "groundwatch-groundlink"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    run_id INTEGER PRIMARY KEY, started_wall_s REAL NOT NULL, pid INTEGER NOT NULL, note TEXT);
CREATE TABLE IF NOT EXISTS tracks (
    track_id INTEGER PRIMARY KEY, first_t_s REAL NOT NULL, last_t_s REAL NOT NULL,
    n_samples INTEGER NOT NULL DEFAULT 0, closed_t_s REAL);
CREATE TABLE IF NOT EXISTS track_samples (
    track_id INTEGER NOT NULL, t_s REAL NOT NULL, x_m REAL NOT NULL, y_m REAL NOT NULL,
    vx_mps REAL, vy_mps REAL, speed_mps REAL, PRIMARY KEY (track_id, t_s)) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS track_modes (
    track_id INTEGER NOT NULL, t_s REAL NOT NULL, mode INTEGER NOT NULL CHECK (mode BETWEEN 0 AND 8),
    PRIMARY KEY (track_id, t_s)) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS behaviours (
    id INTEGER PRIMARY KEY, run_id INTEGER NOT NULL, track_id INTEGER NOT NULL, t_s REAL NOT NULL,
    behaviour TEXT NOT NULL, level TEXT NOT NULL, x_m REAL NOT NULL, y_m REAL NOT NULL,
    lat_deg REAL NOT NULL, lon_deg REAL NOT NULL, evidence TEXT NOT NULL, alerted INTEGER NOT NULL,
    written_wall_s REAL NOT NULL);
CREATE INDEX IF NOT EXISTS behaviours_track ON behaviours (track_id, t_s);
CREATE TABLE IF NOT EXISTS alerts (
    seq INTEGER PRIMARY KEY, run_id INTEGER NOT NULL, behaviour_id INTEGER REFERENCES behaviours (id),
    track_id INTEGER NOT NULL, t_s REAL NOT NULL, behaviour TEXT NOT NULL, level TEXT NOT NULL,
    severity INTEGER NOT NULL, lat_deg REAL NOT NULL, lon_deg REAL NOT NULL, x_m REAL, y_m REAL,
    text TEXT NOT NULL, written_wall_s REAL NOT NULL, sent INTEGER NOT NULL DEFAULT 0,
    sent_wall_s REAL, delivered TEXT, failed TEXT);
CREATE INDEX IF NOT EXISTS alerts_track ON alerts (track_id, t_s);
CREATE TABLE IF NOT EXISTS security_events (
    run_id INTEGER NOT NULL, kind TEXT NOT NULL, source TEXT NOT NULL, first_wall_s REAL NOT NULL,
    text TEXT NOT NULL, detail TEXT NOT NULL, severity INTEGER NOT NULL, count INTEGER NOT NULL,
    updated_wall_s REAL NOT NULL, PRIMARY KEY (run_id, kind, source));
CREATE TABLE IF NOT EXISTS alert_acks (
    seq INTEGER PRIMARY KEY REFERENCES alerts (seq), run_id INTEGER NOT NULL, who TEXT NOT NULL,
    via TEXT NOT NULL, peer TEXT NOT NULL, wall_s REAL NOT NULL);
CREATE TABLE IF NOT EXISTS uav_poses (
    uav_id INTEGER NOT NULL, t_s REAL NOT NULL, wall_s REAL NOT NULL, lat_deg REAL NOT NULL,
    lon_deg REAL NOT NULL, alt_m REAL NOT NULL, x_m REAL NOT NULL, y_m REAL NOT NULL, z_m REAL NOT NULL,
    heading_deg REAL, gimbal TEXT, PRIMARY KEY (uav_id, t_s, wall_s)) WITHOUT ROWID;
"""


_INSERT_SAMPLE = "INSERT OR IGNORE INTO track_samples VALUES (?,?,?,?,?,?,?)"
_UPSERT_TRACK = (  # a track's span and count grow with its samples; a sample reopens a closed track
    "INSERT INTO tracks (track_id, first_t_s, last_t_s, n_samples) VALUES (?,?,?,?) "
    "ON CONFLICT (track_id) DO UPDATE SET first_t_s=MIN(first_t_s, excluded.first_t_s), "
    "last_t_s=MAX(last_t_s, excluded.last_t_s), n_samples=n_samples + excluded.n_samples, "
    "closed_t_s=NULL"
)


class RecordError(RuntimeError):
    """The file is not a record this code can carry on (newer schema, not a groundwatch record)."""


def _sid(track_id: int) -> int:
    """uint64 -> the signed int64 with the same bits (SQLite integers are signed 64-bit)."""
    tid = int(track_id)
    if not 0 <= tid <= 2**64 - 1:
        raise ValueError(f"track_id={track_id!r}: must be in 0..2**64-1")
    return tid - 2**64 if tid >= 2**63 else tid


def _uid(value: int) -> int:
    return value + 2**64 if value < 0 else value


def _json_default(obj: object) -> object:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, set | frozenset | tuple):
        return list(obj)
    return str(obj)


def _dumps(obj: object) -> str:
    return json.dumps(obj, default=_json_default, allow_nan=True, separators=(",", ":"))


@dataclass(frozen=True)
class TrackSummary:
    """One track of the record: message-clock span, samples kept, when it closed (None: open)."""

    track_id: int
    first_t_s: float
    last_t_s: float
    n_samples: int
    closed_t_s: float | None
    n_alerts: int


@dataclass(frozen=True)
class TrackHistory:
    """A track's decimated history: t_s (k,), x_m (k,), y_m (k,), vx_mps, vy_mps, speed_mps (k,)
    (NaN where not given) and ``mode`` (k,) the mode in force at each sample (-1 unknown)."""

    track_id: int
    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    speed_mps: np.ndarray
    mode: np.ndarray


@dataclass(frozen=True)
class BehaviourRow:
    id: int
    run_id: int
    track_id: int
    t_s: float
    behaviour: str
    level: str
    x_m: float
    y_m: float
    lat_deg: float
    lon_deg: float
    evidence: dict
    alerted: bool


@dataclass(frozen=True)
class AckRow:
    """An alert's acknowledgement: ``seq``, ``who``, ``via``, ``peer``, ``wall_s`` (module doc)."""

    seq: int
    who: str
    via: str
    peer: str
    wall_s: float


@dataclass(frozen=True)
class AlertRow:
    """An alert as recorded: the wire :class:`Alert` (``seq`` is the record's), its severity, the
    behaviour row that raised it, whether and where it was sent."""

    alert: Alert
    run_id: int
    behaviour_id: int | None
    severity: int
    x_m: float | None
    y_m: float | None
    written_wall_s: float
    sent: bool
    sent_wall_s: float | None
    delivered: list
    failed: list


class Record:
    """An open record (module doc). One writer process at a time; readers may share the file.

    ``path``: the SQLite file (created with its parent folder if missing); ``decimate_s``: message-time
    spacing of kept track samples; ``readonly``: open for reading only (report, tests: no run row is
    added, writes fail); ``note``: stored in this run's ``runs`` row.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        decimate_s: float = 1.0,
        readonly: bool = False,
        note: str = "",
        busy_timeout_s: float = 5.0,
    ):
        if not (isinstance(decimate_s, int | float) and math.isfinite(decimate_s) and decimate_s >= 0):
            raise ValueError(f"decimate_s={decimate_s!r}: must be a finite time >= 0 s")
        self.path = Path(path)
        self.decimate_s = float(decimate_s)
        self.readonly = readonly
        if readonly:
            if not self.path.exists():
                raise FileNotFoundError(f"record {self.path}: no such file")
            self._db = sqlite3.connect(
                f"{self.path.resolve().as_uri()}?mode=ro", uri=True, isolation_level=None,
                timeout=busy_timeout_s,
            )
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, isolation_level=None, timeout=busy_timeout_s)
        self._last_sample_t: dict[int, float] = {}
        self._last_mode: dict[int, tuple[float, int]] = {}
        self._security_synced: tuple[int, dict[tuple[str, str], int], float] | None = None
        try:
            self._open(note)
        except Exception:
            self._db.close()
            raise

    # --- lifecycle ---------------------------------------------------------------------------------
    def _open(self, note: str) -> None:
        db = self._db
        if self.readonly:
            version = self._schema_version()
            if version is None:
                raise RecordError(f"record {self.path}: not a groundwatch record (no meta table)")
            self._check_version(version)
            self.run_id = None
            return
        mode = db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if mode.lower() != "wal":
            raise RecordError(f"record {self.path}: journal_mode WAL refused (got {mode!r})")
        db.execute("PRAGMA synchronous=FULL")
        db.execute("PRAGMA foreign_keys=ON")
        version = self._schema_version()
        if version is not None:
            self._check_version(version)
        self._create(note)

    def _create(self, note: str) -> None:
        db = self._db
        with self._transaction(durable=True):
            for stmt in filter(None, (s.strip() for s in _SCHEMA.split(";"))):
                db.execute(stmt)
            now = time.time()
            for key, value in (("schema_version", str(SCHEMA_VERSION)), ("created_wall_s", repr(now)),
                               ("app", APP)):
                db.execute("INSERT OR IGNORE INTO meta (key, value) VALUES (?, ?)", (key, value))
            cur = db.execute(
                "INSERT INTO runs (started_wall_s, pid, note) VALUES (?, ?, ?)", (now, os.getpid(), note)
            )
            self.run_id = int(cur.lastrowid)

    def _schema_version(self) -> int | None:
        row = self._db.execute(
            "SELECT name FROM sqlite_master WHERE type='table' AND name='meta'"
        ).fetchone()
        if row is None:
            others = self._db.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
            if others:
                raise RecordError(f"record {self.path}: an SQLite file with other tables, not a record")
            return None
        row = self._db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        if row is None:
            raise RecordError(f"record {self.path}: meta table without schema_version")
        return int(row[0])

    def _check_version(self, version: int) -> None:
        if version > SCHEMA_VERSION:
            raise RecordError(
                f"record {self.path}: schema_version {version} is newer than this ground link's "
                f"{SCHEMA_VERSION}; use a newer groundwatch or a new record file"
            )

    def close(self) -> None:
        """Close the file (a clean close also checkpoints the WAL into the database)."""
        with contextlib.suppress(sqlite3.Error):
            self._db.close()

    def __enter__(self) -> Record:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextlib.contextmanager
    def _transaction(self, durable: bool) -> Iterator[sqlite3.Connection]:
        db = self._db
        if db.in_transaction:  # nested in transaction(): the outer one commits
            if durable and db.execute("PRAGMA synchronous").fetchone()[0] < 2:  # 2: FULL
                # the outer transaction will not be fsync'd, and SQLite cannot raise the level inside it
                raise RuntimeError("a durable write inside a transaction(durable=False): "
                                   "it would not be fsync'd")
            yield db
            return
        db.execute(f"PRAGMA synchronous={'FULL' if durable else 'NORMAL'}")
        db.execute("BEGIN IMMEDIATE")
        try:
            yield db
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:  # the body failed, or the COMMIT did: never leave it open
                db.execute("ROLLBACK")
            raise

    @contextlib.contextmanager
    def transaction(self, durable: bool = False) -> Iterator[None]:
        """Group several writes into one commit (e.g. every track of one fused batch)."""
        with self._transaction(durable):
            yield

    # --- meta ------------------------------------------------------------------------------------
    def meta(self) -> dict[str, str]:
        return dict(self._db.execute("SELECT key, value FROM meta"))

    def set_meta(self, key: str, value: object) -> None:
        """Store a configuration fact (e.g. ``origin`` as JSON) for the report and later runs."""
        if not isinstance(key, str) or not key or key == "schema_version":
            raise ValueError(f"key={key!r}: must be a non-empty string other than schema_version")
        with self._transaction(durable=True) as db:
            db.execute("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                       (key, value if isinstance(value, str) else _dumps(value)))

    def runs(self) -> list[dict[str, object]]:
        cur = self._db.execute("SELECT run_id, started_wall_s, pid, note FROM runs ORDER BY run_id")
        return [dict(zip(("run_id", "started_wall_s", "pid", "note"), r, strict=True)) for r in cur]

    def integrity_check(self) -> str:
        """``PRAGMA integrity_check``: 'ok' for a sound file."""
        return "; ".join(r[0] for r in self._db.execute("PRAGMA integrity_check"))

    def journal_mode(self) -> str:
        return str(self._db.execute("PRAGMA journal_mode").fetchone()[0])

    # --- behaviours and alerts ---------------------------------------------------------------------
    def write_behaviour(self, raised: RaisedBehaviour, alerted: bool) -> int:
        """Record a raised behaviour (``alerted``: whether an alert follows, False when it repeated
        one). Committed with ``synchronous=FULL`` when alerted, NORMAL for a repeat (a rule may
        raise at every sample while its condition holds). Returns its row id."""
        if not isinstance(raised, RaisedBehaviour):
            raise ValueError(f"raised={raised!r}: must be a RaisedBehaviour")
        with self._transaction(durable=bool(alerted)) as db:
            cur = db.execute(
                "INSERT INTO behaviours (run_id, track_id, t_s, behaviour, level, x_m, y_m, lat_deg, "
                "lon_deg, evidence, alerted, written_wall_s) VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                (self.run_id, _sid(raised.track_id), raised.t_s, raised.behaviour, raised.level,
                 raised.x_m, raised.y_m, raised.lat_deg, raised.lon_deg, _dumps(dict(raised.evidence)),
                 int(bool(alerted)), time.time()),
            )
            return int(cur.lastrowid)

    def write_alert(self, raised: RaisedBehaviour, behaviour_id: int | None = None) -> Alert:
        """Insert and commit (``synchronous=FULL``) the alert of ``raised`` before it is sent; returns
        the :class:`Alert` with the record's next ``seq``. Send it, then :meth:`mark_sent`."""
        draft = make_alert(raised, seq=0)  # validates before anything is written
        with self._transaction(durable=True) as db:
            cur = db.execute(
                "INSERT INTO alerts (run_id, behaviour_id, track_id, t_s, behaviour, level, severity, "
                "lat_deg, lon_deg, x_m, y_m, text, written_wall_s) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?)",
                (self.run_id, behaviour_id, _sid(draft.track_id), draft.t_s, draft.behaviour, draft.level,
                 severity_of(draft.level), draft.lat_deg, draft.lon_deg, raised.x_m, raised.y_m,
                 draft.text, time.time()),
            )
            seq = int(cur.lastrowid)
        return dataclasses.replace(draft, seq=seq)

    def mark_sent(
        self, seq: int, delivered: Sequence[str] = (), failed: Sequence[tuple[str, str]] = ()
    ) -> None:
        """Record where alert ``seq`` went: ``delivered`` links (sent = 1 when any), ``failed``
        (link, reason) pairs. Committed with ``synchronous=NORMAL`` (module doc)."""
        sent = int(bool(delivered))
        with self._transaction(durable=False) as db:  # lost in a power cut: sent again (module doc)
            cur = db.execute(
                "UPDATE alerts SET sent=?, sent_wall_s=?, delivered=?, failed=? WHERE seq=?",
                (sent, time.time(), _dumps(list(delivered)), _dumps([list(f) for f in failed]), int(seq)),
            )
            if cur.rowcount != 1:
                raise ValueError(f"seq={seq!r}: no such alert in {self.path}")

    def next_seq(self) -> int:
        """The ``seq`` the next alert will get."""
        return int(self._db.execute("SELECT COALESCE(MAX(seq), 0) + 1 FROM alerts").fetchone()[0])

    # --- track history -----------------------------------------------------------------------------
    def _last_t(self, sid: int) -> float:
        if sid not in self._last_sample_t:
            row = self._db.execute("SELECT MAX(t_s) FROM track_samples WHERE track_id=?", (sid,)).fetchone()
            self._last_sample_t[sid] = -math.inf if row[0] is None else float(row[0])
        return self._last_sample_t[sid]

    def _last_mode_of(self, sid: int) -> tuple[float, int]:
        if sid not in self._last_mode:
            row = self._db.execute(
                "SELECT t_s, mode FROM track_modes WHERE track_id=? ORDER BY t_s DESC LIMIT 1", (sid,)
            ).fetchone()
            self._last_mode[sid] = (-math.inf, -1) if row is None else (float(row[0]), int(row[1]))
        return self._last_mode[sid]

    def add_track_samples(
        self,
        track_id: int,
        t_s: np.ndarray,
        xy_m: np.ndarray,
        vel_mps: np.ndarray | None = None,
    ) -> int:
        """Append one track's samples, decimated (module doc): ``t_s`` (k,) increasing, ``xy_m`` (k, 2)
        ENU, ``vel_mps`` (k, 2) or None. Returns how many were kept. Samples not after the last kept
        one are ignored (a re-sent batch after a restart)."""
        sid = _sid(track_id)
        t = np.asarray(t_s, dtype=float).reshape(-1)
        xy = np.asarray(xy_m, dtype=float)
        if xy.shape != (t.size, 2):
            raise ValueError(f"xy_m shape {xy.shape}: expected ({t.size}, 2) for {t.size} times")
        vel = None if vel_mps is None else np.asarray(vel_mps, dtype=float)
        if vel is not None and vel.shape != (t.size, 2):
            raise ValueError(f"vel_mps shape {vel.shape}: expected ({t.size}, 2)")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(xy))):
            raise ValueError(f"track {track_id}: t_s and xy_m must be finite")
        if t.size > 1 and np.any(np.diff(t) <= 0):
            raise ValueError(f"track {track_id}: t_s must be strictly increasing")
        last = self._last_t(sid)
        rows = []
        for i in range(t.size):
            if t[i] <= last or t[i] - last < self.decimate_s:
                continue
            vx = vy = sp = None
            if vel is not None and np.all(np.isfinite(vel[i])):
                vx, vy = float(vel[i, 0]), float(vel[i, 1])
                sp = math.hypot(vx, vy)
            rows.append((sid, float(t[i]), float(xy[i, 0]), float(xy[i, 1]), vx, vy, sp))
            last = float(t[i])
        if not rows and t.size == 0:
            return 0
        with self._transaction(durable=False) as db:
            if rows:
                db.executemany(_INSERT_SAMPLE, rows)
            if t.size:
                db.execute(_UPSERT_TRACK, (sid, float(t[0]), float(t[-1]), len(rows)))
        self._last_sample_t[sid] = last
        return len(rows)

    def add_fused_batch(
        self, t_s: float, track_ids: Sequence[int], xy_m: np.ndarray, vel_mps: np.ndarray | None = None
    ) -> int:
        """Every track of one fused batch at time ``t_s``: ``track_ids`` (n,), ``xy_m`` (n, 2),
        ``vel_mps`` (n, 2) or None; one commit, one ``executemany`` per table (the same rows as
        :meth:`add_track_samples` per track; an id repeated in the batch is kept once). Returns how many
        samples were kept."""
        xy = np.asarray(xy_m, dtype=float)
        sids = [_sid(i) for i in track_ids]
        n = len(sids)
        if xy.shape != (n, 2):
            raise ValueError(f"xy_m shape {xy.shape}: expected ({n}, 2)")
        vel = None if vel_mps is None else np.asarray(vel_mps, dtype=float)
        if vel is not None and vel.shape != (n, 2):
            raise ValueError(f"vel_mps shape {vel.shape}: expected ({n}, 2)")
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"t_s={t_s!r}: must be finite")
        bad = ~np.isfinite(xy).all(axis=1)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise ValueError(f"track {int(track_ids[j])}: t_s and xy_m must be finite")
        if n == 0:
            return 0
        xs, ys = xy[:, 0].tolist(), xy[:, 1].tolist()
        if vel is None:
            vxs = vys = [None] * n
        else:
            ok = np.isfinite(vel).all(axis=1).tolist()
            vxs = [v if o else None for o, v in zip(ok, vel[:, 0].tolist(), strict=True)]
            vys = [v if o else None for o, v in zip(ok, vel[:, 1].tolist(), strict=True)]
        last_t = self._last_sample_t
        samples, upserts, kept_t = [], [], {}
        for j, sid in enumerate(sids):
            last = kept_t[sid] if sid in kept_t else self._last_t(sid)
            keep = t > last and t - last >= self.decimate_s
            if keep:
                vx, vy = vxs[j], vys[j]
                sp = None if vx is None else math.hypot(vx, vy)
                samples.append((sid, t, xs[j], ys[j], vx, vy, sp))
                kept_t[sid] = t
            upserts.append((sid, t, t, 1 if keep else 0))
        with self._transaction(durable=False) as db:
            if samples:
                db.executemany(_INSERT_SAMPLE, samples)
            db.executemany(_UPSERT_TRACK, upserts)
        last_t.update(kept_t)
        return len(samples)

    def add_modes(self, track_id: int, t_s: np.ndarray, mode: np.ndarray) -> int:
        """Append a track's modes (0-8, ERRATA 1) at times ``t_s`` (k,), as they are classified; kept
        when the mode changes or ``decimate_s`` has passed (module doc). Returns how many were kept."""
        sid = _sid(track_id)
        t = np.asarray(t_s, dtype=float).reshape(-1)
        m = np.asarray(mode).reshape(-1)
        if m.shape != t.shape:
            raise ValueError(f"mode shape {m.shape}: expected {t.shape}")
        if m.size and (m.dtype.kind not in "iu" or m.min() < 0 or m.max() > 8):
            raise ValueError(f"mode={m!r}: must be integers 0..8")
        last_t, last_m = self._last_mode_of(sid)
        rows = []
        for ti, mi in zip(t.tolist(), m.tolist(), strict=True):
            if ti <= last_t:
                continue
            if mi != last_m or ti - last_t >= self.decimate_s:
                rows.append((sid, ti, int(mi)))
                last_t, last_m = ti, int(mi)
        if rows:
            with self._transaction(durable=False) as db:
                db.executemany("INSERT OR IGNORE INTO track_modes VALUES (?,?,?)", rows)
        self._last_mode[sid] = (last_t, last_m)
        return len(rows)

    def close_track(self, track_id: int, t_s: float) -> None:
        """Mark a track ended at ``t_s`` and forget its in-memory decimation state."""
        sid = _sid(track_id)
        with self._transaction(durable=False) as db:
            db.execute("UPDATE tracks SET closed_t_s=? WHERE track_id=?", (float(t_s), sid))
        self._last_sample_t.pop(sid, None)
        self._last_mode.pop(sid, None)

    # --- queries (report, restart) -----------------------------------------------------------------
    def tracks(self) -> list[TrackSummary]:
        cur = self._db.execute(
            "SELECT t.track_id, t.first_t_s, t.last_t_s, t.n_samples, t.closed_t_s, "
            "(SELECT count(*) FROM alerts a WHERE a.track_id = t.track_id) FROM tracks t ORDER BY t.first_t_s"
        )
        return [TrackSummary(_uid(r[0]), r[1], r[2], r[3], r[4], r[5]) for r in cur]

    def track_history(self, track_id: int) -> TrackHistory:
        """The decimated history of one track, with the mode in force at each sample."""
        sid = _sid(track_id)
        rows = self._db.execute(
            "SELECT t_s, x_m, y_m, vx_mps, vy_mps, speed_mps FROM track_samples WHERE track_id=? "
            "ORDER BY t_s", (sid,)
        ).fetchall()
        a = np.array(rows, dtype=float).reshape(-1, 6)  # None -> nan
        mt, mm = self.mode_timeline(track_id)
        idx = np.searchsorted(mt, a[:, 0], side="right") - 1
        mode = np.where(idx >= 0, mm[np.clip(idx, 0, None)] if mm.size else -1, -1).astype(int)
        return TrackHistory(track_id, a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5], mode)

    def mode_timeline(self, track_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(t_s (k,), mode (k,)): each mode from its time until the next entry's."""
        rows = self._db.execute(
            "SELECT t_s, mode FROM track_modes WHERE track_id=? ORDER BY t_s", (_sid(track_id),)
        ).fetchall()
        if not rows:
            return np.zeros(0), np.zeros(0, dtype=int)
        t, m = zip(*rows, strict=True)
        return np.array(t, dtype=float), np.array(m, dtype=int)

    def behaviours(self, track_id: int | None = None) -> list[BehaviourRow]:
        q = ("SELECT id, run_id, track_id, t_s, behaviour, level, x_m, y_m, lat_deg, lon_deg, evidence, "
             "alerted FROM behaviours")
        args: tuple = ()
        if track_id is not None:
            q += " WHERE track_id=?"
            args = (_sid(track_id),)
        cur = self._db.execute(q + " ORDER BY t_s, id", args)
        return [
            BehaviourRow(r[0], r[1], _uid(r[2]), r[3], r[4], r[5], r[6], r[7], r[8], r[9], json.loads(r[10]),
                         bool(r[11]))
            for r in cur
        ]

    def alerts(self, track_id: int | None = None, pending_only: bool = False) -> list[AlertRow]:
        """Alerts in ``seq`` order (of one track; only those never marked sent)."""
        q = ("SELECT seq, run_id, behaviour_id, track_id, t_s, behaviour, level, severity, lat_deg, "
             "lon_deg, x_m, y_m, text, written_wall_s, sent, sent_wall_s, delivered, failed FROM alerts")
        where, args = [], []
        if track_id is not None:
            where.append("track_id=?")
            args.append(_sid(track_id))
        if pending_only:
            where.append("sent=0")
        if where:
            q += " WHERE " + " AND ".join(where)
        out = []
        for r in self._db.execute(q + " ORDER BY seq", args):
            alert = Alert(track_id=_uid(r[3]), t_s=r[4], behaviour=r[5], level=r[6], lat_deg=r[8],
                          lon_deg=r[9], text=r[12], seq=r[0])
            out.append(AlertRow(alert, r[1], r[2], r[7], r[10], r[11], r[13], bool(r[14]), r[15],
                                json.loads(r[16]) if r[16] else [], json.loads(r[17]) if r[17] else []))
        return out

    def pending_alerts(self) -> list[AlertRow]:
        """Alerts written but never marked sent (the process died between write and send)."""
        return self.alerts(pending_only=True)

    def alert_seqs(self) -> set[int]:
        return {int(r[0]) for r in self._db.execute("SELECT seq FROM alerts")}

    def alerted_track_ids(self) -> list[int]:
        cur = self._db.execute("SELECT track_id FROM alerts GROUP BY track_id ORDER BY MIN(seq)")
        return [_uid(r[0]) for r in cur]

    def write_security(self, events: Sequence[SecurityEvent], counts: Mapping[tuple[str, str], int]) -> int:
        """Bring this run's ``security_events`` rows up to date: one per event (a
        payload.security_events.SecurityReporter's ``events()``), with its count from ``counts``
        (``counts()``; at least 1). Call it from the record's own thread (the process loop), e.g. at
        each status line. Returns the rows written or changed."""
        now = time.time()
        n = 0
        with self._transaction(durable=True) as db:
            for e in events:
                count = max(1, int(counts.get((e.kind, e.source), 1)))
                cur = db.execute(
                    "INSERT INTO security_events (run_id, kind, source, first_wall_s, text, detail, "
                    "severity, count, updated_wall_s) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?) "
                    "ON CONFLICT (run_id, kind, source) DO UPDATE SET count = excluded.count, "
                    "updated_wall_s = excluded.updated_wall_s WHERE count != excluded.count",
                    (self.run_id, e.kind, e.source, e.wall_s, e.text, e.detail, e.severity, count, now),
                )
                n += cur.rowcount
        return n

    def sync_security(self, reporter: SecurityReporter | None = None, *, force: bool = False,
                      counts_every_s: float = 10.0) -> int:
        """:meth:`write_security` of ``reporter`` (default the process's, payload.security_events),
        cheap enough for every pass of the loop: a new event is written at once (durably), grown counts
        at most every ``counts_every_s`` of wall time (or now with ``force``, e.g. at shutdown)."""
        rep = reporter if reporter is not None else process_reporter()
        events, counts = rep.events(), rep.counts()
        last = self._security_synced
        if last is not None and counts == last[1]:
            return 0
        now = time.monotonic()
        new_events = last is None or len(events) != last[0]
        if not (force or new_events or now - last[2] >= counts_every_s):
            return 0
        self._security_synced = (len(events), counts, now)
        return self.write_security(events, counts) if events else 0

    def security_events(self) -> list[dict[str, object]]:
        """Every run's security rows, oldest first: run_id, kind, source, first_wall_s, text, detail,
        severity, count."""
        cols = ("run_id", "kind", "source", "first_wall_s", "text", "detail", "severity", "count")
        cur = self._db.execute(f"SELECT {', '.join(cols)} FROM security_events ORDER BY first_wall_s, rowid")
        return [dict(zip(cols, r, strict=True)) for r in cur]

    # --- acknowledgements and UAV poses (issue 16; tables older records lack read as empty) -----------
    def _has_table(self, name: str) -> bool:
        return self._db.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name=?",
                                (name,)).fetchone() is not None

    def acknowledge(self, seq: int, who: str, via: str, peer: str = "") -> AckRow:
        """Record that ``who`` acknowledged alert ``seq`` (durably: an operator's decision). KeyError
        for an alert not in the record; returns the existing row, unchanged, when it was acknowledged
        already (the first acknowledgement stands)."""
        if not isinstance(who, str) or not who.strip():
            raise ValueError(f"who={who!r}: an acknowledgement must be attributed")
        with self._transaction(durable=True) as db:
            if db.execute("SELECT 1 FROM alerts WHERE seq=?", (int(seq),)).fetchone() is None:
                raise KeyError(f"seq={seq!r}: no such alert in {self.path}")
            db.execute("INSERT OR IGNORE INTO alert_acks (seq, run_id, who, via, peer, wall_s) "
                       "VALUES (?,?,?,?,?,?)", (int(seq), self.run_id, who, via, peer, time.time()))
        return self.acks(int(seq))[int(seq)]

    def acks(self, seq: int | None = None) -> dict[int, AckRow]:
        """Acknowledgements by alert ``seq`` (of one alert)."""
        if not self._has_table("alert_acks"):
            return {}
        q, args = "SELECT seq, who, via, peer, wall_s FROM alert_acks", ()
        if seq is not None:
            q, args = q + " WHERE seq=?", (int(seq),)
        rows = self._db.execute(q, args)
        return {int(r[0]): AckRow(int(r[0]), r[1], r[2], r[3], float(r[4])) for r in rows}

    def add_uav_pose(self, uav_id: int, t_s: float, lat_deg: float, lon_deg: float, alt_m: float,
                     xyz_m: Sequence[float], heading_deg: float | None = None,
                     gimbal: Mapping[str, object] | None = None) -> None:
        """One UAV pose (module doc), committed with ``synchronous=NORMAL`` like the track history."""
        x, y, z = (float(v) for v in xyz_m)
        with self._transaction(durable=False) as db:
            db.execute("INSERT OR IGNORE INTO uav_poses VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                       (int(uav_id), float(t_s), time.time(), float(lat_deg), float(lon_deg), float(alt_m),
                        x, y, z, heading_deg, None if gimbal is None else _dumps(dict(gimbal))))

    def uav_poses(self) -> list[dict[str, object]]:
        """Every UAV pose, in time order: uav_id, t_s, wall_s, lat_deg, lon_deg, alt_m, x_m, y_m, z_m,
        heading_deg, gimbal (dict or None)."""
        if not self._has_table("uav_poses"):
            return []
        cols = ("uav_id", "t_s", "wall_s", "lat_deg", "lon_deg", "alt_m", "x_m", "y_m", "z_m", "heading_deg",
                "gimbal")
        out = []
        for r in self._db.execute(f"SELECT {', '.join(cols)} FROM uav_poses ORDER BY t_s, wall_s, uav_id"):
            d = dict(zip(cols, r, strict=True))
            d["gimbal"] = json.loads(d["gimbal"]) if d["gimbal"] else None
            out.append(d)
        return out

    def last_alerts(self) -> list[tuple[int, str, str, float]]:
        """(track_id, behaviour, level, t_s) of the latest alert of each (track, behaviour), for
        :meth:`groundlink.alerts.RepeatFilter.seed` after a restart."""
        cur = self._db.execute(
            "SELECT a.track_id, a.behaviour, a.level, a.t_s FROM alerts a JOIN (SELECT track_id, "
            "behaviour, MAX(seq) AS seq FROM alerts GROUP BY track_id, behaviour) l ON a.seq = l.seq "
            "ORDER BY a.seq"
        )
        return [(_uid(r[0]), r[1], r[2], float(r[3])) for r in cur]
