"""The interlock: a tool that sends machine controls or plant frames refuses anything that
may be a physical bus unless ``--physical-bus CHANNEL`` names it again, whether the bus
comes from flags, the environment or ``~/.canrc``."""

from __future__ import annotations

import io
import sys
from contextlib import redirect_stderr
from pathlib import Path

import can
import pytest
from helpers import golden, standin
from helpers.processes import python_env, run

from bus.transports import BusSpec, PhysicalBusRefused, check_interlock
from loaderbus import operator_cli, plant_cli

TOOLS = {
    "plant-ecu": ["-m", "loaderbus.plant_cli"],
    "operator-ecu": ["-m", "loaderbus.operator_cli"],
    "replay": ["-m", "loaderbus.cli", "replay", str(golden.LOG), "--no-timing"],
    "selftest": ["-m", "loaderbus.cli", "selftest"],
    "run": ["-m", "loaderbus.cli", "run", "--cycles", "1", "--no-report", "-q"],
}


@pytest.mark.parametrize("tool", TOOLS)
@pytest.mark.parametrize("source", ["flags", "environment", "canrc"])
def test_can0_is_refused_from_any_source(tool: str, source: str, tmp_path: Path) -> None:
    env = python_env({"HOME": str(tmp_path)})
    argv = [sys.executable, *TOOLS[tool]]
    if tool == "run":
        argv += ["--out", str(tmp_path / "run")]
    if source == "flags":
        argv += ["-i", "socketcan", "-c", "can0"]
    elif source == "environment":
        env.update(CAN_INTERFACE="socketcan", CAN_CHANNEL="can0")
    else:
        (tmp_path / ".canrc").write_text("[default]\ninterface = socketcan\nchannel = can0\n")
    done = run(argv, timeout=120, env=env)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "refusing to send" in lines[0], done.stderr
    assert "socketcan on can0" in lines[0] and "--physical-bus can0" in lines[0]
    assert not (tmp_path / "run").exists()  # nothing started, nothing written


def test_what_the_interlock_lets_through() -> None:
    for spec in (
        BusSpec("loaderbus", "default"),
        BusSpec("virtual", "x"),
        BusSpec("socketcan", "vcan0"),
        BusSpec("remote", "ws://127.0.0.1:54701/"),
    ):
        check_interlock(spec, None, "machine controls")  # simulation only: no question
    for spec in (
        BusSpec("socketcan", "can0"),
        BusSpec("remote", "ws://10.0.0.7:54701/"),  # a hub elsewhere may bridge a real bus
        BusSpec("pcan", "PCAN_USBBUS1"),
        BusSpec("udp_multicast", "239.0.0.1"),
    ):
        with pytest.raises(PhysicalBusRefused):
            check_interlock(spec, None, "machine controls")
        with pytest.raises(PhysicalBusRefused):  # naming another channel does not do
            check_interlock(spec, "something-else", "machine controls")
        check_interlock(spec, str(spec.channel), "machine controls")


@pytest.mark.parametrize("main", [plant_cli.main, operator_cli.main], ids=["plant", "operator"])
def test_a_stand_in_interface_is_never_opened_without_the_flag(main: object) -> None:
    standin.register()
    standin.OPENED.clear()
    err = io.StringIO()
    with redirect_stderr(err):
        assert main(["-i", "standin", "-c", "hw0", "--duration", "0.1"]) == 2  # type: ignore[operator]
    assert standin.OPENED == [] and "refusing" in err.getvalue()
    with redirect_stderr(io.StringIO()):
        code = main(["-i", "standin", "-c", "hw0", "--physical-bus", "hw0", "--duration", "0.1"])  # type: ignore[operator]
    assert standin.OPENED == ["hw0"]  # past the interlock: the bus was opened (and failed)
    assert code == 1
    assert isinstance(can.interfaces.BACKENDS["standin"], tuple)
