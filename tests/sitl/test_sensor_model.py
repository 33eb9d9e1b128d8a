"""Sensor model: geometry (COMMON convention), noise, detection probability, field of view, clutter,
and the paper's measurement series."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payload.maths.frames import euler_to_quaternion, quaternion_to_rotation
from sitl.paper_series import paper_measurements
from sitl.sensor_model import (
    NED_TO_ENU,
    NO_NOISE,
    PAPER_NOISE,
    SensorModel,
    SensorNoise,
    enu_to_sensor_spherical,
    ground_position,
    look_at_rotation,
    rotation_body_to_ned,
    scan,
    sensor_spherical_to_enu,
    sensor_to_enu_rotation,
)

UAV = np.array([1500.0, 700.0, 500.0])


def _random_rotation(rng) -> np.ndarray:
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_earth_stabilised_geometry_is_exact():
    # target 300 m east, 400 m north, 500 m below the UAV
    tgt = UAV + np.array([300.0, 400.0, -500.0])
    r, az, el = enu_to_sensor_spherical(tgt[None, :], UAV)
    assert r[0] == pytest.approx(math.sqrt(300**2 + 400**2 + 500**2), rel=1e-12)
    assert az[0] == pytest.approx(math.atan2(300.0, 400.0), rel=1e-12)  # clockwise from North
    assert el[0] == pytest.approx(-math.pi / 4, rel=1e-12)  # below the horizon: negative
    # due west is azimuth -90 deg, due south +-180 deg
    _, az2, _ = enu_to_sensor_spherical(np.array([UAV + [-100.0, 0, -10], UAV + [0, -100.0, -10]]), UAV)
    assert az2[0] == pytest.approx(-math.pi / 2) and abs(az2[1]) == pytest.approx(math.pi)


def test_common_convention_line_of_sight_and_mended_eq5():
    rng = np.random.default_rng(1)
    tgt = np.column_stack([rng.uniform(0, 2000, 200), rng.uniform(0, 1400, 200), np.zeros(200)])
    r, az, el = enu_to_sensor_spherical(tgt, UAV)
    u = np.column_stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)])
    assert np.allclose(UAV + r[:, None] * u, tgt, atol=1e-9)
    assert np.allclose(ground_position(r, az, el, UAV), tgt[:, :2], atol=1e-9)
    assert np.all(el < 0)


def test_gimbal_rotation_round_trip_and_boresight():
    rng = np.random.default_rng(2)
    tgt = rng.uniform(-1000, 1000, (50, 3))
    for _ in range(5):
        C = _random_rotation(rng)
        r, az, el = enu_to_sensor_spherical(tgt, UAV, C)
        assert np.allclose(sensor_spherical_to_enu(r, az, el, UAV, C), tgt, atol=1e-8)
    # looking at a target puts it on the boresight; a target to its right has positive azimuth
    aim = np.array([1700.0, 900.0, 0.0])
    C = look_at_rotation(UAV, aim)
    r, az, el = enu_to_sensor_spherical(aim[None, :], UAV, C)
    assert abs(az[0]) < 1e-12 and abs(el[0]) < 1e-12
    boresight = C @ np.array([1.0, 0.0, 0.0])
    right = C @ np.array([0.0, 1.0, 0.0])
    assert abs(right[2]) < 1e-12  # no roll: the sensor's y axis stays horizontal
    _, az_r, el_r = enu_to_sensor_spherical((UAV + 100 * boresight + 10 * right)[None, :], UAV, C)
    assert az_r[0] > 0 and abs(el_r[0]) < 1e-12


def test_sensor_attitude_rotations():
    assert np.allclose(sensor_to_enu_rotation(0.0, 0.0, 0.0), NED_TO_ENU)
    # boresight to the East (yaw 90 deg): a target to the South is on the right, azimuth +90 deg
    C = sensor_to_enu_rotation(0.0, 0.0, math.pi / 2)
    _, az, _ = enu_to_sensor_spherical(np.array([[0.0, -100.0, 0.0], [100.0, 0.0, 0.0]]), np.zeros(3), C)
    assert az[0] == pytest.approx(math.pi / 2) and az[1] == pytest.approx(0.0)
    # the ZYX matrix agrees with payload's quaternion maths
    for roll, pitch, yaw in [(0.1, -0.4, 2.0), (-0.7, 0.2, -1.0), (0.0, -math.pi / 2 + 0.01, 0.5)]:
        R = np.asarray(quaternion_to_rotation(euler_to_quaternion(roll, pitch, yaw))).reshape(3, 3)
        assert np.allclose(rotation_body_to_ned(roll, pitch, yaw), R, atol=1e-12)


def test_noise_statistics_match_the_sigmas():
    rng = np.random.default_rng(3)
    n = 20000
    tgt = np.column_stack([rng.uniform(500, 1500, n), rng.uniform(200, 1200, n)])
    model = SensorModel(noise=PAPER_NOISE[1])
    det = scan(10.0, np.arange(n).astype(str), tgt, UAV, model, np.random.default_rng(4))
    assert len(det) == n and not det.is_clutter.any()
    r, az, el = enu_to_sensor_spherical(det.truth_enu, UAV)
    d_az = np.angle(np.exp(1j * (det.azimuth_rad - az)))
    err = np.column_stack([det.range_m - r, d_az, det.elevation_rad - el])
    sig = PAPER_NOISE[1].as_array()
    assert np.allclose(err.std(axis=0) / sig, 1.0, atol=0.03)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * sig / math.sqrt(n))
    assert abs(np.corrcoef(err.T)[0, 1]) < 0.03
    assert det.noise == PAPER_NOISE[1] and det.t_s == 10.0
    # the truth carried with each detection is the vehicle it came from
    ids = det.vehicle_ids.astype(int)
    assert np.allclose(det.truth_enu[:, :2], tgt[ids])


def test_detection_probability_and_determinism():
    n = 20000
    tgt = np.column_stack([np.linspace(600, 1400, n), np.full(n, 700.0)])
    model = SensorModel(noise=NO_NOISE, detection_probability=0.7)
    det = scan(0.0, np.arange(n), tgt, UAV, model, np.random.default_rng(5))
    assert len(det) / n == pytest.approx(0.7, abs=0.015)
    again = scan(0.0, np.arange(n), tgt, UAV, model, np.random.default_rng(5))
    assert np.array_equal(det.range_m, again.range_m)
    other = scan(0.0, np.arange(n), tgt, UAV, model, np.random.default_rng(6))
    assert len(other) != len(det) or not np.array_equal(other.range_m, det.range_m)
    # noise off: the detections are the exact geometry
    r, az, el = enu_to_sensor_spherical(det.truth_enu, UAV)
    assert np.allclose(det.range_m, r) and np.allclose(det.azimuth_rad, az)
    assert np.allclose(det.elevation_rad, el)


def test_field_of_view_and_range_limits():
    tgt = np.array([[1500.0, 1000.0], [1500.0, 400.0], [1800.0, 700.0], [1500.0, 700.0 + 5000.0]])
    # a sensor looking North with a +-30 deg azimuth window, down to -80 deg, to 2 km
    model = SensorModel(noise=NO_NOISE, max_range_m=2000.0, azimuth_limits_rad=(-math.pi / 6, math.pi / 6),
                        elevation_limits_rad=(-math.radians(80), 0.0))
    det = scan(0.0, ["n", "s", "e", "far"], tgt, UAV, model, np.random.default_rng(7))
    assert list(det.vehicle_ids) == ["n"]
    assert det.range_m.max() <= 2000.0


def test_clutter_is_uniform_on_the_ground_in_view():
    density = 2.0  # per km^2
    model = SensorModel(noise=NO_NOISE, max_range_m=1500.0, clutter_density_per_km2=density)
    rng = np.random.default_rng(8)
    counts, pts = [], []
    for k in range(200):
        det = scan(float(k), [], np.zeros((0, 2)), UAV, model, rng)
        assert det.is_clutter.all() and all(v == "" for v in det.vehicle_ids)
        assert np.isnan(det.truth_enu).all()
        counts.append(len(det))
        pts.append(sensor_spherical_to_enu(det.range_m, det.azimuth_rad, det.elevation_rad, UAV))
    rho = math.sqrt(1500.0**2 - 500.0**2)
    expected = density * math.pi * rho**2 / 1e6
    assert np.mean(counts) == pytest.approx(expected, rel=0.05)
    p = np.vstack(pts)
    assert np.allclose(p[:, 2], 0.0, atol=1e-6)  # on the ground
    d = np.hypot(p[:, 0] - UAV[0], p[:, 1] - UAV[1])
    # uniform over the disc: the share inside half the radius is a quarter
    assert np.mean(d < rho / 2) == pytest.approx(0.25, abs=0.03)
    # clutter mixes with detections of vehicles
    det = scan(0.0, ["v"], np.array([[1400.0, 800.0]]), UAV, model, np.random.default_rng(9))
    assert (~det.is_clutter).sum() == 1 and det.vehicle_ids[~det.is_clutter][0] == "v"


@pytest.mark.parametrize("kw,field", [({"detection_probability": 1.5}, "detection_probability"),
                                      ({"min_range_m": 10.0, "max_range_m": 5.0}, "max_range_m"),
                                      ({"clutter_density_per_km2": -1.0}, "clutter_density_per_km2"),
                                      ({"clutter_density_per_km2": 1.0, "max_range_m": math.inf},
                                       "max_range_m"),
                                      ({"azimuth_limits_rad": (1.0, -1.0)}, "azimuth_limits_rad")])
def test_sensor_model_refuses_bad_settings(kw, field):
    with pytest.raises(ValueError, match=field):
        SensorModel(**kw)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="sigma_range_m"):
        SensorNoise(-1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="sensor_to_enu"):
        enu_to_sensor_spherical(np.zeros((1, 3)), UAV, np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="vehicle_ids"):
        scan(0.0, ["a"], np.zeros((2, 2)), UAV, SensorModel(), np.random.default_rng(0))
    with pytest.raises(ValueError, match="target_enu"):
        look_at_rotation(UAV, UAV - [0.0, 0.0, 500.0])


# ---------------------------------------------------------------- the paper's series


def test_paper_series_noise_free_inverts_to_the_truth():
    truth, series = paper_measurements(seed=3, noise=False)
    assert [s.uav for s in series] == ["uav1", "uav2"]
    assert np.allclose(series[0].uav_pos_enu[:, 2], 500.0) and np.allclose(series[1].uav_pos_enu[:, 2], 800.0)
    for s in series:
        assert np.array_equal(s.t_s, truth.t_s) and np.allclose(np.diff(s.t_s), 0.5)
        assert s.stacked().shape == (len(truth), 3)
        assert np.allclose(ground_position(s.range_m, s.azimuth_rad, s.elevation_rad, s.uav_pos_enu),
                           truth.pos, atol=1e-8)


def test_paper_series_noise_and_seeding():
    truth, clean = paper_measurements(seed=4, noise=False)
    _, noisy = paper_measurements(seed=4)
    _, again = paper_measurements(seed=4)
    _, other = paper_measurements(seed=5)
    for k, (c, s) in enumerate(zip(clean, noisy, strict=True)):
        sig = PAPER_NOISE[k].as_array()
        err = s.stacked() - c.stacked()
        err[:, 1] = np.angle(np.exp(1j * err[:, 1]))  # azimuth wraps at +-pi
        assert np.allclose(err.std(axis=0) / sig, 1.0, atol=0.15)  # 601 samples
        assert s.noise == PAPER_NOISE[k]
    assert np.array_equal(noisy[0].range_m, again[0].range_m)
    assert not np.allclose(noisy[0].range_m - clean[0].range_m, noisy[1].range_m - clean[1].range_m)
    assert not np.allclose(other[0].range_m[:10], noisy[0].range_m[:10])
