"""groundlink.maths.weave (the joint weave test) and the features built on it and on path length."""

from __future__ import annotations

import numpy as np
import pytest

from groundlink.behaviours import FeatureParams, Kinematics, load_library
from groundlink.behaviours.features import compute
from groundlink.maths.weave import (
    WHITE_SHARE,
    gls_filter,
    lateral_offsets,
    step_filter,
    weave_evidence,
    weave_filter,
    weave_template,
)

DT = 0.5
N = 46


def _track(lateral: np.ndarray, speed: float = 12.0, heading: float = 0.7) -> np.ndarray:
    """(K, 2) positions along a straight road at ``heading`` with a lateral offset (K,) (left positive)."""
    t = DT * np.arange(lateral.size)
    u = np.array([np.cos(heading), np.sin(heading)])
    nrm = np.array([-u[1], u[0]])
    return speed * t[:, None] * u + lateral[:, None] * nrm + np.array([300.0, -200.0])


def test_unblurred_template_is_the_section_63_weave():
    d = weave_template(N, DT, 4.0, 3.5, 2.0, 1.0)
    t = DT * np.arange(N)
    t0 = t[-1] - 1.0 - 13.5  # 2 periods + gap + one change
    assert d[t < t0].max() == 0.0 and abs(d[-1]) < 1e-12
    assert d[(t >= t0 + 2.0) & (t <= t0 + 4.0)] == pytest.approx(1.0)  # out to the left, 2 s there
    assert d[(t >= t0 + 9.5) & (t <= t0 + 11.5)] == pytest.approx(-1.0)  # then to the right
    blurred = weave_template(N, DT, 4.0, 3.5, 2.0, 1.0, blur_s=1.7)
    assert 0.5 < blurred.max() < 1.0 and -1.0 < blurred.min() < -0.5  # the smoother's blur lowers the peaks
    assert blurred.sum() == pytest.approx(d.sum(), abs=0.5)  # ... and keeps the shape's balance


def test_a_weave_that_does_not_fit_is_refused():
    with pytest.raises(ValueError, match="does not fit"):
        weave_template(20, DT, 4.0, 3.5, 2.0, 1.0)
    with pytest.raises(ValueError, match="period_s=0"):
        weave_template(N, DT, 0.0, 3.5, 2.0, 1.0)
    with pytest.raises(ValueError, match="no weave template fits"):
        weave_filter(20, DT, 1.0, 2.6)
    with pytest.raises(ValueError, match="sigma_m=0"):
        weave_filter(N, DT, 0.0, 2.6)


@pytest.mark.parametrize("amplitude", [3.5, -3.5])
def test_amplitude_recovered_whatever_the_road_offset_tilt_and_direction(amplitude):
    filt = weave_filter(N, DT, 1.0, 2.6, post_s=0.5)
    t = DT * np.arange(N)
    lateral = 1.7 + 0.05 * t + amplitude * filt.templates[0]
    for heading in (0.0, 2.0, -2.5):
        z, A = weave_evidence(_track(lateral, heading=heading)[None], filt)
        assert A[0] == pytest.approx(amplitude, abs=0.15)  # the chord tilts by the tilt itself: ~0.05 rad
        assert z[0] == pytest.approx(A[0] / filt.std[0])


def test_z_is_unit_normal_under_the_noise_model():
    rng = np.random.default_rng(3)
    sigma, tau = 1.1, 2.64
    t = DT * np.arange(N)
    d = t[:, None] - t[None, :]
    R = sigma**2 * ((1 - WHITE_SHARE) * np.exp(-0.5 * (d / tau) ** 2) + WHITE_SHARE * np.eye(N))
    noise = rng.multivariate_normal(np.zeros(N), R, size=3000)
    filt = weave_filter(N, DT, sigma, tau, post_s=0.5)
    A = noise @ filt.weights[0]
    assert np.std(A / filt.std[0]) == pytest.approx(1.0, abs=0.05)
    assert abs(np.mean(A)) < 0.05


def test_a_single_lane_change_is_explained_better_by_the_rival():
    lateral = np.where(np.arange(N) * DT > 12.0, 3.5, 0.0)
    xy = _track(np.convolve(lateral, np.ones(5) / 5, mode="same"))
    z_w, _ = weave_evidence(xy[None], weave_filter(N, DT, 1.1, 2.64, post_s=0.5))
    z_s, _ = weave_evidence(xy[None], step_filter(N, DT, 1.1, 2.64))
    assert abs(z_s[0]) > 2 * abs(z_w[0])


def test_gls_filter_weights_are_unbiased_for_each_template_and_blind_to_offset_and_tilt():
    temps = np.stack([np.sin(np.arange(N) / 4.0), np.cos(np.arange(N) / 5.0)])
    f = gls_filter(temps, DT, 1.0, 2.0)
    assert np.einsum("mn,mn->m", f.weights, temps) == pytest.approx(np.ones(2), abs=1e-8)
    assert f.weights @ np.ones(N) == pytest.approx(np.zeros(2), abs=1e-8)
    assert f.weights @ np.arange(N) == pytest.approx(np.zeros(2), abs=1e-6)
    assert lateral_offsets(_track(np.zeros(N))[None]) == pytest.approx(np.zeros((1, N)), abs=1e-9)


# ---------------------------------------------------------------- features: weave_z, u_turn_deg


def _kin(xy: np.ndarray) -> Kinematics:
    t = DT * np.arange(xy.shape[0])
    return Kinematics(t, xy, np.gradient(xy, DT, axis=0))


def _weave_lateral(K: int, start_s: float) -> np.ndarray:
    t = DT * np.arange(K)
    out = np.zeros(K)
    for sign, at in ((1, 0.0), (-1, 4.0), (-1, 7.5), (1, 11.5)):
        u = np.clip((t - start_s - at) / 2.0, 0.0, 1.0)
        out += sign * 3.5 * u**3 * (10 - 15 * u + 6 * u**2)
    return out


def test_weave_z_fires_on_a_weave_at_030_of_the_papers_noise_and_not_on_a_straight_drive():
    rng = np.random.default_rng(11)
    lib = load_library("default")
    p = lib.features
    K = 130
    # smoothed-like noise: white noise through a 1.7 s Gaussian blur, ~0.3 m
    g = np.exp(-0.5 * (np.arange(-8, 9) * DT / 1.7) ** 2)
    noise = np.convolve(rng.normal(0.0, 0.3, K + 16), g / np.linalg.norm(g), mode="valid")[:K]
    blur = g / g.sum()
    weave = np.convolve(np.pad(_weave_lateral(K, 31.5), 8, mode="edge"), blur, mode="valid")
    z = compute("weave_z", _kin(_track(weave + noise)), 46, p)
    t = DT * np.arange(K)
    # z is in units of the paper's noise (weave_sigma_m): a clean 3.5 m weave stands at ~3.5-4
    assert z[(t >= 31.5) & (t <= 46.5)].max() > 3.0
    assert z[t < 31.5].max() < 2.4  # no window before the weave holds it
    straight = compute("weave_z", _kin(_track(noise)), 46, p)
    assert straight.max() < 2.4
    assert (compute("weave_z", _kin(_track(weave + noise)), 20, p) == 0.0).all()  # window too short: 0


def test_weave_z_is_zero_across_a_turn_or_a_stop():
    p = FeatureParams()
    K = 100
    t = DT * np.arange(K)
    heading = np.where(t < 25.0, 0.0, np.pi / 2)  # a 90 deg junction turn at 25 s
    vel = 10.0 * np.stack([np.cos(heading), np.sin(heading)], 1)
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(vel[:-1] * DT, axis=0)])
    z = compute("weave_z", Kinematics(t, xy, vel), 46, p)
    assert (z[(t > 25.0) & (t < 25.0 + 22.0)] == 0.0).all()
    slow = compute("weave_z", _kin(_track(_weave_lateral(K, 20.0), speed=2.0)), 46, p)
    assert (slow == 0.0).all()  # below moving_speed_mps the window is not a drive


def _drive(legs: list[tuple[float, float]], speed: float = 8.0) -> Kinematics:
    """Straight legs (heading rad, length m) joined by arcs of 8 m radius, sampled at 2 Hz."""
    pts, psi, pos = [], legs[0][0], np.zeros(2)
    ds = speed * DT
    for i, (h, length) in enumerate(legs):
        if i:
            turn = np.angle(np.exp(1j * (h - psi)))
            n_arc = max(int(abs(turn) * 8.0 / ds), 1)
            for _ in range(n_arc):
                psi += turn / n_arc
                pos = pos + ds * np.array([np.cos(psi), np.sin(psi)])
                pts.append(pos)
        psi = h
        for _ in range(int(length / ds)):
            pos = pos + ds * np.array([np.cos(psi), np.sin(psi)])
            pts.append(pos)
    return _kin(np.array(pts))


def test_u_turn_deg_sees_a_u_turn_not_a_drive_round_a_block():
    p = load_library("default").features
    u_turn = _drive([(0.0, 150.0), (np.pi, 150.0)])
    assert compute("u_turn_deg", u_turn, 60, p).max() > 170
    block = _drive([(0.0, 150.0), (np.pi / 2, 110.0), (np.pi, 150.0)])  # right, right: 180 deg by 110 m
    assert compute("turn_back_deg", block, 60, p).max() > 150  # the window's chords call it a turn back
    assert compute("u_turn_deg", block, 60, p).max() < 100  # the path says it is not
    assert compute("u_turn_deg", block, 60, FeatureParams(u_turn_path_m=200.0)).max() > 170


def test_u_turn_deg_ignores_the_jitter_of_a_standstill():
    rng = np.random.default_rng(5)
    K = 140
    t = DT * np.arange(K)
    speed = np.where((t > 20.0) & (t < 50.0), 0.0, 10.0)
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum((speed[:-1, None] * [1.0, 0.0]) * DT, axis=0)])
    xy = xy + np.where((speed > 0)[:, None], 0.0, rng.normal(0.0, 1.0, (K, 2)))  # a stop's noisy estimates
    vel = np.column_stack([speed, np.zeros(K)]) + np.where((speed > 0)[:, None], 0.0, 1.5)  # ~1.5 m/s noise
    assert compute("u_turn_deg", Kinematics(t, xy, vel), 60, load_library("default").features).max() < 60


def test_an_overtake_is_explained_better_by_the_pair_rival():
    t = DT * np.arange(N)
    u1, u2 = np.clip((t - 8.0) / 4.0, 0, 1), np.clip((t - 16.0) / 4.0, 0, 1)
    lateral = 3.5 * (u1**3 * (10 - 15 * u1 + 6 * u1**2) - u2**3 * (10 - 15 * u2 + 6 * u2**2))
    xy = _track(lateral)
    z_w, _ = weave_evidence(xy[None], weave_filter(N, DT, 1.1, 2.64, post_s=0.5))
    single = step_filter(N, DT, 1.1, 2.64, (2.0, 4.0))
    pairs = step_filter(N, DT, 1.1, 2.64, (2.0, 4.0), pairs=True)
    assert pairs.weights.shape[0] > single.weights.shape[0]
    z_p, _ = weave_evidence(xy[None], pairs)
    assert abs(z_p[0]) > 0.8 * abs(weave_evidence(xy[None], single)[0][0])
    assert abs(z_p[0]) > 1.25 * abs(z_w[0])  # the joint test's rival ratio 0.8 refuses it


def _scaled_weave_lateral(K: int, start_s: float, scale: float) -> np.ndarray:
    """Section 6.3's weave with its dwell (4 s) and gap (3.5 s) times ``scale``, 2 s lane changes."""
    t = DT * np.arange(K)
    out = np.zeros(K)
    for sign, at in ((1, 0.0), (-1, 4.0 * scale), (-1, 7.5 * scale), (1, 11.5 * scale)):
        u = np.clip((t - start_s - at) / 2.0, 0.0, 1.0)
        out += sign * 3.5 * u**3 * (10 - 15 * u + 6 * u**2)
    return out


def test_default_template_bank_catches_a_slower_weave_the_single_template_misses():
    """The default library's nine templates (weave_spread_s; default.toml gives the measured fall-off):
    at 0.3 of the paper's noise a weave 1.5 times slower than Section 6.3's (dwell 6 s) passes the weaving
    rule's threshold, with Section 6.3's template alone it does not; quicker and slower weaves pass too."""
    rng = np.random.default_rng(11)
    lib = load_library("default")
    p = lib.features
    assert p.weave_spread_s > 0
    (rule,) = [r for r in lib.rules if r.name == "weaving"]
    threshold = rule.when[0].min
    K = 140
    g = np.exp(-0.5 * (np.arange(-8, 9) * DT / 1.7) ** 2)
    noise = np.convolve(rng.normal(0.0, 0.3, K + 16), g / np.linalg.norm(g), mode="valid")[:K]
    t = DT * np.arange(K)
    single = FeatureParams(**{**p.__dict__, "weave_spread_s": 0.0})
    for scale, single_passes in ((0.8, None), (1.0, True), (1.25, None), (1.5, False)):
        lateral = np.convolve(np.pad(_scaled_weave_lateral(K, 31.5, scale), 8, mode="edge"), g / g.sum(),
                              mode="valid")
        kin = _kin(_track(lateral + noise))
        in_window = (t >= 31.5) & (t <= 31.5 + 11.5 * scale + 3.5)
        z = compute("weave_z", kin, 46, p)
        assert z[in_window].max() >= threshold, scale
        assert z[t < 31.5].max() < threshold
        if single_passes is not None:
            assert (compute("weave_z", kin, 46, single)[in_window].max() >= threshold) == single_passes, scale
    assert compute("weave_z", _kin(_track(noise)), 46, p).max() < threshold
