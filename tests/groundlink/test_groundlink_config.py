"""groundlink.config: the example file documents every field with its default, bad values are refused
naming the field, the value and the reason, flags override the file, and `run --check` says so."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from groundlink import app
from groundlink.config import Config, ConfigError, load_config, parse_config

EXAMPLE = Path(__file__).resolve().parents[2] / "systemd" / "groundlink.example.toml"
REQUIRED_EXAMPLES = {("record", "path"), ("mavlink", "gcs_urls")}
MINIMAL = {"record": {"path": "/tmp/gl.db"}, "mavlink": {"gcs_urls": ["udpout:127.0.0.1:14550"]}}


def test_example_file_is_valid_and_documents_every_field_with_its_default():
    data = tomllib.loads(EXAMPLE.read_text())
    config = load_config(EXAMPLE)
    text = EXAMPLE.read_text()
    for section in dataclasses.fields(Config):
        sec = getattr(config, section.name)
        assert section.name in data, f"[{section.name}] missing from the example"
        for f in dataclasses.fields(sec):
            if not f.init:
                continue
            assert f.name in data[section.name], f"{section.name}.{f.name} not in the example"
            assert "\n# " in text.split(f"\n{f.name} =")[0][-300:], f"{section.name}.{f.name} has no comment"
            if (section.name, f.name) in REQUIRED_EXAMPLES:
                continue
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            value = getattr(sec, f.name)
            assert value == default, f"{section.name}.{f.name}: example {value!r} != default {default!r}"
    assert config.record.path == "/var/lib/groundwatch-groundlink/record.db"


def test_minimal_config_takes_the_defaults():
    c = parse_config(MINIMAL)
    assert (c.swarm.name, c.tracks.timeout_s, c.alerts.repeat_interval_s, c.mavlink.system_id) == (
        "groundwatch", 10.0, 60.0, 250)
    assert c.mavlink.out_config().gcs_urls == ("udpout:127.0.0.1:14550",)
    live = c.recognition.live_config()
    assert live.profile.name == "default" and live.every_samples == 8


def _with(section: str, **fields):
    data = {k: dict(v) for k, v in MINIMAL.items()}
    data.setdefault(section, {}).update(fields)
    return data


@pytest.mark.parametrize(
    "data, field, reason",
    [
        ({"mavlink": {"gcs_urls": []}, "record": {"path": "x"}}, "mavlink.gcs_urls", "would go nowhere"),
        ({"mavlink": {"gcs_urls": ["udpout:127.0.0.1:1"]}}, "record.path", "required"),
        (_with("mavlink", gcs_urls=["serial:/dev/x"]), "mavlink.gcs_urls[0]", "not a MAVLink URL"),
        (_with("mavlink", gcs_urls="udpout:127.0.0.1:1"), "mavlink.gcs_urls", "must be a list"),
        (_with("mavlink", uavs=[{"sysid": 0, "url": "tcp:127.0.0.1:1"}]), "mavlink.uavs[0].sysid", "1..254"),
        (_with("mavlink", uavs=[{"sysid": 1}]), "mavlink.uavs[0].url", "required"),
        (_with("mavlink", uavs=[{"sysid": 1, "url": "tcp:127.0.0.1:1", "port": 3}]), "mavlink.uavs[0].port",
         "unknown field"),
        (_with("mavlink", uavs=[{"sysid": 3, "url": "tcp:127.0.0.1:1"}], system_id=3), "mavlink.system_id",
         "is a UAV's system id"),
        (_with("mavlink", roi="yes"), "mavlink.roi", "true or false"),
        (_with("mavlink", roi_level="alarming"), "mavlink.roi_level", "suspicious, worrying"),
        (_with("tracks", timeout_s=0), "tracks.timeout_s", "must be > 0.0"),
        (_with("tracks", timeout_s="10"), "tracks.timeout_s", "must be a number"),
        (_with("tracks", timout_s=3.0), "tracks.timout_s", "unknown field"),
        (_with("tracks", max_backlog_mb=0), "tracks.max_backlog_mb", ">= 1"),
        (_with("tracks", max_backlog_mb=2.5), "tracks.max_backlog_mb", "integer"),
        (_with("alerts", repeat_interval_s=float("nan")), "alerts.repeat_interval_s", "finite"),
        (_with("recognition", every_samples=0), "recognition.every_samples", "must be >= 1"),
        (_with("recognition", profile="nonesuch"), "recognition.profile", "no such profile"),
        (_with("recognition", behaviours="nonesuch"), "recognition.behaviours", "no such library"),
        (_with("swarm", name="Big Swarm"), "swarm.name", "[a-z0-9_-]"),
        (_with("origin", lat_deg=91.0), "origin.lat_deg", "<= 90"),
        (_with("zenoh", connect=["tcp/127.0.0.1"]), "zenoh.connect[0]", "<proto>/<host>:<port>"),
        (_with("process", log_level="loud"), "process.log_level", "debug, info"),
        (_with("sensor", x=1), "sensor", "unknown section"),
    ],
)
def test_bad_values_are_refused_naming_field_value_and_reason(data, field, reason):
    with pytest.raises(ConfigError) as exc:
        parse_config(data)
    assert exc.value.field == field
    assert reason in str(exc.value)
    assert str(exc.value).startswith(f"{field}: ")


def test_overrides_win_over_the_file(tmp_path):
    c = load_config(EXAMPLE, {"record.path": str(tmp_path / "r.db"), "tracks.timeout_s": 3.0,
                              "mavlink.gcs_urls": ["tcp:127.0.0.1:5790"]})
    assert (c.record.path, c.tracks.timeout_s, c.mavlink.gcs_urls) == (
        str(tmp_path / "r.db"), 3.0, ("tcp:127.0.0.1:5790",))


def test_run_check_good_and_refused(tmp_path, capsys):
    assert app.main(["--config", str(EXAMPLE), "--record", str(tmp_path / "x.db"), "--check"]) == 0
    assert "configuration good" in capsys.readouterr().out
    code = app.main(["--config", str(EXAMPLE), "--set", "tracks.timeout_s=-1", "--check"])
    err = capsys.readouterr().err
    assert code == 2 and "tracks.timeout_s: -1: must be > 0.0" in err
    assert app.main(["--config", str(tmp_path / "missing.toml"), "--check"]) == 2
    assert "cannot be read" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[record\npath = 1\n")
    assert app.main(["--config", str(bad), "--check"]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert app.main(["--config", str(EXAMPLE), "--set", "nodot", "--check"]) == 2
    assert "--set" in capsys.readouterr().err
