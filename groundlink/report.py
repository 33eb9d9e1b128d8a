"""``groundwatch-groundlink report DB --out DIR``: the PNGs a commander looks at, drawn from the record.

Adapter layer (reads a groundlink.record file read-only, writes PNGs with matplotlib's Agg backend):

- ``map.png``: every track's decimated history in the ENU plane (metres, East/North), each sample
  coloured by the mode in force (ERRATA point 1 numbering; grey: not classified), alerts starred at
  their positions (red worrying, orange suspicious) and labelled with the track and behaviour; under
  them the road network's lanes when a map is given (``--map NET.net.xml [--map-offset X,Y]``, or the
  ``[map]`` of ``--config groundlink.toml``).
- ``track_<label>.png`` for each alerted track: its mode timeline (the mode 0-8 against message time),
  its speed, and the match counts behind each behaviour raised on it (the numeric entries of the
  behaviours' evidence against time; filled when it was alerted, hollow when it repeated an alert),
  with the alerts marked as vertical lines.

Time axes: the message clock as clock time (UTC, ``HH:MM:SS``) when it is Unix time (a live run's
MAVLink-mapped clock, the emulator's wall-anchored one), else seconds from the record's start (a
replay or a simulation from 0) -- never an offset from the epoch.

Returns / prints the files written. A record without tracks still gives a map (saying so).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from groundlink.alerts import track_label
from groundlink.maths.modes import MODE_NAMES
from groundlink.record import Record, RecordError

__all__ = ["MODE_COLOURS", "build_parser", "main", "make_report"]

MODE_LABELS = tuple(MODE_NAMES[m] for m in range(9))  # ERRATA point 1
MODE_COLOURS = ("#000000", "#1f77b4", "#17becf", "#2ca02c", "#98df8a", "#bcbd22", "#9467bd",
                "#ff7f0e", "#d62728")
UNKNOWN_COLOUR = "#c7c7c7"
LEVEL_COLOURS = {"worrying": "#d62728", "suspicious": "#ff7f0e"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _numeric_evidence(evidence: dict, prefix: str = "") -> dict[str, float]:
    """Flatten numeric entries of an evidence dict (nested dicts joined with '.'); bools are skipped."""
    out: dict[str, float] = {}
    for k, v in evidence.items():
        name = f"{prefix}{k}"
        if isinstance(v, bool):
            continue
        if isinstance(v, int | float) and np.isfinite(v):
            out[name] = float(v)
        elif isinstance(v, dict):
            out.update(_numeric_evidence(v, name + "."))
    return out


UNIX_TIME_S = 1e9  # message times beyond this are Unix time (2001 on): shown as UTC clock time


class TimeAxis:
    """The message clock on a plot's x axis (module doc): ``x(t_s)`` and ``apply(ax)``."""

    def __init__(self, t0_s: float):
        self.t0_s = float(t0_s)
        self.clock = self.t0_s > UNIX_TIME_S

    def x(self, t_s):
        t = np.asarray(t_s, dtype=float)
        if self.clock:  # matplotlib date numbers: days since 1970-01-01
            return t / 86400.0
        return t - self.t0_s

    @property
    def label(self) -> str:
        if self.clock:
            import datetime as dt

            day = dt.datetime.fromtimestamp(self.t0_s, dt.UTC).strftime("%Y-%m-%d")
            return f"time (UTC, {day})"
        return "time from the record's start (s)"

    def apply(self, ax) -> None:
        if self.clock:
            import datetime as dt

            import matplotlib.dates as mdates

            ax.xaxis.set_major_formatter(mdates.DateFormatter("%H:%M:%S", tz=dt.UTC))
        ax.set_xlabel(self.label)


def record_time_axis(rec: Record) -> TimeAxis:
    """The record's axis: from its first track sample (or alert)."""
    firsts = [t.first_t_s for t in rec.tracks()] + [a.alert.t_s for a in rec.alerts()]
    return TimeAxis(min(firsts) if firsts else 0.0)


def draw_roads(ax, lines_enu) -> None:
    """The road network's lanes (each (k, 2) ENU), light and under everything."""
    for ln in lines_enu:
        ax.plot(ln[:, 0], ln[:, 1], color="#a8a8a8", lw=1.0, zorder=0)


def draw_map(rec: Record, path: Path, roads_enu=None) -> Path:
    plt = _pyplot()
    from matplotlib.lines import Line2D

    fig, ax = plt.subplots(figsize=(10, 8), dpi=110)
    if roads_enu:
        draw_roads(ax, roads_enu)
    tracks = rec.tracks()
    for tr in tracks:
        h = rec.track_history(tr.track_id)
        if h.t_s.size == 0:
            continue
        ax.plot(h.x_m, h.y_m, color="#e0e0e0", lw=0.8, zorder=1)
        colours = [MODE_COLOURS[m] if 0 <= m <= 8 else UNKNOWN_COLOUR for m in h.mode]
        ax.scatter(h.x_m, h.y_m, c=colours, s=9, zorder=2, linewidths=0)
    alerts = rec.alerts()
    for row in alerts:
        if row.x_m is None:
            continue
        a = row.alert
        ax.scatter([row.x_m], [row.y_m], marker="*", s=260, c=LEVEL_COLOURS[a.level], edgecolors="k",
                   zorder=4)
        ax.annotate(f"trk {track_label(a.track_id)} {a.behaviour}", (row.x_m, row.y_m),
                    textcoords="offset points", xytext=(8, 8), fontsize=8, zorder=5)
    handles = [Line2D([], [], marker="o", ls="", color=c, label=f"{i} {n}")
               for i, (c, n) in enumerate(zip(MODE_COLOURS, MODE_LABELS, strict=True))]
    handles.append(Line2D([], [], marker="o", ls="", color=UNKNOWN_COLOUR, label="not classified"))
    for level, c in LEVEL_COLOURS.items():
        handles.append(Line2D([], [], marker="*", ls="", ms=12, color=c, markeredgecolor="k",
                              label=f"alert: {level}"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, title="mode")
    ax.set_title(f"Tracks by mode: {len(tracks)} tracks, {len(alerts)} alerts" if tracks
                 else "No tracks in this record")
    ax.set_xlabel("East (m)")
    ax.set_ylabel("North (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def draw_track(rec: Record, track_id: int, path: Path, axis: TimeAxis | None = None) -> Path:
    plt = _pyplot()
    tx = axis if axis is not None else record_time_axis(rec)
    h = rec.track_history(track_id)
    mt, mm = rec.mode_timeline(track_id)
    behaviours = rec.behaviours(track_id)
    alerts = rec.alerts(track_id)
    fig, (ax_m, ax_v, ax_c) = plt.subplots(3, 1, figsize=(11, 9), dpi=110, sharex=True,
                                           gridspec_kw={"height_ratios": [3, 1.4, 2]})
    label = track_label(track_id)
    if mt.size:
        t_end = max(float(mt[-1]), float(h.t_s[-1]) if h.t_s.size else float(mt[-1]))
        ax_m.step(tx.x(np.append(mt, t_end)), np.append(mm, mm[-1]), where="post", color="#555555", lw=1)
        ax_m.scatter(tx.x(mt), mm, c=[MODE_COLOURS[m] for m in mm], s=14, zorder=3)
    else:
        ax_m.text(0.5, 0.5, "no modes recorded", transform=ax_m.transAxes, ha="center")
    ax_m.set_yticks(range(9), [f"{i} {n}" for i, n in enumerate(MODE_LABELS)], fontsize=8)
    ax_m.set_ylim(-0.5, 8.5)
    ax_m.set_title(f"Track {label}: mode timeline, speed and match counts ({len(alerts)} alerts)")
    if h.t_s.size:
        ax_v.plot(tx.x(h.t_s), h.speed_mps, color="#1f77b4", lw=1)
    ax_v.set_ylabel("speed (m/s)")
    series: dict[str, tuple[list[float], list[float], list[bool]]] = {}
    for b in behaviours:
        for k, v in _numeric_evidence(b.evidence).items():
            ts, vs, alerted = series.setdefault(f"{b.behaviour}: {k}", ([], [], []))
            ts.append(b.t_s)
            vs.append(v)
            alerted.append(b.alerted)
    for name, (ts, vs, alerted) in sorted(series.items()):
        (line,) = ax_c.plot(tx.x(ts), vs, lw=1, label=name)
        a = np.array(alerted)
        ax_c.scatter(tx.x(np.array(ts)[a]), np.array(vs)[a], s=22, color=line.get_color(), zorder=3)
        ax_c.scatter(tx.x(np.array(ts)[~a]), np.array(vs)[~a], s=22, facecolors="none",
                     edgecolors=line.get_color(), zorder=3)
    if series:
        ax_c.legend(fontsize=7, loc="upper left", title="filled: alerted, hollow: repeat", title_fontsize=7)
    else:
        ax_c.text(0.5, 0.5, "no numeric evidence recorded", transform=ax_c.transAxes, ha="center")
    ax_c.set_ylabel("match counts / evidence")
    tx.apply(ax_c)
    for row in alerts:
        xa = float(tx.x(row.alert.t_s))
        for ax in (ax_m, ax_v, ax_c):
            ax.axvline(xa, color=LEVEL_COLOURS[row.alert.level], ls="--", lw=1)
        ax_m.annotate(f" {row.alert.level} {row.alert.behaviour}", (xa, 8.4), fontsize=7,
                      color=LEVEL_COLOURS[row.alert.level], rotation=90, ha="right", va="top")
    for ax in (ax_m, ax_v, ax_c):
        ax.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def make_report(db_path: str | Path, out_dir: str | Path, *, map_file: str | None = None,
                map_offset: tuple[float, float] | None = None,
                origin: tuple[float, float, float] = (51.35, -2.0, 120.0)) -> list[Path]:
    """Write ``map.png`` (over the road network of ``map_file`` when given) and ``track_<label>.png``
    per alerted track into ``out_dir``; return them."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    roads = None
    if map_file:
        from groundlink.web.roads import lane_lines_enu

        roads = lane_lines_enu(map_file, origin, map_offset)
    with Record(db_path, readonly=True) as rec:
        files = [draw_map(rec, out / "map.png", roads)]
        axis = record_time_axis(rec)
        for tid in rec.alerted_track_ids():
            files.append(draw_track(rec, tid, out / f"track_{track_label(tid)}.png", axis))
    return files


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="groundwatch-groundlink report",
                                          description=__doc__.split("\n")[0])
    p.add_argument("db", metavar="DB", help="the ground link's record (SQLite)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the PNGs (created if missing)")
    p.add_argument("--map", metavar="NET.net.xml", help="the road network to draw under the tracks")
    p.add_argument("--map-offset", metavar="X,Y", help="its placement, ENU = network + offset (as [map])")
    p.add_argument("--config", metavar="FILE", help="a groundlink.toml: its [map] and [origin]")
    return p


def main(argv: list[str] | None = None, parsed: argparse.Namespace | None = None) -> int:
    args = parsed if parsed is not None else build_parser().parse_args(argv)
    try:
        map_file, offset, origin = args.map, None, (51.35, -2.0, 120.0)
        if args.map_offset:
            parts = args.map_offset.split(",")
            if len(parts) != 2:
                raise ValueError(f"--map-offset={args.map_offset!r}: need X,Y")
            offset = (float(parts[0]), float(parts[1]))
        if args.config:
            from groundlink.config import load_config

            cfg = load_config(args.config)
            origin = (cfg.origin.lat_deg, cfg.origin.lon_deg, cfg.origin.alt_m)
            if not map_file and cfg.map.file:
                map_file, offset = cfg.map.file, cfg.map.offset_enu_m
        files = make_report(args.db, args.out, map_file=map_file, map_offset=offset, origin=origin)
    except (FileNotFoundError, RecordError, ValueError) as exc:
        print(f"report: {exc}", file=sys.stderr)
        return 2
    for f in files:
        print(f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
