"""What differs between an ArduPilot and a PX4 autopilot on the wire (AUTOPILOTS.md).

- Identity: HEARTBEAT ``autopilot`` (3 ARDUPILOTMEGA / 12 PX4), ``type`` (1 FIXED_WING / 2 QUADROTOR),
  ``base_mode`` / ``custom_mode`` of an armed vehicle flying GUIDED (ArduPilot: Plane 15, Copter 4)
  or AUTO.LOITER (PX4: main mode 4 in byte 2, sub mode 3 in byte 3).
- Streams: ArduPilot starts with every stream off (only HEARTBEAT and a TIMESYNC request every
  10 s); REQUEST_DATA_STREAM turns on its stream groups (the SRn_* parameters; GCS_Mavlink.cpp
  STREAM_*_msgs). PX4 streams its default set unasked (mavlink_main.cpp, "normal" mode rates of a
  ground-station link) and ignores REQUEST_DATA_STREAM group ids. Both honour SET_MESSAGE_INTERVAL.
- Capabilities in AUTOPILOT_VERSION, parameter encoding (ArduPilot casts integers to float,
  PX4 copies their bytes), the version numbers, and ArduPilot's refusal (ACK 4) of a request for
  GIMBAL_DEVICE_INFORMATION.
- DO_SET_ROI_LOCATION in a COMMAND_LONG: ArduPilot converts it to MAV_FRAME_GLOBAL_RELATIVE_ALT
  (GCS_Common.cpp convert_COMMAND_LONG_to_COMMAND_INT), PX4 reads param7 as AMSL altitude.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType

from sitl._mavlink2 import mavlink

ARDUPILOT = "ardupilot"
PX4 = "px4"
FIXED_WING = "fixed_wing"
MULTIROTOR = "multirotor"
FLAVOURS = (ARDUPILOT, PX4)
FRAMES = (FIXED_WING, MULTIROTOR)

# ArduPilot stream groups that hold messages the emulator produces (GCS_Mavlink.cpp STREAM_*_msgs),
# keyed by MAV_DATA_STREAM id, with the SRn_ parameter suffix of each.
ARDUPILOT_GROUPS: MappingProxyType[int, tuple[str, tuple[str, ...]]] = MappingProxyType(
    {
        mavlink.MAV_DATA_STREAM_RAW_SENSORS: ("RAW_SENS", ()),
        mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("EXT_STAT", ("SYS_STATUS", "GPS_RAW_INT")),
        mavlink.MAV_DATA_STREAM_RC_CHANNELS: ("RC_CHAN", ()),
        mavlink.MAV_DATA_STREAM_RAW_CONTROLLER: ("RAW_CTRL", ()),
        mavlink.MAV_DATA_STREAM_POSITION: ("POSITION", ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED")),
        mavlink.MAV_DATA_STREAM_EXTRA1: ("EXTRA1", ("ATTITUDE",)),
        mavlink.MAV_DATA_STREAM_EXTRA2: ("EXTRA2", ("VFR_HUD",)),
        mavlink.MAV_DATA_STREAM_EXTRA3: ("EXTRA3", ("SYSTEM_TIME", "GIMBAL_DEVICE_ATTITUDE_STATUS")),
    }
)

# PX4 "normal" mode default rates (Hz) of the messages the emulator produces (mavlink_main.cpp).
PX4_DEFAULT_RATES_HZ: MappingProxyType[str, float] = MappingProxyType(
    {
        "SYS_STATUS": 1.0,
        "EXTENDED_SYS_STATE": 1.0,
        "GPS_RAW_INT": 1.0,
        "GLOBAL_POSITION_INT": 5.0,
        "LOCAL_POSITION_NED": 1.0,
        "ATTITUDE": 15.0,
        "ATTITUDE_QUATERNION": 10.0,
        "HOME_POSITION": 0.5,
        "SYSTEM_TIME": 1.0,
        "VFR_HUD": 4.0,
        "GIMBAL_DEVICE_ATTITUDE_STATUS": 5.0,
        "GIMBAL_MANAGER_STATUS": 0.5,
    }
)

_COMMON_CAPS = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
)


def _version(major: int, minor: int, patch: int, fw_type: int) -> int:
    """AUTOPILOT_VERSION ``flight_sw_version``: major.minor.patch and the FIRMWARE_VERSION_TYPE byte."""
    return (major << 24) | (minor << 16) | (patch << 8) | fw_type


@dataclass(frozen=True)
class Flavour:
    """The wire behaviour of one autopilot family (see the module docstring)."""

    name: str
    autopilot: int
    capabilities: int
    flight_sw_version: int
    param_bytewise: bool
    default_rates_hz: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    stream_groups: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    timesync_interval_s: float | None = None
    refuses_gimbal_device_information: bool = False
    roi_command_long_relative_alt: bool = False

    def heartbeat_mode(self, frame: str) -> tuple[int, int]:
        """(base_mode, custom_mode) of an armed vehicle flying GUIDED (ArduPilot) / AUTO.LOITER (PX4)."""
        armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.name == ARDUPILOT:
            base = armed | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            return base, (15 if frame == FIXED_WING else 4)  # PLANE_MODE_GUIDED / COPTER_MODE_GUIDED
        base = (
            armed
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        )
        return base, (4 << 16) | (3 << 24)  # PX4_CUSTOM_MAIN_MODE_AUTO, PX4_CUSTOM_SUB_MODE_AUTO_LOITER

    def vehicle_type(self, frame: str) -> int:
        """HEARTBEAT ``type`` for ``frame``."""
        return mavlink.MAV_TYPE_FIXED_WING if frame == FIXED_WING else mavlink.MAV_TYPE_QUADROTOR

    def group_of(self, message: str) -> int | None:
        """MAV_DATA_STREAM id whose group holds ``message`` (None if in no group)."""
        for stream_id, (_, members) in self.stream_groups.items():
            if message in members:
                return stream_id
        return None


ARDUPILOT_FLAVOUR = Flavour(
    name=ARDUPILOT,
    autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    capabilities=_COMMON_CAPS
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION,
    flight_sw_version=_version(4, 7, 0, mavlink.FIRMWARE_VERSION_TYPE_DEV),
    param_bytewise=False,
    stream_groups=ARDUPILOT_GROUPS,
    timesync_interval_s=10.0,
    refuses_gimbal_device_information=True,
    roi_command_long_relative_alt=True,
)

PX4_FLAVOUR = Flavour(
    name=PX4,
    autopilot=mavlink.MAV_AUTOPILOT_PX4,
    capabilities=_COMMON_CAPS
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMPONENT_IMPLEMENTS_GIMBAL_MANAGER,
    flight_sw_version=_version(1, 15, 0, mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL),
    param_bytewise=True,
    default_rates_hz=PX4_DEFAULT_RATES_HZ,
)


def flavour_named(name: str) -> Flavour:
    """The :class:`Flavour` called ``name`` ('ardupilot' or 'px4')."""
    if name == ARDUPILOT:
        return ARDUPILOT_FLAVOUR
    if name == PX4:
        return PX4_FLAVOUR
    raise ValueError(f"flavour={name!r}: must be one of {FLAVOURS}")
