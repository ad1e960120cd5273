"""The example C firmware is a conforming OPERATOR: built with the kit, run under the
virtual ECU host, it passes every check of ``loaderbus conformance --role operator``. In
process over a virtual bus (both schedules of the host, as tests/test_conformance.py runs
our Python operator), and the two commands over the broker as the README gives them."""

from __future__ import annotations

import itertools
import json
import shutil
import sys
import threading
from pathlib import Path

import can
import pytest
from helpers.processes import python_env, run, running, wait_until

from bus.transports.broker import BrokerProcess
from dbc import contract
from loaderbus.conformance import Report, run_operator_checks
from loaderbus.firmware import kit
from loaderbus.firmware.vecu import Firmware, VirtualEcu

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")
DB = contract.load_database()
_channels = itertools.count()


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # its own copy of the library: C statics are per loaded library, and other test
    # modules load theirs
    return kit.build_example(tmp_path_factory.mktemp("kit-conformance"))


def _expected_checks() -> set[str]:
    sent = contract.messages_sent_by("OPERATOR", db=DB)
    names = {m.name for m in sent if m.cycle_time} - {contract.SIM_TICK_ACK}
    return {f"{n} at its cycle time" for n in names} | {
        "OPERATOR claims its address",
        "a standing machine gets throttle or a direction",
        "withdrawn machine state gets the brakes",
        "withdrawn machine state is reported",
    }


@pytest.mark.parametrize("schedule", ["lockstep", "realtime"])
def test_the_example_firmware_conforms_as_operator(example: Path, schedule: str) -> None:
    channel = f"vecu-conformance-{next(_channels)}"
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    bench = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    thread: threading.Thread | None = None
    try:
        ecu = VirtualEcu(Firmware(example), ecu_bus, "OPERATOR")
        run_host = ecu.run_lockstep if schedule == "lockstep" else ecu.run_realtime
        thread = threading.Thread(target=run_host, args=(stop,), daemon=True)
        thread.start()
        report: Report = run_operator_checks(bench, db=DB)
    finally:
        stop.set()
        if thread is not None:
            thread.join(timeout=10)
        ecu_bus.shutdown()
        bench.shutdown()
    assert thread is not None and not thread.is_alive(), "the host did not stop"
    assert report.passed, report.text()
    names = {c.name for c in report.checks}
    # every OPERATOR message of the DBC was judged (SIM_TICK_ACK is the host's handshake)
    assert _expected_checks() <= names, report.text()
    assert "MACHINE_STATE_LOST in DM1" in report.text()
    assert not ecu.refused, ecu.refused  # it sent only the OPERATOR's frames


def test_the_command_passes_the_example_firmware_over_the_broker(
    example: Path, tmp_path: Path
) -> None:
    """The README's commands: the firmware under ``loaderbus vecu``, judged by
    ``loaderbus conformance --role operator``, both on the default transport."""
    (tmp_path / "bus").mkdir(mode=0o700)
    sock = tmp_path / "bus" / "s.sock"
    bus_args = ["-i", "loaderbus", "-c", str(sock)]
    ready = tmp_path / "vecu.ready"
    py, env = sys.executable, python_env()
    vecu = [py, "-m", "loaderbus.cli", "vecu", str(example), "--node", "OPERATOR",
            "--schedule", "realtime", *bus_args, "--ready-file", str(ready)]  # fmt: skip
    command = [py, "-m", "loaderbus.cli", "conformance", "--role", "operator", "--json",
               *bus_args]  # fmt: skip
    with BrokerProcess(sock), running(vecu, env=env) as host:
        wait_until(lambda: ready.exists() or host.poll() is not None, 60, "the virtual ECU")
        assert host.poll() is None, host.communicate()[1]
        done = run(command, timeout=180, env=env)
        host.terminate()
        _, err = host.communicate(timeout=30)
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(done.stdout)
    assert report["role"] == "operator" and report["passed"] is True
    assert _expected_checks() <= {c["name"] for c in report["checks"]}
    assert "ticks" in err and "refused" not in err, err
