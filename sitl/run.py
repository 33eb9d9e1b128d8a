"""A SITL run (the process layer): sim clock, emulated (or real) vehicles, traffic, sensors on Zenoh, record.

:class:`Run` wires, from a :class:`RunConfig`:

- one :class:`~sitl.clock.SimClock` (``speedup``) that every emulated vehicle and sensor reads;
- the ground traffic: a built-in scenario (sitl.traffic.scenarios: ``paper``, ``weaving``, ``town``)
  or a file (``.csv`` trajectories, sitl.traffic.csv_source; ``.xml`` SUMO FCD, sitl.traffic.sumo_fcd);
- ``uavs`` emulated vehicles (sitl.vehicle) flying the paper's orbits (sitl.traffic.scenarios.uavs),
  numbered as ArduPilot SITL numbers its instances (AUTOPILOTS.md): instance ``i`` (uav ``i + 1``,
  MAVLink system id ``i + 1``) serves TCP on ``base_port + 10 i`` and sends UDP to
  ``udp_base_port + 10 i`` (ArduPilot, default 14550) or ``udp_base_port + i`` (PX4's API port,
  default 14540); ``base_port`` 0 takes free ports. Each vehicle's gimbal points as ``gimbal`` says;
- or, with ``pose_from`` URLs, no emulated vehicle: each URL's vehicle is read over MAVLink
  (sitl.pose_from) and the sensor runs around it;
- one sensor per UAV (sitl.sensor_process) publishing DetectionBatch on
  ``groundwatch/<swarm>/uav/<uav_id>/detections`` through one Zenoh session (payload's Bus; multicast
  scouting off), with a liveliness token ``groundwatch/<swarm>/alive/sensor/uav<uav_id>``; its noise a
  named profile (``noise``: ``paper`` per UAV, ``eo-lrf``; sitl.sensor_model.NOISE_PROFILES), ``off`` or
  explicit sigmas, and, with ``bias`` on, a per-UAV geolocation bias (sitl.sensor_bias: a slowly varying
  navigation position error and a constant boresight bias, logged in meta.json);
- the record (sitl.record) when ``record_dir`` is given.

Detections are stamped on the ``detections_clock``: ``unix`` (default: the UNIX time the vehicle's
SYSTEM_TIME reports, which the payload's default clock mapping uses) or ``boot`` (seconds since the
vehicle booted, its ``time_boot_ms / 1000``).
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from payload import keys
from payload.adapters.zenoh_bus import Bus, ZenohSettings
from sitl.clock import SimClock
from sitl.flavours import ARDUPILOT, FIXED_WING, FLAVOURS, FRAMES, PX4
from sitl.geodetic import GeodeticOrigin
from sitl.gimbal import MOUNTS, FixedPointing, FollowPointing, Gimbal, Pointing, RoiPointing, default_mount
from sitl.record import RunRecorder
from sitl.sensor_bias import BiasParams
from sitl.sensor_model import NO_NOISE, NOISE_PROFILES, SensorModel, SensorNoise, profile_noise
from sitl.sensor_process import EmulatedPose, Scan, SensorConfig, SensorLoop, UavSensor, scan_time
from sitl.traffic.csv_source import read_traffic_csv
from sitl.traffic.scenarios import (
    DEFAULT_ORIGIN_GEODETIC,
    ORBIT_CENTRE_XY_M,
    ORBIT_RADIUS_M,
    ORBIT_SPEED_MPS,
    SCENARIOS,
    build_scenario,
    uavs,
)
from sitl.traffic.sumo_fcd import read_sumo_fcd
from sitl.traffic.sumo_net import NetworkSpec
from sitl.traffic.truth import Traffic
from sitl.vehicle import Vehicle, VehicleConfig
from sitl.vehicle_config import ARDUPILOT_TCP_BASE_PORT, ARDUPILOT_UDP_GCS_PORT, PX4_UDP_API_PORT

__all__ = [
    "CLOCKS",
    "DEFAULT_ORIGIN",
    "GimbalSpec",
    "Run",
    "RunConfig",
    "UavRuntime",
    "load_traffic",
    "parse_gimbal",
    "pointing_for",
]

_LOG = logging.getLogger("sitl.run")
CLOCKS = ("unix", "boot")
DEFAULT_ORIGIN = GeodeticOrigin(*DEFAULT_ORIGIN_GEODETIC)  # the payload's default [origin] too
MAX_UAVS = 64  # payload.keys: uav ids 1..64


# ---------------------------------------------------------------- gimbal pointing


@dataclass(frozen=True)
class GimbalSpec:
    """How each UAV's gimbal points: ``fixed`` (earth-stabilised, sensor frame NED: the paper's),
    ``down`` (straight down), ``angles`` (``pitch_deg``, ``yaw_deg`` vs the heading, or vs North with
    ``earth``), ``roi`` (look at ``target_enu``, default the orbit centre on the ground), ``follow``
    (look at ground vehicle ``vehicle_id``)."""

    kind: str
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0
    earth: bool = True
    target_enu: tuple[float, float, float] | None = None
    vehicle_id: str | None = None


def _floats(field_name: str, text: str, n_min: int, n_max: int) -> list[float]:
    parts = [p for p in text.split(",") if p.strip()]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"{field_name}={text!r}: must be {n_min}..{n_max} comma-separated numbers") from None
    if not n_min <= len(vals) <= n_max or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{field_name}={text!r}: must be {n_min}..{n_max} comma-separated finite numbers")
    return vals


def parse_gimbal(spec: str) -> GimbalSpec:
    """``fixed`` | ``down`` | ``fixed:PITCH_DEG,YAW_DEG[,vehicle|earth]`` | ``roi`` | ``roi:X,Y[,Z]`` |
    ``follow:VEHICLE_ID`` -> :class:`GimbalSpec`; a ValueError names the value and the reason."""
    kind, _, arg = str(spec).partition(":")
    if kind == "fixed" and not arg:
        return GimbalSpec("fixed")
    if kind == "down" and not arg:
        return GimbalSpec("down", pitch_deg=-90.0, earth=False)
    if kind == "fixed":
        parts = arg.split(",")
        frame = "vehicle"
        if parts and parts[-1].strip() in ("vehicle", "earth"):
            frame = parts.pop().strip()
        vals = _floats("gimbal", ",".join(parts), 1, 2)
        if not -90.0 <= vals[0] <= 20.0:
            raise ValueError(f"gimbal={spec!r}: pitch {vals[0]} deg outside the gimbal's [-90, 20] deg")
        return GimbalSpec(
            "angles", pitch_deg=vals[0], yaw_deg=vals[1] if len(vals) > 1 else 0.0, earth=frame == "earth"
        )
    if kind == "roi":
        if not arg:
            return GimbalSpec("roi")
        vals = _floats("gimbal", arg, 2, 3)
        return GimbalSpec("roi", target_enu=(vals[0], vals[1], vals[2] if len(vals) > 2 else 0.0))
    if kind == "follow" and arg.strip():
        return GimbalSpec("follow", vehicle_id=arg.strip())
    raise ValueError(
        f"gimbal={spec!r}: must be fixed, down, fixed:PITCH,YAW[,vehicle|earth], roi, roi:X,Y[,Z] "
        "or follow:VEHICLE_ID"
    )


def pointing_for(
    spec: GimbalSpec,
    traffic: Traffic,
    centre_xy_m: tuple[float, float],
    ground_z_m: float = 0.0,
    traffic_offset_s: float = 0.0,
) -> Pointing:
    """The sitl.gimbal pointing of ``spec`` (``follow`` looks at the vehicle's truth at UAV time t, i.e.
    traffic time ``t - traffic_offset_s``, clamped to its first/last sample)."""
    if spec.kind == "fixed":
        return FixedPointing(pitch_rad=0.0, yaw_rad=0.0, yaw_in_earth_frame=True)
    if spec.kind in ("down", "angles"):
        return FixedPointing(math.radians(spec.pitch_deg), math.radians(spec.yaw_deg), spec.earth)
    if spec.kind == "roi":
        tgt = spec.target_enu if spec.target_enu is not None else (centre_xy_m[0], centre_xy_m[1], ground_z_m)
        return RoiPointing(tuple(float(v) for v in tgt))
    if spec.kind == "follow":
        if spec.vehicle_id not in traffic:
            known = ", ".join(sorted(str(v) for v in traffic.vehicle_ids)[:8])
            raise ValueError(
                f"gimbal=follow:{spec.vehicle_id}: no such vehicle in the traffic (e.g. {known})"
            )
        traj = traffic[spec.vehicle_id]

        def target(t_s: float) -> np.ndarray:
            p, _, _ = traj.state_at(np.array([t_s - traffic_offset_s]))
            return np.array([p[0, 0], p[0, 1], ground_z_m])

        return FollowPointing(target)
    raise ValueError(f"gimbal kind={spec.kind!r}: unknown")


# ---------------------------------------------------------------- traffic


def load_traffic(
    path: str | Path, origin: GeodeticOrigin | None, offset_xy_m: tuple[float, float] = (0.0, 0.0)
) -> Traffic:
    """Traffic from a ``.csv`` (``vehicle_id,t,x,y`` or lat/lon about ``origin``) or a SUMO FCD ``.xml``,
    shifted by ``offset_xy_m``; refused rows are logged (count and first reason)."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"traffic={str(path)!r}: no such file")
    suffix = p.suffix.lower()
    if suffix == ".xml":
        traffic, rep = read_sumo_fcd(p, offset_xy=offset_xy_m)
        refused = rep.refused
    elif suffix == ".csv":
        traffic, rep = read_traffic_csv(
            p, origin=None if origin is None else (origin.lat_deg, origin.lon_deg, origin.alt_m)
        )
        refused = rep.refused
        if offset_xy_m != (0.0, 0.0):
            traffic = _shifted(traffic, offset_xy_m)
    else:
        raise ValueError(f"traffic={str(path)!r}: must be a .csv trajectory file or a SUMO FCD .xml file")
    if refused:
        _LOG.warning("traffic %s: %d samples refused, the first: %s", p, len(refused), refused[0])
    if len(traffic) == 0:
        raise ValueError(f"traffic={str(path)!r}: holds no vehicle")
    return traffic


def _shifted(traffic: Traffic, offset_xy_m: tuple[float, float]) -> Traffic:
    from sitl.traffic.truth import Trajectory

    d = np.asarray(offset_xy_m, dtype=float)
    return Traffic(
        Trajectory(tr.vehicle_id, tr.t_s, tr.pos + d, tr.vel, tr.acc, tr.labels, tr.events) for tr in traffic
    )


def traffic_centre(traffic: Traffic) -> tuple[float, float]:
    """Centre of the traffic's bounding box (ENU x, y)."""
    lo = np.min([tr.pos.min(axis=0) for tr in traffic], axis=0)
    hi = np.max([tr.pos.max(axis=0) for tr in traffic], axis=0)
    c = (lo + hi) / 2
    return float(c[0]), float(c[1])


# ---------------------------------------------------------------- configuration


def _default_zenoh() -> ZenohSettings:
    return ZenohSettings(mode="peer", listen=("tcp/127.0.0.1:7447",), multicast_scouting=False)


@dataclass(frozen=True)
class SumoSpec:
    """The live SUMO town (sitl.traffic.sumo_live): its ``network`` (sitl.traffic.sumo_net.NetworkSpec),
    the behaviours to ``inject`` ((name, count), ...), SUMO's ``step_s`` and ``warmup_s``."""

    network: NetworkSpec = field(default_factory=NetworkSpec)
    inject: tuple[tuple[str, int], ...] = (("weaving", 1),)
    step_s: float = 0.1
    warmup_s: float = 90.0


SUMO_TOWN_VEHICLES = 40  # the live SUMO town's default number of vehicles kept on the network


@dataclass(frozen=True)
class RunConfig:
    """Everything a run needs (the CLI's flags, sitl.cli; each documented in ``--help``).

    Traffic: ``scenario`` (built-in name) or ``traffic_path``; ``scenario_vehicles`` (town size),
    ``traffic_duration_s`` (built-in scenarios' length), ``seed``, ``traffic_offset_xy_m`` (file
    traffic shift). UAVs: ``uavs``, ``flavour``, ``frame``, ``mount`` (``servo``: ArduPilot's servo mount,
    body-relative servo angles under horizon flags; ``stabilised``; ``auto``: servo for ArduPilot,
    stabilised for PX4; sitl.gimbal), orbit ``orbit_centre_xy_m`` (None: the
    paper's for a scenario, the traffic's centre for a file), ``orbit_radius_m``, ``orbit_speed_mps``;
    ports ``base_port`` (0: free), ``udp`` on/off, ``udp_base_port`` (None: the flavour's),
    ``udp_waits_for_tcp``, ``stream_rate_hz`` (ArduPilot SRn_* defaults; 0 = streams off until
    asked); or ``pose_from`` URLs. Clock: ``speedup``, ``duration_s`` (sim seconds; None: until
    stopped). Sensor: ``rate_hz``, ``latency_s``, ``latency_jitter_s``, ``noise`` (a profile name
    of sitl.sensor_model.NOISE_PROFILES: 'paper' per UAV, 'eo-lrf'; 'off': exact detections reporting the
    paper's sigmas; or a SensorNoise), ``bias`` (the geolocation bias, sitl.sensor_bias: off by default;
    ``bias_nav_m`` stationary std per axis and ``bias_nav_tau_s`` time constant of the navigation error
    walk, ``bias_att_mrad`` std of the constant boresight bias), ``detection_probability``,
    ``clutter_per_km2``, ``max_range_m``, ``fov_half_deg`` (azimuth, elevation half-widths about the
    boresight; None: all round), ``gimbal`` (parse_gimbal),
    ``detections_clock``, ``sensor_id``. Bus: ``swarm``, ``zenoh``. ``record_dir``; ``origin``.
    """

    scenario: str | None = "paper"
    traffic_path: str | None = None
    scenario_vehicles: int | None = None
    traffic_model: str = "sumo"
    sumo: SumoSpec = field(default_factory=SumoSpec)
    traffic_duration_s: float | None = None
    seed: int = 0
    traffic_offset_xy_m: tuple[float, float] = (0.0, 0.0)
    origin: GeodeticOrigin | None = DEFAULT_ORIGIN
    uavs: int = 2
    flavour: str = ARDUPILOT
    frame: str = FIXED_WING
    mount: str = "auto"
    orbit_centre_xy_m: tuple[float, float] | None = None
    orbit_radius_m: float = ORBIT_RADIUS_M
    orbit_speed_mps: float = ORBIT_SPEED_MPS
    host: str = "127.0.0.1"
    base_port: int = ARDUPILOT_TCP_BASE_PORT
    udp: bool = True
    udp_base_port: int | None = None
    udp_waits_for_tcp: bool = False
    stream_rate_hz: float = 0.0
    pose_from: tuple[str, ...] = ()
    pose_from_timeout_s: float = 30.0
    speedup: float = 1.0
    duration_s: float | None = None
    rate_hz: float = 2.0
    latency_s: float = 0.1
    latency_jitter_s: float = 0.0
    noise: str | SensorNoise = "paper"
    bias: bool = False
    bias_nav_m: float = 1.5
    bias_nav_tau_s: float = 60.0
    bias_att_mrad: float = 1.0
    detection_probability: float = 1.0
    clutter_per_km2: float = 0.0
    max_range_m: float = 5000.0
    fov_half_deg: tuple[float, float] | None = None
    gimbal: str = "fixed"
    detections_clock: str = "unix"
    sensor_id: int = 0
    swarm: str = "groundwatch"
    zenoh: ZenohSettings = field(default_factory=_default_zenoh)
    record_dir: str | None = None

    def __post_init__(self) -> None:
        if (self.scenario is None) == (self.traffic_path is None):
            raise ValueError(f"scenario={self.scenario!r}, traffic={self.traffic_path!r}: give exactly one")
        if self.scenario is not None and self.scenario not in SCENARIOS:
            raise ValueError(f"scenario={self.scenario!r}: unknown (known: {', '.join(sorted(SCENARIOS))})")
        if self.traffic_model not in ("sumo", "synthetic"):
            raise ValueError(f"traffic_model={self.traffic_model!r}: must be 'sumo' or 'synthetic'")
        if self.origin is None and not self.pose_from:
            raise ValueError(
                "origin=None: only with pose_from (the first vehicle's home); give the ENU origin"
            )
        if self.flavour not in FLAVOURS:
            raise ValueError(f"flavour={self.flavour!r}: must be one of {FLAVOURS}")
        if self.mount != "auto" and self.mount not in MOUNTS:
            raise ValueError(f"mount={self.mount!r}: must be auto or one of {MOUNTS}")
        if self.frame not in FRAMES:
            raise ValueError(f"frame={self.frame!r}: must be one of {FRAMES}")
        n = len(self.pose_from) if self.pose_from else self.uavs
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_UAVS:
            raise ValueError(f"uavs={n!r}: must be an integer 1..{MAX_UAVS}")
        if self.pose_from and self.uavs not in (len(self.pose_from),):
            raise ValueError(
                f"uavs={self.uavs}: with pose_from, one UAV per URL ({len(self.pose_from)} given)"
            )
        if self.base_port != 0 and not 1 <= self.base_port <= 65535 - 10 * (self.uavs - 1):
            raise ValueError(
                f"base_port={self.base_port!r}: must be 0 (free ports) or leave room for "
                f"{self.uavs} instances 10 apart below 65536"
            )
        if self.udp_base_port is not None and not 1 <= self.udp_base_port <= 65535 - 10 * (self.uavs - 1):
            raise ValueError(f"udp_base_port={self.udp_base_port!r}: must leave room for {self.uavs} ports")
        if not (math.isfinite(self.speedup) and self.speedup > 0):
            raise ValueError(f"speedup={self.speedup!r}: must be a finite number > 0")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(
                f"duration_s={self.duration_s!r}: must be > 0 sim seconds (or None: until stopped)"
            )
        if not (math.isfinite(self.stream_rate_hz) and 0 <= self.stream_rate_hz <= 50):
            raise ValueError(f"stream_rate_hz={self.stream_rate_hz!r}: must be in [0, 50] Hz")
        if isinstance(self.noise, str) and self.noise != "off" and self.noise not in NOISE_PROFILES:
            raise ValueError(
                f"noise={self.noise!r}: must be a profile ({', '.join(NOISE_PROFILES)}), 'off' "
                "or sigmas R,AZ,EL"
            )
        if not isinstance(self.bias, bool):
            raise ValueError(f"bias={self.bias!r}: must be True (on) or False (off)")
        for name, positive in (("bias_nav_m", False), ("bias_nav_tau_s", True), ("bias_att_mrad", False)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0 or (
                positive and v == 0
            ):
                raise ValueError(f"{name}={v!r}: must be a finite number {'> 0' if positive else '>= 0'}")
        if self.fov_half_deg is not None:
            az, el = self.fov_half_deg
            if not (0 < az <= 180 and 0 < el <= 90):
                raise ValueError(
                    f"fov_half_deg={self.fov_half_deg!r}: need 0 < azimuth <= 180, 0 < elevation <= 90"
                )
        if self.detections_clock not in CLOCKS:
            raise ValueError(f"detections_clock={self.detections_clock!r}: must be one of {CLOCKS}")
        if not isinstance(self.zenoh, ZenohSettings) or self.zenoh.multicast_scouting:
            raise ValueError("zenoh: must be ZenohSettings with multicast scouting off")
        parse_gimbal(self.gimbal)
        keys.swarm_prefix(self.swarm)

    def udp_target(self, instance: int) -> str | None:
        """'HOST:PORT' the vehicle of ``instance`` sends UDP to (None without UDP)."""
        if not self.udp:
            return None
        if self.flavour == PX4:
            base = self.udp_base_port if self.udp_base_port is not None else PX4_UDP_API_PORT
            return f"{self.host}:{base + instance}"
        base = self.udp_base_port if self.udp_base_port is not None else ARDUPILOT_UDP_GCS_PORT
        return f"{self.host}:{base + 10 * instance}"

    def sensor_model(self, index: int) -> tuple[SensorModel, SensorNoise]:
        """UAV ``index``'s (0-based) sensor model and the sigmas it reports: a named profile's
        (sitl.sensor_model.profile_noise) applied and reported; 'off' none applied, the paper's reported."""
        if self.noise == "off":
            applied, reported = NO_NOISE, profile_noise("paper", index)
        elif isinstance(self.noise, str):
            applied = reported = profile_noise(self.noise, index)
        else:
            applied = reported = self.noise
        fov = {}
        if self.fov_half_deg is not None:
            az, el = (math.radians(v) for v in self.fov_half_deg)
            fov = {"azimuth_limits_rad": (-az, az), "elevation_limits_rad": (-el, el)}
        model = SensorModel(
            noise=applied,
            detection_probability=self.detection_probability,
            max_range_m=self.max_range_m,
            clutter_density_per_km2=self.clutter_per_km2,
            **fov,
        )
        return model, reported

    def bias_params(self) -> BiasParams | None:
        """The geolocation bias's magnitudes (sitl.sensor_bias.BiasParams), None when ``bias`` is off."""
        if not self.bias:
            return None
        return BiasParams(
            nav_sigma_m=self.bias_nav_m,
            nav_tau_s=self.bias_nav_tau_s,
            attitude_sigma_rad=self.bias_att_mrad * 1e-3,
        )


# ---------------------------------------------------------------- the run


@dataclass
class UavRuntime:
    """One UAV of a run: ``name`` (uav1...), ``uav_id``, MAVLink ``sysid``, its emulated ``vehicle`` or
    pose ``source``, its ``sensor``, and the ``listen`` addresses to print."""

    name: str
    uav_id: int
    sysid: int
    sensor: UavSensor
    vehicle: Vehicle | None = None
    source: object | None = None
    listen: list[str] = field(default_factory=list)


class Run:
    """A running SITL: :meth:`start`, :meth:`run` (blocks until stopped or the duration), :meth:`stop`."""

    def __init__(self, config: RunConfig):
        self.config = config
        self.clock = SimClock(speedup=config.speedup)
        self.traffic: Traffic | None = None
        self.bus: Bus | None = None
        self.recorder: RunRecorder | None = None
        self.uavs: list[UavRuntime] = []
        self.loop: SensorLoop | None = None
        self.centre_xy_m: tuple[float, float] = ORBIT_CENTRE_XY_M
        self._stop = threading.Event()
        self._started = False
        self.live = None  # the live SUMO traffic (sitl.traffic.sumo_live), when the town runs on SUMO
        self._sumo_tmp = None
        self._truth_written = False
        self._bias_log: dict[int, list[list[float]]] = {}  # uav_id -> [seq, t_s, x, y, z] per recorded scan
        self._bias_meta_written = False

    # --- lifecycle -----------------------------------------------------------------------------
    def start(self) -> Run:
        cfg = self.config
        try:
            self.traffic = self._build_traffic()
            if cfg.orbit_centre_xy_m is not None:
                self.centre_xy_m = tuple(cfg.orbit_centre_xy_m)
            elif cfg.traffic_path is not None:
                self.centre_xy_m = traffic_centre(self.traffic)
            if cfg.record_dir is not None:
                self.recorder = RunRecorder(cfg.record_dir)
                if self.live is None:  # live SUMO's truth is written when the run stops
                    self.recorder.write_truth(self.traffic)
            self.bus = Bus(cfg.zenoh).open()
            if cfg.pose_from:
                self._start_pose_from()
            else:
                self._start_emulated()
            for u in self.uavs:
                self.bus.declare_publisher(u.sensor.key)
                self.bus.declare_alive(keys.alive_key(cfg.swarm, "sensor", f"uav{u.uav_id}"))
            on_pub = None
            if self.recorder is not None:
                on_pub = self._record_scan if cfg.bias else self.recorder.record_scan
            self.loop = SensorLoop([u.sensor for u in self.uavs], self.bus.publish, on_pub)
            if self.recorder is not None:
                self.recorder.write_meta(self.meta())
        except BaseException:
            self.stop()
            raise
        self._started = True
        return self

    def _record_scan(self, scan: Scan) -> None:
        """Record a scan and keep the navigation bias it was taken with (for meta.json's per-scan log)."""
        self.recorder.record_scan(scan)
        if scan.nav_bias_enu is not None:
            self._bias_log.setdefault(scan.batch.uav_id, []).append(
                [scan.batch.seq, scan.batch.t_s, *(float(v) for v in scan.nav_bias_enu)]
            )

    @property
    def live_sumo(self) -> bool:
        """Whether this run's traffic is the live SUMO town."""
        return self.config.scenario == "town" and self.config.traffic_model == "sumo"

    def _build_live_sumo(self):
        import tempfile

        from sitl.traffic.sumo_live import LiveSumoTraffic, SumoTrafficConfig

        cfg = self.config
        if cfg.record_dir is not None:
            work = Path(cfg.record_dir) / "sumo"
        else:
            self._sumo_tmp = tempfile.TemporaryDirectory(prefix="groundwatch-sumo-")
            work = Path(self._sumo_tmp.name)
        centre = cfg.orbit_centre_xy_m if cfg.orbit_centre_xy_m is not None else ORBIT_CENTRE_XY_M
        o = cfg.origin
        live = LiveSumoTraffic(SumoTrafficConfig(
            network=cfg.sumo.network,
            vehicles=cfg.scenario_vehicles if cfg.scenario_vehicles is not None else SUMO_TOWN_VEHICLES,
            inject=cfg.sumo.inject,
            seed=cfg.seed,
            duration_s=cfg.duration_s if cfg.duration_s is not None else cfg.traffic_duration_s,
            step_s=cfg.sumo.step_s,
            warmup_s=cfg.sumo.warmup_s,
            centre_enu_m=tuple(centre),
            offset_enu_m=None if cfg.traffic_offset_xy_m == (0.0, 0.0) else tuple(cfg.traffic_offset_xy_m),
            origin=None if o is None else (o.lat_deg, o.lon_deg, o.alt_m),
            work_dir=str(work),
        ))
        self.live = live
        return live.start()

    def _build_traffic(self) -> Traffic:
        cfg = self.config
        if cfg.traffic_path is not None:
            return load_traffic(cfg.traffic_path, cfg.origin, cfg.traffic_offset_xy_m)
        if self.live_sumo:
            return self._build_live_sumo()
        opts = {}
        if cfg.scenario_vehicles is not None:
            if cfg.scenario != "town":
                raise ValueError(
                    f"vehicles={cfg.scenario_vehicles}: only the town scenario takes a vehicle count"
                )
            opts["n_vehicles"] = cfg.scenario_vehicles
        if cfg.traffic_duration_s is not None:
            opts["duration_s"] = cfg.traffic_duration_s
        return build_scenario(cfg.scenario, cfg.seed, **opts)

    def _sensor_config(self, index: int, traffic_offset_s: float, clock_offset_s: float) -> SensorConfig:
        cfg = self.config
        model, reported = cfg.sensor_model(index)
        return SensorConfig(
            uav_id=index + 1,
            swarm=cfg.swarm,
            sensor_id=cfg.sensor_id,
            rate_hz=cfg.rate_hz,
            latency_s=cfg.latency_s,
            latency_jitter_s=cfg.latency_jitter_s,
            model=model,
            reported_noise=reported,
            seed=cfg.seed,
            traffic_offset_s=traffic_offset_s,
            clock_offset_s=clock_offset_s,
            bias=cfg.bias_params(),
        )

    def _start_emulated(self) -> None:
        cfg = self.config
        spec = parse_gimbal(cfg.gimbal)
        specs = uavs(cfg.uavs, self.centre_xy_m, cfg.orbit_radius_m, cfg.orbit_speed_mps)
        clock_offset = self.clock.unix_at_boot_s if cfg.detections_clock == "unix" else 0.0
        sr = (
            {g: cfg.stream_rate_hz for g in ("EXT_STAT", "POSITION", "EXTRA1", "EXTRA2", "EXTRA3")}
            if cfg.stream_rate_hz > 0 and cfg.flavour == ARDUPILOT
            else {}
        )
        for i, u in enumerate(specs):
            vcfg = VehicleConfig(
                instance=i,
                flavour=cfg.flavour,
                frame=cfg.frame,
                host=cfg.host,
                tcp_base_port=cfg.base_port if cfg.base_port else ARDUPILOT_TCP_BASE_PORT,
                tcp_port=0 if cfg.base_port == 0 else None,
                udpout=cfg.udp_target(i),
                hold_udp_until_tcp_client=cfg.udp_waits_for_tcp,
                origin=cfg.origin,
                sr_rates_hz=sr,
                statustext_jsonl=self.recorder.statustext_path(i + 1) if self.recorder else None,
            )
            mount = default_mount(cfg.flavour) if cfg.mount == "auto" else cfg.mount
            gimbal = Gimbal(pointing_for(spec, self.traffic, self.centre_xy_m), mount=mount)
            vehicle = Vehicle(vcfg, u.flight, clock=self.clock, gimbal=gimbal)
            sensor = UavSensor(
                self._sensor_config(i, 0.0, clock_offset),
                self.traffic,
                EmulatedPose(u.flight, gimbal, self.clock),
                start_s=0.0,
            )
            runtime = UavRuntime(u.name, i + 1, vehicle.sysid, sensor, vehicle=vehicle)
            self.uavs.append(runtime)
            vehicle.start()
            runtime.listen = self._listen_of(vehicle)

    def _listen_of(self, v: Vehicle) -> list[str]:
        out = []
        if v.tcp_port is not None:
            out.append(f"tcp:{v.config.host}:{v.tcp_port}")
        if v.config.udpout is not None:
            out.append(f"udpout:{v.config.udpout}")
        return out

    def _start_pose_from(self) -> None:
        from sitl.pose_from import MavlinkPoseSource

        cfg = self.config
        spec = parse_gimbal(cfg.gimbal)
        origin: GeodeticOrigin | None = cfg.origin
        for i, url in enumerate(cfg.pose_from):
            src = MavlinkPoseSource(url, origin, need_unix_time=cfg.detections_clock == "unix")
            runtime = UavRuntime(f"uav{i + 1}", i + 1, 0, sensor=None, source=src)  # type: ignore[arg-type]
            self.uavs.append(runtime)
            src.start(cfg.pose_from_timeout_s)
            origin = src.origin
            start = src.now_s()
            k0 = math.ceil(start * cfg.rate_hz - 1e-9)
            t0 = scan_time(k0, cfg.rate_hz)
            src.set_fallback_pointing(pointing_for(spec, self.traffic, self.centre_xy_m, traffic_offset_s=t0))
            clock_offset = src.unix_offset_s if cfg.detections_clock == "unix" else 0.0
            runtime.sensor = UavSensor(
                self._sensor_config(i, t0, clock_offset), self.traffic, src, start_s=t0
            )
            runtime.sysid = src.target_system
            runtime.listen = [f"pose-from={url}"]

    def run(self, stop: threading.Event | None = None) -> None:
        """Publish detections until ``stop`` (or :meth:`request_stop`) or the duration."""
        if not self._started:
            raise RuntimeError("run: start() first")
        stop = stop if stop is not None else self._stop
        dur = self.config.duration_s
        if dur is not None:  # every scan and publication up to the duration, however late the loop runs
            for u in self.uavs:
                u.sensor.end_s = u.sensor.config.traffic_offset_s + dur
        self.loop.run(stop, until=self._stop.is_set)

    def request_stop(self) -> None:
        self._stop.set()

    def elapsed_s(self) -> float:
        """Sim seconds since the run started (the first UAV's clock)."""
        if self.config.pose_from and self.uavs and self.uavs[0].sensor is not None:
            s = self.uavs[0].sensor
            return s.pose.now_s() - s.config.traffic_offset_s
        return self.clock.now_s()

    def stop(self) -> None:
        """Stop the vehicles and pose links, close the bus and the record (idempotent)."""
        for u in self.uavs:
            if u.vehicle is not None:
                u.vehicle.stop()
            if u.source is not None:
                u.source.stop()
        if self.bus is not None:
            self.bus.close()
        if self.live is not None:
            self.live.close()
            if self.config.record_dir is not None and not self._truth_written:
                self._truth_written = True
                try:
                    _LOG.info("live SUMO truth written: %s", self.live.write_truth(self.config.record_dir))
                except OSError as exc:
                    _LOG.error("live SUMO truth not written: %s", exc)
        if self._sumo_tmp is not None:
            self._sumo_tmp.cleanup()
            self._sumo_tmp = None
        if self.recorder is not None:
            if self._started and self.config.bias and not self._bias_meta_written:
                self.recorder.write_meta(self.meta())  # again, now with the per-scan navigation bias
                self._bias_meta_written = True
            self.recorder.close()

    # --- reporting -----------------------------------------------------------------------------
    def endpoint_lines(self) -> list[str]:
        """One line per UAV: ``uav1 sysid=1 tcp:127.0.0.1:5760 udpout:127.0.0.1:14550 detections=KEY``."""
        return [
            " ".join([u.name, f"sysid={u.sysid}", *u.listen, f"detections={u.sensor.key}"]) for u in self.uavs
        ]

    def ready_line(self) -> str:
        cfg, o = self.config, self.config.origin if not self.config.pose_from else self.uavs[0].source.origin
        zen = ",".join(cfg.zenoh.listen + cfg.zenoh.connect)
        return (
            f"READY uavs={len(self.uavs)} swarm={cfg.swarm} zenoh={zen} clock={cfg.detections_clock} "
            f"origin={o.lat_deg},{o.lon_deg},{o.alt_m} rate_hz={cfg.rate_hz} latency_s={cfg.latency_s}"
        )

    def stats(self) -> dict:
        return {u.name: dict(u.sensor.stats) for u in self.uavs if u.sensor is not None}

    def meta(self) -> dict:
        """meta.json's content. With the bias on (only then: a bias-free record is as before) it also holds
        ``bias`` (the magnitudes) and, per UAV, ``bias``: the realisation (``seed_key``, the constant
        ``attitude_bias_rad`` [d_az, d_el]) and ``nav_bias_per_scan``, one row ``[seq, t_s, x, y, z]`` per
        recorded scan (``t_s`` as in the batch; ``x, y, z`` ENU m = true - reported position: the placed
        targets are shifted by about minus it); the rows are filled in when the run stops."""
        cfg = self.config
        o = cfg.origin if not cfg.pose_from else self.uavs[0].source.origin
        out = {
            "scenario": cfg.scenario,
            "traffic_model": cfg.traffic_model if cfg.scenario == "town" else None,
            "sumo": None if self.live is None else {
                "network": cfg.sumo.network.kind, "inject": dict(cfg.sumo.inject), "step_s": cfg.sumo.step_s,
                "warmup_s": cfg.sumo.warmup_s, "placement": self.live.placement_json()},
            "traffic": cfg.traffic_path,
            "seed": cfg.seed,
            "speedup": cfg.speedup,
            "origin": {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg, "alt_m": o.alt_m},
            "orbit_centre_xy_m": list(self.centre_xy_m),
            "detections_clock": cfg.detections_clock,
            "unix_at_boot_s": self.clock.unix_at_boot_s if not cfg.pose_from else None,
            "rate_hz": cfg.rate_hz,
            "latency_s": cfg.latency_s,
            "latency_jitter_s": cfg.latency_jitter_s,
            "gimbal": cfg.gimbal,
            "noise": cfg.noise if isinstance(cfg.noise, str) else list(cfg.noise.as_array()),
            "swarm": cfg.swarm,
            "uavs": [
                {
                    "name": u.name,
                    "uav_id": u.uav_id,
                    "sysid": u.sysid,
                    "key": u.sensor.key,
                    "listen": u.listen,
                    "traffic_offset_s": u.sensor.config.traffic_offset_s,
                    "clock_offset_s": u.sensor.config.clock_offset_s,
                    "sigmas": list(u.sensor.config.sigmas.as_array()),
                }
                for u in self.uavs
            ],
        }
        if cfg.bias:
            out["bias"] = cfg.bias_params().as_dict()
            for u, m in zip(self.uavs, out["uavs"], strict=True):
                if u.sensor is not None and u.sensor.bias is not None:
                    m["bias"] = {
                        **u.sensor.bias.as_dict(),
                        "nav_bias_columns": ["seq", "t_s", "x", "y", "z"],
                        "nav_bias_per_scan": list(self._bias_log.get(u.uav_id, [])),
                    }
        return out
