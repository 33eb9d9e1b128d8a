"""Shared checks of the systemd units in systemd/: parse directives, verify a copy with systemd-analyze.

`systemd-analyze` comes with Debian's ``systemd`` package. verify needs ExecStart's binary to exist,
so the tests verify a temporary copy whose ExecStart points at an existing executable (the rest of
the unit unchanged).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

SYSTEMD_DIR = Path(__file__).resolve().parents[1] / "systemd"
ANALYZE = shutil.which("systemd-analyze")


def directives(text: str) -> dict[str, list[str]]:
    """``Section.Key`` -> values in order (systemd allows repeated keys)."""
    out: dict[str, list[str]] = {}
    section = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        out.setdefault(f"{section}.{key.strip()}", []).append(value.strip())
    return out


def one(d: dict[str, list[str]], key: str) -> str:
    values = d.get(key)
    assert values, f"{key} missing"
    return values[-1]


def verifiable_copy(unit: Path, exec_start: str, tmp_path: Path, text: str | None = None) -> Path:
    """A copy of ``unit`` (or of ``text``) in ``tmp_path`` whose ExecStart runs /bin/true."""
    text = unit.read_text() if text is None else text
    assert f"ExecStart={exec_start}" in text
    copy = tmp_path / unit.name
    copy.write_text(text.replace(f"ExecStart={exec_start}", "ExecStart=/bin/true --config /dev/null"))
    return copy


def verify(path: Path) -> subprocess.CompletedProcess:
    assert ANALYZE is not None, "systemd-analyze not found: install Debian's 'systemd' package"
    return subprocess.run(
        [ANALYZE, "verify", "--man=no", str(path)], capture_output=True, text=True, timeout=60
    )


def security_exposure(path: Path) -> float:
    """systemd's own score of a unit's sandbox (``systemd-analyze security``: 0 fully locked, 10 open)."""
    assert ANALYZE is not None, "systemd-analyze not found: install Debian's 'systemd' package"
    result = subprocess.run([ANALYZE, "security", "--offline=yes", "--no-pager", str(path)],
                            capture_output=True, text=True, timeout=60)
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+)", result.stdout + result.stderr)
    assert m is not None, result.stdout + result.stderr
    return float(m.group(1))


def complaints(result: subprocess.CompletedProcess, path: Path) -> list[str]:
    """The lines of verify's output that are about ``path``."""
    lines = (result.stdout + result.stderr).splitlines()
    return [ln for ln in lines if path.name in ln or str(path) in ln]
