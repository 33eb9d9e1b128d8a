"""Tests of the spherical -> ground-plane conversion (paper eq. 5-6, ERRATA point 6)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from payload.maths.frames import (
    NED_TO_ENU,
    euler_to_quaternion,
    quaternion_to_rotation,
    sensor_rotation_to_enu,
)
from payload.maths.measurement import (
    enu_to_spherical,
    spherical_to_enu,
    spherical_to_ground,
    spherical_to_sensor,
)

N_MC = 20_000
UAV1 = (10.0, 5e-3, 5e-3)  # sigma_r (m), sigma_az, sigma_el (rad): ERRATA point 12
UAV2 = (10.0, 7e-3, 3e-3)
ALTITUDES = (500.0, 800.0)
OFFSETS = (100.0, 300.0, 800.0, 1500.0)  # horizontal distance sensor -> target: steep to shallow
METHODS = ("debiased", "linearised")

# Two-sided 99.9% interval of the mean of N_MC chi2(2) NEES values; the bias check's threshold.
NEES_LO, NEES_HI = chi2.ppf(0.0005, 2 * N_MC) / N_MC, chi2.ppf(0.9995, 2 * N_MC) / N_MC
BIAS_T2 = chi2.ppf(0.999, 2)
# Sample covariance of whitened errors vs I: 5 standard errors of a Wishart(N, I) / N entry.
WHITE_DIAG_TOL, WHITE_OFF_TOL = 5.0 * np.sqrt(2.0 / N_MC), 5.0 * np.sqrt(1.0 / N_MC)


def _random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return quaternion_to_rotation(q / np.linalg.norm(q, axis=1, keepdims=True))


def _monte_carlo(offset_enu, sigmas, rotation, method, seed):
    """Convert N_MC noisy detections of one target; return errors (N, 2) and covariances (N, 2, 2)."""
    rng = np.random.default_rng(seed)
    r, a, e = enu_to_spherical(offset_enu[None, :], rotation)
    sr, sa, se = sigmas
    xy, cov = spherical_to_ground(
        r + rng.normal(0.0, sr, N_MC),
        a + rng.normal(0.0, sa, N_MC),
        e + rng.normal(0.0, se, N_MC),
        sr,
        sa,
        se,
        rotation_sensor_to_enu=rotation,
        method=method,
    )
    return xy - offset_enu[:2], cov


def _consistency(err, cov):
    L = np.linalg.cholesky(cov)
    white = np.linalg.solve(L, err[:, :, None])[:, :, 0]
    nees = np.sum(white**2, axis=1)
    mean = err.mean(axis=0)
    t2 = N_MC * mean @ np.linalg.solve(np.cov(err.T), mean)  # Hotelling: is the mean error zero?
    return nees.mean(), t2, np.cov(white.T)


def test_eq_5_convention_earth_stabilised() -> None:
    # North at azimuth 0, East at +90 deg (clockwise), a ground target seen 30 deg below the horizon.
    r, el = 1000.0, np.radians(-30.0)
    xy, _ = spherical_to_ground(np.array([r, r]), np.radians([0.0, 90.0]), np.array([el, el]), 0.0, 0.0, 0.0)
    np.testing.assert_allclose(xy, [[0.0, r * np.cos(el)], [r * np.cos(el), 0.0]], atol=1e-9)
    enu = spherical_to_enu(np.array([r]), np.array([0.3]), np.array([el]))
    np.testing.assert_allclose(
        enu[0], r * np.array([np.cos(el) * np.sin(0.3), np.cos(el) * np.cos(0.3), np.sin(el)])
    )
    # Sensor frame FRD: a target ahead, to the right and below has positive azimuth, negative elevation.
    p = spherical_to_sensor(np.array([10.0]), np.array([0.2]), np.array([-0.1]))[0]
    assert p[0] > 0 and p[1] > 0 and p[2] > 0


@pytest.mark.parametrize("rotated", [False, True])
def test_round_trip_is_exact(rotated: bool) -> None:
    rng = np.random.default_rng(1)
    n = 2000
    offset = rng.normal(0.0, 800.0, size=(n, 3))
    rotation = _random_rotations(rng, n) if rotated else None
    r, a, e = enu_to_spherical(offset, rotation)
    assert (r > 0).all() and (np.abs(a) <= np.pi).all() and (np.abs(e) <= np.pi / 2).all()
    np.testing.assert_allclose(spherical_to_enu(r, a, e, rotation), offset, rtol=1e-12, atol=1e-9)
    for method in METHODS:
        xy, cov = spherical_to_ground(r, a, e, 0.0, 0.0, 0.0, rotation_sensor_to_enu=rotation, method=method)
        np.testing.assert_allclose(xy, offset[:, :2], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(cov, 0.0, atol=1e-7)


def test_linearised_covariance_is_first_order_propagation() -> None:
    rng = np.random.default_rng(2)
    n = 50
    r, a, e = rng.uniform(300, 2000, n), rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.4, 0.5, n)
    sig = np.array([rng.uniform(1, 20, n), rng.uniform(1e-3, 1e-2, n), rng.uniform(1e-3, 1e-2, n)])
    rotation = _random_rotations(rng, n)
    _, cov = spherical_to_ground(r, a, e, *sig, rotation_sensor_to_enu=rotation, method="linearised")
    # Central finite differences of the noise-free map, independently of the module's Jacobian.
    x = np.stack([r, a, e])
    J = np.empty((n, 2, 3))
    for k, h in enumerate((1e-3, 1e-7, 1e-7)):
        up, dn = x.copy(), x.copy()
        up[k] += h
        dn[k] -= h
        J[:, :, k] = (spherical_to_enu(*up, rotation)[:, :2] - spherical_to_enu(*dn, rotation)[:, :2]) / (
            2 * h
        )
    expected = J @ (sig.T[:, :, None] ** 2 * np.eye(3)) @ np.swapaxes(J, -1, -2)
    np.testing.assert_allclose(cov, expected, rtol=1e-5, atol=1e-6)


def test_debiased_matches_two_dimensional_published_form() -> None:
    # At elevation 0 with no elevation noise the conversion is the 2D unbiased conversion whose
    # measurement-conditioned covariance (Duan, Han, Li 2004; Bar-Shalom, Willett, Tian 2011) is
    #   R11 = (l^-2 - 2) r^2 cos^2 t + (r^2 + sr^2)(1 + l' cos 2t) / 2, l = exp(-st^2/2), l' = l^4
    #   R22 = (l^-2 - 2) r^2 sin^2 t + (r^2 + sr^2)(1 - l' cos 2t) / 2
    #   R12 = (l^-2 - 2) r^2 sin t cos t + (r^2 + sr^2) l' sin 2t / 2     for x = r cos t, y = r sin t.
    r, t, sr, st = np.array([900.0, 1500.0]), np.array([0.4, -2.0]), 10.0, 0.15
    xy, cov = spherical_to_ground(r, t, np.zeros(2), sr, st, 0.0)
    lam = np.exp(-(st**2) / 2)
    lam4, rho, k = lam**4, r**2 + sr**2, lam**-2 - 2.0
    R11 = k * r**2 * np.cos(t) ** 2 + 0.5 * rho * (1 + lam4 * np.cos(2 * t))
    R22 = k * r**2 * np.sin(t) ** 2 + 0.5 * rho * (1 - lam4 * np.cos(2 * t))
    R12 = k * r**2 * np.sin(t) * np.cos(t) + 0.5 * rho * lam4 * np.sin(2 * t)
    # Earth-stabilised sensor: sensor x = North = ENU y, sensor y = East = ENU x.
    np.testing.assert_allclose(xy, np.stack([r * np.sin(t), r * np.cos(t)], -1) / lam, rtol=1e-13)
    np.testing.assert_allclose(cov[:, 0, 0], R22, rtol=1e-10)
    np.testing.assert_allclose(cov[:, 1, 1], R11, rtol=1e-10)
    np.testing.assert_allclose(cov[:, 0, 1], R12, rtol=1e-9)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("sigmas", [UAV1, UAV2], ids=["uav1", "uav2"])
@pytest.mark.parametrize("altitude", ALTITUDES)
def test_monte_carlo_consistency_at_paper_noise(method: str, sigmas, altitude: float) -> None:
    for k, horizontal in enumerate(OFFSETS):
        bearing = 0.7 + 1.9 * k  # spread around the compass
        offset = np.array([horizontal * np.sin(bearing), horizontal * np.cos(bearing), -altitude])
        seed = int(altitude) * 100 + k + (0 if sigmas is UAV1 else 50) + (0 if method == "debiased" else 7)
        err, cov = _monte_carlo(offset, sigmas, None, method, seed)
        nees, t2, white_cov = _consistency(err, cov)
        where = f"{method} alt {altitude} horizontal {horizontal}"
        assert NEES_LO < nees < NEES_HI, f"{where}: mean NEES {nees:.4f}"
        assert t2 < BIAS_T2, f"{where}: mean error {err.mean(axis=0)} is significant (T2 {t2:.1f})"
        np.testing.assert_allclose(np.diag(white_cov), 1.0, atol=WHITE_DIAG_TOL, err_msg=where)
        assert abs(white_cov[0, 1]) < WHITE_OFF_TOL, where


def test_debiased_removes_the_bias_of_large_angle_noise() -> None:
    # At 0.2 rad of angle noise the linearised conversion is biased towards the sensor by
    # r (1 - exp(-s^2/2)) ~ 2% of the range, tens of metres; the debiased one is not.
    sigmas = (10.0, 0.2, 0.2)
    for k, horizontal in enumerate((300.0, 800.0, 1500.0)):
        offset = np.array([horizontal * np.sin(2.0 * k), horizontal * np.cos(2.0 * k), -500.0])
        err_d, cov_d = _monte_carlo(offset, sigmas, None, "debiased", 10 + k)
        err_l, cov_l = _monte_carlo(offset, sigmas, None, "linearised", 10 + k)
        nees_d, t2_d, _ = _consistency(err_d, cov_d)
        nees_l, t2_l, _ = _consistency(err_l, cov_l)
        assert t2_d < BIAS_T2, f"horizontal {horizontal}: debiased mean error {err_d.mean(axis=0)}"
        assert t2_l > 10 * BIAS_T2, f"horizontal {horizontal}: the linearised bias went undetected"
        assert abs(nees_d - 2.0) < abs(nees_l - 2.0)


@pytest.mark.parametrize("method", METHODS)
def test_monte_carlo_consistency_gimbal_mounted(method: str) -> None:
    # A UAV heading 70 deg, banking slightly, its gimbal 35 deg down and 25 deg right of the nose
    # (ArduPilot's flags 44): the noise is now about the gimbal's axes, not North / the horizon.
    vq = euler_to_quaternion(0.05, -0.03, np.radians(70.0))
    gq = euler_to_quaternion(0.0, np.radians(-35.0), np.radians(25.0))
    rotation = sensor_rotation_to_enu(vq, gq, 44)
    for k, (horizontal, bearing) in enumerate([(300.0, 0.2), (800.0, 1.6), (1500.0, 1.9)]):
        offset = np.array([horizontal * np.sin(bearing), horizontal * np.cos(bearing), -500.0])
        err, cov = _monte_carlo(offset, UAV1, rotation, method, 20 + k)
        nees, t2, white_cov = _consistency(err, cov)
        assert NEES_LO < nees < NEES_HI, f"horizontal {horizontal}: mean NEES {nees:.4f}"
        assert t2 < BIAS_T2
        np.testing.assert_allclose(np.diag(white_cov), 1.0, atol=WHITE_DIAG_TOL)
    # Large noise about the gimbal axes: debiasing still removes the bias.
    if method == "debiased":
        err, cov = _monte_carlo(np.array([400.0, 600.0, -500.0]), (10.0, 0.2, 0.2), rotation, method, 30)
        assert _consistency(err, cov)[1] < BIAS_T2


def test_gimbal_rotation_differs_from_earth_stabilised() -> None:
    # The same (r, az, el) means a different ground point once the sensor is rotated.
    r, a, e = np.array([1000.0]), np.array([0.1]), np.array([-0.2])
    rotation = sensor_rotation_to_enu(euler_to_quaternion(0, 0, 1.0), euler_to_quaternion(0, -0.6, 0.3), 44)
    xy_g, _ = spherical_to_ground(r, a, e, 1.0, 1e-3, 1e-3, rotation_sensor_to_enu=rotation)
    xy_e, _ = spherical_to_ground(r, a, e, 1.0, 1e-3, 1e-3, rotation_sensor_to_enu=NED_TO_ENU)
    xy_d, _ = spherical_to_ground(r, a, e, 1.0, 1e-3, 1e-3)
    np.testing.assert_array_equal(xy_e, xy_d)
    assert np.linalg.norm(xy_g - xy_e) > 100.0
    np.testing.assert_allclose(xy_g[0], spherical_to_enu(r, a, e, rotation)[0, :2] / np.exp(-1e-6), rtol=1e-6)


def test_per_detection_rotations_match_a_loop() -> None:
    rng = np.random.default_rng(3)
    n = 20
    rotation = _random_rotations(rng, n)
    r, a, e = rng.uniform(100, 2000, n), rng.uniform(-3, 3, n), rng.uniform(-1.5, 1.5, n)
    for method in METHODS:
        xy, cov = spherical_to_ground(
            r, a, e, 5.0, 0.01, 0.02, rotation_sensor_to_enu=rotation, method=method
        )
        for i in range(n):
            xi, ci = spherical_to_ground(
                r[i : i + 1], a[i : i + 1], e[i : i + 1], 5.0, 0.01, 0.02, rotation[i], method
            )
            np.testing.assert_allclose(xy[i], xi[0], rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(cov[i], ci[0], rtol=1e-10, atol=1e-9)
        assert np.all(np.linalg.eigvalsh(cov) > 0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"range_m": np.array([0.0])}, r"range_m\[0\]=0.0: a range must be > 0"),
        ({"range_m": np.array([np.nan])}, r"range_m\[0\]=nan: not finite"),
        ({"azimuth_rad": np.array([0.1, 0.2])}, "expected the same"),
        ({"elevation_rad": 0.1}, r"elevation_rad has shape \(\): expected \(n,\)"),
        ({"sigma_range_m": -1.0}, r"sigma_range_m\[0\]=-1.0: a standard deviation must be finite and >= 0"),
        ({"sigma_azimuth_rad": np.array([1e-3, 1e-3])}, r"sigma_azimuth_rad has shape \(2,\)"),
        ({"rotation_sensor_to_enu": 2 * np.eye(3)}, "not orthonormal"),
        ({"rotation_sensor_to_enu": np.eye(2)}, "rotation_sensor_to_enu has shape"),
        ({"method": "ukf"}, "method='ukf'"),
    ],
)
def test_bad_input_is_refused(kwargs, message: str) -> None:
    args = {
        "range_m": np.array([1000.0]),
        "azimuth_rad": np.array([0.1]),
        "elevation_rad": np.array([-0.5]),
        "sigma_range_m": 10.0,
        "sigma_azimuth_rad": 5e-3,
        "sigma_elevation_rad": 5e-3,
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        spherical_to_ground(**args)
    with pytest.raises(ValueError, match="offset_enu has shape"):
        enu_to_spherical(np.zeros(3))
