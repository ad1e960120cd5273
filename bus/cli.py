"""``loaderbus``: the umbrella for the bus tools.

Sub-commands are discovered from :mod:`bus.commands`: every module there that defines
``add_parser(subparsers)`` (registering its parser with ``set_defaults(func=...)``) is a
sub-command, so adding a command is adding a file. ``func(args)`` returns the exit code.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

import bus.commands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="loaderbus",
        description="Wheel loader CAN bus tools: the DBC contract, the bus hub, self-test, "
        "loading sessions, logging, replay and views.",
    )
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    subparsers = parser.add_subparsers(title="commands", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(bus.commands.__path__), key=lambda i: i.name):
        module = importlib.import_module(f"bus.commands.{info.name}")
        add = getattr(module, "add_parser", None)
        if add is not None:
            add(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(
        level=level, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s"
    )
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
