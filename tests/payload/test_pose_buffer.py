"""Pose interpolation (bracketing, lerp, slerp, staleness) and the pose buffer (streams, mounts, refusals)."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest

from payload.maths.frames import (
    NED_TO_ENU,
    euler_to_quaternion,
    quaternion_multiply,
    quaternion_to_rotation,
    sensor_rotation_to_enu,
)
from payload.maths.pose_interp import (
    STATUS_GAP,
    STATUS_MISSING,
    STATUS_OK,
    STATUS_STALE,
    STATUS_TOO_OLD,
    bracket,
    interpolate_quaternions,
    interpolate_vectors,
    lerp,
    slerp,
)
from payload.pose_buffer import PoseBuffer

ORIGIN = (51.3506, -1.9945, 100.0)
FLAGS_44 = 44  # ROLL_LOCK | PITCH_LOCK | YAW_IN_VEHICLE_FRAME (ArduPilot)


def _axis_angle_q(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    a = np.asarray(angle, dtype=float).reshape(-1, 1)
    return np.hstack([np.cos(a / 2), np.sin(a / 2) * axis])


def _angle_between(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Rotation angle of q0^-1 q1 (sign-free), accurate for tiny angles (atan2, not arccos)."""
    conj = np.asarray(q0, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])
    d = quaternion_multiply(conj, np.asarray(q1, dtype=float))
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def _rotation_angle(R0: np.ndarray, R1: np.ndarray) -> np.ndarray:
    tr = np.einsum("...ii", np.swapaxes(R0, -1, -2) @ R1)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


# --- bracketing ----------------------------------------------------------------------------------
def test_bracket_classifies_every_case() -> None:
    ts = np.array([0.0, 0.1, 0.2, 1.0, 1.1])
    tq = np.array([-0.2, -0.05, 0.0, 0.05, 0.5, 1.0, 1.15, 1.3, 0.2])
    b = bracket(ts, tq, max_gap_s=0.25, max_extrapolation_s=0.1)
    assert b.status.tolist() == [STATUS_TOO_OLD, STATUS_OK, STATUS_OK, STATUS_OK, STATUS_GAP, STATUS_OK,
                                 STATUS_OK, STATUS_STALE, STATUS_OK]
    np.testing.assert_allclose(b.u[[1, 3, 6]], [-0.5, 0.5, 1.5])
    assert (b.i0[1], b.i1[1]) == (0, 1) and (b.i0[6], b.i1[6]) == (3, 4)
    # on a sample the interval is that sample, even when the interval before it is a gap
    assert (b.i0[5], b.i1[5], b.u[5]) == (3, 3, 0.0)
    assert (b.i0[2], b.i1[2], b.u[2]) == (0, 0, 0.0)


def test_bracket_empty_single_and_gapped_ends() -> None:
    assert (bracket(np.array([]), np.array([0.0, 1.0]), 0.25, 0.1).status == STATUS_MISSING).all()
    b = bracket(np.array([5.0]), np.array([4.95, 5.0, 5.08, 5.2]), 0.25, 0.1)
    assert b.status.tolist() == [STATUS_OK, STATUS_OK, STATUS_OK, STATUS_STALE]
    assert (b.i0[:3] == 0).all() and (b.u[:3] == 0).all()  # a single sample is held
    # the last two samples too far apart to stand for the motion: hold the newest, no extrapolation
    b = bracket(np.array([0.0, 1.0]), np.array([1.05]), 0.25, 0.1)
    assert (b.status[0], b.i0[0], b.i1[0], b.u[0]) == (STATUS_OK, 1, 1, 0.0)


@pytest.mark.parametrize(
    ("ts", "tq", "gap", "ext", "field"),
    [([0.0, 0.0], [0.0], 0.25, 0.1, "strictly increasing"), ([0.0, 1.0], [np.nan], 0.25, 0.1, "t_query"),
     ([0.0, np.inf], [0.0], 0.25, 0.1, "t_samples"), ([0.0], [0.0], 0.0, 0.1, "max_gap_s"),
     ([0.0], [0.0], 0.25, -1.0, "max_extrapolation_s")],
)
def test_bracket_refuses_bad_input(ts, tq, gap, ext, field) -> None:
    with pytest.raises(ValueError, match=field):
        bracket(np.array(ts), np.array(tq), gap, ext)


# --- lerp / slerp --------------------------------------------------------------------------------
def test_lerp_reproduces_linear_motion_inside_and_beyond() -> None:
    rng = np.random.default_rng(10)
    v = rng.normal(size=3)
    p0 = rng.normal(size=3)
    ts = np.arange(0.0, 2.0, 0.1)
    pos = p0 + ts[:, None] * v
    tq = rng.uniform(-0.1, 2.0, 200)  # last sample at 1.9: up to 0.1 s extrapolation
    out, st = interpolate_vectors(ts, pos, tq, 0.25, 0.1)
    assert (st == STATUS_OK).all()
    np.testing.assert_allclose(out, p0 + tq[:, None] * v, atol=1e-12)
    np.testing.assert_allclose(lerp(np.zeros((1, 2)), np.ones((1, 2)), np.array([0.25])), [[0.25, 0.25]])


def test_slerp_is_constant_rate_rotation_and_extrapolates_it() -> None:
    rng = np.random.default_rng(11)
    axis = rng.normal(size=3)
    q_start = euler_to_quaternion(0.3, -0.2, 1.0)
    rate = 0.8  # rad/s about a fixed (body) axis
    ts = np.arange(0.0, 3.0, 0.1)
    qs = quaternion_multiply(q_start, _axis_angle_q(axis, rate * ts))
    tq = rng.uniform(0.0, 2.99, 300)
    out, st = interpolate_quaternions(ts, qs, tq, 0.25, 0.1)
    assert (st == STATUS_OK).all()
    truth = quaternion_multiply(q_start, _axis_angle_q(axis, rate * tq))
    assert _angle_between(out, truth).max() < 1e-9
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-12)
    # u outside [0, 1] continues the rotation at the same rate
    q0, q1 = qs[[0]], qs[[1]]
    ext = slerp(q0, q1, np.array([1.7]))
    assert _angle_between(ext, quaternion_multiply(q_start, _axis_angle_q(axis, [rate * 0.17])))[0] < 1e-9


def test_slerp_takes_the_short_way_and_handles_equal_inputs() -> None:
    q0 = euler_to_quaternion(0.0, 0.0, 0.0)[None]
    q1 = euler_to_quaternion(0.0, 0.0, 0.4)[None]
    mid = slerp(q0, -q1, np.array([0.5]))  # -q1 is the same rotation: the path must be 0.2 rad, not ~2.9
    assert _angle_between(mid, euler_to_quaternion(0.0, 0.0, 0.2)[None])[0] < 1e-12
    same = slerp(q1, q1, np.array([0.3]))
    assert np.isfinite(same).all() and _angle_between(same, q1)[0] < 1e-12
    assert _angle_between(slerp(q0, q1, np.array([0.0])), q0)[0] < 1e-12
    assert _angle_between(slerp(q0, q1, np.array([1.0])), q1)[0] < 1e-12


def test_interpolators_put_nan_where_refused() -> None:
    ts = np.array([0.0, 0.1])
    out, st = interpolate_vectors(ts, np.zeros((2, 3)), np.array([0.05, 5.0]), 0.25, 0.1)
    assert st.tolist() == [STATUS_OK, STATUS_STALE] and np.isnan(out[1]).all() and np.isfinite(out[0]).all()
    q = np.tile([1.0, 0, 0, 0], (2, 1))
    out, st = interpolate_quaternions(ts, q, np.array([-1.0]), 0.25, 0.1)
    assert st.tolist() == [STATUS_TOO_OLD] and np.isnan(out).all()
    with pytest.raises(ValueError, match="values has shape"):
        interpolate_vectors(ts, np.zeros((3, 3)), np.array([0.0]), 0.25, 0.1)


# --- the buffer on an orbit ----------------------------------------------------------------------
R_ORBIT, V_ORBIT, H_ORBIT, C_ORBIT = 500.0, 25.0, 500.0, np.array([1000.0, 700.0])
OMEGA = V_ORBIT / R_ORBIT
BANK = -math.atan(V_ORBIT**2 / (9.80665 * R_ORBIT))  # counter-clockwise orbit: left bank


def orbit_pos(t: np.ndarray) -> np.ndarray:
    th = OMEGA * np.asarray(t)
    return np.column_stack([C_ORBIT[0] + R_ORBIT * np.cos(th), C_ORBIT[1] + R_ORBIT * np.sin(th),
                            np.full(th.shape, H_ORBIT)])


def orbit_q(t: np.ndarray) -> np.ndarray:
    th = OMEGA * np.asarray(t)
    heading = np.mod(math.pi - th, 2 * math.pi)  # velocity (-sin th, cos th): clockwise from North
    return euler_to_quaternion(np.full(th.shape, BANK), np.zeros(th.shape), heading)


def gimbal_q(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t)
    return euler_to_quaternion(np.zeros(t.shape), -1.0 + 0.1 * np.sin(t), 0.3 * np.cos(0.5 * t))


def fill_orbit(buf: PoseBuffer, t0: float, t1: float) -> None:
    for t in np.arange(t0, t1, 0.1):  # GLOBAL_POSITION_INT at 10 Hz
        lat, lon, alt = pymap3d.enu2geodetic(*orbit_pos([t])[0], *ORIGIN)
        assert buf.add_position_geodetic(float(t), float(lat), float(lon), float(alt)) is None
    for t in np.arange(t0 + 0.03, t1, 0.08):  # attitude at 12.5 Hz, other instants
        assert buf.add_attitude(float(t), orbit_q([t])[0]) is None
    for t in np.arange(t0 + 0.01, t1, 1 / 7):  # gimbal at 7 Hz
        assert buf.add_gimbal(float(t), gimbal_q([t])[0], FLAGS_44) is None


def test_lookup_matches_the_orbit_at_arbitrary_times() -> None:
    buf = PoseBuffer(ORIGIN)
    fill_orbit(buf, 100.0, 130.0)
    rng = np.random.default_rng(12)
    tq = rng.uniform(100.2, 129.8, 500)
    out = buf.lookup(tq)
    assert out.ok.all() and out.reasons == ("",) * 500
    assert np.abs(out.sensor_pos_enu - orbit_pos(tq)).max() < 0.01  # chord error ~2 mm at 10 Hz
    assert _angle_between(out.vehicle_q, orbit_q(tq)).max() < 1e-3
    truth_R = sensor_rotation_to_enu(orbit_q(tq), gimbal_q(tq), np.full(tq.size, FLAGS_44))
    assert _rotation_angle(out.rotation_sensor_to_enu, truth_R).max() < 1e-3
    assert (out.gimbal_flags == FLAGS_44).all()
    snap = buf.counters_snapshot()
    assert snap["lookups_ok"] == 500 and snap["lookups"] == 500 and snap["position_samples"] == 300


def test_stale_gap_missing_and_too_old_are_refused_and_counted() -> None:
    buf = PoseBuffer(ORIGIN, capacity=64)
    assert buf.lookup(1.0).reasons == ("position_missing",)
    fill_orbit(buf, 0.0, 10.0)
    newest = buf.newest_s()
    out = buf.lookup(np.array([newest["position"] + 0.05, newest["position"] + 0.5, 0.5, 9.0]))
    # ring of 64 at 10 Hz keeps the last 6.4 s of position: 0.5 s is gone
    assert out.reasons == ("", "position_stale", "position_too_old", "")
    assert out.ok.tolist() == [True, False, False, True]
    assert np.isnan(out.sensor_pos_enu[1]).all() and np.isnan(out.rotation_sensor_to_enu[2]).all()
    assert buf.counters["lookups_refused_position_stale"] == 1
    assert buf.counters["lookups_refused_position_too_old"] == 1
    # a gap in the position stream: samples lost for 0.6 s
    gapped = PoseBuffer(ORIGIN, mount="earth")
    for t in [0.0, 0.1, 0.2, 0.8, 0.9]:
        gapped.add_position_enu(t, orbit_pos([t])[0])
    out = gapped.lookup(np.array([0.15, 0.5, 0.85]))
    assert out.reasons == ("", "position_gap", "")
    # attitude and gimbal are looked at only when the mount needs them
    no_gimbal = PoseBuffer(ORIGIN)
    for t in np.arange(0.0, 1.0, 0.1):
        no_gimbal.add_position_enu(t, orbit_pos([t])[0])
        no_gimbal.add_attitude(t, orbit_q([t])[0])
    assert no_gimbal.lookup(0.5).reasons == ("gimbal_missing",)
    assert no_gimbal.counters["lookups_refused_gimbal_missing"] == 1


def test_ring_keeps_the_newest_samples_in_order() -> None:
    buf = PoseBuffer(ORIGIN, mount="earth", capacity=8)
    ts = np.arange(0.0, 5.0, 0.1)  # 50 samples through a ring of 8: many wraps
    for t in ts:
        buf.add_position_enu(float(t), np.array([t, 2 * t, 3.0]))
    assert buf.sample_counts()["position"] == 8
    assert buf.oldest_s()["position"] == pytest.approx(4.2)
    assert buf.newest_s()["position"] == pytest.approx(4.9)
    tq = np.array([4.25, 4.55, 4.9, 4.95])
    out = buf.lookup(tq)
    assert out.ok.all()
    np.testing.assert_allclose(out.vehicle_pos_enu, np.column_stack([tq, 2 * tq, np.full(4, 3.0)]), atol=1e-9)
    assert buf.lookup(4.1).reasons == ("position_too_old",)


def test_bad_samples_are_refused_with_a_reason_and_counted() -> None:
    buf = PoseBuffer(ORIGIN)
    assert buf.add_position_geodetic(1.0, math.nan, 0.0, 0.0) == "not_finite"
    assert buf.add_position_geodetic(1.0, 95.0, 0.0, 0.0) == "out_of_range"
    assert buf.add_position_geodetic(1.0, 0.0, 0.0, 10.0) == "no_fix"
    assert buf.add_position_geodetic(1.0, -33.9, 151.2, 10.0) == "far_from_origin"  # Sydney
    assert buf.add_position_geodetic(math.inf, *ORIGIN) == "bad_time"
    assert buf.add_position_geodetic(1.0, *ORIGIN) is None
    assert buf.add_position_geodetic(1.0, *ORIGIN) == "duplicate_time"
    assert buf.add_position_geodetic(0.5, *ORIGIN) == "time_backwards"
    assert buf.add_attitude(1.0, [1.0, 0.2, 0.0, 0.0]) == "not_unit"
    assert buf.add_attitude(1.0, [math.nan, 0.0, 0.0, 0.0]) == "not_finite"
    assert buf.add_attitude(1.0, [1.0, 0.0, 0.0, 0.001]) is None  # float32-level error normalised
    assert buf.add_gimbal(1.0, [1.0, 0.0, 0.0, 0.0], 32 | 64) == "bad_flags"
    assert buf.add_gimbal(1.0, [1.0, 0.0, 0.0, 0.0], 1 << 20) == "bad_flags"
    assert buf.add_gimbal(1.0, [2.0, 0.0, 0.0, 0.0], 44) == "not_unit"
    c = buf.counters
    assert c["position_refused_not_finite"] == 1 and c["position_refused_no_fix"] == 1
    assert c["position_refused_far_from_origin"] == 1 and c["position_refused_out_of_range"] == 1
    assert c["position_refused_duplicate_time"] == 1 and c["position_refused_time_backwards"] == 1
    assert c["attitude_refused_not_unit"] == 1 and c["gimbal_refused_bad_flags"] == 2
    assert c["position_samples"] == 1 and c["attitude_samples"] == 1 and c["gimbal_samples"] == 0
    with pytest.raises(ValueError, match="pos_enu has shape"):
        buf.add_position_enu(2.0, np.zeros(2))
    with pytest.raises(ValueError, match="t_s holds a non-finite"):
        buf.lookup(np.array([1.0, math.nan]))


def test_gimbal_frame_change_is_not_blended() -> None:
    buf = PoseBuffer(ORIGIN)
    for t in np.arange(0.0, 1.0, 0.1):
        buf.add_position_enu(t, np.zeros(3))
        buf.add_attitude(t, euler_to_quaternion(0.0, 0.0, math.pi / 2))  # heading East
    qa = euler_to_quaternion(0.0, -0.5, 0.0)
    qb = euler_to_quaternion(0.0, -0.5, 1.0)
    buf.add_gimbal(0.4, qa, 44)  # yaw relative to the vehicle
    buf.add_gimbal(0.5, qb, 44 & ~32 | 64)  # yaw relative to North
    out = buf.lookup(np.array([0.42, 0.48]))
    assert out.gimbal_flags.tolist() == [44, 44 & ~32 | 64]
    assert _angle_between(out.gimbal_q, np.stack([qa, qb])).max() < 1e-12
    np.testing.assert_allclose(out.rotation_sensor_to_enu[0], sensor_rotation_to_enu(
        euler_to_quaternion(0.0, 0.0, math.pi / 2), qa, 44), atol=1e-12)


def test_fixed_and_earth_mounts_and_the_lever_arm() -> None:
    q_east = euler_to_quaternion(0.0, 0.0, math.pi / 2)
    look_down = euler_to_quaternion(0.0, -math.pi / 2, 0.0)
    fixed = PoseBuffer(ORIGIN, mount="fixed", mount_q=look_down, lever_arm_frd_m=(1.0, 0.0, 0.5))
    earth = PoseBuffer(ORIGIN, mount="earth")
    for t in (0.0, 0.1):
        for b in (fixed, earth):
            b.add_position_enu(t, np.array([10.0, 20.0, 30.0]))
        fixed.add_attitude(t, q_east)
    out = fixed.lookup(0.05)
    assert out.ok.all()
    np.testing.assert_allclose(out.rotation_sensor_to_enu[0][:, 0], [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(out.sensor_pos_enu[0], [11.0, 20.0, 29.5], atol=1e-12)  # 1 m ahead = East
    out = earth.lookup(0.05)
    assert out.ok.all() and np.array_equal(out.rotation_sensor_to_enu[0], NED_TO_ENU)
    assert np.isnan(out.gimbal_q).all() and out.gimbal_flags.tolist() == [-1]
    np.testing.assert_allclose(quaternion_to_rotation(out.vehicle_q[0]), np.eye(3))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"origin_geodetic": (91.0, 0.0, 0.0)}, "lat_deg"), ({"mount": "turret"}, "mount"),
     ({"mount": "fixed"}, "mount_q"), ({"mount": "fixed", "mount_q": [1.0, 1.0, 0.0, 0.0]}, "mount_q"),
     ({"lever_arm_frd_m": (0.0, 0.0)}, "lever_arm_frd_m"), ({"capacity": 1}, "capacity"),
     ({"max_gap_s": 0.0}, "max_gap_s"), ({"max_extrapolation_s": math.nan}, "max_extrapolation_s")],
)
def test_constructor_refuses_bad_configuration(kwargs, field) -> None:
    args = {"origin_geodetic": ORIGIN} | kwargs
    with pytest.raises(ValueError, match=field):
        PoseBuffer(**args)


def test_clear_forgets_every_stream() -> None:
    buf = PoseBuffer(ORIGIN)
    fill_orbit(buf, 0.0, 1.0)
    buf.clear()
    assert buf.sample_counts() == {"position": 0, "attitude": 0, "gimbal": 0}
    assert buf.lookup(0.5).reasons == ("position_missing",)
    assert buf.add_position_enu(0.2, np.zeros(3)) is None  # earlier times accepted after a clear
