"""systemd/groundwatch-payload.service: `systemd-analyze verify` passes with no complaint, the unit is
Type=notify with a watchdog, restarts on failure, runs unprivileged and hardened.

`systemd-analyze` comes with Debian's ``systemd`` package. verify needs ExecStart's binary to exist,
so the test verifies a temporary copy whose ExecStart points at an existing executable (the rest of
the unit unchanged).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.systemd_units import (
    SYSTEMD_DIR,
    complaints,
    directives,
    one,
    security_exposure,
    verifiable_copy,
    verify,
)

UNIT = SYSTEMD_DIR / "groundwatch-payload.service"
EXEC_START = "/opt/groundwatch/.venv/bin/groundwatch-payload --config /etc/groundwatch/payload.toml"


@pytest.fixture(scope="module")
def unit() -> dict[str, list[str]]:
    return directives(UNIT.read_text())


def _verifiable_copy(tmp_path: Path, text: str | None = None) -> Path:
    return verifiable_copy(UNIT, EXEC_START, tmp_path, text)


def test_systemd_analyze_verify_passes_without_complaint(tmp_path):
    copy = _verifiable_copy(tmp_path)
    result = verify(copy)
    assert result.returncode == 0, result.stdout + result.stderr
    assert complaints(result, copy) == []


def test_verify_would_catch_a_mistake(tmp_path):
    """The check above is not vacuous: a misspelt key and a bad value are reported."""
    bad = UNIT.read_text().replace("Restart=on-failure", "Restrt=on-failure")
    bad = bad.replace("DeviceAllow=char-ttyACM rw", "DeviceAllow=char-ttyACM rwz")
    copy = _verifiable_copy(tmp_path, bad)
    said = " ".join(complaints(verify(copy), copy))
    assert "Restrt" in said and "rwz" in said


def test_service_is_notify_with_watchdog_and_restart(unit):
    assert one(unit, "Service.Type") == "notify"
    assert int(one(unit, "Service.WatchdogSec")) > 0
    assert one(unit, "Service.Restart") == "on-failure"
    assert one(unit, "Service.RestartPreventExitStatus") == "2"  # the CLI exits 2 on a refused config
    assert one(unit, "Service.ExecStart") == EXEC_START


def test_service_runs_unprivileged_and_hardened(unit):
    assert one(unit, "Service.DynamicUser") == "yes" or one(unit, "Service.User") not in ("", "root")
    expected = {
        "NoNewPrivileges": "yes",
        "ProtectSystem": "strict",
        "ProtectHome": "yes",
        "PrivateTmp": "yes",
        "CapabilityBoundingSet": "",
        "StateDirectory": "groundwatch-payload",
        "DevicePolicy": "closed",
    }
    for key, value in expected.items():
        assert one(unit, f"Service.{key}") == value, key
    families = set(one(unit, "Service.RestrictAddressFamilies").split())
    assert {"AF_INET", "AF_INET6", "AF_UNIX"} <= families
    assert families <= {"AF_INET", "AF_INET6", "AF_UNIX", "AF_NETLINK"}
    assert "@system-service" in unit["Service.SystemCallFilter"]
    allowed = unit["Service.DeviceAllow"]
    assert "char-ttyACM rw" in allowed and "char-ttyUSB rw" in allowed
    assert all(re.fullmatch(r"char-tty[A-Z]+ rw", a) for a in allowed)  # serial ports only


def test_security_exposure_is_low(tmp_path):
    """systemd's own scoring of the sandbox (0 = fully locked, 10 = unprotected)."""
    assert security_exposure(_verifiable_copy(tmp_path)) <= 2.5
