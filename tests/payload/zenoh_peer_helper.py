"""A second (or third) Zenoh process for tests/payload/test_zenoh_bus.py. Not a test module.

Roles:

- ``router``: a zenoh-python session in router mode listening on ``--listen`` (stands in for zenohd).
- ``echo``: a peer or client that declares a liveliness token on ``--alive``, subscribes to
  ``--sub``, decodes every sample with payload.wire and publishes the canonical re-encoding on
  ``--pub``, or the refusal's reason code (UTF-8) on ``--refused``.

Prints ``READY <zid>`` on stdout once serving (for ``echo``: once a subscriber matches ``--pub``
and ``--refused``, so the test's first message can be answered), then runs until stdin closes or
it is killed. Exit code 3: readiness not reached within ``--timeout``.
"""

from __future__ import annotations

import argparse
import sys
import threading

from payload import wire
from payload.adapters.zenoh_bus import Bus, ZenohSettings


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=("router", "echo"))
    ap.add_argument("--mode", default="peer")
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--sub")
    ap.add_argument("--pub")
    ap.add_argument("--refused")
    ap.add_argument("--alive")
    ap.add_argument("--timeout", type=float, default=20.0)
    args = ap.parse_args(argv)

    mode = "router" if args.role == "router" else args.mode
    settings = ZenohSettings(
        mode=mode,
        listen=tuple(args.listen),
        connect=tuple(args.connect),
        multicast_scouting=False,
        gossip_scouting=False,
    )
    stdin_closed = threading.Event()

    def watch_stdin() -> None:
        sys.stdin.read()
        stdin_closed.set()

    threading.Thread(target=watch_stdin, daemon=True).start()
    with Bus(settings) as bus:
        if args.role == "router":
            print(f"READY {bus.zid()}", flush=True)
            stdin_closed.wait()
            return 0
        rx = bus.subscribe(args.sub)
        bus.declare_alive(args.alive)
        for key in (args.pub, args.refused):
            if not bus.wait_for_subscribers(key, args.timeout):
                print(f"TIMEOUT no subscriber on {key}", flush=True)
                return 3
        refusals = wire.Refusals()
        print(f"READY {bus.zid()}", flush=True)
        while not stdin_closed.is_set():
            bus.wait(0.2)
            for sample in rx.drain():
                print(f"got {len(sample.payload)} bytes on {sample.key}", file=sys.stderr, flush=True)
                try:
                    msg = wire.decode(sample.payload)
                except wire.WireError as err:
                    bus.publish(args.refused, refusals.note(err).encode())
                    continue
                bus.publish(args.pub, wire.encode(msg))
    return 0


if __name__ == "__main__":
    sys.exit(main())
