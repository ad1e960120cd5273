"""``loaderbus conformance``: check the ECU on the bus against the DBC contract.

Plays the peer of the role under test (``--role plant``: the operator's controls;
``--role operator``: a standing machine's state) through a short script and prints one
PASS/FAIL line per check: every message at its DBC cycle time, CRCs, alive counters,
frame lengths, values in range, the address claim of each node, and plausible responses
(a plant: throttle raises engine speed, the lift lever raises the bucket, withdrawn
controls bring CONTROLS_LOST within the documented time and it clears; an operator: a
standing machine gets throttle, withdrawn machine state gets the brakes and
MACHINE_STATE_LOST). Exit 0 only when every check passes, 1 when one fails.
A lock-step ECU is driven tick by tick (its SIM_TICK answered); a real-time one in real
time (about 11 s for a plant, 6 s for an operator).
"""

from __future__ import annotations

import argparse
import json

from bus.transports import (
    add_bus_arguments,
    add_interlock_argument,
    check_interlock,
    close_bus,
    open_bus,
    spec_from_args,
)
from dbc.errors import BadInput
from loaderbus.command import OneLineParser
from loaderbus.conformance import ROLES, run_operator_checks, run_plant_checks

#: One line for ``loaderbus --help``.
HELP = "check the plant or operator ECU on the bus against the DBC (pass/fail per check)"

#: The command's ``--help`` text.
DESCRIPTION = __doc__


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--role", choices=ROLES, required=True, help="what the ECU on the bus is")
    parser.add_argument("--json", action="store_true", help="the report as JSON (for CI)")
    parser.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="stretch the script's steps by this factor (default 1; more for a slow ECU)",
    )
    add_interlock_argument(parser)
    add_bus_arguments(parser)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="loaderbus conformance", description=__doc__)
    add_arguments(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    if not 0.2 <= args.scale <= 20.0:
        raise BadInput(f"--scale {args.scale:g}: between 0.2 and 20")
    spec = spec_from_args(args)
    sends = "machine controls" if args.role == "plant" else "machine state frames"
    check_interlock(spec, args.physical_bus, sends)
    bus = open_bus(spec)
    try:
        checks = run_plant_checks if args.role == "plant" else run_operator_checks
        report = checks(bus, scale=args.scale)
    finally:
        close_bus(bus)
    print(json.dumps(report.to_dict(), indent=2) if args.json else report.text())
    return 0 if report.passed else 1
