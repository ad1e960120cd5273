"""FMUs on the bus: a foreign plant FMU behind ``plant-ecu --fmu`` with our operator ECU,
and our operator FMU behind ``operator-ecu --fmu`` with our plant ECU, in lock-step over
the test hub (whatever transport the ``hub`` fixture gives).

The foreign plant (``tests/data/fmu/articulated_loader.py``: kinematic articulated frames,
a first-order lift, its own names and units, built with ``pythonfmu build``) must carry
the operator through at least the outbound leg: leaving the bank, retardation, reversing,
towards the receiver and the arrival there (bucket emptying).
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Any

import can
import pytest
from helpers.fmus import ARTICULATED_MAP, ARTICULATED_SOURCE, build_with_pythonfmu
from helpers.processes import running

from bus import transports
from dbc import contract

OUTBOUND = ["P2_LEAVING_BANK", "P3_RETARDATION", "P4_REVERSING", "P5_TOWARDS_RECEIVER"]


class _Phases(can.Listener):
    """The operator's phases as OPERATOR_STATUS reports them, in order, without repeats."""

    def __init__(self) -> None:
        self.db = contract.load_database()
        self.status = self.db.get_message_by_name("OPERATOR_STATUS")
        self.phases: list[str] = []
        self.cycles = 0
        self.changed = threading.Event()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id != self.status.frame_id:
            return
        values = self.status.decode(msg.data)
        phase = str(values["Phase"])
        if not self.phases or self.phases[-1] != phase:
            self.phases.append(phase)
        self.cycles = int(values["CycleCount"])
        self.changed.set()

    def wait_for(self, phase: str, procs: list[Any], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while phase not in self.phases and time.monotonic() < deadline:
            if any(p.poll() is not None for p in procs):
                return phase in self.phases
            self.changed.wait(0.2)
            self.changed.clear()
        return phase in self.phases


def _bus_args(hub: Any) -> list[str]:
    spec = hub.spec
    return ["-i", spec.interface, "-c", spec.channel, "--schedule", "lockstep"]


def _in_order(seen: list[str], wanted: list[str]) -> bool:
    it = iter(seen)
    return all(w in it for w in wanted)


def _run_pair(
    hub: Any, tmp_path: Path, plant_extra: list[str], operator_extra: list[str], until: str
) -> tuple[_Phases, str, str]:
    watch = transports.open_bus(hub.spec)
    phases = _Phases()
    notifier = can.Notifier(watch, [phases], timeout=0.05)
    ready = tmp_path / "operator.ready"
    args = _bus_args(hub)
    try:
        with running(
            [
                sys.executable,
                "-m",
                "loaderbus.operator_cli",
                *args,
                "--ready-file",
                str(ready),
                *operator_extra,
            ],
        ) as op:
            deadline = time.monotonic() + 60
            while not ready.exists():
                assert op.poll() is None, op.communicate()[1]
                assert time.monotonic() < deadline, "operator-ecu not ready"
                time.sleep(0.05)
            with running(
                [
                    sys.executable,
                    "-m",
                    "loaderbus.plant_cli",
                    *args,
                    "--duration",
                    "60",
                    *plant_extra,
                ],
            ) as plant:
                reached = phases.wait_for(until, [op, plant], timeout=240)
                plant.terminate()
                _, plant_err = plant.communicate(timeout=30)
            op.terminate()
            _, op_err = op.communicate(timeout=30)
    finally:
        notifier.stop()
        transports.close_bus(watch)
    assert reached, f"no {until}: phases {phases.phases}\n{plant_err}\n{op_err}"
    return phases, plant_err, op_err


@pytest.mark.timeout(400)
def test_a_foreign_plant_fmu_carries_our_operator_through_the_outbound_leg(
    hub: Any, tmp_path: Path
) -> None:
    fmu = build_with_pythonfmu(ARTICULATED_SOURCE, tmp_path / "kin")
    phases, plant_err, _ = _run_pair(
        hub,
        tmp_path,
        ["--fmu", str(fmu), "--map", str(ARTICULATED_MAP)],
        ["--cycles", "1"],
        until="P6_BUCKET_EMPTYING",
    )
    assert _in_order(phases.phases, [*OUTBOUND, "P6_BUCKET_EMPTYING"]), phases.phases
    assert "ACK" not in plant_err  # lock-step held: no tick without the operator


@pytest.mark.timeout(400)
def test_our_operator_fmu_on_the_bus_completes_a_cycle(hub: Any, tmp_path: Path) -> None:
    op_fmu = tmp_path / "operator.fmu"
    from_cli = [
        sys.executable,
        "-m",
        "loaderbus.cli",
        "fmu",
        "export",
        "operator",
        "-o",
        str(op_fmu),
    ]
    with running(from_cli) as proc:
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
    phases, _, _ = _run_pair(
        hub,
        tmp_path,
        [],
        ["--fmu", str(op_fmu), "--cycles", "1"],
        until="FINISHED",
    )
    assert _in_order(phases.phases, [*OUTBOUND, "P6_BUCKET_EMPTYING", "FINISHED"])
    assert phases.cycles == 1
