"""The emulated two-axis (pitch, yaw) gimbal with a horizon-stabilised roll (AUTOPILOTS.md "Mount").

Geometry (DESIGN.md conventions). The line of sight from the UAV at ``p`` to a point ``T`` (ENU)
is ``d = T - p``; in NED it is ``n = (d_y, d_x, -d_z)``. The earth-frame pointing angles are
``yaw_earth = atan2(n_E, n_N)`` (clockwise from North) and ``pitch = atan2(-n_D, hypot(n_N, n_E))``
(negative looking down). Roll is held at 0 against the horizon.

What the gimbal reports is what ArduPilot reports in GIMBAL_DEVICE_ATTITUDE_STATUS with
``flags`` 44 = ROLL_LOCK | PITCH_LOCK | YAW_IN_VEHICLE_FRAME: the ZYX quaternion of
(roll, pitch, yaw_rel) where roll and pitch are against the horizon and ``yaw_rel = yaw_earth -
vehicle_yaw`` is relative to the vehicle's heading. Straight down is q = (0.7071, 0, -0.7071, 0).
The earth-frame attitude is then ``q_earth = q_z(vehicle_yaw) * q_rel``.

**The servo mount** (``mount="servo"``, ArduPilot's MNT1_TYPE 1, the emulated ArduPilot's default;
AUTOPILOTS.md): no stabilisation of its own, ArduPilot drives its servos to the demanded earth-frame
angles minus the vehicle's lean rotated into the gimbal's yaw (AP_Mount_Servo::update_angle_outputs:
``lean = rotate((roll_v, pitch_v), -yaw_bf)``, ``roll_s = roll_d - lean_x``, ``pitch_s = pitch_d -
lean_y``, ``yaw_s = yaw_bf``, each clamped to the mount's limits), and reports those servo angles,
relative to the body, as the ZYX quaternion under the same flags 44. The camera looks along
``R(q_vehicle) R(q_servo)``: where ArduPilot aimed it only to first order in the lean (a few degrees
off in a 30 deg bank). :meth:`GimbalAngles.quaternion_reported` is what goes on the wire,
:meth:`GimbalAngles.sensor_to_ned` where the camera looks. ``mount="stabilised"`` is a self-stabilising
gimbal that reports as its flags say (PX4, brushless gimbals).

Pointing modes: :class:`FixedPointing` (pitch and yaw, yaw in the vehicle or the earth frame),
:class:`RoiPointing` (look at an ENU point; MAV_CMD_DO_SET_ROI_LOCATION) and
:class:`FollowPointing` (look at ``target(t_s)``, a callable returning an ENU point). The
gimbal slews towards its demand at ``max_rate_rps`` on each axis (instant when ``None``) and
clamps pitch to its limits (ArduPilot MNT1_PITCH_MIN / MNT1_PITCH_MAX).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sitl.flight import FlightPose, euler_zyx_to_quaternion

# GIMBAL_DEVICE_FLAGS (common.xml)
FLAG_ROLL_LOCK = 4
FLAG_PITCH_LOCK = 8
FLAG_YAW_LOCK = 16
FLAG_YAW_IN_VEHICLE_FRAME = 32
FLAG_YAW_IN_EARTH_FRAME = 64
ARDUPILOT_FLAGS = FLAG_ROLL_LOCK | FLAG_PITCH_LOCK | FLAG_YAW_IN_VEHICLE_FRAME  # 44, AUTOPILOTS.md

TWO_PI = 2.0 * math.pi
MOUNTS = ("stabilised", "servo")
SERVO_ROLL_LIMITS_RAD = (math.radians(-30.0), math.radians(30.0))  # ArduPilot's MNT1_ROLL_MIN/MAX defaults


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle_rad + math.pi) % TWO_PI - math.pi


def look_angles(pos_enu: np.ndarray, target_enu: np.ndarray) -> tuple[float, float]:
    """Earth-frame (pitch_rad, yaw_rad) of the line of sight from ``pos_enu`` (3,) to ``target_enu`` (3,).

    pitch = atan2(-n_D, hypot(n_N, n_E)) (negative down), yaw = atan2(n_E, n_N) in [0, 2 pi)
    (clockwise from North); a target straight below gives pitch -pi/2, yaw 0.
    """
    d = np.asarray(target_enu, dtype=float).reshape(3) - np.asarray(pos_enu, dtype=float).reshape(3)
    north, east, down = d[1], d[0], -d[2]
    horiz = math.hypot(north, east)
    if horiz == 0.0 and down == 0.0:
        raise ValueError(
            f"target_enu={list(target_enu)!r}: coincides with the gimbal position, no line of sight"
        )
    pitch = math.atan2(-down, horiz)
    yaw = math.atan2(east, north) % TWO_PI if horiz > 0.0 else 0.0
    return pitch, yaw


@dataclass(frozen=True)
class GimbalAngles:
    """Gimbal attitude at ``t_s``: roll and pitch against the horizon, yaw relative to the vehicle
    heading (``yaw_rel_rad``, in [-pi, pi)) and in the earth frame (``yaw_earth_rad``, clockwise from
    North, in [0, 2 pi))."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rel_rad: float
    yaw_earth_rad: float
    mount: str = "stabilised"
    vehicle_roll_rad: float = 0.0
    vehicle_pitch_rad: float = 0.0
    pitch_limits_rad: tuple[float, float] = (-math.pi / 2, math.radians(20.0))

    def servo_angles(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) of a servo mount's servos, relative to the body (module docstring)."""
        c, s_ = math.cos(-self.yaw_rel_rad), math.sin(-self.yaw_rel_rad)
        lean_x = self.vehicle_roll_rad * c - self.vehicle_pitch_rad * s_
        lean_y = self.vehicle_roll_rad * s_ + self.vehicle_pitch_rad * c
        roll = min(max(self.roll_rad - lean_x, SERVO_ROLL_LIMITS_RAD[0]), SERVO_ROLL_LIMITS_RAD[1])
        pitch = min(max(self.pitch_rad - lean_y, self.pitch_limits_rad[0]), self.pitch_limits_rad[1])
        return roll, pitch, self.yaw_rel_rad

    def quaternion_reported(self) -> np.ndarray:
        """GIMBAL_DEVICE_ATTITUDE_STATUS ``q`` as the mount sends it (4,): the servo angles of a servo
        mount, :meth:`quaternion_relative` of a stabilised one."""
        if self.mount == "servo":
            return euler_zyx_to_quaternion(*self.servo_angles())
        return self.quaternion_relative()

    def sensor_to_ned(self, vehicle_q: np.ndarray) -> np.ndarray | None:
        """Where a servo mount's camera looks, sensor -> NED (3, 3): ``R(vehicle_q) R(servo)``; None for
        a stabilised gimbal (its earth-frame angles say it: sitl.sensor_model.sensor_to_enu_rotation)."""
        if self.mount != "servo":
            return None
        return _rotation(np.asarray(vehicle_q, dtype=float)) @ _rotation(self.quaternion_reported())

    def quaternion_relative(self) -> np.ndarray:
        """GIMBAL_DEVICE_ATTITUDE_STATUS ``q`` (w, x, y, z) for flags 44: ZYX(roll, pitch, yaw_rel), (4,)."""
        return euler_zyx_to_quaternion(self.roll_rad, self.pitch_rad, self.yaw_rel_rad)

    def quaternion_earth(self) -> np.ndarray:
        """Gimbal -> NED quaternion (w, x, y, z): ZYX(roll, pitch, yaw_earth), (4,)."""
        return euler_zyx_to_quaternion(self.roll_rad, self.pitch_rad, self.yaw_earth_rad)

    def boresight_enu(self) -> np.ndarray:
        """Unit line of sight in ENU, (3,): (cos p sin y, cos p cos y, sin p)."""
        cp = math.cos(self.pitch_rad)
        return np.array(
            [cp * math.sin(self.yaw_earth_rad), cp * math.cos(self.yaw_earth_rad), math.sin(self.pitch_rad)]
        )


@dataclass(frozen=True)
class FixedPointing:
    """Hold ``pitch_rad`` and ``yaw_rad`` (yaw vs the vehicle heading unless ``yaw_in_earth_frame``)."""

    pitch_rad: float = -math.pi / 2
    yaw_rad: float = 0.0
    yaw_in_earth_frame: bool = False

    def demand(self, pose: FlightPose) -> tuple[float, float]:
        """Earth-frame (pitch_rad, yaw_earth_rad) demanded at ``pose``."""
        yaw = self.yaw_rad if self.yaw_in_earth_frame else pose.yaw_rad + self.yaw_rad
        return self.pitch_rad, yaw % TWO_PI


@dataclass(frozen=True)
class RoiPointing:
    """Look at a fixed ENU point ``target_enu`` (3,) (region of interest)."""

    target_enu: tuple[float, float, float]

    def demand(self, pose: FlightPose) -> tuple[float, float]:
        return look_angles(pose.pos_enu, np.asarray(self.target_enu))


@dataclass(frozen=True)
class FollowPointing:
    """Look at ``target(t_s)``, a callable returning the ENU position (3,) of what to follow."""

    target: Callable[[float], np.ndarray]

    def demand(self, pose: FlightPose) -> tuple[float, float]:
        return look_angles(pose.pos_enu, np.asarray(self.target(pose.t_s), dtype=float))


Pointing = FixedPointing | RoiPointing | FollowPointing


def default_mount(flavour: str) -> str:
    """The mount an emulated autopilot of ``flavour`` carries: ArduPilot's servo mount (MNT1_TYPE 1, what
    its SITL simulates and reports), a stabilised gimbal for PX4."""
    return "servo" if flavour == "ardupilot" else "stabilised"


def _rotation(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _slew(current: float, demand: float, max_step: float | None) -> float:
    """Move ``current`` towards ``demand`` by at most ``max_step`` (both angles; shortest way)."""
    delta = wrap_pi(demand - current)
    if max_step is not None and abs(delta) > max_step:
        delta = math.copysign(max_step, delta)
    return current + delta


class Gimbal:
    """A stateful gimbal: :meth:`update` advances it to a pose's time and returns its angles.

    ``pitch_limits_rad`` (min, max) clamp the pitch demand; ``max_rate_rps`` limits the slew of
    pitch and of the yaw relative to the vehicle (rad/s of sim time; ``None`` = instant).
    ``pointing`` is the initial (and :meth:`neutral`) mode: straight down by default.
    Thread-safe: the vehicle's loop updates it while other threads change its pointing.
    """

    def __init__(
        self,
        pointing: Pointing | None = None,
        pitch_limits_rad: tuple[float, float] = (-math.pi / 2, math.radians(20.0)),
        max_rate_rps: float | None = math.radians(90.0),
        mount: str = "stabilised",
    ):
        lo, hi = (float(pitch_limits_rad[0]), float(pitch_limits_rad[1]))
        if not (math.isfinite(lo) and math.isfinite(hi)) or not -math.pi / 2 <= lo < hi <= math.pi / 2:
            raise ValueError(
                f"pitch_limits_rad={pitch_limits_rad!r}: must be finite, -pi/2 <= min < max <= pi/2"
            )
        if max_rate_rps is not None and (not math.isfinite(max_rate_rps) or max_rate_rps <= 0.0):
            raise ValueError(f"max_rate_rps={max_rate_rps!r}: must be a finite number > 0, or None (instant)")
        if mount not in MOUNTS:
            raise ValueError(f"mount={mount!r}: must be one of {MOUNTS}")
        self.mount = mount
        self.pitch_limits_rad = (lo, hi)
        self.max_rate_rps = max_rate_rps
        self._neutral: Pointing = pointing if pointing is not None else FixedPointing()
        self._pointing: Pointing = self._neutral
        self._lock = threading.Lock()
        self._angles: GimbalAngles | None = None

    # --- commands ------------------------------------------------------------------------------
    @property
    def pointing(self) -> Pointing:
        with self._lock:
            return self._pointing

    def set_pointing(self, pointing: Pointing) -> None:
        with self._lock:
            self._pointing = pointing

    def point_fixed(self, pitch_rad: float, yaw_rad: float = 0.0, yaw_in_earth_frame: bool = False) -> None:
        """Hold a fixed attitude (MAV_CMD_DO_MOUNT_CONTROL, DO_GIMBAL_MANAGER_PITCHYAW)."""
        for name, v in (("pitch_rad", pitch_rad), ("yaw_rad", yaw_rad)):
            if not math.isfinite(v):
                raise ValueError(f"{name}={v!r}: must be finite")
        self.set_pointing(FixedPointing(float(pitch_rad), float(yaw_rad), bool(yaw_in_earth_frame)))

    def point_at(self, target_enu: np.ndarray) -> None:
        """Look at an ENU point (MAV_CMD_DO_SET_ROI_LOCATION)."""
        t = np.asarray(target_enu, dtype=float).reshape(-1)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError(f"target_enu={target_enu!r}: must be 3 finite ENU coordinates")
        self.set_pointing(RoiPointing((float(t[0]), float(t[1]), float(t[2]))))

    def follow(self, target: Callable[[float], np.ndarray]) -> None:
        """Look at ``target(t_s)`` (ENU (3,)) at every update."""
        if not callable(target):
            raise ValueError(f"target={target!r}: must be a callable t_s -> ENU position (3,)")
        self.set_pointing(FollowPointing(target))

    def neutral(self) -> None:
        """Back to the initial pointing (MAV_CMD_DO_SET_ROI_NONE)."""
        self.set_pointing(self._neutral)

    # --- state ---------------------------------------------------------------------------------
    @property
    def angles(self) -> GimbalAngles | None:
        """The angles of the last :meth:`update` (None before the first)."""
        with self._lock:
            return self._angles

    def update(self, pose: FlightPose) -> GimbalAngles:
        """Advance to ``pose.t_s`` (slewing at most ``max_rate_rps * dt``) and return the angles."""
        with self._lock:
            pitch_d, yaw_earth_d = self._pointing.demand(pose)
            pitch_d = min(max(pitch_d, self.pitch_limits_rad[0]), self.pitch_limits_rad[1])
            yaw_rel_d = wrap_pi(yaw_earth_d - pose.yaw_rad)
            prev = self._angles
            if prev is None:
                pitch, yaw_rel = pitch_d, yaw_rel_d
            else:
                dt = max(0.0, pose.t_s - prev.t_s)
                step = None if self.max_rate_rps is None else self.max_rate_rps * dt
                pitch = _slew(prev.pitch_rad, pitch_d, step)
                yaw_rel = wrap_pi(_slew(prev.yaw_rel_rad, yaw_rel_d, step))
            self._angles = GimbalAngles(
                t_s=pose.t_s,
                roll_rad=0.0,
                pitch_rad=pitch,
                yaw_rel_rad=yaw_rel,
                yaw_earth_rad=(pose.yaw_rad + yaw_rel) % TWO_PI,
                mount=self.mount,
                vehicle_roll_rad=float(pose.roll_rad),
                vehicle_pitch_rad=float(pose.pitch_rad),
                pitch_limits_rad=self.pitch_limits_rad,
            )
            return self._angles
