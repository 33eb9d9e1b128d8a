"""A publishing Zenoh process for tests/payload/test_zenoh_tls.py (a peer, or a rogue). Not a test module.

Connects to ``--connect`` with the TLS identity given (``--ca``/``--cert``/``--key``; none: no client
certificate), waits until a subscriber matches each ``--put KEY=TEXT`` key, then puts them in order
(one session, one priority: they arrive in that order or not at all) and prints ``SENT``.
Prints ``OPENFAIL <reason>`` (exit 4) if the session cannot open, ``NOMATCH <key>`` (exit 3) if no
subscriber matches within ``--timeout``. Then waits for stdin to close, so the link stays up while
the test reads.
"""

from __future__ import annotations

import argparse
import json
import sys

from payload.adapters.zenoh_acl import swarm_access_control
from payload.adapters.zenoh_bus import Bus, BusError, TlsSettings, ZenohSettings


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mode", default="peer")
    ap.add_argument("--connect", required=True)
    ap.add_argument("--ca")
    ap.add_argument("--cert")
    ap.add_argument("--key")
    ap.add_argument("--put", action="append", default=[])
    ap.add_argument("--timeout", type=float, default=10.0)
    ap.add_argument("--acl", help="load the access control of this swarm (uav1..uav64, groundlink)")
    args = ap.parse_args(argv)
    if args.cert:
        tls, extra = TlsSettings(args.ca, args.cert, args.key), {}
        if args.acl:
            extra = {"access_control": swarm_access_control(args.acl, range(1, 65))}
    else:  # no certificate of our own: trust the CA, offer nothing
        tls, extra = None, {"transport/link/tls/root_ca_certificate": args.ca}
    settings = ZenohSettings(
        mode=args.mode, connect=(args.connect,), multicast_scouting=False, gossip_scouting=False,
        tls=tls, extra=extra,
    )
    bus = Bus(settings)
    try:
        bus.open()
    except BusError as exc:
        print(f"OPENFAIL {json.dumps(str(exc)[:200])}", flush=True)
        return 4
    try:
        puts = [p.split("=", 1) for p in args.put]
        for key, _ in puts:
            if not bus.wait_for_subscribers(key, args.timeout):
                print(f"NOMATCH {key}", flush=True)
                return 3
        for key, text in puts:
            bus.publish(key, text.encode())
        print("SENT", flush=True)
        sys.stdin.read()
    finally:
        bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
