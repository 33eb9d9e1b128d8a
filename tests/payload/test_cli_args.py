"""Southern and western coordinates on the command line, as written (issue 17: ``--origin -35.36,149.16,584``
was refused by groundwatch-payload and groundwatch-sitl with "expected one argument")."""

from __future__ import annotations

import argparse

import pytest

from payload import cli as payload_cli
from payload.cli_args import join_negative_values
from sitl import cli as sitl_cli


def test_a_bare_argparse_refuses_what_the_clis_now_accept():
    ap = argparse.ArgumentParser(exit_on_error=False)
    ap.add_argument("--origin")
    with pytest.raises(argparse.ArgumentError, match="expected one argument"):
        ap.parse_args(["--origin", "-35.36,149.16,584"])
    joined = join_negative_values(["--origin", "-35.36,149.16,584"], ["--origin"])
    assert ap.parse_args(joined).origin == "-35.36,149.16,584"


def test_join_negative_values_only_joins_the_options_named_and_values_that_are_numbers():
    argv = ["--origin", "-35.3,149.1,584", "--log-level", "-x", "--fov", "-.5,3", "--origin=-1,2,3", "--",
            "--origin", "-4,5,6"]
    assert join_negative_values(argv, ["--origin", "--fov"]) == [
        "--origin=-35.3,149.1,584", "--log-level", "-x", "--fov=-.5,3", "--origin=-1,2,3", "--",
        "--origin", "-4,5,6",
    ]
    assert join_negative_values(["--origin"], ["--origin"]) == ["--origin"]


def test_payload_takes_a_southern_origin_as_written():
    args = payload_cli._parser().parse_args(
        join_negative_values(["--origin", "-35.36,149.16,584"], payload_cli.NEGATIVE_VALUE_OPTIONS))
    o = payload_cli.overrides_from_args(args)
    assert (o["origin.lat_deg"], o["origin.lon_deg"], o["origin.alt_m"]) == (-35.36, 149.16, 584.0)


def test_payload_main_checks_a_config_with_a_western_origin(tmp_path, capsys):
    cfg = tmp_path / "p.toml"
    cfg.write_text('[uav]\nid = 1\n[mavlink]\nurl = "tcp:127.0.0.1:5763"\n[process]\nstate_directory = ""\n')
    assert payload_cli.main(["--config", str(cfg), "--origin", "-12.5,-77.0,100", "--check"]) == 0
    assert "configuration good" in capsys.readouterr().out


def test_sitl_run_takes_southern_origin_and_negative_enu_pairs():
    argv = join_negative_values(
        ["run", "--origin", "-35.36,149.16,584", "--orbit-centre", "-500,200", "--traffic-offset", "-10,-20"],
        sitl_cli.NEGATIVE_VALUE_OPTIONS)
    cfg = sitl_cli.run_config_from_args(sitl_cli.build_parser().parse_args(argv))
    assert (cfg.origin.lat_deg, cfg.origin.lon_deg, cfg.origin.alt_m) == (-35.36, 149.16, 584.0)
    assert cfg.orbit_centre_xy_m == (-500.0, 200.0) and cfg.traffic_offset_xy_m == (-10.0, -20.0)
