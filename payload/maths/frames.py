"""Rotations between the sensor, vehicle, NED and ENU frames (DESIGN.md conventions).

Conventions:

- Quaternions are ``(w, x, y, z)``, Hamilton product, and active: ``q`` of a body->NED
  attitude maps body-frame vectors to NED, ``v_ned = R(q) v_body`` (MAVLink ATTITUDE_QUATERNION).
- Euler angles are ZYX (yaw, then pitch, then roll): ``R = Rz(yaw) Ry(pitch) Rx(roll)``, radians.
- NED: x North, y East, z Down. ENU (the project's local frame): x East, y North, z Up.
  ``NED_TO_ENU`` swaps the first two axes and negates the third; it is its own inverse.
- The sensor frame is FRD-like: x boresight, y right, z down (DESIGN.md, Detections).

GIMBAL_DEVICE_ATTITUDE_STATUS (MAVLink common.xml, gimbal protocol v2): the reported quaternion
is the gimbal (sensor) attitude with roll and pitch relative to the horizon; its yaw is relative
to the vehicle heading when ``GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME`` (32) is set ("earth
frame rotated so that the x-axis is pointing forward"), to North when
``GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME`` (64) is set; with neither set, to North if
``GIMBAL_DEVICE_FLAGS_YAW_LOCK`` (16) is set, else to the vehicle heading (backwards
compatibility). Both frame flags set is not allowed. ``ROLL_LOCK`` (4) and ``PITCH_LOCK`` (8)
say how the gimbal is driven (held against the horizon rather than following the vehicle); they
do not change the frame of the report. ArduPilot sends flags 44 = ROLL_LOCK | PITCH_LOCK |
YAW_IN_VEHICLE_FRAME; a camera looking straight down reports q ~= (0.7071, 0, -0.7071, 0).
So ``R_sensor->NED = Rz(vehicle yaw) R(q_gimbal)`` (vehicle-frame yaw) or ``R(q_gimbal)``
(earth-frame yaw); the vehicle's roll and pitch do not enter.

Not every gimbal reports as its flags say (:data:`GIMBAL_ATTITUDES`, :func:`gimbal_rotation_to_ned`):
ArduPilot's servo mount (MNT1_TYPE 1) sends the servo angles it drives, relative to the vehicle body,
under the flags ROLL_LOCK | PITCH_LOCK (| YAW_IN_VEHICLE_FRAME): read them as body-relative,
``R = R(q_vehicle) R(q_gimbal)`` (the vehicle's roll and pitch enter). Banked 28 deg in a circle,
reading such a report by its flags put the boresight a median 16 deg off (AUTOPILOTS.md). A gimbal
that reports its full attitude against North and the horizon is ``"earth"``: ``R = R(q_gimbal)``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ENU_TO_NED",
    "GIMBAL_DEVICE_FLAGS_PITCH_LOCK",
    "GIMBAL_DEVICE_FLAGS_ROLL_LOCK",
    "GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME",
    "GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME",
    "GIMBAL_DEVICE_FLAGS_YAW_LOCK",
    "GIMBAL_ATTITUDES",
    "NED_TO_ENU",
    "QUATERNION_NORM_TOLERANCE",
    "enu_to_ned",
    "euler_to_quaternion",
    "fixed_mount_rotation_to_ned",
    "gimbal_rotation_to_ned",
    "gimbal_yaw_in_earth_frame",
    "ned_to_enu",
    "quaternion_multiply",
    "quaternion_to_euler",
    "quaternion_to_rotation",
    "rotation_to_quaternion",
    "sensor_rotation_to_enu",
    "sensor_rotation_to_ned",
    "validate_quaternion",
    "yaw_rotation",
]

NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
ENU_TO_NED = NED_TO_ENU  # the same matrix: the map is an involution
NED_TO_ENU.setflags(write=False)

GIMBAL_DEVICE_FLAGS_ROLL_LOCK = 4
GIMBAL_DEVICE_FLAGS_PITCH_LOCK = 8
GIMBAL_DEVICE_FLAGS_YAW_LOCK = 16
GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME = 32
GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME = 64

#: How a GIMBAL_DEVICE_ATTITUDE_STATUS quaternion is read (module docstring): as its ``flags`` say
#: (the gimbal protocol), relative to the vehicle ``body`` (ArduPilot's servo mount, whatever its flags
#: say), or as the full attitude against the ``earth`` (NED), whatever its flags say.
GIMBAL_ATTITUDES = ("flags", "body", "earth")

#: A quaternion whose norm is off 1 by more than this is refused; smaller deviations (float32
#: transport, an autopilot's own rounding) are normalised away.
QUATERNION_NORM_TOLERANCE = 1e-2


def validate_quaternion(q: np.ndarray, name: str = "q") -> np.ndarray:
    """Check a quaternion (..., 4) ``(w, x, y, z)`` is finite and of norm ~1; return it normalised.

    Raises:
        ValueError: wrong shape, a non-finite component, or ``|norm - 1| >``
            :data:`QUATERNION_NORM_TOLERANCE` (names ``name``, the value and the reason).
    """
    q = np.asarray(q, dtype=float)
    if q.ndim < 1 or q.shape[-1] != 4:
        raise ValueError(f"{name} has shape {q.shape}: expected (..., 4) components (w, x, y, z)")
    if not np.isfinite(q).all():
        bad = np.argwhere(~np.isfinite(q).all(axis=-1).reshape(-1))[0, 0]
        raise ValueError(f"{name}={q.reshape(-1, 4)[bad].tolist()}: a component is not finite")
    norm = np.linalg.norm(q, axis=-1)
    off = np.abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE
    if off.any():
        bad = int(np.argwhere(off.reshape(-1))[0, 0])
        raise ValueError(
            f"{name}={q.reshape(-1, 4)[bad].tolist()}: norm {norm.reshape(-1)[bad]:.6g} is not 1 "
            f"(tolerance {QUATERNION_NORM_TOLERANCE})"
        )
    return q / norm[..., None]


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of a unit quaternion (..., 4): ``v_ref = R v_body``."""
    q = validate_quaternion(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[..., 0, 1] = 2.0 * (x * y - w * z)
    R[..., 0, 2] = 2.0 * (x * z + w * y)
    R[..., 1, 0] = 2.0 * (x * y + w * z)
    R[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[..., 1, 2] = 2.0 * (y * z - w * x)
    R[..., 2, 0] = 2.0 * (x * z - w * y)
    R[..., 2, 1] = 2.0 * (y * z + w * x)
    R[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return R


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (..., 4) with ``w >= 0`` of a rotation matrix (..., 3, 3).

    Shepperd's method (J. Guidance and Control 1(3), 1978): of the four ways to extract the
    quaternion it takes, per matrix, the one with the largest pivot, so it is accurate everywhere.
    """
    R = np.asarray(R, dtype=float)
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise ValueError(f"R has shape {R.shape}: expected (..., 3, 3)")
    if not np.isfinite(R).all():
        raise ValueError("R holds a non-finite value")
    err = np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max(axis=(-1, -2))
    if (err > 1e-6).any() or (np.linalg.det(R) <= 0.0).any():
        raise ValueError(f"R is not a rotation matrix (|R R^T - I| up to {err.max():.3g}, or det <= 0)")
    m = R.reshape(-1, 3, 3)
    # 4 w^2, 4 x^2, 4 y^2, 4 z^2 from the diagonal; the largest is the pivot.
    four_sq = np.stack(
        [
            1.0 + m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2],
            1.0 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2],
            1.0 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2],
            1.0 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2],
        ],
        axis=-1,
    )
    pick = np.argmax(four_sq, axis=-1)
    # Off-diagonal combinations: 4 w x, 4 w y, 4 w z, 4 x y, 4 x z, 4 y z.
    wx, wy, wz = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
    xy, xz, yz = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    products = [  # row k: 4 * q_k * (w, x, y, z)
        (four_sq[:, 0], wx, wy, wz),
        (wx, four_sq[:, 1], xy, xz),
        (wy, xy, four_sq[:, 2], yz),
        (wz, xz, yz, four_sq[:, 3]),
    ]
    q = np.empty((m.shape[0], 4))
    for k in range(4):
        sel = pick == k
        if sel.any():
            denom = 2.0 * np.sqrt(four_sq[sel, k])  # 4 q_k / (2 sqrt(4 q_k^2)) = q_k sign-free
            q[sel] = np.stack([c[sel] for c in products[k]], axis=-1) / denom[:, None]
    q *= np.where(q[:, :1] < 0.0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q.reshape(R.shape[:-2] + (4,))


def euler_to_quaternion(roll_rad: np.ndarray, pitch_rad: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """Quaternion (..., 4) of ZYX Euler angles: ``q = q_z(yaw) q_y(pitch) q_x(roll)``."""
    roll, pitch, yaw = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (roll_rad, pitch_rad, yaw_rad))
    )
    for name, a in (("roll_rad", roll), ("pitch_rad", pitch), ("yaw_rad", yaw)):
        if not np.isfinite(a).all():
            raise ValueError(f"{name} holds a non-finite value")
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def quaternion_to_euler(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZYX Euler angles ``(roll, pitch, yaw)`` in radians of a quaternion (..., 4).

    roll, yaw in (-pi, pi], pitch in [-pi/2, pi/2]; at pitch = +-pi/2 (gimbal lock) roll and
    yaw are not separable and the split returned is one of the valid ones.
    """
    q = validate_quaternion(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` (..., 4): the rotation ``b`` followed by ``a``."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape[-1:] != (4,) or b.shape[-1:] != (4,):
        raise ValueError(f"quaternions have shapes {a.shape} and {b.shape}: expected (..., 4)")
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def yaw_rotation(yaw_rad: np.ndarray) -> np.ndarray:
    """``Rz(yaw)`` (..., 3, 3): rotation about the down (NED z) axis, clockwise seen from above."""
    yaw = np.asarray(yaw_rad, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros(yaw.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    """NED vectors (..., 3) to ENU: ``(n, e, d) -> (e, n, -d)``."""
    v = _vectors("v_ned", v_ned)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    """ENU vectors (..., 3) to NED: ``(e, n, u) -> (n, e, -u)``."""
    v = _vectors("v_enu", v_enu)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def gimbal_yaw_in_earth_frame(gimbal_flags: int | np.ndarray) -> np.ndarray:
    """True where a GIMBAL_DEVICE_ATTITUDE_STATUS quaternion's yaw is relative to North.

    YAW_IN_EARTH_FRAME -> True; YAW_IN_VEHICLE_FRAME -> False; neither -> YAW_LOCK (the
    protocol's backwards-compatible reading). Both frame flags set raises ValueError.
    """
    flags = np.asarray(gimbal_flags)
    if flags.dtype.kind not in "iu" or (flags < 0).any() or (flags > 0xFFFF).any():
        raise ValueError(f"gimbal_flags={flags.tolist()}: expected uint16 GIMBAL_DEVICE_FLAGS bit fields")
    vehicle = (flags & GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME) != 0
    earth = (flags & GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME) != 0
    if (vehicle & earth).any():
        bad = flags.reshape(-1)[np.argwhere((vehicle & earth).reshape(-1))[0, 0]]
        raise ValueError(
            f"gimbal_flags={int(bad)}: YAW_IN_VEHICLE_FRAME and YAW_IN_EARTH_FRAME are both set (not allowed)"
        )
    lock = (flags & GIMBAL_DEVICE_FLAGS_YAW_LOCK) != 0
    return np.where(vehicle | earth, earth, lock)


def sensor_rotation_to_ned(
    vehicle_q: np.ndarray, gimbal_q: np.ndarray, gimbal_flags: int | np.ndarray
) -> np.ndarray:
    """Rotation sensor -> NED of a gimbal-mounted sensor from MAVLink attitudes (module docstring).

    Args:
        vehicle_q: (4,) or (n, 4) vehicle attitude, body -> NED (ATTITUDE_QUATERNION).
        gimbal_q: (4,) or (n, 4) GIMBAL_DEVICE_ATTITUDE_STATUS.q: roll and pitch against the
            horizon, yaw against the vehicle heading or North as ``gimbal_flags`` says.
        gimbal_flags: int or (n,) ints, GIMBAL_DEVICE_ATTITUDE_STATUS.flags.

    Returns:
        (3, 3) if every input is a single one, else (n, 3, 3): ``v_ned = R v_sensor``; its first
        column is the boresight in NED.
    """
    R_gimbal = quaternion_to_rotation(validate_quaternion(gimbal_q, "gimbal_q"))
    _, _, yaw = quaternion_to_euler(validate_quaternion(vehicle_q, "vehicle_q"))
    earth = gimbal_yaw_in_earth_frame(gimbal_flags)
    heading = np.where(earth, 0.0, yaw)
    try:
        shape = np.broadcast_shapes(R_gimbal.shape[:-2], heading.shape)
    except ValueError:
        raise ValueError(
            f"vehicle_q, gimbal_q and gimbal_flags have batch shapes {np.shape(vehicle_q)[:-1]}, "
            f"{np.shape(gimbal_q)[:-1]}, {np.shape(gimbal_flags)} that do not broadcast"
        ) from None
    if len(shape) > 1:
        raise ValueError(f"batch shape {shape}: expected single inputs or one batch dimension (n,)")
    return yaw_rotation(heading) @ R_gimbal


def sensor_rotation_to_enu(
    vehicle_q: np.ndarray, gimbal_q: np.ndarray, gimbal_flags: int | np.ndarray
) -> np.ndarray:
    """Rotation sensor -> ENU, ``NED_TO_ENU @ sensor_rotation_to_ned(...)``, (3, 3) or (n, 3, 3)."""
    return NED_TO_ENU @ sensor_rotation_to_ned(vehicle_q, gimbal_q, gimbal_flags)


def gimbal_rotation_to_ned(
    vehicle_q: np.ndarray, gimbal_q: np.ndarray, gimbal_flags: int | np.ndarray, attitude: str = "flags"
) -> np.ndarray:
    """Rotation sensor -> NED of a gimbal report read as ``attitude`` says (:data:`GIMBAL_ATTITUDES`).

    ``"flags"``: :func:`sensor_rotation_to_ned` (the report's flags decide); ``"body"``: the angles are
    relative to the vehicle body, ``R(vehicle_q) R(gimbal_q)``; ``"earth"``: ``R(gimbal_q)``. Shapes as
    :func:`sensor_rotation_to_ned`; the flags are checked in every case (both yaw-frame flags: refused).
    """
    if attitude not in GIMBAL_ATTITUDES:
        raise ValueError(f"attitude={attitude!r}: must be one of {GIMBAL_ATTITUDES}")
    if attitude == "flags":
        return sensor_rotation_to_ned(vehicle_q, gimbal_q, gimbal_flags)
    gimbal_yaw_in_earth_frame(gimbal_flags)  # refuses malformed flags as the "flags" reading does
    R_gimbal = quaternion_to_rotation(validate_quaternion(gimbal_q, "gimbal_q"))
    if attitude == "earth":
        return R_gimbal
    return quaternion_to_rotation(validate_quaternion(vehicle_q, "vehicle_q")) @ R_gimbal


def fixed_mount_rotation_to_ned(vehicle_q: np.ndarray, mount_q: np.ndarray) -> np.ndarray:
    """Rotation sensor -> NED of a sensor rigidly fixed to the airframe: ``R(vehicle_q) R(mount_q)``.

    ``mount_q`` (4,) or (n, 4) is the sensor's attitude in the vehicle body frame (FRD). Unlike a
    gimbal report, the vehicle's roll and pitch enter.
    """
    return quaternion_to_rotation(validate_quaternion(vehicle_q, "vehicle_q")) @ quaternion_to_rotation(
        validate_quaternion(mount_q, "mount_q")
    )


def _vectors(name: str, v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.ndim < 1 or v.shape[-1] != 3:
        raise ValueError(f"{name} has shape {v.shape}: expected (..., 3)")
    return v
