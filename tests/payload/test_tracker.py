"""Tests of the multi-target tracker (payload.tracking.tracker) and its ids (payload.tracking.ids)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from payload.maths.singer import initial_covariance, initial_state
from payload.tracking.ids import IdSpaceExhaustedError, TrackIdAllocator, make_track_id, split_track_id
from payload.tracking.tracker import (
    Tracker,
    TrackerConfig,
    Tracks,
    condition_on_zero_mean_prior,
    initial_covariance_full,
    initial_state_uneven,
)
from sitl.sensor_model import ground_error_covariances

# ----------------------------------------------------------------------------- a seeded traffic scene


@dataclass
class Scene:
    """Truth and detections of a seeded multi-target scene, one entry per scan."""

    t_s: list[float]
    truth_pos: list[np.ndarray]  # (n_present, 2) per scan
    truth_id: list[np.ndarray]  # (n_present,) per scan
    z: list[np.ndarray]  # (k, 2) detections (targets first, then clutter), shuffled
    R: list[np.ndarray]  # (k, 2, 2)


@dataclass
class Truth:
    """Truth of a seeded scene: per scan, time, present targets' ids (n,) and positions (n, 2)."""

    t_s: list[float]
    pos: list[np.ndarray]
    ids: list[np.ndarray]


def simulate_truth(
    seed: int = 0,
    n_targets: int = 50,
    n_scans: int = 80,
    dt_s: float = 0.5,
    area_m: float = 2000.0,
    leave_after: dict[int, int] | None = None,
    dt_jitter_s: float = 0.0,
) -> Truth:
    """Targets at 5-20 m/s, straight or turning at +-0.3 rad/s in random bouts (up to 6 m/s^2).
    ``leave_after[i] = s``: target i is gone from scan s on."""
    rng = np.random.default_rng(seed)
    leave_after = leave_after or {}
    pos = rng.uniform(0, area_m, (n_targets, 2))
    speed = rng.uniform(5, 20, n_targets)
    head = rng.uniform(0, 2 * np.pi, n_targets)
    turn = np.zeros(n_targets)
    gone_at = np.array([leave_after.get(i, n_scans + 1) for i in range(n_targets)])
    truth = Truth([], [], [])
    t = 0.0
    for s in range(n_scans):
        step = dt_s + (rng.uniform(-dt_jitter_s, dt_jitter_s) if dt_jitter_s else 0.0)
        t = t + step if s else 0.0
        turn = np.where(rng.random(n_targets) < 0.03, rng.choice([-0.3, 0.3], n_targets), turn)
        turn = np.where(rng.random(n_targets) < 0.08, 0.0, turn)
        head = head + turn * step
        pos = pos + speed[:, None] * np.c_[np.sin(head), np.cos(head)] * (step if s else 0.0)
        present = np.flatnonzero(gone_at > s)
        truth.t_s.append(t)
        truth.pos.append(pos[present].copy())
        truth.ids.append(present)
    return truth


def detect(
    truth: Truth, seed: int, sigma_m: float = 5.0, pd: float = 0.9, clutter_per_scan: float = 5.0,
    area_m: float = 2000.0, orientation_rad: tuple[float, float] = (0.0, np.pi),
) -> Scene:
    """Detections of ``truth``: probability ``pd``, Gaussian noise of random ellipses (``sigma_m``,
    major axis oriented in ``orientation_rad``), uniform clutter; shuffled."""
    rng = np.random.default_rng(seed)
    scene = Scene([], [], [], [], [])
    for t, pos, ids in zip(truth.t_s, truth.pos, truth.ids, strict=True):
        det = rng.random(ids.size) < pd
        R = ground_error_covariances(rng, int(det.sum()), sigma_m, orientation_rad)
        z = pos[det] + (np.linalg.cholesky(R) @ rng.standard_normal((R.shape[0], 2, 1)))[:, :, 0]
        nc = rng.poisson(clutter_per_scan)
        zc = rng.uniform(0, area_m, (nc, 2))
        Rc = ground_error_covariances(rng, nc, sigma_m, orientation_rad)
        z, R = np.concatenate([z, zc]), np.concatenate([R, Rc])
        perm = rng.permutation(z.shape[0])
        scene.t_s.append(t)
        scene.truth_pos.append(pos)
        scene.truth_id.append(ids)
        scene.z.append(z[perm])
        scene.R.append(R[perm])
    return scene


def simulate(
    seed: int = 0, n_targets: int = 50, n_scans: int = 80, sigma_m: float = 5.0, pd: float = 0.9,
    clutter_per_scan: float = 5.0, area_m: float = 2000.0, leave_after: dict[int, int] | None = None,
    dt_jitter_s: float = 0.0,
) -> Scene:
    """A seeded scene: :func:`simulate_truth` seen by one sensor (:func:`detect`)."""
    truth = simulate_truth(seed, n_targets, n_scans, 0.5, area_m, leave_after, dt_jitter_s)
    return detect(truth, seed + 1000, sigma_m, pd, clutter_per_scan, area_m)


@dataclass
class Score:
    """Confirmed tracks scored against truth scan by scan, CLEAR-MOT style (Bernardin & Stiefelhagen 2008):
    a target keeps its track while it stays within ``max_dist_m``; the others are matched 1:1 by the
    Hungarian method within ``max_dist_m``; an id switch is a target's matched track id changing."""

    errors: np.ndarray  # position errors of matched confirmed tracks, scans after the warm-up
    id_switches: int
    unmatched_tracks: list[int]  # confirmed tracks matched to no target, per scan after the warm-up
    missed_targets: list[int]  # targets matched to no confirmed track, per scan after the warm-up
    matches: list[dict[int, int]]  # per scan, target -> matched track id


def match_clear_mot(
    last: dict[int, int], truth_id: np.ndarray, truth_pos: np.ndarray, track_id: np.ndarray,
    track_pos: np.ndarray, max_dist_m: float,
) -> list[tuple[int, int]]:
    """(track row, truth row) pairs of one scan; ``last`` maps target -> track id and is updated."""
    d = np.linalg.norm(track_pos[:, None, :] - truth_pos[None], axis=-1)
    rows = {int(t): i for i, t in enumerate(track_id)}
    pairs, used_k, used_t = [], set(), set()
    for j, target in enumerate(truth_id.tolist()):
        k = rows.get(last.get(target, -1))
        if k is not None and d[k, j] < max_dist_m:
            pairs.append((k, j))
            used_k.add(k)
            used_t.add(j)
    rk = [k for k in range(len(track_id)) if k not in used_k]
    rt = [j for j in range(len(truth_id)) if j not in used_t]
    if rk and rt:
        sub = d[np.ix_(rk, rt)]
        r, c = linear_sum_assignment(np.where(sub < max_dist_m, sub, 1e9))
        pairs += [(rk[a], rt[b]) for a, b in zip(r, c, strict=True) if sub[a, b] < max_dist_m]
    return pairs


def score(scene: Scene, outputs: list[Tracks], max_dist_m: float = 25.0, warmup: int = 8) -> Score:
    last: dict[int, int] = {}
    errors, switches, un_t, un_g, matches = [], 0, [], [], []
    for s, out in enumerate(outputs):
        tp, tid = scene.truth_pos[s], scene.truth_id[s]
        pairs = match_clear_mot(last, tid, tp, out.track_id, out.position, max_dist_m)
        for k, j in pairs:
            target, tr = int(tid[j]), int(out.track_id[k])
            switches += target in last and last[target] != tr
            last[target] = tr
        matches.append({int(tid[j]): int(out.track_id[k]) for k, j in pairs})
        if s >= warmup:
            errors.extend(np.linalg.norm(out.position[k] - tp[j]) for k, j in pairs)
            un_t.append(len(out) - len(pairs))
            un_g.append(tp.shape[0] - len(pairs))
    return Score(np.array(errors), int(switches), un_t, un_g, matches)


def run(tracker: Tracker, scene: Scene) -> list[Tracks]:
    return [tracker.step(t, z, R) for t, z, R in zip(scene.t_s, scene.z, scene.R, strict=True)]


# ----------------------------------------------------------------------------- ids


def test_track_id_layout_round_trips():
    ids = make_track_id(5, 300, np.array([1, 2, 2**32 - 1], dtype=np.uint64))
    uav, boot, seq = split_track_id(ids)
    assert uav.tolist() == [5, 5, 5] and boot.tolist() == [300] * 3 and seq.tolist() == [1, 2, 2**32 - 1]
    assert int(ids[0]) == int(make_track_id(5, 300, 1))


def test_allocator_is_monotonic_never_reuses_and_separates_boots_and_uavs():
    a = TrackIdAllocator(uav_id=2, boot=1)
    first, second = a.allocate(3), a.allocate(2)
    allids = np.concatenate([first, second])
    assert np.all(np.diff(allids.astype(np.int64)) > 0)
    restarted = TrackIdAllocator(uav_id=2, boot=2).allocate(5)  # a restart with the next boot counter
    other_uav = TrackIdAllocator(uav_id=3, boot=1).allocate(5)
    assert not set(allids.tolist()) & set(restarted.tolist())
    assert not set(allids.tolist()) & set(other_uav.tolist())
    assert restarted.min() > allids.max()
    assert a.allocate(0).shape == (0,)


def test_allocator_refuses_exhaustion_and_bad_fields():
    a = TrackIdAllocator(uav_id=1, boot=0, start_seq=2**32 - 2)
    a.allocate(2)
    with pytest.raises(IdSpaceExhaustedError):
        a.allocate(1)
    bad = (({"uav_id": 70000}, "uav_id"), ({"boot": -1}, "boot"), ({"start_seq": 2**33}, "start_seq"))
    for kw, field in bad:
        with pytest.raises(ValueError, match=field):
            TrackIdAllocator(**kw)


# ----------------------------------------------------------------------------- initiation maths


def test_three_point_initiation_reduces_to_eq7_on_uniform_spacing():
    rng = np.random.default_rng(0)
    z3 = rng.normal(size=(4, 3, 2)) * 50
    t3 = np.tile([0.0, 0.5, 1.0], (4, 1))
    np.testing.assert_allclose(initial_state_uneven(z3, t3), initial_state(z3, 0.5), rtol=1e-12, atol=1e-9)
    R3 = np.tile(np.eye(2) * 7.0**2, (4, 3, 1, 1))
    eq7 = np.tile(initial_covariance(7.0, 0.5), (4, 1, 1))
    np.testing.assert_allclose(initial_covariance_full(R3, t3), eq7, rtol=1e-12)


def test_three_point_covariance_is_the_covariance_of_the_initial_state():
    # Uneven spacing, three different correlated measurement covariances: Monte Carlo agrees with P(0).
    rng = np.random.default_rng(1)
    t3 = np.array([[0.0, 0.4, 1.1]])
    R3 = ground_error_covariances(rng, 3, 6.0)[None]
    P0 = initial_covariance_full(R3, t3)[0]
    m = 40_000
    noise = np.einsum("kij,mkj->mki", np.linalg.cholesky(R3[0]), rng.standard_normal((m, 3, 2)))
    x0 = initial_state_uneven(noise, np.tile(t3, (m, 1)))
    emp = np.cov(x0.T)
    sd = np.sqrt(np.diag(P0))
    np.testing.assert_allclose(emp / np.outer(sd, sd), P0 / np.outer(sd, sd), atol=0.03)
    assert np.all(np.linalg.eigvalsh(P0) > 0)


def test_initial_state_of_exact_quadratic_motion():
    # x(t) = 3 + 2 t + 0.5 a t^2 with a = 1.2: the divided differences are exact for the acceleration.
    t3 = np.array([[0.0, 0.3, 0.9]])
    a = np.array([1.2, -0.4])
    z3 = np.stack([np.array([3.0, -1.0]) + np.array([2.0, 5.0]) * t + 0.5 * a * t**2 for t in t3[0]])[None]
    x0 = initial_state_uneven(z3, t3)[0]
    np.testing.assert_allclose(x0[[0, 3]], z3[0, 2])
    np.testing.assert_allclose(x0[[2, 5]], a, rtol=1e-10)


def test_zero_mean_prior_is_the_information_form():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(3, 6, 6))
    P0 = A @ np.swapaxes(A, 1, 2) + np.eye(6)
    x0 = rng.normal(size=(3, 6)) * 10
    x1, P1 = condition_on_zero_mean_prior(x0, P0, (2, 5), 1.5)
    J = np.zeros((6, 6))
    J[2, 2] = J[5, 5] = 1.0 / 1.5**2
    info = np.linalg.inv(P0) + J
    np.testing.assert_allclose(P1, np.linalg.inv(info), rtol=1e-9, atol=1e-12)
    ref = np.linalg.solve(info, np.einsum("nij,nj->ni", np.linalg.inv(P0), x0)[..., None])[..., 0]
    np.testing.assert_allclose(x1, ref, rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------- config and input checks


@pytest.mark.parametrize(
    "field,value",
    [("alpha", 0.0), ("sigma_m", -1.0), ("gate_probability", 1.0), ("confirm_n", 0), ("confirm_n", 40),
     ("confirm_m", 6), ("tentative_max_misses", 0), ("max_speed_mps", float("nan")),
     ("init_exclusion_d2", -1.0), ("confirmed_max_misses", 2.5), ("max_dt_s", 0)],
)
def test_config_refuses_bad_fields_by_name(field, value):
    with pytest.raises(ValueError, match=f"TrackerConfig.{field}"):
        TrackerConfig(**{field: value})


def test_step_refuses_bad_input_naming_the_field():
    trk = Tracker()
    R = np.tile(np.eye(2) * 25.0, (2, 1, 1))
    trk.step(1.0, np.zeros((2, 2)), R)
    with pytest.raises(ValueError, match="t_s=0.5: earlier"):
        trk.step(0.5, np.zeros((2, 2)), R)
    with pytest.raises(ValueError, match=r"z\[1\]"):
        trk.step(1.5, np.array([[0.0, 0.0], [np.nan, 1.0]]), R)
    with pytest.raises(ValueError, match=r"R\[0\]"):
        trk.step(1.5, np.zeros((2, 2)), np.stack([np.diag([25.0, -1.0]), np.eye(2)]))
    with pytest.raises(ValueError, match="R has shape"):
        trk.step(1.5, np.zeros((2, 2)), np.eye(2))
    with pytest.raises(ValueError, match="max_dt_s"):
        trk.step(100.0, np.zeros((2, 2)), R)
    assert trk.t_s == 1.0  # refused scans change nothing


# ----------------------------------------------------------------------------- life cycle


def _one_target_scans(n: int, pd_pattern: str | None = None, seed: int = 0):
    rng = np.random.default_rng(seed)
    R1 = np.eye(2) * 16.0
    for s in range(n):
        t = 0.5 * s
        truth = np.array([100.0 + 12.0 * t, 50.0 - 5.0 * t])
        if pd_pattern is not None and pd_pattern[s] == "0":
            yield t, np.empty((0, 2)), np.empty((0, 2, 2)), truth
        else:
            yield t, truth[None] + rng.normal(size=(1, 2)) * 4.0, R1[None], truth


def test_track_starts_on_three_detections_and_confirms_on_the_fourth():
    trk = Tracker(ids=TrackIdAllocator(uav_id=4, boot=9))
    counts = []
    for t, z, R, _ in _one_target_scans(6):
        out = trk.step(t, z, R)
        counts.append((len(trk), len(out)))
    # scans 1-2: candidates only; scan 3: a tentative track; scan 4: confirmed (4 of 5)
    assert counts[:4] == [(0, 0), (0, 0), (1, 0), (1, 1)]
    assert out.track_id.tolist() == [int(make_track_id(4, 9, 1))]
    assert out.n_updates.tolist() == [6] and not out.coasting[0]


def test_confirmed_track_coasts_then_is_deleted_when_the_target_leaves():
    cfg = TrackerConfig(confirmed_max_misses=4)
    trk = Tracker(cfg)
    pattern = "1" * 10 + "0" * 8
    alive = []
    for t, z, R, truth in _one_target_scans(len(pattern), pattern):
        out = trk.step(t, z, R)
        alive.append(len(out))
        if len(out) and out.coasting[0]:
            assert np.linalg.norm(out.position[0] - truth) < 30.0  # coasting on the prediction
    # detections stop at scan 10; misses 1..3 coast, the 4th deletes
    assert alive[9] == 1 and alive[10:13] == [1, 1, 1] and alive[13:] == [0] * 5


def test_tentative_track_without_confirmation_is_deleted():
    trk = Tracker()
    pattern = "111" + "0" * 4  # three points make a tentative track; no fourth
    for t, z, R, _ in _one_target_scans(len(pattern), pattern):
        assert len(trk.step(t, z, R)) == 0
    assert len(trk) == 0


def test_a_missed_scan_during_initiation_is_tolerated_when_configured():
    pattern = "1101111"
    started = {}
    for waits in (1, 0):
        trk = Tracker(TrackerConfig(init_max_misses=waits))
        started[waits] = []
        for t, z, R, _ in _one_target_scans(len(pattern), pattern):
            trk.step(t, z, R)
            started[waits].append(len(trk))
    assert started[1][:4] == [0, 0, 0, 1]  # points at scans 0, 1, 3: a track at scan 3
    assert started[0][:5] == [0, 0, 0, 0, 0] and started[0][5] == 1  # needs scans 3, 4, 5


def test_a_track_living_on_stray_detections_is_deleted_by_the_keep_rule():
    # confirmed, then a detection only every third scan: never six misses in a row, but 3 of 8 fails
    pattern = "1" * 8 + "100" * 8
    alive = {}
    for keep_m in (3, 0):
        trk = Tracker(TrackerConfig(keep_m=keep_m))
        alive[keep_m] = [len(trk.step(t, z, R)) for t, z, R, _ in _one_target_scans(len(pattern), pattern)]
    assert alive[0][-1] == 1  # without the rule it lives on
    assert alive[3][8] == 1 and alive[3][-1] == 0 and 0 in alive[3][8:20]


def test_fast_or_jumping_points_do_not_start_tracks():
    trk = Tracker(TrackerConfig(max_speed_mps=40.0))
    R = np.eye(2)[None] * 4.0
    # 60 m per 0.5 s = 120 m/s: beyond max speed, never linked
    for s in range(6):
        trk.step(0.5 * s, np.array([[60.0 * s, 0.0]]), R)
    assert len(trk) == 0 and trk.counters["tracks_started"] == 0


def _crossing_keeps_ids(seed: int) -> bool:
    """Two targets crossing at 30 degrees at 12 m/s, noise 3 m, pd 1: do both keep their tracks?"""
    rng = np.random.default_rng(seed)
    trk = Tracker()
    R = np.tile(np.eye(2) * 9.0, (2, 1, 1))
    ids_by_target: dict[int, set[int]] = {0: set(), 1: set()}
    for s in range(60):
        t = 0.5 * s
        d = 12.0 * (t - 15.0)
        truth = np.array([[d, 0.0], [d * np.cos(np.pi / 6), d * np.sin(np.pi / 6)]])
        z = truth + rng.normal(size=(2, 2)) * 3.0
        out = trk.step(t, z, R)
        if len(out) == 2 and abs(t - 15.0) >= 5.0:  # scored where they are >= 31 m apart
            dist = np.linalg.norm(out.position[:, None] - truth[None], axis=-1)
            for target in (0, 1):
                ids_by_target[target].add(int(out.track_id[np.argmin(dist[:, target])]))
    return len(ids_by_target[0]) == 1 and len(ids_by_target[1]) == 1 and ids_by_target[0] != ids_by_target[1]


def test_crossing_targets_keep_their_ids():
    kept = [_crossing_keeps_ids(seed) for seed in range(10)]
    assert sum(kept) >= 8  # a 30-degree crossing 3 m-noise apart: rarely swapped


# ----------------------------------------------------------------------------- a multi-target scene


@pytest.fixture(scope="module")
def scene_run():
    leave = {i: 50 for i in range(5)}  # five targets leave the view at scan 50
    scene = simulate(seed=42, n_targets=50, n_scans=90, leave_after=leave)
    trk = Tracker(ids=TrackIdAllocator(uav_id=3, boot=7, start_seq=1000))
    return scene, trk, run(trk, scene)


def test_multi_target_one_confirmed_track_per_target(scene_run):
    scene, trk, outputs = scene_run
    sc = score(scene, outputs)
    # after the warm-up, almost every target has a confirmed track and almost no track is spurious
    assert np.mean(sc.missed_targets) < 0.03 * 50
    # spurious tracks: none to speak of, except the five that coast for a few scans after their target left
    leave_window = range(50 - 8, 50 - 8 + trk.config.confirmed_max_misses)
    assert np.mean([u for i, u in enumerate(sc.unmatched_tracks) if i not in leave_window]) < 0.2
    assert abs(len(outputs[-1]) - 45) <= 1
    # paper-level noise (~5 m): the filtered error is below the measurement noise
    assert np.mean(sc.errors) < 4.5
    assert np.percentile(sc.errors, 99) < 15.0


def test_multi_target_few_id_switches(scene_run):
    scene, _, outputs = scene_run
    sc = score(scene, outputs)
    # 50 targets x 90 scans at 5-20 m/s with 6 m/s^2 turns; seeds 42-49 give 0-5 switches (mean 2),
    # each at a close encounter of two targets
    assert sc.id_switches <= 6


def test_tracks_of_targets_that_left_are_deleted(scene_run):
    scene, trk, outputs = scene_run
    sc = score(scene, outputs)
    left = [sc.matches[49][target] for target in range(5)]  # their tracks at the last scan they were seen
    assert len(left) == 5
    m = trk.config.confirmed_max_misses
    for s in range(50, 90):
        present = set(outputs[s].track_id.tolist()) & set(left)
        # they coast for a few scans; the m-th miss (at the latest) deletes them
        if s < 52:
            assert present == set(left), s
        if s >= 49 + m:
            assert present == set(), s


def test_ids_unique_monotonic_and_prefixed(scene_run):
    _, trk, outputs = scene_run
    seen = sorted({int(i) for out in outputs for i in out.track_id})
    uav, boot, seq = split_track_id(np.array(seen, dtype=np.uint64))
    assert set(uav.tolist()) == {3} and set(boot.tolist()) == {7}
    assert seq.min() >= 1000 and seq.max() < trk.ids.next_seq
    for out in outputs:
        assert len(set(out.track_id.tolist())) == len(out)
    # ids of new tracks increase with their start time
    births = {}
    for out in outputs:
        for i, age in zip(out.track_id.tolist(), out.age_s.tolist(), strict=True):
            births.setdefault(i, out.t_s - age)
    order = sorted(births, key=lambda i: (births[i], i))
    assert order == sorted(births)


def test_irregular_scan_intervals_are_tracked():
    scene = simulate(seed=8, n_targets=30, n_scans=70, dt_jitter_s=0.2)
    trk = Tracker()
    sc = score(scene, run(trk, scene))
    assert np.mean(sc.missed_targets) < 1.0
    assert np.mean(sc.errors) < 5.0
    assert sc.id_switches <= 2


def test_deterministic():
    scene = simulate(seed=3, n_targets=20, n_scans=30)
    a = run(Tracker(), scene)[-1]
    b = run(Tracker(), scene)[-1]
    np.testing.assert_array_equal(a.track_id, b.track_id)
    np.testing.assert_array_equal(a.state, b.state)
