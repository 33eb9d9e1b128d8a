"""Hostile configuration files for the payload (issue 7): mutations of ``systemd/payload.example.toml``
(wrong types, unknown keys and sections, out-of-range numbers, missing sections, TOML syntax errors,
bytes that are not UTF-8, files that are not configurations) are refused with a one-line
:class:`payload.config.ConfigError` naming the field (or the line, for TOML syntax), never a traceback;
``groundwatch-payload --config X`` exits 2 (a refused configuration, payload.cli) with one line.

The TOML strategies here (``TOML_VALUES``, ``mutated``, ``to_toml``, ``mutated_text``) serve the
ground link's tests too (tests/groundlink/test_fuzz_config_files.py). Hypothesis runs derandomised.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from payload.config import (
    MAX_CONFIG_BYTES,
    Config,
    ConfigError,
    load_config,
    parse_config,
    parse_toml_text,
    set_flag_overrides,
)

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "systemd" / "payload.example.toml"
FUZZ = dict(derandomize=True, database=None, deadline=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# ------------------------------------------------------------------------ TOML values and mutations

KEY_TEXT = st.text(st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=8)
SCALARS = st.one_of(
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(st.characters(blacklist_categories=("Cs",)), max_size=12),
    st.booleans(),
    st.datetimes(),
    st.dates(),
    st.times(),
    st.sampled_from(["", "paper", "default", "/", "/dev/null", "tcp/127.0.0.1:0", "udpout:127.0.0.1:0",
                     "udpin:[::1]:99999", "tcp:host:-1", "/dev/ttyS0,abc", "x\x00y", -1, 0, 1, 2**63, -0.0,
                     1e308, -1e308, math.nan]),
)
TOML_VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(KEY_TEXT, inner, max_size=3)),
    max_leaves=6,
)


@st.composite
def mutated(draw, base: Mapping[str, Any]):
    """(a deep copy of ``base`` with 1-3 mutations, the top-level sections touched).

    Mutations: a field set to any TOML value, a field removed, an unknown field, an unknown section,
    a section removed, a section replaced by a non-table value.
    """
    data = {k: dict(v) if isinstance(v, Mapping) else v for k, v in base.items()}
    touched: set[str] = set()
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["set", "set", "set", "drop_field", "unknown_field", "unknown_section",
                                   "drop_section", "not_a_table"]))
        if op == "unknown_section":
            name = draw(KEY_TEXT.filter(lambda k: k not in base))
            data[name] = draw(st.dictionaries(KEY_TEXT, TOML_VALUES, max_size=2))
            touched.add(name)
            continue
        tables = sorted(k for k, v in data.items() if isinstance(v, dict))
        if not tables:
            break
        sec = draw(st.sampled_from(tables))
        touched.add(sec)
        table = data[sec]
        if op == "set" and table:
            table[draw(st.sampled_from(sorted(table)))] = draw(TOML_VALUES)
        elif op == "drop_field" and table:
            del table[draw(st.sampled_from(sorted(table)))]
        elif op == "unknown_field":
            table[draw(KEY_TEXT.filter(lambda k, t=table: k not in t))] = draw(TOML_VALUES)
        elif op == "drop_section":
            del data[sec]
        elif op == "not_a_table":
            data[sec] = draw(SCALARS)
    return data, touched


def _toml_string(s: str) -> str:
    out = []
    for c in s:
        if c in '"\\':
            out.append("\\" + c)
        elif ord(c) < 0x20 or c == "\x7f":
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def toml_value(v: Any) -> str:
    """A TOML literal of ``v`` (tomllib reads it back as ``v``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_toml_string(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    return v.isoformat()  # datetime, date, time


def to_toml(data: Mapping[str, Any]) -> str:
    """A TOML document of ``data``: top-level values first, then one ``[section]`` per table."""
    lines = [f"{_toml_string(k)} = {toml_value(v)}" for k, v in data.items() if not isinstance(v, Mapping)]
    for k, v in data.items():
        if isinstance(v, Mapping):
            lines.append(f"[{_toml_string(k)}]")
            lines += [f"{_toml_string(kk)} = {toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


@st.composite
def mutated_text(draw, text: str):
    """(text of ``text`` with one line-level mutation, the 1-based line of a TOML syntax error it must
    cause or None). Mutations: a value replaced by any TOML literal, a line repeated (a key defined
    twice: a syntax error on the copy), garbage appended to a value line (a syntax error there), a
    line deleted."""
    lines = text.splitlines()
    values = [i for i, ln in enumerate(lines) if "=" in ln and not ln.lstrip().startswith("#")]
    i = draw(st.sampled_from(values))
    op = draw(st.sampled_from(["value", "value", "repeat", "garbage", "delete"]))
    bad_line = None
    if op == "value":
        key = lines[i].split("=", 1)[0]
        lines[i] = f"{key}= {toml_value(draw(TOML_VALUES))}"
    elif op == "repeat":
        lines.insert(i + 1, lines[i].split("#", 1)[0])
        bad_line = i + 2
    elif op == "garbage":
        junk = draw(st.sampled_from(["x", "= 1", "]", "'", '"a']))
        lines[i] = lines[i].split("#", 1)[0].rstrip() + " " + junk
        bad_line = i + 1
    else:
        del lines[i]
    return "\n".join(lines) + "\n", bad_line


def check_refusal(err: ConfigError, touched: set[str]) -> None:
    """A refusal names a field of a section that was mutated, in one line."""
    text = str(err)
    assert text and "\n" not in text, text
    section = err.field if err.field in touched else err.field.split(".", 1)[0].split("[", 1)[0]
    assert section in touched, (err.field, touched, text)  # a section may be named "." itself
    assert err.reason


# ------------------------------------------------------------------------------------------ payload

BASE = tomllib.loads(EXAMPLE.read_text(encoding="utf-8"))
FIELDS = [(sec, key, value) for sec, table in BASE.items() for key, value in table.items()]


def test_the_example_is_valid_and_the_strategy_round_trips():
    assert isinstance(load_config(EXAMPLE), Config)
    assert tomllib.loads(to_toml(BASE)) == BASE


@settings(max_examples=300, **FUZZ)
@given(mutated(BASE))
def test_mutated_configs_are_accepted_or_refused_naming_a_mutated_field(case):
    data, touched = case
    try:
        parse_config(data)
    except ConfigError as err:
        check_refusal(err, touched)


def _wrong_types(value: Any) -> list[Any]:
    if isinstance(value, bool):
        return [1, "true", [True]]
    if isinstance(value, int | float):
        return ["1", True, [value], {"v": value}]
    if isinstance(value, str):
        return [5, ["udpin:127.0.0.1:1"], False]
    return ["x", 3, {"a": 1}]  # lists


@pytest.mark.parametrize(("section", "key", "value"), FIELDS, ids=[f"{s}.{k}" for s, k, _ in FIELDS])
def test_every_field_of_a_wrong_type_is_refused_by_its_name(section, key, value):
    for wrong in _wrong_types(value):
        data = {s: dict(t) for s, t in BASE.items()}
        data[section][key] = wrong
        with pytest.raises(ConfigError) as err:
            parse_config(data)
        assert err.value.field.split("[", 1)[0] == f"{section}.{key}", (wrong, str(err.value))
        assert "\n" not in str(err.value)


NUMERIC = [(s, k, v) for s, k, v in FIELDS if isinstance(v, int | float) and not isinstance(v, bool)]


@pytest.mark.parametrize(("section", "key", "value"), NUMERIC, ids=[f"{s}.{k}" for s, k, _ in NUMERIC])
def test_absurd_numbers_are_refused_by_the_field_name(section, key, value):
    absurd = [-(2**63), 2**63, -1e308, 1e308]
    absurd += [] if isinstance(value, int) else [math.nan, math.inf, -math.inf]
    accepted = []
    for v in absurd:
        data = {s: dict(t) for s, t in BASE.items()}
        data[section][key] = v
        try:
            parse_config(data)
        except ConfigError as err:
            assert err.field == f"{section}.{key}", str(err)
        else:
            accepted.append(v)
    # at most one end of the real line may be meaningful (a field with no maximum, say); NaN and the
    # infinities never are
    assert len(accepted) <= 1 and all(math.isfinite(v) for v in accepted), accepted


EXAMPLE_TEXT = EXAMPLE.read_text(encoding="utf-8")


def _line(text: str, fragment: str) -> int:
    return text[: text.index(fragment)].count("\n") + 1


@settings(max_examples=200, **FUZZ)
@given(mutated_text(EXAMPLE_TEXT))
def test_mutated_text_is_refused_with_the_line_of_a_syntax_error_or_the_field(case):
    text, bad_line = case
    try:
        parse_config(parse_toml_text(text, "config", "payload.toml"))
    except ConfigError as err:
        assert "\n" not in str(err) and err.reason
        if bad_line is not None:
            assert err.field == "config" and f"line {bad_line}," in str(err), (bad_line, str(err))
        return
    assert bad_line is None


def _file(tmp_path: Path, content: bytes) -> Path:
    p = tmp_path / "payload.toml"
    p.write_bytes(content)
    return p


@pytest.mark.parametrize(("content", "fragment"), [
    (EXAMPLE_TEXT.encode().replace(b'swarm = "groundwatch"', b'swarm = "ground\xffwatch"'),
     f"line {_line(EXAMPLE_TEXT, 'swarm = ')}: not UTF-8 text (byte 0xff)"),
    (b"a = " + b"[" * 5000 + b"]" * 5000, "nested too deeply"),
    (b"a = " + b"{b = " * 3000 + b"1" + b"}" * 3000, "nested too deeply"),
    (b"[uav\nid = 1\n", "not valid TOML"),
    (b"\x00\x01\x02", "not valid TOML"),
    (b"", "uav.id: None: required"),
    (b'["uav\\nid"]\nx = 1\n', "'uav\\nid': {'x': 1}: unknown section"),
    (b"[uav]\nid = 1\n[mavlink]\nurl = 'udpin:127.0.0.1:14550'\n[pose]\nmount_q = [0.0, 0.0, 0.0, 0.0]\n",
     "pose.mount_q: [0.0, 0.0, 0.0, 0.0]: must be a unit quaternion"),
])
def test_bad_files_are_one_config_error(tmp_path, content, fragment):
    with pytest.raises(ConfigError) as err:
        load_config(_file(tmp_path, content))
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_a_bom_is_no_key_and_files_that_are_no_configuration_are_refused_without_reading_them(tmp_path):
    assert load_config(_file(tmp_path, b"\xef\xbb\xbf" + EXAMPLE_TEXT.encode())).uav.id == 1
    with pytest.raises(ConfigError, match=f"larger than {MAX_CONFIG_BYTES} bytes"):
        load_config("/dev/zero")  # read no further than the limit: no hang, no memory blow-up
    with pytest.raises(ConfigError, match="larger than"):
        load_config(_file(tmp_path, b"# " + b"x" * MAX_CONFIG_BYTES + b"\n"))
    for path, why in ((tmp_path, "Is a directory"), (tmp_path / "none.toml", "No such file"),
                      ("bad\x00path.toml", "embedded null")):
        with pytest.raises(ConfigError, match=why) as err:
            load_config(path)
        assert err.value.field == "config"


def test_set_flags_cannot_crash_the_parser():
    with pytest.raises(ConfigError, match="nested too deeply"):
        set_flag_overrides(["tracker.alpha=" + "[" * 5000 + "]" * 5000])
    assert set_flag_overrides(["uav.swarm=a b"]) == {"uav.swarm": "a b"}  # not TOML: a string
    with pytest.raises(ConfigError) as err:
        parse_config(BASE, set_flag_overrides(["pose.capacity=1e400"]))
    assert err.value.field == "pose.capacity"


# ------------------------------------------------------------------------------- the console script


def _exe() -> str:
    exe = shutil.which("groundwatch-payload", path=str(Path(sys.executable).parent))
    assert exe, "groundwatch-payload is not installed in the venv: pip install -e . --no-deps"
    return exe


@pytest.mark.parametrize(("content", "args", "fragment"), [
    (EXAMPLE_TEXT.replace("\nid = 1", "\nid = 1\nid = 2", 1).encode(), (),
     f"line {_line(EXAMPLE_TEXT, chr(10) + 'id = 1') + 2}, column"),  # the repeated key, after id = 1
    (EXAMPLE_TEXT.replace("heartbeat_hz = 1.0", "heartbeat_hz = nan").encode(), (),
     "mavlink.heartbeat_hz: nan: must be finite"),
    (EXAMPLE_TEXT.replace("[sensor]", "[sensors]").encode(), (), "sensors: "),
    (b"\xff\xfe[\x00u\x00a\x00v\x00]", (), "line 1: not UTF-8 text"),
    (EXAMPLE_TEXT.encode(), ("--set", "tracker.sigma_m=1e308"), "tracker.sigma_m: 1e+308: must be <= 100"),
    (EXAMPLE_TEXT.encode(), ("--origin", "1,2"), "--origin: '1,2': must be LAT,LON,ALT"),
])
def test_cli_refuses_a_bad_configuration_with_exit_2_and_one_line(tmp_path, content, args, fragment):
    cmd = [_exe(), "--config", str(_file(tmp_path, content)), *args]
    proc = subprocess.run(cmd, capture_output=True, timeout=60)
    err = proc.stderr.decode("utf-8")
    assert proc.returncode == 2, (proc.returncode, err)  # 2: refused, not 1 (payload.cli: start-up failure)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith("groundwatch-payload: configuration refused: ") and fragment in err, err
    assert proc.stdout == b""
