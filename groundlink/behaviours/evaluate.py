"""Evaluate a behaviour library on one track: mode string + features -> behaviours raised per sample.

For every sample k and every rule, the rule's conditions (groundlink.behaviours.library) are evaluated on
the trailing window of ``rule.window`` samples ending at k (fewer at the start of the track); when all
hold, the rule's behaviour is raised at k with its evidence (each condition's value). Exact counts and
runs are vectorised over the whole track (groundlink.maths.matching.sliding_counts, cumulative sums);
collapsed strings and approximate matches are computed per distinct window string and cached.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundlink.behaviours.features import Kinematics, compute
from groundlink.behaviours.library import Condition, Library, Rule
from groundlink.maths.matching import (
    collapse_runs,
    count,
    is_subsequence,
    mode_string,
    sliding_counts,
    window_distances,
    windows_of,
)


@dataclass(frozen=True)
class Raised:
    """A behaviour raised at a sample: the rule's name, its level and the evidence (condition -> value)."""

    name: str
    level: str
    evidence: dict


def evaluate(library: Library, modes: np.ndarray, kinematics: Kinematics | None = None) -> list[list[Raised]]:
    """Behaviours raised at each sample of one track.

    Args:
        library: a loaded behaviour library.
        modes: (K,) modes 0-8 (-1 undefined).
        kinematics: per-sample t, xy, vel; needed by rules with feature conditions.
    Returns:
        K lists of :class:`Raised` (most of them empty), in the library's rule order.
    """
    text = mode_string(np.asarray(modes))
    K = len(text)
    out: list[list[Raised]] = [[] for _ in range(K)]
    for rule in library.rules:
        holds, values = rule_masks(library, rule, text, kinematics)
        for k in np.flatnonzero(holds):
            ev = {label: evidence_value(v[k]) for label, v in values.items()}
            out[k].append(Raised(rule.name, rule.level, ev))
    return out


def rule_masks(
    library: Library, rule: Rule, text: str, kinematics: Kinematics | None
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(K,) bool: the rule holds at k; and each condition's value at every sample (label -> (K,))."""
    K = len(text)
    holds = np.ones(K, dtype=bool)
    values: dict[str, np.ndarray] = {}
    for cond, label in zip(rule.when, evidence_labels(rule), strict=True):
        ok, val = _condition(library, rule, cond, text, kinematics)
        holds &= ok
        values[label] = val
    return holds, values


def evidence_labels(rule: Rule) -> list[str]:
    """The evidence key of each of ``rule``'s conditions: its label, primed (') until unique in the rule
    (two conditions on one pattern, say a count's min and another's max)."""
    labels: list[str] = []
    for cond in rule.when:
        label = cond.label
        while label in labels:
            label += "'"
        labels.append(label)
    return labels


def _bounds(value: np.ndarray, cond: Condition) -> np.ndarray:
    ok = np.ones(value.shape, dtype=bool)
    if cond.min is not None:
        ok &= value >= cond.min
    if cond.max is not None:
        ok &= value <= cond.max
    return ok


def _windows(text: str, window: int):
    for k in range(len(text)):
        yield k, text[max(0, k - window + 1) : k + 1]


def _condition(library: Library, rule: Rule, cond: Condition, text: str, kin: Kinematics | None):
    K = len(text)
    W = rule.window
    if cond.kind == "count":
        if not cond.collapse:
            v = sliding_counts(text, list(cond.patterns), W).astype(float)
        else:
            cache: dict[str, float] = {}
            v = np.empty(K)
            for k, win in _windows(text, W):
                if win not in cache:
                    cache[win] = float(count(collapse_runs(win), list(cond.patterns)))
                v[k] = cache[win]
        return _bounds(v, cond), v
    if cond.kind == "runs":
        inside = np.frombuffer(text.encode(), dtype=np.uint8)
        inside = np.isin(inside, np.frombuffer(cond.symbols.encode(), dtype=np.uint8))
        starts = inside & ~np.concatenate([[False], inside[:-1]])
        c = np.concatenate([[0], np.cumsum(starts)])
        k = np.arange(K)
        s = np.maximum(k - W + 1, 0)
        v = (c[k + 1] - c[s + 1] + inside[s]).astype(float)  # runs starting in (s, k] + one running at s
        return _bounds(v, cond), v
    if cond.kind == "feature":
        if kin is None:
            raise ValueError(f"rule {rule.name!r}: feature {cond.feature!r} needs the track's kinematics")
        v = compute(cond.feature, kin, W, library.features)
        return _bounds(v, cond), v
    return _approx(library, rule, cond, text)


def _approx(library: Library, rule: Rule, cond: Condition, text: str):
    """Best distance per sample, and whether >= cond.min windows match within the rule's window."""
    costs = library.costs.get(cond.costs) if cond.costs else None
    K = len(text)
    W = rule.window
    best = np.full(K, np.inf)
    nmatch = np.zeros(K)
    if not cond.collapse and cond.width <= K:
        d = window_distances(cond.reference, text, cond.width, costs)  # window i ends at i + width - 1
        wins = windows_of(text, cond.width)
        match = d <= cond.max_distance
        if cond.require_in_order:
            match &= np.array([is_subsequence(cond.require_in_order, w) for w in wins])
        for k in range(cond.width - 1, K):
            lo = max(0, k - W + 1)  # windows wholly inside the rule's window: start >= lo, end <= k
            seg = slice(lo, k - cond.width + 2)
            best[k] = d[seg].min()
            nmatch[k] = match[seg].sum()
    else:
        cache: dict[str, tuple[float, float]] = {}
        for k, win in _windows(text, W):
            s = collapse_runs(win) if cond.collapse else win
            if s not in cache:
                cache[s] = _approx_string(cond, s, costs)
            best[k], nmatch[k] = cache[s]
    return nmatch >= (cond.min or 1), best


def _approx_string(cond: Condition, s: str, costs) -> tuple[float, float]:
    """Best distance and the number of matching ``cond.width``-symbol windows of one string (all of it
    when shorter)."""
    wins = windows_of(s, cond.width)
    d = window_distances(cond.reference, s, cond.width, costs)
    m = d <= cond.max_distance
    if cond.require_in_order:
        m &= np.array([is_subsequence(cond.require_in_order, w) for w in wins])
    return float(d.min()), float(m.sum())


def window_condition(library: Library, rule: Rule, cond: Condition, window: str) -> tuple[float, bool]:
    """A mode-string condition (count, runs, approx) at one sample only: its value and whether it holds,
    ``window`` the rule's window ending at that sample (its last ``rule.window`` symbols, fewer at the
    start of a track). Equals :func:`rule_masks`' value at that sample of any string ending with
    ``window`` (the live ground link decides a few samples of a track at a time), at the cost of one
    window instead of one per sample."""
    if cond.kind == "feature":
        raise ValueError(f"rule {rule.name!r}: feature {cond.feature!r} is not a mode-string condition")
    if cond.collapse and cond.kind == "count":
        v = float(count(collapse_runs(window), list(cond.patterns)))
        return v, bool(_bounds(np.array([v]), cond)[0])
    if cond.collapse:  # approx on the run-collapsed window (evaluate's per-window path)
        costs = library.costs.get(cond.costs) if cond.costs else None
        best, nmatch = _approx_string(cond, collapse_runs(window), costs)
        return best, nmatch >= (cond.min or 1)
    ok, v = _condition(library, rule, cond, window, None)
    return float(v[-1]), bool(ok[-1])


def evidence_value(v) -> float | int | None:
    """An evidence value as the alerts carry it: None when not finite, an int when whole, else 3 decimals."""
    f = float(v)
    if not np.isfinite(f):
        return None
    return int(f) if f.is_integer() else round(f, 3)
