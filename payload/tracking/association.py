"""Data association of tracks and measurements on the ground plane: gating and global nearest neighbour.

Three stages, each vectorised over all tracks and measurements (no Python loop over tracks):

1. **Coarse spatial pre-gate** (:func:`candidate_pairs`). ``d^2 = nu^T S^-1 nu >= |nu|^2 / lambda_max(S)``
   and ``lambda_max(S) <= lambda_max(H P H^T) + lambda_max(R)``, so a pair farther apart than
   ``sqrt(gamma (lambda_max(HPH^T)_i + lambda_max(R)_j))`` cannot pass the gate. A uniform grid of
   cells as wide as the largest such radius B holds every measurement; a track's partners lie in the
   3 x 3 cells around its own, found for all tracks at once by sorting the measurements by cell and
   one ``searchsorted`` per row of three cells (no Python loop); a cheap Euclidean test drops most of
   the candidates and only the survivors get a Mahalanobis distance. When one wide radius would make
   the cells hold too many candidates (more than ``GRID_CANDIDATES_PER_ITEM`` per track and
   measurement), a k-d tree (``scipy.spatial.cKDTree``) with each track's own radius is used instead.
   Small problems test all n x k pairs at once.
2. **Chi-square gate** (:func:`gate`): ``d^2 = nu^T S^-1 nu <= gamma`` with ``S = H P H^T + R`` and
   ``gamma`` the chi-square quantile of 2 degrees of freedom (:func:`gate_threshold`;
   Bar-Shalom, Li, Kirubarajan 2001, Sec. 5.4.3; Blackman & Popoli 1999, Sec. 6.3).
3. **Assignment** (:func:`assign`): global nearest neighbour, i.e. the assignment of at most one
   measurement per track and one track per measurement minimising the summed cost, where a track left
   unassigned costs ``miss_cost`` (the gate by default, so every gated pair is worth taking on its own).
   The gated pairs form a sparse bipartite graph; it is split into connected components
   (``scipy.sparse.csgraph.connected_components``): a component with one track or one measurement is
   solved by a vectorised minimum, those of at most 4 tracks and 4 measurements by enumerating their
   partial matchings (all components of one size at once: 7 matchings for 2 x 2, 209 for 4 x 4), the
   others by
   ``scipy.optimize.linear_sum_assignment`` on their own dense matrix augmented with one "missed"
   column per track (Blackman & Popoli 1999, Sec. 6.5).

Pure array code: no I/O, no clock.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = [
    "Assignment",
    "Association",
    "GatedPairs",
    "assign",
    "associate",
    "candidate_pairs",
    "gate",
    "gate_threshold",
    "lambda_max_2x2",
    "mahalanobis2_2x2",
    "position_covariances",
]

POSITION_INDEX = (0, 3)  # x, y in the state [x, vx, ax, y, vy, ay]
DENSE_PAIR_LIMIT = 20_000  # below n * k pairs, test all pairs without a grid or a k-d tree
GRID_CANDIDATES_PER_ITEM = 16  # above this many grid candidates per track and measurement: the k-d tree
GRID_MAX_CELLS = 2**24  # cells along an axis at most (else the k-d tree)
_ROW_OFFSETS = np.array([-1, 0, 1])  # the rows of cells around a track's (module doc, stage 1)
_SMALL = 4  # components of at most 4 tracks and 4 measurements are solved by enumeration, all at once


def _partial_matchings(n: int) -> np.ndarray:
    """(p, n) every assignment of n rows to distinct columns 0..n-1 or to n ("missed", repeatable)."""
    out = [c for c in itertools.product(range(n + 1), repeat=n)
           if len([x for x in c if x < n]) == len({x for x in c if x < n})]
    return np.array(out, dtype=np.int64)


_PATTERNS = _partial_matchings(_SMALL)  # 209 patterns for 4


@functools.cache
def _fitting_patterns(nr: int, nc: int) -> np.ndarray:
    """(p, nr) the partial matchings of an nr x nc component (nr, nc <= _SMALL), "missed" = nc: those of
    _PATTERNS that leave rows nr.. missed and use no column from nc on, in _PATTERNS' order, so that
    the first cheapest is the one the padded 4 x 4 enumeration took (2 x 2: 7 patterns, not 209)."""
    rows, tail = _PATTERNS[:, :nr], _PATTERNS[:, nr:]
    fits = (tail == _SMALL).all(axis=1) & ((rows < nc) | (rows == _SMALL)).all(axis=1)
    out = rows[fits].copy()
    out[out == _SMALL] = nc
    out.setflags(write=False)
    return out


def gate_threshold(probability: float = 0.997, dof: int = 2) -> float:
    """The chi-square quantile gamma with P(chi2_dof <= gamma) = probability (the gate of d^2).

    For 2 degrees of freedom it is ``-2 ln(1 - probability)`` (11.62 at 0.997).
    """
    if not (isinstance(probability, float | int) and 0.0 < probability < 1.0):
        raise ValueError(f"probability={probability!r}: must be a number in (0, 1)")
    if isinstance(dof, bool) or not isinstance(dof, int) or dof < 1:
        raise ValueError(f"dof={dof!r}: must be an integer >= 1")
    if dof == 2:
        return float(-2.0 * np.log1p(-probability))
    from scipy.stats import chi2

    return float(chi2.ppf(probability, dof))


def position_covariances(P: np.ndarray) -> np.ndarray:
    """``H P H^T`` for H of eq. 4: the (n, 2, 2) position block of (n, 6, 6) covariances."""
    i, j = POSITION_INDEX
    out = np.empty(P.shape[:-2] + (2, 2))
    out[..., 0, 0] = P[..., i, i]
    out[..., 0, 1] = P[..., i, j]
    out[..., 1, 0] = P[..., j, i]
    out[..., 1, 1] = P[..., j, j]
    return out


def lambda_max_2x2(S: np.ndarray) -> np.ndarray:
    """Largest eigenvalue of symmetric (..., 2, 2) matrices: ``(a + c)/2 + sqrt(((a - c)/2)^2 + b^2)``."""
    a, b, c = S[..., 0, 0], S[..., 0, 1], S[..., 1, 1]
    return 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b)


def mahalanobis2_2x2(v: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``v^T S^-1 v`` for (..., 2) vectors and symmetric positive definite (..., 2, 2) matrices, closed form.

    ``(s11 v0^2 - 2 s01 v0 v1 + s00 v1^2) / det S``; the callers guarantee ``S`` positive definite
    (a sum of a track's predicted position covariance and a validated measurement covariance).
    """
    a, b, c = S[..., 0, 0], S[..., 0, 1], S[..., 1, 1]
    v0, v1 = v[..., 0], v[..., 1]
    return (c * v0 * v0 - 2.0 * b * v0 * v1 + a * v1 * v1) / (a * c - b * b)


def candidate_pairs(
    track_pos: np.ndarray, track_radius: np.ndarray, meas_pos: np.ndarray, meas_radius: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (track i, measurement j) with ``|p_i - z_j| <= sqrt(r_i^2 + s_j^2)``, the coarse pre-gate.

    Args:
        track_pos: (n, 2) positions. track_radius: (n,) radii r_i >= 0.
        meas_pos: (k, 2) positions. meas_radius: (k,) radii s_j >= 0.

    Returns:
        ``(track_idx, meas_idx)``, (p,) int64 each, sorted by track then measurement.
    """
    n, k = track_pos.shape[0], meas_pos.shape[0]
    if n == 0 or k == 0:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    if n * k <= DENSE_PAIR_LIMIT:
        d2 = np.sum((track_pos[:, None, :] - meas_pos[None, :, :]) ** 2, axis=-1)
        ti, mj = np.nonzero(d2 <= track_radius[:, None] ** 2 + meas_radius[None, :] ** 2)
        return ti.astype(np.int64), mj.astype(np.int64)
    pairs = _grid_candidates(track_pos, track_radius, meas_pos, meas_radius)
    if pairs is None:
        pairs = _tree_candidates(track_pos, track_radius, meas_pos, meas_radius)
    ti, mj = pairs
    d2 = np.sum((track_pos[ti] - meas_pos[mj]) ** 2, axis=-1)
    keep = d2 <= track_radius[ti] ** 2 + meas_radius[mj] ** 2
    ti, mj = ti[keep], mj[keep]
    order = np.lexsort((mj, ti))
    return ti[order], mj[order]


def _grid_candidates(
    track_pos: np.ndarray, track_radius: np.ndarray, meas_pos: np.ndarray, meas_radius: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """Every (track, measurement) in adjacent cells of a grid of width ``B = sqrt(r_max^2 + s_max^2)``
    (module doc, stage 1): a superset of the pairs within ``sqrt(r_i^2 + s_j^2) <= B``. None when the
    cells would hold more than ``GRID_CANDIDATES_PER_ITEM`` candidates per item, or the grid more than
    ``GRID_MAX_CELLS`` along an axis."""
    n, k = track_pos.shape[0], meas_pos.shape[0]
    width = float(np.sqrt(np.max(track_radius) ** 2 + np.max(meas_radius) ** 2))
    if not width > 0.0:
        return None
    low = np.minimum(track_pos.min(axis=0), meas_pos.min(axis=0))
    high = np.maximum(track_pos.max(axis=0), meas_pos.max(axis=0))
    if float(np.max(high - low)) / width > GRID_MAX_CELLS:  # cell keys must fit an int64
        return None
    m_cell = np.floor((meas_pos - low) / width).astype(np.int64)
    t_cell = np.floor((track_pos - low) / width).astype(np.int64)
    cols = int(max(m_cell[:, 0].max(), t_cell[:, 0].max())) + 3  # a margin column on either side
    m_key = (m_cell[:, 1] + 1) * cols + m_cell[:, 0] + 1
    by_key = np.argsort(m_key, kind="stable")
    sorted_key = m_key[by_key]
    # the three cells of a row around a track are consecutive keys: one range [first, first + 3) a row
    first = ((t_cell[:, 1] + 1) * cols + t_cell[:, 0])[:, None] + cols * _ROW_OFFSETS[None, :]
    start = np.searchsorted(sorted_key, first.ravel(), side="left")
    count = np.searchsorted(sorted_key, first.ravel() + 3, side="left") - start
    total = int(count.sum())
    if total > GRID_CANDIDATES_PER_ITEM * (n + k):
        return None
    ti = np.repeat(np.repeat(np.arange(n, dtype=np.int64), _ROW_OFFSETS.size), count)
    offset = np.repeat(start - (np.cumsum(count) - count), count)  # position in range = index - offset
    mj = by_key[offset + np.arange(total, dtype=np.int64)]
    return ti, mj


def _tree_candidates(
    track_pos: np.ndarray, track_radius: np.ndarray, meas_pos: np.ndarray, meas_radius: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Every (track, measurement) within ``sqrt(r_i^2 + s_max^2)`` of each other: a k-d tree's ball
    query with each track's own bounding radius (module doc, stage 1)."""
    n = track_pos.shape[0]
    tree = cKDTree(meas_pos)
    s_max2 = float(np.max(meas_radius)) ** 2
    lists = tree.query_ball_point(track_pos, np.sqrt(track_radius**2 + s_max2), return_sorted=False)
    counts = np.fromiter((len(a) for a in lists), dtype=np.int64, count=n)
    total = int(counts.sum())
    mj = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64, count=total)
    return np.repeat(np.arange(n, dtype=np.int64), counts), mj


@dataclass(frozen=True)
class GatedPairs:
    """The (p,) pairs that pass the chi-square gate, with their squared Mahalanobis distance ``d2``."""

    track_idx: np.ndarray
    meas_idx: np.ndarray
    d2: np.ndarray


def gate(
    track_pos: np.ndarray,
    track_cov: np.ndarray,
    meas_pos: np.ndarray,
    meas_cov: np.ndarray,
    threshold: float,
) -> GatedPairs:
    """All pairs with ``d^2 = nu^T (C_i + R_j)^-1 nu <= threshold``, ``nu = z_j - p_i`` (stages 1-2).

    Args:
        track_pos: (n, 2) predicted positions ``H x^-``.
        track_cov: (n, 2, 2) their covariances ``H P^- H^T``.
        meas_pos: (k, 2) measured positions z.
        meas_cov: (k, 2, 2) measurement covariances R (positive definite).
        threshold: the gate gamma on d^2 (:func:`gate_threshold`).
    """
    r = np.sqrt(threshold * lambda_max_2x2(track_cov))
    s = np.sqrt(threshold * lambda_max_2x2(meas_cov))
    ti, mj = candidate_pairs(track_pos, r, meas_pos, s)
    if ti.size == 0:
        return GatedPairs(ti, mj, np.empty(0))
    d2 = mahalanobis2_2x2(meas_pos[mj] - track_pos[ti], track_cov[ti] + meas_cov[mj])
    keep = d2 <= threshold
    return GatedPairs(ti[keep], mj[keep], d2[keep])


@dataclass(frozen=True)
class Assignment:
    """Result of :func:`assign`: matched ``(track_idx, meas_idx)`` pairs (sorted by track) with their cost,
    and the unmatched tracks and measurements (sorted)."""

    track_idx: np.ndarray
    meas_idx: np.ndarray
    cost: np.ndarray
    unmatched_tracks: np.ndarray
    unmatched_measurements: np.ndarray


def assign(
    n_tracks: int,
    n_meas: int,
    track_idx: np.ndarray,
    meas_idx: np.ndarray,
    cost: np.ndarray,
    miss_cost: float,
) -> Assignment:
    """Global nearest neighbour on a sparse set of allowed pairs (module doc, stage 3).

    Minimises ``sum(cost of matched pairs) + miss_cost * (number of unmatched tracks)`` with at most
    one measurement per track and one track per measurement; only the listed pairs may match, and a
    pair costing ``miss_cost`` or more is never taken.

    Args:
        n_tracks, n_meas: the sizes of the two sides.
        track_idx, meas_idx: (p,) the allowed pairs (no duplicates).
        cost: (p,) finite costs of the pairs.
        miss_cost: cost of leaving a track unassigned.
    """
    track_idx = np.asarray(track_idx, dtype=np.int64)
    meas_idx = np.asarray(meas_idx, dtype=np.int64)
    cost = np.asarray(cost, dtype=float)
    keep = cost < miss_cost
    ti, mj, c = track_idx[keep], meas_idx[keep], cost[keep]
    if ti.size == 0:
        return _assignment(n_tracks, n_meas, ti, mj, c)

    # Pairs alone in their row and column are matched as they are; the rest is split into the connected
    # components of its bipartite graph (tracks are nodes 0..n-1, measurements n..n+k-1).
    deg_t = np.bincount(ti, minlength=n_tracks)
    deg_m = np.bincount(mj, minlength=n_meas)
    alone = (deg_t[ti] == 1) & (deg_m[mj] == 1)
    out_t, out_m, out_c = [ti[alone]], [mj[alone]], [c[alone]]
    if alone.all():
        return _assignment(n_tracks, n_meas, ti, mj, c)
    ti, mj, c = ti[~alone], mj[~alone], c[~alone]
    nodes = n_tracks + n_meas
    graph = coo_matrix((np.ones(ti.size), (ti, mj + n_tracks)), shape=(nodes, nodes))
    _, label = connected_components(graph, directed=False)
    comp = label[ti]
    n_t = np.bincount(label[:n_tracks][np.bincount(ti, minlength=n_tracks) > 0], minlength=label.max() + 1)
    n_m = np.bincount(label[n_tracks:][np.bincount(mj, minlength=n_meas) > 0], minlength=label.max() + 1)

    # Stars (one track or one measurement): the cheapest pair of the component.
    star = (n_t[comp] == 1) | (n_m[comp] == 1)
    order = np.lexsort((c, comp))
    first = np.ones(order.size, dtype=bool)
    first[1:] = comp[order][1:] != comp[order][:-1]
    pick = order[first & star[order]]
    out_t.append(ti[pick])
    out_m.append(mj[pick])
    out_c.append(c[pick])

    # General components: an assignment problem each, with a "missed" column per track. Local row and
    # column numbers of every pair are computed for all components at once.
    general = order[~star[order]]  # sorted by component
    if general.size:
        g_comp, g_t, g_m, g_c = comp[general], ti[general], mj[general], c[general]
        rows, r_inv = np.unique(g_comp * n_tracks + g_t, return_inverse=True)
        cols, c_inv = np.unique(g_comp * n_meas + g_m, return_inverse=True)
        r_comp, c_comp = rows // n_tracks, cols // n_meas
        comps = np.unique(g_comp)
        r_start = np.searchsorted(r_comp, comps)
        c_start = np.searchsorted(c_comp, comps)
        p_start = np.searchsorted(g_comp, comps)
        r_end = np.r_[r_start[1:], rows.size]
        c_end = np.r_[c_start[1:], cols.size]
        p_end = np.r_[p_start[1:], general.size]
        rows, cols = rows % n_tracks, cols % n_meas
        nr_all, nc_all = r_end - r_start, c_end - c_start
        small = (nr_all <= _SMALL) & (nc_all <= _SMALL)
        if small.any():
            # the small components grouped by size (nr, nc), each group's costs in a (K, nr, nc + 1) array
            # whose last column is "missed"; the group's partial matchings (_fitting_patterns) enumerated
            # at once, the cheapest taken per component
            pair_q = np.repeat(np.arange(comps.size), p_end - p_start)  # component of each general pair
            pair_r = r_inv - r_start[pair_q]  # local row and column of each general pair
            pair_c = c_inv - c_start[pair_q]
            size = nr_all * (_SMALL + 1) + nc_all
            for key in np.unique(size[small]).tolist():
                nr, nc = divmod(key, _SMALL + 1)
                q_group = np.flatnonzero(small & (size == key))
                K = q_group.size
                D = np.full((K, nr, nc + 1), np.inf)
                D[:, :, nc] = miss_cost
                k_of = np.full(comps.size, -1)
                k_of[q_group] = np.arange(K)
                sel = k_of[pair_q] >= 0
                D[k_of[pair_q[sel]], pair_r[sel], pair_c[sel]] = g_c[sel]
                patterns = _fitting_patterns(nr, nc)
                total = D[:, np.arange(nr)[None, :], patterns].sum(axis=-1)  # (K, patterns)
                best = patterns[np.argmin(total, axis=1)]  # (K, nr) column per row, nc = missed
                kk, rr = np.nonzero(best < nc)
                cc = best[kk, rr]
                out_t.append(rows[r_start[q_group[kk]] + rr])
                out_m.append(cols[c_start[q_group[kk]] + cc])
                out_c.append(D[kk, rr, cc])
        for q in np.flatnonzero(~small):
            r0, r1, c0, c1, p0, p1 = r_start[q], r_end[q], c_start[q], c_end[q], p_start[q], p_end[q]
            nr, nc = r1 - r0, c1 - c0
            M = np.full((nr, nc + nr), np.inf)
            M[r_inv[p0:p1] - r0, c_inv[p0:p1] - c0] = g_c[p0:p1]
            M[np.arange(nr), nc + np.arange(nr)] = miss_cost
            rr, cc = linear_sum_assignment(M)
            real = cc < nc
            rr, cc = rr[real], cc[real]
            out_t.append(rows[r0 + rr])
            out_m.append(cols[c0 + cc])
            out_c.append(M[rr, cc])
    ti_m, mj_m, c_m = np.concatenate(out_t), np.concatenate(out_m), np.concatenate(out_c)
    return _assignment(n_tracks, n_meas, ti_m, mj_m, c_m)


def _assignment(n_tracks: int, n_meas: int, ti: np.ndarray, mj: np.ndarray, c: np.ndarray) -> Assignment:
    order = np.argsort(ti, kind="stable")
    ti, mj, c = ti[order], mj[order], c[order]
    t_free = np.ones(n_tracks, dtype=bool)
    t_free[ti] = False
    m_free = np.ones(n_meas, dtype=bool)
    m_free[mj] = False
    return Assignment(ti, mj, c, np.flatnonzero(t_free), np.flatnonzero(m_free))


@dataclass(frozen=True)
class Association:
    """Result of :func:`associate`.

    ``track_idx``, ``meas_idx``, ``d2``: (p,) matched pairs (sorted by track) and their squared
    Mahalanobis distance; ``unmatched_tracks``, ``unmatched_measurements``: sorted indices;
    ``meas_min_d2``: (k,) for each measurement the smallest d^2 to any track whose gate it is in
    (``inf`` when in none), which the tracker uses to keep measurements of tracked targets from
    starting new tracks.
    """

    track_idx: np.ndarray
    meas_idx: np.ndarray
    d2: np.ndarray
    unmatched_tracks: np.ndarray
    unmatched_measurements: np.ndarray
    meas_min_d2: np.ndarray


def associate(
    track_pos: np.ndarray,
    track_cov: np.ndarray,
    meas_pos: np.ndarray,
    meas_cov: np.ndarray,
    threshold: float,
) -> Association:
    """Gate (chi-square on d^2) then assign (GNN, cost d^2, a missed track costing the gate).

    Args:
        track_pos: (n, 2) predicted positions. track_cov: (n, 2, 2) their covariances H P^- H^T.
        meas_pos: (k, 2) measured positions. meas_cov: (k, 2, 2) their covariances R.
        threshold: gate gamma on d^2 (:func:`gate_threshold`).
    """
    n, k = track_pos.shape[0], meas_pos.shape[0]
    g = gate(track_pos, track_cov, meas_pos, meas_cov, threshold)
    a = assign(n, k, g.track_idx, g.meas_idx, g.d2, miss_cost=threshold)
    meas_min_d2 = np.full(k, np.inf)
    np.minimum.at(meas_min_d2, g.meas_idx, g.d2)
    return Association(
        a.track_idx, a.meas_idx, a.cost, a.unmatched_tracks, a.unmatched_measurements, meas_min_d2
    )
