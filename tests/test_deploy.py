"""The example systemd units (deploy/systemd) are commands our parsers accept, and the
units that send onto can0 pass the interlock only because they name it again."""

from __future__ import annotations

import argparse
import configparser
import importlib
import shlex
from pathlib import Path

import pytest

from bus import transports
from loaderbus import cli, operator_cli, plant_cli

UNITS = sorted((Path(__file__).resolve().parents[1] / "deploy" / "systemd").glob("*.service"))
#: What each sending program puts on the bus (the interlock's wording does not matter).
SENDERS = {"plant-ecu": "the machine's frames", "operator-ecu": "machine controls"}


def _exec_start(unit: Path) -> list[str]:
    parser = configparser.ConfigParser(interpolation=None, strict=True)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read(unit)
    assert {"Unit", "Service"} <= set(parser.sections()), unit.name
    service = parser["Service"]
    assert service.get("User") == "loaderbus"  # never root
    assert service.get("NoNewPrivileges") == "yes"
    return shlex.split(service["ExecStart"].replace("%i", "can0"))


def _parse(argv: list[str]) -> tuple[str, argparse.Namespace]:
    program = Path(argv[0]).name
    if program == "plant-ecu":
        return program, plant_cli.parse_args(argv[1:])
    if program == "operator-ecu":
        return program, operator_cli.build_parser().parse_args(argv[1:])
    assert program == "loaderbus", argv
    name = argv[1]
    assert name in cli.commands(), name
    module = importlib.import_module(f"{cli.PACKAGE}.{name}")
    return f"loaderbus {name}", cli.command_parser(name, module).parse_args(argv[2:])


def test_there_are_units_for_both_ecus_the_hub_and_the_logger() -> None:
    programs = {" ".join(_exec_start(u)[0:2]).rsplit("/", 1)[-1] for u in UNITS}
    assert {"plant-ecu -i", "operator-ecu -i", "loaderbus hub", "loaderbus log"} <= programs


@pytest.mark.parametrize("unit", UNITS, ids=lambda u: u.name)
def test_a_unit_is_a_command_our_parsers_accept(unit: Path) -> None:
    program, args = _parse(_exec_start(unit))
    if program not in SENDERS:
        assert not hasattr(args, "physical_bus") or args.physical_bus is None
        return
    spec = transports.spec_from_args(args)
    assert spec.interface == "socketcan" and spec.channel == "can0"
    transports.check_interlock(spec, args.physical_bus, SENDERS[program])  # passes
    with pytest.raises(transports.PhysicalBusRefused):  # and only because of the flag
        transports.check_interlock(spec, None, SENDERS[program])
