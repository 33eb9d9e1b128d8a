"""``groundwatch-payload``: the onboard process's command line.

    groundwatch-payload --config /etc/groundwatch/payload.toml [flags]

Flags override the file's fields (systemd/payload.example.toml documents them all):
``--uav-id N``, ``--swarm NAME``, ``--mavlink URL``, ``--zenoh-mode peer|client|router``,
``--zenoh-listen EP`` and ``--zenoh-connect EP`` (repeatable; replace the file's lists),
``--origin LAT,LON,ALT``, ``--log-level``, ``--state-directory DIR``, ``--status-interval S``, and
``--set SECTION.FIELD=VALUE`` for any field (VALUE in TOML: ``--set tracker.sigma_m=1.5``,
``--set pose.mount='"earth"'``, a bare word is taken as a string). ``--check`` validates and exits.

Exit status: 0 after a clean stop (SIGTERM, SIGINT) or a good ``--check``; 2 a refused configuration
(the message names the field, the value and the reason); 1 a start-up failure (systemd restarts).
"""

from __future__ import annotations

import argparse
import signal
import sys
from typing import Any

from payload.cli_args import join_negative_values
from payload.config import ConfigError, load_config, set_flag_overrides
from payload.logs import setup_logging

EXIT_OK, EXIT_FAILURE, EXIT_CONFIG = 0, 1, 2
# options whose value may start with a minus sign (a southern or western origin, as written)
NEGATIVE_VALUE_OPTIONS = ("--origin",)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="groundwatch-payload",
        description="groundwatch onboard payload: autopilot pose, detections to tracks, swarm fusion.",
    )
    ap.add_argument("--config", metavar="FILE", help="TOML configuration (systemd/payload.example.toml)")
    ap.add_argument("--uav-id", type=int, metavar="N", help="uav.id, 1..64")
    ap.add_argument("--swarm", metavar="NAME", help="uav.swarm")
    ap.add_argument("--mavlink", metavar="URL", help="mavlink.url, e.g. udpin:127.0.0.1:14550")
    ap.add_argument("--zenoh-mode", choices=("peer", "client", "router"), help="zenoh.mode")
    ap.add_argument("--zenoh-listen", action="append", metavar="EP", help="zenoh.listen endpoint (repeat)")
    ap.add_argument("--zenoh-connect", action="append", metavar="EP", help="zenoh.connect endpoint (repeat)")
    ap.add_argument("--origin", metavar="LAT,LON,ALT", help="origin.lat_deg, lon_deg, alt_m")
    ap.add_argument("--log-level", choices=("debug", "info", "warning", "error"), help="process.log_level")
    ap.add_argument("--state-directory", metavar="DIR", help="process.state_directory ('' for none)")
    ap.add_argument("--status-interval", type=float, metavar="S", help="process.status_interval_s")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="any field, VALUE in TOML syntax (repeat)")
    ap.add_argument("--check", action="store_true", help="validate the configuration and exit")
    return ap


def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """``{"section.field": value}`` from the parsed flags (ConfigError for a malformed one)."""
    out = set_flag_overrides(args.set)
    simple = {
        "uav.id": args.uav_id,
        "uav.swarm": args.swarm,
        "mavlink.url": args.mavlink,
        "zenoh.mode": args.zenoh_mode,
        "zenoh.listen": args.zenoh_listen,
        "zenoh.connect": args.zenoh_connect,
        "process.log_level": args.log_level,
        "process.state_directory": args.state_directory,
        "process.status_interval_s": args.status_interval,
    }
    out.update({k: v for k, v in simple.items() if v is not None})
    if args.origin is not None:
        parts = args.origin.split(",")
        try:
            lat, lon, alt = (float(p) for p in parts)
        except ValueError:
            why = "must be LAT,LON,ALT (degrees, degrees, metres)"
            raise ConfigError("--origin", args.origin, why) from None
        out.update({"origin.lat_deg": lat, "origin.lon_deg": lon, "origin.alt_m": alt})
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the payload (module doc); returns the exit status."""
    argv = sys.argv[1:] if argv is None else argv
    args = _parser().parse_args(join_negative_values(argv, NEGATIVE_VALUE_OPTIONS))
    try:
        config = load_config(args.config, overrides_from_args(args))
        road_map = config.map.load(config.origin)  # read, placed and checked now: refused at start
    except ConfigError as err:
        print(f"groundwatch-payload: configuration refused: {err}", file=sys.stderr, flush=True)
        return EXIT_CONFIG
    if args.check:
        print(f"groundwatch-payload: configuration good (uav {config.uav.id}, swarm {config.uav.swarm})")
        return EXIT_OK
    log = setup_logging(config.process.log_level)
    from payload.app import PayloadApp  # after logging, so that start-up messages are formatted

    app = PayloadApp(config, logger=log)
    app.road_map = road_map
    if road_map is not None:
        log.info("%s", road_map.describe())
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, app.request_stop)
    log.info("groundwatch-payload starting: uav %d, swarm %s, config %s", config.uav.id, config.uav.swarm,
             args.config or "(flags only)")
    code = app.run()
    return EXIT_OK if code == 0 else EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
