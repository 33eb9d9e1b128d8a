"""Behaviour libraries: rules as data (TOML), checked on load (paper Section 5.1 and 6.4; ERRATA point 11).

A library file holds a ``name``, an optional ``description``, an optional ``[features]`` table (the
thresholds of groundlink.behaviours.features), optional named edit-cost tables ``[costs.NAME]`` and a list
of rules ``[[rule]]``. A rule names the behaviour, the ``level`` it raises (``suspicious`` or
``worrying``), the ``window`` of samples it looks back over (default 30: 15 s at 2 Hz) and ``when``, a
list of conditions that must all hold. Each condition is an inline table with one kind key:

- ``{ count = ["2", "7"], min = 4 }``: exact occurrences (overlapping) of the patterns in the window's mode
  string, summed; ``min`` / ``max`` inclusive; ``collapse = true`` counts in the run-collapsed string.
- ``{ runs = "27", min = 3 }``: number of maximal runs of those symbols (events: '2277' is one run of '27').
- ``{ approx = "4742", width = 5, max_distance = 3 }``: some ``width``-symbol window of the (optionally
  ``collapse``-d) mode string is within ``max_distance`` edit distance of the reference (eq. 35-37; unit
  costs, or ``costs = "NAME"``); ``require_in_order = "72"`` also asks for those symbols in that order in
  the matching window; ``min`` matching windows (default 1).
- ``{ feature = "heading_change_deg", min = 150 }``: a named feature of the window (features.FEATURES).

A cost table: ``classes = { forward = "3456", lateral = "27" }``, ``substitute = [["forward", "forward",
0.25], ...]`` (class, class, cost), ``indel = { forward = 0.25 }``, ``default_substitute`` and
``default_indel`` (1 unless given). See groundlink.maths.matching.SymbolCosts.

A malformed library is refused with the file, the line (of the rule's ``[[rule]]`` header, or of the key)
and the reason (groundlink.toml_lines.ConfigError). An operator adds a rule by adding a table.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from groundlink.behaviours.features import FEATURES, FeatureParams
from groundlink.maths.matching import ALPHABET, SymbolCosts
from groundlink.toml_lines import ConfigError, line_of, parse_toml, read_toml

LIBRARY_DIR = Path(__file__).parent
LEVELS = ("suspicious", "worrying")
MAX_WINDOW = 100_000  # samples a rule may look back over (~14 h at 2 Hz); features allocate per window
KINDS = ("count", "runs", "approx", "feature")
_EXTRA = {
    "count": {"min", "max", "collapse"},
    "runs": {"min", "max"},
    "approx": {"width", "max_distance", "costs", "collapse", "require_in_order", "min"},
    "feature": {"min", "max"},
}


@dataclass(frozen=True)
class Condition:
    """One condition of a rule (see the module docstring); ``kind`` is one of :data:`KINDS`."""

    kind: str
    patterns: tuple[str, ...] = ()
    symbols: str = ""
    reference: str = ""
    feature: str = ""
    min: float | None = None
    max: float | None = None
    collapse: bool = False
    width: int = 5
    max_distance: float = 0.0
    costs: str = ""
    require_in_order: str = ""

    @property
    def label(self) -> str:
        if self.kind == "count":
            return f"count{list(self.patterns)}" + ("~collapsed" if self.collapse else "")
        if self.kind == "runs":
            return f"runs[{self.symbols}]"
        if self.kind == "approx":
            return f"approx[{self.reference}]"
        return self.feature


@dataclass(frozen=True)
class Rule:
    name: str
    level: str
    window: int
    when: tuple[Condition, ...]
    description: str = ""


@dataclass(frozen=True)
class Library:
    name: str
    rules: tuple[Rule, ...]
    description: str = ""
    features: FeatureParams = FeatureParams()
    costs: dict[str, SymbolCosts] = field(default_factory=dict)
    source: str = ""


def load_library(name_or_path: str | Path) -> Library:
    """Load a behaviour library by name (``paper``, ``default``) or from a TOML file path."""
    p = Path(name_or_path)
    if p.suffix != ".toml" and not p.exists():
        p = LIBRARY_DIR / f"{name_or_path}.toml"
        if not p.exists():
            known = ", ".join(sorted(f.stem for f in LIBRARY_DIR.glob("*.toml")))
            raise ConfigError(str(name_or_path), None, "behaviours", f"no such library (known: {known})")
    data, text, source = read_toml(p)
    return library_from_dict(data, text, source)


def parse_library(text: str, source: str = "<text>") -> Library:
    """Parse a behaviour library from TOML text."""
    return library_from_dict(parse_toml(text, source), text, source)


def library_from_dict(data: dict, text: str = "", source: str = "<dict>") -> Library:
    """Validate a parsed library; errors carry the line when ``text`` is given."""

    def fail(line, fieldname, reason):
        raise ConfigError(source, line, fieldname, reason)

    top = {"name", "description", "features", "costs", "rule"}
    for key in data:
        if key not in top:
            fail(line_of(text, "", key=key) or line_of(text, key), key,
                 f"unknown key (expected one of {', '.join(sorted(top))})")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        fail(line_of(text, "", key="name"), "name", "missing, or not a non-empty string")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        fail(line_of(text, "", key="description"), "description", "must be a string")
    features = _features(data.get("features", {}), text, fail)
    costs = _costs(data.get("costs", {}), text, fail)
    raw_rules = data.get("rule", [])
    if not isinstance(raw_rules, list) or not raw_rules:
        where = line_of(text, "rule") or line_of(text, "", key="rule")
        fail(where, "rule", "a library needs at least one [[rule]]")
    rules, seen = [], set()
    for i, raw in enumerate(raw_rules):
        rule = _rule(i, raw, text, costs, fail)
        if rule.name in seen:
            fail(line_of(text, "rule", index=i), f"rule[{i}].name",
                 f"{rule.name!r} is used by an earlier rule")
        seen.add(rule.name)
        rules.append(rule)
    return Library(name=name, rules=tuple(rules), description=desc, features=features, costs=costs,
                   source=source)


def _features(raw, text, fail) -> FeatureParams:
    if not isinstance(raw, dict):
        fail(line_of(text, "", key="features"), "features", "must be a table")
    allowed = FeatureParams.__dataclass_fields__
    values = {}
    for key, value in raw.items():
        where = line_of(text, "features", key=key)
        if key not in allowed:
            fail(where, f"features.{key}", f"unknown key (expected one of {', '.join(allowed)})")
        if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value < float("inf"):
            fail(where, f"features.{key}", f"{value!r} must be a finite number >= 0")
        values[key] = float(value)
    return FeatureParams(**values)


def _costs(raw, text, fail) -> dict[str, SymbolCosts]:
    if not isinstance(raw, dict):
        fail(line_of(text, "", key="costs"), "costs", "must be a table of [costs.NAME] tables")
    out = {}
    for cname, table in raw.items():
        sec = f"costs.{cname}"
        where = line_of(text, sec)
        if not isinstance(table, dict):
            fail(where, sec, "must be a table")
        allowed = {"classes", "substitute", "indel", "default_substitute", "default_indel"}
        for key in table:
            if key not in allowed:
                fail(line_of(text, sec, key=key), f"{sec}.{key}",
                     f"unknown key (expected one of {', '.join(sorted(allowed))})")
        classes = table.get("classes", {})
        if not isinstance(classes, dict) or not all(isinstance(v, str) for v in classes.values()):
            fail(line_of(text, sec, key="classes"), f"{sec}.classes",
                 'must be a table of strings, e.g. { forward = "3456" }')
        subs = {}
        if not isinstance(table.get("substitute", []), list):
            fail(line_of(text, sec, key="substitute"), f"{sec}.substitute",
                 f"{table['substitute']!r} must be a list of [class, class, cost]")
        for entry in table.get("substitute", []):
            ok = (isinstance(entry, list) and len(entry) == 3 and all(isinstance(e, str) for e in entry[:2])
                  and isinstance(entry[2], int | float) and not isinstance(entry[2], bool))
            if not ok:
                fail(line_of(text, sec, key="substitute"), f"{sec}.substitute",
                     f"{entry!r} must be [class, class, cost]")
            subs[(entry[0], entry[1])] = float(entry[2])
        indel = table.get("indel", {})
        if not isinstance(indel, dict):
            fail(line_of(text, sec, key="indel"), f"{sec}.indel", "must be a table { class = cost }")
        for key in ("default_substitute", "default_indel"):
            v = table.get(key, 1.0)
            if isinstance(v, bool) or not isinstance(v, int | float):
                fail(line_of(text, sec, key=key), f"{sec}.{key}", f"{v!r} must be a number")
        for c, v in indel.items():
            if isinstance(v, bool) or not isinstance(v, int | float):
                fail(line_of(text, sec, key="indel"), f"{sec}.indel.{c}", f"{v!r} must be a number")
        known = set(classes) | set(ALPHABET)
        for a, b in subs:
            for c in (a, b):
                if c not in known:
                    fail(line_of(text, sec, key="substitute"), f"{sec}.substitute",
                         f"class {c!r} is not defined in classes")
        for c in indel:
            if c not in known:
                fail(line_of(text, sec, key="indel"), f"{sec}.indel",
                     f"class {c!r} is not defined in classes")
        try:
            out[cname] = SymbolCosts.from_classes(
                classes, subs, {k: float(v) for k, v in indel.items()},
                float(table.get("default_substitute", 1.0)), float(table.get("default_indel", 1.0)),
            )
        except (ValueError, TypeError) as exc:
            fail(where, sec, str(exc))
    return out


def _rule(i: int, raw, text: str, costs: dict, fail) -> Rule:
    where = line_of(text, "rule", index=i)
    tag = f"rule[{i}]"
    if not isinstance(raw, dict):
        fail(where, tag, "must be a table")
    name = raw.get("name")
    if isinstance(name, str) and name:
        tag = f"rule {name!r}"
    else:
        fail(where, f"{tag}.name", "missing, or not a non-empty string")
    allowed = {"name", "level", "window", "when", "description"}
    for key in raw:
        if key not in allowed:
            fail(where, f"{tag}.{key}", f"unknown key (expected one of {', '.join(sorted(allowed))})")
    level = raw.get("level")
    if level not in LEVELS:
        fail(where, f"{tag}.level", f"{level!r} is not one of {', '.join(LEVELS)}")
    window = raw.get("window", 30)
    if isinstance(window, bool) or not isinstance(window, int) or window < 1:
        fail(where, f"{tag}.window", f"{window!r} must be an integer >= 1 (samples)")
    if window > MAX_WINDOW:
        fail(where, f"{tag}.window", f"{window!r} must be <= {MAX_WINDOW} (samples)")
    desc = raw.get("description", "")
    if not isinstance(desc, str):
        fail(where, f"{tag}.description", "must be a string")
    when = raw.get("when")
    if not isinstance(when, list) or not when:
        fail(where, f"{tag}.when", "must be a non-empty list of conditions")
    conds = tuple(_condition(c, f"{tag}.when[{j}]", where, window, costs, fail) for j, c in enumerate(when))
    return Rule(name=name, level=level, window=window, when=conds, description=desc)


def _condition(raw, tag: str, where, window: int, costs: dict, fail) -> Condition:
    if not isinstance(raw, dict):
        fail(where, tag, f"{raw!r} must be an inline table such as {{ count = [\"2\"], min = 1 }}")
    kinds = [k for k in KINDS if k in raw]
    if len(kinds) != 1:
        fail(where, tag, f"needs exactly one of {', '.join(KINDS)} (found {kinds or 'none'})")
    kind = kinds[0]
    for key in raw:
        if key != kind and key not in _EXTRA[kind]:
            allowed = ", ".join(sorted(_EXTRA[kind]))
            fail(where, f"{tag}.{key}", f"not a key of a {kind} condition (allowed: {allowed})")

    def number(key, lo=None, integer=False):
        if key not in raw:
            return None
        v = raw[key]
        if isinstance(v, bool) or not isinstance(v, int if integer else int | float) or v != v:
            fail(where, f"{tag}.{key}", f"{v!r} must be {'an integer' if integer else 'a number'}")
        if lo is not None and v < lo:
            fail(where, f"{tag}.{key}", f"{v!r} must be >= {lo}")
        return v

    def symbols(key, v):
        if not isinstance(v, str) or not v:
            fail(where, f"{tag}.{key}", f"{v!r} must be a non-empty string of mode symbols")
        bad = [c for c in v if c not in ALPHABET]
        if bad:
            fail(where, f"{tag}.{key}", f"{v!r}: {bad[0]!r} is not a mode symbol ({ALPHABET})")
        return v

    lo, hi = number("min", 0), number("max", 0)
    if lo is not None and hi is not None and lo > hi:
        fail(where, f"{tag}.min", f"min={lo} exceeds max={hi}")
    collapse = raw.get("collapse", False)
    if not isinstance(collapse, bool):
        fail(where, f"{tag}.collapse", f"{collapse!r} must be true or false")
    if kind in ("count", "runs", "feature") and lo is None and hi is None:
        fail(where, tag, f"a {kind} condition needs min or max")
    if kind == "count":
        pats = raw["count"]
        pats = [pats] if isinstance(pats, str) else pats
        if not isinstance(pats, list) or not pats:
            fail(where, f"{tag}.count", f"{raw['count']!r} must be a pattern or a list of patterns")
        pats = tuple(symbols("count", p) for p in pats)
        for p in pats:
            if len(p) > window:
                fail(where, f"{tag}.count", f"pattern {p!r} is longer than the rule's window={window}")
        return Condition("count", patterns=pats, min=lo, max=hi, collapse=collapse)
    if kind == "runs":
        return Condition("runs", symbols=symbols("runs", raw["runs"]), min=lo, max=hi)
    if kind == "feature":
        f = raw["feature"]
        if f not in FEATURES:
            fail(where, f"{tag}.feature", f"{f!r} is not one of {', '.join(FEATURES)}")
        return Condition("feature", feature=f, min=lo, max=hi)
    ref = symbols("approx", raw["approx"])
    width = number("width", 1, integer=True) or len(ref)
    if width > window:
        fail(where, f"{tag}.width", f"{width} exceeds the rule's window={window}")
    dmax = number("max_distance", 0)
    if dmax is None:
        fail(where, f"{tag}.max_distance", "missing: the largest edit distance that matches")
    cname = raw.get("costs", "")
    if not isinstance(cname, str):
        fail(where, f"{tag}.costs", f"{cname!r} must be the name of a [costs.NAME] table")
    if cname and cname not in costs:
        have = ", ".join(costs) or "none"
        fail(where, f"{tag}.costs", f"{cname!r} is not a [costs.NAME] table of this library (have: {have})")
    order = symbols("require_in_order", raw["require_in_order"]) if "require_in_order" in raw else ""
    return Condition("approx", reference=ref, width=width, max_distance=float(dmax), costs=cname,
                     collapse=collapse, require_in_order=order, min=lo if lo is not None else 1)
