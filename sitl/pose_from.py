"""``--pose-from URL``: the sensor's pose and gimbal read from a real ArduPilot or PX4 vehicle over MAVLink.

Instead of emulating the flight, the traffic and the sensor run around a vehicle that some other
program flies (ArduPilot SITL, PX4 SITL, or our own emulated vehicle in tests). The link is opened
with pymavlink (MAVLink 2, sitl._mavlink2) on any mavutil URL (``tcp:HOST:PORT``, ``udpin:HOST:PORT``,
``udpout:HOST:PORT``), and then, like a ground station (AUTOPILOTS.md):

- it sends a 1 Hz HEARTBEAT as a component of the vehicle's own system (MAV_TYPE_ONBOARD_CONTROLLER,
  MAV_AUTOPILOT_INVALID, component ``source_component``, MAV_COMP_ID_ONBOARD_COMPUTER2 = 192 by default:
  the payload is 191). Not as a ground station: ArduPilot takes any heartbeat from system 255
  (SYSID_MYGCS) for its GCS, and its GCS failsafe would then watch this reader. The system id is
  ``source_system`` when given, else the vehicle's, learned from its first heartbeat (until then
  ``PROVISIONAL_SYSTEM`` 1, so that a UDP vehicle hears something);
- the first HEARTBEAT of an autopilot names the target (its system and component);
- it asks for GLOBAL_POSITION_INT, ATTITUDE and GIMBAL_DEVICE_ATTITUDE_STATUS at ``stream_hz`` and
  SYSTEM_TIME at 1 Hz with SET_MESSAGE_INTERVAL, and from the second attempt on also with
  REQUEST_DATA_STREAM (ArduPilot's stream groups POSITION, EXTRA1, EXTRA3), every 2 s until position
  and attitude arrive (ArduPilot's streams are off until asked; PX4 streams unasked).

Samples are kept per stream on the vehicle's boot clock (``time_boot_ms / 1000``):
position (ENU about ``origin`` via pymap3d; velocity from the NED cm/s fields), attitude (ATTITUDE's
Euler angles, or ATTITUDE_QUATERNION when sent, as a body -> NED quaternion) and gimbal (quaternion
and flags). :meth:`MavlinkPoseSource.pose_at` interpolates each stream between the samples either
side of ``t`` (position linearly, quaternions by normalised linear interpolation), refusing a gap
longer than ``max_gap_s``; the sensor -> ENU rotation is payload's composition of the vehicle and
gimbal quaternions (payload.maths.frames.gimbal_rotation_to_ned) read as ``gimbal_attitude`` says:
where the real mount points, the sensor's truth. ``"auto"`` (the default) is ``"body"`` for ArduPilot,
whose servo mount (MNT1_TYPE 1, the mount of its SITL) reports the servo angles relative to the body
under horizon-lock flags (AUTOPILOTS.md), and ``"flags"`` for any other autopilot. A vehicle without
a gimbal report (no mount configured) gets a
virtual gimbal (sitl.gimbal, ``fallback_pointing``: the paper's earth-stabilised sensor by default)
once ``grace_s`` wall seconds have passed since the first position without one.

:meth:`now_s` is the time up to which every stream in use has a sample: the sensor scans only times
it can interpolate, so the vehicle's clock (SITL's own speed, whatever it is) drives the scans.
``origin`` None takes the vehicle's HOME_POSITION (requested with MAV_CMD_REQUEST_MESSAGE) or, if none
comes within ``grace_s``, the point under the first position at home height (``alt - relative_alt``);
positions are kept geodetic and converted at :meth:`pose_at`, so the origin may come after them.
A boot clock running backwards by more than 1 s is a reboot: the buffers are cleared (counted).
"""

from __future__ import annotations

import bisect
import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable

import sitl._mavlink2  # noqa: F401  -- MAVLink 2 before pymavlink is imported

# isort: split
import numpy as np
from pymavlink import mavutil

from payload.maths.frames import GIMBAL_ATTITUDES, NED_TO_ENU, gimbal_rotation_to_ned
from sitl.flight import FlightPose, euler_zyx_to_quaternion
from sitl.geodetic import GeodeticOrigin
from sitl.gimbal import ARDUPILOT_FLAGS, FixedPointing, Gimbal, Pointing
from sitl.sensor_model import sensor_to_enu_rotation
from sitl.sensor_process import SensorPose

__all__ = ["EARTH_STABILISED", "MavlinkPoseSource", "nlerp"]

M = mavutil.mavlink
_LOG = logging.getLogger("sitl.pose_from")
EARTH_STABILISED = FixedPointing(pitch_rad=0.0, yaw_rad=0.0, yaw_in_earth_frame=True)  # sensor frame == NED
REQUEST_RETRY_S = 2.0
PROVISIONAL_SYSTEM = 1  # ArduPilot's and PX4's default SYSID_THISMAV / MAV_SYS_ID
REBOOT_BACKSTEP_S = 1.0
_POSE_MESSAGES = ("GLOBAL_POSITION_INT", "ATTITUDE", "GIMBAL_DEVICE_ATTITUDE_STATUS")
_GROUPS = (M.MAV_DATA_STREAM_POSITION, M.MAV_DATA_STREAM_EXTRA1, M.MAV_DATA_STREAM_EXTRA3)


def nlerp(q0: np.ndarray, q1: np.ndarray, w: float) -> np.ndarray:
    """Normalised linear interpolation of unit quaternions (4,) at ``w`` in [0, 1] (shortest way)."""
    q1 = q1 if float(np.dot(q0, q1)) >= 0 else -q1
    q = (1.0 - w) * q0 + w * q1
    return q / np.linalg.norm(q)


class _Stream:
    """Samples (t_s, values) of one stream, increasing in time, trimmed to ``keep_s``."""

    def __init__(self, keep_s: float):
        self.keep_s = keep_s
        self.t: list[float] = []
        self.v: list = []

    def add(self, t_s: float, value) -> bool:
        if self.t and t_s <= self.t[-1]:
            if t_s == self.t[-1]:
                self.v[-1] = value
                return True
            return False
        self.t.append(t_s)
        self.v.append(value)
        if self.t[-1] - self.t[0] > 2 * self.keep_s:
            k = bisect.bisect_left(self.t, self.t[-1] - self.keep_s)
            del self.t[:k], self.v[:k]
        return True

    @property
    def last_t(self) -> float:
        return self.t[-1] if self.t else -math.inf

    def bracket(self, t_s: float, max_gap_s: float):
        """(v0, v1, w): the value at ``t_s`` interpolates v0 -> v1 at w; None outside or in a gap."""
        if not self.t or t_s < self.t[0] or t_s > self.t[-1]:
            return None
        j = bisect.bisect_left(self.t, t_s)
        if self.t[j] == t_s:
            return self.v[j], self.v[j], 0.0
        t0, t1 = self.t[j - 1], self.t[j]
        if t1 - t0 > max_gap_s:
            return None
        return self.v[j - 1], self.v[j], (t_s - t0) / (t1 - t0)

    def clear(self) -> None:
        self.t.clear()
        self.v.clear()


class MavlinkPoseSource:
    """Pose and gimbal of a real vehicle over MAVLink (module docstring). :meth:`start` connects and waits
    until the pose is usable; :meth:`stop` closes the link. Thread-safe (a reader thread fills it)."""

    def __init__(
        self,
        url: str,
        origin: GeodeticOrigin | None = None,
        *,
        source_system: int | None = None,
        source_component: int = M.MAV_COMP_ID_ONBOARD_COMPUTER2,
        stream_hz: float = 10.0,
        fallback_pointing: Pointing = EARTH_STABILISED,
        grace_s: float = 2.0,
        max_gap_s: float = 1.0,
        keep_s: float = 60.0,
        need_unix_time: bool = False,
        gimbal_attitude: str = "auto",
        wall: Callable[[], float] = time.monotonic,
    ):
        if not isinstance(url, str) or ":" not in url:
            raise ValueError(f"pose_from={url!r}: must be a mavutil URL such as tcp:127.0.0.1:5760")
        for name, v, lo, hi in (
            ("source_system", PROVISIONAL_SYSTEM if source_system is None else source_system, 1, 254),
            ("source_component", source_component, 1, 255),
        ):
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{name}={v!r}: must be an integer {lo}..{hi}")
        for name, v in (
            ("stream_hz", stream_hz),
            ("grace_s", grace_s),
            ("max_gap_s", max_gap_s),
            ("keep_s", keep_s),
        ):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}={v!r}: must be a finite number > 0")
        if gimbal_attitude != "auto" and gimbal_attitude not in GIMBAL_ATTITUDES:
            raise ValueError(
                f"gimbal_attitude={gimbal_attitude!r}: must be auto or one of {GIMBAL_ATTITUDES}"
            )
        self.gimbal_attitude_setting = gimbal_attitude
        self.url = url
        self.origin = origin
        self.learn_system = source_system is None
        self.source_system = PROVISIONAL_SYSTEM if source_system is None else source_system
        self.source_component = source_component
        self.stream_hz = float(stream_hz)
        self.grace_s = float(grace_s)
        self.max_gap_s = float(max_gap_s)
        self.need_unix_time = bool(need_unix_time)
        self._wall = wall
        self._virtual = Gimbal(fallback_pointing, max_rate_rps=None)
        self._lock = threading.Lock()
        self._pos = _Stream(keep_s)
        self._att = _Stream(keep_s)
        self._gim = _Stream(keep_s)
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._conn = None
        self._first_pos_wall: float | None = None
        self._first_fix: tuple[float, float, float] | None = None
        self.target_system: int | None = None
        self.target_component: int | None = None
        self.vehicle_type: int | None = None
        self.autopilot: int | None = None
        self.unix_offset_s: float | None = None
        self.stats = {
            "messages": 0,
            "positions": 0,
            "attitudes": 0,
            "gimbal": 0,
            "requests": 0,
            "out_of_order": 0,
            "reboots": 0,
            "virtual_gimbal_poses": 0,
            "gaps": 0,
        }

    # --- lifecycle -----------------------------------------------------------------------------
    def start(self, timeout_s: float = 30.0) -> MavlinkPoseSource:
        """Open the link, start reading, and wait (wall ``timeout_s``) until position, attitude and the
        gimbal (or its grace time) are in; raises TimeoutError saying what is missing."""
        if self._thread is not None:
            raise RuntimeError("start: already started")
        try:
            self._conn = mavutil.mavlink_connection(
                self.url,
                source_system=self.source_system,
                source_component=self.source_component,
                autoreconnect=False,
                retries=1,
            )
        except OSError as exc:
            raise OSError(
                exc.errno, f"pose_from={self.url!r}: cannot connect ({exc.strerror or exc})"
            ) from None
        self._thread = threading.Thread(target=self._run, name=f"pose-from-{self.url}", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            missing = self.missing()
            self.stop()
            raise TimeoutError(
                f"pose_from={self.url!r}: no usable pose within {timeout_s} s (missing: {missing})"
            )
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.close()
            self._conn = None

    def __enter__(self) -> MavlinkPoseSource:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc) -> None:
        self.stop()

    def missing(self) -> str:
        """What readiness still waits for (empty when ready)."""
        with self._lock:
            out = []
            if self.target_system is None:
                out.append("HEARTBEAT")
            if not self._pos.t:
                out.append("GLOBAL_POSITION_INT")
            elif self.origin is None and not self._grace_over():
                out.append("HOME_POSITION (or its grace time)")
            if not self._att.t:
                out.append("ATTITUDE")
            if not self._gim.t and not self._grace_over():
                out.append("GIMBAL_DEVICE_ATTITUDE_STATUS (or its grace time)")
            if self.need_unix_time and self.unix_offset_s is None:
                out.append("SYSTEM_TIME")
            return ", ".join(out)

    # --- the sensor's side -------------------------------------------------------------------------
    def _grace_over(self) -> bool:
        return self._first_pos_wall is not None and self._wall() - self._first_pos_wall >= self.grace_s

    def _ready_until(self) -> float:
        if self.target_system is None or (self.need_unix_time and self.unix_offset_s is None):
            return -math.inf
        if self.origin is None:
            if self._first_fix is None or not self._grace_over():
                return -math.inf
            self.origin = GeodeticOrigin(
                *self._first_fix
            )  # no HOME_POSITION: under the first fix, home height
            _LOG.info(
                "pose_from %s: origin under the first position (no HOME_POSITION) %s", self.url, self.origin
            )
        t = min(self._pos.last_t, self._att.last_t)
        if self._gim.t:
            return min(t, self._gim.last_t)
        return t if self._grace_over() else -math.inf

    def now_s(self) -> float:
        with self._lock:
            return self._ready_until()

    def wall_s_until(self, t_s: float) -> float:
        return 0.0 if t_s <= self.now_s() else 1.0 / self.stream_hz / 2

    def set_fallback_pointing(self, pointing: Pointing) -> None:
        """Point the virtual gimbal (used while the vehicle reports none)."""
        self._virtual.set_pointing(pointing)

    @property
    def uses_virtual_gimbal(self) -> bool:
        with self._lock:
            return not self._gim.t

    def pose_at(self, t_s: float) -> SensorPose | None:
        """The pose at boot time ``t_s`` interpolated from the samples either side (None in a gap)."""
        with self._lock:
            origin = self.origin
            p = self._pos.bracket(t_s, self.max_gap_s)
            a = self._att.bracket(t_s, self.max_gap_s)
            g = self._gim.bracket(t_s, self.max_gap_s) if self._gim.t else None
            use_virtual = not self._gim.t
        if p is None or a is None or (g is None and not use_virtual):
            self.stats["gaps"] += 1
            return None
        if origin is None:
            return None
        (g0, v0), (g1, v1), w = p[0], p[1], p[2]
        p0 = origin.geodetic_to_enu(*g0)
        pos = p0 if w == 0.0 else (1 - w) * p0 + w * origin.geodetic_to_enu(*g1)
        vel = (1 - w) * v0 + w * v1
        q_v = nlerp(a[0], a[1], a[2])
        if use_virtual:
            return self._virtual_pose(t_s, pos, vel, q_v)
        (gq0, _), (gq1, flags1), gw = g
        flags = int(g[0][1] if gw < 0.5 else flags1)
        q_g = nlerp(gq0, gq1, gw)
        R = NED_TO_ENU @ gimbal_rotation_to_ned(q_v, q_g, flags, self.gimbal_attitude)
        return SensorPose(float(t_s), pos, vel, q_v, q_g, flags, R)

    @property
    def gimbal_attitude(self) -> str:
        """How the vehicle's gimbal reports are read (``"auto"`` resolved by the autopilot heard)."""
        if self.gimbal_attitude_setting != "auto":
            return self.gimbal_attitude_setting
        return "body" if self.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA else "flags"

    def _virtual_pose(self, t_s: float, pos: np.ndarray, vel: np.ndarray, q_v: np.ndarray) -> SensorPose:
        w, x, y, z = q_v
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) % (2 * math.pi)
        ang = self._virtual.update(FlightPose(float(t_s), pos, vel, roll, pitch, yaw))
        self.stats["virtual_gimbal_poses"] += 1
        return SensorPose(
            float(t_s),
            pos,
            vel,
            q_v,
            ang.quaternion_relative(),
            ARDUPILOT_FLAGS,
            sensor_to_enu_rotation(ang.roll_rad, ang.pitch_rad, ang.yaw_earth_rad),
        )

    # --- the link ------------------------------------------------------------------------------
    def _run(self) -> None:
        conn = self._conn
        next_hb = 0.0
        next_request = 0.0
        attempts = 0
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                if now >= next_hb:
                    conn.mav.heartbeat_send(
                        M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE
                    )
                    next_hb = now + 1.0
                if self.target_system is not None and now >= next_request and not self._streaming():
                    self._request_streams(attempts)
                    attempts += 1
                    next_request = now + REQUEST_RETRY_S
                msg = conn.recv_match(blocking=True, timeout=0.05)
            except (OSError, ValueError) as exc:  # link gone (closed socket, peer reset)
                if not self._stop.is_set():
                    _LOG.warning("pose_from %s: link error: %s", self.url, exc)
                return
            if msg is not None:
                self._on_message(msg)
            if not self._ready.is_set() and self.now_s() > -math.inf:
                self._ready.set()

    def _streaming(self) -> bool:
        with self._lock:
            return bool(self._pos.t and self._att.t)

    def _request_streams(self, attempt: int) -> None:
        conn, ts, tc = self._conn, self.target_system, self.target_component
        interval_us = 1e6 / self.stream_hz
        for name in _POSE_MESSAGES:
            conn.mav.command_long_send(
                ts,
                tc,
                M.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                getattr(M, f"MAVLINK_MSG_ID_{name}"),
                interval_us,
                0,
                0,
                0,
                0,
                0,
            )
        conn.mav.command_long_send(
            ts, tc, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_SYSTEM_TIME, 1e6, 0, 0, 0, 0, 0
        )
        if self.origin is None:
            conn.mav.command_long_send(
                ts, tc, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0
            )
        if attempt >= 1:
            rate = max(1, int(round(self.stream_hz)))
            for sid in _GROUPS:
                conn.mav.request_data_stream_send(ts, tc, sid, rate, 1)
        self.stats["requests"] += 1

    def _on_message(self, msg) -> None:
        kind = msg.get_type()
        self.stats["messages"] += 1
        src = msg.get_srcSystem()
        if kind == "HEARTBEAT":
            if (
                self.target_system is None
                and msg.autopilot != M.MAV_AUTOPILOT_INVALID
                and msg.type not in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER)
            ):
                self.target_system, self.target_component = src, msg.get_srcComponent()
                self.vehicle_type, self.autopilot = msg.type, msg.autopilot
                if self.learn_system:  # from now on a component of the vehicle's own system
                    self.source_system = src
                    if self._conn is not None:
                        self._conn.mav.srcSystem = src
                _LOG.info("pose_from %s: vehicle sysid %d compid %d", self.url, src, self.target_component)
            return
        if src != self.target_system:
            return
        if kind == "GLOBAL_POSITION_INT":
            self._on_position(msg)
        elif kind == "HOME_POSITION":
            self._on_home(msg)
        elif kind == "ATTITUDE":
            self._add(
                self._att,
                msg.time_boot_ms / 1e3,
                euler_zyx_to_quaternion(msg.roll, msg.pitch, msg.yaw),
                "attitudes",
            )
        elif kind == "ATTITUDE_QUATERNION":
            q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=float)
            self._add(self._att, msg.time_boot_ms / 1e3, q / np.linalg.norm(q), "attitudes")
        elif kind == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            q = np.asarray(msg.q, dtype=float)
            if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5:
                self._add(
                    self._gim, msg.time_boot_ms / 1e3, (q / np.linalg.norm(q), int(msg.flags)), "gimbal"
                )
        elif kind == "SYSTEM_TIME" and msg.time_unix_usec > 0 and self.unix_offset_s is None:
            with self._lock:
                self.unix_offset_s = round(msg.time_unix_usec / 1e6 - msg.time_boot_ms / 1e3, 6)

    def _on_position(self, msg) -> None:
        lat, lon, alt = msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1e3
        if self._first_pos_wall is None:
            self._first_pos_wall = self._wall()
            self._first_fix = (lat, lon, alt - msg.relative_alt / 1e3)
        vel = np.array([msg.vy, msg.vx, -msg.vz], dtype=float) / 100.0
        self._add(self._pos, msg.time_boot_ms / 1e3, (np.array([lat, lon, alt]), vel), "positions")

    def _on_home(self, msg) -> None:
        with self._lock:
            if self.origin is None:
                self.origin = GeodeticOrigin(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3)
                _LOG.info("pose_from %s: origin at the vehicle's home %s", self.url, self.origin)

    def _add(self, stream: _Stream, t_s: float, value, counter: str) -> None:
        with self._lock:
            if stream.t and t_s < stream.last_t - REBOOT_BACKSTEP_S:
                self.stats["reboots"] += 1
                _LOG.warning(
                    "pose_from %s: vehicle clock went back to %.3f s: reboot, buffers cleared", self.url, t_s
                )
                for s in (self._pos, self._att, self._gim):
                    s.clear()
            if stream.add(t_s, value):
                self.stats[counter] += 1
            else:
                self.stats["out_of_order"] += 1
