"""operator-ecu: the human operator (R. Filla's event-driven operator model) on a CAN bus.

Reads the machine-state frames, runs the operator's phase state machine, and transmits
MACHINE_CONTROLS, BJM1, OPERATOR_STATUS and DM1_OPERATOR at the DBC cycle times. In
lock-step it acts on every SIM_TICK and answers SIM_TICK_ACK. Until the machine's first
state, and whenever it is missing or invalid, it commands neutral, brakes and no
throttle and waits (WAITING_FOR_MACHINE); a state that was there and went missing is
reported as MACHINE_STATE_LOST in DM1_OPERATOR.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from typing import Any

import can

from bus import ecu, transports
from bus.lifecycle import die_with_parent
from dbc.parameters import ConfigError
from dbc.workplace import Workplace, load_values
from loaderbus import daemon
from loaderbus.command import OneLineParser, run_command
from loaderbus.fmu import apps as fmu_apps
from operator_ecu.ecu import OperatorApplication
from operator_ecu.params import load_operator

log = logging.getLogger("operator_ecu")
PROG = "operator-ecu"


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog=PROG,
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n"
        "  operator-ecu --start-hub                          real time on the default hub\n"
        "  operator-ecu --schedule lockstep --cycles 4       four loading cycles, then exit\n"
        "  operator-ecu --set layout.b=12 --operator my_operator.toml\n"
        "  operator-ecu --fmu operator.fmu                    an operator FMU instead",
    )
    transports.add_bus_arguments(parser)
    parser.add_argument(
        "--operator", metavar="FILE", help="operator file (default: the packaged operator.toml)"
    )
    parser.add_argument(
        "--cycles",
        type=int,
        default=0,
        metavar="N",
        help="exit 0 after N completed loading cycles (the final OPERATOR_STATUS is sent); "
        "0 = run until stopped (default)",
    )
    daemon.add_runtime_arguments(parser, default_schedule=ecu.Mode.REALTIME.value)
    daemon.add_fmu_arguments(parser, "operator")
    return parser


def load_config(args: argparse.Namespace) -> tuple[dict[str, Any], Workplace]:
    """Operator values and workplace from the files and the routed ``--set`` items."""
    site_values = load_values(args.workplace)
    own, site = daemon.split_sets(args.sets, site_values)
    params = load_operator(args.operator, own)
    return params, Workplace.from_values(load_values(args.workplace, site))


def main(argv: Sequence[str] | None = None) -> int:
    die_with_parent()  # started by loaderbus run: die with it
    args = build_parser().parse_args(argv)
    daemon.configure_logging(args)
    return run_command(PROG, run, args)


def run(args: argparse.Namespace) -> int:
    try:
        params, workplace = load_config(args)
        if args.cycles < 0:
            raise ConfigError(f"--cycles {args.cycles}: must be >= 0")
        daemon.check_fmu_arguments(args)
        spec = transports.spec_from_args(args)
        max_ticks = ecu.max_ticks_for(args.duration)
        key = daemon.secoc_key(args)
    except ValueError as e:
        raise e if isinstance(e, ConfigError) else ConfigError(str(e)) from e
    mode = ecu.Mode(args.schedule)
    apps: list[OperatorApplication | fmu_apps.FmuOperator] = []
    # an FMU (and its mapping) is checked, and started, before any bus is opened
    fmu_app = None
    if args.fmu:
        fmu_app = fmu_apps.operator_from_files(args.fmu, args.map, cycles=args.cycles or None)

    def make_runner(bus: can.BusABC) -> ecu.EcuRunner:
        app = fmu_app or OperatorApplication(params, workplace, cycles=args.cycles or None)
        apps.append(app)
        return ecu.EcuRunner(bus, app, role=ecu.Role.FOLLOWER, mode=mode, secoc_key=key)

    try:
        code = daemon.run_daemon(
            PROG, args, spec, make_runner, sends="machine controls", max_ticks=max_ticks
        )
    finally:
        if fmu_app is not None:
            fmu_app.close()
    if apps:
        st = apps[0].status
        log.info("operator status at exit: %s, %d cycles", st.phase, st.cycle_count)
    return code


if __name__ == "__main__":
    sys.exit(main())
