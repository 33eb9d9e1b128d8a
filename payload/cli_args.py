"""Command-line values that start with a minus sign: ``--origin -35.36,149.16,584`` as written.

argparse takes an argument that starts with ``-`` for an option unless it looks like one negative
number (``-35.36``), so a southern or western coordinate list (``-35.36,149.16,584``, ``-500,200``)
after an option is refused with "expected one argument". :func:`join_negative_values` turns
``OPTION VALUE`` into ``OPTION=VALUE`` for the options given when the value starts with ``-`` and a
digit (or ``-.`` and a digit), which argparse reads as the value, before parsing. Pure: no I/O.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

__all__ = ["join_negative_values"]

_NEGATIVE = re.compile(r"^-\.?\d")


def join_negative_values(argv: Sequence[str], options: Iterable[str]) -> list[str]:
    """``argv`` with each ``OPTION -VALUE`` pair of ``options`` written ``OPTION=-VALUE``."""
    names = frozenset(options)
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok in names and i + 1 < len(argv) and _NEGATIVE.match(argv[i + 1]):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        if tok == "--":  # everything after is positional
            out.extend(argv[i:])
            break
        out.append(tok)
        i += 1
    return out
