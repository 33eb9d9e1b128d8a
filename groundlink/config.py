"""The ground link's configuration: a TOML file (documented field by field in
``systemd/groundlink.example.toml``), overridden by ``--set SECTION.FIELD=VALUE`` flags, validated once.

Sections and what reads them::

    [swarm]        name                                     the Zenoh keys (payload.keys)
    [origin]       lat_deg, lon_deg, alt_m                  ENU -> WGS-84 of alert positions (payload.config)
    [zenoh]        mode, listen, connect, scouting          the bus (payload.config.ZenohSection)
    [mavlink]      gcs_urls, uavs, system_id, roi, ...      groundlink.adapters.mavlink_out
    [recognition]  profile, behaviours, every_samples, ...  groundlink.chain.LiveConfig
    [alerts]       repeat_interval_s, zenoh                 groundlink.alerts.RepeatFilter, Zenoh alerts
    [tracks]       timeout_s                                when a track is closed (message time)
    [record]       path, decimate_s                         groundlink.record.Record
    [process]      status_interval_s, log_level
    [map]          file, offset_enu_m                       the road map, optional (payload.config.MapSection)
    [web]          enabled, bind, port, tls_*, users, ...   the operator view (groundlink.web.config)
    [foxglove]     enabled, bind, port, tls_*               the live view for Foxglove (groundlink.web.config)

Every field has a default except ``record.path`` and at least one MAVLink destination (``mavlink.gcs_urls``
or ``mavlink.uavs``). Unknown sections and fields are refused. A refusal is a
:class:`payload.config.ConfigError` (a ValueError) reading ``"<section>.<field>: <value>: <reason>"``,
e.g. ``"tracks.timeout_s: -1.0: must be > 0.0"``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from groundlink.adapters.mavlink_links import parse_mavlink_url
from groundlink.adapters.mavlink_out import MavlinkOutConfig, UavEndpoint
from groundlink.behaviours import load_library
from groundlink.chain import LiveConfig
from groundlink.profile import load_profile
from groundlink.web.config import FoxgloveSection, WebSection
from payload.adapters.mavlink_signing import SigningSettings
from payload.config import (
    ConfigError,
    MapSection,
    OriginSection,
    ZenohSection,
    check_bool,
    check_number,
    check_str,
    error_reason,
    parse_toml_text,
    read_config_text,
    section_tables,
)
from payload.keys import KeySpaceError, swarm_prefix

__all__ = [
    "AlertsSection",
    "Config",
    "ConfigError",
    "MavlinkSection",
    "ProcessSection",
    "RecognitionSection",
    "RecordSection",
    "SwarmSection",
    "TracksSection",
    "load_config",
    "parse_config",
]

LOG_LEVELS = ("debug", "info", "warning", "error")
ROI_LEVELS = ("suspicious", "worrying")


# ----------------------------------------------------------------------------- value checks


def _set_number(obj: object, section: str, name: str, lo=None, hi=None, **kw) -> None:
    object.__setattr__(obj, name, check_number(f"{section}.{name}", getattr(obj, name), lo, hi, **kw))


# ----------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class SwarmSection:
    """``[swarm]``: ``name``, the swarm's key segment (``groundwatch/<name>/...``), as the payloads'
    ``uav.swarm``."""

    name: str = "groundwatch"

    def __post_init__(self) -> None:
        try:
            swarm_prefix(check_str("swarm.name", self.name))
        except KeySpaceError as exc:
            raise ConfigError("swarm.name", self.name, exc.why) from None


@dataclass(frozen=True)
class MavlinkSection:
    """``[mavlink]``: where alerts go and the ground link's MAVLink identity (example file).

    ``gcs_urls``: ground control station links (``udpout:HOST:PORT``, ``udpin:HOST:PORT``,
    ``tcp:HOST:PORT``); ``uavs``: one table per UAV ``{sysid, url, compid = 1}`` (``sysid`` = the
    UAV's payload ``uav.id``; optional ``signing_key_file`` and ``signing_link_id``: that link's
    MAVLink 2 signing key); ``roi``: point the gimbal of the UAV that sees a vehicle of level
    ``roi_level`` or above at it; ``gcs_signing_key_file`` (empty: unsigned) and
    ``gcs_signing_link_id``: signing of the GCS links; ``signing_allow_unsigned``: accept (counted)
    unsigned or badly signed frames on signed links (payload.adapters.mavlink_signing).
    """

    gcs_urls: tuple[str, ...] = ()
    uavs: tuple[UavEndpoint, ...] = ()
    system_id: int = 250
    component_id: int = 191
    heartbeat_hz: float = 1.0
    roi: bool = False
    roi_level: str = "worrying"
    roi_attempts: int = 3
    roi_ack_timeout_s: float = 1.0
    gcs_signing_key_file: str = ""
    gcs_signing_link_id: int = 0
    signing_allow_unsigned: bool = False

    def __post_init__(self) -> None:
        check_bool("mavlink.signing_allow_unsigned", self.signing_allow_unsigned)
        check_str("mavlink.gcs_signing_key_file", self.gcs_signing_key_file)
        _set_number(self, "mavlink", "gcs_signing_link_id", 0, 255, integer=True)
        object.__setattr__(self, "_gcs_signing", self._signing(
            "mavlink.gcs_signing_key_file", self.gcs_signing_key_file, self.gcs_signing_link_id))
        if isinstance(self.gcs_urls, str) or not isinstance(self.gcs_urls, list | tuple):
            why = "must be a list of URLs like 'udpout:127.0.0.1:14550'"
            raise ConfigError("mavlink.gcs_urls", self.gcs_urls, why)
        for i, url in enumerate(self.gcs_urls):
            try:
                parse_mavlink_url(check_str(f"mavlink.gcs_urls[{i}]", url), f"gcs_urls[{i}]")
            except ValueError as exc:
                if isinstance(exc, ConfigError):
                    raise
                raise ConfigError(f"mavlink.gcs_urls[{i}]", url, error_reason(exc)) from None
        object.__setattr__(self, "gcs_urls", tuple(self.gcs_urls))
        if isinstance(self.uavs, str) or not isinstance(self.uavs, list | tuple):
            raise ConfigError("mavlink.uavs", self.uavs, "must be a list of tables [[mavlink.uavs]]")
        object.__setattr__(self, "uavs", tuple(self._uav(i, u, self) for i, u in enumerate(self.uavs)))
        check_bool("mavlink.roi", self.roi)
        if self.roi_level not in ROI_LEVELS:
            raise ConfigError("mavlink.roi_level", self.roi_level, f"must be one of {', '.join(ROI_LEVELS)}")
        _set_number(self, "mavlink", "heartbeat_hz", 0.0, 50.0, lo_open=True)
        _set_number(self, "mavlink", "roi_ack_timeout_s", 0.0, 60.0, lo_open=True)
        for name, lo, hi in (("system_id", 1, 254), ("component_id", 1, 255), ("roi_attempts", 1, 100)):
            _set_number(self, "mavlink", name, lo, hi, integer=True)
        try:
            self.out_config()
        except ValueError as exc:
            name = str(exc).split("=", 1)[0].split(" ", 1)[0]
            value = getattr(self, name, None) if hasattr(self, name) else None
            raise ConfigError(f"mavlink.{name}", value, error_reason(exc)) from None

    def _signing(self, where: str, key_file: str, link_id: int) -> SigningSettings | None:
        """A link's signing from its key file (None when empty); a ConfigError naming ``where``."""
        if not key_file:
            return None
        try:
            return SigningSettings.from_file(key_file, link_id, self.signing_allow_unsigned, field_name=where)
        except ValueError as exc:
            raise ConfigError(where, key_file, error_reason(exc)) from None

    @staticmethod
    def _uav(i: int, u: object, section: MavlinkSection) -> UavEndpoint:
        if isinstance(u, UavEndpoint):
            return u
        where = f"mavlink.uavs[{i}]"
        if not isinstance(u, Mapping):
            raise ConfigError(where, u, "must be a table {sysid = N, url = 'tcp:HOST:PORT'}")
        unknown = set(u) - {"sysid", "url", "compid", "signing_key_file", "signing_link_id"}
        if unknown:
            raise ConfigError(f"{where}.{sorted(unknown)[0]}", u[sorted(unknown)[0]],
                              "unknown field (known: compid, signing_key_file, signing_link_id, sysid, url)")
        for key in ("sysid", "url"):
            if key not in u:
                raise ConfigError(f"{where}.{key}", None, "required (no default)")
        key_file = check_str(f"{where}.signing_key_file", u.get("signing_key_file", ""))
        link_id = check_number(f"{where}.signing_link_id", u.get("signing_link_id", 0), 0, 255, integer=True)
        signing = section._signing(f"{where}.signing_key_file", key_file, link_id)
        try:
            url = check_str(f"{where}.url", u["url"])
            return UavEndpoint(sysid=u["sysid"], url=url, compid=u.get("compid", 1), signing=signing)
        except ConfigError:
            raise
        except ValueError as exc:
            name = str(exc).split("=", 1)[0].split(".")[-1].split("[")[0]
            name = name if name in ("sysid", "compid") else "url"
            raise ConfigError(f"{where}.{name}", u.get(name), error_reason(exc)) from None

    def out_config(self) -> MavlinkOutConfig:
        """The :class:`MavlinkOutConfig` of this section."""
        return MavlinkOutConfig(
            gcs_urls=self.gcs_urls, uavs=self.uavs, system_id=self.system_id, component_id=self.component_id,
            heartbeat_hz=self.heartbeat_hz, roi_enabled=self.roi, roi_attempts=self.roi_attempts,
            roi_ack_timeout_s=self.roi_ack_timeout_s, gcs_signing=self._gcs_signing,
        )


@dataclass(frozen=True)
class RecognitionSection:
    """``[recognition]``: the live chain (groundlink.chain.LiveConfig). ``profile`` and ``behaviours``:
    a name (``default``, ``paper``) or a TOML path; the rest as LiveConfig's fields."""

    profile: str = "default"
    behaviours: str = "default"
    every_samples: int = 8
    smoother_lag_samples: int = 4
    history_samples: int = 0
    min_absence_s: float = 0.0
    alpha: float = 0.6
    sigma_m: float = 1.3

    def __post_init__(self) -> None:
        check_str("recognition.profile", self.profile)
        check_str("recognition.behaviours", self.behaviours)
        for name, lo, hi in (("every_samples", 1, 10_000), ("smoother_lag_samples", 0, 10_000),
                             ("history_samples", 0, 1_000_000)):
            _set_number(self, "recognition", name, lo, hi, integer=True)
        _set_number(self, "recognition", "min_absence_s", 0.0, 86400.0)
        _set_number(self, "recognition", "alpha", 0.0, 100.0, lo_open=True)
        _set_number(self, "recognition", "sigma_m", 0.0, 100.0, lo_open=True)

    def live_config(self) -> LiveConfig:
        """Load the profile and library (ConfigError naming the field when one is refused)."""
        loaded = {}
        for name, loader in (("profile", load_profile), ("behaviours", load_library)):
            try:
                loaded[name] = loader(getattr(self, name))
            except (ValueError, OSError) as exc:
                raise ConfigError(f"recognition.{name}", getattr(self, name), str(exc)) from None
        return LiveConfig(
            loaded["profile"], loaded["behaviours"], alpha=self.alpha, sigma_m=self.sigma_m,
            every_samples=self.every_samples, smoother_lag_samples=self.smoother_lag_samples,
            history_samples=self.history_samples, min_absence_s=self.min_absence_s,
        )


@dataclass(frozen=True)
class AlertsSection:
    """``[alerts]``: ``repeat_interval_s`` (message clock) before the same behaviour of the same track
    is alerted again (a higher level is at once); ``zenoh``: publish the structured Alert too."""

    repeat_interval_s: float = 60.0
    zenoh: bool = True

    def __post_init__(self) -> None:
        _set_number(self, "alerts", "repeat_interval_s", 0.0, 86400.0)
        check_bool("alerts.zenoh", self.zenoh)


@dataclass(frozen=True)
class TracksSection:
    """``[tracks]``: ``timeout_s`` of message time without an estimate after which a track is closed
    (recognition flushed, its record closed, then forgotten); ``max_tracks`` held at once (more are
    refused and counted); ``max_backlog_mb``: fused batches received and not yet processed, at most
    this many MB (a ground link that falls behind drops the oldest, counted in ``zenoh_dropped``, and
    says so, instead of growing until it is killed). The last line of defence, not a way to keep up:
    the gap it leaves closes every open track (``timeout_s``), which then opens again and raises its
    behaviours again (bench.load with 256 MB, on a machine with a stray busy loop on one core: tracks
    opened 16,531 against 8,369 in a clean run without the bound, alerts 11,532 against 7,216); 1 GB
    holds ~10 minutes of three UAVs' 1,000-track pictures."""

    timeout_s: float = 10.0
    max_tracks: int = 5000
    max_backlog_mb: int = 1024

    def __post_init__(self) -> None:
        _set_number(self, "tracks", "timeout_s", 0.0, 86400.0, lo_open=True)
        _set_number(self, "tracks", "max_tracks", 1, 1_000_000, integer=True)
        _set_number(self, "tracks", "max_backlog_mb", 1, 65536, integer=True)


@dataclass(frozen=True)
class RecordSection:
    """``[record]``: ``path`` of the SQLite record (required; a restart on the same file carries on);
    ``decimate_s``: message-time spacing of the track history kept."""

    path: str = ""
    decimate_s: float = 1.0

    def __post_init__(self) -> None:
        if not check_str("record.path", self.path):
            raise ConfigError("record.path", self.path, "required: the SQLite record file")
        _set_number(self, "record", "decimate_s", 0.0, 3600.0)


@dataclass(frozen=True)
class ProcessSection:
    """``[process]``: ``status_interval_s`` between status lines (wall s), ``log_level``."""

    status_interval_s: float = 10.0
    log_level: str = "info"

    def __post_init__(self) -> None:
        _set_number(self, "process", "status_interval_s", 0.0, 86400.0, lo_open=True)
        if self.log_level not in LOG_LEVELS:
            raise ConfigError("process.log_level", self.log_level, f"must be one of {', '.join(LOG_LEVELS)}")


@dataclass(frozen=True)
class Config:
    """The whole configuration (module doc); build with :func:`load_config` or :func:`parse_config`."""

    record: RecordSection
    mavlink: MavlinkSection
    swarm: SwarmSection = field(default_factory=SwarmSection)
    origin: OriginSection = field(default_factory=OriginSection)
    zenoh: ZenohSection = field(default_factory=ZenohSection)
    recognition: RecognitionSection = field(default_factory=RecognitionSection)
    alerts: AlertsSection = field(default_factory=AlertsSection)
    tracks: TracksSection = field(default_factory=TracksSection)
    process: ProcessSection = field(default_factory=ProcessSection)
    map: MapSection = field(default_factory=MapSection)
    web: WebSection = field(default_factory=WebSection)
    foxglove: FoxgloveSection = field(default_factory=FoxgloveSection)


_SECTIONS: dict[str, type] = {
    "swarm": SwarmSection,
    "origin": OriginSection,
    "zenoh": ZenohSection,
    "mavlink": MavlinkSection,
    "recognition": RecognitionSection,
    "alerts": AlertsSection,
    "tracks": TracksSection,
    "record": RecordSection,
    "process": ProcessSection,
    "map": MapSection,
    "web": WebSection,
    "foxglove": FoxgloveSection,
}


def _build(section: str, cls: type, table: Mapping[str, Any]) -> Any:
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    for key in table:
        if key not in names:
            known = ", ".join(sorted(names))
            raise ConfigError(f"{section}.{key}", table[key], f"unknown field (known: {known})")
    try:
        return cls(**table)
    except ConfigError:
        raise
    except ValueError as exc:  # a payload.config section's own check
        raise ConfigError(section, dict(table), str(exc)) from None


def parse_config(data: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> Config:
    """A :class:`Config` from a parsed TOML table and ``overrides`` ``{"section.field": value}``
    (flags; they win). Raises :class:`ConfigError` naming the first bad field. The profile and the
    behaviour library are loaded here too, so that a bad one is refused before the process starts."""
    tables = section_tables(data, overrides, _SECTIONS)
    built = {name: _build(name, cls, tables.get(name, {})) for name, cls in _SECTIONS.items()}
    config = Config(**built)
    config.recognition.live_config()
    return config


def load_config(path: str | Path | None, overrides: Mapping[str, Any] | None = None) -> Config:
    """Read the TOML file at ``path`` (None: flags only) and apply ``overrides`` (:func:`parse_config`).

    Raises :class:`ConfigError`: file unreadable or not TOML (field ``config``), or a bad field.
    """
    data: dict[str, Any] = {}
    if path is not None:
        data = parse_toml_text(read_config_text(path), "config", str(path))
    return parse_config(data, overrides)
