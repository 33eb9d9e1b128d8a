"""Flight models of the emulated UAVs: pure, deterministic functions of time (ERRATA point 12).

Positions and velocities are ENU metres about the scenario origin (x East, y North, z Up).
Attitude is the body->NED Euler ZYX (aerospace) triple: roll right-wing-down positive, pitch
nose-up positive, yaw = heading clockwise from North in [0, 2 pi). MAVLink's body->NED
quaternion (w, x, y, z) is :meth:`FlightPose.quaternion_wxyz`.

- :class:`OrbitFlight` is the paper's station-keeping orbit (Section 6.1, ERRATA point 12):
  a horizontal circle flown at constant speed in a coordinated turn, bank angle
  ``phi = atan(v^2 / (g r))`` (Stevens & Lewis, *Aircraft Control and Simulation*, 2nd ed.,
  eq. 3.6-6 for a level coordinated turn). 25 m/s on a 500 m radius gives a 125.7 s period
  and a 7.3 deg bank.
- :class:`WaypointFlight` flies straight legs between ENU waypoints at a constant speed, then
  holds at the last one (velocity zero) or loops back to the first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

G_MPS2 = 9.80665  # standard gravity
TWO_PI = 2.0 * math.pi


def _zeros3() -> np.ndarray:
    return np.zeros(3)


@dataclass(frozen=True)
class FlightPose:
    """The state of a UAV at ``t_s``.

    ``pos_enu`` (3,) m and ``vel_enu`` (3,) m/s are ENU; ``acc_enu`` (3,) m/s^2 the kinematic
    acceleration; roll/pitch/yaw body->NED Euler ZYX in radians (yaw in [0, 2 pi), clockwise
    from North); ``yaw_rate_rps`` the heading rate (positive clockwise seen from above).
    """

    t_s: float
    pos_enu: np.ndarray
    vel_enu: np.ndarray
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    acc_enu: np.ndarray = field(default_factory=_zeros3)
    yaw_rate_rps: float = 0.0

    def quaternion_wxyz(self) -> np.ndarray:
        """Body->NED attitude quaternion (w, x, y, z) from the ZYX Euler angles, (4,)."""
        return euler_zyx_to_quaternion(self.roll_rad, self.pitch_rad, self.yaw_rad)

    def body_rates_rps(self) -> np.ndarray:
        """Body angular rates (p, q, r) rad/s, (3,), for a constant roll and pitch with yaw rate
        ``yaw_rate_rps`` (Euler-rate kinematics: p = -psi' sin(theta), q = psi' sin(phi) cos(theta),
        r = psi' cos(phi) cos(theta))."""
        psi_dot = self.yaw_rate_rps
        sp, cp = math.sin(self.roll_rad), math.cos(self.roll_rad)
        st, ct = math.sin(self.pitch_rad), math.cos(self.pitch_rad)
        return np.array([-psi_dot * st, psi_dot * sp * ct, psi_dot * cp * ct])

    def velocity_ned(self) -> np.ndarray:
        """Velocity in NED (north, east, down) m/s, (3,)."""
        return np.array([self.vel_enu[1], self.vel_enu[0], -self.vel_enu[2]])


def euler_zyx_to_quaternion(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Body->NED quaternion (w, x, y, z) of the aerospace ZYX Euler angles, (4,), w >= 0."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    q = np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])
    return -q if q[0] < 0 else q


def heading_rad(vel_east: float, vel_north: float) -> float:
    """Heading clockwise from North in [0, 2 pi) of a horizontal velocity."""
    h = math.atan2(vel_east, vel_north) % TWO_PI
    return 0.0 if h >= TWO_PI else h


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name}={value!r}: must be a finite number")
    return value


def _positive(name: str, value: float) -> float:
    value = _finite(name, value)
    if value <= 0.0:
        raise ValueError(f"{name}={value!r}: must be > 0")
    return value


class OrbitFlight:
    """Constant-speed horizontal circle (the paper's cylindrical station-keeping orbit, ERRATA 12).

    The angle about the centre is ``theta(t) = phase_rad -+ omega t`` (mathematical angle from East,
    counter-clockwise positive; minus when ``clockwise``), ``omega = v / r``, so
    ``pos = c + r (cos theta, sin theta, 0) + (0, 0, h)``. A counter-clockwise orbit is a left turn
    (roll < 0), a clockwise one a right turn (roll > 0); ``|roll| = atan(v^2 / (g r))``, pitch 0.
    """

    def __init__(self, centre_xy_m: tuple[float, float], radius_m: float, speed_mps: float,
                 altitude_m: float, phase_rad: float = 0.0, clockwise: bool = False):
        if len(centre_xy_m) != 2:
            raise ValueError(f"centre_xy_m={centre_xy_m!r}: must be (x, y)")
        self.centre_xy_m = (_finite("centre_xy_m[0]", centre_xy_m[0]),
                            _finite("centre_xy_m[1]", centre_xy_m[1]))
        self.radius_m = _positive("radius_m", radius_m)
        self.speed_mps = _positive("speed_mps", speed_mps)
        self.altitude_m = _finite("altitude_m", altitude_m)
        self.phase_rad = _finite("phase_rad", phase_rad)
        self.clockwise = bool(clockwise)
        self.omega_rps = self.speed_mps / self.radius_m
        self._sense = -1.0 if self.clockwise else 1.0
        self.bank_rad = self._sense * -1.0 * math.atan(self.speed_mps**2 / (G_MPS2 * self.radius_m))

    @property
    def period_s(self) -> float:
        """Time of one orbit, 2 pi r / v."""
        return TWO_PI * self.radius_m / self.speed_mps

    def _theta(self, t_s):
        return self.phase_rad + self._sense * self.omega_rps * t_s

    def positions(self, t_s: np.ndarray) -> np.ndarray:
        """ENU positions (n, 3) at times ``t_s`` (n,)."""
        t = np.asarray(t_s, dtype=float).reshape(-1)
        th = self._theta(t)
        cx, cy = self.centre_xy_m
        return np.column_stack([cx + self.radius_m * np.cos(th), cy + self.radius_m * np.sin(th),
                                np.full(t.shape, self.altitude_m)])

    def velocities(self, t_s: np.ndarray) -> np.ndarray:
        """ENU velocities (n, 3) at times ``t_s`` (n,)."""
        t = np.asarray(t_s, dtype=float).reshape(-1)
        th = self._theta(t)
        w = self._sense * self.omega_rps * self.radius_m
        return np.column_stack([-w * np.sin(th), w * np.cos(th), np.zeros(t.shape)])

    def pose(self, t_s: float) -> FlightPose:
        """Position, velocity, centripetal acceleration and coordinated-turn attitude at ``t_s``."""
        t = _finite("t_s", t_s)
        pos = self.positions(np.array([t]))[0]
        vel = self.velocities(np.array([t]))[0]
        th = self._theta(t)
        acc = -self.omega_rps**2 * self.radius_m * np.array([math.cos(th), math.sin(th), 0.0])
        return FlightPose(t_s=t, pos_enu=pos, vel_enu=vel, roll_rad=self.bank_rad, pitch_rad=0.0,
                          yaw_rad=heading_rad(vel[0], vel[1]), acc_enu=acc,
                          yaw_rate_rps=-self._sense * self.omega_rps)


class WaypointFlight:
    """Straight legs between ENU waypoints at constant ``speed_mps`` (roll 0, pitch = flight-path angle).

    After the last waypoint the UAV holds there (velocity zero, last heading) or, with ``loop``,
    flies back to the first and repeats. Before ``t0_s`` it is at the first waypoint.
    Consecutive duplicate waypoints are dropped. ``waypoints_enu`` is (m, 3), m >= 1.
    """

    def __init__(self, waypoints_enu: np.ndarray, speed_mps: float, loop: bool = False, t0_s: float = 0.0):
        wp = np.asarray(waypoints_enu, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 3 or wp.shape[0] < 1:
            raise ValueError(f"waypoints_enu shape={wp.shape}: must be (m, 3) with m >= 1")
        if not np.all(np.isfinite(wp)):
            raise ValueError("waypoints_enu: must be finite")
        self.speed_mps = _positive("speed_mps", speed_mps)
        self.t0_s = _finite("t0_s", t0_s)
        keep = np.ones(len(wp), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(wp, axis=0), axis=1) > 1e-9
        wp = wp[keep]
        if loop and len(wp) > 1 and np.linalg.norm(wp[-1] - wp[0]) > 1e-9:
            wp = np.vstack([wp, wp[:1]])
        self.loop = bool(loop) and len(wp) > 1
        self.waypoints_enu = wp
        seg = np.diff(wp, axis=0)  # (m-1, 3)
        self._seg = seg
        self._len = np.linalg.norm(seg, axis=1)
        self._t_start = np.concatenate([[0.0], np.cumsum(self._len / self.speed_mps)])  # relative to t0
        self.duration_s = float(self._t_start[-1])

    def _locate(self, t: np.ndarray):
        """Leg index (n,) and fraction along it (n,); leg -1 means holding at the last waypoint."""
        rel = t - self.t0_s
        n_leg = len(self._len)
        if n_leg == 0:
            return np.full(t.shape, -1), np.zeros(t.shape)
        if self.loop:
            rel = np.where(rel < 0, rel, np.mod(rel, self.duration_s))
        rel = np.maximum(rel, 0.0)
        leg = np.searchsorted(self._t_start, rel, side="right") - 1
        hold = leg >= n_leg
        leg = np.minimum(leg, n_leg - 1)
        frac = (rel - self._t_start[leg]) * self.speed_mps / self._len[leg]
        frac = np.where(hold, 1.0, np.clip(frac, 0.0, 1.0))
        return np.where(hold, -1, leg), frac

    def positions(self, t_s: np.ndarray) -> np.ndarray:
        """ENU positions (n, 3) at times ``t_s`` (n,)."""
        t = np.asarray(t_s, dtype=float).reshape(-1)
        leg, frac = self._locate(t)
        if len(self._len) == 0:
            return np.repeat(self.waypoints_enu[:1], len(t), axis=0)
        li = np.where(leg < 0, len(self._len) - 1, leg)
        return self.waypoints_enu[li] + frac[:, None] * self._seg[li]

    def velocities(self, t_s: np.ndarray) -> np.ndarray:
        """ENU velocities (n, 3) at times ``t_s`` (n,); zero while holding or before ``t0_s``."""
        t = np.asarray(t_s, dtype=float).reshape(-1)
        leg, _ = self._locate(t)
        if len(self._len) == 0:
            return np.zeros((len(t), 3))
        li = np.where(leg < 0, 0, leg)
        v = self._seg[li] / self._len[li, None] * self.speed_mps
        moving = (leg >= 0) & (t >= self.t0_s)
        return np.where(moving[:, None], v, 0.0)

    def pose(self, t_s: float) -> FlightPose:
        """Position, velocity and attitude (roll 0, pitch = flight-path angle, yaw = leg heading)."""
        t = _finite("t_s", t_s)
        pos = self.positions(np.array([t]))[0]
        vel = self.velocities(np.array([t]))[0]
        leg, _ = self._locate(np.array([t]))
        if len(self._len) == 0:
            d = np.array([0.0, 1.0, 0.0])
        else:
            li = int(leg[0]) if leg[0] >= 0 else len(self._len) - 1
            if t < self.t0_s:
                li = 0
            d = self._seg[li]
        horiz = math.hypot(d[0], d[1])
        yaw = heading_rad(d[0], d[1]) if horiz > 1e-9 else 0.0
        moving = bool(np.linalg.norm(vel) > 0)
        pitch = math.atan2(d[2], horiz) if moving else 0.0
        return FlightPose(t_s=t, pos_enu=pos, vel_enu=vel, roll_rad=0.0, pitch_rad=pitch, yaw_rad=yaw)
