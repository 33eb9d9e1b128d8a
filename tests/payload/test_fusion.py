"""Tests of Covariance Intersection (paper eq. 12-13, Section 2.4)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from payload.maths.fusion import ci_fuse, covariance_intersection, covariance_intersection_pairs

SETTINGS = settings(derandomize=True, deadline=None, max_examples=120)


@st.composite
def joint_covariances(draw, blocks: int = 2):
    """A random true joint covariance of ``blocks`` stacked d-dimensional estimates, strongly
    cross-correlated in general, with the blocks' scales differing by up to 1e4."""
    d = draw(st.sampled_from([1, 2, 3, 6]))
    A = draw(hnp.arrays(np.float64, (blocks * d, blocks * d), elements=st.floats(-2.0, 2.0)))
    scales = draw(st.lists(st.floats(1e-2, 1e2), min_size=blocks, max_size=blocks))
    D = np.repeat(np.sqrt(scales), d)
    joint = D[:, None] * (A @ A.T + 1e-2 * np.eye(blocks * d)) * D[None, :]
    return d, 0.5 * (joint + joint.T)


def _blocks(joint: np.ndarray, d: int, m: int) -> np.ndarray:
    return np.stack([joint[i * d : (i + 1) * d, i * d : (i + 1) * d] for i in range(m)])


def _assert_consistent(P_ci: np.ndarray, weights: np.ndarray, covs: np.ndarray, joint: np.ndarray) -> None:
    """P_ci >= W joint W^T, W = [w_i P_ci P_i^-1]: the actual error covariance of the fused mean."""
    W = np.concatenate([w * P_ci @ np.linalg.inv(P) for w, P in zip(weights, covs, strict=True)], axis=1)
    gap = P_ci - W @ joint @ W.T
    assert np.linalg.eigvalsh(0.5 * (gap + gap.T)).min() >= -1e-8 * np.abs(P_ci).max()


def _trace_cost(omega: np.ndarray, Pa: np.ndarray, Pb: np.ndarray, criterion: str) -> np.ndarray:
    Ia, Ib = np.linalg.inv(Pa), np.linalg.inv(Pb)
    P = np.linalg.inv(omega[:, None, None] * Ia + (1.0 - omega[:, None, None]) * Ib)
    return np.trace(P, axis1=1, axis2=2) if criterion == "trace" else np.linalg.det(P)


@SETTINGS
@given(joint_covariances(), st.sampled_from(["trace", "det"]), st.floats(0.0, 1.0))
def test_ci_is_consistent_for_correlated_pairs(dj, criterion: str, omega_any: float) -> None:
    d, joint = dj
    Pa, Pb = _blocks(joint, d, 2)
    rng = np.random.default_rng(0)
    xa, xb = rng.normal(size=d), rng.normal(size=d)
    mean, P, w = covariance_intersection(np.stack([xa, xb]), np.stack([Pa, Pb]), criterion)
    assert 0.0 <= w[0] <= 1.0 and w.sum() == pytest.approx(1.0)
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0.0
    _assert_consistent(P, w, np.stack([Pa, Pb]), joint)
    # Consistency holds for every omega, not only the optimal one.
    w_any = np.array([omega_any, 1.0 - omega_any])
    _, P_any = ci_fuse(np.stack([xa, xb]), np.stack([Pa, Pb]), w_any)
    _assert_consistent(P_any, w_any, np.stack([Pa, Pb]), joint)


@settings(derandomize=True, deadline=None, max_examples=40)
@given(joint_covariances(blocks=3), st.sampled_from(["trace", "det"]))
def test_ci_of_three_is_consistent(dj, criterion: str) -> None:
    d, joint = dj
    covs = _blocks(joint, d, 3)
    means = np.random.default_rng(1).normal(size=(3, d))
    mean, P, w = covariance_intersection(means, covs, criterion)
    assert (w >= 0).all() and w.sum() == pytest.approx(1.0)
    assert np.linalg.eigvalsh(P).min() > 0.0
    _assert_consistent(P, w, covs, joint)


def test_fused_estimate_satisfies_eq_12_and_13() -> None:
    rng = np.random.default_rng(2)
    A = rng.normal(size=(2, 6, 6))
    covs = A @ np.swapaxes(A, -1, -2) + np.eye(6)
    means = rng.normal(size=(2, 6))
    for criterion in ("trace", "det"):
        c, P, (w, w1) = covariance_intersection(means, covs, criterion)
        Ia, Ib = np.linalg.inv(covs[0]), np.linalg.inv(covs[1])
        np.testing.assert_allclose(np.linalg.inv(P), w * Ia + w1 * Ib, rtol=1e-9, atol=1e-12)  # eq. 12
        np.testing.assert_allclose(np.linalg.inv(P) @ c, w * Ia @ means[0] + w1 * Ib @ means[1], rtol=1e-9)
        assert 0.0 < w < 1.0


@pytest.mark.parametrize("criterion", ["trace", "det"])
def test_dominant_estimate_takes_all_the_weight(criterion: str) -> None:
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    Pb = A @ A.T + np.eye(6)
    Pa = 1e-4 * Pb
    xa, xb = rng.normal(size=6), rng.normal(size=6)
    x, P, omega = covariance_intersection_pairs(xa[None], Pa[None], xb[None], Pb[None], criterion)
    assert omega[0] == 1.0
    np.testing.assert_allclose(P[0], Pa, rtol=1e-9)
    np.testing.assert_allclose(x[0], xa, rtol=1e-9, atol=1e-12)
    x, P, omega = covariance_intersection_pairs(xb[None], Pb[None], xa[None], Pa[None], criterion)
    assert omega[0] == 0.0
    np.testing.assert_allclose(P[0], Pa, rtol=1e-9)
    # Among three, the dominant one takes (nearly) all the weight too.
    B = rng.normal(size=(6, 6))
    covs = np.stack([Pb, Pa, B @ B.T + np.eye(6)])
    _, P3, w3 = covariance_intersection(np.stack([xb, xa, xb]), covs, criterion)
    np.testing.assert_allclose(w3, [0.0, 1.0, 0.0], atol=1e-6)


@pytest.mark.parametrize("criterion", ["trace", "det"])
def test_optimum_beats_a_fine_grid(criterion: str) -> None:
    rng = np.random.default_rng(4)
    grid = np.linspace(0.0, 1.0, 20_001)
    for _ in range(10):
        d = int(rng.integers(2, 7))
        A, B = rng.normal(size=(d, d)), rng.normal(size=(d, d))
        Pa, Pb = A @ A.T + 0.1 * np.eye(d), B @ B.T + 0.1 * np.eye(d)
        _, P, omega = covariance_intersection_pairs(
            np.zeros((1, d)), Pa[None], np.zeros((1, d)), Pb[None], criterion
        )
        costs = _trace_cost(grid, Pa, Pb, criterion)
        best = costs.min()
        mine = np.trace(P[0]) if criterion == "trace" else np.linalg.det(P[0])
        assert mine <= best * (1 + 1e-12)
        np.testing.assert_allclose(mine, _trace_cost(omega, Pa, Pb, criterion)[0], rtol=1e-10)
        if 0 < grid[costs.argmin()] < 1:
            assert abs(omega[0] - grid[costs.argmin()]) < 2e-3
        # omega = 0 and 1 are on the grid: the fused cost is never larger than either input's.
        assert mine <= min(costs[0], costs[-1]) * (1 + 1e-12)


@pytest.mark.parametrize("criterion", ["trace", "det"])
def test_simplex_search_reduces_to_the_pairwise_result(criterion: str) -> None:
    rng = np.random.default_rng(5)
    for _ in range(8):
        A, B = rng.normal(size=(6, 6)), rng.normal(size=(6, 6))
        covs = np.stack([A @ A.T + 0.5 * np.eye(6), 3.0 * (B @ B.T + 0.5 * np.eye(6))])
        means = rng.normal(size=(2, 6))
        pair = covariance_intersection(means, covs, criterion, search="bisection")
        simplex = covariance_intersection(means, covs, criterion, search="simplex")
        np.testing.assert_allclose(simplex.weights, pair.weights, atol=1e-5)
        np.testing.assert_allclose(simplex.cov, pair.cov, rtol=1e-5, atol=1e-8 * np.abs(pair.cov).max())
        np.testing.assert_allclose(simplex.mean, pair.mean, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("criterion", ["trace", "det"])
def test_many_estimates_optimal_over_the_simplex(criterion: str) -> None:
    rng = np.random.default_rng(6)
    m, d = 4, 3
    A = rng.normal(size=(m, d, d))
    covs = A @ np.swapaxes(A, -1, -2) + 0.2 * np.eye(d)
    means = rng.normal(size=(m, d))
    _, P, w = covariance_intersection(means, covs, criterion)

    def cost(weights: np.ndarray) -> float:
        Pw = ci_fuse(means, covs, weights)[1]
        return float(np.trace(Pw) if criterion == "trace" else np.linalg.det(Pw))

    mine = np.trace(P) if criterion == "trace" else np.linalg.det(P)
    trials = rng.dirichlet(np.ones(m) * 0.5, size=3000)
    assert mine <= min(cost(t) for t in trials) * (1 + 1e-9)
    for k in range(m):  # and better than trusting any single estimate
        assert mine <= cost(np.eye(m)[k]) * (1 + 1e-9)


@pytest.mark.parametrize("criterion", ["trace", "det"])
def test_batched_pairs_equal_a_loop(criterion: str) -> None:
    rng = np.random.default_rng(7)
    n, d = 30, 6
    A, B = rng.normal(size=(n, d, d)), rng.normal(size=(n, d, d))
    Pa = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(d)
    Pb = (B @ np.swapaxes(B, -1, -2) + 0.1 * np.eye(d)) * rng.uniform(0.01, 100.0, size=(n, 1, 1))
    Pa[3] = 1e-5 * Pb[3]  # one pair at the boundary
    xa, xb = rng.normal(size=(n, d)), rng.normal(size=(n, d))
    x, P, omega = covariance_intersection_pairs(xa, Pa, xb, Pb, criterion)
    assert omega[3] == 1.0
    for i in range(n):
        mi, Pi, wi = covariance_intersection(np.stack([xa[i], xb[i]]), np.stack([Pa[i], Pb[i]]), criterion)
        np.testing.assert_allclose(x[i], mi, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(P[i], Pi, rtol=1e-12, atol=1e-15)
        assert wi[0] == omega[i]
    np.testing.assert_array_equal(P, np.swapaxes(P, -1, -2))
    assert np.linalg.eigvalsh(P).min() > 0.0


def test_equal_covariances_average_the_means() -> None:
    P = np.diag([4.0, 9.0])
    means = np.array([[0.0, 0.0], [2.0, 4.0]])
    mean, cov, w = covariance_intersection(means, np.stack([P, P]))
    np.testing.assert_allclose(w, [0.5, 0.5])
    np.testing.assert_allclose(mean, [1.0, 2.0])
    np.testing.assert_allclose(cov, P)
    one = covariance_intersection(means[:1], P[None])
    np.testing.assert_array_equal(one.mean, means[0])
    np.testing.assert_array_equal(one.weights, [1.0])


def test_equal_full_covariances_average_the_means_in_every_pair() -> None:
    # correlated 6 x 6 covariances: an LU solve of La^-1 Lb (pivoting rows where a factor's entry below
    # the diagonal is larger than the diagonal) left lam = 1 +- 1e-16, and omega went to 0 or 1 at
    # random; the triangular solve gives La^-1 La = I exactly, so omega is the documented 1/2
    rng = np.random.default_rng(4)
    A = rng.normal(size=(200, 6, 6))
    P = A @ np.swapaxes(A, 1, 2) + 0.05 * np.eye(6)
    xa, xb = rng.normal(size=(200, 6)), rng.normal(size=(200, 6))
    for criterion in ("trace", "det"):
        x, cov, omega = covariance_intersection_pairs(xa, P, xb, P, criterion)
        np.testing.assert_array_equal(omega, 0.5)
        np.testing.assert_allclose(x, 0.5 * (xa + xb), atol=1e-9)
        np.testing.assert_allclose(cov, P, rtol=1e-9, atol=1e-12)


def test_bad_input_is_refused() -> None:
    P = np.stack([np.eye(2), np.eye(2)])
    x = np.zeros((2, 2))
    with pytest.raises(ValueError, match="criterion='max'"):
        covariance_intersection(x, P, "max")
    with pytest.raises(ValueError, match=r"covs has shape \(2, 3, 3\)"):
        covariance_intersection(x, np.stack([np.eye(3), np.eye(3)]))
    with pytest.raises(ValueError, match=r"covs\[1\] is not positive definite"):
        covariance_intersection(x, np.stack([np.eye(2), -np.eye(2)]))
    with pytest.raises(ValueError, match=r"covs\[0\] is not symmetric"):
        covariance_intersection(x, np.stack([[[1.0, 0.5], [0.0, 1.0]], np.eye(2)]))
    with pytest.raises(ValueError, match=r"means\[0\] holds a non-finite"):
        covariance_intersection(np.array([[np.nan, 0.0], [0.0, 0.0]]), P)
    with pytest.raises(ValueError, match="search='bisection' fuses exactly 2"):
        covariance_intersection(np.zeros((3, 2)), np.stack([np.eye(2)] * 3), search="bisection")
    with pytest.raises(ValueError, match="weights="):
        ci_fuse(x, P, [0.7, 0.7])
    with pytest.raises(ValueError, match=r"Pb\[0\] is not positive definite"):
        covariance_intersection_pairs(x[:1], P[:1], x[:1], np.zeros((1, 2, 2)))
    with pytest.raises(ValueError, match="xa has shape"):
        covariance_intersection_pairs(x, P, x[:1], P[:1])
