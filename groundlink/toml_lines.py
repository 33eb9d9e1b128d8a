"""TOML files whose errors name the file, the line and the reason (profiles and behaviour libraries).

``tomllib`` reports syntax errors with a line and column; for semantic errors (a wrong type, a value
out of range, an unknown key) :func:`line_of` finds the line of the table header or of the key by
scanning the text, so an operator is told where to look.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-\"']+)\s*=")
_AT_LINE = re.compile(r"\(at line (\d+), column (\d+)\)")


class ConfigError(ValueError):
    """A refused TOML file: ``source:line: field: reason``."""

    def __init__(self, source: str, line: int | None, field: str, reason: str):
        self.source = source
        self.line = line
        self.field = field
        self.reason = reason
        where = f"{source}:{line}" if line else source
        shown = field if field.isprintable() else repr(field)  # one line, whatever the key
        super().__init__(f"{where}: {shown}: {reason}" if field else f"{where}: {reason}")


MAX_FILE_BYTES = 1 << 20  # a profile or a library is a few kB; /dev/zero or a log given by mistake is not


def read_toml(path: str | Path) -> tuple[dict, str, str]:
    """Read a TOML file: (data, text, source name). Every failure is a :class:`ConfigError`: unreadable
    (the OS's reason), larger than MAX_FILE_BYTES (read no further), not UTF-8 (the line), TOML syntax
    (tomllib's line)."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(str(p), None, "", f"cannot read the file ({exc.strerror or exc})") from exc
    except ValueError as exc:  # an embedded NUL in the path
        raise ConfigError(repr(str(p)), None, "", f"cannot read the file ({exc})") from exc
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(str(p), None, "", f"larger than {MAX_FILE_BYTES} bytes: not a file of this kind")
    try:
        text = raw.decode("utf-8").removeprefix("\ufeff")  # a byte-order mark (Windows editors) is no key
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(str(p), line, "", f"not UTF-8 text (byte {raw[exc.start]:#04x})") from None
    return parse_toml(text, str(p)), text, str(p)


def parse_toml(text: str, source: str = "<text>") -> dict:
    """Parse TOML text; a syntax error raises :class:`ConfigError` with tomllib's line (tomllib recurses:
    nesting too deep for it is refused too)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = _AT_LINE.search(msg)
        line = int(m.group(1)) if m else None
        raise ConfigError(source, line, "", f"TOML syntax error: {_AT_LINE.sub('', msg).strip()}") from exc
    except RecursionError:
        raise ConfigError(source, None, "", "TOML syntax error: arrays or tables nested too deeply") from None


def line_of(text: str, table: str = "", index: int | None = None, key: str | None = None) -> int | None:
    """The 1-based line of ``[table]`` (or of the ``index``-th ``[[table]]``), or of ``key`` inside it.

    ``table=""`` is the top level (before any header). Returns None when not found (e.g. the key is
    missing or written as an inline table); callers then fall back to the table's line.
    """
    lines = text.splitlines()
    start = 0 if table == "" else None
    seen = -1
    for i, raw in enumerate(lines):
        m = _HEADER.match(raw)
        if not m or table == "":
            continue
        if m.group(2).replace(" ", "") == table:
            if m.group(1) == "[[":
                seen += 1
                if index is not None and seen != index:
                    continue
            start = i
            break
    if start is None:
        return None
    if key is None:
        return start + 1
    for j in range(start + (0 if table == "" else 1), len(lines)):
        if _HEADER.match(lines[j]):
            break
        m = _KEY.match(lines[j])
        if m and m.group(1).strip("\"'") == key:
            return j + 1
    return start + 1 if table else None
