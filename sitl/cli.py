"""``groundwatch-sitl``: the emulator's command line (subcommands ``run`` and ``sumo-scenario``).

``run`` starts a :class:`sitl.run.Run` and prints, on stdout, one line per UAV and then a READY line::

    uav1 sysid=1 tcp:127.0.0.1:5760 udpout:127.0.0.1:14550 detections=groundwatch/groundwatch/uav/1/detections
    READY uavs=1 swarm=groundwatch zenoh=tcp/127.0.0.1:7447 clock=unix origin=51.35,-2.0,120.0 ...

``tcp:HOST:PORT`` is where the vehicle listens (connect a client to that very URL); ``udpout:HOST:PORT``
is where it sends UDP (a client listens there: pymavlink ``udpin:HOST:PORT``). SIGINT or SIGTERM ends
the run cleanly (vehicles stopped, Zenoh closed, the record flushed), then a ``STOPPED`` line with the
per-UAV counters is printed and the exit code is 0. Exit code 2: bad arguments or configuration
(the message names the field); 1: the run could not start (a port in use, a pose link down).

The sensor's noise is ``--noise`` a named profile (``paper``: Section 6.1, per UAV; ``eo-lrf``: a stabilised
EO/IR gimbal with a laser range finder, sigma_r 1 m, sigma_az = sigma_el 0.5 mrad; sitl.sensor_model), ``off``
or explicit sigmas; ``--bias on`` adds each UAV's geolocation bias (sitl.sensor_bias: a navigation position
error walk of std ``--bias-nav-m`` per axis and time constant ``--bias-nav-tau-s``, and a constant boresight
bias of std ``--bias-att-mrad``), off by default.

``sumo-scenario`` generates and runs a small SUMO scenario (needs the ``sumo`` extra) and prints the
FCD file's path as its last line, ready for ``run --traffic PATH``.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading

from payload.adapters.zenoh_bus import ZenohSettings
from payload.cli_args import join_negative_values

__all__ = ["build_parser", "main", "run_config_from_args"]

# options whose value may start with a minus sign (southern or western coordinates, ENU offsets), as written
NEGATIVE_VALUE_OPTIONS = ("--origin", "--orbit-centre", "--traffic-offset", "--fov")

_EPILOG_RUN = """\
ports: instance i (uav i+1, MAVLink system i+1) listens on TCP base-port + 10 i (5760, 5770, ...: ArduPilot
SITL's numbering) and sends UDP to udp-base-port + 10 i (ArduPilot, 14550, 14560, ...) or + i (PX4's API
port, 14540, 14541, ...). Detections: Zenoh key groundwatch/SWARM/uav/ID/detections, payload.wire
DetectionBatch, t_s = measurement time on the --detections-clock, published latency-s later.
"""


def _pair(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        a, b = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected two comma-separated numbers X,Y") from None
    return a, b


def _origin(text: str):
    from sitl.geodetic import GeodeticOrigin

    try:
        lat, lon, alt = (float(p) for p in text.split(","))
        return GeodeticOrigin(lat, lon, alt)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: expected LAT,LON,ALT ({exc})") from None


def _noise(text: str):
    from sitl.sensor_model import NOISE_PROFILES, SensorNoise

    if text == "off" or text in NOISE_PROFILES:
        return text
    names = ", ".join(NOISE_PROFILES)
    try:
        r, az, el = (float(p) for p in text.split(","))
        return SensorNoise(r, az, el)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected a profile ({names}), off or SIGMA_R_M,SIGMA_AZ_RAD,SIGMA_EL_RAD ({exc})"
        ) from None


def _on_off(text: str) -> bool:
    if text not in ("on", "off"):
        raise argparse.ArgumentTypeError(f"{text!r}: expected on or off")
    return text == "on"


def _frame(text: str) -> str:
    t = text.replace("-", "_")
    if t not in ("fixed_wing", "multirotor"):
        raise argparse.ArgumentTypeError(f"{text!r}: expected fixed-wing or multirotor")
    return t


def _sumo_spec(args):
    """The live SUMO town's :class:`sitl.run.SumoSpec` of parsed ``run`` arguments."""
    from sitl.run import SumoSpec
    from sitl.traffic.sumo_live import parse_inject
    from sitl.traffic.sumo_net import NetworkSpec

    net = NetworkSpec(
        kind=args.sumo_net, size=args.sumo_size, block_m=args.sumo_block, lanes=args.sumo_lanes,
        lane_width_m=args.sumo_lane_width, speed_mps=args.sumo_speed, lights=not args.sumo_no_lights,
        seed=args.seed,
    )
    return SumoSpec(network=net, inject=parse_inject(args.inject))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="groundwatch-sitl",
        description="groundwatch's SITL emulator: MAVLink "
        "vehicles with gimbals, ground traffic, and the range/azimuth/elevation sensor "
        "publishing detections on Zenoh.",
    )
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser(
        "run",
        help="run emulated UAVs (or sensors beside real ones) over a traffic scenario",
        description="Run emulated UAVs over ground traffic; print where each listens, then READY.",
        epilog=_EPILOG_RUN,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    t = r.add_argument_group("traffic (one of --scenario / --traffic)")
    src = t.add_mutually_exclusive_group()
    src.add_argument(
        "--scenario",
        help="built-in scenario: paper (one car, Table 1 route), weaving (Section 6.3), "
        "town (many vehicles, the weaver among them); default paper",
    )
    src.add_argument(
        "--traffic",
        metavar="FILE",
        help="trajectory file: .csv (vehicle_id,t,x,y or lat,lon) or a "
        "SUMO FCD .xml (e.g. from sumo-scenario)",
    )
    t.add_argument(
        "--vehicles", type=int,
        help="town: number of ordinary vehicles (live SUMO: kept on the network, default 40; synthetic: 50)",
    )
    t.add_argument(
        "--traffic-model", choices=("sumo", "synthetic"), default="sumo",
        help="town: live SUMO traffic (default) or the synthetic drives that do not interact (SUMO-free, "
        "for loads of a thousand vehicles)",
    )
    t.add_argument(
        "--sumo-net", default="grid", metavar="KIND|FILE",
        help="town with live SUMO: grid, spider or rand (netgenerate) or a .net.xml / .osm file "
        "(default grid)",
    )
    t.add_argument(
        "--sumo-size", type=int, default=5, help="grid junctions a side / spider circles + 2 (default 5)"
    )
    t.add_argument(
        "--sumo-block", type=float, default=220.0, metavar="M", help="block length, m (default 220)"
    )
    t.add_argument("--sumo-lanes", type=int, default=2, help="lanes each way (default 2)")
    t.add_argument(
        "--sumo-lane-width", type=float, default=3.2, metavar="M", help="lane width, m (default 3.2)"
    )
    t.add_argument(
        "--sumo-speed", type=float, default=13.89, metavar="MPS", help="speed limit, m/s (default 13.89)"
    )
    t.add_argument("--sumo-no-lights", action="store_true", help="no traffic lights (default: guessed)")
    t.add_argument(
        "--inject", default="weaving=1", metavar="NAME=N,...",
        help="town with live SUMO: behaviours injected through TraCI, of weaving, turn-back, circling, "
        "loitering, erratic-speed (default weaving=1; '' for none)",
    )
    t.add_argument("--traffic-duration", type=float, metavar="S", help="built-in scenario length, s")
    t.add_argument(
        "--traffic-offset",
        type=_pair,
        default=(0.0, 0.0),
        metavar="X,Y",
        help="shift file traffic by X,Y ENU metres (default 0,0)",
    )
    t.add_argument(
        "--seed", type=int, default=0, help="seed of the scenario and of the sensors' draws (default 0)"
    )
    t.add_argument(
        "--origin",
        type=_origin,
        metavar="LAT,LON,ALT",
        help="geodetic origin of the ENU frame (default 51.35,-2.0,120: the payload's default); "
        "with --pose-from default: the first vehicle's home",
    )
    u = r.add_argument_group("UAVs")
    u.add_argument(
        "--uavs", type=int, default=None, help="number of emulated UAVs (default 2; the paper's orbits)"
    )
    u.add_argument(
        "--flavour",
        choices=("ardupilot", "px4"),
        default="ardupilot",
        help="autopilot flavour on the wire (default ardupilot)",
    )
    u.add_argument("--frame", type=_frame, default="fixed_wing", help="fixed-wing (default) or multirotor")
    u.add_argument(
        "--mount", choices=("auto", "servo", "stabilised"), default="auto",
        help="the gimbal: servo (ArduPilot's servo mount, MNT1_TYPE 1: body-relative servo angles under "
        "horizon-lock flags), stabilised (reports as its flags say); default auto: servo for ardupilot, "
        "stabilised for px4",
    )
    u.add_argument(
        "--orbit-centre",
        type=_pair,
        metavar="X,Y",
        help="orbit centre, ENU m (default: the paper's 1000,700; for --traffic the traffic's centre)",
    )
    u.add_argument(
        "--orbit-radius", type=float, default=500.0, metavar="M", help="orbit radius, m (default 500)"
    )
    u.add_argument(
        "--orbit-speed", type=float, default=25.0, metavar="MPS", help="orbit speed, m/s (default 25)"
    )
    u.add_argument(
        "--base-port",
        type=int,
        default=5760,
        help="TCP port of instance 0; instance i adds 10 i (default 5760; 0 = free ports)",
    )
    u.add_argument(
        "--udp-base-port", type=int, help="UDP target of instance 0 (default 14550 ArduPilot, 14540 PX4)"
    )
    u.add_argument("--no-udp", action="store_true", help="no UDP output, TCP only")
    u.add_argument(
        "--udp-waits-for-tcp",
        action="store_true",
        help="hold UDP output until a TCP client connects (as ArduPilot SITL does)",
    )
    u.add_argument(
        "--stream-rate",
        type=float,
        default=0.0,
        metavar="HZ",
        help="ArduPilot SRn_* stream rates at start (default 0: streams off until a client asks)",
    )
    u.add_argument(
        "--pose-from",
        action="append",
        default=[],
        metavar="URL",
        help="read the pose and gimbal of a real ArduPilot/PX4 vehicle at this mavutil URL (e.g. "
        "tcp:127.0.0.1:5762) instead of emulating one; repeat for several UAVs",
    )
    u.add_argument(
        "--pose-from-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="wall seconds to wait for a --pose-from vehicle's pose (default 30)",
    )
    c = r.add_argument_group("clock")
    c.add_argument(
        "--speedup", type=float, default=1.0, help="sim time runs K times the wall clock (default 1)"
    )
    c.add_argument(
        "--duration", type=float, metavar="S", help="stop after S sim seconds (default: until signalled)"
    )
    s = r.add_argument_group("sensor")
    s.add_argument(
        "--rate", type=float, default=2.0, metavar="HZ", help="scans per second (default 2, the paper's)"
    )
    s.add_argument(
        "--latency",
        type=float,
        default=0.1,
        metavar="S",
        help="sim seconds from measurement (t_s) to publication (default 0.1)",
    )
    s.add_argument(
        "--latency-jitter",
        type=float,
        default=0.0,
        metavar="S",
        help="uniform extra latency in [0, S) (default 0)",
    )
    s.add_argument(
        "--noise",
        type=_noise,
        default="paper",
        help="sensor profile: paper (per UAV, Section 6.1: sigma_r 10 m, sigma_az/el 5/5 mrad UAV1, 7/3 "
        "mrad UAV2; default), eo-lrf (a stabilised EO/IR gimbal with a laser range finder: sigma_r 1 m, "
        "sigma_az = sigma_el 0.5 mrad, every UAV), off (exact detections, paper sigmas reported), "
        "or SIGMA_R_M,SIGMA_AZ_RAD,SIGMA_EL_RAD",
    )
    s.add_argument(
        "--bias",
        type=_on_off,
        default=False,
        metavar="off|on",
        help="geolocation bias per UAV (default off): a navigation position error (true - reported "
        "position, a first-order Gauss-Markov walk per ENU axis) and a constant boresight bias on "
        "azimuth and elevation, seeded by --seed and the UAV id; logged in the record's meta.json",
    )
    s.add_argument(
        "--bias-nav-m",
        type=float,
        default=1.5,
        metavar="M",
        help="with --bias on: stationary std of the navigation error per axis, m (default 1.5)",
    )
    s.add_argument(
        "--bias-nav-tau-s",
        type=float,
        default=60.0,
        metavar="S",
        help="with --bias on: time constant of the navigation error walk, s (default 60)",
    )
    s.add_argument(
        "--bias-att-mrad",
        type=float,
        default=1.0,
        metavar="MRAD",
        help="with --bias on: std of the constant azimuth and elevation bias, mrad (default 1)",
    )
    s.add_argument("--pd", type=float, default=1.0, help="detection probability (default 1)")
    s.add_argument(
        "--clutter",
        type=float,
        default=0.0,
        metavar="PER_KM2",
        help="false detections per km^2 of ground in view per scan (default 0)",
    )
    s.add_argument(
        "--max-range", type=float, default=5000.0, metavar="M", help="maximum range, m (default 5000)"
    )
    s.add_argument(
        "--fov",
        type=_pair,
        metavar="AZ,EL",
        help="field of view half-widths about the boresight, degrees (default: all round)",
    )
    s.add_argument(
        "--gimbal",
        default="fixed",
        help="fixed (earth-stabilised, sensor frame NED: the paper's; default), down, "
        "fixed:PITCH_DEG,YAW_DEG[,vehicle|earth], roi (orbit centre), roi:X,Y[,Z], follow:VEHICLE_ID",
    )
    s.add_argument(
        "--detections-clock",
        choices=("unix", "boot"),
        default="unix",
        help="clock of t_s: unix (the vehicle's SYSTEM_TIME clock; default) or boot (time_boot_ms/1000)",
    )
    s.add_argument("--sensor-id", type=int, default=0, help="sensor_id in the batch header (default 0)")
    z = r.add_argument_group("Zenoh (multicast scouting always off)")
    z.add_argument("--swarm", default="groundwatch", help="swarm key segment (default groundwatch)")
    z.add_argument("--zenoh-mode", choices=("peer", "client"), default="peer", help="default peer")
    z.add_argument(
        "--zenoh-listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="listen endpoint, repeatable (default tcp/127.0.0.1:7447 when no endpoint is given)",
    )
    z.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="connect endpoint (a peer or router), repeatable",
    )
    o = r.add_argument_group("output")
    o.add_argument(
        "--record",
        metavar="DIR",
        help="write truth.csv, uav_poses.csv, detections.csv, statustext_uavN.jsonl and meta.json into DIR",
    )
    o.add_argument(
        "--log-level",
        default="WARNING",
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="stderr log level (default WARNING)",
    )

    m = sub.add_parser(
        "sumo-scenario",
        help="make and run a SUMO grid scenario; print its FCD path",
        description="Generate a SUMO grid network (netgenerate), random trips (randomTrips.py) and "
        "run sumo with --fcd-output; needs the sumo extra (eclipse-sumo). Prints the FCD path.",
    )
    m.add_argument(
        "--out", required=True, metavar="DIR", help="directory for the network, routes and fcd.xml"
    )
    m.add_argument("--grid", type=int, default=3, help="junctions per side (default 3)")
    m.add_argument(
        "--block", type=float, default=200.0, metavar="M", help="junction spacing, m (default 200)"
    )
    m.add_argument("--lanes", type=int, default=2, help="lanes each way (default 2)")
    m.add_argument("--vehicles", type=int, default=20, help="number of trips (default 20)")
    m.add_argument("--duration", type=float, default=60.0, metavar="S", help="simulated seconds (default 60)")
    m.add_argument("--step", type=float, default=0.5, metavar="S", help="FCD step, s (default 0.5)")
    m.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    return ap


def run_config_from_args(args: argparse.Namespace):
    """The :class:`sitl.run.RunConfig` of parsed ``run`` arguments (ValueError naming a bad field)."""
    from sitl.run import DEFAULT_ORIGIN, RunConfig

    listen, connect = tuple(args.zenoh_listen), tuple(args.zenoh_connect)
    if args.zenoh_mode == "peer" and not listen and not connect:
        listen = ("tcp/127.0.0.1:7447",)
    zenoh = ZenohSettings(mode=args.zenoh_mode, listen=listen, connect=connect, multicast_scouting=False)
    pose_from = tuple(args.pose_from)
    n = args.uavs if args.uavs is not None else (len(pose_from) if pose_from else 2)
    scenario = args.scenario if args.scenario is not None or args.traffic is not None else "paper"
    origin = args.origin if args.origin is not None else (None if pose_from else DEFAULT_ORIGIN)
    return RunConfig(
        scenario=scenario,
        traffic_path=args.traffic,
        scenario_vehicles=args.vehicles,
        traffic_model=args.traffic_model,
        sumo=_sumo_spec(args),
        traffic_duration_s=args.traffic_duration,
        seed=args.seed,
        traffic_offset_xy_m=args.traffic_offset,
        origin=origin,
        uavs=n,
        flavour=args.flavour,
        frame=args.frame,
        mount=args.mount,
        orbit_centre_xy_m=args.orbit_centre,
        orbit_radius_m=args.orbit_radius,
        orbit_speed_mps=args.orbit_speed,
        base_port=args.base_port,
        udp=not args.no_udp,
        udp_base_port=args.udp_base_port,
        udp_waits_for_tcp=args.udp_waits_for_tcp,
        stream_rate_hz=args.stream_rate,
        pose_from=pose_from,
        pose_from_timeout_s=args.pose_from_timeout,
        speedup=args.speedup,
        duration_s=args.duration,
        rate_hz=args.rate,
        latency_s=args.latency,
        latency_jitter_s=args.latency_jitter,
        noise=args.noise,
        bias=args.bias,
        bias_nav_m=args.bias_nav_m,
        bias_nav_tau_s=args.bias_nav_tau_s,
        bias_att_mrad=args.bias_att_mrad,
        detection_probability=args.pd,
        clutter_per_km2=args.clutter,
        max_range_m=args.max_range,
        fov_half_deg=args.fov,
        gimbal=args.gimbal,
        detections_clock=args.detections_clock,
        sensor_id=args.sensor_id,
        swarm=args.swarm,
        zenoh=zenoh,
        record_dir=args.record,
    )


def _cmd_run(args: argparse.Namespace) -> int:
    from payload.adapters.blas_threads import limit_blas_threads
    from sitl.run import Run

    logging.getLogger("sitl").info("%s", limit_blas_threads())  # no spinning BLAS pool
    try:
        config = run_config_from_args(args)
        run = Run(config)
    except ValueError as exc:
        print(f"groundwatch-sitl run: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum, frame) -> None:
        stop.set()

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            run.start()
        except ValueError as exc:
            print(f"groundwatch-sitl run: {exc}", file=sys.stderr)
            return 2
        except (OSError, TimeoutError, RuntimeError) as exc:
            print(f"groundwatch-sitl run: cannot start: {exc}", file=sys.stderr)
            return 1
        for line in run.endpoint_lines():
            print(line, flush=True)
        print(run.ready_line(), flush=True)
        if not stop.is_set():
            run.run(stop)
        print(f"STOPPED t={run.elapsed_s():.3f} stats={json.dumps(run.stats(), sort_keys=True)}", flush=True)
        return 0
    finally:
        run.stop()
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _cmd_sumo(args: argparse.Namespace) -> int:
    from sitl.traffic.sumo_scenario import SumoError, make_sumo_scenario

    try:
        path = make_sumo_scenario(
            args.out,
            grid=args.grid,
            block_m=args.block,
            lanes=args.lanes,
            vehicles=args.vehicles,
            duration_s=args.duration,
            step_s=args.step,
            seed=args.seed,
        )
    except ValueError as exc:
        print(f"groundwatch-sitl sumo-scenario: {exc}", file=sys.stderr)
        return 2
    except SumoError as exc:
        print(f"groundwatch-sitl sumo-scenario: {exc}", file=sys.stderr)
        return 1
    print(path, flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(join_negative_values(argv, NEGATIVE_VALUE_OPTIONS))
    if args.command == "run":
        logging.basicConfig(
            level=getattr(logging, args.log_level),
            stream=sys.stderr,
            format="%(asctime)s %(name)s %(levelname)s %(message)s",
        )
        return _cmd_run(args)
    return _cmd_sumo(args)


if __name__ == "__main__":
    sys.exit(main())
