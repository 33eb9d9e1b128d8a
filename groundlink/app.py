"""The ground link process (``groundwatch-groundlink run``): fused tracks in, behaviours live, alerts out.

One loop on one thread (zenoh callbacks only queue, payload.adapters.zenoh_bus):

1. **Input.** Every UAV's fused tracks (``groundwatch/<swarm>/uav/*/tracks/fused``,
   :class:`~payload.wire.TrackBatch`), decoded and checked against their key; a bad message is
   refused and counted by reason, never a crash.
2. **One ground picture.** The fused track ids are global (payload.tracking.track_fusion: every UAV
   gives the same vehicle the same id), so the same id from several UAVs is one vehicle. Per track
   the estimates are kept in time order and an estimate not after the track's newest one (the same
   (id, t) from another UAV, or a late one) is a duplicate, counted and dropped. Duplicates are
   found from the batch's header and ids (groundlink.adapters.zenoh_in ``peek_fused``) and dropped
   before decoding: their records are never decoded nor validated, a batch of duplicates only is
   just counted, and of the others only the new estimates are decoded (``select_records``).
3. **The chain, online on the message clock** (groundlink.chain ``live_steps``: the tracks of one
   batch stepped together, those due to decide decided in one batched run): fixed-lag smoothing
   of the fused estimates, modes, mode strings, behaviour rules and alert extraction at each
   (track, behaviour)'s first appearance, decided once the profile's decision lag has passed, at a
   cost per estimate independent of the track's age. The modes of the samples it decides come back
   with the alerts and go to the record's mode timeline. Time is the messages' ``t_s``, never the
   wall clock.
4. **Track end.** A track without an estimate for ``tracks.timeout_s`` of message time (against the
   newest message time seen) is flushed through the chain (its last samples decided), closed in the
   record, then forgotten. A batch older than that is late (refused, ``time_backwards``; duplicates
   if every track in it has had a newer estimate from another UAV), unless
   several come in increasing time: the message clock restarted, every track is closed and the
   picture starts again.
5. **Alerts** (groundlink.alerting.Alerter): repeats suppressed (groundlink.alerts.RepeatFilter),
   the alert written and committed to the record, then sent as STATUSTEXT to the GCS links and every
   UAV's autopilot (groundlink.adapters.mavlink_out) and published on Zenoh as the structured Alert
   (groundlink.adapters.zenoh_alerts). With ``mavlink.roi``, the UAV that last published the
   vehicle (if it is one of ``mavlink.uavs``) is told to point its gimbal at it
   (MAV_CMD_DO_SET_ROI_LOCATION) for alerts of ``mavlink.roi_level`` or above.
6. **Record** (groundlink.record, SQLite WAL): the alerts and behaviours, every track's history
   decimated to ``record.decimate_s`` and its mode timeline (for the report's map and timelines).
   A restarted ground link opens the same record and carries on: the repeat filter is seeded from
   the record's alerts, alerts written but never marked sent are sent again, and ``seq`` continues.

Health: ``READY=1`` (sd_notify, payload.adapters.sd_notify) and a ``READY`` log line once the
record, bus, subscription and MAVLink links are up; ``WATCHDOG=1`` from the loop; a status line with
the counters every ``process.status_interval_s`` (also ``STATUS=``). SIGTERM/SIGINT stop the loop.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pymap3d

from groundlink.adapters.mavlink_out import MavlinkOut
from groundlink.adapters.zenoh_alerts import ZenohAlerts
from groundlink.adapters.zenoh_in import FusedHead, FusedTracksIn, decode_fused, peek_fused, select_records
from groundlink.alerting import Alerter
from groundlink.alerts import LEVEL_RANK, RaisedBehaviour, RepeatFilter
from groundlink.chain import Alert as ChainAlert
from groundlink.chain import Decided, LiveConfig, LiveTrack, live_flushes, live_steps
from groundlink.config import Config, ConfigError, load_config
from groundlink.record import Record
from payload import keys, wire
from payload.adapters.blas_threads import limit_blas_threads
from payload.adapters.sd_notify import Notifier
from payload.adapters.service_pace import ServicePace
from payload.adapters.zenoh_bus import PLAIN_WARNING, Bus
from payload.config import set_flag_overrides
from payload.security_events import process_reporter

__all__ = ["Counters", "GroundLinkApp", "main", "setup_logging"]

LOGGER_NAME = "groundlink.app"
ROOT_LOGGER = "groundlink"
LOOP_WAIT_S = 0.05  # longest sleep of the loop
STEP_BUDGET_S = 1.0  # wall time of one pass over the queued batches (watchdog, status between passes)
CLOCK_RESET_BATCHES = 5  # consecutive batches far in the past that mean the message clock restarted
RX_CAPACITY = 8192  # fused batches queued (2 UAVs x 2 Hz: more than half an hour of stall)
EXIT_OK, EXIT_FAILURE, EXIT_CONFIG = 0, 1, 2
_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}


@dataclass
class Counters:
    """The process's counters (status line); refusals and errors by reason."""

    batches: int = 0
    estimates: int = 0
    duplicates: int = 0
    tracks_opened: int = 0
    tracks_closed: int = 0
    raised: int = 0
    alerts: int = 0
    roi_sent: int = 0
    resent: int = 0

    def __post_init__(self) -> None:
        self.refused: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()


@dataclass
class _Track:
    live: LiveTrack
    last_t_s: float
    seen_by: int  # the UAV that published its newest estimate
    since_modes: int = 0  # estimates since its modes were last recorded
    modes_t: list[np.ndarray] = field(default_factory=list)  # decided samples not yet recorded ...
    modes_m: list[np.ndarray] = field(default_factory=list)  # ... and their modes

    def add_decided(self, decided: Decided) -> None:
        if len(decided):
            self.modes_t.append(decided.t_s)
            self.modes_m.append(decided.modes)


def _summary(c: Counter[str]) -> str:
    items = sorted((k, v) for k, v in c.items() if v)
    return ",".join(f"{k}={v}" for k, v in items) if items else "0"


class GroundLinkApp:
    """The ground link loop (module doc). Build, then :meth:`run` (returns the exit code); or, in
    tests, :meth:`start`, :meth:`on_sample` / :meth:`step`, :meth:`shutdown`.

    Args:
        config: the validated configuration.
        notifier: sd_notify sender (default from the environment).
        logger: default ``logging.getLogger("groundlink.app")``.
        wall: monotonic wall clock (status, watchdog only; never in the algorithms).
        use_bus: open the Zenoh bus (False: inputs only through :meth:`on_sample`, no Zenoh alerts).
    """

    def __init__(
        self,
        config: Config,
        *,
        notifier: Notifier | None = None,
        logger: logging.Logger | None = None,
        wall: Callable[[], float] = time.monotonic,
        use_bus: bool = True,
    ):
        self.config = config
        self.road_map = None  # the [map] RoadMap (payload.adapters.road_map), set by the CLI; unused yet
        self.log = logger if logger is not None else logging.getLogger(LOGGER_NAME)
        self.notifier = notifier if notifier is not None else Notifier()
        self.wall = wall
        self.use_bus = use_bus
        self.swarm = config.swarm.name
        self.live_config: LiveConfig = config.recognition.live_config()
        self.counters = Counters()
        self.tracks: dict[int, _Track] = {}
        self.t_latest_s: float | None = None
        self.record: Record | None = None
        self.bus: Bus | None = None
        self.mavlink: MavlinkOut | None = None
        self.alerter: Alerter | None = None
        self.web = None  # the operator view (groundlink.web.view.WebView) with [web] enabled
        self._stop = threading.Event()
        self._logged: dict[str, float] = {}
        self._backlog_dropped = 0  # the backlog drops already told (_watch_backlog)
        self._pace = ServicePace(self.notifier, self.wall, self.config.process.status_interval_s,
                                 self.log)
        self._behind: list[float] = []
        self._modes_every = max(1, self.live_config.history // 2)
        self._roi_rank = LEVEL_RANK[config.mavlink.roi_level]
        self._uav_sysids = {u.sysid for u in config.mavlink.uavs}

    # ------------------------------------------------------------------------------- lifecycle

    def request_stop(self, *_: object) -> None:
        """Ask the loop to stop (safe from a signal handler)."""
        self._stop.set()

    def run(self) -> int:
        """Start, loop until :meth:`request_stop`, shut down. 0 on a clean stop, 1 if start-up failed."""
        try:
            self.start()
        except Exception as exc:  # start-up failures end the process: systemd restarts it
            self.log.error("start-up failed: %s", exc)
            self.shutdown()
            return EXIT_FAILURE
        try:
            self._loop()
        finally:
            self.shutdown()
        return EXIT_OK

    def start(self) -> None:
        """Open the record, the MAVLink links, the bus and the subscription; send what a previous run
        wrote but never sent; then READY."""
        cfg = self.config
        self.log.info("%s", limit_blas_threads())  # no spinning BLAS pool (payload.adapters.blas_threads)
        self.record = Record(cfg.record.path, decimate_s=cfg.record.decimate_s, note=f"pid {os.getpid()}")
        self.mavlink = MavlinkOut(cfg.mavlink.out_config()).start()
        senders: list[Any] = [self.mavlink]
        if self.use_bus:
            self.bus = Bus(cfg.zenoh.settings(self.swarm)).open()
            if self.bus.settings.is_plain:
                self.log.warning(PLAIN_WARNING)
            self.rx = FusedTracksIn(self.bus, self.swarm, RX_CAPACITY,
                                    max_bytes=cfg.tracks.max_backlog_mb * 2**20)
            if cfg.alerts.zenoh:
                senders.append(ZenohAlerts(self.bus, self.swarm))
        self.alerter = Alerter(self.record, senders, RepeatFilter(cfg.alerts.repeat_interval_s))
        if cfg.web.enabled or cfg.foxglove.enabled:
            from groundlink.web.view import start_view  # aiohttp, foxglove only when a view is on

            self.web = start_view(cfg, self.mavlink, self.log)
        pending = self.alerter.resend_pending()
        self.counters.resent = len(pending)
        if pending:
            self.log.warning("re-sent %d alert(s) a previous run wrote but never sent: seq %s",
                             len(pending), [a.seq for a in pending])
        z = cfg.zenoh
        self.log.info(
            "READY swarm=%s record=%s next_seq=%d runs=%d zid=%s zenoh=%s listen=%s connect=%s "
            "gcs=%s uavs=%s web=%s foxglove=%s",
            self.swarm, cfg.record.path, self.record.next_seq(), len(self.record.runs()),
            self.bus.zid() if self.bus is not None else "-", z.mode, list(z.listen), list(z.connect),
            list(cfg.mavlink.gcs_urls), [u.sysid for u in cfg.mavlink.uavs],
            (self.web.server.url or "-") if self.web is not None else "-",
            self.web.foxglove.url if self.web is not None and self.web.foxglove is not None else "-",
        )
        self.notifier.ready(f"swarm {self.swarm}: listening for fused tracks")

    def shutdown(self) -> None:
        self.notifier.stopping()
        if self.web is not None:
            self.web.stop()
            self.web = None
        for name, closer in (("bus", self.bus), ("mavlink", self.mavlink)):
            if closer is None:
                continue
            try:
                closer.close() if name == "bus" else closer.stop()  # type: ignore[union-attr]
            except Exception as exc:  # never let a close hide the exit
                self.log.warning("closing the %s: %s", name, exc)
        self.bus = self.mavlink = None
        if self.record is not None:
            self.log.info("stopped: %s", self.status_line())
            self.record.sync_security(force=True)
            self.record.close()
            self.record = None
        self.notifier.close()

    # ------------------------------------------------------------------------------- the loop

    def _loop(self) -> None:
        assert self.bus is not None
        self._pace.start()
        while not self._stop.is_set():
            self.bus.wait(LOOP_WAIT_S)
            self.step()
            if self.web is not None:
                self.web.service(self.record)  # acknowledgements asked in the page, UAV poses
            if self.record is not None:
                self.record.sync_security()  # security reports into the record (payload.security_events)
            self._pace.tick(self.status_line)

    def step(self) -> int:
        """One pass over the queued fused batches, for at most STEP_BUDGET_S of wall time (so that the
        watchdog and the status line keep their pace however busy the chain is); returns how many."""
        if self.bus is None:
            return 0
        start, n = self.wall(), 0
        while self.wall() - start < STEP_BUDGET_S:
            samples = self.rx.drain(1)
            if not samples:
                break
            self.on_sample(samples[0].key, samples[0].payload)
            n += 1
        self._watch_backlog()
        return n

    def _watch_backlog(self) -> None:
        """Say (at most once per status interval) that fused batches were dropped from a full backlog."""
        dropped = self.rx.dropped
        if dropped > self._backlog_dropped:
            self._warn_once_per(
                "backlog", "behind: %d fused batch(es) dropped from the backlog so far, oldest first "
                "(over tracks.max_backlog_mb=%d or %d batches); %d queued", dropped,
                self.config.tracks.max_backlog_mb, RX_CAPACITY, len(self.rx.rx))
            self._backlog_dropped = dropped

    # ------------------------------------------------------------------------------- input

    def _warn_once_per(self, key: str, msg: str, *args: object) -> None:
        now = self.wall()
        if now - self._logged.get(key, -1e18) >= self.config.process.status_interval_s:
            self._logged[key] = now
            self.log.warning(msg, *args)

    def _refuse(self, reason: str, detail: str) -> None:
        self.counters.refused[reason] += 1
        self._warn_once_per(f"refused:{reason}", "fused tracks refused (%s): %s", reason, detail)

    def _error(self, what: str, exc: BaseException) -> None:
        self.counters.errors[what] += 1
        self._warn_once_per(f"error:{what}", "%s failed: %s: %s", what, type(exc).__name__, exc)

    def on_sample(self, key: str, payload: bytes) -> None:
        """One received sample: decode, check, take its tracks into the picture, close stale tracks
        (duplicates dropped before decoding, module doc step 2)."""
        c = self.counters
        head = peek_fused(key, payload, self.swarm)
        dup = None if head is None else self._duplicate_rows(head)
        n_dup = 0 if dup is None else int(dup.sum())
        if n_dup and n_dup == dup.size:  # duplicates only: what on_batch would count, nothing else
            c.batches += 1
            c.duplicates += n_dup
            self._behind = []
            self.close_stale()
            return
        if n_dup:
            payload = select_records(payload, np.flatnonzero(~dup))
        try:
            msg = decode_fused(key, payload, self.swarm)
        except (wire.WireError, keys.KeySpaceError) as err:
            self._refuse(str(err.reason), f"{key}: {err}")
            return
        c.duplicates += n_dup
        try:
            self.on_batch(msg)
        except Exception as exc:  # noqa: BLE001 -- one bad batch must not stop the ground link
            self._error("batch", exc)

    def _duplicate_rows(self, head: FusedHead) -> np.ndarray | None:
        """(n,) bool: the estimates of the batch not after their track's newest one (what
        :meth:`on_batch` counts as duplicates); None for an empty or late batch (on_batch decides)."""
        t = head.t_s
        if (not len(head.track_id) or self.t_latest_s is None
                or t < self.t_latest_s - self.config.tracks.timeout_s):
            return None
        return self._not_newer(head.track_id, t)

    def _not_newer(self, track_ids: np.ndarray, t_s: float) -> np.ndarray:
        """(n,) bool: an estimate at ``t_s`` of each of ``track_ids`` would not be after its open track's
        newest one (a duplicate); False for a track not open."""
        tracks = self.tracks
        return np.array([tid in tracks and t_s <= tracks[tid].last_t_s for tid in track_ids.tolist()],
                        dtype=bool)

    def on_batch(self, batch: wire.TrackBatch) -> None:
        """The tracks of one fused batch (module doc, steps 2-6)."""
        c = self.counters
        t = float(batch.t_s)
        if self.t_latest_s is not None and t < self.t_latest_s - self.config.tracks.timeout_s:
            if not self._clock_went_back(batch):
                return
        else:
            self._behind = []
        c.batches += 1
        if self.t_latest_s is None or t > self.t_latest_s:
            self.t_latest_s = t
        kept: list[int] = []
        rows: list[int] = []
        taken: list[tuple[int, _Track]] = []
        for j, tid_raw in enumerate(batch.track_id.tolist()):
            tid = int(tid_raw)
            tr = self.tracks.get(tid)
            if tr is not None and t <= tr.last_t_s:
                c.duplicates += 1  # the same (id, t) from another UAV, or a late estimate
                continue
            if tr is None:
                if len(self.tracks) >= self.config.tracks.max_tracks:
                    self._refuse("too_many_tracks", f"track {tid}: {len(self.tracks)} tracks held already")
                    continue
                tr = self.tracks[tid] = _Track(LiveTrack(str(tid)), t, batch.uav_id)
                c.tracks_opened += 1
            c.estimates += 1
            tr.last_t_s, tr.seen_by = t, batch.uav_id
            rows.append(j)
            taken.append((tid, tr))
        if rows:
            idx = np.array(rows)
            # the batch's tracks stepped together: one batched chain run across those due to decide
            results, errors = live_steps([tr.live for _, tr in taken], t, batch.state[idx],
                                         batch.covariance[idx], self.live_config)
            stepped = zip(rows, taken, results, strict=True)
            for b, (j, (tid, tr), (live, alerts, decided)) in enumerate(stepped):
                if b in errors:
                    self._error("chain", errors[b])
                    continue
                tr.live = live
                kept.append(j)
                tr.add_decided(decided)
                if self.web is not None and len(decided):
                    self.web.on_decided(tid, decided.t_s, decided.modes)
                for a in alerts:
                    self._raise(tid, a, tr.seen_by)
                tr.since_modes += 1
                if tr.since_modes >= self._modes_every:
                    self._record_modes(tid, tr, final=False)
        if kept and self.record is not None:
            idx = np.array(kept)
            st = batch.state[idx]
            try:
                self.record.add_fused_batch(t, batch.track_id[idx].tolist(), st[:, [0, 3]], st[:, [1, 4]])
            except Exception as exc:  # noqa: BLE001 -- the history is not worth stopping the alerts for
                self._error("record_history", exc)
        if kept and self.web is not None:
            self.web.on_tracks(t, batch.track_id[np.array(kept)], batch.state[np.array(kept)][:, [0, 3]])
        self.close_stale()

    def _clock_went_back(self, batch: wire.TrackBatch) -> bool:
        """A batch older than every open track's time-out: a late one (refused, ``time_backwards``;
        counted as duplicates instead when every track in it is open and has had an estimate at or
        after its time from another UAV, so that nothing in it is lost), or the message clock restarted
        (a replay, a restarted simulation) once CLOCK_RESET_BATCHES such batches in increasing time
        have come: then every track is closed and the picture starts again from this time. True when
        the batch is to be taken."""
        t = float(batch.t_s)
        if self._behind and t <= self._behind[-1]:
            self._behind = []
        self._behind.append(t)
        if len(self._behind) < CLOCK_RESET_BATCHES:
            if self._not_newer(batch.track_id, t).all():
                # a late UAV's picture of tracks others have given since: nothing in it is new
                self.counters.batches += 1
                self.counters.duplicates += len(batch.track_id)
                return False
            self._refuse("time_backwards", f"uav {batch.uav_id} batch at t_s={t:.3f}, "
                         f"more than tracks.timeout_s before {self.t_latest_s:.3f}")
            return False
        self.log.warning("message clock went back from t_s=%.3f to %.3f: %d track(s) closed, starting again",
                         self.t_latest_s, t, len(self.tracks))
        self.close_stale(everything=True)
        self.t_latest_s, self._behind = None, []
        return True

    def close_stale(self, everything: bool = False) -> list[int]:
        """Close the tracks without an estimate for ``tracks.timeout_s`` of message time (module doc),
        or ``everything``."""
        if self.t_latest_s is None:
            return []
        limit = self.t_latest_s - self.config.tracks.timeout_s
        stale = [tid for tid, tr in self.tracks.items() if everything or tr.last_t_s < limit]
        if not stale:
            return stale
        closing = [self.tracks.pop(tid) for tid in stale]
        results, errors = live_flushes([tr.live for tr in closing], self.live_config)
        for b, (tid, tr, (live, alerts, decided)) in enumerate(zip(stale, closing, results, strict=True)):
            if b in errors:
                self._error("chain", errors[b])
                alerts = []
            else:
                tr.live = live
                tr.add_decided(decided)
            for a in alerts:
                self._raise(tid, a, tr.seen_by)
            self._record_modes(tid, tr, final=True)
            if self.record is not None:
                try:
                    self.record.close_track(tid, tr.last_t_s)
                except Exception as exc:  # noqa: BLE001
                    self._error("record_close", exc)
            self.counters.tracks_closed += 1
        if self.web is not None:
            self.web.on_closed(stale)
        if stale and self.alerter is not None:
            self.alerter.repeat.prune(self.t_latest_s)
        return stale

    def _record_modes(self, track_id: int, tr: _Track, final: bool) -> None:
        """The modes of a track's decided samples, as the chain decided them (live_steps / live_flushes
        return them), into the record's mode timeline once per half a history of estimates (and at the
        end): a few record transactions per track, no recognition of its own."""
        tr.since_modes = 0
        if not tr.modes_t:
            return
        t = np.concatenate(tr.modes_t)
        m = np.concatenate(tr.modes_m)
        tr.modes_t, tr.modes_m = [], []
        if self.record is None:
            return
        try:
            sel = m >= 0
            self.record.add_modes(track_id, t[sel], m[sel].astype(np.int64))
        except Exception as exc:  # noqa: BLE001 -- the mode timeline is not worth stopping the alerts for
            self._error("record_modes", exc)

    # ------------------------------------------------------------------------------- alerts

    def _raise(self, track_id: int, a: ChainAlert, seen_by: int | None) -> None:
        o = self.config.origin
        lat, lon, _ = pymap3d.enu2geodetic(a.x_m, a.y_m, 0.0, o.lat_deg, o.lon_deg, o.alt_m)
        self.counters.raised += 1
        try:
            raised = RaisedBehaviour(track_id, a.t_s, a.behaviour, a.level, a.x_m, a.y_m, float(lat),
                                     float(lon), dict(a.evidence))
            assert self.alerter is not None
            alert = self.alerter.on_raised(raised)
        except Exception as exc:  # noqa: BLE001 -- counted and logged; the loop goes on
            self._error("alert", exc)
            return
        if alert is None:
            return
        self.counters.alerts += 1
        self.log.warning("ALERT seq=%d %s (t_s=%.1f)", alert.seq, alert.text, alert.t_s)
        if self.web is not None:
            self.web.on_alert(alert, raised.evidence)
        uav = seen_by
        if (self.config.mavlink.roi and LEVEL_RANK[alert.level] >= self._roi_rank and uav in self._uav_sysids
                and self.mavlink is not None):
            try:
                self.mavlink.send_roi(uav, alert.lat_deg, alert.lon_deg, o.alt_m)
                self.counters.roi_sent += 1
                self.log.info("ROI: uav %d told to point its gimbal at track %d", uav, track_id)
            except Exception as exc:  # noqa: BLE001
                self._error("roi", exc)

    # ------------------------------------------------------------------------------- health

    def status_line(self) -> str:
        """One line of counters: batches in, refused by reason, tracks, alerts, links."""
        c = self.counters
        bus = self.bus.stats() if self.bus is not None and self.bus.is_open else {"dropped": 0, "queued": 0}
        al = self.alerter
        links = self.mavlink.link_states() if self.mavlink is not None else {}
        t_last = "-" if self.t_latest_s is None else f"{self.t_latest_s:.3f}"
        return (
            f"swarm={self.swarm} t_last={t_last} batches_in={c.batches} estimates={c.estimates} "
            f"duplicates={c.duplicates} refused={_summary(c.refused)} tracks_open={len(self.tracks)} "
            f"tracks_opened={c.tracks_opened} tracks_closed={c.tracks_closed} raised={c.raised} "
            f"alerts={c.alerts} suppressed={al.repeat.suppressed if al else 0} "
            f"send_failures={al.send_failures if al else 0} resent={c.resent} roi={c.roi_sent} "
            f"links_up={sum(links.values())}/{len(links)} zenoh_queued={bus.get('queued', 0)} "
            f"zenoh_dropped={bus['dropped']} errors={_summary(c.errors)} "
            f"loop_max_ms={1e3 * self._pace.loop_max_s:.0f} security={process_reporter().totals()}"
        )


# ----------------------------------------------------------------------------------- command line


class _JournalFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return f"<{_PRIORITY.get(record.levelno, 6)}>" + super().format(record).replace("\n", " | ")


def setup_logging(level: str = "info", stream=None) -> logging.Logger:
    """Lines on stdout (``<N>`` journal priorities under systemd, as payload.logs), for every
    ``groundlink.*`` logger; returns the process logger."""
    logger = logging.getLogger(ROOT_LOGGER)
    logger.handlers.clear()
    logger.propagate = False
    handler = logging.StreamHandler(stream if stream is not None else sys.stdout)
    if os.environ.get("JOURNAL_STREAM"):
        handler.setFormatter(_JournalFormatter("%(message)s"))
    else:
        fmt = "%(asctime)s.%(msecs)03d %(levelname)s %(message)s"
        handler.setFormatter(logging.Formatter(fmt, "%H:%M:%S"))
    logger.addHandler(handler)
    logger.setLevel(level.upper())
    return logging.getLogger(LOGGER_NAME)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="groundwatch-groundlink run",
        description="groundwatch ground link: fused tracks in, behaviours, STATUSTEXT and Zenoh alerts out.",
    )
    ap.add_argument("--config", metavar="FILE", help="TOML configuration (systemd/groundlink.example.toml)")
    ap.add_argument("--record", metavar="DB", help="record.path, the SQLite record")
    ap.add_argument("--swarm", metavar="NAME", help="swarm.name")
    ap.add_argument("--zenoh-listen", action="append", metavar="EP", help="zenoh.listen endpoint (repeat)")
    ap.add_argument("--zenoh-connect", action="append", metavar="EP", help="zenoh.connect endpoint (repeat)")
    ap.add_argument("--gcs", action="append", metavar="URL", help="mavlink.gcs_urls entry (repeat)")
    ap.add_argument("--log-level", choices=("debug", "info", "warning", "error"), help="process.log_level")
    ap.add_argument("--status-interval", type=float, metavar="S", help="process.status_interval_s")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="any field, VALUE in TOML syntax (repeat)")
    ap.add_argument("--check", action="store_true", help="validate the configuration and exit")
    return ap


def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """``{"section.field": value}`` from the parsed flags (ConfigError for a malformed ``--set``)."""
    out = set_flag_overrides(args.set)
    simple = {
        "record.path": args.record, "swarm.name": args.swarm, "zenoh.listen": args.zenoh_listen,
        "zenoh.connect": args.zenoh_connect, "mavlink.gcs_urls": args.gcs,
        "process.log_level": args.log_level, "process.status_interval_s": args.status_interval,
    }
    out.update({k: v for k, v in simple.items() if v is not None})
    return out


def main(argv: list[str] | None = None) -> int:
    """``groundwatch-groundlink run [flags]``. Exit status: 0 after a clean stop or a good ``--check``;
    2 a refused configuration (field: value: reason); 1 a start-up failure (systemd restarts)."""
    args = _parser().parse_args(argv)
    try:
        config = load_config(args.config, overrides_from_args(args))
        road_map = config.map.load(config.origin)  # read, placed and checked now: refused at start
    except ConfigError as err:
        print(f"groundwatch-groundlink: configuration refused: {err}", file=sys.stderr, flush=True)
        return EXIT_CONFIG
    if args.check:
        print(f"groundwatch-groundlink: configuration good (swarm {config.swarm.name}, "
              f"record {config.record.path})")
        return EXIT_OK
    log = setup_logging(config.process.log_level)
    app = GroundLinkApp(config, logger=log)
    app.road_map = road_map
    if road_map is not None:
        log.info("%s", road_map.describe())
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, app.request_stop)
    log.info("groundwatch-groundlink starting: swarm %s, config %s", config.swarm.name,
             args.config or "(flags only)")
    return app.run()


if __name__ == "__main__":
    sys.exit(main())
