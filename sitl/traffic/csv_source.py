"""Trajectories from a CSV file (an adapter): ``vehicle_id,t,x,y`` (ENU metres) or ``vehicle_id,t,lat,lon``.

The header names the columns (any order; other columns ignored): ``vehicle_id``, ``t`` (seconds),
then ``x``, ``y`` (ENU metres about the scenario origin) or ``lat``, ``lon`` (degrees, WGS-84;
optional ``alt`` metres, default the origin's height) converted with pymap3d about ``origin``.
Optional ``vx``, ``vy`` (m/s), ``ax``, ``ay`` (m/s^2) and ``label`` columns are kept (the truth CSV
of :mod:`sitl.traffic.truth`); missing derivatives come from finite differences.

Bad rows are refused with their line number and the reason, counted in the :class:`CsvReport`,
and the rest kept (``strict=True`` raises ValueError on the first instead). A bad header refuses
the whole file. Lines that are blank or start with ``#`` are skipped.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pymap3d

from sitl.traffic.truth import Traffic, Trajectory, finite_difference


@dataclass
class CsvReport:
    """What a read kept and refused: ``rows`` data rows seen, ``kept``, and ``refused`` (line, reason)."""

    rows: int = 0
    kept: int = 0
    refused: list[tuple[int, str]] = field(default_factory=list)

    @property
    def refused_count(self) -> int:
        return len(self.refused)


def _float(row: dict[str, str], name: str) -> float:
    raw = row.get(name)
    if raw is None or raw.strip() == "":
        raise ValueError(f"{name} is empty")
    try:
        v = float(raw)
    except ValueError:
        raise ValueError(f"{name}={raw!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}={raw!r} is not finite")
    return v


def read_traffic_csv(source: str | Path | io.TextIOBase, origin: tuple[float, float, float] | None = None,
                     strict: bool = False) -> tuple[Traffic, CsvReport]:
    """Read trajectories from ``source`` (a path or an open text stream); returns (Traffic, CsvReport).

    ``origin`` (lat deg, lon deg, height m) is required for a lat/lon file.
    """
    own = not hasattr(source, "read")
    fh = open(source, newline="") if own else source  # noqa: SIM115
    try:
        return _read(fh, origin, strict)
    finally:
        if own:
            fh.close()


def _read(fh, origin, strict: bool) -> tuple[Traffic, CsvReport]:
    lines = ((i, ln) for i, ln in enumerate(fh, start=1) if ln.strip() and not ln.lstrip().startswith("#"))
    first = next(lines, None)
    if first is None:
        raise ValueError("header: the file is empty")
    header_line, header_text = first
    header = [h.strip() for h in next(csv.reader([header_text]))]
    cols = set(header)
    if len(cols) != len(header):
        raise ValueError(f"line {header_line}: header has a repeated column: {header}")
    for need in ("vehicle_id", "t"):
        if need not in cols:
            raise ValueError(f"line {header_line}: header lacks the column {need!r} (has {header})")
    if {"x", "y"} <= cols:
        geo = False
    elif {"lat", "lon"} <= cols:
        geo = True
        if origin is None:
            raise ValueError("origin=None: a lat/lon file needs the geodetic origin (lat, lon, height)")
    else:
        raise ValueError(f"line {header_line}: header needs x,y or lat,lon columns (has {header})")
    has_v = {"vx", "vy"} <= cols
    has_a = {"ax", "ay"} <= cols
    has_label = "label" in cols
    report = CsvReport()
    data: dict[str, dict[float, tuple]] = {}
    for line_no, text in lines:
        report.rows += 1
        fields = next(csv.reader([text]))
        try:
            if len(fields) != len(header):
                raise ValueError(f"has {len(fields)} fields, the header {len(header)}")
            row = dict(zip(header, fields, strict=True))
            vid = row["vehicle_id"].strip()
            if not vid:
                raise ValueError("vehicle_id is empty")
            t = _float(row, "t")
            if geo:
                a, b = _float(row, "lat"), _float(row, "lon")
                if not -90.0 <= a <= 90.0:
                    raise ValueError(f"lat={a!r} is outside [-90, 90]")
                if not -180.0 <= b <= 180.0:
                    raise ValueError(f"lon={b!r} is outside [-180, 180]")
                h = _float(row, "alt") if "alt" in cols and row["alt"].strip() else float(origin[2])
                p = (a, b, h)
            else:
                p = (_float(row, "x"), _float(row, "y"), 0.0)
            v = (_float(row, "vx"), _float(row, "vy")) if has_v else None
            acc = (_float(row, "ax"), _float(row, "ay")) if has_a else None
            label = row["label"] if has_label else ""
            per = data.setdefault(vid, {})
            if t in per:
                raise ValueError(f"vehicle_id={vid!r} t={t!r} repeats an earlier row")
            per[t] = (p, v, acc, label)
            report.kept += 1
        except ValueError as exc:
            if strict:
                raise ValueError(f"line {line_no}: {exc}") from None
            report.refused.append((line_no, str(exc)))
    trajs = [_trajectory(vid, rows, geo, origin) for vid, rows in data.items()]
    return Traffic(trajs), report


def _trajectory(vid: str, rows: dict[float, tuple], geo: bool, origin) -> Trajectory:
    ts = np.array(sorted(rows))
    recs = [rows[t] for t in ts]
    p = np.array([r[0] for r in recs], dtype=float)
    if geo:
        e, n, _ = pymap3d.geodetic2enu(p[:, 0], p[:, 1], p[:, 2], origin[0], origin[1], origin[2])
        pos = np.column_stack([np.atleast_1d(e), np.atleast_1d(n)])
    else:
        pos = p[:, :2]
    has_v, has_a = recs[0][1] is not None, recs[0][2] is not None
    vel = np.array([r[1] for r in recs], dtype=float) if has_v else finite_difference(ts, pos)
    acc = np.array([r[2] for r in recs], dtype=float) if has_a else finite_difference(ts, vel)
    labels = np.array([r[3] for r in recs], dtype=object)
    return Trajectory(vid, ts, pos, vel, acc, labels)
