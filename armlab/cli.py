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
    parser.add_argument("--debug", action="store_true",
                        help="on an error, print the traceback too (also accepted after the command)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        if importlib.util.find_spec(name) is None:
            continue
        importlib.import_module(name).register(sub)
    return parser


def one_line(exc: BaseException) -> str:
    """An exception as one line: the message's first line, with the type when the message alone is unclear."""
    from plant.errors import InputError

    text = " ".join(str(exc).split()) if isinstance(exc, InputError) else str(exc).strip().splitlines()
    if isinstance(exc, InputError):
        return text
    first = text[0] if text else ""
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    """Run one command. Every failure is one line on stderr (what failed, the value, what to do)
    and exit status 2 (bad input) or 1 (anything else); ``--debug`` adds the traceback."""
    from plant.errors import InputError

    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv[: argv.index("--")] if "--" in argv else "--debug" in argv
    if debug:   # accepted anywhere, so it can be added to the end of a failing command line
        argv = [a for a in argv if a != "--debug"]
    parser = build_parser()
    args = parser.parse_args(argv)
    args.debug = debug
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (InputError, MemoryError, Exception) as exc:   # noqa: B014 - listed for the reader
        if debug:
            import traceback

            traceback.print_exc()
        hint = "" if debug else " (run with --debug for the traceback)"
        if isinstance(exc, InputError):
            print(f"armlab {args.command}: error: {one_line(exc)}", file=sys.stderr)
            return 2
        if isinstance(exc, MemoryError):
            print(f"armlab {args.command}: error: out of memory{hint}", file=sys.stderr)
            return 1
        print(f"armlab {args.command}: error: {one_line(exc)}{hint}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
