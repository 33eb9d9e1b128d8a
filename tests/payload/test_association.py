"""Tests of gating and global-nearest-neighbour assignment (payload.tracking.association)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.stats import chi2

from payload.tracking.association import (
    _PATTERNS,
    DENSE_PAIR_LIMIT,
    _grid_candidates,
    assign,
    associate,
    candidate_pairs,
    gate,
    gate_threshold,
    lambda_max_2x2,
    mahalanobis2_2x2,
    position_covariances,
)


def _random_spd(rng: np.random.Generator, n: int, lo: float = 1.0, hi: float = 30.0) -> np.ndarray:
    A = rng.normal(size=(n, 2, 2)) * np.sqrt(hi)
    return A @ np.swapaxes(A, 1, 2) + lo * np.eye(2)


def test_gate_threshold_is_the_chi_square_quantile():
    for p in (0.9, 0.99, 0.997):
        assert gate_threshold(p) == pytest.approx(chi2.ppf(p, 2), rel=1e-12)
        assert gate_threshold(p, 4) == pytest.approx(chi2.ppf(p, 4), rel=1e-12)


@pytest.mark.parametrize("p", [0.0, 1.0, -0.1, 1.5, float("nan")])
def test_gate_threshold_refuses_bad_probability(p):
    with pytest.raises(ValueError, match="probability"):
        gate_threshold(p)


def test_closed_forms_match_numpy():
    rng = np.random.default_rng(1)
    S = _random_spd(rng, 200)
    v = rng.normal(size=(200, 2)) * 5
    ref = np.einsum("ni,nij,nj->n", v, np.linalg.inv(S), v)
    np.testing.assert_allclose(mahalanobis2_2x2(v, S), ref, rtol=1e-10)
    np.testing.assert_allclose(lambda_max_2x2(S), np.linalg.eigvalsh(S)[:, -1], rtol=1e-10)
    P = rng.normal(size=(5, 6, 6))
    np.testing.assert_array_equal(position_covariances(P), P[:, [0, 3]][:, :, [0, 3]])


def _pairs_scene(n: int, k: int, scene: str) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(n)
    tp = rng.uniform(0, 1000, (n, 2))
    zp = rng.uniform(0, 1000, (k, 2))
    r = rng.uniform(0, 40, n)
    s = rng.uniform(0, 40, k)
    if scene == "clustered":  # most measurements in a few cells, on cell borders too
        zp[: k // 2] = np.round(rng.normal(500, 30, (k // 2, 2)) / 40) * 40
    elif scene == "one_wide":  # one track's radius makes the grid's cells hold everything
        r[0] = 2000.0
    elif scene == "far_apart":  # a grid too fine for the extent: cell keys would overflow
        tp[0] = (1e12, -1e12)
        r[:] = 1e-3
    return tp, r, zp, s


@pytest.mark.parametrize("n,k,scene", [
    (30, 40, "uniform"),  # all pairs at once
    (400, 500, "uniform"),  # the grid
    (400, 500, "clustered"),  # the grid
    (400, 500, "one_wide"),  # the k-d tree: too many grid candidates
    (400, 500, "far_apart"),  # the k-d tree: too many cells
])
def test_candidate_pairs_equal_brute_force(n, k, scene):
    tp, r, zp, s = _pairs_scene(n, k, scene)
    if n * k > DENSE_PAIR_LIMIT:  # the path the case is for
        assert (_grid_candidates(tp, r, zp, s) is None) == (scene in ("one_wide", "far_apart"))
    ti, mj = candidate_pairs(tp, r, zp, s)
    d2 = np.sum((tp[:, None] - zp[None]) ** 2, axis=-1)
    bt, bm = np.nonzero(d2 <= r[:, None] ** 2 + s[None] ** 2)
    assert ti.size > 0
    np.testing.assert_array_equal(ti, bt)
    np.testing.assert_array_equal(mj, bm)


@pytest.mark.parametrize("n,k", [(20, 25), (300, 350)])
def test_gate_keeps_exactly_the_pairs_inside_the_chi_square_gate(n, k):
    rng = np.random.default_rng(7 + n)
    tp = rng.uniform(0, 600, (n, 2))
    C = _random_spd(rng, n, hi=40.0)
    zp = rng.uniform(0, 600, (k, 2))
    R = _random_spd(rng, k, hi=20.0)
    thr = gate_threshold(0.997)
    g = gate(tp, C, zp, R, thr)
    # brute force on all pairs
    v = zp[None, :, :] - tp[:, None, :]
    S = C[:, None] + R[None, :]
    d2 = np.einsum("nki,nkij,nkj->nk", v, np.linalg.inv(S), v)
    bt, bm = np.nonzero(d2 <= thr)
    assert bt.size > 0
    got = sorted(zip(g.track_idx.tolist(), g.meas_idx.tolist(), strict=True))
    assert got == sorted(zip(bt.tolist(), bm.tolist(), strict=True))
    np.testing.assert_allclose(g.d2, d2[g.track_idx, g.meas_idx], rtol=1e-10)


def test_gate_excludes_far_measurements():
    tp = np.array([[0.0, 0.0]])
    C = np.eye(2)[None] * 4.0
    R = np.tile(np.eye(2) * 5.0, (3, 1, 1))
    # S = 9 I: d^2 = |v|^2 / 9; the gate (11.6) admits |v| < 10.2 m
    zp = np.array([[3.0, 0.0], [0.0, 10.0], [0.0, 10.5]])
    a = associate(tp, C, zp, R, gate_threshold(0.997))
    assert a.meas_idx.tolist() == [0]
    assert a.unmatched_measurements.tolist() == [1, 2]
    assert np.isfinite(a.meas_min_d2[1]) and np.isinf(a.meas_min_d2[2])


def _brute_gnn(n, k, ti, mj, cost, miss):
    """Exhaustive GNN: minimum of sum(cost) + miss * unmatched tracks over all valid matchings."""
    allowed = {(int(t), int(m)): float(c) for t, m, c in zip(ti, mj, cost, strict=True)}
    best = (float("inf"), None)
    options = [[None] + [m for m in range(k) if (t, m) in allowed] for t in range(n)]
    for choice in itertools.product(*options):
        used = [m for m in choice if m is not None]
        if len(used) != len(set(used)):
            continue
        total = sum(miss if m is None else allowed[(t, m)] for t, m in enumerate(choice))
        if total < best[0] - 1e-12:
            best = (total, choice)
    return best


def test_assign_is_optimal_on_random_small_problems():
    rng = np.random.default_rng(3)
    for _ in range(60):
        n, k = int(rng.integers(1, 6)), int(rng.integers(1, 6))
        mask = rng.random((n, k)) < 0.5
        ti, mj = np.nonzero(mask)
        cost = rng.uniform(0, 12, ti.size)
        miss = 10.0
        a = assign(n, k, ti, mj, cost, miss)
        total = a.cost.sum() + miss * a.unmatched_tracks.size
        best, _ = _brute_gnn(n, k, ti, mj, cost, miss)
        assert total == pytest.approx(best)
        assert len(set(a.meas_idx.tolist())) == a.meas_idx.size  # one track per measurement
        assert sorted(a.track_idx.tolist() + a.unmatched_tracks.tolist()) == list(range(n))
        assert sorted(a.meas_idx.tolist() + a.unmatched_measurements.tolist()) == list(range(k))


def _first_cheapest_of_the_209(n, k, ti, mj, cost, miss):
    """The matching the padded 4 x 4 enumeration takes for one component: the first cheapest of the
    209 partial matchings of 4 rows, in itertools.product order (4 = missed)."""
    D = np.full((4, 5), np.inf)
    D[:, 4] = [miss if r < n else 0.0 for r in range(4)]
    D[ti, mj] = cost
    totals = [sum(D[r, c] for r, c in enumerate(p)) for p in _PATTERNS.tolist()]
    best = _PATTERNS[int(np.argmin(totals))]
    return sorted((r, int(c)) for r, c in enumerate(best[:n]) if c < 4)


def test_small_components_take_the_first_cheapest_matching_as_the_padded_enumeration_did():
    # whole-number costs make ties common: a component's matching must be the one the 4 x 4
    # enumeration of all 209 patterns took, whatever the size its own patterns are enumerated at
    rng = np.random.default_rng(5)
    sizes = set()
    for _ in range(600):
        n, k = int(rng.integers(2, 5)), int(rng.integers(2, 5))
        ti, mj = np.nonzero(rng.random((n, k)) < 0.6)
        graph = coo_matrix((np.ones(ti.size), (ti, mj + n)), shape=(n + k,) * 2)
        if connected_components(graph, directed=False)[0] != 1:
            continue  # several components (each of its own path); one holding every row and column
        cost = rng.integers(0, 3, ti.size).astype(float) * 2.0
        a = assign(n, k, ti, mj, cost, miss_cost=6.0)
        assert sorted(zip(a.track_idx.tolist(), a.meas_idx.tolist(), strict=True)) == \
            _first_cheapest_of_the_209(n, k, ti, mj, cost, 6.0)
        sizes.add((n, k))
    assert len(sizes) == 9  # every size from 2 x 2 to 4 x 4


def test_assign_many_components_matches_brute_force_per_component():
    # 40 independent 3x3 blocks side by side: one large sparse problem, solved per component.
    rng = np.random.default_rng(11)
    blocks, ti, mj, cost, expected = 40, [], [], [], 0.0
    for b in range(blocks):
        bt, bm = np.nonzero(rng.random((3, 3)) < 0.6)
        c = rng.uniform(0, 12, bt.size)
        expected += _brute_gnn(3, 3, bt, bm, c, 10.0)[0]
        ti.append(bt + 3 * b)
        mj.append(bm + 3 * b)
        cost.append(c)
    a = assign(3 * blocks, 3 * blocks, np.concatenate(ti), np.concatenate(mj), np.concatenate(cost), 10.0)
    assert a.cost.sum() + 10.0 * a.unmatched_tracks.size == pytest.approx(expected)


def test_assign_large_components_match_brute_force():
    # components beyond the enumerated size (5 x 6, dense) go to linear_sum_assignment; mixed with stars,
    # lone pairs and small components in one problem
    rng = np.random.default_rng(12)
    for _ in range(5):
        bt, bm = np.nonzero(rng.random((5, 6)) < 0.85)
        bc = rng.uniform(0, 12, bt.size)
        expected = _brute_gnn(5, 6, bt, bm, bc, 10.0)[0]
        # plus a lone pair, a star and a 2 x 2 block, offset so they are separate components
        extra_t = np.array([5, 6, 6, 7, 7, 8, 8])
        extra_m = np.array([6, 7, 8, 9, 10, 9, 10])
        extra_c = np.array([1.0, 2.0, 0.5, 1.0, 4.0, 3.0, 1.5])
        expected += 1.0 + 0.5 + min(1.0 + 1.5, 4.0 + 3.0)
        a = assign(9, 11, np.r_[bt, extra_t], np.r_[bm, extra_m], np.r_[bc, extra_c], 10.0)
        assert a.cost.sum() + 10.0 * a.unmatched_tracks.size == pytest.approx(expected)
        assert len(set(a.meas_idx.tolist())) == a.meas_idx.size


def test_crossing_targets_are_assigned_to_the_right_measurements():
    # Two tracks crossing: at the crossing scan their predictions are 4 m apart, and each measurement
    # lies nearer its own track; nearest-neighbour per measurement would be ambiguous, GNN is not.
    tp = np.array([[0.0, 0.0], [4.0, 0.0]])
    C = np.tile(np.diag([4.0, 4.0]), (2, 1, 1))
    zp = np.array([[4.8, 0.5], [0.6, -0.4]])  # measurement 0 belongs to track 1, 1 to track 0
    R = np.tile(np.eye(2) * 9.0, (2, 1, 1))
    a = associate(tp, C, zp, R, gate_threshold(0.997))
    assert dict(zip(a.track_idx.tolist(), a.meas_idx.tolist(), strict=True)) == {0: 1, 1: 0}


def test_close_targets_prefer_the_joint_assignment_over_greedy():
    # Greedy (track 0 takes its nearest, measurement 0) would leave track 1 without a measurement;
    # the joint optimum gives track 0 measurement 1 and track 1 measurement 0.
    tp = np.array([[0.0, 0.0], [6.0, 0.0]])
    C = np.tile(np.eye(2), (2, 1, 1))
    R = np.tile(np.eye(2) * 2.0, (2, 1, 1))  # S = 3 I; gate |v| < 5.9 m
    zp = np.array([[2.0, 0.0], [-3.0, 0.0]])
    a = associate(tp, C, zp, R, gate_threshold(0.997))
    assert dict(zip(a.track_idx.tolist(), a.meas_idx.tolist(), strict=True)) == {0: 1, 1: 0}
    assert a.unmatched_tracks.size == 0 and a.unmatched_measurements.size == 0


def test_associate_recovers_truth_on_a_dense_random_scene():
    rng = np.random.default_rng(5)
    n = 800
    truth = rng.uniform(0, 3000, (n, 2))
    C = np.tile(np.eye(2) * 4.0, (n, 1, 1))
    tp = truth + rng.normal(size=(n, 2)) * 2.0
    R = np.tile(np.eye(2) * 9.0, (n, 1, 1))
    zp = truth + rng.normal(size=(n, 2)) * 3.0
    perm = rng.permutation(n)
    a = associate(tp, C, zp[perm], R[perm], gate_threshold(0.997))
    right = perm[a.meas_idx] == a.track_idx
    assert right.mean() > 0.99
    assert a.track_idx.size > 0.98 * n


def test_empty_inputs():
    a = associate(np.empty((0, 2)), np.empty((0, 2, 2)), np.zeros((3, 2)), np.tile(np.eye(2), (3, 1, 1)), 9.0)
    assert a.track_idx.size == 0 and a.unmatched_measurements.tolist() == [0, 1, 2]
    a = associate(np.zeros((2, 2)), np.tile(np.eye(2), (2, 1, 1)), np.empty((0, 2)), np.empty((0, 2, 2)), 9.0)
    assert a.unmatched_tracks.tolist() == [0, 1] and a.meas_min_d2.shape == (0,)
