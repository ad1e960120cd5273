"""``loaderbus firmware -o DIR``: the C kit for ECU firmware, generated from the DBC."""

from __future__ import annotations

import argparse
from pathlib import Path

from loaderbus.firmware import kit

#: One line for ``loaderbus --help``.
HELP = "write the C kit for ECU firmware from the DBC (and build the example operator)"

#: The command's ``--help`` text.
DESCRIPTION = (
    "Write into DIR: the DBC's pack/unpack code (cantools, with --use-round), "
    "wheel_loader_kit.h (E2E data ids, cycle times, the bits no signal uses, sent as 1), the "
    "E2E Profile 1 CRC and counter helper, the virtual ECU interface loaderbus_vecu.h and an "
    "example OPERATOR firmware. --build compiles the example with gcc into "
    "DIR/example_operator.so, to run with `loaderbus vecu`."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="DIR")
    parser.add_argument("--build", action="store_true", help="also build the example (needs gcc)")


def run(args: argparse.Namespace) -> int:
    if args.output.exists() and not args.output.is_dir():
        raise NotADirectoryError(f"{args.output}: not a directory")
    for path in kit.write_kit(args.output):
        print(path)
    if args.build:
        print(kit.build_example(args.output))
    return 0
