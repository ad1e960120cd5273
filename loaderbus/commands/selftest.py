"""``loaderbus selftest``: every DBC message through the codec between two processes."""

from __future__ import annotations

import argparse
import sys

from bus.transports import (
    BusError,
    add_bus_arguments,
    add_interlock_argument,
    check_interlock,
    spec_from_args,
)
from loaderbus.command import OneLineParser
from loaderbus.selftest import (
    DEFAULT_PINGS,
    DEFAULT_ROUNDS,
    DEFAULT_TIMEOUT_S,
    SelftestError,
    run_selftest,
)

#: One line for ``loaderbus --help``.
HELP = "check the bus: two processes exchange every DBC message, measure round trips"

#: The command's ``--help`` text.
DESCRIPTION = (
    "Start a hub if needed, start an echo process, exchange every DBC "
    "message through the codec in both directions (minimum, maximum and pseudo-random "
    "values, checked exactly), then measure SIM_TICK -> SIM_TICK_ACK round trips. "
    "Exit 0 when everything matched. Run it on a quiet bus."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    add_interlock_argument(parser)
    parser.add_argument(
        "-n",
        "--pings",
        type=int,
        default=DEFAULT_PINGS,
        help=f"round trips to measure (default: {DEFAULT_PINGS})",
    )
    parser.add_argument(
        "--rounds",
        type=int,
        default=DEFAULT_ROUNDS,
        help=f"exchange rounds of every message, >= 2 (default: {DEFAULT_ROUNDS})",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        help=f"seconds to wait for any answer (default: {DEFAULT_TIMEOUT_S:g})",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="loaderbus selftest", description=__doc__)
    add_arguments(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    if args.pings < 1:
        print("loaderbus selftest: --pings must be >= 1", file=sys.stderr)
        return 2
    spec = spec_from_args(args)
    check_interlock(spec, args.physical_bus, "every message of the DBC")
    try:
        print(f"bus: {spec.describe()} (interface from {spec.source})")
        result = run_selftest(
            spec,
            pings=args.pings,
            rounds=args.rounds,
            timeout=args.timeout,
            progress=lambda text: print(f"  {text}", flush=True),
        )
    except (SelftestError, BusError, ValueError) as exc:
        print(f"loaderbus selftest: FAILED: {exc}", file=sys.stderr)
        return 1
    print(
        f"  sent {len(result.messages_sent)} messages x {result.rounds} rounds, "
        f"received {len(result.messages_received)} x {result.rounds}, all values exact"
    )
    p = result.percentiles()
    print(
        f"round trip over {len(result.rtt_us)} pings (µs): p50 {p['p50']:.0f}  "
        f"p90 {p['p90']:.0f}  p99 {p['p99']:.0f}  max {p['max']:.0f}"
    )
    print("selftest OK")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
