"""The UAV's recent pose, interpolated to detection times: position, vehicle attitude, gimbal attitude.

Three independent streams, each a ring of strictly increasing sample times on the detection clock
(payload.adapters.timesync maps the autopilot's clock onto it):

- position: ENU metres about the swarm's geodetic origin (DESIGN.md), from WGS-84 latitude,
  longitude and altitude by ``pymap3d.geodetic2enu`` (GLOBAL_POSITION_INT), or given in ENU;
- vehicle attitude: body -> NED unit quaternion (w, x, y, z) (ATTITUDE_QUATERNION, or ATTITUDE);
- gimbal attitude: GIMBAL_DEVICE_ATTITUDE_STATUS ``q`` and ``flags`` (payload.maths.frames).

:meth:`PoseBuffer.lookup` interpolates each stream to the query times (payload.maths.pose_interp:
linear for position, slerp for quaternions; gimbal samples whose flags differ are not blended, the
nearer one is taken) and composes the sensor -> ENU rotation for the configured mount:

- ``"gimbal"``: ``NED_TO_ENU @ gimbal_rotation_to_ned(vehicle_q, gimbal_q, flags, gimbal_attitude)``
  (frames: the report read by its flags, as body-relative servo angles, or as an earth-frame attitude;
  ``[gimbal] attitude`` in the configuration);
- ``"fixed"``: ``NED_TO_ENU @ R(vehicle_q) R(mount_q)``, a sensor bolted to the airframe;
- ``"earth"``: ``NED_TO_ENU``, an earth-stabilised sensor (the paper's case, sensor frame = NED).

The sensor position is the vehicle position plus the lever arm (body FRD metres) rotated by the
vehicle attitude. A time no stream can answer is refused with a reason ``"<stream>_<status>"``
(``position_stale``, ``attitude_gap``, ``gimbal_missing``, ``position_too_old``; pose_interp), and
a sample that is not finite, out of range, not a unit quaternion or not newer than the last one of
its stream is refused with a reason; both are counted (:attr:`PoseBuffer.counters`).
Thread-safe: the MAVLink link adds samples from its thread while the process looks poses up.
"""

from __future__ import annotations

import math
import threading
from collections import Counter
from dataclasses import dataclass

import numpy as np
import pymap3d

from payload.maths.frames import (
    GIMBAL_ATTITUDES,
    NED_TO_ENU,
    fixed_mount_rotation_to_ned,
    gimbal_rotation_to_ned,
    gimbal_yaw_in_earth_frame,
    quaternion_to_rotation,
    validate_quaternion,
)
from payload.maths.pose_interp import STATUS_NAMES, STATUS_OK, bracket, lerp, slerp

__all__ = ["MOUNTS", "STREAMS", "PoseBuffer", "PoseLookup"]

MOUNTS = ("gimbal", "fixed", "earth")
STREAMS = ("position", "attitude", "gimbal")
_IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])


class _Ring:
    """The newest ``capacity`` rows (width ``width``) with strictly increasing times, kept contiguous.

    Storage is 2 capacity rows; when the end is reached the newest ``capacity`` rows move to the
    front (amortised O(1) per append), so :meth:`times` and :meth:`values` are plain slices.
    """

    def __init__(self, capacity: int, width: int):
        self.capacity = capacity
        self._t = np.empty(2 * capacity)
        self._v = np.empty((2 * capacity, width))
        self._start = 0
        self._end = 0

    def __len__(self) -> int:
        return self._end - self._start

    def newest_s(self) -> float | None:
        return float(self._t[self._end - 1]) if self._end > self._start else None

    def oldest_s(self) -> float | None:
        return float(self._t[self._start]) if self._end > self._start else None

    def append(self, t_s: float, row: np.ndarray) -> str | None:
        """Add one sample; returns ``"time_backwards"`` / ``"duplicate_time"`` if not newer than the last."""
        last = self.newest_s()
        if last is not None and t_s <= last:
            return "duplicate_time" if t_s == last else "time_backwards"
        if self._end == self._t.size:
            keep = self.capacity - 1
            self._t[:keep] = self._t[self._end - keep : self._end]
            self._v[:keep] = self._v[self._end - keep : self._end]
            self._start, self._end = 0, keep
        self._t[self._end] = t_s
        self._v[self._end] = row
        self._end += 1
        if self._end - self._start > self.capacity:
            self._start += 1
        return None

    def times(self) -> np.ndarray:
        return self._t[self._start : self._end]

    def values(self) -> np.ndarray:
        return self._v[self._start : self._end]

    def clear(self) -> None:
        self._start = self._end = 0


@dataclass(frozen=True)
class PoseLookup:
    """Poses at ``t_s`` (n,). Rows where ``ok`` is False hold NaN and their ``reasons`` entry says why.

    ``sensor_pos_enu`` (n, 3) m and ``rotation_sensor_to_enu`` (n, 3, 3) (``v_enu = R v_sensor``)
    are what the measurement conversion needs; ``vehicle_pos_enu`` (n, 3), ``vehicle_q`` (n, 4)
    body -> NED, ``gimbal_q`` (n, 4) and ``gimbal_flags`` (n,) (-1 where not used) are the
    interpolated inputs; ``reasons`` has ``""`` where ok.
    """

    t_s: np.ndarray
    ok: np.ndarray
    reasons: tuple[str, ...]
    sensor_pos_enu: np.ndarray
    rotation_sensor_to_enu: np.ndarray
    vehicle_pos_enu: np.ndarray
    vehicle_q: np.ndarray
    gimbal_q: np.ndarray
    gimbal_flags: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.size)


def _finite_positive(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name}={value!r}: must be a finite number > 0")
    return value


class PoseBuffer:
    """Ring buffers of the vehicle's position, attitude and gimbal attitude (module docstring).

    Args:
        origin_geodetic: (lat_deg, lon_deg, alt_m) of the ENU origin (WGS-84; alt as the autopilot's).
        mount: ``"gimbal"`` (default), ``"fixed"`` or ``"earth"`` (module docstring).
        mount_q: (4,) sensor attitude in the body frame for ``"fixed"`` (w, x, y, z).
        lever_arm_frd_m: (3,) sensor position in the body frame (forward, right, down), m.
        capacity: samples kept per stream (the newest).
        max_gap_s: a query needs a sample of each stream within this on both sides, s (pose_interp).
        max_extrapolation_s: how far outside a stream's sampled span it is extrapolated, s.
        max_distance_m: positions farther than this from the origin are refused (absurd), m.
        gimbal_attitude: how a gimbal report is read, one of payload.maths.frames.GIMBAL_ATTITUDES.
    """

    def __init__(
        self,
        origin_geodetic: tuple[float, float, float],
        mount: str = "gimbal",
        mount_q: np.ndarray | None = None,
        lever_arm_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
        capacity: int = 512,
        max_gap_s: float = 0.25,
        max_extrapolation_s: float = 0.1,
        max_distance_m: float = 1.0e6,
        gimbal_attitude: str = "flags",
    ):
        if len(origin_geodetic) != 3:
            raise ValueError(f"origin_geodetic={origin_geodetic!r}: must be (lat_deg, lon_deg, alt_m)")
        lat0, lon0, alt0 = (float(v) for v in origin_geodetic)
        if not (math.isfinite(lat0) and -90.0 <= lat0 <= 90.0):
            raise ValueError(f"origin_geodetic lat_deg={lat0!r}: must be in [-90, 90]")
        if not (math.isfinite(lon0) and -180.0 <= lon0 <= 180.0):
            raise ValueError(f"origin_geodetic lon_deg={lon0!r}: must be in [-180, 180]")
        if not math.isfinite(alt0):
            raise ValueError(f"origin_geodetic alt_m={alt0!r}: must be finite")
        if mount not in MOUNTS:
            raise ValueError(f"mount={mount!r}: must be one of {MOUNTS}")
        if gimbal_attitude not in GIMBAL_ATTITUDES:
            raise ValueError(f"gimbal_attitude={gimbal_attitude!r}: must be one of {GIMBAL_ATTITUDES}")
        self.gimbal_attitude = gimbal_attitude
        if mount == "fixed":
            if mount_q is None:
                raise ValueError("mount_q=None: a 'fixed' mount needs the sensor's body-frame attitude (4,)")
            mount_q = validate_quaternion(np.asarray(mount_q, dtype=float).reshape(4), "mount_q")
        lever = np.asarray(lever_arm_frd_m, dtype=float).reshape(-1)
        if lever.shape != (3,) or not np.isfinite(lever).all():
            raise ValueError(f"lever_arm_frd_m={lever_arm_frd_m!r}: must be 3 finite metres (F, R, D)")
        if not isinstance(capacity, int) or capacity < 2:
            raise ValueError(f"capacity={capacity!r}: must be an integer >= 2")
        self.origin_geodetic = (lat0, lon0, alt0)
        self.mount = mount
        self.mount_q = mount_q
        self.lever_arm_frd_m = lever
        self.max_gap_s = _finite_positive("max_gap_s", max_gap_s)
        max_extrapolation_s = float(max_extrapolation_s)
        if not math.isfinite(max_extrapolation_s) or max_extrapolation_s < 0.0:
            raise ValueError(f"max_extrapolation_s={max_extrapolation_s!r}: must be a finite number >= 0")
        self.max_extrapolation_s = max_extrapolation_s
        self.max_distance_m = _finite_positive("max_distance_m", max_distance_m)
        self.needs_attitude = mount != "earth" or bool(np.any(lever != 0.0))
        self.needs_gimbal = mount == "gimbal"
        self._rings = {
            "position": _Ring(capacity, 3),
            "attitude": _Ring(capacity, 4),
            "gimbal": _Ring(capacity, 5),  # q (4) and flags
        }
        self._lock = threading.RLock()
        self.counters: Counter[str] = Counter()

    # --- input ---------------------------------------------------------------------------------
    def _refuse(self, stream: str, reason: str) -> str:
        with self._lock:
            self.counters[f"{stream}_refused_{reason}"] += 1
        return reason

    def _append(self, stream: str, t_s: float, row: np.ndarray) -> str | None:
        with self._lock:
            reason = self._rings[stream].append(t_s, row)
            if reason is not None:
                return self._refuse(stream, reason)
            self.counters[f"{stream}_samples"] += 1
            return None

    @staticmethod
    def _bad_time(t_s: float) -> bool:
        return not isinstance(t_s, int | float | np.floating | np.integer) or not math.isfinite(float(t_s))

    def add_position_geodetic(self, t_s: float, lat_deg: float, lon_deg: float, alt_m: float) -> str | None:
        """Add a WGS-84 position at ``t_s``; returns None, or the reason it was refused.

        Refused: ``bad_time``; ``not_finite``; ``out_of_range`` (|lat| > 90, |lon| > 180);
        ``no_fix`` (lat = lon = 0 exactly, what ArduPilot sends before it has a position);
        ``far_from_origin`` (> ``max_distance_m``); ``time_backwards`` / ``duplicate_time``.
        """
        if self._bad_time(t_s):
            return self._refuse("position", "bad_time")
        vals = (float(lat_deg), float(lon_deg), float(alt_m))
        if not all(math.isfinite(v) for v in vals):
            return self._refuse("position", "not_finite")
        lat, lon, alt = vals
        if abs(lat) > 90.0 or abs(lon) > 180.0:
            return self._refuse("position", "out_of_range")
        if lat == 0.0 and lon == 0.0:
            return self._refuse("position", "no_fix")
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt, *self.origin_geodetic)
        return self._add_position(float(t_s), np.array([float(e), float(n), float(u)]))

    def add_position_enu(self, t_s: float, pos_enu: np.ndarray) -> str | None:
        """Add an ENU position (3,) m at ``t_s``; returns None or the refusal reason (as above)."""
        if self._bad_time(t_s):
            return self._refuse("position", "bad_time")
        p = np.asarray(pos_enu, dtype=float).reshape(-1)
        if p.shape != (3,):
            raise ValueError(f"pos_enu has shape {np.shape(pos_enu)}: expected (3,)")
        if not np.isfinite(p).all():
            return self._refuse("position", "not_finite")
        return self._add_position(float(t_s), p)

    def _add_position(self, t_s: float, p: np.ndarray) -> str | None:
        if float(np.linalg.norm(p)) > self.max_distance_m:
            return self._refuse("position", "far_from_origin")
        return self._append("position", t_s, p)

    def _check_q(self, stream: str, q: np.ndarray) -> tuple[np.ndarray | None, str | None]:
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (4,):
            raise ValueError(f"{stream} quaternion has shape {q.shape}: expected (4,) (w, x, y, z)")
        if not np.isfinite(q).all():
            return None, self._refuse(stream, "not_finite")
        try:
            return validate_quaternion(q, stream), None
        except ValueError:
            return None, self._refuse(stream, "not_unit")

    def add_attitude(self, t_s: float, q_body_to_ned: np.ndarray) -> str | None:
        """Add the vehicle attitude (4,) body -> NED at ``t_s``; refused: ``bad_time``,
        ``not_finite``, ``not_unit`` (norm off 1 by more than frames.QUATERNION_NORM_TOLERANCE),
        ``time_backwards`` / ``duplicate_time``. Slightly off-norm quaternions are normalised."""
        if self._bad_time(t_s):
            return self._refuse("attitude", "bad_time")
        q, reason = self._check_q("attitude", q_body_to_ned)
        return reason if q is None else self._append("attitude", float(t_s), q)

    def add_gimbal(self, t_s: float, q: np.ndarray, flags: int) -> str | None:
        """Add a GIMBAL_DEVICE_ATTITUDE_STATUS attitude (4,) and flags at ``t_s``; refused as
        :meth:`add_attitude`, and ``bad_flags`` (not a uint16, or both yaw-frame flags set)."""
        if self._bad_time(t_s):
            return self._refuse("gimbal", "bad_time")
        try:
            gimbal_yaw_in_earth_frame(int(flags))
        except (ValueError, TypeError, OverflowError):
            return self._refuse("gimbal", "bad_flags")
        qq, reason = self._check_q("gimbal", q)
        if qq is None:
            return reason
        return self._append("gimbal", float(t_s), np.concatenate([qq, [float(int(flags))]]))

    def clear(self) -> None:
        """Forget every sample (the autopilot rebooted, its clock mapping changed)."""
        with self._lock:
            for r in self._rings.values():
                r.clear()
            self.counters["cleared"] += 1

    def newest_s(self) -> dict[str, float | None]:
        """Time of the newest sample of each stream (None if empty)."""
        with self._lock:
            return {k: r.newest_s() for k, r in self._rings.items()}

    def oldest_s(self) -> dict[str, float | None]:
        """Time of the oldest sample held of each stream (None if empty)."""
        with self._lock:
            return {k: r.oldest_s() for k, r in self._rings.items()}

    def counters_snapshot(self) -> dict[str, int]:
        """A copy of :attr:`counters` (taken under the lock): ``<stream>_samples``,
        ``<stream>_refused_<reason>``, ``lookups``, ``lookups_ok``, ``lookups_refused_<reason>``,
        ``cleared``."""
        with self._lock:
            return dict(self.counters)

    def sample_counts(self) -> dict[str, int]:
        """Samples held per stream."""
        with self._lock:
            return {k: len(r) for k, r in self._rings.items()}

    # --- output --------------------------------------------------------------------------------
    def lookup(self, t_s: float | np.ndarray) -> PoseLookup:
        """The sensor pose at each of ``t_s`` (scalar or (n,)) on the detection clock (module docstring).

        Raises:
            ValueError: a non-finite query time (a detection's time is validated before it gets here).
        """
        tq = np.asarray(t_s, dtype=float).reshape(-1)
        if not np.isfinite(tq).all():
            raise ValueError(f"t_s holds a non-finite time ({tq[~np.isfinite(tq)][0]!r})")
        n = tq.size
        reasons = [""] * n
        ok = np.ones(n, dtype=bool)
        with self._lock:
            pos_ring, att_ring, gim_ring = (self._rings[s] for s in STREAMS)
            pos, st = self._interp_lerp(pos_ring, tq)
            self._mark(ok, reasons, st, "position")
            if self.needs_attitude:
                vq, st = self._interp_slerp(att_ring, tq)
                self._mark(ok, reasons, st, "attitude")
            else:
                vq = np.tile(_IDENTITY_Q, (n, 1))
            if self.needs_gimbal:
                gq, gflags, st = self._interp_gimbal(gim_ring, tq)
                self._mark(ok, reasons, st, "gimbal")
            else:
                gq, gflags = np.full((n, 4), np.nan), np.full(n, -1, dtype=np.int64)
            self.counters["lookups"] += n
            self.counters["lookups_ok"] += int(ok.sum())
            for r in reasons:
                if r:
                    self.counters[f"lookups_refused_{r}"] += 1
        R = np.full((n, 3, 3), np.nan)
        sensor_pos = np.full((n, 3), np.nan)
        if ok.any():
            vq_ok = vq[ok]
            if self.mount == "gimbal":
                R_ned = gimbal_rotation_to_ned(vq_ok, gq[ok], gflags[ok], self.gimbal_attitude)
            elif self.mount == "fixed":
                R_ned = fixed_mount_rotation_to_ned(vq_ok, np.tile(self.mount_q, (vq_ok.shape[0], 1)))
            else:
                R_ned = np.broadcast_to(np.eye(3), (vq_ok.shape[0], 3, 3))
            R[ok] = NED_TO_ENU @ R_ned
            offset = np.zeros((vq_ok.shape[0], 3))
            if np.any(self.lever_arm_frd_m != 0.0):
                offset = (NED_TO_ENU @ quaternion_to_rotation(vq_ok) @ self.lever_arm_frd_m[:, None])[..., 0]
            sensor_pos[ok] = pos[ok] + offset
        nan_rows = ~ok
        pos = pos.copy()
        pos[nan_rows] = np.nan
        vq = vq.copy()
        vq[nan_rows] = np.nan
        if self.needs_gimbal:
            gq = gq.copy()
            gq[nan_rows] = np.nan
            gflags = np.where(nan_rows, -1, gflags)
        return PoseLookup(tq, ok, tuple(reasons), sensor_pos, R, pos, vq, gq, gflags)

    def _mark(self, ok: np.ndarray, reasons: list[str], status: np.ndarray, stream: str) -> None:
        for i in np.flatnonzero(status != STATUS_OK):
            if ok[i]:
                ok[i] = False
                reasons[i] = f"{stream}_{STATUS_NAMES[status[i]]}"

    def _interp_lerp(self, ring: _Ring, tq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b = bracket(ring.times(), tq, self.max_gap_s, self.max_extrapolation_s)
        v = ring.values()
        if len(ring) == 0:
            return np.full((tq.size, v.shape[1]), np.nan), b.status
        return lerp(v[b.i0], v[b.i1], b.u), b.status

    def _interp_slerp(self, ring: _Ring, tq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b = bracket(ring.times(), tq, self.max_gap_s, self.max_extrapolation_s)
        v = ring.values()
        if len(ring) == 0:
            return np.tile(_IDENTITY_Q, (tq.size, 1)), b.status
        q = slerp(v[b.i0, :4], v[b.i1, :4], b.u)
        q[b.status != STATUS_OK] = _IDENTITY_Q
        return q, b.status

    def _interp_gimbal(self, ring: _Ring, tq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        b = bracket(ring.times(), tq, self.max_gap_s, self.max_extrapolation_s)
        v = ring.values()
        if len(ring) == 0:
            return np.tile(_IDENTITY_Q, (tq.size, 1)), np.zeros(tq.size, dtype=np.int64), b.status
        i0, i1, u = b.i0.copy(), b.i1.copy(), b.u.copy()
        f0, f1 = v[i0, 4].astype(np.int64), v[i1, 4].astype(np.int64)
        differ = f0 != f1  # a change of frame between samples: take the nearer one, never blend
        nearer = np.where(u < 0.5, i0, i1)
        i0[differ] = i1[differ] = nearer[differ]
        u[differ] = 0.0
        q = slerp(v[i0, :4], v[i1, :4], u)
        q[b.status != STATUS_OK] = _IDENTITY_Q
        flags = v[i0, 4].astype(np.int64)
        return q, flags, b.status
