"""loaderbus recover: finalise a truncated or damaged MCAP log (a logger killed before it
closed, a lost disk block): damaged chunks are skipped, everything intact after them kept,
and what was lost is reported by log time.

Rewrites every readable schema, channel, message, attachment and metadata record into a
new file with summary and footer, and reports how many messages it kept.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from bus.mcaplog.recover import RecoveryReport, recover
from dbc import files
from loaderbus.command import OneLineParser, run_command

log = logging.getLogger(__name__)


#: One line for ``loaderbus --help``.
HELP = "rewrite the readable part of a truncated MCAP log into a finalised file"

#: The command's ``--help`` text.
DESCRIPTION = __doc__


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", type=Path, help="the broken .mcap file")
    parser.add_argument("-o", "--output", required=True, type=Path, help="the new .mcap file")
    parser.add_argument(
        "--force", action="store_true", help="replace an existing output (default: refuse)"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="loaderbus recover", description=__doc__)
    add_arguments(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    """Exit code 0 when the output was written; 2 for an input that is no MCAP file.

    A missing or unreadable file raises OSError: ``loaderbus`` reports it in one line.
    """
    files.check_regular(args.input, "MCAP log")
    files.check_output(args.output, [args.input], force=args.force)
    try:
        report = recover(args.input, args.output)
    except ValueError as exc:
        print(f"loaderbus recover: {exc}", file=sys.stderr)
        return 2
    state = "was already complete" if report.complete else f"ended early ({report.error})"
    span = ""
    if report.first_log_time_ns is not None and report.last_log_time_ns is not None:
        span = f", {(report.last_log_time_ns - report.first_log_time_ns) / 1e9:.3f} s of log time"
    print(
        f"recovered {report.messages} messages{span}, {report.channels} channels, "
        f"{report.attachments} attachments, {report.metadata} metadata records "
        f"into {args.output}; the input {state}"
    )
    for line in lost_lines(report):
        print(line)
    return 0


def lost_lines(report: RecoveryReport) -> list[str]:
    """One line per damaged stretch skipped: its size and the log time it covered (s from
    the first message kept)."""
    t0 = report.first_log_time_ns

    def at(ns: int | None, end: str) -> str:
        return end if ns is None or t0 is None else f"{(ns - t0) / 1e9:.3f} s"

    return [
        f"lost {skipped} bytes from {at(before, 'the start')} to {at(after, 'the end')}"
        for before, after, skipped in report.lost
    ]


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    return run_command("loaderbus recover", run, build_parser().parse_args(argv))
