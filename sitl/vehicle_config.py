"""Configuration of one emulated vehicle: identity, ports, origin and home, initial stream rates.

Ports follow ArduPilot SITL's numbering (AUTOPILOTS.md): instance ``i`` serves TCP on
``tcp_base_port + 10 i`` (5760, 5770, ...) and, when asked, sends UDP to a ground station on
``14550 + 10 i`` (:func:`ardupilot_udpout_port`); PX4 SITL's offboard/API link is UDP
``14540 + i`` (:func:`px4_api_udpout_port`). System id defaults to ``1 + i``, component 1.
Tests pass ``tcp_port=0`` (any free port) so parallel runs never clash.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

from sitl.flavours import ARDUPILOT, ARDUPILOT_GROUPS, FIXED_WING, FLAVOURS, FRAMES
from sitl.geodetic import GeodeticOrigin

ARDUPILOT_TCP_BASE_PORT = 5760
ARDUPILOT_UDP_GCS_PORT = 14550
PX4_UDP_API_PORT = 14540
_GROUP_BY_SUFFIX = {suffix: sid for sid, (suffix, _) in ARDUPILOT_GROUPS.items()}


def ardupilot_tcp_port(instance: int, base: int = ARDUPILOT_TCP_BASE_PORT) -> int:
    """SERIAL0 TCP port of SITL instance ``instance``: base + 10 i."""
    return base + 10 * instance


def ardupilot_udpout_port(instance: int) -> int:
    """Ground-station UDP port conventionally given to instance ``i``: 14550 + 10 i."""
    return ARDUPILOT_UDP_GCS_PORT + 10 * instance


def px4_api_udpout_port(instance: int) -> int:
    """PX4 SITL's offboard / MAVSDK port of instance ``i``: 14540 + i."""
    return PX4_UDP_API_PORT + instance


def parse_host_port(field_name: str, value: str) -> tuple[str, int]:
    """'HOST:PORT' -> (host, port), with a ValueError naming ``field_name`` when malformed."""
    host, sep, port = str(value).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{field_name}={value!r}: must be 'HOST:PORT' with a port 0..65535")
    return host, int(port)


@dataclass(frozen=True)
class VehicleConfig:
    """One vehicle.

    ``flavour`` 'ardupilot' | 'px4'; ``frame`` 'fixed_wing' | 'multirotor'; ``sysid`` (None = 1 +
    instance) and ``compid``; ``host`` to bind (loopback); ``tcp_port`` (None = ``tcp_base_port`` +
    10 instance, 0 = any free port) unless ``tcp_enabled`` is False; ``udpout`` 'HOST:PORT' to send
    to, ``udpin`` 'HOST:PORT' to listen on; ``hold_udp_until_tcp_client`` keeps the UDP output
    silent until a TCP client has connected (ArduPilot SITL does); ``origin`` of the ENU frame and
    ``home_enu`` (3,) m; ``initial_rates_hz`` message name -> Hz applied at each link's start as if
    by SET_MESSAGE_INTERVAL (0 disables); ``sr_rates_hz`` ArduPilot group ('EXT_STAT', 'POSITION',
    'EXTRA1', 'EXTRA2', 'EXTRA3', ...) -> Hz, the SRn_* defaults of every channel (0 = the stock
    "streams off until asked"); ``heartbeat_hz``; ``statustext_jsonl`` file to append received
    STATUSTEXTs to; ``statustext_timeout_s`` chunk reassembly time-out (wall seconds);
    ``signing_key`` the 32-byte MAVLink 2 signing secret key (None = no signing, as ArduPilot with
    no key set up): with a key every frame sent is signed and, unless ``signing_allow_unsigned``,
    frames unsigned, wrongly signed or replayed are refused and counted (ArduPilot behaviour).
    """

    instance: int = 0
    flavour: str = ARDUPILOT
    frame: str = FIXED_WING
    sysid: int | None = None
    compid: int = 1
    host: str = "127.0.0.1"
    tcp_base_port: int = ARDUPILOT_TCP_BASE_PORT
    tcp_port: int | None = None
    tcp_enabled: bool = True
    udpout: str | None = None
    udpin: str | None = None
    hold_udp_until_tcp_client: bool = False
    origin: GeodeticOrigin = field(default_factory=GeodeticOrigin)
    home_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_rates_hz: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    sr_rates_hz: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    heartbeat_hz: float = 1.0
    statustext_jsonl: str | Path | None = None
    statustext_timeout_s: float = 1.0
    signing_key: bytes | None = None
    signing_allow_unsigned: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.instance, int) or not 0 <= self.instance <= 250:
            raise ValueError(f"instance={self.instance!r}: must be an integer 0..250")
        if self.flavour not in FLAVOURS:
            raise ValueError(f"flavour={self.flavour!r}: must be one of {FLAVOURS}")
        if self.frame not in FRAMES:
            raise ValueError(f"frame={self.frame!r}: must be one of {FRAMES}")
        if not 1 <= self.system_id <= 250:
            raise ValueError(
                f"sysid={self.sysid!r} (instance {self.instance}): must be 1..250 "
                "(255 and above 250 are ground stations' and components' by convention)"
            )
        if not isinstance(self.compid, int) or not 1 <= self.compid <= 255:
            raise ValueError(f"compid={self.compid!r}: must be 1..255 (1 = MAV_COMP_ID_AUTOPILOT1)")
        if self.tcp_enabled and not 0 <= self.tcp_listen_port <= 65535:
            raise ValueError(f"tcp_port={self.tcp_listen_port!r}: must be 0..65535")
        if self.udpout is not None:
            parse_host_port("udpout", self.udpout)
        if self.udpin is not None:
            parse_host_port("udpin", self.udpin)
        if not (self.tcp_enabled or self.udpout or self.udpin):
            raise ValueError(
                "tcp_enabled=False with no udpout and no udpin: the vehicle would be unreachable"
            )
        if len(self.home_enu) != 3 or not all(math.isfinite(float(v)) for v in self.home_enu):
            raise ValueError(f"home_enu={self.home_enu!r}: must be 3 finite ENU coordinates (m)")
        for name, hz in self.initial_rates_hz.items():
            if not math.isfinite(float(hz)) or float(hz) < 0:
                raise ValueError(f"initial_rates_hz[{name!r}]={hz!r}: must be a finite rate >= 0 Hz")
        for group, hz in self.sr_rates_hz.items():
            if group not in _GROUP_BY_SUFFIX:
                raise ValueError(f"sr_rates_hz key {group!r}: must be one of {sorted(_GROUP_BY_SUFFIX)}")
            if not math.isfinite(float(hz)) or float(hz) < 0:
                raise ValueError(f"sr_rates_hz[{group!r}]={hz!r}: must be a finite rate >= 0 Hz")
        if not math.isfinite(self.heartbeat_hz) or self.heartbeat_hz <= 0:
            raise ValueError(f"heartbeat_hz={self.heartbeat_hz!r}: must be a finite rate > 0 Hz")
        key = self.signing_key
        if key is not None and (not isinstance(key, bytes) or len(key) != 32):
            raise ValueError("signing_key: must be 32 bytes (a MAVLink 2 signing secret key) or None")
        if not self.statustext_timeout_s > 0:
            raise ValueError(f"statustext_timeout_s={self.statustext_timeout_s!r}: must be > 0 s")

    @property
    def system_id(self) -> int:
        """MAVLink system id: ``sysid`` or 1 + instance."""
        return self.sysid if self.sysid is not None else 1 + self.instance

    @property
    def tcp_listen_port(self) -> int:
        """TCP port to bind: ``tcp_port`` or ``tcp_base_port`` + 10 instance."""
        return (
            self.tcp_port
            if self.tcp_port is not None
            else ardupilot_tcp_port(self.instance, self.tcp_base_port)
        )

    def sr_group_rates(self) -> dict[int, float]:
        """``sr_rates_hz`` keyed by MAV_DATA_STREAM id."""
        return {_GROUP_BY_SUFFIX[g]: float(hz) for g, hz in self.sr_rates_hz.items()}
