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
from collections.abc import Sequence
from typing import Any

import can

from bus import ecu, transports
from bus.lifecycle import die_with_parent
from dbc import contract
from dbc.parameters import ConfigError
from dbc.signals import machine_nodes
from dbc.workplace import Workplace, load_values
from loaderbus import daemon
from loaderbus.command import OneLineParser, run_command
from loaderbus.fmu import apps as fmu_apps
from plant_ecu import bench
from plant_ecu.ecu import PlantApplication
from plant_ecu.params import load_machine

log = logging.getLogger("plant_ecu")
PROG = "plant-ecu"


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog=PROG,
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n"
        "  plant-ecu --start-hub                       real time on the default hub\n"
        "  plant-ecu --schedule lockstep -i virtual    lock-step (with operator-ecu)\n"
        "  plant-ecu --set lift_control.scale=0.5 --set layout.b=12\n"
        "  plant-ecu --without TRANSMISSION -i socketcan -c can0   a real TCU on can0\n"
        "  plant-ecu --fmu wheel_loader.fmu --map wheel_loader.toml   a plant FMU instead\n"
        "  plant-ecu bench --json",
    )
    transports.add_bus_arguments(parser)
    parser.add_argument(
        "--machine", metavar="FILE", help="machine file (default: the packaged machine.toml)"
    )
    parser.add_argument(
        "--without",
        action="append",
        default=[],
        metavar="NODE",
        choices=machine_nodes(),
        help="remaining-bus simulation: do not simulate this machine-side node (one of "
        f"{', '.join(machine_nodes())}; repeatable); its frames come from the real ECU on "
        "the bus, and an external TRANSMISSION's selected gear drives the gearbox",
    )
    daemon.add_runtime_arguments(parser, default_schedule=ecu.Mode.REALTIME.value)
    daemon.add_fmu_arguments(parser, "plant")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    bench = sub.add_parser(
        "bench",
        help="run the spec manoeuvres without a bus; print simulated against spec",
        description="Run the standard manoeuvres (raise, dump, lower, speed per gear, "
        "turning, ...) on the machine model and print simulated values against the "
        "machine file's spec values. No bus.",
    )
    bench.add_argument("--json", action="store_true", help="print JSON instead of a table")
    # the configuration options also after the sub-command (plant-ecu bench --set ...)
    daemon.add_set_argument(
        bench, "bench_sets", "override a parameter (repeatable), as before the sub-command"
    )
    bench.add_argument("--machine", default=argparse.SUPPRESS, metavar="FILE", help="machine file")
    bench.add_argument(
        "--workplace", default=argparse.SUPPRESS, metavar="FILE", help="workplace file"
    )
    return parser


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse the command line; ``--set`` items before and after ``bench`` are merged."""
    args = build_parser().parse_args(argv)
    args.sets = [*args.sets, *getattr(args, "bench_sets", [])]
    return args


def plant_values(
    machine_path: str | None, workplace_path: str | None, sets: Sequence[str]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The plain machine and workplace values plant-ecu runs with: the files (default:
    the packaged ones) and the routed ``--set`` items, checked."""
    own, site = daemon.split_sets(sets, load_values(workplace_path))
    return load_machine(machine_path, own), load_values(workplace_path, site)


def load_config(args: argparse.Namespace) -> tuple[dict[str, Any], Workplace]:
    """Machine values and workplace from the files and the routed ``--set`` items."""
    machine, site = plant_values(args.machine, args.workplace, args.sets)
    return machine, Workplace.from_values(site)


def run_bench(machine: dict[str, Any], workplace: Workplace, as_json: bool) -> int:
    results = bench.run_bench(machine, workplace)
    text = json.dumps(bench.results_to_json(results), indent=2) if as_json else None
    print(text if text is not None else bench.format_table(results), flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    die_with_parent()  # started by loaderbus run: die with it
    args = parse_args(argv)
    daemon.configure_logging(args)
    return run_command(PROG, run, args)


def run(args: argparse.Namespace) -> int:
    try:
        machine, workplace = load_config(args)
        if args.command == "bench":
            return run_bench(machine, workplace, args.json)
        daemon.check_fmu_arguments(args)
        if args.fmu and args.without:
            raise ConfigError("--without works with the built-in plant, not with --fmu")
        spec = transports.spec_from_args(args)
        max_ticks = ecu.max_ticks_for(args.duration)
        key = daemon.secoc_key(args)
    except ValueError as e:
        raise e if isinstance(e, ConfigError) else ConfigError(str(e)) from e
    mode = ecu.Mode(args.schedule)
    # an FMU and its mapping are checked, and the FMU started, before any bus is opened
    fmu_app = fmu_apps.plant_from_files(args.fmu, args.map, machine) if args.fmu else None

    def make_runner(bus: can.BusABC) -> ecu.EcuRunner:
        app = fmu_app or PlantApplication(
            machine, workplace, tick_period_s=contract.tick_period_s(), external=args.without
        )
        return ecu.EcuRunner(
            bus,
            app,
            role=ecu.Role.MASTER,
            mode=mode,
            lockstep_timeout_s=args.lockstep_timeout,
            startup_timeout_s=args.peer_timeout,
            secoc_key=key,
        )

    try:
        return daemon.run_daemon(
            PROG, args, spec, make_runner, sends="the machine's frames", max_ticks=max_ticks
        )
    finally:
        if fmu_app is not None:
            fmu_app.close()


if __name__ == "__main__":
    sys.exit(main())
