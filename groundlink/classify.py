"""The offline classifier: a CSV of track position estimates -> driving modes and alerts (DESIGN.md contract).

    groundwatch-groundlink classify --input TRACKS.csv --output MODES.csv --alerts ALERTS.jsonl
                                    [--profile default|paper|PATH] [--behaviours default|paper|PATH]

Input. A CSV whose header holds at least ``track_id,t,x,y`` (t seconds, x East / y North ENU metres),
several tracks in one file, rows in any order (each track is sorted by t), 2 Hz nominal. Optional
measurement-covariance columns (groundlink.chain.position_covariances): ``sxx,sxy,syy`` (m^2; sxy may be
left out), else ``sigma_x,sigma_y`` (m), else ``sigma`` (m); an empty cell falls back to
``--position-sigma`` (default 4 m, the CI-fused error of Table 1). Other columns are ignored.

Bad rows are refused with the line number and the reason, on stderr (the first 50, then a count by
reason), and the rest are kept: a wrong number of fields, an empty track_id or one that is not UTF-8
text, a t, x, y or covariance value that is not a finite number, a std <= 0 or a covariance that is not
positive definite, a row less than half a period after the previous row of its track (a duplicate), a
row the CSV reader refuses (a field over its size limit). A UTF-8 byte-order mark and CRLF line ends are
accepted. A header without the required columns, an unreadable file, a line over 1 MiB (a binary file,
a device) or a bad profile or library stops the run (exit 2).

Timing (groundlink.chain.grid_segments). Rows are put on the nominal grid (``--period``, 0.5 s); jitter
up to a quarter period is absorbed by the filter, a drifting clock re-anchors the grid; gaps up to
``--max-gap`` (3 s) are bridged by the filter's prediction (NaN-fill: grid steps without a row get an
estimate but no output row), longer gaps split a track into segments, each recognised on its own (its
windows do not reach across the gap, its behaviours are alerted anew).

The chain (groundlink.chain, the same as the live ground link's from the estimates on): Singer Kalman
filter + RTS smoothing of each segment (vectorised over segments), groundlink.recognition.recognise
(profile and behaviour library), alert extraction.

Output. MODES.csv: header ``track_id,t,mode``, one row per accepted input row that has a mode (0-8;
rows where the profile gives none, the paper profile's first N - 1 samples of a segment, are left out),
tracks in the order they first appear in the input, each by time, ``t`` exactly as written in the input.
ALERTS.jsonl: one JSON object a line per alert, in time order: ``track_id``, ``t`` (the row's time),
``behaviour``, ``level`` (``suspicious`` or ``worrying``), ``x``, ``y`` (smoothed position, m) and
``evidence`` (the rule's condition values). An alert is raised where a (track, behaviour) first
appears, again after it has been absent (``--min-absence``) or at a higher level.

Exit codes: 0 done (also when rows were refused), 2 bad usage or input.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundlink.behaviours import Library, load_library
from groundlink.chain import (
    DEFAULT_MAX_GAP_S,
    DEFAULT_POSITION_SIGMA_M,
    Alert,
    PositionTrack,
    SmoothedTrack,
    extract_alerts,
    grid_segments,
    position_covariances,
    recognise_track,
    smooth_position_tracks,
)
from groundlink.profile import Profile, load_profile
from groundlink.toml_lines import ConfigError
from payload.maths.singer import DEFAULT_ALPHA, DEFAULT_SIGMA_M, DEFAULT_T_S
from payload.wire.header import MAX_T_S

REQUIRED = ("track_id", "t", "x", "y")
COVARIANCE_SETS = (("sxx", "sxy", "syy"), ("sigma_x", "sigma_y"), ("sigma",))
MAX_REPORTED = 50  # refused rows printed one by one; beyond, a count by reason
MAX_BRIDGED_STEPS = 200  # --max-gap / --period: grid steps a gap may bridge (2 Hz: 100 s)
THROUGHPUT_NOTE = (
    "Throughput, measured on a shared 2-core machine (load ~4) with 200 ten-minute tracks at 2 Hz "
    "(33.4 track-hours, 240,200 rows): --profile paper --behaviours paper 4.0 track-hours/s (8.3 s); "
    "the default profile and library 1.5 track-hours/s (22 s), most of it in the behaviour rules' "
    "approximate matching; of that, reading 0.6 s and the Kalman filter + RTS 2.5-3 s (~12 track-hours/s). "
    "--jobs N spreads the recognition over N processes (no gain on a loaded machine)."
)


class InputError(ValueError):
    """A run-stopping input problem (header, file): exit 2."""


@dataclass(frozen=True)
class Refusal:
    """A refused row: its line number in the file, and why."""

    line: int
    reason: str
    kind: str


@dataclass
class Table:
    """The accepted rows: one entry per row, in input order. ``cov`` holds the covariance columns found
    (name -> (n,) float, NaN where the cell was empty)."""

    track_id: list[str]
    t_text: list[str]
    t: np.ndarray
    xy: np.ndarray
    line: np.ndarray
    cov: dict[str, np.ndarray]


# ------------------------------------------------------------------------------------------ reading


def covariance_columns(header: Sequence[str]) -> tuple[str, ...]:
    """The covariance columns of a header: the first of COVARIANCE_SETS present (sxy optional)."""
    names = set(header)
    if "sxx" in names or "syy" in names or "sxy" in names:
        missing = [c for c in ("sxx", "syy") if c not in names]
        if missing:
            raise InputError(f"header: covariance columns sxx, sxy, syy given without {', '.join(missing)}")
        return tuple(c for c in ("sxx", "sxy", "syy") if c in names)
    if "sigma_x" in names or "sigma_y" in names:
        if not {"sigma_x", "sigma_y"} <= names:
            raise InputError("header: sigma_x and sigma_y must both be given")
        return ("sigma_x", "sigma_y")
    return ("sigma",) if "sigma" in names else ()


# Plausible bounds: |t| within the wire's limit (sim clocks and Unix time), positions within 10,000 km
# of the ENU origin, covariance entries in m^2 below (10 km)^2. Beyond them the row is refused: the
# maths would overflow into meaningless modes.
_LIMITS = {"t": (-MAX_T_S, MAX_T_S), "x": (-1.0e7, 1.0e7), "y": (-1.0e7, 1.0e7)}
_COVARIANCE_LIMIT = 1.0e8


_SHOWN_CHARS = 40  # a refused cell is quoted up to this many characters


def _shown(text: str) -> str:
    """``repr`` of a cell for a message, cut to _SHOWN_CHARS (a 100 kB cell makes no readable line)."""
    if len(text) <= _SHOWN_CHARS:
        return repr(text)
    return f"{text[:_SHOWN_CHARS]!r}... ({len(text)} characters)"


def _number(text: str, name: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{name}={_shown(text)}: not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}={_shown(text)}: not finite")
    lo, hi = _LIMITS.get(name, (-_COVARIANCE_LIMIT, _COVARIANCE_LIMIT))
    if not lo <= v <= hi:
        raise ValueError(f"{name}={_shown(text)}: outside [{lo:g}, {hi:g}]")
    return v


def _not_text(s: str) -> bool:
    """True when ``s`` holds a lone surrogate: bytes that were not UTF-8 (read with surrogateescape),
    which no output can be written with."""
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        return True
    return False


def _rows(reader):
    """The reader's rows (lists of str); a row it refuses (csv.Error: a field over the size limit) comes
    as a Refusal instead, and reading goes on with the next line."""
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as exc:
            yield Refusal(reader.line_num, f"not a CSV row ({exc})", "csv")
            continue
        yield row


MAX_LINE_CHARS = 1 << 20  # a tracks CSV line is ~100 characters; a longer one is a file of another kind


def _bounded_lines(f, source: str):
    """The lines of an open text file, refusing (InputError) one longer than MAX_LINE_CHARS without
    reading it whole: a binary file or a device (/dev/zero) given as the input has no line ends."""
    n = 0
    while True:
        line = f.readline(MAX_LINE_CHARS)
        if not line:
            return
        n += 1
        if len(line) >= MAX_LINE_CHARS and not line.endswith(("\n", "\r")):
            raise InputError(f"{source}:{n}: a line longer than {MAX_LINE_CHARS} characters: "
                             "not a tracks CSV")
        yield line


def read_tracks(lines, source: str = "<input>") -> tuple[Table, list[Refusal], int]:
    """Parse the CSV text lines (an open file or a list of strings).

    Returns:
        (accepted rows, refusals in line order, number of data rows seen).
    Raises:
        InputError: no header, a required column missing, or (a file) a line over MAX_LINE_CHARS.
    """
    if hasattr(lines, "readline"):
        lines = _bounded_lines(lines, source)
    reader = csv.reader(lines)
    rows = _rows(reader)
    header = None
    for header in rows:
        if isinstance(header, Refusal):
            raise InputError(f"{source}:{header.line}: header: {header.reason}")
        if header and header[0].startswith("\ufeff"):  # a UTF-8 byte-order mark (Excel's "CSV UTF-8")
            header[0] = header[0][1:]
        if any(c.strip() for c in header):
            break
    else:
        raise InputError(f"{source}: empty file: expected a header with {','.join(REQUIRED)}")
    header = [h.strip() for h in header]
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise InputError(f"{source}:{reader.line_num}: header {','.join(header)!r} lacks "
                         f"{', '.join(missing)}")
    dup = [c for c, n in Counter(header).items() if n > 1 and c in REQUIRED + sum(COVARIANCE_SETS, ())]
    if dup:
        raise InputError(f"{source}:{reader.line_num}: header repeats {', '.join(dup)}")
    cov_names = covariance_columns(header)
    col = {c: header.index(c) for c in REQUIRED + cov_names}
    i_id, i_t, i_x, i_y = (col[c] for c in REQUIRED)
    n_fields = len(header)
    ids: list[str] = []
    t_text: list[str] = []
    vals: list[tuple[float, ...]] = []
    line_no: list[int] = []
    refused: list[Refusal] = []
    seen = 0
    for row in rows:
        if isinstance(row, Refusal):
            seen += 1
            refused.append(row)
            continue
        if not row or (len(row) == 1 and not row[0].strip()):
            continue  # blank line
        seen += 1
        ln = reader.line_num
        if len(row) != n_fields:
            refused.append(Refusal(ln, f"{len(row)} fields, the header has {n_fields}", "field count"))
            continue
        tid = row[i_id].strip()
        if not tid:
            refused.append(Refusal(ln, "track_id: empty", "track_id"))
            continue
        if _not_text(tid):
            refused.append(Refusal(ln, f"track_id={_shown(tid)}: not UTF-8 text", "track_id"))
            continue
        try:
            ts = row[i_t].strip()
            v = [_number(ts, "t"), _number(row[i_x].strip(), "x"), _number(row[i_y].strip(), "y")]
            for c in cov_names:
                cell = row[col[c]].strip()
                v.append(math.nan if cell == "" else _number(cell, c))
            _check_covariance(cov_names, v[3:])
        except ValueError as exc:
            refused.append(Refusal(ln, str(exc), str(exc).split(":")[0].split("=")[0].strip()))
            continue
        ids.append(tid)
        t_text.append(ts)
        vals.append(tuple(v))
        line_no.append(ln)
    arr = np.array(vals, dtype=float).reshape(len(vals), 3 + len(cov_names))
    cov = {c: arr[:, 3 + j] for j, c in enumerate(cov_names)}
    table = Table(ids, t_text, arr[:, 0].copy(), arr[:, 1:3].copy(), np.array(line_no, dtype=np.int64), cov)
    return table, refused, seen


def _check_covariance(names: tuple[str, ...], v: list[float]) -> None:
    if not names or all(math.isnan(x) for x in v):
        return
    d = dict(zip(names, v, strict=True))
    if names[0] == "sxx":
        if math.isnan(d["sxx"]) or math.isnan(d["syy"]):
            raise ValueError("sxx, syy: give both or neither")
        b = 0.0 if math.isnan(d.get("sxy", 0.0)) else d.get("sxy", 0.0)
        if not (d["sxx"] > 0 and d["syy"] > 0 and d["sxx"] * d["syy"] - b * b > 0):
            raise ValueError(f"sxx, sxy, syy = {d['sxx']}, {b}, {d['syy']}: not positive definite")
        return
    for name, x in d.items():
        if math.isnan(x):
            raise ValueError(f"{name}: empty while the other std is given")
        if x <= 0:
            raise ValueError(f"{name}={x}: a standard deviation must be > 0 (m)")


# ---------------------------------------------------------------------------------------- grouping


@dataclass(frozen=True)
class Segment:
    """One segment of one track: ``rows`` (J,) indices into the Table, ``track`` the track's index."""

    track: int
    rows: np.ndarray
    position: PositionTrack


def order_and_segment(
    table: Table, T: float, max_gap_s: float, default_sigma_m: float
) -> tuple[list[str], list[Segment], list[Refusal]]:
    """Group rows by track (first-appearance order), sort each by t, refuse rows closer than T / 2 to the
    previous kept row of their track, and cut the tracks into grid segments."""
    n = len(table.track_id)
    names, inverse = np.unique(np.array(table.track_id, dtype=object), return_inverse=True)
    first = np.full(len(names), n, dtype=np.int64)
    np.minimum.at(first, inverse, np.arange(n))
    rank = np.empty(len(names), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(names))
    track_of = rank[inverse]
    track_ids = [str(x) for x in names[np.argsort(first, kind="stable")]]
    order = np.lexsort((table.line, table.t, track_of))
    bounds = np.flatnonzero(np.diff(track_of[order])) + 1
    R_all = _covariances(table, default_sigma_m)
    refused: list[Refusal] = []
    segments: list[Segment] = []
    for rows in np.split(order, bounds) if n else []:
        rows = _drop_close(rows, table, T, refused, track_ids)
        for g in grid_segments(table.t[rows], T, max_gap_s):
            r = rows[g.rows]
            segments.append(Segment(int(track_of[r[0]]), r, PositionTrack(g, table.xy[r], R_all[r])))
    refused.sort(key=lambda x: x.line)
    return track_ids, segments, refused


def _covariances(table: Table, default_sigma_m: float) -> np.ndarray:
    n = table.t.size
    R = position_covariances(n, default_sigma_m=default_sigma_m)
    c = table.cov
    if not c:
        return R
    if "sxx" in c:
        given = ~np.isnan(c["sxx"])
        sxy = c.get("sxy", np.zeros(n))
        sxy = np.where(np.isnan(sxy), 0.0, sxy)
        R[given] = position_covariances(int(given.sum()), sxx=c["sxx"][given], sxy=sxy[given],
                                        syy=c["syy"][given])
    elif "sigma_x" in c:
        given = ~np.isnan(c["sigma_x"])
        R[given] = position_covariances(int(given.sum()), sigma_x=c["sigma_x"][given],
                                        sigma_y=c["sigma_y"][given])
    else:
        given = ~np.isnan(c["sigma"])
        R[given] = position_covariances(int(given.sum()), sigma=c["sigma"][given])
    return R


def _drop_close(rows: np.ndarray, table: Table, T: float, refused: list[Refusal], track_ids) -> np.ndarray:
    t = table.t[rows]
    if t.size < 2 or np.diff(t).min() >= T / 2 - 1e-9:
        return rows
    keep = [0]
    for i in range(1, t.size):
        j = keep[-1]
        if t[i] - t[j] < T / 2 - 1e-9:
            tid = table.track_id[rows[i]]
            refused.append(Refusal(int(table.line[rows[i]]),
                                   f"t={table.t_text[rows[i]]}: {t[i] - t[j]:.3f} s after the row at line "
                                   f"{int(table.line[rows[j]])} of track {tid!r} (rows of a track must be "
                                   f">= {T / 2} s apart, 2 Hz nominal)", "t too close"))
        else:
            keep.append(i)
    return rows[np.array(keep)]


# ---------------------------------------------------------------------------------------- recognition

_WORKER: dict = {}


def _init_worker(profile, behaviours, min_absence_s) -> None:
    _WORKER.update(profile=profile, behaviours=behaviours, min_absence_s=min_absence_s)


def _recognise_one(job: tuple[str, SmoothedTrack, np.ndarray, np.ndarray]) -> tuple[np.ndarray, list[Alert]]:
    """Modes at the segment's rows and its alerts (row times where there is a row)."""
    track_id, sm, steps, row_t = job
    rec = recognise_track(sm, _WORKER["profile"], _WORKER["behaviours"])
    t_out = sm.t_s.copy()
    t_out[steps] = row_t
    alerts, _ = extract_alerts(track_id, t_out, sm.xy, rec.raised, None, _WORKER["min_absence_s"])
    return rec.modes[steps], alerts


def classify_table(
    table: Table,
    profile: Profile,
    behaviours: Library,
    T: float = DEFAULT_T_S,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
    position_sigma_m: float = DEFAULT_POSITION_SIGMA_M,
    sigma_m: float = DEFAULT_SIGMA_M,
    alpha: float = DEFAULT_ALPHA,
    min_absence_s: float = 0.0,
    jobs: int = 1,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[str], np.ndarray, list[Alert], list[Refusal], dict]:
    """The chain over every track of a table.

    Returns:
        (track ids, modes (n,) int8 per table row (-1: refused or no mode), alerts in time order,
        refusals (rows too close), figures: segments, track_hours, seconds per stage).
    """
    t0 = time.perf_counter()
    track_ids, segments, refused = order_and_segment(table, T, max_gap_s, position_sigma_m)
    smoothed = smooth_position_tracks([s.position for s in segments], T, alpha, sigma_m)
    t1 = time.perf_counter()
    hours = sum(len(sm) for sm in smoothed) * T / 3600.0
    if progress:
        progress(f"filtered and smoothed {len(segments)} segments of {len(track_ids)} tracks "
                 f"({hours:.2f} track-hours) in {t1 - t0:.1f} s")
    modes = np.full(table.t.size, -1, dtype=np.int8)
    alerts: list[Alert] = []
    jobs_in = ((track_ids[s.track], sm, s.position.grid.step, table.t[s.rows])
               for s, sm in zip(segments, smoothed, strict=True))
    if jobs > 1 and len(segments) > 1:
        pool = ProcessPoolExecutor(jobs, initializer=_init_worker,
                                   initargs=(profile, behaviours, min_absence_s))
        results = pool.map(_recognise_one, jobs_in, chunksize=max(1, min(16, len(segments) // (4 * jobs))))
    else:
        pool = None
        _init_worker(profile, behaviours, min_absence_s)
        results = map(_recognise_one, jobs_in)
    last = time.perf_counter()
    done_h = 0.0
    try:
        for i, (seg, sm, (m, al)) in enumerate(zip(segments, smoothed, results, strict=True)):
            modes[seg.rows] = m
            alerts.extend(al)
            done_h += len(sm) * T / 3600.0
            now = time.perf_counter()
            if progress and now - last >= 2.0:
                rate = done_h / max(now - t1, 1e-9)
                eta = (hours - done_h) / rate if rate > 0 else math.inf
                progress(f"recognised {i + 1}/{len(segments)} segments, "
                         f"{done_h:.2f}/{hours:.2f} track-hours, {rate:.2f} track-hours/s, ~{eta:.0f} s left")
                last = now
    finally:
        if pool is not None:
            pool.shutdown()
    t2 = time.perf_counter()
    rank = {tid: i for i, tid in enumerate(track_ids)}
    alerts.sort(key=lambda a: (a.t_s, rank[a.track_id]))
    figures = {"segments": len(segments), "tracks": len(track_ids), "track_hours": hours,
               "smooth_s": t1 - t0, "recognise_s": t2 - t1}
    return track_ids, modes, alerts, refused, figures


# ------------------------------------------------------------------------------------------ writing


def write_modes(path: Path, table: Table, track_ids: list[str], modes: np.ndarray) -> int:
    """MODES.csv (module docstring); returns the number of rows written."""
    rank = {tid: i for i, tid in enumerate(track_ids)}
    tr = np.array([rank[x] for x in table.track_id], dtype=np.int64)
    ok = np.flatnonzero(modes >= 0)
    ok = ok[np.lexsort((table.t[ok], tr[ok]))]
    with open(path, "w", encoding="utf-8", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(("track_id", "t", "mode"))
        w.writerows((table.track_id[i], table.t_text[i], int(modes[i])) for i in ok)
    return int(ok.size)


def write_alerts(path: Path, alerts: list[Alert]) -> None:
    with open(path, "w", encoding="utf-8") as f:
        for a in alerts:
            f.write(json.dumps(a.as_record(), allow_nan=False, default=float) + "\n")


def report_refusals(source: str, refused: list[Refusal], seen: int, err=None) -> None:
    err = sys.stderr if err is None else err
    for r in refused[:MAX_REPORTED]:
        print(f"{source}:{r.line}: refused: {r.reason}", file=err)
    if len(refused) > MAX_REPORTED:
        print(f"{source}: ... and {len(refused) - MAX_REPORTED} more refused rows", file=err)
    if refused:
        by = ", ".join(f"{k}: {n}" for k, n in Counter(r.kind for r in refused).most_common())
        print(f"{source}: refused {len(refused)} of {seen} rows ({by}); the rest kept", file=err)


# ---------------------------------------------------------------------------------------------- CLI


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--input", required=True, type=Path, help="tracks CSV: track_id,t,x,y[,sxx,sxy,syy|...]")
    p.add_argument("--output", required=True, type=Path, help="MODES.csv to write: track_id,t,mode")
    p.add_argument("--alerts", required=True, type=Path, help="ALERTS.jsonl to write: one alert a line")
    p.add_argument("--profile", default="default", help="classifier profile: default, paper or a TOML path")
    p.add_argument("--behaviours", default="default", help="behaviour library: default, paper or a TOML path")
    p.add_argument("--position-sigma", type=float, default=DEFAULT_POSITION_SIGMA_M, metavar="M",
                   help=f"position std where the CSV gives none, m (default {DEFAULT_POSITION_SIGMA_M})")
    p.add_argument("--period", type=float, default=DEFAULT_T_S, metavar="S",
                   help=f"nominal sampling period, s (default {DEFAULT_T_S}: 2 Hz)")
    p.add_argument("--max-gap", type=float, default=DEFAULT_MAX_GAP_S, metavar="S",
                   help=f"longer gaps split a track (default {DEFAULT_MAX_GAP_S} s)")
    p.add_argument("--sigma-m", type=float, default=DEFAULT_SIGMA_M, metavar="MPS2",
                   help=f"Singer acceleration std of the filter, m/s^2 (default {DEFAULT_SIGMA_M})")
    p.add_argument("--min-absence", type=float, default=0.0, metavar="S",
                   help="re-alert a behaviour only after an absence longer than this (default 0 s)")
    p.add_argument("--jobs", type=int, default=1, help="processes for the recognition (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress lines (refusals are still reported)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="groundwatch-groundlink classify",
                                description=__doc__.split("\n")[0], epilog=THROUGHPUT_NOTE)
    add_arguments(p)
    return p


def _check_args(args) -> None:
    for name, v, lo in (("--position-sigma", args.position_sigma, 0.0), ("--period", args.period, 0.0),
                        ("--sigma-m", args.sigma_m, 0.0)):
        if not (math.isfinite(v) and v > lo):
            raise InputError(f"{name}={v}: must be a finite number > 0")
    if not (math.isfinite(args.max_gap) and args.max_gap >= args.period):
        raise InputError(f"--max-gap={args.max_gap}: must be >= --period ({args.period})")
    if args.max_gap > MAX_BRIDGED_STEPS * args.period:
        raise InputError(f"--max-gap={args.max_gap}: bridges more than {MAX_BRIDGED_STEPS} periods of "
                         f"--period={args.period} (each grid step costs the filter memory and time)")
    if not (math.isfinite(args.min_absence) and args.min_absence >= 0):
        raise InputError(f"--min-absence={args.min_absence}: must be >= 0")
    if args.jobs < 1:
        raise InputError(f"--jobs={args.jobs}: must be >= 1")


def run(args: argparse.Namespace) -> int:
    """The subcommand on parsed arguments; returns the exit code."""
    started = time.perf_counter()

    def progress(msg: str) -> None:
        if not args.quiet:
            print(f"classify: {msg}", file=sys.stderr, flush=True)

    try:
        _check_args(args)
        profile = load_profile(args.profile)
        behaviours = load_library(args.behaviours)
        try:
            with open(args.input, encoding="utf-8", errors="surrogateescape", newline="") as f:
                table, refused, seen = read_tracks(f, str(args.input))
        except OSError as exc:
            raise InputError(f"{args.input}: cannot read ({exc.strerror})") from exc
    except (InputError, ConfigError) as exc:
        print(f"groundwatch-groundlink classify: {exc}", file=sys.stderr)
        return 2
    progress(f"read {seen} rows ({len(refused)} refused) in {time.perf_counter() - started:.1f} s")
    track_ids, modes, alerts, close, fig = classify_table(
        table, profile, behaviours, args.period, args.max_gap, args.position_sigma, args.sigma_m,
        min_absence_s=args.min_absence, jobs=args.jobs, progress=progress)
    report_refusals(str(args.input), sorted(refused + close, key=lambda r: r.line), seen)
    try:
        n_modes = write_modes(args.output, table, track_ids, modes)
        write_alerts(args.alerts, alerts)
    except OSError as exc:
        print(f"groundwatch-groundlink classify: cannot write ({exc})", file=sys.stderr)
        return 2
    elapsed = time.perf_counter() - started
    progress(f"{len(track_ids)} tracks, {fig['segments']} segments, {fig['track_hours']:.2f} track-hours: "
             f"{n_modes} modes -> {args.output}, {len(alerts)} alerts -> {args.alerts}; {elapsed:.1f} s "
             f"({fig['track_hours'] / max(elapsed, 1e-9):.2f} track-hours/s)")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``groundwatch-groundlink classify ARGS`` (groundlink.cli delegates here) or ``python -m
    groundlink.classify ARGS``."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else list(argv))
    return run(args)


if __name__ == "__main__":
    raise SystemExit(main())
