"""Symbolic dynamics and string matching of mode histories (paper Section 5, eq. 35-37; ERRATA point 11).

A track's modes (groundlink.maths.modes) become a string over the alphabet '0'..'8' (Section 5.1),
'.' standing for a sample without a mode. On it:

- **Exact matching** (Section 5.1): occurrences of a pattern, *overlapping* ones counted (so '22' occurs
  twice in '222'), found with ``str.find`` (CPython's two-way / Boyer-Moore-Horspool search, linear in
  practice); :func:`sliding_counts` gives the counts in the trailing window of every sample in one pass
  over the occurrence ends (a cumulative sum), so a whole track costs O(length).
- **Approximate matching** (Section 5.2): the edit distance of eq. 35-37, the least number of changes,
  insertions and deletions turning the reference into the test pattern, by dynamic programming on the grid
  of Figure 5 with unit costs (eq. 36-37). Unit costs use rapidfuzz's Levenshtein (C++);
  symbol-dependent costs (:class:`SymbolCosts`) use a small dynamic programme here, vectorised over all
  the test windows at once.

ERRATA point 11: with unit costs, distance <= 3 to '4742' accepts 10,111 of the 59,049 five-symbol
strings, '44444' among them. The project's remedy is :class:`SymbolCosts` built from symbol classes
(cheap edits among forward modes, dear ones that add, drop or swap a lateral mode), on run-collapsed
strings (:func:`collapse_runs`), optionally requiring the reference's lateral symbols in order
(:func:`is_subsequence`); the behaviour library (groundlink.behaviours) chooses per rule.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from rapidfuzz import process
from rapidfuzz.distance import Levenshtein

ALPHABET = "012345678."
UNDEFINED_SYMBOL = "."
_INDEX = {c: i for i, c in enumerate(ALPHABET)}


def mode_string(modes: np.ndarray) -> str:
    """Modes (K,) ints 0-8 (-1: undefined) -> a K-character string over '0'..'8' and '.'."""
    m = np.asarray(modes)
    if m.ndim != 1:
        raise ValueError(f"modes has shape {m.shape}: expected (K,)")
    bad = (m < -1) | (m > 8)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"modes[{i}]={int(m[i])}: a mode is 0-8, or -1 for none")
    table = np.frombuffer(ALPHABET.encode(), dtype=np.uint8)
    return table[np.where(m < 0, 9, m)].tobytes().decode()


def collapse_runs(text: str) -> str:
    """Each run of one symbol becomes one symbol: '44477744422' -> '4742'."""
    return "".join(symbol for symbol, _ in itertools.groupby(text))


def find_all(text: str, pattern: str) -> np.ndarray:
    """Start indices of every occurrence of ``pattern`` in ``text``, overlapping ones included."""
    if not pattern:
        raise ValueError("pattern='': must not be empty")
    out = []
    i = text.find(pattern)
    while i >= 0:
        out.append(i)
        i = text.find(pattern, i + 1)
    return np.asarray(out, dtype=np.int64)


def count(text: str, patterns: str | list[str]) -> int:
    """Total number of (overlapping) occurrences of the patterns in ``text``."""
    pats = [patterns] if isinstance(patterns, str) else list(patterns)
    return int(sum(find_all(text, p).size for p in pats))


def sliding_counts(text: str, patterns: str | list[str], window: int) -> np.ndarray:
    """For every sample k, the (overlapping) occurrences lying wholly in ``text[k - window + 1 : k + 1]``.

    Returns (len(text),) int64. An occurrence of a pattern of length m ending at e lies in the window
    ending at k when ``k - window + m <= e <= k``.
    """
    if window < 1:
        raise ValueError(f"window={window!r}: must be >= 1")
    n = len(text)
    total = np.zeros(n, dtype=np.int64)
    pats = [patterns] if isinstance(patterns, str) else list(patterns)
    for p in pats:
        m = len(p)
        if m > window:
            continue
        ends = find_all(text, p) + m - 1
        c = np.concatenate([[0], np.cumsum(np.bincount(ends, minlength=n))])  # c[j] = #ends < j
        k = np.arange(n)
        lo = np.maximum(k - window + m, 0)
        total += c[k + 1] - c[lo]
    return total


def run_count(text: str, symbols: str) -> int:
    """Number of maximal runs of characters from ``symbols``: '22224477' has 2 runs of '27' (events)."""
    if not symbols:
        raise ValueError("symbols='': must not be empty")
    inside = [c in symbols for c in text]
    return int(sum(1 for i, x in enumerate(inside) if x and (i == 0 or not inside[i - 1])))


def is_subsequence(pattern: str, text: str) -> bool:
    """True when the characters of ``pattern`` appear in ``text`` in order (not necessarily adjacent)."""
    it = iter(text)
    return all(c in it for c in pattern)


@dataclass(frozen=True)
class SymbolCosts:
    """Symbol-dependent edit costs over :data:`ALPHABET` (an extension of eq. 36-37).

    Attributes:
        substitute: (A, A) cost of changing reference symbol i into test symbol j (0 on the diagonal).
        insert: (A,) cost of inserting test symbol j.
        delete: (A,) cost of deleting reference symbol i.
    """

    substitute: np.ndarray
    insert: np.ndarray
    delete: np.ndarray

    @staticmethod
    def unit() -> SymbolCosts:
        """Eq. 36-37: 1 for any change, insertion or deletion."""
        A = len(ALPHABET)
        return SymbolCosts(1.0 - np.eye(A), np.ones(A), np.ones(A))

    @staticmethod
    def from_classes(
        classes: dict[str, str],
        substitute: dict[tuple[str, str], float],
        indel: dict[str, float],
        default_substitute: float = 1.0,
        default_indel: float = 1.0,
    ) -> SymbolCosts:
        """Costs from symbol classes.

        Args:
            classes: class name -> its symbols, e.g. ``{"forward": "3456", "lateral": "27"}``; a symbol in
                no class is its own class.
            substitute: (class a, class b) -> cost of changing a symbol of a into a different symbol of b
                (symmetric: (b, a) is the same unless given).
            indel: class -> cost of inserting or deleting one of its symbols.
            default_substitute, default_indel: costs for pairs and classes not listed.
        """
        owner = {}
        for name, symbols in classes.items():
            for c in symbols:
                if c not in _INDEX:
                    raise ValueError(f"classes[{name!r}]: symbol {c!r} is not in the alphabet {ALPHABET!r}")
                if c in owner:
                    raise ValueError(f"classes[{name!r}]: symbol {c!r} is already in class {owner[c]!r}")
                owner[c] = name
        cls = [owner.get(c, c) for c in ALPHABET]
        A = len(ALPHABET)
        sub = np.zeros((A, A))
        for i in range(A):
            for j in range(A):
                if i != j:
                    key, rev = (cls[i], cls[j]), (cls[j], cls[i])
                    sub[i, j] = substitute.get(key, substitute.get(rev, default_substitute))
        ind = np.array([indel.get(cls[i], default_indel) for i in range(A)], dtype=float)
        for name, value in [*substitute.items(), *indel.items()]:
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"cost for {name!r}={value!r}: must be a finite number >= 0")
        return SymbolCosts(sub, ind, ind.copy())


def edit_distance(reference: str, test: str, costs: SymbolCosts | None = None) -> float:
    """Edit distance D(reference, test) of eq. 35 (unit costs, eq. 36-37, when ``costs`` is None)."""
    if costs is None:
        return float(Levenshtein.distance(reference, test))
    return float(weighted_distances(reference, [test], costs)[0])


def windows_of(text: str, width: int) -> list[str]:
    """Every ``width``-symbol substring of ``text`` (just ``text`` when it is shorter)."""
    if width < 1:
        raise ValueError(f"width={width!r}: must be >= 1")
    if len(text) <= width:
        return [text]
    return [text[i : i + width] for i in range(len(text) - width + 1)]


def window_distances(reference: str, text: str, width: int, costs: SymbolCosts | None = None) -> np.ndarray:
    """Edit distance from ``reference`` to every ``width``-symbol window of ``text`` (Section 6.4)."""
    wins = windows_of(text, width)
    if costs is None:
        return process.cdist([reference], wins, scorer=Levenshtein.distance, dtype=np.int32)[0].astype(float)
    return weighted_distances(reference, wins, costs)


def weighted_distances(reference: str, tests: list[str], costs: SymbolCosts) -> np.ndarray:
    """Edit distance with symbol-dependent costs from ``reference`` to each test string (n,).

    The dynamic programme of Figure 5 (D(0, 0) = 0; predecessors (i-1, j), (i-1, j-1), (i, j-1)),
    vectorised over the tests; tests of different lengths are grouped by length.
    """
    r = _codes(reference)
    out = np.empty(len(tests))
    lengths = np.array([len(s) for s in tests])
    for w in np.unique(lengths):
        idx = np.flatnonzero(lengths == w)
        T = np.array([_codes(tests[i]) for i in idx], dtype=np.int64).reshape(len(idx), w)
        out[idx] = _dp(r, T, costs)
    return out


def _codes(s: str) -> list[int]:
    try:
        return [_INDEX[c] for c in s]
    except KeyError as exc:
        raise ValueError(f"string {s!r}: symbol {exc.args[0]!r} is not in {ALPHABET!r}") from None


def _dp(r: list[int], T: np.ndarray, costs: SymbolCosts) -> np.ndarray:
    n, w = T.shape
    m = len(r)
    prev = np.zeros((n, w + 1))
    prev[:, 1:] = np.cumsum(costs.insert[T], axis=1)
    for i in range(1, m + 1):
        cur = np.empty_like(prev)
        cur[:, 0] = prev[:, 0] + costs.delete[r[i - 1]]
        for j in range(1, w + 1):
            cur[:, j] = np.minimum.reduce(
                [
                    prev[:, j] + costs.delete[r[i - 1]],  # (i-1, j): delete r_i
                    cur[:, j - 1] + costs.insert[T[:, j - 1]],  # (i, j-1): insert t_j
                    prev[:, j - 1] + costs.substitute[r[i - 1], T[:, j - 1]],  # (i-1, j-1): change or keep
                ]
            )
        prev = cur
    return prev[:, w]
