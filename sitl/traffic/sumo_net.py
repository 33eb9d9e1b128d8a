"""Road networks for live SUMO traffic (an adapter: runs SUMO's ``netgenerate`` and ``netconvert``).

:func:`make_network` builds a network in a directory and returns its ``.net.xml``:

- ``grid``: ``netgenerate --grid`` (``size`` junctions a side, ``block_m`` apart);
- ``spider``: ``netgenerate --spider`` (``size - 2`` circles of 6 arms, ``0.8 block_m`` apart);
- ``rand``: ``netgenerate --rand`` (``size`` x 6 iterations of edges ``0.6-1.4 block_m`` long, seeded);
- a ``.net.xml`` path: taken as it is (copied);
- a ``.osm`` path (an OpenStreetMap extract): ``netconvert --osm-files FILE`` with SUMO's own guesses for
  ramps, lights and joined junctions, geo-referenced by its projection.

Every generated network has ``lanes`` lanes each way, ``lane_width_m`` wide, a ``speed_mps`` limit
and, with ``lights``, traffic lights guessed at its junctions (``--tls.guess``). The one-line command
for an OSM extract is ``netconvert --osm-files map.osm -o map.net.xml --geometry.remove --ramps.guess
--junctions.join --tls.guess-signals --tls.discard-simple --tls.join`` (what :func:`convert_osm` runs).

The placement of a network in the swarm's ENU frame is the payload's own
(payload.adapters.road_map.placement_of: ENU = network + offset, or its projection). :func:`write_small_osm`
writes a hand-made OSM extract (a few streets of a small town, one of them two-lane each way) for the
tests of the OSM path. References: SUMO documentation, "netgenerate", "netconvert", "OpenStreetMap
import", "Simulation/SublaneModel".
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from sitl.traffic.sumo_scenario import SumoError, check_range, run_sumo_tool, sumo_env, sumo_home

__all__ = ["NETWORK_KINDS", "NetworkSpec", "centring_offset", "convert_osm", "make_network",
           "write_small_osm"]

NETWORK_KINDS = ("grid", "spider", "rand")


@dataclass(frozen=True)
class NetworkSpec:
    """What network to build: ``kind`` (``grid``, ``spider``, ``rand``, or a ``.net.xml``/``.osm`` path),
    ``size`` (junctions a side / circles + 2 / iterations / 6), ``block_m``, ``lanes`` each way,
    ``lane_width_m``, ``speed_mps``, ``lights`` (traffic lights guessed), ``seed`` (``rand``)."""

    kind: str = "grid"
    size: int = 5
    block_m: float = 220.0
    lanes: int = 2
    lane_width_m: float = 3.2
    speed_mps: float = 13.89
    lights: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", str(self.kind))
        if self.kind not in NETWORK_KINDS:
            p = Path(self.kind)
            if not (self.kind.endswith(".net.xml") or p.suffix.lower() == ".osm"):
                raise ValueError(
                    f"network={self.kind!r}: must be one of {NETWORK_KINDS}, a .net.xml or an .osm file"
                )
            if not p.is_file():
                raise ValueError(f"network={self.kind!r}: no such file")
        checks = (
            ("size", self.size, 2, 40, True),
            ("block_m", self.block_m, 30.0, 2000.0, False),
            ("lanes", self.lanes, 1, 4, True),
            ("lane_width_m", self.lane_width_m, 2.5, 5.0, False),
            ("speed_mps", self.speed_mps, 3.0, 40.0, False),
            ("seed", self.seed, 0, 2**31 - 1, True),
        )
        for name, v, lo, hi, integer in checks:
            check_range(name, v, lo, hi, integer)


def centring_offset(net, centre_enu_m: tuple[float, float]) -> tuple[float, float]:
    """The offset (ENU = network + offset) that puts a sumolib network's bounding-box centre on
    ``centre_enu_m``: how the emulator places a network without geo-reference."""
    x0, y0, x1, y1 = net.getBoundary()
    return (centre_enu_m[0] - (x0 + x1) / 2, centre_enu_m[1] - (y0 + y1) / 2)


def _common(spec: NetworkSpec) -> list[str]:
    args = [
        "--default.lanenumber",
        str(spec.lanes),
        "--default.lanewidth",
        repr(float(spec.lane_width_m)),
        "--default.speed",
        repr(float(spec.speed_mps)),
        "--seed",
        str(spec.seed),
    ]
    if spec.lights:
        args += ["--tls.guess", "true"]
    return args


def make_network(spec: NetworkSpec, out_dir: str | Path) -> Path:
    """Build (or copy, or convert) the network of ``spec`` in ``out_dir``; return ``network.net.xml``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    net = out / "network.net.xml"
    home = sumo_home()
    if spec.kind.endswith(".net.xml"):
        shutil.copyfile(spec.kind, net)
        return net
    if spec.kind.lower().endswith(".osm"):
        return convert_osm(spec.kind, net)
    gen = str(home / "bin" / "netgenerate")
    if spec.kind == "grid":
        kind = ["--grid", "--grid.number", str(spec.size), "--grid.length", repr(float(spec.block_m))]
    elif spec.kind == "spider":
        kind = [
            "--spider",
            "--spider.arm-number",
            "6",
            "--spider.circle-number",
            str(max(2, spec.size - 2)),
            "--spider.space-radius",
            repr(0.8 * spec.block_m),
            "--spider.omit-center",
        ]
    else:
        kind = [
            "--rand",
            "--rand.iterations",
            str(6 * spec.size),
            "--rand.min-distance",
            repr(0.6 * spec.block_m),
            "--rand.max-distance",
            repr(1.4 * spec.block_m),
            "--rand.min-angle",
            "60",
            "--rand.connectivity",
            "0.95",
        ]
    run_sumo_tool([gen, *kind, *_common(spec), "-o", str(net)], out, sumo_env())
    if not net.is_file():
        raise SumoError(f"netgenerate wrote no {net}")
    return net


def convert_osm(osm_path: str | Path, net_path: str | Path) -> Path:
    """``netconvert`` an OpenStreetMap extract to a SUMO network (geo-referenced; lights guessed)."""
    net = Path(net_path)
    cmd = [
        str(sumo_home() / "bin" / "netconvert"),
        "--osm-files",
        str(Path(osm_path).resolve()),
        "-o",
        str(net),
        "--geometry.remove",
        "--ramps.guess",
        "--junctions.join",
        "--tls.guess-signals",
        "--tls.discard-simple",
        "--tls.join",
    ]
    run_sumo_tool(cmd, net.parent, sumo_env())
    if not net.is_file():
        raise SumoError(f"netconvert wrote no {net}")
    return net


_OSM_NODES = (  # id, lat, lon: a small town's few streets (hand-made, ~600 m x 450 m)
    (1, 51.3500, -1.9960),
    (2, 51.3500, -1.9920),
    (3, 51.3500, -1.9880),
    (4, 51.3500, -1.9840),
    (5, 51.3520, -1.9960),
    (6, 51.3520, -1.9920),
    (7, 51.3520, -1.9880),
    (8, 51.3520, -1.9840),
    (9, 51.3540, -1.9920),
    (10, 51.3540, -1.9880),
)
_OSM_WAYS = (  # id, nodes, tags
    (100, (1, 2, 3, 4), {"highway": "primary", "lanes": "4", "maxspeed": "50", "name": "High Street"}),
    (101, (5, 6, 7, 8), {"highway": "secondary", "name": "Market Street"}),
    (102, (1, 5), {"highway": "residential", "name": "West Lane"}),
    (103, (2, 6, 9), {"highway": "residential", "name": "Church Road"}),
    (104, (3, 7, 10), {"highway": "residential", "name": "Mill Road"}),
    (105, (4, 8), {"highway": "residential", "name": "East Lane"}),
    (106, (9, 10), {"highway": "residential", "oneway": "yes", "name": "Back Lane"}),
)


def write_small_osm(path: str | Path) -> Path:
    """Write a hand-made OpenStreetMap extract (OSM XML 0.6) of a few streets; return its path."""
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<osm version="0.6" generator="groundwatch">',
        '  <bounds minlat="51.3495" minlon="-1.9965" maxlat="51.3545" maxlon="-1.9835"/>',
    ]
    for nid, lat, lon in _OSM_NODES:
        lines.append(f'  <node id="{nid}" lat="{lat}" lon="{lon}" version="1" visible="true"/>')
    for wid, nodes, tags in _OSM_WAYS:
        lines.append(f'  <way id="{wid}" version="1" visible="true">')
        lines += [f'    <nd ref="{n}"/>' for n in nodes]
        lines += [f'    <tag k="{k}" v="{v}"/>' for k, v in tags.items()]
        lines.append("  </way>")
    lines.append("</osm>")
    p = Path(path)
    p.write_text("\n".join(lines) + "\n")
    return p
