"""Tests of groundlink.maths.smoothing: RTS, the paper's two-filter form (eq. 14-23), fixed lag."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from groundlink.maths.smoothing import (
    backward_information_filter,
    fixed_lag_flush,
    fixed_lag_smooth,
    fixed_lag_start,
    fixed_lag_step,
    fixed_lag_window,
    rts_smooth,
    two_filter_smooth,
)
from payload.maths.singer import (
    initial_covariance,
    position_matrix,
    singer_process_noise,
    singer_transition,
)

T_S, ALPHA, SIGMA_M, SIGMA_Z = 0.5, 0.6, 1.3, 7.0


# ----------------------------------------------------------------------------------------------
# A seeded Singer track, position measurements, and a plain batched Kalman filter (eq. 8-9)


def simulate(rng, n, K, F, Q, sigma_z=SIGMA_Z):
    """Truth (n, K, 6) of the Singer model and measurements (n, K, 2); F, Q per step (K, 6, 6)."""
    H = position_matrix()
    x = np.zeros((n, K, 6))
    x[:, 0] = np.array([0.0, 12.0, 0.0, 0.0, 4.0, 0.0]) + rng.normal(size=(n, 6)) * [5, 2, 0.5, 5, 2, 0.5]
    for k in range(1, K):
        w = rng.multivariate_normal(np.zeros(6), Q[k], size=n)
        x[:, k] = x[:, k - 1] @ F[k].T + w
    z = x @ H.T + rng.normal(scale=sigma_z, size=(n, K, 2))
    return x, z


def kalman_forward(x0, P0, z, H, R, F, Q):
    """Batched Kalman filter; step 0 updates the prior (x0 (n, d), P0 (d, d)); NaN rows skip the update.

    R is (m, m) or per step (K, m, m); F[k], Q[k] take step k-1 to k.
    Returns updated means (n, K, d) and covariances (n, K, d, d).
    """
    n, K, _ = z.shape
    d = x0.shape[-1]
    xs, Ps = np.zeros((n, K, d)), np.zeros((n, K, d, d))
    x, P = x0.copy(), np.broadcast_to(P0, (n, d, d)).copy()
    for k in range(K):
        if k > 0:
            x = x @ F[k].T
            P = F[k] @ P @ F[k].T + Q[k]
        have = ~np.isnan(z[:, k]).any(axis=-1)
        if have.any():
            Pk, xk = P[have], x[have]
            Rk = R[k] if R.ndim == 3 else R
            S = H @ Pk @ H.T + Rk
            Kg = np.linalg.solve(S, H @ Pk).transpose(0, 2, 1)
            xk = xk + np.einsum("nij,nj->ni", Kg, z[have, k] - xk @ H.T)
            IKH = np.eye(d) - Kg @ H
            Pk = IKH @ Pk @ IKH.transpose(0, 2, 1) + Kg @ Rk @ Kg.transpose(0, 2, 1)  # Joseph form
            x[have], P[have] = xk, 0.5 * (Pk + Pk.transpose(0, 2, 1))
        xs[:, k], Ps[:, k] = x, P
    return xs, Ps


def model(K, T=T_S, alpha=ALPHA, sigma_m=SIGMA_M):
    F = np.broadcast_to(singer_transition(T, alpha), (K, 6, 6)).copy()
    Q = np.broadcast_to(singer_process_noise(T, alpha, sigma_m), (K, 6, 6)).copy()
    return F, Q


def scenario(seed, n=3, K=120, missing=0.0, F=None, Q=None):
    rng = np.random.default_rng(seed)
    if F is None:
        F, Q = model(K)
    H, R = position_matrix(), SIGMA_Z**2 * np.eye(2)
    truth, z = simulate(rng, n, K, F, Q)
    if missing:
        gone = rng.random((n, K)) < missing
        gone[:, 0] = False
        z[gone] = np.nan
    P0 = initial_covariance(SIGMA_Z, T_S)
    x0 = truth[:, 0] + rng.multivariate_normal(np.zeros(6), P0, size=n)
    x_f, P_f = kalman_forward(x0, P0, z, H, R, F, Q)
    return dict(truth=truth, z=z, H=H, R=R, F=F, Q=Q, x_f=x_f, P_f=P_f, x0=x0, P0=P0)


@pytest.fixture(scope="module")
def s():
    return scenario(seed=20240601)


def assert_close(a, b, rtol=1e-6, atol_frac=1e-9):
    """Relative agreement, with an absolute floor scaled to the array's magnitude."""
    np.testing.assert_allclose(a, b, rtol=rtol, atol=atol_frac * np.max(np.abs(b)))


# ----------------------------------------------------------------------------------------------
# Fixed interval: two-filter (eq. 14-23) against RTS, RTS against filterpy


@pytest.mark.parametrize("backward_gain", ["push_through", "eq18"])
def test_two_filter_equals_rts(s, backward_gain):
    x_r, P_r = rts_smooth(s["x_f"], s["P_f"], s["F"], s["Q"])
    x_t, P_t = two_filter_smooth(
        s["x_f"], s["P_f"], s["z"], s["H"], s["R"], s["F"], s["Q"], backward_gain=backward_gain
    )
    assert np.max(np.abs(x_t - x_r)) < 1e-6
    assert np.max(np.abs(P_t - P_r)) < 1e-6
    assert_close(P_t, P_r)
    # and the smoothing did something: far from the filtered estimates before the last step
    assert np.max(np.abs(x_r[:, :-1] - s["x_f"][:, :-1])) > 1.0
    np.testing.assert_array_equal(x_r[:, -1], s["x_f"][:, -1])


def test_two_filter_equals_rts_with_missing_measurements():
    sc = scenario(seed=7, missing=0.25)
    assert np.isnan(sc["z"]).any()
    x_r, P_r = rts_smooth(sc["x_f"], sc["P_f"], sc["F"], sc["Q"])
    x_t, P_t = two_filter_smooth(sc["x_f"], sc["P_f"], sc["z"], sc["H"], sc["R"], sc["F"], sc["Q"])
    assert np.max(np.abs(x_t - x_r)) < 1e-6
    assert np.max(np.abs(P_t - P_r)) < 1e-6
    # treating the NaN rows as measurements would be wrong: zero-filled z gives another answer
    z0 = np.nan_to_num(sc["z"])
    x_wrong, _ = two_filter_smooth(sc["x_f"], sc["P_f"], z0, sc["H"], sc["R"], sc["F"], sc["Q"])
    assert np.max(np.abs(x_wrong - x_r)) > 1.0


def test_two_filter_equals_rts_with_variable_steps_and_per_step_r():
    rng = np.random.default_rng(11)
    K = 80
    dts = rng.uniform(0.2, 1.0, size=K)
    F = np.stack([singer_transition(dt, ALPHA) for dt in dts])
    Q = np.stack([singer_process_noise(dt, ALPHA, SIGMA_M) for dt in dts])
    sc = scenario(seed=12, n=2, K=K, F=F, Q=Q)
    R = np.stack([(s_ * np.eye(2)) for s_ in rng.uniform(20.0, 120.0, size=K)])
    x_f, P_f = kalman_forward(sc["x0"], sc["P0"], sc["z"], sc["H"], R, F, Q)
    x_r, P_r = rts_smooth(x_f, P_f, F, Q)
    for gain in ("push_through", "eq18"):
        x_t, P_t = two_filter_smooth(x_f, P_f, sc["z"], sc["H"], R, F, Q, backward_gain=gain)
        assert np.max(np.abs(x_t - x_r)) < 1e-6
        assert np.max(np.abs(P_t - P_r)) < 1e-6


def test_two_filter_small_alpha_t_badly_conditioned_q():
    """ERRATA point 8: Q at T = 0.1 s, alpha = 0.1 /s has cond ~7e6; both forms still match RTS."""
    K = 150
    F, Q = model(K, T=0.1, alpha=0.1)
    assert np.linalg.cond(Q[0]) > 1e6
    sc = scenario(seed=5, n=2, K=K, F=F, Q=Q)
    x_r, P_r = rts_smooth(sc["x_f"], sc["P_f"], F, Q)
    for gain in ("push_through", "eq18"):
        x_t, P_t = two_filter_smooth(
            sc["x_f"], sc["P_f"], sc["z"], sc["H"], sc["R"], F, Q, backward_gain=gain
        )
        assert np.max(np.abs(x_t - x_r)) < 1e-6
        assert_close(P_t, P_r, rtol=1e-5)


def test_push_through_handles_singular_q_where_eq18_cannot():
    """With Q = 0 (deterministic dynamics) Q^-1 does not exist; I - K^b = (I + S Q)^-1 still does."""
    K = 40
    F, _ = model(K)
    Q = np.zeros((K, 6, 6))
    sc = scenario(seed=3, n=1, K=K)  # truth from the noisy model; only the smoother's model is Q = 0
    P0 = sc["P0"]
    x_f, P_f = kalman_forward(sc["x0"], P0, sc["z"], sc["H"], sc["R"], F, Q)
    x_r, P_r = rts_smooth(x_f, P_f, F, Q)
    x_t, P_t = two_filter_smooth(x_f, P_f, sc["z"], sc["H"], sc["R"], F, Q)
    assert np.max(np.abs(x_t - x_r)) < 1e-6
    assert_close(P_t, P_r, rtol=1e-5)
    with pytest.raises(ValueError, match="Q"):
        two_filter_smooth(x_f, P_f, sc["z"], sc["H"], sc["R"], F, Q, backward_gain="eq18")


def test_backward_filter_information_matches_direct_form():
    """S_{K-2}(-) is the information about x_{K-2} carried by z_{K-1} alone: F^T (H^T R^-1 H ...)."""
    K = 5
    F, Q = model(K)
    rng = np.random.default_rng(1)
    H, R = position_matrix(), 30.0 * np.eye(2)
    z = rng.normal(size=(K, 2)) * 10
    y_m, S_m = backward_information_filter(z, H, R, F, Q)
    np.testing.assert_array_equal(S_m[-1], 0.0)
    np.testing.assert_array_equal(y_m[-1], 0.0)
    # x_{K-1} = F x_{K-2} + w, z = H x_{K-1} + v: z = H F x_{K-2} + (H w + v), cov H Q H^T + R
    A, C = H @ F[-1], H @ Q[-1] @ H.T + R
    np.testing.assert_allclose(S_m[-2], A.T @ np.linalg.solve(C, A), rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(y_m[-2], A.T @ np.linalg.solve(C, z[-1]), rtol=1e-10, atol=1e-14)
    y18, S18 = backward_information_filter(z, H, R, F, Q, backward_gain="eq18")
    np.testing.assert_allclose(S18, S_m, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(y18, y_m, rtol=1e-8, atol=1e-12)


def test_rts_matches_filterpy(s):
    """filterpy 2.0.0 KalmanFilter: Fs[k] predicts into step k, z as (dim_z, 1) columns."""
    F, Q, H, R = s["F"], s["Q"], s["H"], s["R"]
    K = F.shape[0]
    kf = KalmanFilter(dim_x=6, dim_z=2)
    kf.x = s["x0"][0].reshape(6, 1).copy()
    kf.P = s["P0"].copy()
    kf.H, kf.R = H, R
    Fs = [np.eye(6)] + [F[k] for k in range(1, K)]  # no prediction into step 0: our prior is there
    Qs = [np.zeros((6, 6))] + [Q[k] for k in range(1, K)]
    zs = [s["z"][0, k].reshape(2, 1) for k in range(K)]
    mu, cov, _, _ = kf.batch_filter(zs, Fs=Fs, Qs=Qs)
    np.testing.assert_allclose(mu[:, :, 0], s["x_f"][0], rtol=1e-9, atol=1e-8)
    xs_fp, Ps_fp, _, _ = kf.rts_smoother(mu, cov, Fs=Fs, Qs=Qs)
    x_s, P_s = rts_smooth(mu[:, :, 0], cov, F, Q)
    np.testing.assert_allclose(x_s, xs_fp[:, :, 0], rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(P_s, Ps_fp, rtol=1e-8, atol=1e-10)


def test_batched_equals_per_track(s):
    x_b, P_b = rts_smooth(s["x_f"], s["P_f"], s["F"][0], s["Q"][0])
    x_t, P_t = two_filter_smooth(s["x_f"], s["P_f"], s["z"], s["H"], s["R"], s["F"], s["Q"])
    for i in range(s["x_f"].shape[0]):
        x_1, P_1 = rts_smooth(s["x_f"][i], s["P_f"][i], s["F"], s["Q"])
        np.testing.assert_allclose(x_b[i], x_1, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(P_b[i], P_1, rtol=1e-12, atol=1e-12)
        x_2, P_2 = two_filter_smooth(s["x_f"][i], s["P_f"][i], s["z"][i], s["H"], s["R"], s["F"], s["Q"])
        np.testing.assert_allclose(x_t[i], x_2, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(P_t[i], P_2, rtol=1e-12, atol=1e-12)
    # per-track-and-step F, Q (n, K, d, d)
    n = s["x_f"].shape[0]
    Fn = np.broadcast_to(s["F"], (n,) + s["F"].shape)
    Qn = np.broadcast_to(s["Q"], (n,) + s["Q"].shape)
    x_n, _ = rts_smooth(s["x_f"], s["P_f"], Fn, Qn)
    np.testing.assert_allclose(x_n, x_b, rtol=1e-12, atol=1e-10)


# ----------------------------------------------------------------------------------------------
# Smoothing helps


def test_smoothed_covariance_below_filtered_and_error_lower(s):
    x_s, P_s = rts_smooth(s["x_f"], s["P_f"], s["F"], s["Q"])
    diff = s["P_f"] - P_s
    eig = np.linalg.eigvalsh(0.5 * (diff + diff.transpose(0, 1, 3, 2)))
    assert eig.min() > -1e-9 * np.abs(s["P_f"]).max()
    tr_s = np.trace(P_s[:, :-1], axis1=-2, axis2=-1)
    tr_f = np.trace(s["P_f"][:, :-1], axis1=-2, axis2=-1)
    assert np.all(tr_s < tr_f)  # strictly smaller wherever later data exist
    pos = [0, 3]
    skip = 10  # past the start-up transient
    err_f = s["x_f"][:, skip:, pos] - s["truth"][:, skip:, pos]
    err_s = x_s[:, skip:, pos] - s["truth"][:, skip:, pos]
    rms_f, rms_s = np.sqrt(np.mean(err_f**2)), np.sqrt(np.mean(err_s**2))
    assert rms_s < 0.85 * rms_f, (rms_s, rms_f)
    # the filtered error is the right size for sigma_z = 7 m (the forward filter is sane)
    assert 2.0 < rms_f < 7.0
    # fixed lag sits in between: covariance below filtered, above fixed interval
    x_l, P_l = fixed_lag_smooth(s["x_f"], s["P_f"], s["F"], s["Q"], lag=3)
    for a, b in ((s["P_f"], P_l), (P_l, P_s)):
        e = np.linalg.eigvalsh(0.5 * (a - b + (a - b).transpose(0, 1, 3, 2)))
        assert e.min() > -1e-9 * np.abs(s["P_f"]).max()
    rms_l = np.sqrt(np.mean((x_l[:, skip:, pos] - s["truth"][:, skip:, pos]) ** 2))
    assert rms_l < rms_f


# ----------------------------------------------------------------------------------------------
# Fixed lag


def test_fixed_lag_covering_the_rest_is_fixed_interval(s):
    K = s["x_f"].shape[1]
    x_s, P_s = rts_smooth(s["x_f"], s["P_f"], s["F"], s["Q"])
    for lag in (K - 1, K + 5):
        x_l, P_l = fixed_lag_smooth(s["x_f"], s["P_f"], s["F"], s["Q"], lag=lag)
        np.testing.assert_allclose(x_l, x_s, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(P_l, P_s, rtol=1e-12, atol=1e-12)
    x_0, P_0 = fixed_lag_smooth(s["x_f"], s["P_f"], s["F"], s["Q"], lag=0)
    np.testing.assert_array_equal(x_0, s["x_f"])
    np.testing.assert_array_equal(P_0, s["P_f"])


@pytest.mark.parametrize("lag", [1, 4])
def test_fixed_lag_is_fixed_interval_on_truncated_data(s, lag):
    x_f, P_f, F, Q = s["x_f"][:, :50], s["P_f"][:, :50], s["F"][:50], s["Q"][:50]
    K = x_f.shape[1]
    x_l, P_l = fixed_lag_smooth(x_f, P_f, F, Q, lag=lag)
    for k in range(K):
        j = min(k + lag, K - 1) + 1
        x_t, P_t = rts_smooth(x_f[:, :j], P_f[:, :j], F[:j], Q[:j])
        np.testing.assert_allclose(x_l[:, k], x_t[:, k], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(P_l[:, k], P_t[:, k], rtol=1e-12, atol=1e-12)
    # a lag really uses later data: differs from both the filter and the full smoother
    x_s, _ = rts_smooth(x_f, P_f, F, Q)
    assert np.max(np.abs(x_l - x_f)) > 0.5
    assert np.max(np.abs(x_l - x_s)) > 0.1


@pytest.mark.parametrize("lag", [0, 1, 3, 200])
def test_streaming_matches_batch(s, lag):
    x_f, P_f, F, Q = s["x_f"][0, :40], s["P_f"][0, :40], s["F"][:40], s["Q"][:40]
    K = x_f.shape[0]
    t = 100.0 + T_S * np.arange(K)
    x_l, P_l = fixed_lag_smooth(x_f, P_f, F, Q, lag=lag)
    state = fixed_lag_start(lag, dim=6)
    outs = []
    for k in range(K):
        Fk, Qk = (None, None) if k == 0 else (F[k], Q[k])
        state, out = fixed_lag_step(state, t[k], x_f[k], P_f[k], Fk, Qk)
        assert (out is None) == (k < lag)
        if out is not None:
            outs.append(out)
            assert out.t_s == t[k - lag]
        if k == K // 2:  # the window is the fixed-interval smoother of the data so far
            t_w, x_w, P_w = fixed_lag_window(state)
            j = min(k + 1, lag)
            x_t, P_t = rts_smooth(x_f[: k + 1], P_f[: k + 1], F[: k + 1], Q[: k + 1])
            np.testing.assert_array_equal(t_w, t[k + 1 - j : k + 1])
            np.testing.assert_allclose(x_w, x_t[k + 1 - j :], rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(P_w, P_t[k + 1 - j :], rtol=1e-12, atol=1e-12)
    t_r, x_r, P_r = fixed_lag_flush(state)
    assert len(outs) + len(t_r) == K
    x_all = np.concatenate([np.array([o.x for o in outs]).reshape(-1, 6), x_r])
    P_all = np.concatenate([np.array([o.P for o in outs]).reshape(-1, 6, 6), P_r])
    np.testing.assert_allclose(x_all, x_l, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(P_all, P_l, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(np.concatenate([[o.t_s for o in outs], t_r]), t)
    assert state.count == K


def test_streaming_state_is_immutable(s):
    state = fixed_lag_start(2)
    state, _ = fixed_lag_step(state, 0.0, s["x_f"][0, 0], s["P_f"][0, 0])
    state2, _ = fixed_lag_step(state, 0.5, s["x_f"][0, 1], s["P_f"][0, 1], s["F"][1], s["Q"][1])
    assert state.x_f.shape == (1, 6) and state2.x_f.shape == (2, 6)
    with pytest.raises(ValueError):
        state2.x_f[0, 0] = 1.0  # read-only array


# ----------------------------------------------------------------------------------------------
# Bad input


def test_shape_errors_name_the_field(s):
    x_f, P_f, F, Q, z, H, R = s["x_f"], s["P_f"], s["F"], s["Q"], s["z"], s["H"], s["R"]
    with pytest.raises(ValueError, match="x_f has shape"):
        rts_smooth(x_f[0, 0], P_f[0, 0], F, Q)
    with pytest.raises(ValueError, match="P_f has shape"):
        rts_smooth(x_f, P_f[:, :-1], F, Q)
    with pytest.raises(ValueError, match=r"F has shape \(119, 6, 6\)"):
        rts_smooth(x_f, P_f, F[1:], Q)
    with pytest.raises(ValueError, match="Q has shape"):
        rts_smooth(x_f, P_f, F, Q[:, :3, :3])
    with pytest.raises(ValueError, match="z has shape"):
        two_filter_smooth(x_f, P_f, z[0], H, R, F, Q)
    with pytest.raises(ValueError, match="H has shape"):
        two_filter_smooth(x_f, P_f, z, H[:, :4], R, F, Q)
    with pytest.raises(ValueError, match="R has shape"):
        two_filter_smooth(x_f, P_f, z, H, np.eye(3), F, Q)
    with pytest.raises(ValueError, match="backward_gain"):
        two_filter_smooth(x_f, P_f, z, H, R, F, Q, backward_gain="paper")
    with pytest.raises(ValueError, match="lag"):
        fixed_lag_smooth(x_f, P_f, F, Q, lag=-1)
    with pytest.raises(ValueError, match="lag"):
        fixed_lag_smooth(x_f, P_f, F, Q, lag=1.5)
    bad = x_f.copy()
    bad[1, 2, 3] = np.nan
    with pytest.raises(ValueError, match=r"x_f: holds a non-finite value at index \(1, 2, 3\)"):
        rts_smooth(bad, P_f, F, Q)
    zp = z.copy()
    zp[0, 4, 1] = np.nan
    with pytest.raises(ValueError, match=r"z: row \(0, 4\) is partly NaN"):
        two_filter_smooth(x_f, P_f, zp, H, R, F, Q)


def test_streaming_errors(s):
    state = fixed_lag_start(3)
    state, _ = fixed_lag_step(state, 1.0, s["x_f"][0, 0], s["P_f"][0, 0])
    with pytest.raises(ValueError, match="t_s"):
        fixed_lag_step(state, 1.0, s["x_f"][0, 1], s["P_f"][0, 1], s["F"][1], s["Q"][1])
    with pytest.raises(ValueError, match="F has shape"):
        fixed_lag_step(state, 1.5, s["x_f"][0, 1], s["P_f"][0, 1], None, s["Q"][1])
    with pytest.raises(ValueError, match="x_f has shape"):
        fixed_lag_step(state, 1.5, s["x_f"][0, 1, :4], s["P_f"][0, 1], s["F"][1], s["Q"][1])
    with pytest.raises(ValueError, match="dim"):
        fixed_lag_start(2, dim=0)
