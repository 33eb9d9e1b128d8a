"""Symbolic dynamics and string matching (paper Section 5, eq. 35-37; ERRATA point 11)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from rapidfuzz.distance import Levenshtein

from groundlink.maths.matching import (
    ALPHABET,
    SymbolCosts,
    collapse_runs,
    count,
    edit_distance,
    find_all,
    is_subsequence,
    mode_string,
    run_count,
    sliding_counts,
    weighted_distances,
    window_distances,
    windows_of,
)

ALL5 = ["".join(p) for p in itertools.product("012345678", repeat=5)]

# the project's costs (the values of groundlink/behaviours/default.toml's [costs.lateral])
PROJECT = SymbolCosts.from_classes(
    {"forward": "3456", "lateral": "27", "turn": "18", "stop": "0"},
    substitute={("forward", "forward"): 0.25, ("lateral", "lateral"): 2.0, ("forward", "lateral"): 2.0},
    indel={"forward": 0.25, "lateral": 2.0},
)


def reference_dp(r: str, t: str, sub=lambda a, b: float(a != b), ins=lambda b: 1.0, dele=lambda a: 1.0):
    """Figure 5's grid, written out: D(0,0) = 0; predecessors (i-1,j), (i-1,j-1), (i,j-1) (eq. 35-37)."""
    D = np.zeros((len(r) + 1, len(t) + 1))
    for i in range(1, len(r) + 1):
        D[i, 0] = D[i - 1, 0] + dele(r[i - 1])
    for j in range(1, len(t) + 1):
        D[0, j] = D[0, j - 1] + ins(t[j - 1])
    for i in range(1, len(r) + 1):
        for j in range(1, len(t) + 1):
            D[i, j] = min(D[i - 1, j] + dele(r[i - 1]), D[i, j - 1] + ins(t[j - 1]),
                          D[i - 1, j - 1] + sub(r[i - 1], t[j - 1]))
    return D[-1, -1]


def test_mode_string_and_refusals():
    assert mode_string(np.array([-1, 0, 4, 7, 2, 8])) == ".04728"
    with pytest.raises(ValueError, match=r"modes\[1\]=9"):
        mode_string(np.array([0, 9]))


def test_exact_counts_are_overlapping():
    assert find_all("2222", "22").tolist() == [0, 1, 2]
    assert count("4272427", ["27", "72"]) == 3  # '27' at 1 and 5, '72' at 2
    assert count("4272427", ["2", "7"]) == 5
    assert run_count("44222447774", "27") == 2 and run_count("2727", "27") == 1
    assert collapse_runs("4447772224") == "4724" and collapse_runs("44477744422") == "4742"
    assert is_subsequence("72", "4474442") and not is_subsequence("72", "4424447")


def test_sliding_counts_match_brute_force():
    rng = np.random.default_rng(1)
    text = "".join(rng.choice(list("24577"), size=300))
    for pats, window in [(["2", "7"], 30), (["27", "72"], 30), (["4742"], 5), (["77"], 1)]:
        got = sliding_counts(text, pats, window)
        want = [count(text[max(0, k - window + 1) : k + 1], pats) for k in range(len(text))]
        assert got.tolist() == want


def test_unit_distance_rapidfuzz_equals_the_reference_dp():
    rng = np.random.default_rng(2)
    for _ in range(300):
        a = "".join(rng.choice(list(ALPHABET), size=rng.integers(0, 7)))
        b = "".join(rng.choice(list(ALPHABET), size=rng.integers(0, 7)))
        assert Levenshtein.distance(a, b) == reference_dp(a, b) == edit_distance(a, b)
        assert weighted_distances(a, [b], SymbolCosts.unit())[0] == reference_dp(a, b)


def test_weighted_distance_equals_the_reference_dp_with_random_costs():
    rng = np.random.default_rng(3)
    A = len(ALPHABET)
    sub = rng.uniform(0.1, 3, (A, A))
    np.fill_diagonal(sub, 0.0)
    ins, dele = rng.uniform(0.1, 3, A), rng.uniform(0.1, 3, A)
    costs = SymbolCosts(sub, ins, dele)
    ix = {c: i for i, c in enumerate(ALPHABET)}
    tests = ["".join(rng.choice(list(ALPHABET), size=rng.integers(0, 7))) for _ in range(100)]
    got = weighted_distances("4742", tests, costs)
    for t, g in zip(tests, got, strict=True):
        want = reference_dp("4742", t, lambda a, b: sub[ix[a], ix[b]], lambda b: ins[ix[b]],
                            lambda a: dele[ix[a]])
        assert g == pytest.approx(want)


def test_errata_11_the_paper_rule_accepts_17_percent_of_all_strings():
    d = window_distances("4742", "", 5)  # an empty text is one empty window
    assert d.tolist() == [4.0]
    dist = np.array([Levenshtein.distance("4742", s) for s in ALL5])
    assert int((dist <= 3).sum()) == 10111 and len(ALL5) == 59049
    assert edit_distance("4742", "44444") == 3
    # the paper's variants (Section 6.4) are one edit away
    assert edit_distance("4742", "47442") == 1 and edit_distance("4742", "43742") == 1


def test_window_distances_slide_over_the_text():
    text = "4444474424444"
    d = window_distances("4742", text, 5)
    assert d.shape == (len(text) - 4,)
    assert d.min() == 1  # '47442' is in there
    assert (d == np.array([Levenshtein.distance("4742", w) for w in windows_of(text, 5)])).all()


def test_project_costs_catch_the_variants_and_refuse_steady_driving():
    # the paper's variants, the abrupt lane change (right then straight back left: '4724' once runs
    # are collapsed), and the clean pattern are within 1; steady acceleration is far
    for s in ["4742", "47442", "43742", collapse_runs("4447772224444")]:
        assert edit_distance("4742", s, PROJECT) <= 1.0, s
    for s in ["44444", "45454", "44744", "42444", "47444", "44424"]:
        assert edit_distance("4742", s, PROJECT) > 1.0, s
    # over all 5-symbol strings the project's rule accepts far fewer than the paper's 17 %
    d = weighted_distances("4742", ALL5, PROJECT)
    assert (d <= 1.0).sum() < 0.02 * len(ALL5)  # 591 of 59,049 (1.0 %) against the paper's 10,111
    assert all(is_subsequence("72", s) for s, di in zip(ALL5, d, strict=True) if di <= 1.0)


def test_from_classes_refuses_bad_classes():
    with pytest.raises(ValueError, match="not in the alphabet"):
        SymbolCosts.from_classes({"x": "9"}, {}, {})
    with pytest.raises(ValueError, match="already in class"):
        SymbolCosts.from_classes({"a": "2", "b": "2"}, {}, {})
    with pytest.raises(ValueError, match="must be a finite number"):
        SymbolCosts.from_classes({"a": "2"}, {("a", "a"): -1.0}, {})
