"""Classification profiles: every threshold of the driving-mode classifier, loaded from TOML.

Two profiles ship in ``groundlink/profiles/``:

- ``paper``: the paper's values (Section 4; ERRATA points 2, 3, 9): u < 1 m/s stops, max|theta| > 0.8
  rad/s is lateral, the signs of theta and a_f over the 1.5 s window decide the rest.
- ``default``: the project's significance classifier (ERRATA point 10; groundlink.maths.modes and
  groundlink.maths.lateral): lane changes as steps of the smoothed track's lateral offset from the
  local road line, gated on their significance against the estimate covariance.

A profile names its ``method`` (``paper`` or ``significance``) and holds one table per decision. Every
field is checked: an unknown key, a wrong type or a value out of range is refused with the file, the
line and the reason (:class:`groundlink.toml_lines.ConfigError`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from groundlink.toml_lines import ConfigError, line_of, parse_toml, read_toml

PROFILE_DIR = Path(__file__).with_name("profiles")
METHODS = ("paper", "significance")


def _f(default, lo=None, hi=None, doc=""):
    return field(default=default, metadata={"lo": lo, "hi": hi, "doc": doc})


@dataclass(frozen=True)
class WindowSection:
    """The moving-window fit (eq. 25-32, Section 4)."""

    samples: int = _f(4, 4, 100, "N, position estimates per window")
    virtual_factor: int = _f(5, 1, 100, "c, virtual samples per sampling interval (T_n = T_s / c)")


@dataclass(frozen=True)
class StopSection:
    """Stopping (mode 0, eq. 33)."""

    speed_mps: float = _f(1.0, 0.0, 10.0, "u below this is stopping")
    sigma: float = _f(0.0, 0.0, 10.0, "significance: also stopped while u < sigma * speed std (0: off)")
    window_samples: int = _f(4, 1, 100, "samples whose minimum speed is u (significance method)")
    max_speed_mps: float = _f(2.0, 0.0, 50.0, "significance: the noise allowance stops here")


@dataclass(frozen=True)
class TurnSection:
    """Turns (modes 1 and 8)."""

    yaw_rate_radps: float = _f(0.8, 0.0, 10.0, "paper: max|theta| above this is a lateral mode")
    heading_change_deg: float = _f(35.0, 0.0, 360.0, "significance: heading change over the window")
    sigma: float = _f(3.0, 0.0, 20.0, "significance: heading change must exceed sigma * its std")
    window_samples: int = _f(9, 2, 200, "significance: samples over which the heading change is taken")
    min_speed_mps: float = _f(2.0, 0.0, 50.0, "significance: no turn below this speed")


@dataclass(frozen=True)
class LaneChangeSection:
    """Lane changes (modes 2 and 7), significance method (groundlink.maths.lateral)."""

    window_samples: int = _f(49, 5, 401, "samples of the window centred on each sample (road line's span)")
    exclude_samples: int = _f(4, 1, 200, "the road line leaves out samples nearer than this to the centre")
    gap_samples: int = _f(2, 1, 100, "the step's two sides start this many samples either side of the centre")
    side_samples: int = _f(3, 1, 100, "samples averaged on each side of the step")
    min_step_m: float = _f(1.8, 0.0, 20.0, "lateral step needed to enter a lane change (a lane is ~3.5 m)")
    z_on: float = _f(2.5, 0.0, 50.0, "|step| / (error_inflation * lateral std) needed to enter a lane change")
    z_off: float = _f(2.0, 0.0, 50.0, "... and to stay in it (hysteresis, <= z_on)")
    sidelobe_samples: int = _f(8, 0, 400, "a step this near an opposite step ...")
    sidelobe_ratio: float = _f(0.5, 0.0, 1.0, "... and below this share of its step is its side lobe")
    max_run_samples: int = _f(6, 1, 400, "a run reaches this far from its core sample (bounds the lag)")
    double_step_m: float = _f(0.0, 0.0, 50.0, "a run moving this far across is two lane changes (0: never)")
    max_heading_change_deg: float = _f(20.0, 0.0, 180.0, "no lane change across a turn or bend")
    min_speed_mps: float = _f(3.0, 0.0, 50.0, "no lane change below this speed")
    error_inflation: float = _f(0.75, 0.01, 100.0, "std of the step over its modelled std (what the "
                                "correlation model leaves out; calibrated on normal traffic)")
    error_correlation_s: float = _f(2.0, 0.0, 60.0, "error correlation time without velocity covs")
    position_sigma_m: float = _f(1.5, 0.0, 100.0, "lateral position std used when no covariance is given")


@dataclass(frozen=True)
class ForwardSection:
    """Forward modes 3-6."""

    deadband_mps2: float = _f(0.0, 0.0, 20.0, "|a_f| at or below this counts as no sign")
    sigma: float = _f(0.0, 0.0, 20.0, "significance: |a_f| must exceed sigma * its std")
    window_samples: int = _f(5, 1, 200, "significance: samples in the forward window")
    accel_sigma_mps2: float = _f(0.5, 0.0, 100.0, "a_f std used when no covariance is given")
    velocity_sigma_mps: float = _f(0.7, 0.0, 100.0, "speed std used when no covariance is given")


@dataclass(frozen=True)
class SymbolsSection:
    """Symbolic series (Section 6.4)."""

    window_samples: int = _f(30, 1, 100000, "N, samples in the mode string a rule sees by default (15 s)")


@dataclass(frozen=True)
class Profile:
    """A classification profile (see the module docstring)."""

    name: str
    method: str
    description: str = ""
    window: WindowSection = WindowSection()
    stop: StopSection = StopSection()
    turn: TurnSection = TurnSection()
    lane_change: LaneChangeSection = LaneChangeSection()
    forward: ForwardSection = ForwardSection()
    symbols: SymbolsSection = SymbolsSection()


_SECTIONS = {
    "window": WindowSection,
    "stop": StopSection,
    "turn": TurnSection,
    "lane_change": LaneChangeSection,
    "forward": ForwardSection,
    "symbols": SymbolsSection,
}


def load_profile(name_or_path: str | Path) -> Profile:
    """Load a profile by name (``paper``, ``default``) or from a TOML file path."""
    p = Path(name_or_path)
    if p.suffix != ".toml" and not p.exists():
        p = PROFILE_DIR / f"{name_or_path}.toml"
        if not p.exists():
            known = ", ".join(sorted(f.stem for f in PROFILE_DIR.glob("*.toml")))
            raise ConfigError(str(name_or_path), None, "profile", f"no such profile (known: {known})")
    data, text, source = read_toml(p)
    return profile_from_dict(data, text, source)


def parse_profile(text: str, source: str = "<text>") -> Profile:
    """Parse a profile from TOML text."""
    return profile_from_dict(parse_toml(text, source), text, source)


def profile_from_dict(data: dict, text: str = "", source: str = "<dict>") -> Profile:
    """Validate a parsed profile; errors name the line when ``text`` is given."""
    top = {"name", "method", "description", *_SECTIONS}
    for key in data:
        if key not in top:
            raise ConfigError(source, line_of(text, "", key=key) or line_of(text, key), key,
                              f"unknown key (expected one of {', '.join(sorted(top))})")
    for key in ("name", "method"):
        if key not in data:
            raise ConfigError(source, None, key, "missing")
        if not isinstance(data[key], str):
            raise ConfigError(source, line_of(text, "", key=key), key, f"{data[key]!r} must be a string")
    if data["method"] not in METHODS:
        raise ConfigError(source, line_of(text, "", key="method"), "method",
                          f"{data['method']!r} is not one of {', '.join(METHODS)}")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ConfigError(source, line_of(text, "", key="description"), "description", "must be a string")
    sections = {}
    for sec, cls in _SECTIONS.items():
        raw = data.get(sec, {})
        if not isinstance(raw, dict):
            raise ConfigError(source, line_of(text, "", key=sec), sec, "must be a table")
        sections[sec] = _section(cls, sec, raw, text, source)
    lc = sections["lane_change"]
    if lc.z_off > lc.z_on:
        raise ConfigError(source, line_of(text, "lane_change", key="z_off"), "lane_change.z_off",
                          f"{lc.z_off} must not exceed lane_change.z_on={lc.z_on}")
    half = lc.window_samples // 2
    if lc.gap_samples + lc.side_samples - 1 > half or lc.exclude_samples > half:
        reach = lc.gap_samples + lc.side_samples - 1
        raise ConfigError(source, line_of(text, "lane_change", key="window_samples"),
                          "lane_change.window_samples", f"{lc.window_samples}: half of it must reach "
                          f"gap_samples + side_samples - 1 = {reach} and exclude_samples = "
                          f"{lc.exclude_samples}")
    return Profile(name=data["name"], method=data["method"], description=desc, **sections)


def _section(cls, sec: str, raw: dict, text: str, source: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values = {}
    for key, value in raw.items():
        where = line_of(text, sec, key=key)
        if key not in fields:
            raise ConfigError(source, where, f"{sec}.{key}",
                              f"unknown key (expected one of {', '.join(fields)})")
        f = fields[key]
        want = f.type if isinstance(f.type, type) else {"int": int, "float": float}[f.type]
        wrong_type = isinstance(value, bool) or not isinstance(value, int | float)
        if wrong_type or (want is int and not isinstance(value, int)):
            kind = "an integer" if want is int else "a number"
            raise ConfigError(source, where, f"{sec}.{key}", f"{value!r} must be {kind}")
        lo, hi = f.metadata["lo"], f.metadata["hi"]
        if (lo is not None and value < lo) or (hi is not None and value > hi) or value != value:
            reason = f"{value!r} is outside [{lo}, {hi}] ({f.metadata['doc']})"
            raise ConfigError(source, where, f"{sec}.{key}", reason)
        values[key] = want(value)
    return cls(**values)
