"""plant-ecu: the wheel loader (engine, transmission, implement, vehicle) on a CAN bus.

Reads MACHINE_CONTROLS and BJM1, steps the machine model one tick per SIM_TICK period,
and transmits the machine-state frames at the DBC cycle times, followed by SIM_TICK.
In lock-step it waits for the operator's SIM_TICK_ACK before each next tick. A watchdog
puts the machine in its safe state (idle, neutral, brakes on, hydraulics hold) and
reports CONTROLS_LOST in DM1_VEHICLE when the controls stay missing or invalid for longer
than ecu.watchdog_timeout (machine file).

`plant-ecu bench` runs the standard manoeuvres without a bus and prints simulated
against spec values.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
from collections.abc import Sequence
from typing import Any

import can

from bus import contract, ecu, transport
from bus.config import ConfigError
from bus.hub import HubError
from bus.workplace import Workplace, load_values

log = logging.getLogger("plant_ecu")
PROG = "plant-ecu"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n"
        "  plant-ecu --start-hub                       real time on the default hub\n"
        "  plant-ecu --schedule lockstep -i virtual    lock-step (with operator-ecu)\n"
        "  plant-ecu --set lift_control.scale=0.5 --set layout.b=12\n"
        "  plant-ecu bench --json",
    )
    transport.add_bus_arguments(parser)
    parser.add_argument(
        "--machine", metavar="FILE", help="machine file (default: the packaged machine.toml)"
    )
    ecu.add_runtime_arguments(parser, default_schedule=ecu.Mode.REALTIME.value)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    bench = sub.add_parser(
        "bench",
        help="run the spec manoeuvres without a bus; print simulated against spec",
        description="Run the standard manoeuvres (raise, dump, lower, speed per gear, "
        "turning, ...) on the machine model and print simulated values against the "
        "machine file's spec values. No bus.",
    )
    bench.add_argument("--json", action="store_true", help="print JSON instead of a table")
    return parser


def load_config(args: argparse.Namespace) -> tuple[dict[str, Any], Workplace]:
    """Machine values and workplace from the files and the routed ``--set`` items."""
    from plant_ecu.params import load_machine

    site_values = load_values(args.workplace)
    own, site = ecu.split_sets(args.sets, site_values)
    machine = load_machine(args.machine, own)
    return machine, Workplace.from_values(load_values(args.workplace, site))


def run_bench(machine: dict[str, Any], workplace: Workplace, as_json: bool) -> int:
    from plant_ecu import bench

    results = bench.run_bench(machine, workplace)
    if as_json:
        print(json.dumps(bench.results_to_json(results), indent=2))
    else:
        print(bench.format_table(results))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    ecu.configure_logging(args)
    try:
        machine, workplace = load_config(args)
        if args.command == "bench":
            return run_bench(machine, workplace, args.json)
        spec = transport.spec_from_args(args)
        max_ticks = ecu.max_ticks_for(args.duration)
    except (ConfigError, ValueError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2

    from plant_ecu.ecu import PlantApplication

    stop = threading.Event()
    ecu.install_stop_handlers(stop)
    mode = ecu.Mode(args.schedule)

    def make_runner(bus: can.BusABC) -> ecu.EcuRunner:
        app = PlantApplication(machine, workplace, tick_period_s=contract.tick_period_s())
        return ecu.EcuRunner(
            bus,
            app,
            role=ecu.Role.MASTER,
            mode=mode,
            lockstep_timeout_s=args.lockstep_timeout,
            startup_timeout_s=args.peer_timeout,
        )

    try:
        ecu.serve(
            spec,
            make_runner,
            stop,
            max_ticks=max_ticks,
            start_hub=args.start_hub,
            ready_file=args.ready_file,
        )
    except (transport.BusError, HubError, OSError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
