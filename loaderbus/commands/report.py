"""``loaderbus report FILE.mcap [FILE2.mcap ...] -o DIR``: the paper's figures as PNGs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bus.mcaplog.reader import load_log
from dbc import files
from dbc.errors import BadInput
from loaderbus.command import OneLineParser, add_trust_dbc_argument, trusted_dbc
from loaderbus.viz.figures import report_paths, write_report

#: One line for ``loaderbus --help``.
HELP = "render the paper's figures (Fig. 13, 14, 5; overlays for several runs) as PNGs"

#: The command's ``--help`` text.
DESCRIPTION = (
    "Fig. 13 (controls with phase), Fig. 14 (location plot and harmony "
    "diagram) and Fig. 5 (bucket height over angle) per log; with several logs also "
    "overlay figures comparing the runs (as the paper's Fig. 15-17)."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", type=Path, nargs="+", help="loaderbus MCAP logs")
    parser.add_argument("-o", "--out", type=Path, default=Path("report"), help="output folder")
    parser.add_argument(
        "--names",
        type=run_names,
        default=None,
        metavar="A,B,...",
        help="comma-separated run names, one per log in order: the overlay legends and the "
        "per-run file names (fig13_controls_<name>.png); default run 1, run 2, ...",
    )
    parser.add_argument(
        "--cycle",
        type=int,
        default=None,
        metavar="N",
        help="draw cycle N only (summary.json's cycle index, from 0); Fig. 14's theoretical "
        "path is then that pass's (its aim point); default: the whole log",
    )
    parser.add_argument(
        "--force", action="store_true", help="replace figures that exist (default: refuse)"
    )
    add_trust_dbc_argument(parser)


def run_names(text: str) -> list[str]:
    """``--names`` as a list: comma-separated, blanks around each name removed."""
    names = [n.strip() for n in text.split(",")]
    if not all(names):
        raise argparse.ArgumentTypeError(f"empty run name in {text!r}")
    return names


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="loaderbus report")
    add_arguments(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    if args.names is not None and len(args.names) != len(args.logs):
        print(
            f"loaderbus report: --names gives {len(args.names)} names for {len(args.logs)} logs",
            file=sys.stderr,
        )
        return 2
    if args.out.exists() and not args.out.is_dir():
        raise BadInput(f"the output folder {args.out} is a file")
    for path in report_paths(len(args.logs), args.out, args.names) if args.out.is_dir() else []:
        files.check_output(path, args.logs, force=args.force, what="figure")
    trust = trusted_dbc(args)
    logs = [load_log(p, trust_dbc=trust) for p in args.logs]
    try:
        paths = write_report(logs, args.out, names=args.names, cycle=args.cycle)
    except ValueError as e:  # a cycle the log does not have
        print(f"loaderbus report: {e}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(build_parser().parse_args(argv))
