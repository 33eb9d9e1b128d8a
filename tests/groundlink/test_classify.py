"""groundlink.classify: the offline classifier, golden-file style (tests/data/classify_small.*).

The fixture and its expected outputs come from ``python -m tests.data.make_classify_small`` (two tracks,
jitter, gaps, rows out of order, six bad rows); the expected files are regenerated only on purpose.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from groundlink import classify
from tests.data.make_classify_small import ALERTS, BAD, CSV, MODES, SIGMA_M

PAPER = ["--profile", "paper", "--behaviours", "paper", "--sigma-m", str(SIGMA_M)]
# line number -> reason fragment, as the fixture's bad rows land in the file
REFUSED = {17: BAD[0][1], 54: BAD[1][1], 87: "0.100 s after the row at line 85 of track 'car'",
           91: BAD[2][1], 128: BAD[3][1], 165: BAD[4][1]}


def _run(tmp_path: Path, *extra: str, input_path: Path = CSV) -> tuple[int, Path, Path]:
    out, alerts = tmp_path / "modes.csv", tmp_path / "alerts.jsonl"
    rc = classify.main(["--input", str(input_path), "--output", str(out), "--alerts", str(alerts), "--quiet",
                        *extra])
    return rc, out, alerts


def test_golden_outputs_and_refused_rows(tmp_path, capsys):
    rc, out, alerts = _run(tmp_path, *PAPER)
    assert rc == 0
    assert out.read_text() == MODES.read_text()
    assert alerts.read_text() == ALERTS.read_text()
    err = capsys.readouterr().err.splitlines()
    refused = {int(line.split(":")[1]): line for line in err if ": refused: " in line}
    assert sorted(refused) == sorted(REFUSED)
    for ln, fragment in REFUSED.items():
        assert fragment in refused[ln]
    assert any("refused 6 of 304 rows" in line and "the rest kept" in line for line in err)


def test_outputs_hold_every_kept_row_sorted_and_alerts_by_the_contract(tmp_path):
    rc, out, alerts = _run(tmp_path, *PAPER)
    assert rc == 0
    rows = [line.split(",") for line in out.read_text().splitlines()]
    assert rows[0] == ["track_id", "t", "mode"]
    body = rows[1:]
    assert {r[0] for r in body} == {"weaver", "car"} and body[0][0] == "weaver"  # first-appearance order
    assert all(r[2] in set("012345678") for r in body)
    for tid in ("weaver", "car"):
        t = np.array([float(r[1]) for r in body if r[0] == tid])
        assert (np.diff(t) > 0).all()  # each track by time, whatever the input order
    car_t = {r[1] for r in body if r[0] == "car"}
    assert "20.089" not in car_t  # the refused duplicate
    # kept rows: 304 - 6 refused; the paper profile gives no mode to the first N - 1 = 3 rows of each
    # segment: weaver 1 segment, car 2 (its 6.5 s gap splits it; the 1.5 s one is bridged)
    assert len(body) == 304 - 6 - 3 * 3
    recs = [json.loads(line) for line in alerts.read_text().splitlines()]
    assert all({"track_id", "t", "behaviour", "level", "x", "y", "evidence"} <= r.keys() for r in recs)
    assert all(r["level"] in ("suspicious", "worrying") for r in recs)
    assert [r["t"] for r in recs] == sorted(r["t"] for r in recs)
    weave = [r for r in recs if r["level"] == "worrying"]
    assert [(r["track_id"], r["behaviour"]) for r in weave] == [("weaver", "weaving")]
    assert 31.5 < weave[0]["t"] < 46.5


def test_default_profile_and_parallel_jobs_give_the_same_outputs(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    rc1, out1, al1 = _run(a)
    rc2, out2, al2 = _run(b, "--jobs", "2")
    assert rc1 == rc2 == 0
    assert out1.read_text() == out2.read_text() and al1.read_text() == al2.read_text()
    body = out1.read_text().splitlines()[1:]
    assert len(body) == 304 - 6  # the default profile gives every row a mode
    assert all(line.rsplit(",", 1)[1] in set("012345678") for line in body)


def test_covariance_columns_and_empty_cells(tmp_path):
    lines = ["track_id,t,x,y,sxx,sxy,syy"]
    lines += [f"a,{0.5 * k:.1f},{6.0 * k * 0.5:.2f},0.0,0.25,0.0,0.25" for k in range(30)]
    lines += [f"b,{0.5 * k:.1f},0.0,{5.0 * k * 0.5:.2f},,," for k in range(30)]
    lines += ["b,15.0,1.0,1.0,1.0,2.0,1.0", "b,15.5,1.0,1.0,1.0,,"]
    table, refused, seen = classify.read_tracks(lines)
    assert seen == 62 and [r.line for r in refused] == [62, 63]
    assert "not positive definite" in refused[0].reason and "give both or neither" in refused[1].reason
    R = classify._covariances(table, 4.0)
    np.testing.assert_array_equal(R[0], np.eye(2) * 0.25)
    np.testing.assert_array_equal(R[30], np.eye(2) * 16.0)  # empty cells: the default sigma


@pytest.mark.parametrize(("header", "message"), [
    ("track,t,x,y", "lacks track_id"),
    ("track_id,t,x,y,sxx", "without syy"),
    ("track_id,t,x,y,sigma_x", "sigma_x and sigma_y"),
    ("track_id,t,t,x,y", "repeats t"),
])
def test_bad_headers_stop_the_run_with_exit_2(tmp_path, capsys, header, message):
    p = tmp_path / "in.csv"
    p.write_text(header + "\na,0,1,2\n")
    rc, out, _ = _run(tmp_path, input_path=p)
    assert rc == 2 and message in capsys.readouterr().err and not out.exists()


def test_missing_input_and_bad_options_exit_2(tmp_path, capsys):
    rc, _, _ = _run(tmp_path, input_path=tmp_path / "none.csv")
    assert rc == 2 and "cannot read" in capsys.readouterr().err
    rc, _, _ = _run(tmp_path, "--max-gap", "0.1")
    assert rc == 2 and "--max-gap=0.1" in capsys.readouterr().err
    rc, _, _ = _run(tmp_path, "--profile", str(tmp_path / "nope.toml"))
    assert rc == 2 and "nope.toml" in capsys.readouterr().err


def test_console_script_subcommand(tmp_path):
    exe = shutil.which("groundwatch-groundlink", path=str(Path(sys.executable).parent))
    assert exe, "groundwatch-groundlink is not installed in the venv: pip install -e . --no-deps"
    out, alerts = tmp_path / "m.csv", tmp_path / "a.jsonl"
    cmd = [exe, "classify", "--input", str(CSV), "--output", str(out), "--alerts", str(alerts), *PAPER]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert out.read_text() == MODES.read_text() and alerts.read_text() == ALERTS.read_text()
    assert "refused 6 of 304 rows" in proc.stderr and "track-hours/s" in proc.stderr  # summary, progress
    helptext = subprocess.run([exe, "classify", "--help"], capture_output=True, text=True, timeout=60).stdout
    assert "track-hours/s" in helptext  # the measured throughput in the epilog


@pytest.mark.parametrize("row, field", [("a,1e300,0,0", "t"), ("a,1,1e300,0", "x"), ("a,1,0,-2e7", "y"),
                                        ("a,-2e11,0,0", "t")])
def test_absurd_values_are_refused_with_the_field_and_the_rest_kept(tmp_path, capsys, row, field):
    good = [f"a,{0.5 * k:.1f},{12.0 * 0.5 * k:.3f},0.000" for k in range(40)]
    src = tmp_path / "in.csv"
    src.write_text("\n".join(["track_id,t,x,y", *good[:20], row, *good[20:]]) + "\n")
    rc, out, _ = _run(tmp_path, input_path=src)
    assert rc == 0
    err = capsys.readouterr().err
    assert ":22: refused: " in err and f"{field}=" in err and "outside" in err
    assert len(out.read_text().splitlines()) > 1  # the good rows still classified
