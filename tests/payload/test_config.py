"""payload.config: the documented example parses to the defaults, every field is documented, bad
values are refused with "section.field: value: reason", overrides win."""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path

import pytest

from payload.config import (
    Config,
    ConfigError,
    FusionSection,
    load_config,
    parse_config,
    parse_mavlink_url,
)
from payload.tracking.track_fusion import FusionConfig
from payload.tracking.tracker import TrackerConfig

EXAMPLE = Path(__file__).resolve().parents[2] / "systemd" / "payload.example.toml"
MINIMAL = {"uav": {"id": 3}, "mavlink": {"url": "udpin:127.0.0.1:14550"}}


def _sections_of(cfg: Config) -> dict[str, object]:
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}


def _field_names(section: object) -> list[str]:
    if isinstance(section, FusionSection):
        return ["enabled", "delay_s", *(f.name for f in dataclasses.fields(FusionConfig))]
    return [f.name for f in dataclasses.fields(section) if not f.name.startswith("_")]


def test_example_parses_and_holds_the_defaults():
    example = load_config(EXAMPLE)
    defaults = parse_config({"uav": {"id": 1}, "mavlink": {"url": example.mavlink.url}})
    assert example == defaults


def test_every_field_is_documented_in_the_example_with_a_comment():
    text = EXAMPLE.read_text()
    sections = re.split(r"^\[(\w+)\]\s*$", text, flags=re.M)
    by_name = {sections[i]: sections[i + 1] for i in range(1, len(sections), 2)}
    cfg = load_config(EXAMPLE)
    assert set(by_name) == set(_sections_of(cfg))
    for name, section in _sections_of(cfg).items():
        body = by_name[name]
        for field_name in _field_names(section):
            m = re.search(rf"^(#\s*)?{field_name}\s*=", body, flags=re.M)
            assert m is not None, f"[{name}] {field_name} is not in {EXAMPLE.name}"
            # the field's comment block: the first line above it that is not another assignment
            above = [ln for ln in body[: m.start()].splitlines() if not re.match(r"\w+\s*=", ln)]
            assert m.group(1) or (above and above[-1].lstrip().startswith("#")), (
                f"[{name}] {field_name} has no comment above it"
            )


def test_example_fields_are_all_known():
    data = tomllib.loads(EXAMPLE.read_text())
    parse_config(data)  # unknown fields would be refused
    assert data["uav"]["id"] == 1


@pytest.mark.parametrize(
    ("change", "field_name", "fragment"),
    [
        ({"uav": {"id": 0}}, "uav.id", "must be >= 1"),
        ({"uav": {"id": 65}}, "uav.id", "must be <= 64"),
        ({"uav": {"id": 1.5}}, "uav.id", "must be an integer"),
        ({"uav": {"id": True}}, "uav.id", "must be an integer"),
        ({"uav": {"swarm": "Bad/Swarm"}}, "uav.swarm", "[a-z0-9_-]"),
        ({"uav": {"colour": "red"}}, "uav.colour", "unknown field"),
        ({"mavlink": {"url": "http://x"}}, "mavlink.url", "not a MAVLink URL"),
        ({"mavlink": {"url": "udpout:127.0.0.1:0"}}, "mavlink.url", "port 1..65535"),
        ({"mavlink": {"clock": "gps"}}, "mavlink.clock", "must be one of"),
        ({"mavlink": {"position_source": "ned"}}, "mavlink.position_source", "must be one of"),
        ({"mavlink": {"stream_hz": 0}}, "mavlink.stream_hz", "must be > 0"),
        ({"mavlink": {"system_id": 256}}, "mavlink.system_id", "must be <= 255"),
        ({"origin": {"lat_deg": 91.0}}, "origin.lat_deg", "must be <= 90"),
        ({"origin": {"lon_deg": float("nan")}}, "origin.lon_deg", "must be finite"),
        ({"pose": {"mount": "tripod"}}, "pose.mount", "must be one of"),
        ({"pose": {"mount_q": [1.0, 1.0, 0.0, 0.0]}}, "pose.mount_q", "unit quaternion"),
        ({"pose": {"lever_arm_frd_m": [0.0, 0.0]}}, "pose.lever_arm_frd_m", "3 numbers"),
        ({"pose": {"max_gap_s": 0.0}}, "pose.max_gap_s", "must be > 0"),
        ({"zenoh": {"mode": "mesh"}}, "zenoh.mode", "must be one of"),
        ({"zenoh": {"listen": "tcp/127.0.0.1:7447"}}, "zenoh.listen", "list of endpoints"),
        ({"zenoh": {"connect": ["tcp/127.0.0.1"]}}, "zenoh.connect[0]", "<proto>/<host>:<port>"),
        ({"zenoh": {"mode": "client"}}, "zenoh.connect", "router endpoint"),
        ({"zenoh": {"mode": "router"}}, "zenoh.listen", "must listen"),
        ({"zenoh": {"multicast_scouting": "no"}}, "zenoh.multicast_scouting", "true or false"),
        ({"sensor": {"conversion": "exact"}}, "sensor.conversion", "must be one of"),
        ({"tracker": {"confirm_m": 9}}, "tracker.confirm_m", "1..5"),
        ({"tracker": {"sigma_m": -1.0}}, "tracker.sigma_m", "> 0"),
        ({"tracker": {"confirm_n": 5.0}}, "tracker.confirm_n", "type int"),
        ({"tracker": {"gate": 0.9}}, "tracker.gate", "unknown field"),
        ({"fusion": {"criterion": "max"}}, "fusion.criterion", "must be one of"),
        ({"fusion": {"delay_s": -0.5}}, "fusion.delay_s", "must be >= 0"),
        ({"fusion": {"enabled": 1}}, "fusion.enabled", "true or false"),
        ({"process": {"log_level": "loud"}}, "process.log_level", "must be one of"),
        ({"process": {"status_interval_s": 0}}, "process.status_interval_s", "must be > 0"),
        ({"radar": {}}, "radar", "unknown section"),
    ],
)
def test_bad_fields_are_refused_naming_field_value_and_reason(change, field_name, fragment):
    data = {k: dict(v) for k, v in MINIMAL.items()}
    for section, table in change.items():
        data.setdefault(section, {}).update(table)
    with pytest.raises(ConfigError) as err:
        parse_config(data)
    assert err.value.field == field_name
    text = str(err.value)
    assert text.startswith(f"{field_name}: ")
    assert fragment in text


@pytest.mark.parametrize("missing", [("uav", "id"), ("mavlink", "url")])
def test_required_fields(missing):
    data = {k: dict(v) for k, v in MINIMAL.items()}
    del data[missing[0]][missing[1]]
    with pytest.raises(ConfigError, match=rf"^{missing[0]}\.{missing[1]}: None: required"):
        parse_config(data)


def test_overrides_win_and_are_validated():
    cfg = parse_config(MINIMAL, {"uav.id": 7, "zenoh.listen": ["tcp/127.0.0.1:7447"], "tracker.sigma_m": 1})
    assert cfg.uav.id == 7
    assert cfg.zenoh.listen == ("tcp/127.0.0.1:7447",)
    assert cfg.tracker == TrackerConfig(sigma_m=1.0)
    assert cfg.zenoh.settings().listen == ("tcp/127.0.0.1:7447",)
    with pytest.raises(ConfigError, match=r"^uav\.id: 99: "):
        parse_config(MINIMAL, {"uav.id": 99})
    with pytest.raises(ConfigError, match=r"^nosection: "):
        parse_config(MINIMAL, {"nosection": 1})


def test_foreign_sections_map_onto_their_dataclasses():
    cfg = parse_config({**MINIMAL, "fusion": {"peer_timeout_s": 3, "n_ary": "optimal", "delay_s": 0.5}})
    assert cfg.fusion.fusion == FusionConfig(peer_timeout_s=3.0, n_ary="optimal")
    assert cfg.fusion.delay_s == 0.5 and cfg.fusion.enabled


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"^config: .*cannot be read"):
        load_config(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[uav]\nid = = 3\n")
    with pytest.raises(ConfigError, match=r"^config: .*not valid TOML .*line 2"):
        load_config(bad)


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin:127.0.0.1:14550", ("udpin", "127.0.0.1:14550", None)),
        ("udp:127.0.0.1:14550", ("udpin", "127.0.0.1:14550", None)),
        ("udpout:10.0.0.1:14555", ("udpout", "10.0.0.1:14555", None)),
        ("tcp:localhost:5760", ("tcp", "localhost:5760", None)),
        ("/dev/ttyACM0", ("serial", "/dev/ttyACM0", None)),
        ("/dev/ttyUSB1,921600", ("serial", "/dev/ttyUSB1", 921600)),
        ("serial:/dev/ttyAMA0:115200", ("serial", "/dev/ttyAMA0", 115200)),
    ],
)
def test_mavlink_urls(url, expected):
    assert parse_mavlink_url(url) == expected
    assert parse_config(MINIMAL, {"mavlink.url": url}).mavlink.endpoint == expected


@pytest.mark.parametrize(
    "url", ["", "udp:127.0.0.1", "tcp:127.0.0.1:99999", "tcp:127.0.0.1:0", "ttyACM0", 14550]
)
def test_bad_mavlink_urls(url):
    with pytest.raises(ConfigError, match=r"^mavlink\.url: "):
        parse_mavlink_url(url)
