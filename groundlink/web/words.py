"""An alert's evidence in words, for the operator's alert list (pure: dict in, text out).

The record keeps a behaviour's evidence as ``{label: value}``, one entry per condition of its rule
(groundlink.behaviours.evaluate ``evidence_labels``): a feature's name (``weave_z``, ``u_turn_deg``,
``stop_duration_s``, ...) or a mode-string pattern's count. Known features get a sentence; anything
else is shown as ``label value``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

__all__ = ["evidence_words"]

_FEATURES = {
    "weave_z": "weave {v:.1f} std above the noise",
    "u_turn_deg": "turned back through {v:.0f} deg",
    "turn_back_deg": "turned back through {v:.0f} deg",
    "stop_duration_s": "stopped for {v:.0f} s",
    "circle_deg": "circled through {v:.0f} deg",
    "loops": "{v:.0f} loop(s)",
    "speed_cv": "speed varied by {v:.0%}",
}


def _value(v: object) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "-" if not math.isfinite(v) else (f"{v:.0f}" if abs(v) >= 100 else f"{v:.3g}")
    if isinstance(v, Mapping):
        return "(" + ", ".join(f"{k} {_value(x)}" for k, x in v.items()) + ")"
    if isinstance(v, list | tuple):
        return ",".join(_value(x) for x in v[:6]) + (",..." if len(v) > 6 else "")
    return str(v)[:60]


def evidence_words(evidence: Mapping[str, object]) -> str:
    """One line: ``"weave 3.1 std above the noise; count 27|72 2"``; ``""`` for no evidence."""
    out = []
    for label, v in evidence.items():
        sentence = _FEATURES.get(label)
        number = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        if sentence is not None and number:
            out.append(sentence.format(v=float(v)))
        else:
            out.append(f"{label} {_value(v)}")
    return "; ".join(out)
