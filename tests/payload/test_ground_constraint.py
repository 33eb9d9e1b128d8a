"""The ground as a measurement (payload.maths.ground_constraint): limits, consistency, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from payload.maths.ground_constraint import constrain_to_ground, spherical_to_ground_constrained
from payload.maths.measurement import enu_to_spherical, spherical_to_ground, spherical_to_local

# The paper's sensors (ERRATA point 12): (sigma_r, sigma_az, sigma_el) and altitude.
PAPER_UAVS = [((10.0, 5e-3, 5e-3), 500.0), ((10.0, 7e-3, 3e-3), 800.0)]


def _geometry(n: int, altitude: float, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) target-minus-sensor ENU offsets to ground targets 200-1200 m away in any direction."""
    d = rng.uniform(200.0, 1200.0, n)
    b = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([d * np.sin(b), d * np.cos(b), np.full(n, -altitude)])


def _noisy(truth: np.ndarray, sigmas, rng: np.random.Generator):
    r, a, e = enu_to_spherical(truth)
    sr, sa, se = sigmas
    n = len(r)
    return r + sr * rng.standard_normal(n), a + sa * rng.standard_normal(n), e + se * rng.standard_normal(n)


def test_an_unknown_height_gives_eq_5_back() -> None:
    rng = np.random.default_rng(1)
    truth = _geometry(50, 500.0, rng)
    r, a, e = _noisy(truth, PAPER_UAVS[0][0], rng)
    xy, P = spherical_to_ground_constrained(r, a, e, 10.0, 5e-3, 5e-3, 500.0, sigma_height_m=1e7)
    xy0, P0 = spherical_to_ground(r, a, e, 10.0, 5e-3, 5e-3)
    np.testing.assert_allclose(xy, xy0, atol=1e-6)
    np.testing.assert_allclose(P, P0, atol=1e-6)


def test_an_uninformative_range_gives_the_line_of_sight_through_the_ground() -> None:
    rng = np.random.default_rng(2)
    truth = _geometry(20, 650.0, rng)
    r, a, e = enu_to_spherical(truth)
    r = r * rng.uniform(0.5, 1.5, len(r))  # a wrong range, declared useless below
    xy, _ = spherical_to_ground_constrained(r, a, e, 1e6, 1e-9, 1e-9, 650.0, sigma_height_m=0.0,
                                            method="linearised")
    np.testing.assert_allclose(xy, truth[:, :2], atol=1e-3)


@pytest.mark.parametrize(("sigmas", "altitude"), PAPER_UAVS)
def test_monte_carlo_consistency_and_gain_at_the_paper_noise(sigmas, altitude: float) -> None:
    rng = np.random.default_rng(3)
    n = 20000
    sigma_h = 1.0
    truth = _geometry(n, altitude, rng)
    truth[:, 2] += sigma_h * rng.standard_normal(n)  # the ground is not where the UAV thinks, by sigma_h
    r, a, e = _noisy(truth, sigmas, rng)
    xy, P = spherical_to_ground_constrained(r, a, e, *sigmas, altitude, sigma_height_m=sigma_h)
    err = xy - truth[:, :2]
    nees = np.einsum("ni,nij,nj->n", err, np.linalg.inv(P), err)
    assert 1.9 < nees.mean() < 2.1  # chi-square with 2 degrees of freedom: mean 2, std 2/sqrt(n) * sqrt(2)
    _, P0 = spherical_to_ground(r, a, e, *sigmas)
    err0 = spherical_to_ground(r, a, e, *sigmas)[0] - truth[:, :2]
    assert np.mean(np.sum(err**2, 1)) < 0.7 * np.mean(np.sum(err0**2, 1))  # the height carries information
    assert (np.linalg.eigvalsh(P0 - P) > -1e-9).all()  # and never loses any


def test_constrain_matches_a_direct_conditional_gaussian() -> None:
    rng = np.random.default_rng(4)
    p = rng.normal(size=(5, 3)) * 100.0
    A = rng.normal(size=(5, 3, 3))
    C = A @ np.swapaxes(A, -1, -2) + np.eye(3)
    h = rng.uniform(100.0, 900.0, 5)
    xy, P = constrain_to_ground(p, C, h, 0.5)
    for k in range(5):
        S = C[k].copy()
        S[2, 2] += 0.25
        gain = C[k][:2, 2] / S[2, 2]
        np.testing.assert_allclose(xy[k], p[k, :2] + gain * (-h[k] - p[k, 2]))
        np.testing.assert_allclose(P[k], C[k][:2, :2] - np.outer(C[k][:2, 2], C[k][2, :2]) / S[2, 2])


def test_the_three_dimensional_conversion_agrees_with_the_ground_plane_one() -> None:
    rng = np.random.default_rng(5)
    truth = _geometry(10, 500.0, rng)
    r, a, e = _noisy(truth, PAPER_UAVS[0][0], rng)
    p, C = spherical_to_local(r, a, e, 10.0, 5e-3, 5e-3)
    xy, P = spherical_to_ground(r, a, e, 10.0, 5e-3, 5e-3)
    np.testing.assert_allclose(p[:, :2], xy)
    np.testing.assert_allclose(C[:, :2, :2], P)
    assert (np.linalg.eigvalsh(C) > 0).all()


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"height_above_ground_m": -5.0}, "must be above the ground"),
    ({"height_above_ground_m": np.nan}, "not finite"),
    ({"sigma_height_m": -1.0}, ">= 0"),
    ({"height_above_ground_m": np.ones(3)}, "expected a scalar or"),
    ({"offset_enu": np.zeros((2, 2))}, "expected (n, 3)"),
    ({"cov_enu": np.zeros((2, 2, 2))}, "expected (2, 3, 3)"),
    ({"cov_enu": np.zeros((2, 3, 3)), "sigma_height_m": 0.0}, "is not > 0"),
])
def test_bad_input_is_refused(kwargs, message: str) -> None:
    args = {"offset_enu": np.array([[10.0, 20.0, -500.0], [1.0, 2.0, -400.0]]),
            "cov_enu": np.stack([np.eye(3)] * 2), "height_above_ground_m": 500.0, "sigma_height_m": 1.0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        constrain_to_ground(**args)
