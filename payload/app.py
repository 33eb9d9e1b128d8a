"""The onboard process of one UAV (``groundwatch-payload``): one loop wiring the adapters to the tracker.

Inputs, all handed to this loop's thread (zenoh callbacks only queue, payload.adapters.zenoh_bus):

- this UAV's detections (``uav/<id>/detections``, :class:`~payload.wire.DetectionBatch`);
- the peers' local tracks (``uav/*/tracks/local``, :class:`~payload.wire.TrackBatch`) and their fused
  tracks (``uav/*/tracks/fused``: label hints for the fused ids, track_fusion step 5, never fused);
- the peers' liveliness tokens (``alive/payload/uav<N>``);
- the autopilot link (:class:`AutopilotLink`: pose into the pose buffer, heartbeats, STATUSTEXT out).

Per detection batch (one scan, one time ``t_s``), in time order:

1. decode and validate (payload.wire; refusals counted by reason), check the key, refuse a scan older
   than the last one used (``time_backwards``) or a repeat of it (``duplicate_time``);
2. look the pose up at ``t_s`` (payload.pose_buffer). A scan newer than the newest pose waits up to
   ``pose.max_wait_s`` (wall) for it; a scan whose pose is stale, missing or has a gap is not turned
   into measurements: it is counted by reason, logged once when it starts and once when the pose
   is back, and told to the autopilot as STATUSTEXT at most once per ``mavlink.statustext_interval_s``;
3. convert to ground-plane measurements (payload.conversion, eq. 5-6), step the tracker
   (payload.tracking.tracker), publish the confirmed local tracks (``tracks/local``) at once, i.e.
   at the sensor's rate;
4. fuse (payload.tracking.track_fusion, CI eq. 12-13) the latest local batch of every UAV that
   counts, at ``t_s - fusion.delay_s``, and publish the fused tracks (``tracks/fused``, ``age_s`` =
   ``t_s`` less each fused id's tenure, so that a restarted peer takes the swarm's ids). A peer
   counts while its liveliness token is present and its batches are fresh; its token's DELETE (it
   stopped or died) removes its batches at once.

Health: ``READY=1`` (sd_notify) and a ``READY`` log line once the bus, subscriptions, token and
link are up; ``WATCHDOG=1`` from the loop; a status line with the counters every
``process.status_interval_s`` (also ``STATUS=``); one log line per event worth a person's attention
(link lost/back, pose lost/back, peer joined/left, peer silent (token present, no local batches for
> 3 x ``fusion.peer_timeout_s``: counted ``peer_silent``, once per episode; the Zenoh session is then
reopened, payload.adapters.zenoh_bus ``Bus.reopen``, again with a growing interval while it stays
silent: counted ``zenoh_reopened``; a peer whose token the new session does not show within a peer
time-out is taken as gone), first refusal of each reason, tracker restart).
SIGTERM/SIGINT stop the loop; the bus closes (peers see the token go) and the link closes.
"""

from __future__ import annotations

import bisect
import logging
import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from payload import keys, wire
from payload.adapters import heap
from payload.adapters.blas_threads import limit_blas_threads
from payload.adapters.boot_counter import next_boot
from payload.adapters.mavlink_link import MavlinkLink, MavlinkLinkConfig
from payload.adapters.sd_notify import Notifier
from payload.adapters.service_pace import ServicePace
from payload.adapters.timesync import ClockMapper
from payload.adapters.zenoh_bus import PLAIN_WARNING, AliveEvent, Bus, BusError, Received
from payload.config import Config
from payload.conversion import detections_to_ground
from payload.logs import LOGGER_NAME
from payload.pose_buffer import PoseBuffer
from payload.security_events import process_reporter
from payload.tracking.ids import UAV_SHIFT, TrackIdAllocator
from payload.tracking.track_fusion import FusedTracks, TrackFusion
from payload.tracking.tracker import Tracker, Tracks

__all__ = ["AutopilotLink", "Counters", "PayloadApp", "RateLimiter", "link_config"]

ROLE = "payload"
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6
LOOP_WAIT_S = 0.02  # longest sleep of the loop: the MAVLink link is polled at least this often
PEER_HISTORY = 8  # local batches kept per UAV (fusion picks the newest not after its time)
PEER_SILENT_FACTOR = 3.0  # a live peer without local batches for this x fusion.peer_timeout_s is silent
REOPEN_AFTER_FACTOR = 6.0  # while a peer is silent, the Zenoh session reopened every this x peer_timeout_s
REOPEN_BACKOFF_MAX = 16  # ... doubling each time, up to this many times that
PEER_AHEAD_S = 10.0  # a peer batch this much (plus the peer time-out) after our newest time is refused
STATUSTEXT_PREFIX = "GW: "


class AutopilotLink(Protocol):
    """What the loop needs of the MAVLink link (payload.adapters.mavlink_link)."""

    state: str  # "up" while the autopilot's heartbeat is heard; "disconnected", "waiting", "lost"

    def poll(self) -> int:
        """Read what has arrived (pose into the pose buffer), send what is due; never blocks."""

    def send_statustext(self, text: str, severity: int) -> bool:
        """Queue a STATUSTEXT to the autopilot (chunked if longer than 50 characters, rate-bounded)."""

    def counters_snapshot(self) -> dict[str, int]:
        """The link's counters."""

    def close(self) -> None: ...


class RateLimiter:
    """At most one event per ``interval_s`` (wall) per key: :meth:`ready` says whether to act now."""

    def __init__(self, interval_s: float, clock: Callable[[], float] = time.monotonic):
        self.interval_s = interval_s
        self.clock = clock
        self._last: dict[str, float] = {}

    def ready(self, key: str) -> bool:
        now = self.clock()
        last = self._last.get(key)
        if last is not None and now - last < self.interval_s:
            return False
        self._last[key] = now
        return True

    def reset(self, key: str) -> None:
        self._last.pop(key, None)


@dataclass
class Counters:
    """The process's counters (status line); refusals by reason in the Counters fields."""

    detection_batches: int = 0
    detections: int = 0
    measurements: int = 0
    scans: int = 0
    stale_pose_batches: int = 0
    local_published: int = 0
    fused_published: int = 0
    peer_batches: int = 0
    peer_silent: int = 0  # episodes of a peer alive (token present) whose local batches stopped
    zenoh_reopened: int = 0  # Zenoh sessions reopened for a silent peer (a session split after a heal)
    tracks_local: int = 0
    tracks_fused: int = 0
    statustexts: int = 0

    def __post_init__(self) -> None:
        self.refused_detections: Counter[str] = Counter()
        self.refused_tracks: Counter[str] = Counter()
        self.stale_reasons: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()
        self.fused_by_uavs: Counter[str] = Counter()  # fusions by how many UAVs' batches counted


@dataclass
class _Pending:
    batch: wire.DetectionBatch
    waiting_since_s: float | None = None  # wall time the loop first found its pose not yet there


def _summary(c: Counter[str]) -> str:
    items = sorted((k, v) for k, v in c.items() if v)
    return ",".join(f"{k}={v}" for k, v in items) if items else "0"


class PayloadApp:
    """The onboard loop (module doc). Build, then :meth:`run` (returns the exit code).

    Args:
        config: the validated configuration.
        link_factory: ``(config, pose_buffer, logger) -> AutopilotLink`` (default: the MAVLink link).
        notifier: sd_notify sender (default from the environment).
        logger: default ``logging.getLogger("groundwatch.payload")``.
        wall: monotonic wall clock (liveness, rates, time-outs only; never in the algorithms).
    """

    def __init__(
        self,
        config: Config,
        *,
        link_factory: Callable[[Config, PoseBuffer, logging.Logger], AutopilotLink] | None = None,
        notifier: Notifier | None = None,
        logger: logging.Logger | None = None,
        wall: Callable[[], float] = time.monotonic,
    ):
        self.config = config
        self.log = logger if logger is not None else logging.getLogger(LOGGER_NAME)
        self.notifier = notifier if notifier is not None else Notifier()
        self.wall = wall
        self.uav_id = config.uav.id
        self.swarm = config.uav.swarm
        self._link_factory = link_factory if link_factory is not None else _default_link
        self._stop = threading.Event()
        self.counters = Counters()
        self.road_map = None  # the [map] RoadMap (payload.adapters.road_map), set by the CLI; unused yet
        self._statustext_rate = RateLimiter(config.mavlink.statustext_interval_s, wall)
        self._refusal_log_rate = RateLimiter(config.process.status_interval_s, wall)
        o = config.origin
        p = config.pose
        self.pose = PoseBuffer(
            (o.lat_deg, o.lon_deg, o.alt_m),
            mount=p.mount,
            mount_q=np.array(p.mount_q) if p.mount == "fixed" else None,
            lever_arm_frd_m=p.lever_arm_frd_m,
            capacity=p.capacity,
            max_gap_s=p.max_gap_s,
            max_extrapolation_s=p.max_extrapolation_s,
            gimbal_attitude=config.gimbal.attitude,
        )
        self.boot = 0
        self.tracker: Tracker | None = None
        self.fusion = TrackFusion(config.fusion.fusion)
        self._batches: dict[int, deque[wire.TrackBatch]] = {}
        self._peer_fused: dict[int, deque[wire.TrackBatch]] = {}  # label hints (track_fusion step 5)
        self._alive: set[int] = set()
        self._peer_heard: dict[int, float] = {}  # wall time of each live peer's join or newest local batch
        self._peer_silent: set[int] = set()  # live peers in a silence episode (logged once each)
        self._reopened_at = -math.inf  # wall time of the last Zenoh session reopen
        self._peer_sent: set[int] = set()  # live peers whose local batches came since their join
        self._published_at = -math.inf  # wall time of this UAV's last local batch
        self._silent_reopens = 0  # reopens since some peer went silent (the interval doubles with each)
        self._unconfirmed: set[int] = set()  # live peers whose token a reopened session has not yet shown
        self._pending: deque[_Pending] = deque()
        self._last_scan_s: float | None = None
        self._newest_detection_s: float | None = None  # newest scan time taken in (used or not)
        self._last_fusion_s: float | None = None
        self._pose_ok: bool | None = None
        self._stale_since_ok = 0
        self._link_up: bool | None = None
        self._local_seq = 0
        self._fused_seq = 0
        self._ground_z_enu = config.sensor.ground_z_enu(config.origin)  # None: eq. 5, no ground model
        self._pace = ServicePace(self.notifier, self.wall, self.config.process.status_interval_s,
                                 self.log)
        self.bus: Bus | None = None
        self.link: AutopilotLink | None = None
        self.last_fused: FusedTracks | None = None
        k = keys
        self.key_detections = k.detections_key(self.swarm, self.uav_id)
        self.key_local = k.tracks_key(self.swarm, self.uav_id, "local")
        self.key_fused = k.tracks_key(self.swarm, self.uav_id, "fused")
        self.key_alive = k.alive_key(self.swarm, ROLE, f"uav{self.uav_id}")

    # ------------------------------------------------------------------------------- lifecycle

    def request_stop(self, *_: object) -> None:
        """Ask the loop to stop (safe from a signal handler)."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def run(self) -> int:
        """Start, loop until :meth:`request_stop`, shut down. 0 on a clean stop, 1 if start-up failed."""
        try:
            self._start()
        except Exception as exc:  # start-up failures end the process: systemd restarts it
            self.log.error("start-up failed: %s", exc)
            self._shutdown()
            return 1
        try:
            self._loop()
        finally:
            self._shutdown()
        return 0

    def _start(self) -> None:
        cfg = self.config
        heap.fix_mmap_threshold()  # big buffers go back to the system when freed (payload.adapters.heap)
        self.log.info("%s", limit_blas_threads())  # no spinning BLAS pool (payload.adapters.blas_threads)
        self.boot, note = next_boot(cfg.state_path)
        self.log.info("track ids: uav %d, %s", self.uav_id, note)
        self.tracker = Tracker(cfg.tracker, TrackIdAllocator(self.uav_id, self.boot))
        self.bus = Bus(cfg.zenoh.settings(self.swarm)).open()
        if self.bus.settings.is_plain:
            self.log.warning(PLAIN_WARNING)
        self.rx_detections = self.bus.subscribe(self.key_detections, capacity=256)
        # peers' batches only: our own come back through the same expression, and would be decoded for nothing
        self.rx_tracks = self.bus.subscribe(keys.all_tracks_expr(self.swarm), capacity=1024, remote_only=True)
        self.rx_alive = self.bus.watch_alive(keys.alive_expr(self.swarm, ROLE))
        for key in (self.key_local, self.key_fused):
            self.bus.declare_publisher(key)
        self.bus.declare_alive(self.key_alive)
        self.link = self._link_factory(cfg, self.pose, self.log)
        z = cfg.zenoh
        self.log.info(
            "READY uav=%d swarm=%s zid=%s mavlink=%s zenoh=%s listen=%s connect=%s",
            self.uav_id, self.swarm, self.bus.zid(), cfg.mavlink.url, z.mode, list(z.listen), list(z.connect),
        )
        self.notifier.ready(f"uav {self.uav_id}: started, waiting for the autopilot and detections")

    def _shutdown(self) -> None:
        self.notifier.stopping()
        if self.link is not None:
            try:
                self.link.close()
            except Exception as exc:  # never let a close hide the exit
                self.log.warning("closing the MAVLink link: %s", exc)
        if self.bus is not None:
            self.bus.close()
        self.log.info("stopped: %s", self.status_line())
        self.notifier.close()

    # ------------------------------------------------------------------------------- the loop

    def _loop(self) -> None:
        assert self.bus is not None and self.link is not None
        self._pace.start()
        while not self._stop.is_set():
            self.bus.wait(LOOP_WAIT_S)
            self.step()
            if self._pace.tick(self.status_line):
                heap.trim()  # freed buffers back to the system: a flat RSS (payload.adapters.heap)

    def step(self) -> None:
        """One pass: poll the link, take liveliness, peer tracks and detections, process due scans."""
        self._poll_link()
        self._watch_link()
        for ev in self.rx_alive.drain():
            self._on_alive(ev)
        for sample in self.rx_tracks.drain():
            self._on_tracks(sample)
        self._watch_peer_silence()
        for sample in self.rx_detections.drain():
            self._on_detections(sample)
        self._process_pending()

    def _poll_link(self) -> None:
        """Read what the autopilot sent (pose into the pose buffer) and send what is due."""
        assert self.link is not None
        try:
            self.link.poll()
        except Exception as exc:  # a link fault must not stop tracking of what is queued
            self.counters.errors["link"] += 1
            if self._refusal_log_rate.ready("link_error"):
                self.log.warning("MAVLink link error: %s", exc)

    # ------------------------------------------------------------------------------- inputs

    def _watch_link(self) -> None:
        """Follow the link's state (the link logs its own transitions: up, lost, re-connects)."""
        assert self.link is not None
        self._link_up = self.link.state == "up"

    def _on_alive(self, ev: AliveEvent) -> None:
        try:
            parsed = keys.parse_key(ev.key)
        except keys.KeySpaceError:
            self.counters.refused_tracks["bad_alive_key"] += 1
            return
        ident = parsed.ident or ""
        if not ident.startswith("uav") or not ident[3:].isdigit():
            self.counters.refused_tracks["bad_alive_key"] += 1
            return
        uav = int(ident[3:])
        if uav == self.uav_id:
            return
        if ev.alive:
            self._unconfirmed.discard(uav)
        if ev.alive and uav not in self._alive:
            self._alive.add(uav)
            self._peer_heard[uav] = self.wall()
            self.log.info("peer uav %d joined (%d peers)", uav, len(self._alive))
        elif not ev.alive and uav in self._alive:
            self._peer_left(uav, "left")

    def _peer_left(self, uav: int, how: str) -> None:
        self._alive.discard(uav)
        self._peer_heard.pop(uav, None)
        self._peer_silent.discard(uav)
        self._peer_sent.discard(uav)
        self._unconfirmed.discard(uav)
        self._batches.pop(uav, None)
        self._peer_fused.pop(uav, None)
        self.log.warning("peer uav %d %s (%d peers): its tracks no longer count", uav, how, len(self._alive))

    def _watch_peer_silence(self) -> None:
        """Count (``peer_silent``) and log once per episode a peer whose token is present but whose local
        batches stopped for > ``PEER_SILENT_FACTOR`` x ``fusion.peer_timeout_s`` of wall time (issue 7: a
        Zenoh session left split after a heal keeps the token and loses the data,
        eclipse-zenoh/zenoh#2806). While a peer that had sent since its join is silent and this UAV
        itself publishes (its sensor scanning: a quiet sky silences every peer alike), the session is reopened
        (:meth:`_reopen_bus`): at once (but never twice within ``REOPEN_AFTER_FACTOR`` x the time-out),
        then after that interval, doubling up to ``REOPEN_BACKOFF_MAX`` times it while a peer stays silent
        (a peer that hangs with its token present must not keep the others' view of this UAV flapping)."""
        timeout = self.config.fusion.fusion.peer_timeout_s
        limit = PEER_SILENT_FACTOR * timeout
        now = self.wall()
        if self._unconfirmed and now - self._reopened_at > timeout:
            for uav in sorted(self._unconfirmed):  # the old session's ghost: no token on the new one
                self._peer_left(uav, "gone (its token not on the reopened session)")
        for uav, heard in self._peer_heard.items():
            if uav not in self._peer_silent and now - heard > limit:
                self._peer_silent.add(uav)
                self.counters.peer_silent += 1
                self.log.warning("peer uav %d silent: token present, no local tracks for %.1f s (> %.1f s)",
                                 uav, now - heard, limit)
        if not self._peer_silent:
            self._silent_reopens = 0
            return
        if not (self._peer_silent & self._peer_sent) or now - self._published_at > limit:
            return  # a peer that never sent, or this UAV not scanning either: quiet, not split
        doubling = min(2 ** max(self._silent_reopens - 1, 0), REOPEN_BACKOFF_MAX)
        if now - self._reopened_at >= doubling * REOPEN_AFTER_FACTOR * timeout:
            self._silent_reopens += 1
            self._reopen_bus(f"silent peer(s) {sorted(self._peer_silent)}")

    def _reopen_bus(self, why: str) -> None:
        """A new Zenoh session with every declaration again (Bus.reopen; the receivers and their queues
        kept). A failure is logged and counted (``errors``) and retried at the next due time."""
        assert self.bus is not None
        self._reopened_at = self.wall()
        try:
            self.bus.reopen()
        except BusError as exc:
            self.counters.errors["zenoh_reopen"] += 1
            self.log.error("zenoh session reopen failed (%s): %s", why, exc)
            return
        self.counters.zenoh_reopened += 1
        self._unconfirmed = set(self._alive)  # the new session's liveliness history re-announces the live
        self.log.warning("zenoh session reopened (%s): new zid %s", why, self.bus.zid())

    def _refuse_tracks(self, reason: str, detail: str) -> None:
        self.counters.refused_tracks[reason] += 1
        if self._refusal_log_rate.ready(f"tracks:{reason}"):
            self.log.warning("peer tracks refused (%s): %s", reason, detail)

    def _on_tracks(self, sample: Received) -> None:
        try:
            parsed = keys.parse_key(sample.key)
            msg = wire.decode(sample.payload, expect=wire.TrackBatch)
            wire.check_source(parsed, msg)
        except (wire.WireError, keys.KeySpaceError) as err:
            self._refuse_tracks(str(err.reason), f"{sample.key}: {err}")
            return
        assert isinstance(msg, wire.TrackBatch)
        if msg.uav_id == self.uav_id:
            return  # our own publication, kept from the tracker directly
        if msg.kind == "local" and msg.uav_id in self._alive:
            self._peer_heard[msg.uav_id] = self.wall()  # heard, even if refused below
            self._peer_silent.discard(msg.uav_id)
            self._peer_sent.add(msg.uav_id)
        owner = msg.track_id >> np.uint64(UAV_SHIFT)
        if msg.kind == "local" and (owner != msg.uav_id).any():
            # local ids carry their UAV (payload.tracking.ids): another UAV's ids would collide in fusion
            bad = int(msg.track_id[np.argmax(owner != msg.uav_id)])
            self._refuse_tracks("foreign_track_id", f"uav {msg.uav_id} publishes track id {bad:#x}")
            return
        # our time: the newest scan taken in, whether or not its pose let it be used (scans dropped for
        # want of a pose must not make every peer batch look ahead of us, and refused)
        ref = self._newest_detection_s  # every scan, pending, fused or dropped, came through it first
        if ref is not None and msg.t_s > ref + PEER_AHEAD_S + self.config.fusion.fusion.peer_timeout_s:
            self._refuse_tracks("time_ahead", f"uav {msg.uav_id} batch at t_s={msg.t_s}, ours at {ref}")
            return
        if msg.kind == "fused":  # a peer's fused ids: label hints for our fusion, never fused again
            fused = self._peer_fused.setdefault(msg.uav_id, deque(maxlen=PEER_HISTORY))
            if not fused or msg.t_s > fused[-1].t_s:
                fused.append(msg)
            return
        hist = self._batches.setdefault(msg.uav_id, deque())
        times = [b.t_s for b in hist]
        i = bisect.bisect_left(times, msg.t_s)
        if i < len(times) and times[i] == msg.t_s:
            self._refuse_tracks("duplicate_time", f"uav {msg.uav_id} batch at t_s={msg.t_s} twice")
            return
        if i == 0 and len(hist) >= PEER_HISTORY:
            self._refuse_tracks("time_backwards", f"uav {msg.uav_id} batch at t_s={msg.t_s}, older than kept")
            return
        # kept in time order: a late batch slots in; fusion takes the newest not after its own time
        hist.insert(i, msg)
        if len(hist) > PEER_HISTORY:
            hist.popleft()
        self.counters.peer_batches += 1

    def _refuse_detections(self, reason: str, detail: str) -> None:
        self.counters.refused_detections[reason] += 1
        if self._refusal_log_rate.ready(f"detections:{reason}"):
            self.log.warning("detections refused (%s): %s", reason, detail)
        if self._statustext_rate.ready(f"refused:{reason}"):
            total = self.counters.refused_detections[reason]
            self._statustext(f"detections refused: {reason} ({total})", MAV_SEVERITY_WARNING)

    def _on_detections(self, sample: Received) -> None:
        try:
            parsed = keys.parse_key(sample.key)
            msg = wire.decode(sample.payload, expect=wire.DetectionBatch)
            wire.check_source(parsed, msg)
        except (wire.WireError, keys.KeySpaceError) as err:
            self._refuse_detections(str(err.reason), str(err))
            return
        assert isinstance(msg, wire.DetectionBatch)
        last = self._last_scan_s
        if last is not None and msg.t_s <= last:
            reason = "duplicate_time" if msg.t_s == last else "time_backwards"
            self._refuse_detections(reason, f"scan at t_s={msg.t_s}, not after the last one used ({last})")
            return
        times = [p.batch.t_s for p in self._pending]
        i = bisect.bisect_left(times, msg.t_s)
        if i < len(times) and times[i] == msg.t_s:
            self._refuse_detections("duplicate_time", f"scan at t_s={msg.t_s} twice")
            return
        self.counters.detection_batches += 1
        self.counters.detections += len(msg)
        if self._newest_detection_s is None or msg.t_s > self._newest_detection_s:
            self._newest_detection_s = msg.t_s
        self._pending.insert(i, _Pending(msg))  # in time order (late arrivals slot in)

    # ------------------------------------------------------------------------------- scans

    def _process_pending(self) -> None:
        max_wait = self.config.pose.max_wait_s
        while self._pending:
            p = self._pending[0]
            look = self.pose.lookup(p.batch.t_s)
            if not look.ok[0] and look.reasons[0].endswith("_stale"):
                # a long pass over a backlog of scans must not starve the pose: read what has arrived
                self._poll_link()
                look = self.pose.lookup(p.batch.t_s)
            if not look.ok[0]:
                reason = look.reasons[0]
                now = self.wall()
                if p.waiting_since_s is None:
                    p.waiting_since_s = now  # its wait starts when the loop first finds it waiting
                if reason.endswith("_stale") and now - p.waiting_since_s < max_wait:
                    return  # the pose for this time may still come: wait (keeps the scans in order)
                self._pending.popleft()
                self._no_pose(p.batch, reason)
                continue
            self._pending.popleft()
            self._scan(p.batch, look.sensor_pos_enu[0], look.rotation_sensor_to_enu[0])

    def _no_pose(self, batch: wire.DetectionBatch, reason: str) -> None:
        c = self.counters
        c.stale_pose_batches += 1
        c.stale_reasons[reason] += 1
        self._stale_since_ok += 1
        if self._pose_ok is None:  # start-up: no pose has ever been good
            if self._stale_since_ok == 1:
                self.log.info("waiting for the autopilot's pose (%s): detections not used yet", reason)
        elif self._pose_ok:
            self.log.warning(
                "pose unavailable at detection time t_s=%.3f (%s): detections are not used until it is back",
                batch.t_s, reason,
            )
            self._statustext_rate.reset("pose")
        if self._pose_ok is not None and self._statustext_rate.ready("pose"):
            self._statustext(f"no pose ({reason}), {self._stale_since_ok} scans unused", MAV_SEVERITY_WARNING)
        if self._pose_ok is not None:
            self._pose_ok = False
        # peers still count: fuse at this time if their batches vouch for it (a scan with a wild time
        # and no pose must not move the fusion clock)
        t_fuse = batch.t_s - self.config.fusion.delay_s
        timeout = self.config.fusion.fusion.peer_timeout_s
        peers = [b.t_s for u, h in self._batches.items() if u != self.uav_id for b in h]
        if any(abs(t - t_fuse) <= timeout for t in peers):
            self._fuse(t_fuse)

    def _scan(self, batch: wire.DetectionBatch, sensor_pos: np.ndarray, rotation: np.ndarray) -> None:
        c = self.counters
        cfg = self.config
        if self._pose_ok is False:
            self.log.info("pose back at t_s=%.3f after %d scans without it", batch.t_s, self._stale_since_ok)
            self._statustext(f"pose back after {self._stale_since_ok} scans", MAV_SEVERITY_INFO)
        elif self._pose_ok is None:
            self.log.info("first pose at t_s=%.3f: tracking", batch.t_s)
        self._pose_ok = True
        self._stale_since_ok = 0
        try:
            z, R = detections_to_ground(batch, sensor_pos, rotation, cfg.sensor.conversion,
                                        self._ground_z_enu, cfg.sensor.sigma_height_m)
        except ValueError as exc:
            self._refuse_detections("bad_pose", str(exc))
            return
        assert self.tracker is not None
        last = self.tracker.t_s
        if last is not None and batch.t_s - last > cfg.tracker.max_dt_s:
            self.log.warning(
                "%.1f s since the previous scan (> tracker.max_dt_s %.1f): tracker restarted, tracks dropped",
                batch.t_s - last, cfg.tracker.max_dt_s,
            )
            self.tracker = Tracker(cfg.tracker, self.tracker.ids)
        try:
            tracks = self.tracker.step(batch.t_s, z, R)
        except ValueError as exc:
            c.errors["tracker"] += 1
            if self._refusal_log_rate.ready("tracker"):
                self.log.error("tracker refused scan t_s=%.3f: %s", batch.t_s, exc)
            return
        self._last_scan_s = batch.t_s
        c.scans += 1
        c.measurements += z.shape[0]
        c.tracks_local = len(tracks)
        local = self._publish_local(tracks)
        if local is not None:
            hist = self._batches.setdefault(self.uav_id, deque(maxlen=PEER_HISTORY))
            hist.append(local)
        self._fuse(batch.t_s - cfg.fusion.delay_s)

    def _publish_local(self, tracks: Tracks) -> wire.TrackBatch | None:
        assert self.bus is not None
        try:
            batch = wire.TrackBatch(
                uav_id=self.uav_id,
                kind="local",
                t_s=tracks.t_s,
                seq=self._local_seq,
                track_id=tracks.track_id,
                state=tracks.state,
                covariance=tracks.covariance,
                t_update_s=tracks.t_update_s,
                age_s=tracks.age_s,
                n_updates=tracks.n_updates,
                n_misses=tracks.n_misses,
                confirmed=tracks.confirmed,
                coasting=tracks.coasting,
            )
        except wire.WireError as err:
            self.counters.errors[f"local_{err.reason}"] += 1
            if self._refusal_log_rate.ready("local_encode"):
                self.log.error("local tracks not publishable: %s", err)
            return None
        self._local_seq = (self._local_seq + 1) & 0xFFFFFFFF
        self.bus.publish(self.key_local, wire.encode(batch))
        self.counters.local_published += 1
        self._published_at = self.wall()
        return batch

    def _fusion_inputs(self, t_fuse: float) -> dict[int, wire.TrackBatch]:
        """The newest batch of each counting UAV not after ``t_fuse`` (within the fusion's slack)."""
        slack = self.config.fusion.fusion.time_slack_s
        out = {}
        for uav, hist in self._batches.items():
            if uav != self.uav_id and uav not in self._alive:
                continue
            for b in reversed(hist):
                if b.t_s <= t_fuse + slack:
                    out[uav] = b
                    break
        return out

    def _fuse(self, t_fuse: float) -> None:
        cfg = self.config
        if not cfg.fusion.enabled or t_fuse < 0:
            return
        if self._last_fusion_s is not None and t_fuse <= self._last_fusion_s:
            return
        inputs = self._fusion_inputs(t_fuse)
        slack = cfg.fusion.fusion.time_slack_s
        hints = {u: next(b for b in reversed(h) if b.t_s <= t_fuse + slack)  # peers' newest fused batch
                 for u, h in self._peer_fused.items() if u in self._alive and h[0].t_s <= t_fuse + slack}
        try:
            fused = self.fusion.step(t_fuse, inputs, hints=hints)
        except ValueError as exc:
            self.counters.errors["fusion"] += 1
            if self._refusal_log_rate.ready("fusion"):
                self.log.error("fusion at t_s=%.3f refused its inputs: %s", t_fuse, exc)
            return
        self._last_fusion_s = t_fuse
        self.last_fused = fused
        self.counters.tracks_fused = len(fused)
        self.counters.fused_by_uavs[str(len(fused.active_uavs))] += 1
        assert self.bus is not None
        try:
            batch = wire.TrackBatch(
                uav_id=self.uav_id,
                kind="fused",
                t_s=fused.t_s,
                seq=self._fused_seq,
                track_id=fused.track_id,
                state=fused.state,
                covariance=fused.covariance,
                n_updates=fused.n_members.astype(np.uint32),
                contributors=fused.contributors,
                age_s=np.maximum(fused.t_s - fused.since_s, 0.0),  # t_s less each id's tenure
            )
        except wire.WireError as err:
            self.counters.errors[f"fused_{err.reason}"] += 1
            if self._refusal_log_rate.ready("fused_encode"):
                self.log.error("fused tracks not publishable: %s", err)
            return
        self._fused_seq = (self._fused_seq + 1) & 0xFFFFFFFF
        self.bus.publish(self.key_fused, wire.encode(batch))
        self.counters.fused_published += 1

    # ------------------------------------------------------------------------------- health

    def _statustext(self, text: str, severity: int) -> None:
        if self.link is None:
            return
        try:
            self.link.send_statustext(STATUSTEXT_PREFIX + text, severity)
            self.counters.statustexts += 1
        except Exception as exc:
            self.counters.errors["statustext"] += 1
            if self._refusal_log_rate.ready("statustext"):
                self.log.warning("STATUSTEXT not sent: %s", exc)

    def status_line(self) -> str:
        """One line of counters: detections in, refused by reason, measurements, tracks, peers, poses."""
        c = self.counters
        fusing = self.last_fused.active_uavs if self.last_fused is not None else ()
        bus = self.bus.stats() if self.bus is not None and self.bus.is_open else {"dropped": 0}
        link = {True: "up", False: "down", None: "unknown"}[self._link_up]
        t_last = "-" if self._last_scan_s is None else f"{self._last_scan_s:.3f}"
        return (
            f"uav={self.uav_id} link={link} scans={c.scans} t_last={t_last} "
            f"detections_in={c.detections} batches_in={c.detection_batches} "
            f"refused={_summary(c.refused_detections)} measurements={c.measurements} "
            f"stale_pose={c.stale_pose_batches}[{_summary(c.stale_reasons)}] "
            f"tracks_local={c.tracks_local} tracks_fused={c.tracks_fused} "
            f"peers={len(self._alive)}{sorted(self._alive)} fusing={list(fusing)} "
            f"fused_uavs={_summary(c.fused_by_uavs)} "
            f"peer_batches={c.peer_batches} peer_silent={c.peer_silent} zenoh_reopened={c.zenoh_reopened} "
            f"peer_refused={_summary(c.refused_tracks)} "
            f"published_local={c.local_published} published_fused={c.fused_published} "
            f"zenoh_dropped={bus['dropped']} errors={_summary(c.errors)} "
            f"loop_max_ms={1e3 * self._pace.loop_max_s:.0f} security={process_reporter().totals()}"
        )


def link_config(config: Config) -> MavlinkLinkConfig:
    """The MAVLink link's settings from ``[mavlink]`` and ``[pose]``."""
    m = config.mavlink
    rates = {"GLOBAL_POSITION_INT" if m.position_source == "global" else "LOCAL_POSITION_NED": m.stream_hz}
    if config.pose.mount != "earth" or any(config.pose.lever_arm_frd_m):
        rates["ATTITUDE_QUATERNION"] = m.stream_hz
    if config.pose.mount == "gimbal":
        rates["GIMBAL_DEVICE_ATTITUDE_STATUS"] = m.stream_hz
    if m.clock == "system_time":
        rates["SYSTEM_TIME"] = 1.0
    return MavlinkLinkConfig(
        url=m.url,
        baud=m.baud,
        system_id=m.system_id or None,
        autopilot_component=m.autopilot_component_id,
        component_id=m.component_id,
        heartbeat_interval_s=1.0 / m.heartbeat_hz,
        heartbeat_timeout_s=m.link_timeout_s,
        stream_rates_hz=rates,
        position_source=m.position_source,
        timesync_interval_s=1.0 if m.clock == "timesync" else None,
        signing=m.signing_settings(),
    )


def _default_link(config: Config, pose: PoseBuffer, log: logging.Logger) -> AutopilotLink:
    return MavlinkLink(link_config(config), pose, ClockMapper(source=config.mavlink.clock))
