"""groundlink.report and the CLI's report subcommand: PNGs from a small record built here."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from groundlink.alerting import Alerter
from groundlink.alerts import RaisedBehaviour, RepeatFilter
from groundlink.cli import main as cli_main
from groundlink.record import Record
from groundlink.report import MODE_COLOURS, make_report
from payload.tracking.ids import make_track_id

WEAVER = int(make_track_id(1, 1, 7))
ORDINARY = int(make_track_id(2, 1, 3))


class Quiet:
    name = "test"

    def send_alert(self, alert):
        return None


def build_record(path, seed=5):
    rng = np.random.default_rng(seed)
    with Record(path, decimate_s=0.5) as rec:
        t = np.arange(0.0, 60.0, 0.5)
        for tid, y0, weave in ((WEAVER, 0.0, 6.0), (ORDINARY, 40.0, 0.0)):
            xy = np.column_stack([12.0 * t, y0 + weave * np.sin(t / 2.0)]) + rng.normal(0, 0.5, (t.size, 2))
            vel = np.gradient(xy, t, axis=0)
            rec.add_track_samples(tid, t, xy, vel)
            modes = np.where(weave > 0, np.where(np.sin(t / 2.0) > 0, 2, 7), 4)
            rec.add_modes(tid, t, modes.astype(int))
        alerter = Alerter(rec, [Quiet()], RepeatFilter(20.0))
        for k, ts in enumerate((20.0, 25.0, 40.0)):
            level = "suspicious" if k == 0 else "worrying"
            evidence = {"count_27": 3 + k, "distance": 2.0 - 0.5 * k, "ok": True}
            alerter.on_raised(RaisedBehaviour(WEAVER, ts, "weaving", level, 12.0 * ts, 6.0 * np.sin(ts / 2),
                                              51.35, -1.99, evidence))
    return path


def test_report_writes_the_map_and_one_figure_per_alerted_track(tmp_path):
    db = build_record(tmp_path / "rec.db")
    files = make_report(db, tmp_path / "out")
    names = sorted(f.name for f in files)
    assert names == ["map.png", "track_1.1.7.png"]  # the ordinary track raised nothing
    for f in files:
        img = imread(f)
        assert img.shape[0] > 400 and img.shape[1] > 600
        rgb = img[..., :3]
        assert rgb.std() > 0.05  # not blank
    map_rgb = (imread(tmp_path / "out" / "map.png")[..., :3] * 255).round().astype(int)
    present = {tuple(int(MODE_COLOURS[m][i : i + 2], 16) for i in (1, 3, 5)) for m in (2, 4, 7)}
    pixels = {tuple(p) for p in map_rgb.reshape(-1, 3)}
    assert present <= pixels  # the modes the tracks were in are drawn in their colours


def test_cli_report_prints_the_files_and_refuses_a_missing_record(tmp_path, capsys):
    db = build_record(tmp_path / "rec.db")
    assert cli_main(["report", str(db), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out.split()
    assert [p.rsplit("/", 1)[-1] for p in out] == ["map.png", "track_1.1.7.png"]
    assert cli_main(["report", str(tmp_path / "none.db"), "--out", str(tmp_path / "o")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_empty_record_still_gives_a_map(tmp_path):
    Record(tmp_path / "empty.db").close()
    files = make_report(tmp_path / "empty.db", tmp_path / "out")
    assert [f.name for f in files] == ["map.png"] and files[0].stat().st_size > 1000


def test_cli_run_and_classify_say_when_their_module_is_missing(capsys, monkeypatch):
    import importlib

    real = importlib.import_module

    def fake(name, *a):
        if name in ("groundlink.app", "groundlink.classify"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return real(name, *a)

    monkeypatch.setattr(importlib, "import_module", fake)
    assert cli_main(["run", "--config", "x.toml"]) == 2
    assert "groundlink.app is not installed" in capsys.readouterr().err
    assert cli_main(["classify", "--input", "t.csv"]) == 2
    assert "groundlink.classify is not installed" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli_main(["nonsense"])
    assert e.value.code == 2
