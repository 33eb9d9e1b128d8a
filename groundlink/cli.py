"""``groundwatch-groundlink``: the ground station's command line (DESIGN.md "Contracts").

Subcommands:

- ``run [ARGS...]``      the ground link process: ``groundlink.app.main(ARGS) -> int``.
- ``classify [ARGS...]`` the offline chain: ``groundlink.classify.main(ARGS) -> int``
  (``--input TRACKS.csv --output MODES.csv --alerts ALERTS.jsonl``).
- ``console --mavlink URL [--plain] ...`` the alert console (groundlink.console).
- ``report DB --out DIR`` the record's PNGs (groundlink.report).
- ``export DB --mcap OUT.mcap`` the record as MCAP for Foxglove (groundlink.adapters.mcap_export).

``run`` and ``classify`` import their module only when used; if it is missing the command says so and
exits 2. Exit codes: 0 success, 1 failure at run time, 2 bad usage or input.
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["main"]

_DELEGATED = {"run": "groundlink.app", "classify": "groundlink.classify"}


def _delegate(command: str, argv: list[str]) -> int:
    module_name = _DELEGATED[command]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        print(f"groundwatch-groundlink {command}: {module_name} is not installed in this build "
              f"(module {module_name!r} not found)", file=sys.stderr)
        return 2
    entry = getattr(module, "main", None)
    if not callable(entry):
        print(f"groundwatch-groundlink {command}: {module_name} has no main(argv) function", file=sys.stderr)
        return 2
    return int(entry(argv) or 0)


def build_parser() -> argparse.ArgumentParser:
    from groundlink import console, report

    p = argparse.ArgumentParser(prog="groundwatch-groundlink",
                                description="groundwatch ground station: ground link, console, report")
    sub = p.add_subparsers(dest="command", required=True, metavar="{run,classify,console,report,export}")
    for name, what in (("run", "the ground link process (groundlink.app)"),
                       ("classify", "the offline recognition chain on a tracks CSV (groundlink.classify)")):
        sp = sub.add_parser(name, help=what, add_help=False)
        sp.add_argument("args", nargs=argparse.REMAINDER)
    console.build_parser(sub.add_parser("console", help="the alert console (listens like a GCS)",
                                        description=console.__doc__.split("\n")[0]))
    report.build_parser(sub.add_parser("report", help="PNGs of a record for the commander",
                                       description=report.__doc__.split("\n")[0]))
    from groundlink.adapters import mcap_export

    mcap_export.build_parser(sub.add_parser("export", help="the record as MCAP for Foxglove",
                                            description=mcap_export.__doc__.split("\n")[0]))
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in _DELEGATED:  # their own parsers take every argument, --help included
        return _delegate(argv[0], argv[1:])
    args = build_parser().parse_args(argv)
    if args.command == "console":
        from groundlink import console

        return console.main(parsed=args)
    if args.command == "export":
        from groundlink.adapters import mcap_export

        return mcap_export.main(parsed=args)
    from groundlink import report

    return report.main(parsed=args)


if __name__ == "__main__":
    raise SystemExit(main())
