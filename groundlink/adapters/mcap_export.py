"""``groundwatch-groundlink export RECORD.sqlite --mcap OUT.mcap``: a record as an MCAP file for Foxglove.

Adapter (reads a groundlink.record read-only; writes MCAP with the ``mcap`` library, protobuf messages
of Foxglove's well-known schemas from foxglove-sdk, built by groundlink.adapters.foxglove_messages).
What goes in, one channel each (the topics of foxglove_messages):

- the fused tracks: ``/groundlink/tracks`` (LocationFixes, one message per sample time of the record's
  decimated history, every track sampled then; the Map panel) and ``/groundlink/tracks/scene``
  (SceneUpdate in ENU, the 3D panel), each track coloured by the mode in force and marked by the
  highest alert level it had reached by then;
- the alerts: ``/groundlink/alerts`` (Log, at the alert's message time; the text and the evidence);
- the UAV poses when the record has them (``uav_poses``, written when the operator view is on):
  ``/groundlink/uavs`` (LocationFix) and ``/groundlink/uavs/scene``;
- the road network, once, when ``--map NET.net.xml`` is given (``/groundlink/roads``).

Detections and the UAVs' local tracks are not in the ground link's record (it receives fused tracks
only), so they are not exported; a record that gains them would add their channels here.

Log and publish times are the message clock (``t_s`` in ns). Returns / prints the counts per topic.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pymap3d

from groundlink.adapters import foxglove_messages as fx
from groundlink.alerts import track_label
from groundlink.record import Record, RecordError
from groundlink.web.words import evidence_words
from payload.config import OriginSection

__all__ = ["build_parser", "export_mcap", "main"]

_LEVEL = {"suspicious": 1, "worrying": 2}


def _origin(rec: Record, origin: tuple[float, float, float] | None) -> tuple[float, float, float]:
    """The given origin, else the record's ``origin`` meta entry (JSON [lat, lon, alt]), else the
    configuration's default."""
    if origin is not None:
        return origin
    meta = rec.meta().get("origin")
    if meta:
        v = json.loads(meta)
        return (float(v[0]), float(v[1]), float(v[2]))
    o = OriginSection()
    return (o.lat_deg, o.lon_deg, o.alt_m)


def export_mcap(db_path: str | Path, out_path: str | Path, *,
                origin: tuple[float, float, float] | None = None, map_file: str | None = None,
                map_offset: tuple[float, float] | None = None) -> dict[str, int]:
    """Write the MCAP file (module doc); returns the number of messages per topic. ``origin`` (lat, lon,
    alt) of the record's ENU frame (default: the configuration's default origin)."""
    from mcap.writer import Writer

    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = defaultdict(int)
    with Record(db_path, readonly=True) as rec, out.open("wb") as fh:
        org = _origin(rec, origin)
        w = Writer(fh)
        w.start(profile="", library="groundwatch-groundlink export")
        channels: dict[str, int] = {}
        for key, (topic, cls) in fx.TOPICS.items():
            sc = cls.get_schema()
            sid = w.register_schema(name=sc.name, encoding=sc.encoding, data=sc.data)
            channels[key] = w.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid)

        def put(key: str, t_s: float, msg) -> None:
            ns = int(round(t_s * 1e9))
            w.add_message(channels[key], log_time=ns, data=msg.encode(), publish_time=ns)
            counts[fx.TOPICS[key][0]] += 1

        events: list[tuple[float, int, str, object]] = []  # (t, order, key, message) written in time order
        if map_file:
            from groundlink.web.roads import lane_lines_enu

            t0 = min((t.first_t_s for t in rec.tracks()), default=0.0)
            events.append((t0, 0, "roads", fx.road_scene(t0, lane_lines_enu(map_file, org, map_offset))))
        alerts = rec.alerts()
        level_at: dict[int, list[tuple[float, int]]] = defaultdict(list)
        for row in alerts:
            a = row.alert
            level_at[a.track_id].append((a.t_s, _LEVEL[a.level]))
            ev = next((b.evidence for b in rec.behaviours(a.track_id)
                       if b.id == row.behaviour_id), {}) if row.behaviour_id is not None else {}
            events.append((a.t_s, 2, "alerts", fx.alert_log(a.t_s, a.level, a.text, evidence_words(ev))))
        by_t: dict[float, list[tuple[int, float, float, int]]] = defaultdict(list)
        for tr in rec.tracks():
            h = rec.track_history(tr.track_id)
            cols = (h.t_s.tolist(), h.x_m.tolist(), h.y_m.tolist(), h.mode.tolist())
            for t, x, y, m in zip(*cols, strict=True):
                by_t[t].append((tr.track_id, x, y, m))
        for t in sorted(by_t):
            rows = by_t[t]
            labels = [track_label(tid) for tid, *_ in rows]
            xy = np.array([[x, y] for _, x, y, _ in rows])
            modes = [m for *_, m in rows]
            levels = [max((lv for ta, lv in level_at.get(tid, ()) if ta <= t), default=0) for tid, *_ in rows]
            lat, lon, _ = pymap3d.enu2geodetic(xy[:, 0], xy[:, 1], 0.0, *org)
            events.append((t, 1, "tracks", fx.track_fixes(t, labels, lat, lon, modes, levels)))
            events.append((t, 1, "tracks_scene", fx.track_scene(t, labels, xy, modes, levels)))
        for p in rec.uav_poses():
            t = float(p["t_s"])
            events.append((t, 3, "uavs", fx.uav_fix(t, p["uav_id"], p["lat_deg"], p["lon_deg"], p["alt_m"])))
            scene = fx.uav_scene(t, [(p["uav_id"], p["x_m"], p["y_m"], p["z_m"])])
            events.append((t, 3, "uavs_scene", scene))
        for t, _, key, msg in sorted(events, key=lambda e: (e[0], e[1])):
            put(key, t, msg)
        w.finish()
    return dict(counts)


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="groundwatch-groundlink export",
                                          description=__doc__.split("\n")[0])
    p.add_argument("db", metavar="RECORD", help="the ground link's record (SQLite)")
    p.add_argument("--mcap", required=True, metavar="OUT.mcap", help="the MCAP file to write")
    p.add_argument("--origin", metavar="LAT,LON,ALT",
                   help="the ENU origin ([origin]; default: the record's, else 51.35,-2.0,120)")
    p.add_argument("--map", metavar="NET.net.xml", help="the road map to add (a SUMO network)")
    p.add_argument("--map-offset", metavar="X,Y", help="its offset, ENU = network + offset (as [map])")
    return p


def _floats(text: str | None, n: int, flag: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != n:
        raise ValueError(f"{flag}={text!r}: need {n} comma-separated numbers")
    return v


def main(argv: list[str] | None = None, parsed: argparse.Namespace | None = None) -> int:
    args = parsed if parsed is not None else build_parser().parse_args(argv)
    try:
        origin = _floats(args.origin, 3, "--origin")
        offset = _floats(args.map_offset, 2, "--map-offset")
        counts = export_mcap(args.db, args.mcap, origin=origin, map_file=args.map, map_offset=offset)
    except (FileNotFoundError, RecordError, ValueError) as exc:
        print(f"export: {exc}", file=sys.stderr)
        return 2
    for topic, n in sorted(counts.items()):
        print(f"{topic}: {n} messages")
    print(f"wrote {args.mcap}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
