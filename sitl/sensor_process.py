"""The per-UAV sensor: scan the traffic at the sensor rate on the sim clock, delay, publish DetectionBatch.

What one sensor does (issue 4, "The sensor"):

- Scan times are ``t_k = k / rate_hz`` on the UAV's clock (seconds since its autopilot booted, the
  clock of its ``time_boot_ms``), rounded to the millisecond so that a scan falls exactly on a time
  the autopilot can stamp. Scans run in order however late the loop is: the result of a scan is a
  pure function of ``t_k``, the seed and the pointing commanded so far, never of the wall clock.
- At ``t_k`` the pose source gives the UAV's position and the sensor -> ENU rotation
  (:class:`SensorPose`); the traffic's truth at the traffic time ``t_k - traffic_offset_s`` is
  scanned by :func:`sitl.sensor_model.scan` (field of view, range, detection probability, noise,
  clutter). Detections are range/azimuth/elevation in the sensor frame (DESIGN.md).
- The batch is stamped with the MEASUREMENT time ``t_s = t_k + clock_offset_s`` (``clock_offset_s``
  0 for the boot clock, the UNIX time of boot for the UNIX clock that SYSTEM_TIME gives) and is
  published later, at ``t_k + latency_s (+ jitter)`` of the same clock. An empty scan is still
  published (it says "looked, saw nothing").
- The reported standard deviations are ``reported_noise`` (default: the applied noise), so a
  noise-free run still sends the sigmas the wire requires (> 0).
- With ``bias`` (a sitl.sensor_bias.BiasParams; default None, off) each UAV carries a geolocation bias
  (sitl.sensor_bias.UavBias, seeded by ``(seed, uav_id)``, its own random streams): the scan at ``t_k``
  is generated as if the sensor stood at ``pose.pos_enu + b(t_k)`` (``b`` the navigation error walk,
  true minus reported position) and the constant attitude bias ``(d_az, d_el)`` is added to every
  measured azimuth and elevation (clutter included: the whole measurement frame is off). The pose
  published and recorded stays the reported one, so the payload places targets about ``b`` short of
  the truth (``truth - b`` exactly when the noise and the attitude bias are off) plus, to first order,
  ``R cos(el) d_az`` across and ``-R sin(el) d_el`` along the line of sight on the ground. Each
  :class:`Scan` holds the bias it was taken with (``nav_bias_enu``, ``attitude_bias_rad``). The
  detection noise's draws are those of the bias-free run (its stream is untouched), except where the
  shifted position moves a target across a field of view or range limit (then the number of draws
  changes).

Pose sources: :class:`EmulatedPose` (an emulated vehicle's flight model and a replica of its
gimbal, which follows the pointing the vehicle is commanded to: the replica and the vehicle's gimbal
agree exactly once settled, and differ only by their update instants while slewing), and
``sitl.pose_from.MavlinkPoseSource`` (a real autopilot's reported pose and gimbal).

:class:`SensorLoop` drives many sensors from one thread and hands each due batch to a publish
callable (the Zenoh bus) and to an optional recorder.
"""

from __future__ import annotations

import heapq
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from payload.keys import detections_key
from payload.wire import DetectionBatch, encode_detection_batch
from sitl.clock import SimClock
from sitl.flight import FlightPose
from sitl.gimbal import ARDUPILOT_FLAGS, Gimbal
from sitl.sensor_bias import BiasParams, UavBias
from sitl.sensor_model import Detections, SensorModel, SensorNoise, scan, sensor_to_enu_rotation, wrap_angle
from sitl.traffic.truth import Traffic

_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

__all__ = [
    "EmulatedPose",
    "PoseSource",
    "Scan",
    "SensorConfig",
    "SensorLoop",
    "SensorPose",
    "UavSensor",
    "canonical_spherical",
    "scan_time",
]

MAX_SEQ = 2**32 - 1
MAX_LOOP_WAIT_S = 0.05  # longest wall-clock sleep of the loop (keeps stop and pose-driven clocks responsive)


@dataclass(frozen=True)
class SensorPose:
    """Where the sensor is and how it points at ``t_s`` (the UAV's clock).

    ``pos_enu`` (3,) m, ``vel_enu`` (3,) m/s; ``vehicle_q`` (4,) body -> NED (w, x, y, z), as
    ATTITUDE_QUATERNION; ``gimbal_q`` (4,) and ``gimbal_flags`` as GIMBAL_DEVICE_ATTITUDE_STATUS reports
    them; ``sensor_to_enu`` (3, 3) the rotation the detections were computed with.
    """

    t_s: float
    pos_enu: np.ndarray
    vel_enu: np.ndarray
    vehicle_q: np.ndarray
    gimbal_q: np.ndarray
    gimbal_flags: int
    sensor_to_enu: np.ndarray


class PoseSource(Protocol):
    """Pose of one UAV's sensor on that UAV's clock."""

    def now_s(self) -> float:
        """The latest time the pose is known up to (for an emulated UAV, the sim clock's now)."""
        ...

    def wall_s_until(self, t_s: float) -> float:
        """Wall seconds until ``now_s()`` reaches ``t_s`` (a bound; ``inf`` if unknown)."""
        ...

    def pose_at(self, t_s: float) -> SensorPose | None:
        """The pose at ``t_s`` (``t_s <= now_s()``), or None when it is not known (a gap)."""
        ...


class EmulatedPose:
    """The pose of an emulated vehicle: ``flight.pose(t)`` and a replica of ``gimbal`` (the vehicle's).

    The replica has the vehicle gimbal's limits and slew rate and, at each :meth:`pose_at`, takes the
    pointing the vehicle's gimbal holds now (fixed, ROI, follow, as commanded over MAVLink), so it
    points where the vehicle reports. Its rotation is ``sensor_to_enu_rotation(roll, pitch,
    yaw_earth)`` of the gimbal angles (sitl.sensor_model), or for a servo mount ``R(vehicle) R(servo)``,
    where its servos put the camera (sitl.gimbal): the sitl side's own geometry, which the payload's
    composition of the reported quaternions must reproduce. Call in time order.
    """

    def __init__(self, flight, gimbal: Gimbal, clock: SimClock):
        if not callable(getattr(flight, "pose", None)):
            raise ValueError(f"flight={flight!r}: must have a pose(t_s) -> FlightPose method")
        self.flight = flight
        self.gimbal = gimbal
        self.clock = clock
        self._replica = Gimbal(gimbal.pointing, gimbal.pitch_limits_rad, gimbal.max_rate_rps, gimbal.mount)

    def now_s(self) -> float:
        return self.clock.now_s()

    def wall_s_until(self, t_s: float) -> float:
        return self.clock.wall_s_until(t_s)

    def pose_at(self, t_s: float) -> SensorPose:
        fp: FlightPose = self.flight.pose(t_s)
        self._replica.set_pointing(self.gimbal.pointing)
        g = self._replica.update(fp)
        vq = fp.quaternion_wxyz()
        servo = g.sensor_to_ned(vq)  # a servo mount looks where its servos put it (sitl.gimbal)
        return SensorPose(
            t_s=float(t_s),
            pos_enu=np.asarray(fp.pos_enu, dtype=float),
            vel_enu=np.asarray(fp.vel_enu, dtype=float),
            vehicle_q=vq,
            gimbal_q=g.quaternion_reported(),
            gimbal_flags=ARDUPILOT_FLAGS,
            sensor_to_enu=(sensor_to_enu_rotation(g.roll_rad, g.pitch_rad, g.yaw_earth_rad) if servo is None
                           else _NED_TO_ENU @ servo),
        )


@dataclass(frozen=True)
class SensorConfig:
    """One UAV's sensor.

    ``uav_id`` 1..64 (the detections key and the batch header); ``swarm`` (key segment);
    ``sensor_id`` u16 (batch header ``aux``); ``rate_hz`` scans per second (0 < rate <= 100);
    ``latency_s`` >= 0 from measurement to publication and ``latency_jitter_s`` >= 0 added uniformly
    (sim seconds; with jitter above the scan period batches may arrive out of order); ``model`` the
    sensor model (noise, pd, FOV, range, clutter); ``reported_noise`` the sigmas sent (None: the
    model's noise); ``seed`` of the sensor's random draws (with uav_id and sensor_id);
    ``traffic_offset_s``: traffic time = UAV time - offset; ``clock_offset_s``: batch ``t_s`` = UAV
    time + offset (0: boot clock; UNIX time of boot: the SYSTEM_TIME clock); ``bias`` the geolocation
    bias's magnitudes (sitl.sensor_bias.BiasParams; None: no bias, the default).
    """

    uav_id: int
    swarm: str = "groundwatch"
    sensor_id: int = 0
    rate_hz: float = 2.0
    latency_s: float = 0.1
    latency_jitter_s: float = 0.0
    model: SensorModel = field(default_factory=SensorModel)
    reported_noise: SensorNoise | None = None
    seed: int = 0
    traffic_offset_s: float = 0.0
    clock_offset_s: float = 0.0
    bias: BiasParams | None = None

    def __post_init__(self) -> None:
        detections_key(self.swarm, self.uav_id)  # KeySpaceError (a ValueError) names a bad uav_id / swarm
        sid = self.sensor_id
        if isinstance(sid, bool) or not isinstance(sid, int) or not 0 <= sid <= 0xFFFF:
            raise ValueError(f"sensor_id={self.sensor_id!r}: must be an integer 0..65535")
        if not (math.isfinite(self.rate_hz) and 0.0 < self.rate_hz <= 100.0):
            raise ValueError(f"rate_hz={self.rate_hz!r}: must be in (0, 100] Hz")
        for name in ("latency_s", "latency_jitter_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name}={v!r}: must be a finite number of seconds >= 0")
        for name in ("traffic_offset_s", "clock_offset_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name}={getattr(self, name)!r}: must be finite")
        if not isinstance(self.model, SensorModel):
            raise ValueError(f"model={self.model!r}: must be a sitl.sensor_model.SensorModel")
        if self.bias is not None and not isinstance(self.bias, BiasParams):
            raise ValueError(f"bias={self.bias!r}: must be a sitl.sensor_bias.BiasParams or None")
        sig = self.sigmas.as_array()
        if not np.all(sig > 0):
            raise ValueError(
                f"reported_noise={self.sigmas!r}: every sigma must be > 0 (the wire refuses 0); "
                "give reported_noise when the applied noise is off"
            )

    @property
    def sigmas(self) -> SensorNoise:
        """The standard deviations the batches report."""
        return self.reported_noise if self.reported_noise is not None else self.model.noise

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


def scan_time(k: int, rate_hz: float) -> float:
    """Scan ``k``'s time ``k / rate_hz`` to the nearest millisecond (the resolution of time_boot_ms)."""
    return math.floor(k * 1e3 / rate_hz + 0.5) / 1e3


def canonical_spherical(
    range_m: np.ndarray, azimuth_rad: np.ndarray, elevation_rad: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The same directions with elevation in [-pi/2, pi/2] and azimuth in (-pi, pi], each (n,): noise
    can push an elevation past the pole (el -> +-pi - el, az -> az + pi). Values already inside are kept bit
    for bit."""
    el = np.asarray(elevation_rad, dtype=float)
    az = np.asarray(azimuth_rad, dtype=float)
    bad_el = np.abs(el) > math.pi / 2
    el_w = wrap_angle(el)
    over = bad_el & (np.abs(el_w) > math.pi / 2)
    el_c = np.where(bad_el, np.where(over, np.sign(el_w) * math.pi - el_w, el_w), el)
    az_f = np.where(over, az + math.pi, az)
    az_c = np.where((az_f > math.pi) | (az_f <= -math.pi), wrap_angle(az_f), az_f)
    return np.asarray(range_m, dtype=float), az_c, el_c


@dataclass(frozen=True)
class Scan:
    """One scan as published: the ``batch`` and its encoded ``payload``; the sitl-side ``detections``
    (same order as the batch: truth vehicle ids, clutter flags, true positions (n, 3)); the ``pose``
    it was taken from; ``t_scan_s`` (UAV clock), ``traffic_t_s`` and ``t_pub_s`` (UAV clock); with the
    bias on, ``nav_bias_enu`` (3,) m (true - reported position) and ``attitude_bias_rad`` (d_az, d_el) it
    was taken with (None when off)."""

    batch: DetectionBatch
    payload: bytes
    detections: Detections
    pose: SensorPose
    t_scan_s: float
    traffic_t_s: float
    t_pub_s: float
    key: str
    nav_bias_enu: np.ndarray | None = None
    attitude_bias_rad: tuple[float, float] | None = None


class UavSensor:
    """One UAV's sensor over ``traffic`` from ``pose``; :meth:`due` runs the scans up to a time and
    returns the scans whose publication time has come. Not thread-safe (one loop drives it)."""

    def __init__(self, config: SensorConfig, traffic: Traffic, pose: PoseSource, start_s: float = 0.0):
        if not math.isfinite(start_s) or start_s < 0:
            raise ValueError(f"start_s={start_s!r}: must be a finite time >= 0 on the UAV clock")
        self.config = config
        self.traffic = traffic
        self.pose = pose
        self.key = detections_key(config.swarm, config.uav_id)
        self.rng = np.random.default_rng([config.seed, config.uav_id, config.sensor_id])
        self.bias = UavBias(config.bias, config.seed, config.uav_id) if config.bias is not None else None
        self._k = math.ceil(start_s * config.rate_hz - 1e-9)
        self._seq = 0
        self._pending: list[tuple[float, int, Scan]] = []
        self.end_s: float | None = None  # the UAV-clock time the sensor stops at (None: never)
        self.stats = {
            "scans": 0,
            "published": 0,
            "detections": 0,
            "scans_without_pose": 0,
            "dropped_nonpositive_range": 0,
        }

    # --- scheduling ----------------------------------------------------------------------------
    @property
    def next_scan_s(self) -> float:
        return scan_time(self._k, self.config.rate_hz)

    def next_event_s(self) -> float:
        """The UAV-clock time of the next scan or publication."""
        nxt = self.next_scan_s
        return min(nxt, self._pending[0][0]) if self._pending else nxt

    def due(self, now_s: float) -> list[Scan]:
        """Run every scan at or before ``now_s`` and return, in publication order, the scans whose
        publication time is at or before ``now_s``."""
        while self.next_scan_s <= now_s + 1e-9:
            t = self.next_scan_s
            self._k += 1
            s = self.scan_at(t)
            if s is not None:
                heapq.heappush(self._pending, (s.t_pub_s, s.batch.seq, s))
        out = []
        while self._pending and self._pending[0][0] <= now_s + 1e-9:
            out.append(heapq.heappop(self._pending)[2])
        self.stats["published"] += len(out)
        return out

    def pending(self) -> int:
        """Scans taken and not yet published."""
        return len(self._pending)

    # --- one scan ------------------------------------------------------------------------------
    def scan_at(self, t_s: float) -> Scan | None:
        """The scan at UAV time ``t_s`` (None, counted, if the pose is unknown then)."""
        cfg = self.config
        pose = self.pose.pose_at(t_s)
        if pose is None:
            self.stats["scans_without_pose"] += 1
            return None
        traffic_t = t_s - cfg.traffic_offset_s
        st = self.traffic.state_at(traffic_t)
        sensor_pos, nav_b, att_b = pose.pos_enu, None, None
        if self.bias is not None:  # the sensor really stands at reported + b(t), its angles are off
            nav_b = self.bias.nav_bias_enu(t_s)
            att_b = self.bias.attitude_bias_rad
            sensor_pos = np.asarray(pose.pos_enu, dtype=float) + nav_b
        det = scan(t_s, st.vehicle_ids, st.pos, sensor_pos, cfg.model, self.rng, pose.sensor_to_enu)
        az_m, el_m = det.azimuth_rad, det.elevation_rad
        if att_b is not None:
            az_m, el_m = az_m + att_b[0], el_m + att_b[1]  # canonical_spherical wraps them back
        r, az, el = canonical_spherical(det.range_m, az_m, el_m)
        ok = r > 0
        if not ok.all():
            self.stats["dropped_nonpositive_range"] += int((~ok).sum())
            r, az, el = r[ok], az[ok], el[ok]
        det = Detections(
            t_s, r, az, el, det.noise, det.vehicle_ids[ok], det.is_clutter[ok], det.truth_enu[ok]
        )
        n = len(r)
        sig = cfg.sigmas
        batch = DetectionBatch(
            uav_id=cfg.uav_id,
            t_s=t_s + cfg.clock_offset_s,
            range_m=r,
            azimuth_rad=az,
            elevation_rad=el,
            sigma_range_m=np.full(n, sig.sigma_range_m),
            sigma_azimuth_rad=np.full(n, sig.sigma_azimuth_rad),
            sigma_elevation_rad=np.full(n, sig.sigma_elevation_rad),
            sensor_id=cfg.sensor_id,
            seq=self._seq,
        )
        self._seq = (self._seq + 1) & MAX_SEQ
        jitter = cfg.latency_jitter_s * self.rng.random() if cfg.latency_jitter_s > 0 else 0.0
        self.stats["scans"] += 1
        self.stats["detections"] += n
        return Scan(
            batch,
            encode_detection_batch(batch),
            det,
            pose,
            t_s,
            traffic_t,
            t_s + cfg.latency_s + jitter,
            self.key,
            nav_b,
            att_b,
        )


class SensorLoop:
    """Drives sensors from one thread: each :meth:`step` publishes every due scan through ``publish(key,
    payload)`` and hands it to ``on_published(scan)``; :meth:`run` steps until ``stop`` is set."""

    def __init__(
        self,
        sensors: Sequence[UavSensor],
        publish: Callable[[str, bytes], None],
        on_published: Callable[[Scan], None] | None = None,
    ):
        self.sensors = list(sensors)
        self.publish = publish
        self.on_published = on_published

    def step(self) -> float:
        """Publish what is due (up to each sensor's ``end_s``); return the wall seconds to wait before the
        next step (capped)."""
        wait = MAX_LOOP_WAIT_S
        for s in self.sensors:
            now = s.pose.now_s() if s.end_s is None else min(s.pose.now_s(), s.end_s)
            for sc in s.due(now):
                self.publish(sc.key, sc.payload)
                if self.on_published is not None:
                    self.on_published(sc)
            wait = min(wait, s.pose.wall_s_until(s.next_event_s()))
        return max(wait, 0.0)

    def finished(self) -> bool:
        """Every sensor has an ``end_s`` and has published all it will (all up to it)."""
        return all(s.end_s is not None and s.next_event_s() > s.end_s + 1e-9 for s in self.sensors)

    def run(self, stop: threading.Event, until: Callable[[], bool] | None = None) -> None:
        """Step until ``stop`` is set, the sensors are :meth:`finished`, or ``until()`` is true."""
        while not stop.is_set():
            wait = self.step()
            if self.finished() or (until is not None and until()):
                return
            stop.wait(wait)
