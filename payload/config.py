"""The onboard process's configuration: a TOML file (documented field by field in
``systemd/payload.example.toml``), overridden by command-line flags, validated once at start.

Sections and what reads them::

    [uav]      id, swarm                         keys (payload.keys), track ids, contributor bit
    [origin]   lat_deg, lon_deg, alt_m           the swarm's ENU origin (DESIGN.md "Local frame")
    [mavlink]  url, baud, ...                    the autopilot link (payload.adapters.mavlink_link)
    [pose]     mount, max_gap_s, max_wait_s, ...  the pose buffer (payload.pose_buffer)
    [zenoh]    mode, listen, connect, scouting, tls_*   the bus (payload.adapters.zenoh_bus.ZenohSettings)
    [sensor]   conversion                        detections -> ground measurements (eq. 5-6)
    [tracker]  TrackerConfig fields              payload.tracking.tracker
    [fusion]   FusionConfig fields, enabled      payload.tracking.track_fusion
    [process]  status_interval_s, log_level, state_directory, ...
    [map]      file, offset_enu_m                the road map (payload.adapters.road_map), optional

Every field has a default except ``uav.id`` and ``mavlink.url``; numbers are bounded (the [tracker]
and [fusion] ones that their dataclasses only ask to be positive by ``_UPPER``); unknown sections and
fields are refused (a misspelt field would otherwise be silently ignored). A refusal is a :class:`ConfigError`
(a ValueError) reading ``"<section>.<field>: <value>: <reason>"``, e.g.
``"uav.id: 0: must be an integer in 1..64"``.

MAVLink 2 signing (issue 7) is the ``mavlink.signing_*`` fields
(:meth:`MavlinkSection.signing_settings`; the key file must be readable by its owner only).
Zenoh TLS (issue 7) is the ``zenoh.tls_*`` fields (:meth:`ZenohSection.tls_settings`, mapped onto
``ZenohSettings.tls``; the files must exist and be readable); off, the process warns loudly at start.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from payload.adapters.mavlink_link import parse_url
from payload.adapters.mavlink_signing import SigningSettings
from payload.adapters.zenoh_acl import swarm_access_control
from payload.adapters.zenoh_bus import MODES, TlsSettings, ZenohSettings, check_endpoint
from payload.keys import MAX_UAV_ID, MIN_UAV_ID, KeySpaceError, swarm_prefix
from payload.maths.measurement import METHODS
from payload.tracking.track_fusion import FusionConfig
from payload.tracking.tracker import TrackerConfig

__all__ = [
    "Config",
    "ConfigError",
    "FusionSection",
    "GimbalSection",
    "MapSection",
    "MavlinkSection",
    "OriginSection",
    "PoseSection",
    "ProcessSection",
    "SensorSection",
    "UavSection",
    "ZenohSection",
    "check_bool",
    "check_choice",
    "check_number",
    "check_str",
    "error_reason",
    "load_config",
    "parse_config",
    "parse_mavlink_url",
    "parse_toml_text",
    "read_config_text",
]

LOG_LEVELS = ("debug", "info", "warning", "error")
MAV_COMP_ID_ONBOARD_COMPUTER = 191
CLOCKS = ("system_time", "timesync", "boot")
POSITION_SOURCES = ("global", "local")


class ConfigError(ValueError):
    """A refused configuration value: ``"<field>: <value>: <reason>"``; ``field`` is dotted."""

    def __init__(self, field_name: str, value: object, reason: str):
        self.field = field_name
        self.value = value
        self.reason = reason
        shown = field_name if field_name.isprintable() else repr(field_name)  # one line, whatever the key
        super().__init__(f"{shown}: {_shown(value)}: {reason}")


MAX_SHOWN_CHARS = 200  # a refused value is quoted up to this many characters


def _shown(value: object) -> str:
    """``repr`` of a refused value for a message, cut to MAX_SHOWN_CHARS."""
    text = repr(value)
    return text if len(text) <= MAX_SHOWN_CHARS else f"{text[:MAX_SHOWN_CHARS]}... ({len(text)} characters)"


MAX_CONFIG_BYTES = 1 << 20  # a configuration file is a few kB; /dev/zero or a log given by mistake is not


def read_config_text(path: str | Path, field_name: str = "config") -> str:
    """The UTF-8 text of a configuration file, at most MAX_CONFIG_BYTES (read no further, so that a
    device or a huge file given by mistake is refused, not read for ever).

    Raises:
        ConfigError: ``field_name``: unreadable (the OS's reason), too large, or not UTF-8 (its line).
    """
    p = Path(path)
    try:
        with open(p, "rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError(field_name, str(p), f"cannot be read ({exc.strerror or exc})") from None
    except ValueError as exc:  # an embedded NUL in the path
        raise ConfigError(field_name, str(p), f"cannot be read ({exc})") from None
    if len(raw) > MAX_CONFIG_BYTES:
        why = f"larger than {MAX_CONFIG_BYTES} bytes: not a configuration file"
        raise ConfigError(field_name, str(p), why)
    try:
        return raw.decode("utf-8").removeprefix("\ufeff")  # a byte-order mark (Windows editors) is no key
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        why = f"line {line}: not UTF-8 text (byte {raw[exc.start]:#04x})"
        raise ConfigError(field_name, str(p), why) from None


def parse_toml_text(text: str, field_name: str = "config", value: object = None) -> dict[str, Any]:
    """``tomllib.loads`` with every failure a ConfigError: the syntax error with tomllib's line and
    column, or nesting too deep for the parser (tomllib recurses: ``a = [[[[...]]]]``)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(field_name, value, f"not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(field_name, value, "not valid TOML (arrays or tables nested too deeply)") from None


# ----------------------------------------------------------------------------- value checks
# Shared with the ground link's configuration (groundlink.config): one wording for every refusal.


def check_number(name: str, v: object, lo: float | None = None, hi: float | None = None, *,
            lo_open: bool = False, integer: bool = False) -> float | int:
    kind = "an integer" if integer else "a number"
    ok_type = isinstance(v, int) if integer else isinstance(v, int | float)
    if isinstance(v, bool) or not ok_type:
        raise ConfigError(name, v, f"must be {kind}")
    if not integer and not math.isfinite(v):
        raise ConfigError(name, v, "must be finite")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ConfigError(name, v, f"must be {'>' if lo_open else '>='} {lo}")
    if hi is not None and v > hi:
        raise ConfigError(name, v, f"must be <= {hi}")
    return int(v) if integer else float(v)


def check_bool(name: str, v: object) -> bool:
    if not isinstance(v, bool):
        raise ConfigError(name, v, "must be true or false")
    return v


def check_choice(name: str, v: object, choices: tuple[str, ...]) -> str:
    if v not in choices:
        raise ConfigError(name, v, f"must be one of {', '.join(choices)}")
    return v  # type: ignore[return-value]


def check_str(name: str, v: object) -> str:
    if not isinstance(v, str):
        raise ConfigError(name, v, "must be a string")
    return v


def parse_mavlink_url(url: object, field_name: str = "mavlink.url") -> tuple[str, str, int | None]:
    """``(kind, address, baud)`` of a MAVLink URL, in the link's own grammar
    (:func:`payload.adapters.mavlink_link.parse_url`): ``udpin:HOST:PORT`` (listen), ``udpout:HOST:PORT``
    (send to), ``udp:`` (= udpin), ``tcp:HOST:PORT`` (connect), or a serial device ``/dev/ttyACM0``
    with an optional ``,BAUD`` or ``:BAUD`` (``serial:`` prefix optional)."""
    try:
        return parse_url(url)  # type: ignore[arg-type]
    except ValueError as exc:
        raise ConfigError(field_name, url, error_reason(exc)) from None


# ----------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class UavSection:
    """``[uav]``: ``id`` 1..64 (keys, track id prefix, contributor bit); ``swarm`` key segment."""

    id: int = 0
    swarm: str = "groundwatch"

    def __post_init__(self) -> None:
        check_number("uav.id", self.id, MIN_UAV_ID, MAX_UAV_ID, integer=True)
        try:
            swarm_prefix(check_str("uav.swarm", self.swarm))
        except KeySpaceError as exc:
            raise ConfigError("uav.swarm", self.swarm, exc.why) from None


@dataclass(frozen=True)
class OriginSection:
    """``[origin]``: the swarm's ENU origin, WGS-84 degrees and metres (height above the ellipsoid as
    the autopilot reports it in GLOBAL_POSITION_INT ``alt``, AMSL in practice)."""

    lat_deg: float = 51.35
    lon_deg: float = -2.0
    alt_m: float = 120.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "lat_deg", check_number("origin.lat_deg", self.lat_deg, -90.0, 90.0))
        object.__setattr__(self, "lon_deg", check_number("origin.lon_deg", self.lon_deg, -180.0, 180.0))
        object.__setattr__(self, "alt_m", check_number("origin.alt_m", self.alt_m, -1000.0, 1.0e5))


@dataclass(frozen=True)
class MavlinkSection:
    """``[mavlink]``: the link to this UAV's autopilot (example file for each field)."""

    url: str = ""
    baud: int = 57600
    system_id: int = 0
    autopilot_component_id: int = 1
    component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER
    heartbeat_hz: float = 1.0
    stream_hz: float = 10.0
    link_timeout_s: float = 3.0
    statustext_interval_s: float = 10.0
    clock: str = "system_time"
    position_source: str = "global"
    signing_enabled: bool = False
    signing_key_file: str = ""
    signing_allow_unsigned: bool = False
    signing_link_id: int = 0

    def __post_init__(self) -> None:
        parse_mavlink_url(self.url)
        check_bool("mavlink.signing_enabled", self.signing_enabled)
        check_bool("mavlink.signing_allow_unsigned", self.signing_allow_unsigned)
        check_str("mavlink.signing_key_file", self.signing_key_file)
        check_number("mavlink.signing_link_id", self.signing_link_id, 0, 255, integer=True)
        if self.signing_enabled:
            if not self.signing_key_file:
                raise ConfigError("mavlink.signing_key_file", "", "required when signing_enabled is true")
            self.signing_settings()  # the key file is checked at start (and by --check)
        check_choice("mavlink.clock", self.clock, CLOCKS)
        check_choice("mavlink.position_source", self.position_source, POSITION_SOURCES)
        check_number("mavlink.baud", self.baud, 300, 4_000_000, integer=True)
        check_number("mavlink.system_id", self.system_id, 0, 255, integer=True)
        check_number("mavlink.autopilot_component_id", self.autopilot_component_id, 1, 255, integer=True)
        check_number("mavlink.component_id", self.component_id, 1, 255, integer=True)
        for name, hi in (("heartbeat_hz", 50.0), ("stream_hz", 400.0)):
            v = check_number(f"mavlink.{name}", getattr(self, name), 0.0, hi, lo_open=True)
            object.__setattr__(self, name, v)
        for name in ("link_timeout_s", "statustext_interval_s"):
            object.__setattr__(
                self, name, check_number(f"mavlink.{name}", getattr(self, name), 0.0, 3600.0, lo_open=True)
            )

    @property
    def endpoint(self) -> tuple[str, str, int | None]:
        """:func:`parse_mavlink_url` of ``url``: (kind, address, baud)."""
        return parse_mavlink_url(self.url)

    def signing_settings(self) -> SigningSettings | None:
        """The link's MAVLink 2 signing (payload.adapters.mavlink_signing), None when not enabled.

        Raises:
            ConfigError: ``mavlink.signing_key_file`` unreadable, readable by group or others, or
                not 32 raw bytes / 64 hex characters.
        """
        if not self.signing_enabled:
            return None
        try:
            return SigningSettings.from_file(
                self.signing_key_file, self.signing_link_id, self.signing_allow_unsigned
            )
        except ValueError as exc:
            raise ConfigError("mavlink.signing_key_file", self.signing_key_file, str(exc)) from None


@dataclass(frozen=True)
class GimbalSection:
    """``[gimbal]``: how GIMBAL_DEVICE_ATTITUDE_STATUS's quaternion is read (with ``pose.mount = "gimbal"``).

    ``attitude``: ``flags`` (as the report's flags say: roll and pitch against the horizon, yaw against
    the heading or North; the gimbal protocol, PX4), ``body`` (relative to the vehicle body whatever
    the flags say: ArduPilot's servo mount, MNT1_TYPE 1, which sends its servo angles under ROLL_LOCK |
    PITCH_LOCK) or ``earth`` (the full attitude against North and the horizon, whatever the flags say).
    payload.maths.frames.gimbal_rotation_to_ned.
    """

    attitude: str = "flags"

    def __post_init__(self) -> None:
        check_choice("gimbal.attitude", self.attitude, ("flags", "body", "earth"))


@dataclass(frozen=True)
class PoseSection:
    """``[pose]``: the pose buffer (payload.pose_buffer.PoseBuffer) and when a detection's pose is good.

    ``mount``: ``gimbal`` (vehicle attitude composed with GIMBAL_DEVICE_ATTITUDE_STATUS), ``fixed``
    (bolted to the airframe at ``mount_q``, body FRD, w x y z) or ``earth`` (earth-stabilised, sensor
    frame NED: the paper's case); ``lever_arm_frd_m`` sensor position in the body frame (m);
    ``max_gap_s``: a detection time needs a pose sample of each stream within this on both sides;
    ``max_extrapolation_s``: how far past the newest sample a pose is extrapolated; ``max_wait_s``: how
    long (wall clock) a detection newer than the newest pose waits for it before it counts as stale;
    ``capacity``: samples kept per stream.
    """

    mount: str = "gimbal"
    mount_q: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)
    lever_arm_frd_m: tuple[float, ...] = (0.0, 0.0, 0.0)
    max_gap_s: float = 0.5
    max_extrapolation_s: float = 0.1
    max_wait_s: float = 0.5
    capacity: int = 512

    def __post_init__(self) -> None:
        check_choice("pose.mount", self.mount, ("gimbal", "fixed", "earth"))
        for name, n in (("mount_q", 4), ("lever_arm_frd_m", 3)):
            v = getattr(self, name)
            if isinstance(v, str) or not isinstance(v, list | tuple) or len(v) != n:
                raise ConfigError(f"pose.{name}", v, f"must be a list of {n} numbers")
            object.__setattr__(self, name,
                               tuple(check_number(f"pose.{name}[{i}]", x) for i, x in enumerate(v)))
        norm = math.sqrt(sum(x * x for x in self.mount_q))
        if abs(norm - 1.0) > 1e-2:
            why = f"must be a unit quaternion (norm {norm:.4g})"
            raise ConfigError("pose.mount_q", list(self.mount_q), why)
        for name, lo_open in (("max_gap_s", True), ("max_extrapolation_s", False), ("max_wait_s", False)):
            v = check_number(f"pose.{name}", getattr(self, name), 0.0, 60.0, lo_open=lo_open)
            object.__setattr__(self, name, v)
        check_number("pose.capacity", self.capacity, 2, 1_000_000, integer=True)


@dataclass(frozen=True)
class ZenohSection:
    """``[zenoh]``: the bus (:class:`~payload.adapters.zenoh_bus.ZenohSettings`)."""

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    tls_enabled: bool = False
    tls_ca_file: str = ""
    tls_cert_file: str = ""
    tls_key_file: str = ""
    tls_mtls: bool = True
    tls_access_control: bool = True

    def __post_init__(self) -> None:
        check_choice("zenoh.mode", self.mode, MODES)
        check_bool("zenoh.tls_enabled", self.tls_enabled)
        check_bool("zenoh.tls_mtls", self.tls_mtls)
        check_bool("zenoh.tls_access_control", self.tls_access_control)
        for name in ("tls_ca_file", "tls_cert_file", "tls_key_file"):
            check_str(f"zenoh.{name}", getattr(self, name))
        self.tls_settings()
        for name in ("listen", "connect"):
            v = getattr(self, name)
            if isinstance(v, str) or not isinstance(v, list | tuple):
                why = "must be a list of endpoints like ['tcp/127.0.0.1:7447']"
                raise ConfigError(f"zenoh.{name}", v, why)
            object.__setattr__(self, name, tuple(v))
            for i, ep in enumerate(getattr(self, name)):
                try:
                    check_endpoint(f"{name}[{i}]", ep, listen=name == "listen")
                except ValueError as exc:
                    raise ConfigError(f"zenoh.{name}[{i}]", ep, error_reason(exc)) from None
        check_bool("zenoh.multicast_scouting", self.multicast_scouting)
        check_bool("zenoh.gossip_scouting", self.gossip_scouting)
        try:
            self.settings()
        except ValueError as exc:
            field_name = str(exc).split("=", 1)[0].removeprefix("zenoh.")
            raise ConfigError(f"zenoh.{field_name}", getattr(self, field_name, None),
                              error_reason(exc)) from None

    def tls_settings(self) -> TlsSettings | None:
        """The ``tls_*`` fields as TlsSettings (None unless ``tls_enabled``); each file must exist and
        be readable, else ConfigError ``zenoh.tls_<name>_file``."""
        if not self.tls_enabled:
            return None
        try:
            return TlsSettings(self.tls_ca_file, self.tls_cert_file, self.tls_key_file, mtls=self.tls_mtls)
        except ValueError as exc:
            name = "tls_" + str(exc).split("=", 1)[0].removeprefix("zenoh.tls.")
            raise ConfigError(f"zenoh.{name}", getattr(self, name, None), error_reason(exc)) from None

    def settings(self, swarm: str | None = None) -> ZenohSettings:
        """The bus settings; with TLS, ``tls_access_control`` and ``swarm`` given, zenoh's access control
        for that swarm (payload.adapters.zenoh_acl, certificate names uav1..uav64 and groundlink)."""
        extra: dict[str, object] = {}
        if self.tls_enabled and self.tls_access_control and swarm is not None:
            extra["access_control"] = swarm_access_control(swarm, range(MIN_UAV_ID, MAX_UAV_ID + 1))
        return ZenohSettings(
            mode=self.mode,  # type: ignore[arg-type]
            listen=self.listen,
            connect=self.connect,
            multicast_scouting=self.multicast_scouting,
            gossip_scouting=self.gossip_scouting,
            tls=self.tls_settings(),
            extra=extra,
        )


GROUND_MODELS = ("flat", "none")


@dataclass(frozen=True)
class SensorSection:
    """``[sensor]``: ``conversion`` of detections to the ground plane, ``debiased`` or ``linearised``
    (payload.maths.measurement, eq. 5-6); ``ground``: ``"flat"`` (a ground vehicle is on flat ground at
    ``ground_alt_m``, metres like ``[origin] alt_m``, default the origin's altitude; its height below
    the sensor is a measurement too, to within ``sigma_height_m``: payload.maths.ground_constraint) or
    ``"none"`` (the paper's eq. 5: the vertical coordinate dropped)."""

    conversion: str = "debiased"
    ground: str = "flat"
    ground_alt_m: float | None = None
    sigma_height_m: float = 1.0

    def __post_init__(self) -> None:
        check_choice("sensor.conversion", self.conversion, METHODS)
        check_choice("sensor.ground", self.ground, GROUND_MODELS)
        if self.ground_alt_m is not None:
            object.__setattr__(self, "ground_alt_m",
                               check_number("sensor.ground_alt_m", self.ground_alt_m, -1000.0, 1.0e4))
        object.__setattr__(self, "sigma_height_m",
                           check_number("sensor.sigma_height_m", self.sigma_height_m, 0.0, 1.0e3))

    def ground_z_enu(self, origin: OriginSection) -> float | None:
        """The ground's ENU height (m) under ``origin`` for the flat model, None for ``"none"``."""
        if self.ground == "none":
            return None
        return 0.0 if self.ground_alt_m is None else self.ground_alt_m - origin.alt_m


@dataclass(frozen=True)
class FusionSection:
    """``[fusion]``: ``enabled`` and ``delay_s`` (fuse at the own scan time minus this, so that every
    UAV's batch of that scan has arrived and all UAVs fuse the same inputs), plus every
    :class:`~payload.tracking.track_fusion.FusionConfig` field (``fusion`` holds them)."""

    enabled: bool = True
    delay_s: float = 0.0
    fusion: FusionConfig = field(default_factory=FusionConfig)

    def __post_init__(self) -> None:
        check_bool("fusion.enabled", self.enabled)
        object.__setattr__(self, "delay_s", check_number("fusion.delay_s", self.delay_s, 0.0, 60.0))


@dataclass(frozen=True)
class MapSection:
    """``[map]``: the road map, optional (DESIGN.md "The road map"): ``file`` a SUMO network
    (``.net.xml``; empty: no map) and ``offset_enu_m`` ``[X, Y]`` (ENU = network coordinates + offset) for
    a network without geo-reference (``[]`` or unset: none); a geo-referenced one is placed by its own
    projection about ``[origin]`` and takes no offset. The file is read, placed and checked by :meth:`load`
    (payload.adapters.road_map), which the processes call at start (and ``--check``)."""

    file: str = ""
    offset_enu_m: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        check_str("map.file", self.file)
        if isinstance(self.offset_enu_m, list | tuple) and len(self.offset_enu_m) == 0:
            object.__setattr__(self, "offset_enu_m", None)  # [] in TOML: no offset
        if self.offset_enu_m is not None:
            v = self.offset_enu_m
            if (not isinstance(v, list | tuple) or len(v) != 2
                    or not all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                               for x in v)):
                raise ConfigError("map.offset_enu_m", v, "must be [X, Y], two finite numbers (metres)")
            if max(abs(x) for x in v) > 1.0e6:
                raise ConfigError("map.offset_enu_m", v, "must be within 1,000 km of the origin")
            object.__setattr__(self, "offset_enu_m", (float(v[0]), float(v[1])))
            if not self.file:
                raise ConfigError("map.offset_enu_m", v, "given without map.file")

    def load(self, origin: OriginSection):
        """The placed :class:`payload.adapters.road_map.RoadMap`, or None without ``file``; ConfigError
        with the reason for a map that is missing, not a SUMO network, needs an offset it lacks (or has
        one it must not: a geo-referenced network), or lies far from the origin."""
        if not self.file:
            return None
        from payload.adapters.road_map import MapError, load_road_map

        try:
            return load_road_map(self.file, (origin.lat_deg, origin.lon_deg, origin.alt_m), self.offset_enu_m)
        except MapError as exc:
            raise ConfigError("map.file", self.file, exc.reason) from None


@dataclass(frozen=True)
class ProcessSection:
    """``[process]``: ``status_interval_s`` between status lines (wall s); ``log_level``;
    ``state_directory`` holding the boot counter that keeps track ids unique across restarts
    (payload.tracking.ids; empty: no file, the boot number then comes from the wall clock)."""

    status_interval_s: float = 10.0
    log_level: str = "info"
    state_directory: str = "/var/lib/groundwatch-payload"

    def __post_init__(self) -> None:
        object.__setattr__(
            self,
            "status_interval_s",
            check_number("process.status_interval_s", self.status_interval_s, 0.0, 86400.0, lo_open=True),
        )
        check_choice("process.log_level", self.log_level, LOG_LEVELS)
        check_str("process.state_directory", self.state_directory)


@dataclass(frozen=True)
class Config:
    """The whole configuration (module doc); build with :func:`load_config` or :func:`parse_config`."""

    uav: UavSection
    mavlink: MavlinkSection
    origin: OriginSection = field(default_factory=OriginSection)
    pose: PoseSection = field(default_factory=PoseSection)
    gimbal: GimbalSection = field(default_factory=GimbalSection)
    zenoh: ZenohSection = field(default_factory=ZenohSection)
    sensor: SensorSection = field(default_factory=SensorSection)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    fusion: FusionSection = field(default_factory=FusionSection)
    process: ProcessSection = field(default_factory=ProcessSection)
    map: MapSection = field(default_factory=MapSection)

    @property
    def state_path(self) -> Path | None:
        return Path(self.process.state_directory) if self.process.state_directory else None


# ----------------------------------------------------------------------------- parsing

_SECTIONS: dict[str, type] = {
    "uav": UavSection,
    "origin": OriginSection,
    "mavlink": MavlinkSection,
    "pose": PoseSection,
    "gimbal": GimbalSection,
    "zenoh": ZenohSection,
    "sensor": SensorSection,
    "tracker": TrackerConfig,
    "fusion": FusionSection,
    "process": ProcessSection,
    "map": MapSection,
}
_REQUIRED = (("uav", "id"), ("mavlink", "url"))


def error_reason(exc: Exception) -> str:
    """The reason part of a ValueError of another module (``"X.f=v: reason"`` -> ``"reason"``)."""
    text = str(exc)
    head, sep, tail = text.partition(": ")
    return tail if sep and "=" in head else text


def _field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_")]


def _build(section: str, cls: type, table: Mapping[str, Any]) -> Any:
    if not isinstance(table, Mapping):
        raise ConfigError(section, table, "must be a table ([section])")
    table = dict(table)
    own_names = ["enabled", "delay_s"] if cls is FusionSection else []
    names = own_names + _field_names(FusionConfig if cls is FusionSection else cls)
    for key in table:
        if key not in names:
            known = ", ".join(sorted(names))
            raise ConfigError(f"{section}.{key}", table[key], f"unknown field (known: {known})")
    if cls is FusionSection:
        own = {k: table.pop(k) for k in ("enabled", "delay_s") if k in table}
        return FusionSection(**own, fusion=_build_foreign("fusion", FusionConfig, table))
    if cls in (TrackerConfig,):
        return _build_foreign(section, cls, table)
    return cls(**table)


# Upper bounds of the [tracker] and [fusion] numbers that their dataclasses only ask to be finite and
# positive: far beyond any sensible value (a ground vehicle, a swarm on one radio), short of the values
# that overflow the filter's covariances into NaN (sigma_m = 1e308) or make a time-out never end.
_UPPER = {
    "alpha": (100.0, "1/s, the Singer manoeuvre rate"),
    "sigma_m": (100.0, "m/s^2"),
    "max_position_std_m": (1.0e5, "m"),
    "max_speed_mps": (1000.0, "m/s"),
    "max_accel_mps2": (1000.0, "m/s^2"),
    "init_exclusion_d2": (1.0e6, "a squared Mahalanobis distance"),
    "max_dt_s": (86400.0, "s"),
    "peer_timeout_s": (3600.0, "s"),
    "forget_after_s": (86400.0, "s"),
    "sticky_bonus": (1.0e6, "a squared Mahalanobis distance"),
    "time_slack_s": (60.0, "s"),
}


def _build_foreign(section: str, cls: type, table: dict[str, Any]) -> Any:
    """Build another module's config dataclass, re-raising its ValueError as ConfigError."""
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    for key, value in table.items():
        d = defaults[key]
        # TOML has no None: keep the dataclass's own checks, but refuse a type change early
        if isinstance(d, float) and isinstance(value, int) and not isinstance(value, bool):
            value = table[key] = float(value)
        elif d is not None and not isinstance(value, type(d)):
            raise ConfigError(f"{section}.{key}", value, f"must be of type {type(d).__name__}")
        if key in _UPPER and isinstance(value, float) and math.isfinite(value) and value > _UPPER[key][0]:
            hi, unit = _UPPER[key]
            raise ConfigError(f"{section}.{key}", value, f"must be <= {hi:g} ({unit})")
    try:
        return cls(**table)
    except ValueError as exc:
        text = str(exc)
        head = text.split(":", 1)[0]
        key = head.split("=", 1)[0].rsplit(".", 1)[-1]
        return _raise(f"{section}.{key}", table.get(key), error_reason(exc))


def _raise(field_name: str, value: object, reason: str):
    raise ConfigError(field_name, value, reason)



def section_tables(data: Mapping[str, Any], overrides: Mapping[str, Any] | None,
                   sections: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The TOML ``data``'s tables by section name, with ``{"section.field": value}`` overrides laid
    over them; an unknown section, a non-table or a malformed override is a :class:`ConfigError`.
    Shared by the payload's and the ground link's configurations."""
    if not isinstance(data, Mapping):
        raise ConfigError("config", data, "must be a table")
    tables: dict[str, dict[str, Any]] = {}
    for name, table in data.items():
        if name not in sections:
            raise ConfigError(name, table, f"unknown section (known: {', '.join(sections)})")
        if not isinstance(table, Mapping):
            raise ConfigError(name, table, "must be a table ([section])")
        tables[name] = dict(table)
    for dotted, value in (overrides or {}).items():
        section, _, key = dotted.partition(".")
        if section not in sections or not key:
            raise ConfigError(dotted, value, "not a section.field")
        tables.setdefault(section, {})[key] = value
    return tables


def set_flag_overrides(items: list[str]) -> dict[str, Any]:
    """``{"section.field": value}`` from ``--set SECTION.FIELD=VALUE`` flags, VALUE in TOML syntax (a
    bare word is a string); a malformed flag is a :class:`ConfigError`."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or "." not in key:
            raise ConfigError("--set", item, "must be SECTION.FIELD=VALUE")
        try:
            out[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = value.strip()
        except RecursionError:
            raise ConfigError("--set", item, "VALUE nested too deeply") from None
    return out

def parse_config(data: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> Config:
    """A :class:`Config` from a parsed TOML table and ``overrides`` ``{"section.field": value}``
    (command-line flags; they win). Raises :class:`ConfigError` naming the first bad field."""
    tables = section_tables(data, overrides, _SECTIONS)
    for section, key in _REQUIRED:
        if key not in tables.get(section, {}):
            raise ConfigError(f"{section}.{key}", None, "required (no default)")
    built = {name: _build(name, cls, tables.get(name, {})) for name, cls in _SECTIONS.items()}
    return Config(**built)


def load_config(path: str | Path | None, overrides: Mapping[str, Any] | None = None) -> Config:
    """Read the TOML file at ``path`` (None: flags only) and apply ``overrides`` (:func:`parse_config`).

    Raises :class:`ConfigError`: file unreadable (field ``config``), TOML syntax (with its line), or a
    bad field.
    """
    data: dict[str, Any] = {}
    if path is not None:
        data = parse_toml_text(read_config_text(path), "config", str(path))
    return parse_config(data, overrides)
