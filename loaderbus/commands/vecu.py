"""``loaderbus vecu LIB.so --node NAME``: host-compiled ECU firmware as one node on a bus."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from bus.transports import (
    add_bus_arguments,
    add_interlock_argument,
    check_interlock,
    close_bus,
    open_bus,
    spec_from_args,
    start_server,
)
from dbc import contract
from dbc.errors import BadInput
from loaderbus.command import stop_on_signals
from loaderbus.firmware.vecu import Firmware, VirtualEcu

log = logging.getLogger(__name__)

#: One line for ``loaderbus --help``.
HELP = "run ECU firmware built for this machine (a shared library) as one node on a bus"

#: The command's ``--help`` text.
DESCRIPTION = (
    "Load firmware compiled as a shared library behind the virtual ECU interface "
    "(loaderbus_vecu.h: init, receive a frame, step by milliseconds, send through a "
    "callback; `loaderbus firmware -o DIR` writes it with the DBC's generated code) and run "
    "it as NODE: every frame on the bus goes to it, its frames go onto the bus if the DBC "
    "gives them to NODE. In lock-step it steps one tick per SIM_TICK and the host answers "
    "SIM_TICK_ACK; in real time it steps on the wall clock."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("library", type=Path, help="the firmware (a .so built for this machine)")
    parser.add_argument(
        "--node",
        default="OPERATOR",
        help="the DBC node the firmware is (default: OPERATOR)",
    )
    parser.add_argument(
        "--schedule",
        choices=["realtime", "lockstep"],
        default="realtime",
        help="realtime: step on the wall clock; lockstep: one tick per SIM_TICK, answered "
        "with SIM_TICK_ACK (start it before the plant; default: realtime)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=0.0,
        metavar="S",
        help="stop after S simulated seconds (0: until stopped; default 0)",
    )
    parser.add_argument(
        "--start-hub",
        action="store_true",
        help="start the bus's server if none serves it (stopped at exit)",
    )
    parser.add_argument(
        "--ready-file", metavar="PATH", help="create PATH once the bus is open and the firmware up"
    )
    add_bus_arguments(parser)
    add_interlock_argument(parser)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="loaderbus vecu", description=DESCRIPTION)
    add_arguments(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    if not args.duration >= 0.0 or args.duration == float("inf"):
        raise BadInput(f"--duration {args.duration}: a finite number of seconds >= 0")
    spec = spec_from_args(args)
    check_interlock(spec, args.physical_bus, f"the {args.node} node's frames")
    firmware = Firmware(args.library)
    period = contract.tick_period_s()
    with stop_on_signals() as stop:
        server = start_server(spec) if args.start_hub else None
        bus = None
        try:
            bus = open_bus(spec)
            ecu = VirtualEcu(firmware, bus, args.node)
            if args.ready_file:
                Path(args.ready_file).touch()
            duration = args.duration or None
            if args.schedule == "lockstep":
                max_ticks = None if duration is None else round(duration / period)
                stats = ecu.run_lockstep(stop, max_ticks)
            else:
                stats = ecu.run_realtime(stop, duration)
        finally:
            close_bus(bus)
            if server is not None:
                server.stop()
    refused = sum(ecu.refused.values())
    print(
        f"loaderbus vecu: {args.library.name} as {args.node}: {stats.ticks} ticks, "
        f"{stats.received} frames in, {stats.sent} out"
        + (f", {refused} refused (not {args.node}'s)" if refused else ""),
        file=sys.stderr,
    )
    return 0  # a service: a signal is a clean stop, as for the Python ECUs
