"""Hostile configuration files of the ground link (issue 7): its TOML configuration
(``systemd/groundlink.example.toml``, groundlink.config), classifier profiles (groundlink/profiles/*.toml,
groundlink.profile) and behaviour libraries (groundlink/behaviours/*.toml, groundlink.behaviours.library).

Mutations (wrong types, unknown keys, out-of-range numbers, missing sections, TOML syntax, bytes that are
not UTF-8, files that are no configuration) are refused with one line naming the field (configuration)
or the file and line (profiles, libraries), never a traceback; ``groundwatch-groundlink run --config X``
exits 2 with one line. A library that loads evaluates any mode string without raising. Hypothesis runs
derandomised; the strategies come from tests/payload/test_fuzz_config.py.
"""

from __future__ import annotations

import copy
import math
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundlink.behaviours import Kinematics, evaluate, library_from_dict, load_library, parse_library
from groundlink.behaviours.library import LEVELS, MAX_WINDOW
from groundlink.config import Config, ConfigError, load_config, parse_config
from groundlink.profile import load_profile, parse_profile, profile_from_dict
from groundlink.toml_lines import MAX_FILE_BYTES
from groundlink.toml_lines import ConfigError as FileError
from tests.payload.test_fuzz_config import (
    FUZZ,
    KEY_TEXT,
    TOML_VALUES,
    check_refusal,
    mutated,
    mutated_text,
    to_toml,
)

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "systemd" / "groundlink.example.toml"
EXAMPLE_TEXT = EXAMPLE.read_text(encoding="utf-8")
BASE = tomllib.loads(EXAMPLE_TEXT)
FIELDS = [(sec, key, value) for sec, table in BASE.items() for key, value in table.items()]
PROFILES = sorted((ROOT / "groundlink" / "profiles").glob("*.toml"))
LIBRARIES = sorted((ROOT / "groundlink" / "behaviours").glob("*.toml"))


def _line(text: str, fragment: str) -> int:
    return text[: text.index(fragment)].count("\n") + 1


# ------------------------------------------------------------------------------ the configuration


def test_the_example_is_valid_and_round_trips():
    assert isinstance(load_config(EXAMPLE), Config)
    assert tomllib.loads(to_toml(BASE)) == BASE


@settings(max_examples=200, **FUZZ)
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
        return [5, ["x"], False]
    return ["udpout:127.0.0.1:1", 3, {"a": 1}]  # lists


@pytest.mark.parametrize(("section", "key", "value"), FIELDS, ids=[f"{s}.{k}" for s, k, _ in FIELDS])
def test_every_field_of_a_wrong_type_is_refused_by_its_name(section, key, value):
    for wrong in _wrong_types(value):
        data = copy.deepcopy(BASE)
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
    for v in absurd:
        data = copy.deepcopy(BASE)
        data[section][key] = v
        with pytest.raises(ConfigError) as err:
            parse_config(data)
        assert err.value.field == f"{section}.{key}", str(err.value)


@pytest.mark.parametrize("uavs", [5, "tcp:127.0.0.1:5760", {"sysid": 1}, [{"sysid": 1}], [[1, 2]],
                                  [{"sysid": 1, "url": "tcp:127.0.0.1:5760", "x": 1}]])
def test_bad_uav_tables_are_refused_by_name(uavs):
    data = copy.deepcopy(BASE)
    data["mavlink"]["uavs"] = uavs
    with pytest.raises(ConfigError) as err:
        parse_config(data)
    assert err.value.field.startswith("mavlink.uavs") and "\n" not in str(err.value)


@settings(max_examples=120, **FUZZ)
@given(mutated_text(EXAMPLE_TEXT))
def test_mutated_text_is_refused_with_the_line_of_a_syntax_error_or_the_field(case):
    text, bad_line = case
    p = _scratch / "groundlink.toml"
    p.write_text(text, encoding="utf-8")
    try:
        load_config(p)
    except ConfigError as err:
        assert "\n" not in str(err) and err.reason
        if bad_line is not None:
            assert err.field == "config" and f"line {bad_line}," in str(err), (bad_line, str(err))
        return
    assert bad_line is None


@pytest.fixture(autouse=True, scope="module")
def _scratch_dir(tmp_path_factory):
    global _scratch
    _scratch = tmp_path_factory.mktemp("fuzz_config_files")


_scratch = Path()


@pytest.mark.parametrize(("setting", "fragment"), [
    ("profile = '/dev/zero'", "larger than"),
    ("profile = 'nope'", "no such profile"),
    ("behaviours = '/'", "cannot read the file"),
    ('behaviours = "a\\u0000b.toml"', "embedded null"),
])
def test_the_profile_and_library_paths_of_the_configuration_are_refused_by_name(setting, fragment):
    key = setting.split(" ", 1)[0]
    text = EXAMPLE_TEXT.replace(f'{key} = "default"', setting, 1)
    with pytest.raises(ConfigError) as err:
        parse_config(tomllib.loads(text))
    assert err.value.field == f"recognition.{key}" and fragment in str(err.value)
    assert "\n" not in str(err.value)


def _exe() -> str:
    exe = shutil.which("groundwatch-groundlink", path=str(Path(sys.executable).parent))
    assert exe, "groundwatch-groundlink is not installed in the venv: pip install -e . --no-deps"
    return exe


@pytest.mark.parametrize(("content", "fragment"), [
    (EXAMPLE_TEXT.replace("[tracks]", "[tracks]\ntimeout_s = 1").encode(),
     f"line {_line(EXAMPLE_TEXT, chr(10) + 'timeout_s =') + 2}, column"),  # the original, a line down
    (EXAMPLE_TEXT.replace("uavs = []", "uavs = 1990-01-01").encode(),
     "mavlink.uavs: datetime.date(1990, 1, 1)"),
    (EXAMPLE_TEXT.replace('behaviours = "default"', 'behaviours = "/dev/zero"').encode(),
     "recognition.behaviours: '/dev/zero': /dev/zero: larger than"),
    (b"[record]\npath = 'x.db'\n[mavlink]\ngcs_urls = ['udpout:127.0.0.1:1']\n[\"tracks\\n\"]\n",
     "'tracks\\n': {}: unknown section"),
    (b"a = " + b"[" * 3000 + b"]" * 3000, "nested too deeply"),
])
def test_cli_refuses_a_bad_configuration_with_exit_2_and_one_line(tmp_path, content, fragment):
    p = tmp_path / "groundlink.toml"
    p.write_bytes(content)
    proc = subprocess.run([_exe(), "run", "--config", str(p)], capture_output=True, timeout=60)
    err = proc.stderr.decode("utf-8")
    assert proc.returncode == 2, (proc.returncode, err)  # refused: 2, not 1 (groundlink.app: a start failure)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith("groundwatch-groundlink: configuration refused: ") and fragment in err, err


# ------------------------------------------------------------------------------ profiles and libraries


def _paths(v, p=()):
    yield p
    if isinstance(v, dict):
        for k, x in v.items():
            yield from _paths(x, (*p, k))
    elif isinstance(v, list):
        for i, x in enumerate(v):
            yield from _paths(x, (*p, i))


@st.composite
def deep_mutated(draw, base: dict):
    """A deep copy of ``base`` with 1-3 mutations anywhere in its tree: a value replaced by any TOML
    value, an entry removed, an unknown key added to a table, an item appended to a list."""
    data = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(data))[1:]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = data
        for k in path[:-1]:
            parent = parent[k]
        op = draw(st.sampled_from(["set", "set", "delete", "add"]))
        if op == "set":
            parent[path[-1]] = draw(TOML_VALUES)
        elif op == "delete":
            del parent[path[-1]]
        elif isinstance(parent[path[-1]], dict):
            parent[path[-1]][draw(KEY_TEXT)] = draw(TOML_VALUES)
        elif isinstance(parent[path[-1]], list):
            parent[path[-1]].append(draw(TOML_VALUES))
    return data


PROFILE_DATA = {p.stem: tomllib.loads(p.read_text(encoding="utf-8")) for p in PROFILES}
LIBRARY_DATA = {p.stem: tomllib.loads(p.read_text(encoding="utf-8")) for p in LIBRARIES}


def test_the_shipped_files_load():
    assert sorted(PROFILE_DATA) == sorted(LIBRARY_DATA) == ["default", "paper"]
    for name in PROFILE_DATA:
        assert load_profile(name).name == name and load_library(name).name == name


@settings(max_examples=200, **FUZZ)
@given(st.sampled_from(sorted(PROFILE_DATA)).flatmap(lambda n: deep_mutated(PROFILE_DATA[n])))
def test_mutated_profiles_are_accepted_or_refused_in_one_line(data):
    try:
        profile_from_dict(data, "", "p.toml")
    except FileError as err:
        assert str(err).startswith("p.toml: ") and "\n" not in str(err) and err.reason


def _key_lines(text: str) -> list[tuple[int, str, str]]:
    """(line, section, key) of every ``key = value`` line of a profile."""
    out, section = [], ""
    for i, raw in enumerate(text.splitlines(), 1):
        s = raw.split("#", 1)[0].strip()
        if s.startswith("["):
            section = s.strip("[]")
        elif "=" in s:
            out.append((i, section, s.split("=", 1)[0].strip()))
    return out


PROFILE_KEYS = [(p, line, sec, key) for p in PROFILES for line, sec, key in
                _key_lines(p.read_text(encoding="utf-8")) if sec]


@pytest.mark.parametrize(("path", "line", "section", "key"), PROFILE_KEYS,
                         ids=[f"{p.stem}:{sec}.{key}" for p, _, sec, key in PROFILE_KEYS])
def test_a_bad_profile_value_is_refused_with_its_file_and_line(tmp_path, path, line, section, key):
    lines = path.read_text(encoding="utf-8").splitlines()
    for bad in ('"1"', "nan", "-1e308", "1e308", "true", "[1]", "1979-05-27"):
        lines_bad = list(lines)
        lines_bad[line - 1] = f"{key} = {bad}"
        p = tmp_path / path.name
        p.write_text("\n".join(lines_bad) + "\n", encoding="utf-8")
        with pytest.raises(FileError) as err:
            load_profile(p)
        assert err.value.line == line and err.value.field == f"{section}.{key}", (bad, str(err.value))
        assert str(err.value).startswith(f"{p}:{line}: {section}.{key}: ")


@settings(max_examples=200, **FUZZ)
@given(st.sampled_from(sorted(LIBRARY_DATA)).flatmap(lambda n: deep_mutated(LIBRARY_DATA[n])),
       st.lists(st.integers(-1, 8), min_size=1, max_size=90), st.integers(0, 2**32 - 1))
def test_mutated_libraries_are_refused_in_one_line_or_evaluate_any_mode_string(data, modes, seed):
    try:
        lib = library_from_dict(data, "", "lib.toml")
    except FileError as err:
        assert str(err).startswith("lib.toml") and "\n" not in str(err) and err.reason
        return
    K = len(modes)
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.4, 0.6, K))
    kin = Kinematics(t, rng.normal(0, 100, (K, 2)), rng.normal(0, 8, (K, 2)))
    raised = evaluate(lib, np.array(modes), kin)
    assert len(raised) == K
    names = {r.name: r.level for r in lib.rules}
    for at_k in raised:
        for r in at_k:
            assert names[r.name] == r.level and r.level in LEVELS


@settings(max_examples=60, **FUZZ)
@given(st.sampled_from(sorted(LIBRARY_DATA)), st.lists(st.integers(-1, 8), min_size=1, max_size=400))
def test_the_shipped_libraries_evaluate_any_mode_string(name, modes):
    K = len(modes)
    kin = Kinematics(np.arange(K) * 0.5, np.zeros((K, 2)), np.zeros((K, 2)))
    assert len(evaluate(load_library(name), np.array(modes), kin)) == K


RULE = 'name = "x"\n[[rule]]\nname = "r"\nlevel = "worrying"\n'
U_TURN = 'when = [{ feature = "u_turn_deg", min = 1 }]\n'


@pytest.mark.parametrize(("text", "line", "fragment"), [
    # each of these raised TypeError or evaluated into a MemoryError before issue 7's fuzzing
    (RULE + 'when = [{ approx = "4742", max_distance = 1, costs = ["a"] }]\n', 2,
     "rule 'r'.when[0].costs: ['a'] must be the name of a [costs.NAME] table"),
    ('name = "x"\n[costs.c]\nsubstitute = 5\n' + RULE[11:] + 'when = [{ runs = "27", min = 1 }]\n', 3,
     "costs.c.substitute: 5 must be a list"),
    (RULE + "window = 1000000000000\nwhen = [{ feature = 'closest_return_m', max = 5 }]\n", 2,
     f"rule 'r'.window: 1000000000000 must be <= {MAX_WINDOW}"),
    # accepted silently: a rule that can never hold, a feature that is never computed right
    (RULE + 'when = [{ runs = "27", min = nan }]\n', 2, "rule 'r'.when[0].min: nan must be a number"),
    (RULE + 'when = [{ approx = "27", max_distance = nan }]\n', 2, "max_distance: nan must be a number"),
    ('name = "x"\n[features]\nmin_chord_m = inf\n' + RULE[11:] + U_TURN,
     3, "features.min_chord_m: inf must be a finite number >= 0"),
    # named, where only the cost table was
    ('name = "x"\n[costs.c]\ndefault_indel = "2"\n' + RULE[11:] + 'when = [{ runs = "27", min = 1 }]\n', 3,
     "costs.c.default_indel: '2' must be a number"),
    ('name = "x"\n[costs.c]\nindel = { "2" = [1] }\n' + RULE[11:] + 'when = [{ runs = "27", min = 1 }]\n', 3,
     "costs.c.indel.2: [1] must be a number"),
    # one line, whatever the key
    ('name = "x"\n"a\\nb" = 1\n' + RULE[11:] + 'when = [{ runs = "27", min = 1 }]\n', None,
     "'a\\nb': unknown key"),  # (line_of finds no escaped key: no line, still one line)
])
def test_malformed_libraries_found_by_fuzzing_are_refused_with_line_and_reason(text, line, fragment):
    with pytest.raises(FileError) as err:
        parse_library(text, "lib.toml")
    assert err.value.line == line and fragment in str(err.value), str(err.value)
    assert str(err.value).startswith(f"lib.toml:{line}: " if line else "lib.toml: ")
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("loader", [load_profile, load_library], ids=["profile", "library"])
def test_files_that_are_no_profile_or_library_are_refused_with_file_and_line(tmp_path, loader):
    shipped = (PROFILES if loader is load_profile else LIBRARIES)[0].read_bytes()
    cases = [
        (shipped.replace(b'name = "', b'name = "\xff', 1), _line(shipped.decode(), 'name = "'),
         "not UTF-8 text"),
        (b"a = " + b"[" * 5000 + b"]" * 5000, None, "nested too deeply"),
        (shipped + b"\n[window\n", shipped.count(b"\n") + 2, "TOML syntax error"),
        (b"\xef\xbb\xbf" + shipped, None, None),  # a BOM is no key: loads
    ]
    for i, (content, line, fragment) in enumerate(cases):
        p = tmp_path / f"f{i}.toml"
        p.write_bytes(content)
        if fragment is None:
            loader(p)
            continue
        with pytest.raises(FileError) as err:
            loader(p)
        assert err.value.line == line and fragment in str(err.value) and "\n" not in str(err.value)
        assert str(err.value).startswith(f"{p}:{line}: " if line else f"{p}: ")
    big = tmp_path / "big.toml"
    big.write_bytes(b"# " + b"x" * MAX_FILE_BYTES + b"\n")
    for path in (big, Path("/dev/zero")):
        with pytest.raises(FileError, match=f"larger than {MAX_FILE_BYTES} bytes"):
            loader(path)
    with pytest.raises(FileError, match="embedded null"):
        loader("bad\x00name.toml")


def test_a_profile_of_any_valid_values_is_a_profile():
    """profile_from_dict is the gate: a profile it passes builds (no hidden constraint left to crash)."""
    data = PROFILE_DATA["default"]
    assert parse_profile(to_toml(data), "p.toml") == profile_from_dict(data, "", "p.toml")


def test_a_u_turn_rule_evaluates_an_empty_track():
    lib = parse_library(RULE + 'when = [{ feature = "u_turn_deg", min = 1 }]\n')
    empty = Kinematics(np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2)))
    assert evaluate(lib, np.zeros(0, dtype=int), empty) == []
