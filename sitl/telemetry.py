"""MAVLink messages of the emulated vehicle, built from its state at one sim instant.

Frames (DESIGN.md): the flight model is ENU, MAVLink is NED: north = y_enu, east = x_enu,
down = -z_enu; velocities likewise (vx_ned = vel_enu[1], vy_ned = vel_enu[0], vz_ned = -vel_enu[2]).
Heading is the yaw clockwise from North (GLOBAL_POSITION_INT ``hdg`` in centidegrees 0..35999,
VFR_HUD ``heading`` in whole degrees, ATTITUDE ``yaw`` in (-pi, pi] as ArduPilot sends it).
LOCAL_POSITION_NED is about the geodetic origin (the EKF origin; GPS_GLOBAL_ORIGIN), home is
HOME_POSITION. GIMBAL_DEVICE_ATTITUDE_STATUS is ArduPilot's (sitl.gimbal): target 0/0, flags 44,
q relative (roll, pitch vs horizon, yaw vs heading), NaN rates and delta_yaw, gimbal_device_id 1.
Every timestamp comes from the sim clock through :class:`VehicleState`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl._mavlink2 import mavlink
from sitl.flavours import FIXED_WING, Flavour
from sitl.flight import FlightPose
from sitl.geodetic import GeodeticOrigin
from sitl.gimbal import ARDUPILOT_FLAGS, Gimbal, GimbalAngles, wrap_pi

NAN = float("nan")
GIMBAL_DEVICE_ID = 1


@dataclass(frozen=True)
class VehicleState:
    """Everything the vehicle reports at one sim instant ``t_s``.

    ``lat_deg``/``lon_deg``/``alt_m`` is the pose's geodetic position (alt AMSL); ``home_enu`` (3,)
    and ``home_geo`` (lat, lon, alt) the home position; ``time_boot_ms``/``time_usec``/``time_unix_usec``
    the clock's stamps of ``t_s``.
    """

    t_s: float
    time_boot_ms: int
    time_usec: int
    time_unix_usec: int
    pose: FlightPose
    lat_deg: float
    lon_deg: float
    alt_m: float
    home_enu: np.ndarray
    home_geo: tuple[float, float, float]
    origin: GeodeticOrigin
    gimbal: GimbalAngles

    @property
    def relative_alt_m(self) -> float:
        """Altitude above home, the difference of geodetic altitudes (as GLOBAL_POSITION_INT's)."""
        return float(self.alt_m - self.home_geo[2])


def _deg_e7(deg: float) -> int:
    return int(round(deg * 1e7))


def _cdeg(rad: float) -> int:
    """Angle clockwise from North in centidegrees, 0..35999."""
    return int(round(math.degrees(rad % (2 * math.pi)) * 100.0)) % 36000


def _clamp_int(v: float, lo: int, hi: int) -> int:
    return int(min(max(round(v), lo), hi))


class TelemetryEncoder:
    """Builds the messages of one vehicle (flavour, frame, system id, gimbal limits)."""

    def __init__(self, flavour: Flavour, frame: str, sysid: int, gimbal: Gimbal):
        self.flavour = flavour
        self.frame = frame
        self.sysid = sysid
        self.gimbal = gimbal
        self._builders = {
            "HEARTBEAT": self.heartbeat,
            "SYS_STATUS": self.sys_status,
            "EXTENDED_SYS_STATE": self.extended_sys_state,
            "GPS_RAW_INT": self.gps_raw_int,
            "GLOBAL_POSITION_INT": self.global_position_int,
            "LOCAL_POSITION_NED": self.local_position_ned,
            "ATTITUDE": self.attitude,
            "ATTITUDE_QUATERNION": self.attitude_quaternion,
            "HOME_POSITION": self.home_position,
            "GPS_GLOBAL_ORIGIN": self.gps_global_origin,
            "SYSTEM_TIME": self.system_time,
            "VFR_HUD": self.vfr_hud,
            "GIMBAL_DEVICE_ATTITUDE_STATUS": self.gimbal_device_attitude_status,
            "GIMBAL_MANAGER_STATUS": self.gimbal_manager_status,
            "GIMBAL_MANAGER_INFORMATION": self.gimbal_manager_information,
            "GIMBAL_DEVICE_INFORMATION": self.gimbal_device_information,
            "AUTOPILOT_VERSION": self.autopilot_version,
            "TIMESYNC": self.timesync_request,
        }
        self._ids = {getattr(mavlink, f"MAVLINK_MSG_ID_{n}"): n for n in self._builders}

    @property
    def names(self) -> frozenset[str]:
        """Every message this encoder can build."""
        return frozenset(self._builders)

    def name_of(self, msg_id: int) -> str | None:
        """Message name of a MAVLink message id this encoder can build (None otherwise)."""
        return self._ids.get(int(msg_id))

    @staticmethod
    def id_of(name: str) -> int:
        return getattr(mavlink, f"MAVLINK_MSG_ID_{name}")

    def build(self, name: str, s: VehicleState):
        """The message ``name`` at state ``s``."""
        return self._builders[name](s)

    # --- identity ------------------------------------------------------------------------------
    def heartbeat(self, s: VehicleState):
        base, custom = self.flavour.heartbeat_mode(self.frame)
        return mavlink.MAVLink_heartbeat_message(
            self.flavour.vehicle_type(self.frame),
            self.flavour.autopilot,
            base,
            custom,
            mavlink.MAV_STATE_ACTIVE,
            3,
        )

    def autopilot_version(self, s: VehicleState):
        return mavlink.MAVLink_autopilot_version_message(
            self.flavour.capabilities,
            self.flavour.flight_sw_version,
            0,
            0,
            0,
            list(b"67776174"),
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x4757_0000_0000 + self.sysid,
            [0] * 18,
        )

    def timesync_request(self, s: VehicleState):
        """A TIMESYNC request (tc1 0, ts1 = boot nanoseconds), as ArduPilot sends every 10 s."""
        return mavlink.MAVLink_timesync_message(0, int(s.t_s * 1e9))

    # --- status --------------------------------------------------------------------------------
    def sys_status(self, s: VehicleState):
        bits = (
            mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
            | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS
            | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | mavlink.MAV_SYS_STATUS_AHRS
            | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        )
        if self.frame == FIXED_WING:
            bits |= mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
        return mavlink.MAVLink_sys_status_message(
            bits, bits, bits, 300, 12600, 1500, 80, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )

    def extended_sys_state(self, s: VehicleState):
        return mavlink.MAVLink_extended_sys_state_message(
            mavlink.MAV_VTOL_STATE_UNDEFINED, mavlink.MAV_LANDED_STATE_IN_AIR
        )

    def system_time(self, s: VehicleState):
        return mavlink.MAVLink_system_time_message(s.time_unix_usec, s.time_boot_ms)

    # --- position ------------------------------------------------------------------------------
    def gps_raw_int(self, s: VehicleState):
        v = s.pose.vel_enu
        speed = math.hypot(v[0], v[1])
        cog = _cdeg(math.atan2(v[0], v[1])) if speed > 0.1 else _cdeg(s.pose.yaw_rad)
        alt_mm = int(round(s.alt_m * 1e3))
        return mavlink.MAVLink_gps_raw_int_message(
            s.time_usec,
            mavlink.GPS_FIX_TYPE_3D_FIX,
            _deg_e7(s.lat_deg),
            _deg_e7(s.lon_deg),
            alt_mm,
            121,
            200,
            _clamp_int(speed * 100.0, 0, 65534),
            cog,
            10,
            alt_mm,
            300,
            500,
            100,
            0,
            0,
        )

    def global_position_int(self, s: VehicleState):
        vn, ve, vd = s.pose.velocity_ned()
        return mavlink.MAVLink_global_position_int_message(
            s.time_boot_ms,
            _deg_e7(s.lat_deg),
            _deg_e7(s.lon_deg),
            int(round(s.alt_m * 1e3)),
            int(round(s.relative_alt_m * 1e3)),
            _clamp_int(vn * 100, -32768, 32767),
            _clamp_int(ve * 100, -32768, 32767),
            _clamp_int(vd * 100, -32768, 32767),
            _cdeg(s.pose.yaw_rad),
        )

    def local_position_ned(self, s: VehicleState):
        p, (vn, ve, vd) = s.pose.pos_enu, s.pose.velocity_ned()
        return mavlink.MAVLink_local_position_ned_message(s.time_boot_ms, p[1], p[0], -p[2], vn, ve, vd)

    def home_position(self, s: VehicleState):
        lat, lon, alt = s.home_geo
        h = s.home_enu
        return mavlink.MAVLink_home_position_message(
            _deg_e7(lat),
            _deg_e7(lon),
            int(round(alt * 1e3)),
            h[1],
            h[0],
            -h[2],
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            s.time_usec,
        )

    def gps_global_origin(self, s: VehicleState):
        o = s.origin
        return mavlink.MAVLink_gps_global_origin_message(
            _deg_e7(o.lat_deg), _deg_e7(o.lon_deg), int(round(o.alt_m * 1e3)), s.time_usec
        )

    def vfr_hud(self, s: VehicleState):
        v = s.pose.vel_enu
        speed = float(math.hypot(v[0], v[1]))
        return mavlink.MAVLink_vfr_hud_message(
            speed, speed, int(math.degrees(s.pose.yaw_rad)) % 360, 50, s.alt_m, float(v[2])
        )

    # --- attitude ------------------------------------------------------------------------------
    def attitude(self, s: VehicleState):
        p, q, r = s.pose.body_rates_rps()
        return mavlink.MAVLink_attitude_message(
            s.time_boot_ms, s.pose.roll_rad, s.pose.pitch_rad, wrap_pi(s.pose.yaw_rad), p, q, r
        )

    def attitude_quaternion(self, s: VehicleState):
        w, x, y, z = s.pose.quaternion_wxyz()
        p, q, r = s.pose.body_rates_rps()
        return mavlink.MAVLink_attitude_quaternion_message(s.time_boot_ms, w, x, y, z, p, q, r, [0.0] * 4)

    # --- gimbal --------------------------------------------------------------------------------
    def gimbal_device_attitude_status(self, s: VehicleState):
        q = [float(c) for c in s.gimbal.quaternion_reported()]
        return mavlink.MAVLink_gimbal_device_attitude_status_message(
            0, 0, s.time_boot_ms, ARDUPILOT_FLAGS, q, NAN, NAN, NAN, 0, NAN, NAN, GIMBAL_DEVICE_ID
        )

    def gimbal_manager_status(self, s: VehicleState):
        flags = mavlink.GIMBAL_MANAGER_FLAGS_ROLL_LOCK | mavlink.GIMBAL_MANAGER_FLAGS_PITCH_LOCK
        return mavlink.MAVLink_gimbal_manager_status_message(
            s.time_boot_ms, flags, GIMBAL_DEVICE_ID, 0, 0, 0, 0
        )

    def _limits(self) -> tuple[float, float, float, float, float, float]:
        lo, hi = self.gimbal.pitch_limits_rad
        return 0.0, 0.0, lo, hi, -math.pi, math.pi

    def gimbal_manager_information(self, s: VehicleState):
        caps = (
            mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS
            | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK
            | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_ROLL_LOCK
            | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
            | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW
            | mavlink.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK
            | mavlink.GIMBAL_MANAGER_CAP_FLAGS_CAN_POINT_LOCATION_GLOBAL
            | mavlink.GIMBAL_MANAGER_CAP_FLAGS_CAN_POINT_LOCATION_LOCAL
        )
        return mavlink.MAVLink_gimbal_manager_information_message(
            s.time_boot_ms, caps, GIMBAL_DEVICE_ID, *self._limits()
        )

    def gimbal_device_information(self, s: VehicleState):
        caps = (
            mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_AXIS
            | mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_LOCK
            | mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_ROLL_LOCK
            | mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_AXIS
            | mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_FOLLOW
            | mavlink.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_LOCK
        )
        return mavlink.MAVLink_gimbal_device_information_message(
            s.time_boot_ms,
            b"groundwatch",
            b"sitl-gimbal",
            b"",
            0,
            0,
            0x4757_0100 + self.sysid,
            caps,
            0,
            *self._limits(),
            GIMBAL_DEVICE_ID,
            0,
        )
