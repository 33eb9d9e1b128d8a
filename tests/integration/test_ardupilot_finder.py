"""Where the ArduPilot SITL binaries are found (tests.integration.ardupilot): one setting,
``ARDUPILOT_SITL_DIR``, either the ../shared/ardupilot layout or an ArduPilot checkout built with waf; a
skip with the reason without one, a failure under CI=true."""

from __future__ import annotations

import os

import pytest

from tests.integration import ardupilot as ap


def _exe(path):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("#!/bin/sh\n")
    os.chmod(path, 0o755)


def test_missing_sitl_is_a_skip_with_the_reason_and_a_failure_under_ci(monkeypatch, tmp_path):
    monkeypatch.delenv(ap.ENV, raising=False)
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="ARDUPILOT_SITL_DIR is not set"):
        ap.require("copter")
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="missing under CI"):
        ap.require("copter")
    monkeypatch.setenv(ap.ENV, str(tmp_path / "nowhere"))
    with pytest.raises(pytest.fail.Exception, match="no such directory"):
        ap.require("plane")


def test_an_ardupilot_checkout_built_with_waf_is_found_the_same_way(monkeypatch, tmp_path):
    _exe(tmp_path / "build" / "sitl" / "bin" / "arducopter")
    defaults = tmp_path / "Tools" / "autotest" / "default_params" / "copter.parm"
    defaults.parent.mkdir(parents=True)
    defaults.write_text("FRAME_CLASS 1\n")
    monkeypatch.setenv(ap.ENV, str(tmp_path))
    b = ap.require("copter")
    exe = tmp_path / "build" / "sitl" / "bin" / "arducopter"
    assert (b.binary, b.defaults, b.model) == (exe, defaults, "+")
    assert b.mount_params == ap.OWN_MOUNT_PARAMS and b.mount_params.is_file()  # the checkout has none
    assert ap.find_build("plane")[0] is None and "arduplane" in ap.find_build("plane")[1]


def test_the_shared_layout_and_its_mount_parameters(monkeypatch, tmp_path):
    _exe(tmp_path / "bin" / "arduplane")
    (tmp_path / "params").mkdir()
    (tmp_path / "params" / "plane.parm").write_text("")
    (tmp_path / "params" / "mount-and-serial5.parm").write_text("MNT1_TYPE 1\n")
    monkeypatch.setenv(ap.ENV, str(tmp_path))
    b = ap.require("plane")
    assert b.mount_params == tmp_path / "params" / "mount-and-serial5.parm" and b.model == "plane"


def test_own_mount_parameters_match_the_shared_ones():
    shared = ap.HERE.parents[2] / "shared" / "ardupilot" / "params" / "mount-and-serial5.parm"
    if not shared.is_file():
        pytest.skip(f"no {shared} to compare with")
    assert ap.OWN_MOUNT_PARAMS.read_text() == shared.read_text()
