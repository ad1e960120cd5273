"""``loaderbus``: the umbrella for the bus tools.

Sub-commands are the modules of :mod:`loaderbus.commands` (adding a command is adding a
file): each defines ``HELP`` (one line for ``loaderbus --help``), optionally
``DESCRIPTION`` (its own ``--help`` text; default: the module docstring) and
``FORMATTER``, ``add_arguments(parser)`` and ``run(args) -> int`` (the exit code). The
list is read from the modules' source without importing them, and only the chosen
command's module is imported (a registry with lazy imports, as python-can's interfaces),
so ``loaderbus --help`` and light commands start fast.

Every command runs through :func:`loaderbus.command.run_command`: bad input is one line
on stderr and exit code 2, never a traceback (a missing or unreadable file, a file that is
not an MCAP log give ``loaderbus CMD: WHAT PATH``); a lost link is one line and exit 1
(:mod:`dbc.errors` has the whole map). A closed stdout (``loaderbus dbc --json | head -1``)
ends the command quietly.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import logging
import pkgutil
import sys
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from types import ModuleType

import loaderbus.commands
from bus.lifecycle import die_with_parent
from loaderbus.command import OneLineParser, run_command

PACKAGE = loaderbus.commands.__name__


@lru_cache(maxsize=1)
def commands() -> dict[str, str]:
    """Command name -> its one-line ``HELP``, read from the sources (nothing imported)."""
    out: dict[str, str] = {}
    for info in sorted(pkgutil.iter_modules(loaderbus.commands.__path__), key=lambda i: i.name):
        spec = importlib.util.find_spec(f"{PACKAGE}.{info.name}")
        if spec is None or spec.origin is None:
            continue
        tree = ast.parse(Path(spec.origin).read_text(encoding="utf-8"))
        for node in tree.body:
            if (
                isinstance(node, ast.Assign)
                and any(isinstance(t, ast.Name) and t.id == "HELP" for t in node.targets)
                and isinstance(node.value, ast.Constant | ast.JoinedStr | ast.BinOp)
            ):
                out[info.name] = str(ast.literal_eval(node.value))
    return out


def command_parser(name: str, module: ModuleType) -> argparse.ArgumentParser:
    """The full parser of one command (``loaderbus NAME ...``)."""
    parser = OneLineParser(
        prog=f"loaderbus {name}",
        description=getattr(module, "DESCRIPTION", None) or module.__doc__,
        formatter_class=getattr(module, "FORMATTER", argparse.HelpFormatter),
    )
    module.add_arguments(parser)
    return parser


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser: global options and one placeholder per command."""
    parser = OneLineParser(
        prog="loaderbus",
        description="Wheel loader CAN bus tools: the DBC contract, the bus hub, self-test, "
        "loading sessions, logging, replay and views. `loaderbus COMMAND --help` for one.",
    )
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    subparsers = parser.add_subparsers(title="commands", metavar="COMMAND", dest="command")
    for name, summary in commands().items():
        subparsers.add_parser(name, help=summary, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    die_with_parent()  # started by loaderbus run (or another loaderbus process): die with it
    argv = list(sys.argv[1:] if argv is None else argv)
    top, rest = build_parser().parse_known_args(argv)
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(top.verbose, 2)]
    logging.basicConfig(
        level=level, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s"
    )
    if top.command is None:
        build_parser().print_help()
        return 2
    module = importlib.import_module(f"{PACKAGE}.{top.command}")
    args = command_parser(top.command, module).parse_args(rest)
    args.command = top.command
    args.verbose = top.verbose
    return run_command(f"loaderbus {top.command}", module.run, args)


if __name__ == "__main__":
    sys.exit(main())
