"""MAV_CMD handling of the emulated autopilot (COMMAND_LONG and COMMAND_INT): result and replies.

Handled, each answered with COMMAND_ACK (MAV_RESULT 0 accepted, 2 denied, 3 unsupported, 4 failed):

- 511 SET_MESSAGE_INTERVAL (param1 message id, param2 interval us: -1 off, 0 default, > 0 that
  interval, at most 100 Hz of sim time), on the link it came in on; 510 GET_MESSAGE_INTERVAL.
- 512 REQUEST_MESSAGE (param1 message id): AUTOPILOT_VERSION, HOME_POSITION, GPS_GLOBAL_ORIGIN,
  GIMBAL_MANAGER_INFORMATION / _STATUS and every streamable message; GIMBAL_DEVICE_INFORMATION on
  PX4 only (ArduPilot refuses it with 4, AUTOPILOTS.md). 520 REQUEST_AUTOPILOT_CAPABILITIES.
- 195 DO_SET_ROI_LOCATION (and the deprecated 201 DO_SET_ROI with a location): point the gimbal at
  the location (all-zero location: back to neutral, as ArduPilot); 197 DO_SET_ROI_NONE;
  205 DO_MOUNT_CONTROL (pitch, yaw vs the vehicle, degrees); 1000 DO_GIMBAL_MANAGER_PITCHYAW.
- 400 COMPONENT_ARM_DISARM: arming is accepted (the vehicle is flying armed), disarming in flight fails.

Every other command is answered MAV_RESULT_UNSUPPORTED. Location frames: COMMAND_INT's frame
(GLOBAL: AMSL, RELATIVE_ALT: above home, TERRAIN_ALT: above the flat ground at the origin's
altitude); COMMAND_LONG DO_SET_ROI_LOCATION is RELATIVE_ALT on ArduPilot (its
convert_COMMAND_LONG_to_COMMAND_INT), AMSL on PX4 and for the other location commands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from sitl._mavlink2 import mavlink

if TYPE_CHECKING:
    from sitl.links import Link
    from sitl.vehicle import Vehicle

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED
MIN_INTERVAL_S = 0.01  # SET_MESSAGE_INTERVAL is capped at 100 Hz (sim time)

_ABSOLUTE = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
_RELATIVE = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
_TERRAIN = (mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)


@dataclass(frozen=True)
class CommandRequest:
    """A command as received: ``params`` (7,) floats (COMMAND_INT: param5/6 are x/y as sent, 1e7 deg),
    ``frame`` None for COMMAND_LONG, and the sender's (system, component)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int | None
    src_system: int
    src_component: int

    @classmethod
    def from_message(cls, msg) -> CommandRequest:
        if msg.get_type() == "COMMAND_INT":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            frame = msg.frame
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            frame = None
        return cls(
            msg.command, tuple(float(v) for v in p), frame, msg.get_srcSystem(), msg.get_srcComponent()
        )


def command_location(
    req: CommandRequest, relative_alt_in_long: bool, home_alt_m: float, ground_alt_m: float
) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m AMSL) of a location command; ValueError for a frame it cannot place."""
    if req.frame is None:
        lat, lon, alt = req.params[4], req.params[5], req.params[6]
        frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT if relative_alt_in_long else mavlink.MAV_FRAME_GLOBAL
    else:
        lat, lon, alt = req.params[4] / 1e7, req.params[5] / 1e7, req.params[6]
        frame = req.frame
    if not all(math.isfinite(v) for v in (lat, lon, alt)) or abs(lat) > 90 or abs(lon) > 180:
        raise ValueError(f"location=({lat}, {lon}, {alt}): latitude/longitude out of range or not finite")
    if frame in _ABSOLUTE:
        return lat, lon, alt
    if frame in _RELATIVE:
        return lat, lon, home_alt_m + alt
    if frame in _TERRAIN:
        return lat, lon, ground_alt_m + alt
    raise ValueError(f"frame={frame}: not a global frame (0, 3, 5, 6, 10, 11)")


class CommandHandler:
    """Executes commands against a :class:`~sitl.vehicle.Vehicle`; returns (result, replies after the ACK)."""

    def __init__(self, vehicle: Vehicle):
        self.v = vehicle
        self._table = {
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_message_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._request_capabilities,
            mavlink.MAV_CMD_DO_SET_ROI_LOCATION: self._roi_location,
            mavlink.MAV_CMD_DO_SET_ROI: self._roi_location,
            mavlink.MAV_CMD_DO_SET_ROI_NONE: self._roi_none,
            mavlink.MAV_CMD_DO_MOUNT_CONTROL: self._mount_control,
            mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: self._gimbal_pitchyaw,
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
        }

    def handle(self, link: Link, req: CommandRequest) -> tuple[int, list]:
        fn = self._table.get(req.command)
        if fn is None:
            return UNSUPPORTED, []
        return fn(link, req)

    # --- message rates -------------------------------------------------------------------------
    def _set_message_interval(self, link: Link, req: CommandRequest) -> tuple[int, list]:
        name = self.v.encoder.name_of(int(req.params[0])) if math.isfinite(req.params[0]) else None
        if not self._streamable(name):
            return FAILED, []
        interval_us = req.params[1]
        now = self.v.clock.now_s()
        if interval_us == -1:
            link.schedule.set_interval(name, None, now)
        elif interval_us == 0:
            link.schedule.reset_interval(name, now)
        elif interval_us > 0 and math.isfinite(interval_us):
            link.schedule.set_interval(name, max(interval_us * 1e-6, MIN_INTERVAL_S), now)
        else:
            return DENIED, []
        return ACCEPTED, []

    def _streamable(self, name: str | None) -> bool:
        if name is None or name == "TIMESYNC":
            return False
        return not (name == "GIMBAL_DEVICE_INFORMATION" and self.v.flavour.refuses_gimbal_device_information)

    def _get_message_interval(self, link: Link, req: CommandRequest) -> tuple[int, list]:
        msg_id = int(req.params[0]) if math.isfinite(req.params[0]) else -1
        name = self.v.encoder.name_of(msg_id)
        if name is None:
            return ACCEPTED, [mavlink.MAVLink_message_interval_message(max(msg_id, 0) & 0xFFFF, 0)]
        iv = link.schedule.interval_s(name)
        return ACCEPTED, [
            mavlink.MAVLink_message_interval_message(msg_id, -1 if iv is None else int(round(iv * 1e6)))
        ]

    def _request_message(self, link: Link, req: CommandRequest) -> tuple[int, list]:
        name = self.v.encoder.name_of(int(req.params[0])) if math.isfinite(req.params[0]) else None
        if not self._streamable(name):
            return FAILED, []
        return ACCEPTED, [self.v.encoder.build(name, self.v.state())]

    def _request_capabilities(self, link: Link, req: CommandRequest) -> tuple[int, list]:
        if req.params[0] != 1:
            return ACCEPTED, []
        return ACCEPTED, [self.v.encoder.build("AUTOPILOT_VERSION", self.v.state())]

    # --- gimbal --------------------------------------------------------------------------------
    def _gimbal_id_ok(self, value: float) -> bool:
        return value in (0.0, 1.0, float(self.v.config.compid)) or not math.isfinite(value)

    def _roi_location(self, link: Link, req: CommandRequest) -> tuple[int, list]:
        if req.command == mavlink.MAV_CMD_DO_SET_ROI_LOCATION and not self._gimbal_id_ok(req.params[0]):
            return FAILED, []
        if req.command == mavlink.MAV_CMD_DO_SET_ROI and req.params[0] not in (0.0, mavlink.MAV_ROI_LOCATION):
            return UNSUPPORTED, []
        if req.params[4] == 0 and req.params[5] == 0 and req.params[6] == 0:
            self.v.gimbal.neutral()
            return ACCEPTED, []
        relative = (
            self.v.flavour.roi_command_long_relative_alt
            and req.command == mavlink.MAV_CMD_DO_SET_ROI_LOCATION
        )
        try:
            lat, lon, alt = command_location(req, relative, self.v.home_geo[2], self.v.config.origin.alt_m)
        except ValueError:
            return DENIED, []
        self.v.gimbal.point_at(self.v.config.origin.geodetic_to_enu(lat, lon, alt))
        return ACCEPTED, []

    def _roi_none(self, link: Link, req: CommandRequest) -> tuple[int, list]:
        self.v.gimbal.neutral()
        return ACCEPTED, []

    def _mount_control(self, link: Link, req: CommandRequest) -> tuple[int, list]:
        pitch, yaw = req.params[0], req.params[2]
        if not (math.isfinite(pitch) and math.isfinite(yaw)):
            return DENIED, []
        self.v.gimbal.point_fixed(math.radians(pitch), math.radians(yaw), yaw_in_earth_frame=False)
        return ACCEPTED, []

    def _gimbal_pitchyaw(self, link: Link, req: CommandRequest) -> tuple[int, list]:
        pitch, yaw, flags = req.params[0], req.params[1], req.params[4]
        if not self._gimbal_id_ok(req.params[6]):
            return FAILED, []
        if not math.isfinite(pitch) and not math.isfinite(yaw):
            return ACCEPTED, []  # rate-only demand: the emulated gimbal holds its attitude
        earth = bool(
            int(flags)
            & (mavlink.GIMBAL_MANAGER_FLAGS_YAW_LOCK | mavlink.GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME)
        )
        self.v.gimbal.point_fixed(
            math.radians(pitch if math.isfinite(pitch) else 0.0),
            math.radians(yaw if math.isfinite(yaw) else 0.0),
            yaw_in_earth_frame=earth,
        )
        return ACCEPTED, []

    # --- state ---------------------------------------------------------------------------------
    def _arm_disarm(self, link: Link, req: CommandRequest) -> tuple[int, list]:
        return (ACCEPTED, []) if req.params[0] == 1 else (FAILED, [])
