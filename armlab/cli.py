"""The ``armlab`` command line: one parser, subcommands contributed by packages.

Each package that offers commands has a light ``cli`` module (argparse only at
import time; numpy, scipy, fastapi … are imported inside the command) with a
``register(subparsers)`` function. Keeping the heavy imports out of ``register``
keeps ``armlab --help`` and ``armlab modes`` fast.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from armlab import __version__

#: Packages that contribute subcommands, in the order ``--help`` lists them.
COMMAND_MODULES = (
    "armlab.plant_cli",
    "analysis.cli",
    "analysis.identify.cli",
    "controllers.cli",
    "server.cli",
    "drivers.cli",
    "sessions.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="armlab",
        description="Flexible arm and Chula 2 SCARA: models, control, sessions and analysis.",
    )
    parser.add_argument("--version", action="version", version=f"armlab {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        if importlib.util.find_spec(name) is None:
            continue
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from plant.errors import InputError

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"armlab {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
