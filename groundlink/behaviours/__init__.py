"""Behaviour rules and their decisions (paper Sections 5.1 and 6.4; ERRATA point 11).

The rules are data: behaviour libraries in TOML (``paper.toml``: the paper's rules only;
``default.toml``: the project's), loaded and checked by :mod:`groundlink.behaviours.library`, evaluated on
a track's mode string and kinematic features by :mod:`groundlink.behaviours.evaluate`.
"""

from groundlink.behaviours.evaluate import Raised, evaluate, rule_masks
from groundlink.behaviours.features import FEATURES, FeatureParams, Kinematics
from groundlink.behaviours.library import (
    LEVELS,
    Condition,
    Library,
    Rule,
    library_from_dict,
    load_library,
    parse_library,
)

__all__ = [
    "FEATURES",
    "LEVELS",
    "Condition",
    "FeatureParams",
    "Kinematics",
    "Library",
    "Raised",
    "Rule",
    "evaluate",
    "library_from_dict",
    "load_library",
    "parse_library",
    "rule_masks",
]
