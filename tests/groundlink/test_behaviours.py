"""Behaviour libraries: the paper's rules, the project's rules, features, and refusals of bad rules."""

from __future__ import annotations

import numpy as np
import pytest

from groundlink.behaviours import (
    FEATURES,
    FeatureParams,
    Kinematics,
    evaluate,
    load_library,
    parse_library,
)
from groundlink.behaviours.features import compute
from groundlink.toml_lines import ConfigError

PAPER = load_library("paper")
DEFAULT = load_library("default")
DT = 0.5


def modes_of(s: str) -> np.ndarray:
    return np.array([int(c) for c in s])


def raised_names(library, s: str, kin=None) -> set[tuple[str, str]]:
    """Behaviours raised anywhere on the mode string; kinematics default to a straight 10 m/s run."""
    if kin is None:
        kin = path(np.full(len(s), 10.0), np.zeros(len(s)))
    return {(r.name, r.level) for per in evaluate(library, modes_of(s), kin) for r in per}


def path(speed: np.ndarray, yaw_rate: np.ndarray, heading0: float = 0.3) -> Kinematics:
    """Kinematics of a vehicle driven by a speed and a yaw-rate history, sampled at 2 Hz."""
    t = DT * np.arange(speed.size)
    psi = heading0 + np.concatenate([[0.0], np.cumsum(yaw_rate[:-1]) * DT])
    vel = speed[:, None] * np.stack([np.cos(psi), np.sin(psi)], -1)
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(vel[:-1] * DT, axis=0)])
    return Kinematics(t, xy, vel)


# ------------------------------------------------------------------ the paper's rules (Section 6.4)


def test_paper_library_holds_the_paper_rules():
    assert [(r.name, r.level, r.window) for r in PAPER.rules] == [
        ("lane-change", "suspicious", 30),
        ("weaving", "worrying", 30),
        ("4742-exact", "suspicious", 5),
        ("4742-approximate", "suspicious", 5),
    ]


def test_paper_weaving_needs_four_lane_change_symbols_and_a_rapid_one_in_15_s():
    quiet = "4" * 40
    assert raised_names(PAPER, quiet) == {("4742-approximate", "suspicious")}  # '44444': ERRATA 11
    weave = "4" * 10 + "2224" + "7" + "4" * 20  # '2','2','2','7' (4 > 3) and '47'... '27' absent
    got = raised_names(PAPER, weave)
    assert ("lane-change", "suspicious") in got and ("weaving", "worrying") not in got
    weave = "4" * 10 + "2227" + "4" * 20  # '27' adjacent: a rapid lane change
    assert ("weaving", "worrying") in raised_names(PAPER, weave)
    # more than 15 s apart, the symbols are never in one 30-sample window
    apart = "4" * 5 + "22" + "4" * 30 + "27" + "4" * 5
    assert ("weaving", "worrying") not in raised_names(PAPER, apart)


def test_paper_exact_4742_misses_the_variant_the_approximate_rule_catches():
    per = evaluate(PAPER, modes_of("4444447442444444"))
    names = [{r.name for r in p} for p in per]
    assert not any("4742-exact" in n for n in names)  # Figure 13: exact matching misses '47442'
    hit = [k for k, n in enumerate(names) if "4742-approximate" in n]
    assert hit  # Figure 14: approximate matching catches it
    ev = next(r for r in per[hit[0]] if r.name == "4742-approximate").evidence
    assert ev["approx[4742]"] <= 3
    assert ("4742-exact", "suspicious") in raised_names(PAPER, "44474244")


# ------------------------------------------------------------------ the project's rules on mode strings


def test_default_weaving_is_the_joint_test_of_the_positions_not_a_count_of_mode_symbols():
    lane = "4" * 6
    three = lane + "2222" + lane + "7777" + lane + "2222" + lane  # three events in 17 s, both ways
    # on a straight 10 m/s path the mode string alone raises no weaving (the paper's rule would)
    assert ("weaving", "worrying") not in raised_names(DEFAULT, three)
    assert ("weaving", "worrying") in raised_names(PAPER, "4" * 10 + "2227" + "4" * 20)
    rule = next(r for r in DEFAULT.rules if r.name == "weaving")
    assert rule.level == "worrying" and [c.feature for c in rule.when] == ["weave_z"]
    # the weave in the positions (left 3.5 m and back 4 s later, right 3.5 s after that and back)
    n = 100
    t = DT * np.arange(n)
    lateral = np.zeros(n)
    for sign, at in ((1, 30.0), (-1, 34.0), (-1, 37.5), (1, 41.5)):
        u = np.clip((t - at) / 2.0, 0.0, 1.0)
        lateral += sign * 3.5 * u**3 * (10 - 15 * u + 6 * u**2)
    g = np.exp(-0.5 * (np.arange(-7, 8) * DT / 1.7) ** 2)
    lateral = np.convolve(np.pad(lateral, 7, mode="edge"), g / g.sum(), mode="valid")  # the smoother's blur
    u, nrm = np.array([np.cos(0.3), np.sin(0.3)]), np.array([-np.sin(0.3), np.cos(0.3)])
    xy = 12.0 * t[:, None] * u + lateral[:, None] * nrm
    kin = Kinematics(t, xy, np.gradient(xy, DT, axis=0))
    per = evaluate(DEFAULT, modes_of("4" * n), kin)
    when = [t[k] for k, p in enumerate(per) if any(r.name == "weaving" for r in p)]
    assert when and 41.5 <= min(when) <= 46.0  # once the weave is complete
    straight = path(np.full(n, 12.0), np.zeros(n))
    assert ("weaving", "worrying") not in raised_names(DEFAULT, "4" * n, straight)


def test_default_4742_catches_the_paper_cases_and_the_abrupt_one_not_steady_driving():
    for s in ["4447774422244", "44477744442224", "4437774422244", "444777222444"]:
        got = raised_names(DEFAULT, s)
        assert ("4742-like", "suspicious") in got, s
    assert ("rapid-lane-change", "suspicious") in raised_names(DEFAULT, "444777222444")  # abrupt: 7 then 2
    for s in ["4" * 30, "4545454545", "4447774444444", "4442224447774"]:  # left then right is not '4742'
        assert ("4742-like", "suspicious") not in raised_names(DEFAULT, s), s
    slow_overtake = "444" + "7777" + "4" * 20 + "2222" + "444"  # 10 s apart: an ordinary overtake
    assert ("4742-like", "suspicious") not in raised_names(DEFAULT, slow_overtake)


# ------------------------------------------------------------------ features and the rules that use them


def test_turn_back_fires_on_a_u_turn_not_on_a_junction_turn():
    n = 80
    speed = np.full(n, 8.0)
    yaw = np.zeros(n)
    yaw[30:38] = np.pi / 4.0  # 180 deg in 4 s
    kin = path(speed, yaw)
    assert compute("turn_back_deg", kin, 60).max() > 170
    assert ("turn-back", "suspicious") in raised_names(DEFAULT, "4" * n, kin)
    yaw[34:38] = 0.0  # 90 deg only
    assert ("turn-back", "suspicious") not in raised_names(DEFAULT, "4" * n, path(speed, yaw))


def test_turn_back_by_a_three_point_turn_through_stops():
    # 10 m/s east, stop, 3 m/s reversing west (velocity turns through a standstill), then west
    speed = np.concatenate([np.full(30, 10.0), np.zeros(6), np.full(30, 10.0)])
    heading = np.concatenate([np.zeros(36), np.full(30, np.pi)])
    t = DT * np.arange(speed.size)
    vel = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1)
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(vel[:-1] * DT, axis=0)])
    kin = Kinematics(t, xy, vel)
    assert compute("heading_change_deg", kin, 60).max() == 0.0  # no moving heading increments
    assert ("turn-back", "suspicious") in raised_names(DEFAULT, "4" * 66, kin)


def test_loitering_after_three_minutes_stopped_not_at_a_red_light():
    speed = np.concatenate([np.full(20, 10.0), np.zeros(120), np.full(20, 10.0)])  # 60 s stop
    kin = path(speed, np.zeros(speed.size))
    assert ("loitering", "suspicious") not in raised_names(DEFAULT, "4" * speed.size, kin)
    speed = np.concatenate([np.full(20, 10.0), np.zeros(400), np.full(20, 10.0)])  # 200 s stop
    kin = path(speed, np.zeros(speed.size))
    per = evaluate(DEFAULT, modes_of("4" * speed.size), kin)
    first = min(k for k, p in enumerate(per) if any(r.name == "loitering" for r in p))
    assert kin.t_s[first] - kin.t_s[20] == pytest.approx(180.0, abs=1.0)
    np.testing.assert_allclose(compute("stopped_s", kin, 30)[100], 14.5)  # 29 stopped intervals in the window


def _blocks(loops: int) -> Kinematics:
    side, v = 120, 8.0  # a 120 m square at 8 m/s: 15 s a side, each corner 90 deg in 2 s
    seg = int(side / v / DT)
    speed, yaw = [], []
    for _ in range(4 * loops):
        speed += [v] * seg
        yaw += [0.0] * (seg - 4) + [np.pi / 4] * 4  # 90 deg over 2 s
    return path(np.array(speed), np.array(yaw))


def test_circling_the_same_blocks():
    once, twice = _blocks(1), _blocks(2)
    n1, n2 = once.t_s.size, twice.t_s.size
    assert ("circling", "suspicious") in raised_names(DEFAULT, "4" * n1, once)
    assert ("circling-again", "worrying") not in raised_names(DEFAULT, "4" * n1, once)
    assert ("circling-again", "worrying") in raised_names(DEFAULT, "4" * n2, twice)
    # a staircase route turns as often but never comes back
    n = 240
    yaw = np.zeros(n)
    for k in range(20, n, 40):
        yaw[k : k + 4] = (np.pi / 4) * (1 if (k // 40) % 2 else -1)
    stairs = path(np.full(n, 8.0), yaw)
    got = raised_names(DEFAULT, "4" * n, stairs)
    assert ("circling", "suspicious") not in got and compute("closest_return_m", stairs, 480).min() > 100


def test_erratic_speed_needs_reversals_and_spread():
    n = 120
    t = DT * np.arange(n)
    erratic = path(10 + 5 * np.sin(2 * np.pi * t / 8), np.zeros(n))
    s = "".join("4" if np.cos(2 * np.pi * tk / 8) > 0 else "5" for tk in t)  # what the classifier gives
    assert ("erratic-speed", "suspicious") in raised_names(DEFAULT, s, erratic)
    steady = path(np.full(n, 10.0), np.zeros(n))
    assert ("erratic-speed", "suspicious") not in raised_names(DEFAULT, s, steady)  # modes alone: not enough


def test_features_on_a_straight_run():
    kin = path(np.full(40, 10.0), np.zeros(40))
    np.testing.assert_allclose(compute("path_length_m", kin, 10)[20:], 45.0)
    np.testing.assert_allclose(compute("net_displacement_m", kin, 10)[20:], 45.0)
    np.testing.assert_allclose(compute("speed_mean_mps", kin, 10), 10.0)
    np.testing.assert_allclose(compute("speed_std_mps", kin, 10), 0.0, atol=1e-9)
    assert set(FEATURES) >= {"heading_change_deg", "closest_return_m"}
    with pytest.raises(ValueError, match="not one of"):
        compute("wobble", kin, 10)
    with pytest.raises(ValueError, match="needs the track's kinematics"):
        evaluate(DEFAULT, modes_of("4" * 10))
    assert FeatureParams().return_path_m == DEFAULT.features.return_path_m


# ------------------------------------------------------------------ the library is data


def test_an_operator_adds_a_rule_without_code():
    text = '''name = "mine"

[[rule]]
name = "turn-and-stop"
level = "suspicious"
window = 10
when = [{ count = ["10"], min = 1 }]
'''
    lib = parse_library(text, "mine.toml")
    assert raised_names(lib, "44441110444") == {("turn-and-stop", "suspicious")}
    assert raised_names(lib, "44441114444") == set()


RULE = '''name = "mine"

[costs.c]
classes = { forward = "3456" }
indel = { forward = 0.5 }

[[rule]]
name = "one"
level = "suspicious"
when = [{ count = ["2"], min = 1 }]

[[rule]]
name = "two"
level = "worrying"
window = 20
when = [{ approx = "4742", width = 5, max_distance = 1, costs = "c" }]
'''


@pytest.mark.parametrize(
    ("old", "new", "line", "reason"),
    [
        ('level = "worrying"', 'level = "alarming"', 12, "'alarming' is not one of suspicious, worrying"),
        ('{ count = ["2"], min = 1 }', '{ count = ["2"] }', 7, "needs min or max"),
        ('{ count = ["2"], min = 1 }', '{ count = ["9"], min = 1 }', 7, "'9' is not a mode symbol"),
        ('{ count = ["2"], min = 1 }', '{ tally = ["2"], min = 1 }', 7, "needs exactly one of count, runs"),
        ('{ count = ["2"], min = 1 }', '{ feature = "wobble", min = 1 }', 7, "'wobble' is not one of"),
        ('{ count = ["2"], min = 1 }', '{ count = ["2"], min = 1, width = 3 }', 7, "not a key of a count"),
        ('costs = "c"', 'costs = "d"', 12, "'d' is not a \\[costs.NAME\\] table"),
        ("width = 5", "width = 50", 12, "50 exceeds the rule's window=20"),
        ("max_distance = 1, ", "", 12, "max_distance: missing"),
        ('name = "two"', 'name = "one"', 12, "'one' is used by an earlier rule"),
        ("window = 20", "window = 0", 12, "window: 0 must be an integer >= 1"),
        ("indel = { forward = 0.5 }", "indel = { sideways = 0.5 }", 5, "class 'sideways' is not defined"),
        ('when = [{ count = ["2"], min = 1 }]', "when = []", 7, "non-empty list of conditions"),
        ('level = "suspicious"', 'level = "suspicious', 9, "TOML syntax error"),
    ],
)
def test_a_malformed_rule_is_refused_with_line_and_reason(old, new, line, reason):
    assert old in RULE
    with pytest.raises(ConfigError, match=reason) as err:
        parse_library(RULE.replace(old, new, 1), "mine.toml")
    assert err.value.line == line, str(err.value)
    assert str(err.value).startswith(f"mine.toml:{line}: ")


def test_the_good_rule_text_loads():
    lib = parse_library(RULE, "mine.toml")
    assert [r.name for r in lib.rules] == ["one", "two"] and lib.rules[0].window == 30


def test_wrap_pi_is_the_phase_of_the_unit_phasor():
    """wrap_pi (the heading features' wrap) equals angle(exp(i a)) on [-pi, pi), far angles too."""
    from groundlink.behaviours.features import wrap_pi

    a = np.random.default_rng(3).uniform(-40.0, 40.0, 10_000)
    got = wrap_pi(a)
    assert ((got >= -np.pi) & (got < np.pi)).all()
    np.testing.assert_allclose(got, np.angle(np.exp(1j * a)), atol=1e-12)
    assert wrap_pi(np.array([np.pi]))[0] == -np.pi
