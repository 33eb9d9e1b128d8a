"""Hostile input to ``groundlink.classify`` (issue 7): random and mutated CSV rows never raise; each bad
row is refused with its line number and the reason and counted, and the good rows are classified exactly
as a run on the good rows alone would classify them.

Hypothesis runs derandomised (fixed examples, no database) with small budgets; the chain runs with the
paper profile and library (the fastest) except where said. A few cases go through the console script
(exit code, stderr).
"""

from __future__ import annotations

import csv
import io
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from groundlink import classify
from groundlink.behaviours import load_library
from groundlink.profile import load_profile

PROFILE = load_profile("paper")
LIBRARY = load_library("paper")
FUZZ = dict(derandomize=True, database=None, deadline=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# track ids: any printable text without line breaks (csv.writer quotes commas and quotes)
ID_CHARS = st.characters(blacklist_categories=("Cs", "Cc", "Zl", "Zp"))
TRACK_ID = st.text(ID_CHARS, min_size=1, max_size=6).filter(lambda s: bool(s.strip()))
NOT_FINITE = ["nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e999", "-1e400"]


def _parses(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


NOT_A_NUMBER = st.one_of(
    st.sampled_from(["", " ", "abc", "1,5", "0x10", "1.2.3", "--1", "1e", "é", "\x00", "1\x00"]),
    st.text(ID_CHARS, max_size=12).filter(lambda s: not _parses(s.strip())),
)


def _csv_line(cells: list[str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="").writerow(cells)
    return buf.getvalue()


@st.composite
def hostile_file(draw):
    """(lines with header, expected {line: reason fragment}, good-only lines).

    The good rows: 1-3 tracks at 2 Hz with jitter, shuffled (times run backwards through the file);
    the columns in any order, optional ``note`` (unicode) and ``sigma`` columns. The bad rows: values
    that are not numbers, not finite or absurd, a wrong field count, an empty track id, a bad sigma, a
    duplicate time (placed after the row it repeats). Blank lines, a BOM and CRLF at random.
    """
    cols = ["track_id", "t", "x", "y"]
    if draw(st.booleans()):
        cols.append("note")
    if draw(st.booleans()):
        cols.append("sigma")
    cols = draw(st.permutations(cols))
    ids = draw(st.lists(TRACK_ID, min_size=1, max_size=3, unique_by=lambda s: s.strip()))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    good: list[dict[str, str]] = []
    for tid in ids:
        n = draw(st.integers(1, 24))
        t0 = draw(st.sampled_from([0.0, -50.0, 1.7e9]))
        speed, ampl = rng.uniform(0, 20), rng.uniform(0, 5)
        for k in range(n):
            t = t0 + 0.5 * k + rng.uniform(-0.05, 0.05)
            good.append({"track_id": tid, "t": repr(round(t, 3)), "x": repr(round(speed * 0.5 * k, 3)),
                         "y": repr(round(ampl * math.sin(0.3 * k), 3)),
                         "note": draw(st.text(ID_CHARS, max_size=4)),
                         "sigma": draw(st.sampled_from(["", "3.0", "0.5"]))})
    good = [good[i] for i in rng.permutation(len(good))]
    body: list[tuple[str, str | None]] = [(_csv_line([r[c] for c in cols]), None) for r in good]
    for _ in range(draw(st.integers(0, 6))):
        base = dict(draw(st.sampled_from(good)))
        kind = draw(st.sampled_from(["nan", "nonnum", "absurd", "fields", "empty_id", "sigma", "dup"]))
        pos = draw(st.integers(0, len(body)))
        if kind == "nan":
            name = draw(st.sampled_from(["t", "x", "y"]))
            base[name] = draw(st.sampled_from(NOT_FINITE))
            frag = f"{name}={base[name]!r}: not finite"
        elif kind == "nonnum":
            name = draw(st.sampled_from(["t", "x", "y"]))
            base[name] = draw(NOT_A_NUMBER)
            frag = f"{name}=" if base[name].strip() else f"{name}='': not a number"
        elif kind == "absurd":
            name, value = draw(st.sampled_from([("t", "2e11"), ("t", "-1e300"), ("x", "1e300"),
                                                ("y", "-2e7"), ("x", "10000000.5")]))
            base[name] = value
            frag = f"{name}={value!r}: outside"
        elif kind == "fields":
            cells = [base[c] for c in cols]
            cells = cells[:-1] if draw(st.booleans()) else cells + ["extra"]
            body.insert(pos, (_csv_line(cells), f"{len(cells)} fields, the header has {len(cols)}"))
            continue
        elif kind == "empty_id":
            base["track_id"] = draw(st.sampled_from(["", " ", "\t"]))
            frag = "track_id: empty"
        elif kind == "sigma":
            if "sigma" not in cols:
                continue
            base["sigma"] = draw(st.sampled_from(["0", "-1", "-0.0"]))
            frag = "a standard deviation must be > 0"
        else:  # a duplicate time, after the row it repeats (so that the repeated row is the one kept)
            line = _csv_line([base[c] for c in cols])
            pos = draw(st.integers([b[0] for b in body].index(line) + 1, len(body)))
            base["t"] = repr(round(float(base["t"]) + draw(st.floats(0.0, 0.2)), 4))
            frag = "s after the row at line"
        body.insert(pos, (_csv_line([base[c] for c in cols]), frag))
    if draw(st.booleans()):
        for _ in range(draw(st.integers(1, 3))):
            body.insert(draw(st.integers(0, len(body))), (draw(st.sampled_from(["", " "])), None))
    end = draw(st.sampled_from(["\n", "\r\n"]))
    header = _csv_line(cols)
    if draw(st.booleans()):
        header = "\ufeff" + header
    lines = [header + end] + [text + end for text, _ in body]
    expected = {i + 2: frag for i, (_, frag) in enumerate(body) if frag is not None}
    good_only = [_csv_line(cols) + "\n"]
    good_only += [text + "\n" for text, frag in body if frag is None and text.strip()]
    return lines, expected, good_only


def _classified(lines):
    table, refused, seen = classify.read_tracks(lines)
    track_ids, modes, alerts, close, _ = classify.classify_table(table, PROFILE, LIBRARY)
    dropped = {r.line for r in close}  # a repeated time: the row refused, the one it repeats kept
    by_row = {(table.track_id[i], table.t_text[i]): int(modes[i]) for i in range(modes.size)
              if int(table.line[i]) not in dropped}
    return by_row, [a.as_record() for a in alerts], refused + close, seen


@settings(max_examples=50, **FUZZ)
@given(hostile_file())
def test_bad_rows_refused_with_line_and_reason_and_good_rows_classified_as_alone(case):
    lines, expected, good_only = case
    modes, alerts, refused, seen = _classified(lines)
    got = {r.line: r.reason for r in refused}
    assert sorted(got) == sorted(expected), (got, expected)
    for line, frag in expected.items():
        assert frag in got[line], (line, got[line], frag)
    assert all(r.kind for r in refused)
    n_good = len(good_only) - 1
    assert seen == n_good + len(expected)
    modes_alone, alerts_alone, refused_alone, _ = _classified(good_only)
    assert refused_alone == []
    assert modes == modes_alone
    assert alerts == alerts_alone


CELL = st.one_of(st.text(max_size=8), st.sampled_from(NOT_FINITE + ["1e300", "-0", "1e-320", "٣", "１"]),
                 st.floats(allow_nan=True, allow_infinity=True).map(repr))


@settings(max_examples=60, **FUZZ)
@given(st.lists(st.lists(CELL, max_size=6), max_size=30), st.sampled_from(["\n", "\r\n", "\r"]))
def test_random_rows_never_raise_and_every_row_is_kept_or_refused(rows, end):
    lines = ["track_id,t,x,y" + end] + [_csv_line(r) + end for r in rows]
    table, refused, seen = classify.read_tracks(lines)
    assert seen == len(table.track_id) + len(refused)
    assert all(r.line >= 2 and r.reason for r in refused)
    assert np.isfinite(table.t).all() and np.isfinite(table.xy).all()
    _, modes, alerts, close, _ = classify.classify_table(table, PROFILE, LIBRARY)
    assert modes.shape == (len(table.track_id),) and ((modes >= -1) & (modes <= 8)).all()
    assert all(r.reason for r in close)


@settings(max_examples=40, **FUZZ)
@given(st.lists(st.tuples(st.sampled_from(["a", "b", "c"]), st.floats(-1e11, 1e11), st.floats(-1e7, 1e7),
                          st.floats(-1e7, 1e7)), min_size=1, max_size=40))
def test_wild_but_valid_values_run_the_chain_without_raising(rows):
    """Times and positions anywhere inside the accepted limits (jumps of 10,000 km, years apart)."""
    lines = ["track_id,t,x,y"] + [f"{tid},{t!r},{x!r},{y!r}" for tid, t, x, y in rows]
    table, refused, seen = classify.read_tracks(lines)
    assert refused == [] and seen == len(rows)
    _, modes, alerts, close, _ = classify.classify_table(table, PROFILE, LIBRARY)
    assert ((modes >= -1) & (modes <= 8)).all()
    for a in alerts:
        json.dumps(a.as_record(), allow_nan=False, default=float)


@settings(max_examples=150, **FUZZ)
@given(st.binary(max_size=300))
def test_random_bytes_are_refused_or_read_never_raised(data):
    """Any bytes, read as the CLI reads a file (UTF-8, surrogateescape): InputError or a table."""
    text = data.decode("utf-8", errors="surrogateescape")
    for lines in (io.StringIO(text, newline=""), io.StringIO("track_id,t,x,y\n" + text, newline="")):
        try:
            table, refused, seen = classify.read_tracks(lines)
        except classify.InputError as exc:
            assert str(exc).startswith("<input>") and "\n" not in str(exc)
            continue
        assert seen == len(table.track_id) + len(refused)
        for tid in table.track_id:
            tid.encode("utf-8")  # every kept id can be written out


@pytest.mark.parametrize(("lines", "fragment"), [
    ([], "empty file"),
    (["", "  ", ","], "empty file"),
    (["\ufeff"], "empty file"),
    (["t,x,y", "0,1,2"], "lacks track_id"),
    (["TRACK_ID,T,X,Y"], "lacks track_id, t, x, y"),
    (["track_id;t;x;y", "a;0;1;2"], "lacks"),
    (["track_id,t,x,y,x"], "repeats x"),
    (["\ufeff\ufefftrack_id,t,x,y"], "lacks track_id"),
    (["track_id,t,x,\"y" + "1" * 200_000 + '"'], "header: not a CSV row"),
])
def test_bad_headers_are_one_input_error_naming_the_problem(lines, fragment):
    with pytest.raises(classify.InputError) as err:
        classify.read_tracks(lines, "in.csv")
    assert fragment in str(err.value) and str(err.value).startswith("in.csv")


def test_csv_reader_refusals_are_rows_refused_not_crashes():
    good = [f"a,{0.5 * k},{3.0 * k},0" for k in range(10)]
    lines = ["\ufefftrack_id,t,x,y", *good[:5], "a,9," + "1" * 200_000 + ",0", *good[5:],
             "b,1,\"2,3", "b,1.5,2,3"]  # an unterminated quote swallows the rest of the file
    table, refused, seen = classify.read_tracks(lines)
    assert table.track_id == ["a"] * 10
    assert [(r.line, r.kind) for r in refused] == [(7, "csv"), (14, "field count")]
    assert "field larger than field limit" in refused[0].reason
    assert seen == 12


def test_a_non_utf8_track_id_is_refused_and_a_huge_cell_cut_in_the_message():
    lines = ["track_id,t,x,y", "a\udcff,0,1,2", "a,0," + "9" * 5000 + ",2", "a,0.5,1,2"]
    table, refused, _ = classify.read_tracks(lines)
    assert table.track_id == ["a"]
    assert refused[0].line == 2 and "not UTF-8 text" in refused[0].reason
    assert refused[1].line == 3 and "not finite" in refused[1].reason
    assert "(5000 characters)" in refused[1].reason
    assert len(refused[1].reason) < 120


# ---------------------------------------------------------------------------------- the console script


def _exe() -> str:
    exe = shutil.which("groundwatch-groundlink", path=str(Path(sys.executable).parent))
    assert exe, "groundwatch-groundlink is not installed in the venv: pip install -e . --no-deps"
    return exe


def _cli(tmp_path: Path, src: Path, *extra: str) -> tuple[subprocess.CompletedProcess, Path, Path]:
    out, alerts = tmp_path / f"{src.stem}.modes.csv", tmp_path / f"{src.stem}.alerts.jsonl"
    cmd = [_exe(), "classify", "--input", str(src), "--output", str(out), "--alerts", str(alerts),
           "--profile", "paper", "--behaviours", "paper", "--quiet", *extra]
    return subprocess.run(cmd, capture_output=True, timeout=120), out, alerts


def test_cli_refuses_bad_rows_of_a_bom_crlf_non_utf8_file_and_classifies_the_rest(tmp_path):
    good = [f"w{k % 2},{0.5 * (k // 2)},{3.0 * (k // 2)},{math.sin(k / 7):.3f}".encode() for k in range(60)]
    bad = [b"w0,\xff\xfe,1,2", b"\xc3(,1.0,2,3", b"w1,40,nan,0", b"w0,41", b"w0,1e999,0,0"]
    body = good[:10] + bad[:2] + good[10:30] + bad[2:] + good[30:]
    src = tmp_path / "hostile.csv"
    src.write_bytes(b"\xef\xbb\xbftrack_id,t,x,y\r\n" + b"\r\n".join(body) + b"\r\n")
    alone = tmp_path / "alone.csv"
    alone.write_bytes(b"track_id,t,x,y\n" + b"\n".join(good) + b"\n")
    proc, out, alerts = _cli(tmp_path, src)
    assert proc.returncode == 0, proc.stderr
    err = proc.stderr.decode("utf-8")
    assert "Traceback" not in err
    refused = {int(line.split(":")[1]): line for line in err.splitlines() if ": refused: " in line}
    assert sorted(refused) == [12, 13, 34, 35, 36]
    assert "t='\\udcff\\udcfe': not a number" in refused[12] and "not UTF-8 text" in refused[13]
    assert "x='nan': not finite" in refused[34] and "2 fields" in refused[35] and "t='1e999'" in refused[36]
    assert "refused 5 of 65 rows" in err
    proc2, out2, alerts2 = _cli(tmp_path, alone)
    assert proc2.returncode == 0 and proc2.stderr == b""
    assert out.read_bytes() == out2.read_bytes() and alerts.read_bytes() == alerts2.read_bytes()
    assert len(out.read_bytes().splitlines()) > 50


def test_a_file_without_line_ends_is_refused_without_reading_it_whole():
    text = io.StringIO("track_id,t,x,y\na,0,1,2\n" + "7" * (classify.MAX_LINE_CHARS + 10), newline="")
    with pytest.raises(classify.InputError, match="in.csv:3: a line longer than"):
        classify.read_tracks(text, "in.csv")


@pytest.mark.parametrize(("content", "extra", "fragment"), [
    (b"", (), "empty file"),
    (b"\x00\xff\x13garbage\x89PNG\r\n\x1a\n", (), "lacks track_id"),
    (b"track_id,t,x,y\na,0,0,0\n", ("--period", "0.01"), "bridges more than 200 periods"),
    (b"track_id,t,x,y\na,0,0,0\n", ("--period", "nan"), "--period=nan"),
    (b"track_id,t,x,y\na,0,0,0\n", ("--profile", "BAD_TOML"), "bad.toml:1: not UTF-8 text (byte 0xff)"),
    (b"track_id,t,x,y\na,0,0,0\n", ("--behaviours", "/dev/zero"), "/dev/zero: larger than 1048576 bytes"),
])
def test_cli_stops_on_a_bad_file_or_option_with_exit_2_and_one_line(tmp_path, content, extra, fragment):
    src = tmp_path / "in.csv"
    src.write_bytes(content)
    extra = tuple(str(tmp_path / "bad.toml") if a == "BAD_TOML" else a for a in extra)
    (tmp_path / "bad.toml").write_bytes(b'name = "\xff"\n')
    proc, out, _ = _cli(tmp_path, src, *extra)
    err = proc.stderr.decode("utf-8")
    assert proc.returncode == 2 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and fragment in err
    assert not out.exists()


def test_cli_refuses_a_device_as_input_without_reading_it_for_ever(tmp_path):
    proc, out, _ = _cli(tmp_path, Path("/dev/zero"))
    err = proc.stderr.decode("utf-8")
    assert proc.returncode == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "/dev/zero:1: a line longer than" in err and not out.exists()
