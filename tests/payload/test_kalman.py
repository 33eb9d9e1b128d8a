"""Tests of the batched Kalman filter (paper eq. 8-9)."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from payload.maths.kalman import (
    innovation_covariance,
    kalman_predict,
    kalman_update,
    nees,
    normalised_innovation_squared,
)
from payload.maths.singer import initial_covariance, position_matrix, singer_process_noise, singer_transition

F = singer_transition(0.5, 0.6)
Q = singer_process_noise(0.5, 0.6, 1.3)
H = position_matrix()


def _random_spd(rng: np.random.Generator, n: int, m: int, scale: float = 10.0) -> np.ndarray:
    """n random symmetric positive definite m x m matrices with standard deviations ~ scale."""
    A = rng.normal(size=(n, m, m))
    return scale**2 * (A @ np.swapaxes(A, -1, -2) / m + 0.2 * np.eye(m))


def _simulate(rng: np.random.Generator, n: int, steps: int, R: np.ndarray):
    """Truth and measurements from the model itself: x+ = F x + w, w ~ N(0, Q); z = H x + v, v ~ N(0, R)."""
    LQ = np.linalg.cholesky(Q + 1e-12 * np.eye(6))
    LR = np.linalg.cholesky(R)
    x = np.zeros((n, 6))
    x[:, 1], x[:, 4] = 10.0, -5.0
    truth, zs = [], []
    for _ in range(steps):
        x = x @ F.T + rng.normal(size=(n, 6)) @ LQ.T
        truth.append(x)
        zs.append(x @ H.T + np.einsum("nij,nj->ni", LR, rng.normal(size=(n, 2))))
    return np.array(truth), np.array(zs)


def test_single_track_matches_filterpy_over_100_steps() -> None:
    rng = np.random.default_rng(1)
    steps = 100
    R_all = _random_spd(rng, steps, 2, scale=12.0)
    z_all = np.cumsum(rng.normal(0.0, 5.0, size=(steps, 2)), axis=0)
    x0 = np.array([3.0, 1.0, 0.0, -4.0, 2.0, 0.0])
    P0 = initial_covariance(10.0)

    kf = KalmanFilter(dim_x=6, dim_z=2)
    kf.F, kf.Q, kf.H = F.copy(), Q.copy(), H.copy()
    kf.x, kf.P = x0.reshape(6, 1).copy(), P0.copy()

    x, P = x0[None, :], P0[None, :, :]
    for k in range(steps):
        kf.predict()
        x, P = kalman_predict(x, P, F, Q)
        np.testing.assert_allclose(x[0], kf.x[:, 0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(P[0], kf.P, rtol=1e-9, atol=1e-9 * np.abs(kf.P).max())
        kf.update(z_all[k].reshape(2, 1), R=R_all[k])  # filterpy 2.0 updates P in Joseph form too
        x, P, innovation, S = kalman_update(x, P, z_all[k][None], R_all[k][None], H)
        np.testing.assert_allclose(innovation[0], kf.y[:, 0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(S[0], kf.S, rtol=1e-9)
        np.testing.assert_allclose(x[0], kf.x[:, 0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(P[0], kf.P, rtol=1e-9, atol=1e-9 * np.abs(kf.P).max())


def test_batch_equals_loop_of_single_tracks() -> None:
    rng = np.random.default_rng(2)
    n = 40
    x = rng.normal(0.0, 50.0, size=(n, 6))
    P = _random_spd(rng, n, 6, scale=5.0)
    # One transition and process noise per track (different sampling intervals).
    T = rng.uniform(0.2, 1.0, size=n)
    Fn = np.stack([singer_transition(t, 0.6) for t in T])
    Qn = np.stack([singer_process_noise(t, 0.6, 1.3) for t in T])
    z = rng.normal(0.0, 50.0, size=(n, 2))
    R = _random_spd(rng, n, 2)

    xb, Pb = kalman_predict(x, P, Fn, Qn)
    ub = kalman_update(xb, Pb, z, R, H)
    for i in range(n):
        xi, Pi = kalman_predict(x[i : i + 1], P[i : i + 1], Fn[i], Qn[i])
        np.testing.assert_allclose(xb[i], xi[0], rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(Pb[i], Pi[0], rtol=1e-12, atol=1e-10)
        ui = kalman_update(xi, Pi, z[i : i + 1], R[i], H)  # a shared (2, 2) R for a batch of one
        for got, want in zip(ub, ui, strict=True):
            np.testing.assert_allclose(got[i], want[0], rtol=1e-12, atol=1e-10)


def test_shared_and_stacked_model_matrices_agree() -> None:
    rng = np.random.default_rng(3)
    n = 7
    x, P = rng.normal(size=(n, 6)), _random_spd(rng, n, 6)
    a = kalman_predict(x, P, F, Q)
    b = kalman_predict(x, P, np.broadcast_to(F, (n, 6, 6)), np.broadcast_to(Q, (n, 6, 6)))
    np.testing.assert_allclose(a[0], b[0], rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(a[1], b[1], rtol=1e-13, atol=1e-12)
    z, R2 = rng.normal(size=(n, 2)), _random_spd(rng, 1, 2)[0]
    u1 = kalman_update(a[0], a[1], z, R2, H)
    u2 = kalman_update(a[0], a[1], z, np.broadcast_to(R2, (n, 2, 2)), H)
    for got, want in zip(u1, u2, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-12)


def test_update_agrees_with_textbook_gain_and_eq_9() -> None:
    # With exact arithmetic Joseph's form equals eq. 9's (I - K H) P^- for the optimal gain.
    rng = np.random.default_rng(4)
    n = 5
    x, P = rng.normal(size=(n, 6)), _random_spd(rng, n, 6)
    z, R = rng.normal(size=(n, 2)), _random_spd(rng, n, 2)
    xu, Pu, nu, S = kalman_update(x, P, z, R, H)
    for i in range(n):
        Si = H @ P[i] @ H.T + R[i]
        K = P[i] @ H.T @ np.linalg.inv(Si)
        np.testing.assert_allclose(S[i], Si, rtol=1e-13)
        np.testing.assert_allclose(nu[i], z[i] - H @ x[i], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(xu[i], x[i] + K @ (z[i] - H @ x[i]), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(Pu[i], (np.eye(6) - K @ H) @ P[i], rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(innovation_covariance(P, R, H), S, rtol=1e-13)


def test_mask_updates_only_selected_tracks() -> None:
    rng = np.random.default_rng(5)
    n = 12
    x, P = rng.normal(size=(n, 6)), _random_spd(rng, n, 6)
    z, R = rng.normal(size=(n, 2)), _random_spd(rng, n, 2)
    mask = rng.random(n) < 0.5
    mask[0], mask[1] = True, False
    z[~mask] = np.nan  # no measurement for these tracks: their rows must be ignored
    R[~mask] = np.nan
    out = kalman_update(x, P, z, R, H, mask=mask)
    full = kalman_update(x[mask], P[mask], z[mask], R[mask], H)
    np.testing.assert_array_equal(out.x[~mask], x[~mask])
    np.testing.assert_array_equal(out.P[~mask], P[~mask])
    assert np.isnan(out.innovation[~mask]).all() and np.isnan(out.S[~mask]).all()
    np.testing.assert_allclose(out.x[mask], full.x, rtol=1e-14)
    np.testing.assert_allclose(out.P[mask], full.P, rtol=1e-14)
    np.testing.assert_allclose(out.innovation[mask], full.innovation, rtol=1e-14)
    # No track selected: nothing changes.
    none = kalman_update(x, P, z, R, H, mask=np.zeros(n, dtype=bool))
    np.testing.assert_array_equal(none.x, x)


def test_inputs_are_not_modified() -> None:
    rng = np.random.default_rng(6)
    n = 4
    x, P = rng.normal(size=(n, 6)), _random_spd(rng, n, 6)
    z, R = rng.normal(size=(n, 2)), _random_spd(rng, n, 2)
    copies = [a.copy() for a in (x, P, z, R)]
    xp, Pp = kalman_predict(x, P, F, Q)
    kalman_update(x, P, z, R, H, mask=np.array([True, False, True, True]))
    kalman_update(xp, Pp, z, R, H)
    for a, c in zip((x, P, z, R), copies, strict=True):
        np.testing.assert_array_equal(a, c)


def test_covariance_stays_symmetric_positive_definite_over_long_run() -> None:
    # 3000 scans with measurement covariances from near-isotropic to 1e6:1 elongated (a range
    # ellipse seen at grazing angle), and a high-rate model (T = 0.05 s) where Q is tiny.
    rng = np.random.default_rng(7)
    n, steps = 20, 3000
    F1, Q1 = singer_transition(0.05, 0.6), singer_process_noise(0.05, 0.6, 1.3)
    x = np.zeros((n, 6))
    P = np.broadcast_to(initial_covariance(10.0, 0.05), (n, 6, 6)).copy()
    for k in range(steps):
        x, P = kalman_predict(x, P, F1, Q1)
        angle = rng.uniform(0.0, np.pi, size=n)
        c, s = np.cos(angle), np.sin(angle)
        rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
        sd = np.stack([np.full(n, 10.0), 10.0 * 10.0 ** rng.uniform(-3.0, 0.0, size=n)], -1)
        R = rot @ (sd[:, :, None] ** 2 * np.eye(2)) @ np.swapaxes(rot, -1, -2)
        z = x @ H.T + rng.normal(size=(n, 2)) * 10.0
        x, P, _, _ = kalman_update(x, P, z, R, H)
        if k % 50 == 0 or k == steps - 1:
            np.testing.assert_array_equal(P, np.swapaxes(P, -1, -2))
            assert np.linalg.eigvalsh(P).min() > 0.0, f"P lost positive definiteness at scan {k}"


def test_nees_and_nis_on_singer_consistent_tracks() -> None:
    # Truth simulated from the filter's own model: NEES ~ chi2(6), NIS ~ chi2(2). The average over
    # M independent tracks at one scan is chi2(dof M) / M; the mean over scans of such averages has
    # at most that variance, so the same two-sided 99.9% interval is a valid (conservative) bound.
    rng = np.random.default_rng(8)
    M, steps = 300, 60
    R = _random_spd(rng, M, 2, scale=8.0)
    truth, zs = _simulate(rng, M, steps, R)
    P = np.broadcast_to(initial_covariance(10.0), (M, 6, 6)).copy()
    x_prev_truth = np.zeros((M, 6))
    x_prev_truth[:, 1], x_prev_truth[:, 4] = 10.0, -5.0
    x = x_prev_truth + rng.normal(size=(M, 6)) @ np.linalg.cholesky(P[0]).T  # consistent start
    nees_means, nis_means = [], []
    for k in range(steps):
        x, P = kalman_predict(x, P, F, Q)
        x, P, nu, S = kalman_update(x, P, zs[k], R, H)
        nees_means.append(nees(x, P, truth[k]).mean())
        nis_means.append(normalised_innovation_squared(nu, S).mean())

    def bounds(dof: int) -> tuple[float, float]:
        return chi2.ppf(0.0005, dof * M) / M, chi2.ppf(0.9995, dof * M) / M

    lo, hi = bounds(6)
    assert lo < nees_means[-1] < hi
    assert lo < np.mean(nees_means) < hi
    lo, hi = bounds(2)
    assert lo < nis_means[-1] < hi
    assert lo < np.mean(nis_means) < hi


def test_nees_detects_an_inconsistent_filter() -> None:
    # The same check must fail when the filter's Q is too small by a factor 100 (overconfident).
    rng = np.random.default_rng(9)
    M, steps = 300, 60
    R = _random_spd(rng, M, 2, scale=8.0)
    truth, zs = _simulate(rng, M, steps, R)
    x = np.zeros((M, 6))
    x[:, 1], x[:, 4] = 10.0, -5.0
    P = np.broadcast_to(initial_covariance(10.0), (M, 6, 6)).copy()
    for k in range(steps):
        x, P = kalman_predict(x, P, F, Q / 100.0)
        x, P, _, _ = kalman_update(x, P, zs[k], R, H)
    assert nees(x, P, truth[-1]).mean() > chi2.ppf(0.9995, 6 * M) / M


def test_nees_and_nis_formulas() -> None:
    rng = np.random.default_rng(10)
    n = 9
    P = _random_spd(rng, n, 6)
    x, truth = rng.normal(size=(n, 6)), rng.normal(size=(n, 6))
    e = x - truth
    expected = np.einsum("ni,ni->n", e, np.linalg.solve(P, e[:, :, None])[:, :, 0])
    np.testing.assert_allclose(nees(x, P, truth), expected, rtol=1e-10)
    S = _random_spd(rng, n, 2)
    nu = rng.normal(size=(n, 2))
    expected = np.einsum("ni,ni->n", nu, np.linalg.solve(S, nu[:, :, None])[:, :, 0])
    np.testing.assert_allclose(normalised_innovation_squared(nu, S), expected, rtol=1e-12)
    # Leading dimensions broadcast: every detection against every track's S (gating).
    nu_all = rng.normal(size=(n, 3, 2))
    d2 = normalised_innovation_squared(nu_all, S[:, None])
    assert d2.shape == (n, 3)
    np.testing.assert_allclose(d2[:, 1], normalised_innovation_squared(nu_all[:, 1], S), rtol=1e-14)


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda x, P, z, R: kalman_predict(x[0], P, F, Q), "x has shape"),
        (lambda x, P, z, R: kalman_predict(x, P[:, :5, :5], F, Q), "P has shape"),
        (lambda x, P, z, R: kalman_predict(x, P, F[:5], Q), "F has shape"),
        (lambda x, P, z, R: kalman_predict(x, P, F, np.zeros((2, 6, 6))), "Q has shape"),
        (lambda x, P, z, R: kalman_update(x, P, z[:, :1], R, H), "z has shape"),
        (lambda x, P, z, R: kalman_update(x, P, z, R[:, :1], H), "R has shape"),
        (lambda x, P, z, R: kalman_update(x, P, z, R, H[:, :5]), "H has shape"),
        (lambda x, P, z, R: kalman_update(x, P, z, R, H, mask=np.ones(3)), "mask has shape"),
        (lambda x, P, z, R: nees(x, P, x[:, :5]), "truth has shape"),
        (lambda x, P, z, R: normalised_innovation_squared(z, R[:, :1, :1]), "S has shape"),
    ],
)
def test_bad_shapes_name_the_argument(call, field: str) -> None:
    rng = np.random.default_rng(11)
    n = 3
    x, P = rng.normal(size=(n, 6)), _random_spd(rng, n, 6)
    z, R = rng.normal(size=(n, 2)), _random_spd(rng, n, 2)
    with pytest.raises(ValueError, match=field):
        call(x, P, z, R)


def test_bad_values_are_refused() -> None:
    rng = np.random.default_rng(12)
    n = 3
    x, P = rng.normal(size=(n, 6)), _random_spd(rng, n, 6)
    z, R = rng.normal(size=(n, 2)), _random_spd(rng, n, 2)
    z_nan = z.copy()
    z_nan[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"z holds a non-finite value at index \(1, 0\)"):
        kalman_update(x, P, z_nan, R, H)
    with pytest.raises(ValueError, match="x holds a non-finite"):
        kalman_predict(np.full((n, 6), np.inf), P, F, Q)
    R_bad = R.copy()
    R_bad[2] = [[-1e9, 0.0], [0.0, 1.0]]  # not a covariance: S is not positive definite
    with pytest.raises(ValueError, match="not positive definite for track 2"):
        kalman_update(x, P, z, R_bad, H)
    # Masked-off rows are ignored, but a selected bad row still names its track number.
    with pytest.raises(ValueError, match="not positive definite for track 2"):
        kalman_update(x, P, z, R_bad, H, mask=np.array([False, True, True]))
    kalman_update(x, P, z, R_bad, H, mask=np.array([True, True, False]))
