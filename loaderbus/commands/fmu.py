"""``loaderbus fmu``: the operator or the plant as an FMI 2.0 co-simulation FMU.

``loaderbus fmu export operator -o operator.fmu`` builds the operator (R. Filla's
event-driven model) as an FMU: inputs are the machine state with the DBC's names and
units (``VEHICLE_POSE.PositionX`` in m, ...), outputs the controls
(``MACHINE_CONTROLS.ThrottleRequest`` in %, ``BJM1.Y_Axis`` in signed %, ...), the phase
and the cycle count; parameters are the operator's and the workplace's values, each with
its unit and source; the communication step is the DBC's tick. ``loaderbus fmu export
plant -o plant.fmu`` does the same for the wheel loader (controls in, state out). Every
FMU is checked with fmpy's validation after it is built.

``loaderbus fmu check FMU --role plant [--map MAPPING.toml]`` checks an FMU and a mapping
file as ``plant-ecu --fmu``/``operator-ecu --fmu`` would, without a bus, and prints
which FMU variable feeds which DBC signal.
"""

from __future__ import annotations

import argparse

from fmpy.validation import validate_fmu

from dbc.workplace import load_values
from loaderbus import daemon
from loaderbus.fmu import export, mapping
from loaderbus.fmu.export import ExportError
from loaderbus.fmu.importer import open_fmu
from operator_ecu.params import load_operator
from plant_ecu.params import load_machine

#: One line for ``loaderbus --help``.
HELP = "export the operator or the plant as an FMI 2.0 co-simulation FMU; check a foreign FMU"

FORMATTER = argparse.RawDescriptionHelpFormatter


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    ex = sub.add_parser(
        "export",
        help="build an FMU of the operator or the plant",
        description="Build an FMI 2.0 co-simulation FMU (pythonfmu) of the operator or the "
        "plant, with the parameters of the given files as its start values, and validate it "
        "with fmpy. " + export.runs_on(),
    )
    ex.add_argument("kind", choices=export.KINDS, help="which ECU's model")
    ex.add_argument("-o", "--output", required=True, metavar="FILE.fmu", help="the FMU to write")
    ex.add_argument("--operator", metavar="FILE", help="operator file (kind operator)")
    ex.add_argument("--machine", metavar="FILE", help="machine file (kind plant)")
    ex.add_argument("--workplace", metavar="FILE", help="workplace file")
    ex.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a parameter's start value (repeatable); workplace sections go to "
        "the workplace",
    )
    ck = sub.add_parser(
        "check",
        help="check an FMU (and a mapping file) as --fmu would, without a bus",
        description="Read, check and start an FMU as plant-ecu --fmu / operator-ecu --fmu "
        "would, with its mapping file, then print which FMU variable carries which DBC "
        "signal. Exit 2 with one line when something does not fit.",
    )
    ck.add_argument("fmu", metavar="FMU", help="the FMU")
    ck.add_argument("--role", choices=mapping.ROLES, required=True, help="the ECU it stands for")
    ck.add_argument(
        "--map", dest="mapping", metavar="MAPPING.toml", help="mapping file (default: by name)"
    )


def run(args: argparse.Namespace) -> int:
    if args.action == "check":
        return _check(args)
    return _export(args)


def _export(args: argparse.Namespace) -> int:
    own, site = daemon.split_sets(args.sets, load_values(args.workplace))
    workplace = load_values(args.workplace, site)
    if args.kind == "operator":
        if args.machine:
            raise ExportError("--machine is for the plant; the operator reads --operator")
        values, own_file = load_operator(args.operator, own), args.operator
    else:
        if args.operator:
            raise ExportError("--operator is for the operator; the plant reads --machine")
        values, own_file = load_machine(args.machine, own), args.machine
    done = export.export(
        args.kind,
        args.output,
        values,
        workplace,
        own_file=own_file,
        workplace_file=args.workplace,
    )
    problems = validate_fmu(str(done.path))
    if problems:
        raise ExportError(f"{done.path}: fmpy validate: {'; '.join(problems)}")
    print(
        f"{done.path}: {done.model_name}, FMI 2.0 co-simulation, {done.inputs} inputs, "
        f"{done.outputs} outputs, {done.parameters} parameters; fmpy validate: no problems"
    )
    print(export.runs_on())
    return 0


def _check(args: argparse.Namespace) -> int:
    with open_fmu(args.fmu) as fmu:
        binding = mapping.bind(fmu, args.role, mapping.load_mapping(args.mapping))
        fmu.start(binding.parameters)
        count = len(fmu.variables)
        print(f"{fmu.name}: FMI 2.0 co-simulation, {count} variables; as the {args.role}:")
        for line in binding.describe():
            print(f"  {line}")
    return 0
