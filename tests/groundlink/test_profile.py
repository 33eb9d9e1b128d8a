"""Classification profiles: the shipped ones load, a malformed one is refused with the line and the reason."""

from __future__ import annotations

import pytest

from groundlink.profile import PROFILE_DIR, load_profile, parse_profile
from groundlink.toml_lines import ConfigError, line_of


def test_shipped_profiles_hold_the_paper_values_and_the_project_design():
    paper = load_profile("paper")
    assert paper.method == "paper"
    assert (paper.window.samples, paper.window.virtual_factor) == (4, 5)
    assert paper.stop.speed_mps == 1.0 and paper.turn.yaw_rate_radps == 0.8
    assert paper.forward.deadband_mps2 == 0.0 and paper.symbols.window_samples == 30
    default = load_profile("default")
    assert default.method == "significance"
    assert default.lane_change.z_off <= default.lane_change.z_on
    assert load_profile(PROFILE_DIR / "default.toml") == default  # by path as well as by name


def test_unknown_profile_name_lists_the_known_ones():
    with pytest.raises(ConfigError, match="known: default, paper"):
        load_profile("nonesuch")


GOOD = """name = "mine"
method = "significance"

[lane_change]
z_on = 3.0
z_off = 2.0
"""


def test_a_partial_profile_takes_the_defaults_for_the_rest():
    p = parse_profile(GOOD, "mine.toml")
    assert p.name == "mine" and p.lane_change.z_on == 3.0 and p.stop.speed_mps == 1.0


@pytest.mark.parametrize(
    ("text", "line", "reason"),
    [
        (GOOD.replace("z_on = 3.0", "z_on = 3.0.1"), 5, "TOML syntax error"),
        (GOOD.replace("z_on = 3.0", "z_on = -1.0"), 5, r"lane_change.z_on: -1.0 is outside \[0.0, 50.0\]"),
        (GOOD.replace("z_on = 3.0", "zon = 3.0"), 5, "lane_change.zon: unknown key"),
        (GOOD.replace("z_on = 3.0", 'z_on = "high"'), 5, "must be a number"),
        (GOOD.replace("z_off = 2.0", "z_off = 4.0"), 6, "must not exceed lane_change.z_on"),
        (GOOD.replace('"significance"', '"magic"'), 2, "'magic' is not one of paper, significance"),
        (GOOD + "\n[window]\nsamples = 4.5\n", 9, "window.samples: 4.5 must be an integer"),
        (GOOD + "\n[window]\nsamples = 3\n", 9, "window.samples: 3 is outside"),
        (GOOD + "\n[colour]\nhue = 1\n", 8, "colour: unknown key"),
    ],
)
def test_malformed_profiles_are_refused_with_line_and_reason(text, line, reason):
    with pytest.raises(ConfigError, match=reason) as err:
        parse_profile(text, "mine.toml")
    assert err.value.line == line
    assert str(err.value).startswith(f"mine.toml:{line}: ")


def test_line_of_finds_tables_arrays_of_tables_and_keys():
    text = 'a = 1\n[x]\nb = 2\n[[r]]\nname = "one"\n[[r]]\nname = "two"\nc = 3\n'
    assert line_of(text, "", key="a") == 1
    assert line_of(text, "x") == 2 and line_of(text, "x", key="b") == 3
    assert line_of(text, "r", index=1) == 6 and line_of(text, "r", index=1, key="c") == 8
    assert line_of(text, "nope") is None
