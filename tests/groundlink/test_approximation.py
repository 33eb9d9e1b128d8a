"""Moving-window cubic approximation (paper eq. 24-32)."""

from __future__ import annotations

import numpy as np
import pytest

from groundlink.maths.approximation import curvature, window_fit


def _uniform(K: int, t_start: float = 0.0, dt: float = 0.5) -> np.ndarray:
    return t_start + dt * np.arange(K)


def test_cubic_is_recovered_exactly_with_derivatives_on_the_virtual_grid():
    # x(t) = 2 - t + 0.5 t^2 + 0.1 t^3, y(t) = 3 t - 0.2 t^3 ; a cubic is reproduced by a cubic fit
    t = _uniform(10, t_start=1000.0)  # large absolute times: the fit is done relative to the window start
    x = lambda s: 2 - s + 0.5 * s**2 + 0.1 * s**3  # noqa: E731
    y = lambda s: 3 * s - 0.2 * s**3  # noqa: E731
    xy = np.stack([x(t - 1000.0), y(t - 1000.0)], axis=-1)
    fit = window_fit(t, xy)
    assert fit.pos.shape == (7, 16, 2) and fit.coef.shape == (7, 2, 4) and fit.curvature.shape == (7, 16)
    # virtual grid: 0 .. 1.5 s in 0.1 s steps from each window start (Section 4, c = 5)
    np.testing.assert_allclose(fit.t_s[2] - fit.t0_s[2], np.arange(16) * 0.1, atol=1e-12)
    s = fit.t_s - 1000.0
    np.testing.assert_allclose(fit.pos[..., 0], x(s), atol=1e-8)
    np.testing.assert_allclose(fit.vel[..., 0], -1 + s + 0.3 * s**2, atol=1e-8)
    np.testing.assert_allclose(fit.acc[..., 0], 1 + 0.6 * s, atol=1e-8)
    np.testing.assert_allclose(fit.vel[..., 1], 3 - 0.6 * s**2, atol=1e-8)
    np.testing.assert_allclose(fit.acc[..., 1], -1.2 * s, atol=1e-8)
    # coefficients are in seconds from the window start: a_0 is the position at t0, a_1 the velocity
    t0 = fit.t0_s - 1000.0
    np.testing.assert_allclose(fit.coef[:, 0, 0], x(t0), atol=1e-8)
    np.testing.assert_allclose(fit.coef[:, 0, 1], -1 + t0 + 0.3 * t0**2, atol=1e-8)
    np.testing.assert_allclose(fit.coef[:, 1, 3], -0.2, atol=1e-8)


def test_circle_curvature_and_direction():
    # counter-clockwise circle of radius 50 m at 10 m/s: curvature +1/50 (left turn positive)
    t = _uniform(12)
    w = 10.0 / 50.0
    xy = 50.0 * np.stack([np.cos(w * t), np.sin(w * t)], axis=-1)
    fit = window_fit(t, xy)
    np.testing.assert_allclose(fit.curvature, 1 / 50.0, rtol=1.5e-2)  # cubic vs arc: ~1% at the ends
    np.testing.assert_allclose(fit.speed, 10.0, rtol=2e-3)
    cw = window_fit(t, xy * np.array([1.0, -1.0]))  # mirrored: clockwise
    np.testing.assert_allclose(cw.curvature, -1 / 50.0, rtol=1.5e-2)


def test_least_squares_with_longer_window_matches_numpy_polyfit():
    rng = np.random.default_rng(3)
    t = _uniform(20) + 7.0
    xy = rng.normal(size=(20, 2)) * 3.0
    fit = window_fit(t, xy, window=7, virtual_factor=2)
    assert fit.pos.shape == (14, 13, 2)
    for w in (0, 5, 13):
        tw = t[w : w + 7] - t[w]
        for c in range(2):
            ref = np.polyfit(tw, xy[w : w + 7, c], 3)[::-1]
            np.testing.assert_allclose(fit.coef[w, c], ref, rtol=1e-7, atol=1e-9)


def test_non_uniform_timestamps_are_fitted_in_their_own_times():
    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.3, 0.7, size=15))
    xy = np.stack([4.0 * t + 0.3 * t**2, -t + 0.01 * t**3], axis=-1)
    fit = window_fit(t, xy, window=5)
    s = fit.t_s
    np.testing.assert_allclose(fit.pos[..., 0], 4 * s + 0.3 * s**2, atol=1e-7)
    np.testing.assert_allclose(fit.vel[..., 1], -1 + 0.03 * s**2, atol=1e-7)
    np.testing.assert_allclose(fit.t_s[..., -1], t[4:], atol=1e-12)  # grid ends on the window's last sample


def test_many_tracks_at_once_equal_one_by_one():
    rng = np.random.default_rng(11)
    t = np.stack([_uniform(9, 3.0), _uniform(9, 100.0)])
    xy = rng.normal(size=(2, 9, 2)) * 10
    both = window_fit(t, xy)
    for i in range(2):
        one = window_fit(t[i], xy[i])
        np.testing.assert_allclose(both.acc[i], one.acc, atol=1e-10)
        np.testing.assert_allclose(both.curvature[i], one.curvature, atol=1e-10)


def test_curvature_is_zero_at_standstill_not_nan():
    k = curvature(np.zeros((3, 2)), np.ones((3, 2)))
    assert np.all(k == 0.0)


@pytest.mark.parametrize(
    ("t", "xy", "kwargs", "message"),
    [
        (np.arange(3.0), np.zeros((3, 2)), {}, "at least window=4"),
        (np.arange(5.0), np.zeros((5, 3)), {}, "xy has shape"),
        (np.array([0, 1, 1, 2, 3.0]), np.zeros((5, 2)), {}, "strictly increase"),
        (np.arange(5.0), np.full((5, 2), np.nan), {}, "must be finite"),
        (np.arange(5.0), np.zeros((5, 2)), {"window": 3}, "window=3"),
        (np.arange(5.0), np.zeros((5, 2)), {"virtual_factor": 0}, "virtual_factor=0"),
    ],
)
def test_bad_input_is_refused_with_the_field(t, xy, kwargs, message):
    with pytest.raises(ValueError, match=message):
        window_fit(t, xy, **kwargs)
