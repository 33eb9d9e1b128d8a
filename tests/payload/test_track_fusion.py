"""Tests of cross-UAV track fusion and global ids (payload.tracking.track_fusion)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from payload.maths.fusion import covariance_intersection_pairs
from payload.tracking.ids import TrackIdAllocator, make_track_id, split_track_id
from payload.tracking.track_fusion import FusedTracks, FusionConfig, TrackFusion
from payload.tracking.tracker import Tracker, Tracks
from tests.payload.test_tracker import detect, match_clear_mot, simulate_truth

# ----------------------------------------------------------------------------- helpers


@dataclass
class Batch:
    """A minimal track batch (the TrackSource protocol)."""

    t_s: float
    track_id: np.ndarray
    state: np.ndarray
    covariance: np.ndarray


def _batch(t_s: float, ids: list[int], pos: list[tuple[float, float]], sd: float = 3.0) -> Batch:
    n = len(ids)
    x = np.zeros((n, 6))
    x[:, 0], x[:, 3] = np.array(pos, dtype=float).reshape(n, 2).T
    P = np.tile(np.diag([sd**2, 4.0, 1.0, sd**2, 4.0, 1.0]), (n, 1, 1))
    return Batch(t_s, np.array(ids, dtype=np.uint64), x, P)


def _ids_by_member(f: FusedTracks) -> dict[int, int]:
    return {int(m): int(f.track_id[c]) for c, m in zip(f.member_cluster, f.member_track_id, strict=True)}


A1, A2, A3 = (int(make_track_id(1, 0, s)) for s in (1, 2, 3))
B1, B2, B3 = (int(make_track_id(2, 0, s)) for s in (1, 2, 3))
C1 = int(make_track_id(3, 0, 1))

# ----------------------------------------------------------------------------- small cases


def test_same_vehicle_seen_by_two_uavs_fuses_to_one_track_named_after_the_smallest_member():
    fus = TrackFusion()
    a = _batch(10.0, [A1, A2], [(0, 0), (200, 0)])
    b = _batch(10.0, [B1, B2], [(2, 1), (500, 500)])
    f = fus.step(10.0, {2: b, 1: a})
    assert len(f) == 3
    ids = _ids_by_member(f)
    assert ids[A1] == ids[B1] == A1  # associated, named after (uav 1, A1)
    assert ids[A2] == A2 and ids[B2] == B2  # singletons keep their own ids
    row = int(np.flatnonzero(f.track_id == A1)[0])
    assert f.n_members[row] == 2 and int(f.contributors[row]) == 0b11
    # the fused estimate is the CI of the two
    ref = covariance_intersection_pairs(a.state[:1], a.covariance[:1], b.state[:1], b.covariance[:1])
    np.testing.assert_allclose(f.state[row], ref.mean[0], rtol=1e-12)
    np.testing.assert_allclose(f.covariance[row], ref.cov[0], rtol=1e-12)
    assert f.active_uavs == (1, 2)


def test_far_apart_tracks_are_not_associated():
    f = TrackFusion().step(1.0, {1: _batch(1.0, [A1], [(0, 0)]), 2: _batch(1.0, [B1], [(30, 0)])})
    assert len(f) == 2  # 30 m with 3 m sigmas each: d^2 = 50 > 11.6


def test_peer_batches_are_predicted_to_the_common_time():
    a = _batch(10.0, [A1], [(100, 0)])
    b = _batch(9.0, [B1], [(80, 0)])  # one second older, moving East at 20 m/s
    b.state[0, 1] = 20.0
    f = TrackFusion().step(10.0, {1: a, 2: b})
    assert len(f) == 1 and f.n_members[0] == 2  # predicted to x = 100, it matches A1
    assert abs(f.state[0, 0] - 100.0) < 0.5


def test_global_id_survives_the_originator_leaving_and_new_members_inherit_it():
    fus = TrackFusion(FusionConfig(peer_timeout_s=1.0))
    f = fus.step(0.0, {1: _batch(0.0, [A1], [(0, 0)]), 2: _batch(0.0, [B1], [(1, 0)])})
    assert f.track_id.tolist() == [A1]
    # UAV 1 goes silent: its last batch is stale after 1 s; B1 keeps the id A1
    stale_a = _batch(0.0, [A1], [(0, 0)])
    for t in (0.5, 1.0, 2.0, 3.0):
        f = fus.step(t, {1: stale_a, 2: _batch(t, [B1], [(1, 0)])})
        assert f.track_id.tolist() == [A1], t
    assert f.active_uavs == (2,)
    # UAV 1 comes back restarted (new boot, new local id), and a third UAV joins: they inherit A1
    a_new = int(make_track_id(1, 1, 1))
    f = fus.step(3.5, {1: _batch(3.5, [a_new], [(0, 1)]), 2: _batch(3.5, [B1], [(1, 0)]),
                       3: _batch(3.5, [C1], [(1, 1)])})
    assert f.track_id.tolist() == [A1] and f.n_members.tolist() == [3]
    assert int(f.contributors[0]) == 0b111


def test_split_keeps_the_id_with_the_originator_and_names_the_other_part_fresh():
    fus = TrackFusion()
    fus.step(0.0, {1: _batch(0.0, [A1], [(0, 0)]), 2: _batch(0.0, [B1], [(1, 0)])})
    f = fus.step(0.5, {1: _batch(0.5, [A1], [(0, 0)]), 2: _batch(0.5, [B1], [(60, 0)])})
    assert _ids_by_member(f) == {A1: A1, B1: B1}
    # split where the originator is gone: B1 and C1 carried A1; the one with the smaller key keeps it
    fus = TrackFusion()
    fus.step(0.0, {1: _batch(0.0, [A1], [(0, 0)]), 2: _batch(0.0, [B1], [(1, 0)]),
                   3: _batch(0.0, [C1], [(0, 1)])})
    f = fus.step(0.5, {2: _batch(0.5, [B1], [(1, 0)]), 3: _batch(0.5, [C1], [(80, 1)])})
    assert _ids_by_member(f) == {B1: A1, C1: C1}


def test_merge_of_two_fused_tracks_takes_the_smallest_originator_id():
    fus = TrackFusion()
    fus.step(0.0, {1: _batch(0.0, [A1], [(0, 0)]), 2: _batch(0.0, [B1], [(40, 0)])})
    f = fus.step(0.5, {1: _batch(0.5, [A1], [(0, 0)]), 2: _batch(0.5, [B1], [(1, 0)])})
    assert f.track_id.tolist() == [A1] and f.n_members.tolist() == [2]


def test_a_merged_cluster_keeps_the_label_it_carried_longest():
    # UAV 2 names the vehicle (B1) first; UAV 1's track A1 joins later: the old rule renamed the cluster
    # to the smaller originator A1, now it keeps B1, the label it has carried longest
    fus = TrackFusion()
    for t in (0.0, 0.5, 1.0):
        f = fus.step(t, {2: _batch(t, [B1], [(1, 0)])})
        assert f.track_id.tolist() == [B1]
    for t in (1.5, 2.0):
        f = fus.step(t, {1: _batch(t, [A1], [(0, 0)]), 2: _batch(t, [B1], [(1, 0)])})
        assert f.track_id.tolist() == [B1] and f.n_members.tolist() == [2], t
    # a one-scan split: the originator B1 keeps its id, A1 falls back to its own ...
    f = fus.step(2.5, {1: _batch(2.5, [A1], [(0, 0)]), 2: _batch(2.5, [B1], [(60, 0)])})
    assert _ids_by_member(f) == {A1: A1, B1: B1}
    # ... and the merge takes B1 (carried since 0 s) over A1 (since 2.5 s), not the smaller id
    for t in (3.0, 3.5, 4.0):
        f = fus.step(t, {1: _batch(t, [A1], [(0, 0)]), 2: _batch(t, [B1], [(1, 0)])})
        assert f.track_id.tolist() == [B1], t


def test_label_tenure_is_taken_from_batch_times_so_late_peers_agree():
    # UAV 1 hears UAV 2's batches one scan late; both must still name the vehicle alike: B1's label
    # starts at its batch time (0.0) on both, A1's at 0.5 on both
    f1, f2 = TrackFusion(), TrackFusion()
    out1 = [f1.step(0.5, {2: _batch(0.0, [B1], [(1, 0)])}),
            f1.step(1.0, {1: _batch(1.0, [A1], [(0, 0)]), 2: _batch(0.5, [B1], [(1, 0)])})]
    out2 = [f2.step(0.0, {2: _batch(0.0, [B1], [(1, 0)])}),
            f2.step(0.5, {2: _batch(0.5, [B1], [(1, 0)])}),
            f2.step(1.5, {1: _batch(1.0, [A1], [(0, 0)]), 2: _batch(1.5, [B1], [(1, 0)])})]
    assert out1[-1].track_id.tolist() == out2[-1].track_id.tolist() == [B1]


def test_an_inherited_label_unused_for_a_while_is_taken_up_again():
    # A1 and B1 named A1; both UAVs fall silent; B1 comes back alone 5 s later (A1's tenure forgotten,
    # its originator gone): B1 still carries A1 and the cluster takes it again
    fus = TrackFusion(FusionConfig(peer_timeout_s=1.0))
    f = fus.step(0.0, {1: _batch(0.0, [A1], [(0, 0)]), 2: _batch(0.0, [B1], [(1, 0)])})
    assert f.track_id.tolist() == [A1]
    f = fus.step(3.0, {3: _batch(3.0, [C1], [(500, 0)])})
    assert f.track_id.tolist() == [C1]
    f = fus.step(5.0, {2: _batch(5.0, [B1], [(1, 0)]), 3: _batch(5.0, [C1], [(500, 0)])})
    assert _ids_by_member(f) == {B1: A1, C1: C1}


def test_equal_tenures_take_the_smallest_label():
    fus = TrackFusion()
    fus.step(0.0, {1: _batch(0.0, [A2], [(0, 0)]), 2: _batch(0.0, [B1], [(60, 0)])})
    f = fus.step(0.5, {1: _batch(0.5, [A2], [(0, 0)]), 2: _batch(0.5, [B1], [(1, 0)])})
    assert f.track_id.tolist() == [min(A2, B1)] == [A2]


def test_ids_are_unique_even_when_labels_conflict():
    fus = TrackFusion()
    fus.step(0.0, {1: _batch(0.0, [A1, A2], [(0, 0), (500, 0)]),
                   2: _batch(0.0, [B1, B2], [(1, 0), (501, 0)])})
    # swap: B1 now near A2 and B2 near A1 -- labels cross; every id is still used once
    f = fus.step(0.5, {1: _batch(0.5, [A1, A2], [(0, 0), (500, 0)]),
                       2: _batch(0.5, [B1, B2], [(501, 0), (1, 0)])})
    assert len(set(f.track_id.tolist())) == len(f) == 2
    assert set(f.track_id.tolist()) == {A1, A2}  # originators present: each cluster keeps its A id


def test_refuses_bad_input_naming_the_field():
    fus = TrackFusion()
    a = _batch(1.0, [A1], [(0, 0)])
    with pytest.raises(ValueError, match="uav_id=0"):
        fus.step(1.0, {0: a})
    with pytest.raises(ValueError, match=r"tracks\[2\].track_id: .* also in the batch of uav 1"):
        fus.step(1.0, {1: a, 2: _batch(1.0, [A1], [(0, 0)])})
    with pytest.raises(ValueError, match=r"tracks\[1\].t_s=5.0: newer"):
        fus.step(1.0, {1: _batch(5.0, [A1], [(0, 0)])})
    with pytest.raises(ValueError, match=r"tracks\[1\]: track_id"):
        fus.step(1.0, {1: Batch(1.0, np.array([A1], np.uint64), np.zeros((1, 4)), np.zeros((1, 6, 6)))})
    with pytest.raises(ValueError, match=r"tracks\[1\]: int has no t_s"):
        fus.step(1.0, {1: 5})
    with pytest.raises(ValueError, match="twice"):
        fus.step(1.0, {1: _batch(1.0, [A1, A1], [(0, 0), (9, 9)])})
    fus.step(2.0, {1: a})
    with pytest.raises(ValueError, match="t_s=1.5: earlier"):
        fus.step(1.5, {1: a})
    for field, value in (("gate_probability", 1.5), ("peer_timeout_s", 0.0), ("criterion", "max"),
                         ("n_ary", "all"), ("sticky_bonus", -1.0)):
        with pytest.raises(ValueError, match=f"FusionConfig.{field}"):
            FusionConfig(**{field: value})


def test_optimal_n_ary_weights_are_no_worse_in_trace():
    rng = np.random.default_rng(0)
    batches = {}
    for u in (1, 2, 3):
        b = _batch(0.0, [int(make_track_id(u, 0, 1))], [tuple(rng.normal(size=2))])
        A = rng.normal(size=(6, 6))
        b.covariance[0] = A @ A.T + np.diag([9.0, 4, 1, 9, 4, 1])
        batches[u] = b
    seq = TrackFusion().step(0.0, batches)
    opt = TrackFusion(FusionConfig(n_ary="optimal")).step(0.0, batches)
    assert len(seq) == len(opt) == 1 and opt.n_members[0] == 3
    assert np.trace(opt.covariance[0]) <= np.trace(seq.covariance[0]) + 1e-9


# ----------------------------------------------------------------------------- two UAVs, many vehicles


@dataclass
class TwoUavRun:
    truth_pos: list[np.ndarray]
    truth_id: list[np.ndarray]
    local: dict[int, list[Tracks]]
    fused_on: dict[int, list[FusedTracks]]  # what each UAV computed


def _two_uav_run(
    seed: int = 5, n_targets: int = 40, n_scans: int = 70, silent: dict[int, range] | None = None,
    restart: dict[int, int] | None = None, hints: bool = False,
) -> TwoUavRun:
    """Two UAVs seeing the same traffic with differently oriented noise ellipses (UAV 1's along x,
    UAV 2's along y, as from two lines of sight), each running its own tracker and its own fusion
    over both batches. ``silent[u]``: scans during which UAV u publishes nothing (its peer keeps its
    last batch); ``restart[u] = s``: UAV u's process restarts at scan s (new tracker, boot 1; with
    ``hints`` a new fusion too, no label memory). ``hints``: each UAV takes the peer's fused tracks of
    the scan before as label hints."""
    silent = silent or {}
    restart = restart or {}
    truth = simulate_truth(seed, n_targets, n_scans)
    scenes = {1: detect(truth, seed + 1, orientation_rad=(-0.2, 0.2)),
              2: detect(truth, seed + 2, orientation_rad=(np.pi / 2 - 0.2, np.pi / 2 + 0.2))}
    trackers = {u: Tracker(ids=TrackIdAllocator(uav_id=u, boot=0)) for u in (1, 2)}
    fusions = {u: TrackFusion() for u in (1, 2)}
    published: dict[int, Tracks] = {}
    run = TwoUavRun(truth.pos, truth.ids, {1: [], 2: []}, {1: [], 2: []})
    for s, t in enumerate(truth.t_s):
        for u in (1, 2):
            if restart.get(u) == s:
                trackers[u] = Tracker(ids=TrackIdAllocator(uav_id=u, boot=1))
                if hints:
                    fusions[u] = TrackFusion()
            sc = scenes[u]
            out = trackers[u].step(t, sc.z[s], sc.R[s])
            run.local[u].append(out)
            if s not in silent.get(u, ()):
                published[u] = out
        # each UAV fuses its own newest tracks with the peer's latest published batch; opposite orders
        before = {u: run.fused_on[u][-1] for u in (1, 2) if hints and run.fused_on[u]}
        for u, peer in ((1, 2), (2, 1)):
            view = {u: run.local[u][-1]}
            if peer in published:
                view[peer] = published[peer]
            ordered = dict(sorted(view.items(), reverse=(u == 2)))
            h = {peer: _as_hint(before[peer])} if peer in before and s not in silent.get(peer, ()) else None
            run.fused_on[u].append(fusions[u].step(t, ordered, hints=h))
    return run


@dataclass
class FusedScore:
    errors: list[float]
    switches: int  # id changes of a vehicle's matched track after the warm-up
    early_switches: int  # ... before it (a fused id may change once while the UAVs' views merge)
    duplicates: list[int]  # fused tracks matched to no vehicle, per scan
    missed: list[int]
    matches: list[dict[int, int]]


def _score(run: TwoUavRun, outputs: list, warmup: int = 10) -> FusedScore:
    last: dict[int, int] = {}
    sc = FusedScore([], 0, 0, [], [], [])
    for s, out in enumerate(outputs):
        tp, tid = run.truth_pos[s], run.truth_id[s]
        pairs = match_clear_mot(last, tid, tp, out.track_id, out.position, 25.0)
        for k, j in pairs:
            target, tr = int(tid[j]), int(out.track_id[k])
            if target in last and last[target] != tr:
                if s >= warmup:
                    sc.switches += 1
                else:
                    sc.early_switches += 1
            last[target] = tr
        sc.matches.append({int(tid[j]): int(out.track_id[k]) for k, j in pairs})
        if s >= warmup:
            sc.errors.extend(float(np.linalg.norm(out.position[k] - tp[j])) for k, j in pairs)
            sc.duplicates.append(len(out) - len(pairs))
            sc.missed.append(len(tid) - len(pairs))
    return sc


@pytest.fixture(scope="module")
def two_uavs() -> TwoUavRun:
    return _two_uav_run()


def test_both_uavs_compute_identical_fused_tracks_and_ids(two_uavs):
    for fa, fb in zip(two_uavs.fused_on[1], two_uavs.fused_on[2], strict=True):
        np.testing.assert_array_equal(fa.track_id, fb.track_id)
        np.testing.assert_array_equal(fa.state, fb.state)
        np.testing.assert_array_equal(fa.member_track_id, fb.member_track_id)


def test_one_fused_track_per_vehicle_with_few_id_switches(two_uavs):
    sc = _score(two_uavs, two_uavs.fused_on[1])
    assert np.mean(sc.missed) < 0.5
    assert np.mean(sc.duplicates) < 0.5
    assert sc.switches <= 3  # 40 vehicles x 60 scans after the warm-up (UAV 1's tracker swaps one pair)
    # a vehicle whose track UAV 2 confirmed before UAV 1 is renamed once, to the smaller (UAV 1) id
    assert sc.early_switches <= 10
    last = two_uavs.fused_on[1][-1]
    assert np.mean(last.n_members == 2) > 0.9  # nearly every vehicle is seen and fused from both UAVs


def test_fused_error_is_below_each_local_error(two_uavs):
    fused = np.mean(_score(two_uavs, two_uavs.fused_on[1]).errors)
    local = [np.mean(_score(two_uavs, two_uavs.local[u]).errors) for u in (1, 2)]
    assert fused < min(local)
    assert fused < 0.9 * np.mean(local)


def test_a_silent_peer_leaves_ids_and_count_stable_and_is_fused_again_when_back():
    # UAV 1 (whose ids name the fused tracks) is silent for scans 30-49; UAV 2's view is scored.
    run = _two_uav_run(silent={1: range(30, 50)})
    sc = _score(run, run.fused_on[2])
    before, during, after = sc.matches[29], sc.matches[45], sc.matches[69]
    both = set(before) & set(during) & set(after)
    assert len(both) >= 35
    kept = sum(before[v] == during[v] == after[v] for v in both)
    # all but the vehicles of local-tracker events (here UAV 1's tracker swaps a pair, and UAV 2's,
    # alone, loses and restarts one track, which gets a fresh id until UAV 1's track is back)
    assert kept >= len(both) - 4
    assert run.fused_on[2][45].active_uavs == (2,)  # stale after the 2 s timeout
    assert run.fused_on[2][69].active_uavs == (1, 2)
    assert max(sc.duplicates[30 - 10 : 60 - 10]) <= 2  # neither duplicated...
    assert max(sc.missed[30 - 10 : 60 - 10]) <= 3  # ...nor lost
    assert np.mean(run.fused_on[2][69].n_members == 2) > 0.9  # fused from both again


def test_a_restarted_peer_rejoins_under_the_same_global_ids():
    # UAV 1 restarts at scan 30 (new boot counter, new local ids, tracks confirmed again ~2 s later)
    run = _two_uav_run(restart={1: 30})
    sc = _score(run, run.fused_on[2])
    before, after = sc.matches[29], sc.matches[69]
    both = set(before) & set(after)
    assert len(both) >= 35
    assert sum(before[v] == after[v] for v in both) >= len(both) - 3
    last = run.fused_on[2][-1]
    assert np.mean(last.n_members == 2) > 0.9
    uav1_ids = last.member_track_id[last.member_uav == 1]
    assert np.all(split_track_id(uav1_ids)[1] == 1)  # the new boot's tracks


def test_asynchronous_uavs_mostly_agree_on_ids():
    # UAV 2 fuses with UAV 1's batch one scan old, and UAV 1 with UAV 2's one scan old: the inputs
    # differ, the ids should still agree for nearly every vehicle.
    truth = simulate_truth(9, 40, 60)
    scenes = {1: detect(truth, 10, orientation_rad=(-0.2, 0.2)),
              2: detect(truth, 11, orientation_rad=(np.pi / 2 - 0.2, np.pi / 2 + 0.2))}
    trackers = {u: Tracker(ids=TrackIdAllocator(uav_id=u)) for u in (1, 2)}
    fusions = {u: TrackFusion() for u in (1, 2)}
    prev: dict[int, Tracks] = {}
    agree = total = 0
    for s, t in enumerate(truth.t_s):
        now = {u: trackers[u].step(t, scenes[u].z[s], scenes[u].R[s]) for u in (1, 2)}
        fa = fusions[1].step(t, {1: now[1], **({2: prev[2]} if 2 in prev else {})})
        fb = fusions[2].step(t, {2: now[2], **({1: prev[1]} if 1 in prev else {})})
        prev = now
        if s >= 10:
            ma, mb = _ids_by_member(fa), _ids_by_member(fb)
            # compare the fused id each side gives to UAV 2's current local tracks
            for i in now[2].track_id.tolist():
                if i in ma and i in mb:
                    total += 1
                    agree += ma[i] == mb[i]
    assert total > 1500
    assert agree / total > 0.97


def test_uavs_that_first_fused_alone_agree_once_they_hear_each_other():
    """Each UAV fuses its own track alone first (the peer's batch not there yet), then both batches:
    the tenures come from the tracks' births (t_s - age_s), the same on both, so they agree at once."""
    from types import SimpleNamespace

    P = np.diag([4.0, 1.0, 1.0, 4.0, 1.0, 1.0])[None]

    def batch(uav: int, t: float):
        x = np.array([[10.0 * t + 0.5 * uav, 10.0, 0.0, 0.5 * uav, 0.0, 0.0]])
        return SimpleNamespace(t_s=t, track_id=make_track_id(uav, 0, np.array([1])), state=x,
                               covariance=P.copy(), age_s=np.array([t]))

    ids = {}
    for me in (1, 2):
        f = TrackFusion()
        f.step(0.0, {me: batch(me, 0.0)})
        ids[me] = [int(f.step(t, {1: batch(1, t), 2: batch(2, t)}).track_id[0]) for t in (0.5, 1.0, 1.5)]
    assert ids[1] == ids[2] == [int(make_track_id(1, 0, 1))] * 3


# ----------------------------------------------------------------------------- peers' fused ids as hints


def _aged(t_s: float, ids: list[int], pos: list[tuple[float, float]], born: float) -> Batch:
    """A local batch whose tracks were all born at ``born`` (``age_s`` on the wire)."""
    from types import SimpleNamespace

    b = _batch(t_s, ids, pos)
    return SimpleNamespace(**vars(b), age_s=np.full(len(ids), t_s - born))


def _as_hint(f: FusedTracks):
    """A fused batch as a peer receives it: ``age_s`` = t_s less each global id's tenure."""
    from types import SimpleNamespace

    return SimpleNamespace(t_s=f.t_s, track_id=f.track_id, state=f.state, covariance=f.covariance,
                           age_s=f.t_s - f.since_s)


_VEH = [(0.0, 0.0), (100.0, 0.0), (200.0, 0.0)]
_A_OLD, _A_NEW = [A1, A2, A3], [int(make_track_id(1, 1, s)) for s in (1, 2, 3)]
_B = [B1, B2, B3]


def _by_vehicle(f: FusedTracks) -> list[int]:
    """The fused id of each vehicle of _VEH (the fused track nearest it)."""
    return [int(f.track_id[np.argmin(np.linalg.norm(f.position - np.array(p), axis=1))]) for p in _VEH]


def _namer_restart(with_hints: bool) -> tuple[list[FusedTracks], list[FusedTracks], TrackFusion]:
    """UAV 1 names three vehicles (its tracks born at 0 s, UAV 2's at 0.5 s), is killed after 2.5 s
    and restarts at 6 s with no memory (new boot, its new tracks born at 7 s). UAV 2 (the survivor)
    fuses throughout. From 6 s each UAV fuses the latest local batches and, ``with_hints``, takes the
    other's fused batch of the previous step as hints. Returns (UAV 1's, UAV 2's fused from 6 s, UAV 2's
    fusion)."""
    f1, f2 = TrackFusion(), TrackFusion()
    for t in np.arange(0.0, 3.0, 0.5):
        a = _aged(t, _A_OLD, _VEH, 0.0)
        local = {1: a, **({2: _aged(t, _B, _VEH, 0.5)} if t >= 0.5 else {})}
        out1, out2 = f1.step(t, local), f2.step(t, local)
        assert _by_vehicle(out1) == _by_vehicle(out2) == _A_OLD, t
    for t in np.arange(3.0, 6.0, 0.5):  # UAV 1 down: the survivor alone keeps the inherited ids
        assert _by_vehicle(f2.step(t, {2: _aged(t, _B, _VEH, 0.5)})) == _A_OLD, t
    f1 = TrackFusion()  # restarted: no label memory
    on1: list[FusedTracks] = []
    on2: list[FusedTracks] = []
    for t in np.arange(6.0, 12.0, 0.5):
        local = {2: _aged(t, _B, _VEH, 0.5), **({1: _aged(t, _A_NEW, _VEH, 7.0)} if t >= 7.0 else {})}
        h1 = {2: _as_hint(on2[-1])} if with_hints and on2 else None
        h2 = {1: _as_hint(on1[-1])} if with_hints and on1 else None
        on1.append(f1.step(t, local, hints=h1))
        on2.append(f2.step(t, local, hints=h2))
    return on1, on2, f2


def test_without_hints_a_restarted_namer_disagrees_with_the_survivor_for_good():
    on1, on2, _ = _namer_restart(with_hints=False)
    assert [_by_vehicle(f) for f in on2] == [_A_OLD] * len(on2)  # the survivor keeps the inherited ids
    assert [_by_vehicle(f) for f in on1[2:]] == [_B] * (len(on1) - 2)  # the restarted one: UAV 2's ids


def test_a_restarted_namer_takes_the_survivors_fused_ids_as_hints():
    on1, on2, _ = _namer_restart(with_hints=True)
    assert [_by_vehicle(f) for f in on2] == [_A_OLD] * len(on2)  # the survivor never changes
    # the restarted UAV's first fusion has no hint yet (the survivor's fused batch of the step before
    # is the first it can hear); from the second on it publishes the survivor's ids, and keeps them
    # once its own new tracks join (born later than the ids' tenure)
    assert [_by_vehicle(f) for f in on1[1:]] == [_A_OLD] * (len(on1) - 1)
    for fa, fb in zip(on1[1:], on2[1:], strict=True):
        np.testing.assert_array_equal(fa.track_id, fb.track_id)
        np.testing.assert_array_equal(fa.member_track_id, fb.member_track_id)
        np.testing.assert_allclose(fa.since_s, fb.since_s, atol=1e-9)
    assert int(on1[-1].n_members.min()) == 2  # the new tracks did join
    np.testing.assert_allclose(on2[-1].since_s, 0.0)  # the tenure of the old originators' births


def test_hints_never_override_a_remembered_label_nor_a_live_originators_id():
    # the survivor (memory) is handed the broken picture of a restarted UAV fused without hints
    on1, _, f2 = _namer_restart(with_hints=False)
    out = f2.step(12.0, {2: _aged(12.0, _B, _VEH, 0.5), 1: _aged(12.0, _A_NEW, _VEH, 7.0)},
                  hints={1: _as_hint(on1[-1])})
    assert _by_vehicle(out) == _A_OLD
    # a fresh fusion: a hint naming B2's vehicle B1 (B1 live in another cluster) is not taken, and a
    # hint whose id another cluster has as a candidate is not taken either
    fresh = TrackFusion()
    wrong = _as_hint(fresh.step(0.0, {2: _aged(0.0, [B1, B2], [(0, 0), (100, 0)], 0.0)}))
    wrong.track_id = np.array([B3, B1], np.uint64)  # B1 where B2 is
    wrong.age_s = np.array([50.0, 50.0])  # tenure far older than the members' births
    out = TrackFusion().step(0.5, {2: _aged(0.5, [B1, B2], [(0, 0), (100, 0)], 0.0)}, hints={1: wrong})
    assert _by_vehicle(out)[:2] == [B3, B2]


def test_hints_with_stale_times_or_bad_shapes():
    fus = TrackFusion(FusionConfig(peer_timeout_s=1.0))
    old = _batch(0.0, [A1], [(0, 0)])
    old.age_s = np.array([0.0])
    f = fus.step(5.0, {2: _aged(5.0, [B1], [(0, 0)], 4.0)}, hints={1: old})  # 5 s old: ignored
    assert f.track_id.tolist() == [B1]
    with pytest.raises(ValueError, match=r"hints\[1\]: track_id"):
        fus.step(6.0, {2: _aged(6.0, [B1], [(0, 0)], 4.0)},
                 hints={1: Batch(6.0, np.array([A1], np.uint64), np.zeros((1, 4)), np.zeros((1, 6, 6)))})
    with pytest.raises(ValueError, match=r"hints\[1\].t_s=9.0: newer"):
        fus.step(6.0, {2: _aged(6.0, [B1], [(0, 0)], 4.0)}, hints={1: _batch(9.0, [A1], [(0, 0)])})


def test_with_hints_both_uavs_still_compute_identical_fused_tracks():
    run = _two_uav_run(hints=True)
    for fa, fb, fc in zip(run.fused_on[1], run.fused_on[2], _two_uav_run().fused_on[1], strict=True):
        np.testing.assert_array_equal(fa.track_id, fb.track_id)
        np.testing.assert_array_equal(fa.track_id, fc.track_id)  # and the ids of the run without hints


@pytest.mark.parametrize("hints", [False, True])
def test_a_namer_restarted_with_no_memory_agrees_with_its_peer_through_hints(hints):
    # UAV 1 names most vehicles (smaller ids at equal births); its process restarts at scan 30: new
    # tracker and new fusion. Without hints it names the vehicles after UAV 2's tracks while UAV 2 keeps
    # the inherited ids; with them it takes UAV 2's ids within a scan or two.
    run = _two_uav_run(restart={1: 30}, hints=True) if hints else _two_uav_run(restart={1: 30})
    if not hints:  # the old process's fusion, restarted with no memory, by hand: replay UAV 1's view
        fus = TrackFusion()
        run.fused_on[1][30:] = [fus.step(run.local[1][s].t_s, {1: run.local[1][s], 2: run.local[2][s]})
                                for s in range(30, len(run.local[1]))]
    one, two = _score(run, run.fused_on[1]), _score(run, run.fused_on[2])
    before = two.matches[29]
    named_by_1 = {v for v, i in before.items() if split_track_id(np.array([i], np.uint64))[0][0] == 1}
    assert len(named_by_1) >= 20
    for s in range(31, 70):
        both = set(one.matches[s]) & set(two.matches[s]) & named_by_1
        agree = sum(one.matches[s][v] == two.matches[s][v] for v in both)
        assert len(both) >= 30, s
        if hints:  # measured: 35/35 at every scan from the restart on (0/35 without)
            assert agree >= len(both) - 1, s
        else:
            assert agree <= len(both) // 4, s
    kept = sum(two.matches[69].get(v) == before[v] for v in named_by_1)
    assert kept >= len(named_by_1) - 3  # the survivor keeps the inherited ids either way


def test_hints_matched_only_in_components_of_clusters_that_may_take_them_are_the_same():
    """_match_hints assigns only the gated components holding a cluster that may take hints: for
    those clusters the pairs equal assigning everything (crowded scene: chains of gated pairs)."""
    rng = np.random.default_rng(11)
    n = 400
    pos = rng.uniform(0, 300, (n, 2))  # dense: many clusters gate with several peer tracks
    clusters = _batch(10.0, list(range(1, n + 1)), [tuple(p) for p in pos], sd=4.0)
    peer = _batch(10.0, list(range(5001, 5001 + n)), [tuple(p) for p in pos + rng.normal(0, 4, (n, 2))],
                  sd=4.0)
    hint = _as_hint_batch(peer, born=3.0)
    fusion = TrackFusion()
    hinted = fusion._check(10.0, {2: hint}, "hints", unique_across=False)
    every = fusion._match_hints(10.0, clusters.state, clusters.covariance, hinted, {2: hint},
                                np.ones(n, bool))
    may_take = rng.random(n) < 0.1
    some = fusion._match_hints(10.0, clusters.state, clusters.covariance, hinted, {2: hint}, may_take)
    assert sum(len(h) for h in every) > 0.8 * n
    assert [h for h, m in zip(every, may_take, strict=True) if m] == [h for h, m in zip(some, may_take,
                                                                                        strict=True) if m]
    assert any(h and not k for h, k, m in zip(every, some, may_take, strict=True) if not m)  # work skipped
    # the scene has components that join clusters that may take hints with clusters that may not
    from payload.tracking.association import gate, position_covariances
    from payload.tracking.track_fusion import _in_components_of

    g = gate(clusters.state[:, [0, 3]], position_covariances(clusters.covariance), peer.state[:, [0, 3]],
             position_covariances(peer.covariance), fusion._gate)
    keep = _in_components_of(n, n, g.track_idx, g.meas_idx, may_take)
    assert (~may_take[g.track_idx[keep]]).any() and not keep.all()


def _as_hint_batch(b: Batch, born: float):
    from types import SimpleNamespace

    return SimpleNamespace(**vars(b), age_s=np.full(b.track_id.size, b.t_s - born))


def test_the_clusters_that_may_take_hints_are_those_without_a_member_carrying_another_id(monkeypatch):
    """step computes, before the label choice, which clusters have no member whose remembered label
    is not its own id (module doc, step 5): checked against the label memory at every step of a
    three-UAV run with hints, tracks joining late and a UAV restarting without memory."""
    checked = []
    original = TrackFusion._assign_labels

    def checking(self, n, mc, mu, mi, t_s, births, hints, may_take):
        mem = self._labels
        want = [not any(mem.get((u, i), (i,))[0] != i for u, i in zip(mu[mc == cl].tolist(),
                                                                      mi[mc == cl].tolist(), strict=True))
                for cl in range(n)]
        assert may_take.tolist() == want, t_s
        checked.append((sum(want), n))
        return original(self, n, mc, mu, mi, t_s, births, hints, may_take)

    monkeypatch.setattr(TrackFusion, "_assign_labels", checking)
    truth = simulate_truth(3, 30, 60)
    uavs = (1, 2, 3)
    scenes = {u: detect(truth, 20 + u, orientation_rad=(a - 0.2, a + 0.2))
              for u, a in zip(uavs, (0.0, np.pi / 3, 2 * np.pi / 3), strict=True)}
    trackers = {u: Tracker(ids=TrackIdAllocator(uav_id=u, boot=0)) for u in uavs}
    fusions = {u: TrackFusion() for u in uavs}
    fused: dict[int, FusedTracks] = {}
    for k, t in enumerate(truth.t_s):
        if k == 40:
            fusions[3] = TrackFusion()  # restarted: no memory
        local = {u: trackers[u].step(t, scenes[u].z[k], scenes[u].R[k]) for u in uavs}
        if k < 10:
            del local[3]  # UAV 3 joins late
        fused = {u: fusions[u].step(t, local, hints={v: _as_hint(f) for v, f in fused.items() if v != u})
                 for u in uavs}
    assert len(checked) == 3 * 60
    assert any(0 < m < n for m, n in checked)  # some clusters may take hints, some may not
