"""Issue 13: a second sender of a node's own source address (an impostor, a second
operator, a node configured with our address) is detected and reported in DM1, judged
from the bus: a bus never hands a node its own frames, so a frame from one of its
addresses is another sender's (bus.ecu.EcuRunner, TickInput.foreign)."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import can
import pytest

from bus.codec import Packer, Parser
from bus.ecu import EcuRunner, Mode, Role
from dbc import contract, workplace
from dbc.diagnostics import Dtc
from dbc.signals import state_to_messages, status_to_messages
from dbc.vectors import MachineState, OperatorStatus
from dbc.workplace import Workplace
from operator_ecu.ecu import OperatorApplication
from operator_ecu.params import load_operator
from plant_ecu.ecu import PlantApplication
from plant_ecu.params import load_machine

DB = contract.load_database()
TICK_NS = round(contract.tick_period_s(DB) * 1e9)
_channels = itertools.count()


class Session:
    """Plant and operator in lock-step on a virtual bus, an impostor's bus and a
    listener that decodes both DM1s."""

    def __init__(self) -> None:
        site = Workplace.from_values(workplace.load_values())
        channel = f"foreign-{next(_channels)}"
        self.buses = [can.Bus(interface="virtual", channel=channel) for _ in range(4)]
        plant_bus, operator_bus, self.impostor, self.listener = self.buses
        plant = PlantApplication(load_machine(), site, tick_period_s=contract.tick_period_s(DB))
        self.plant = EcuRunner(
            plant_bus, plant, role=Role.MASTER, mode=Mode.LOCKSTEP, clock=lambda: 0, db=DB
        )
        operator = OperatorApplication(load_operator(), site, db=DB)
        self.operator = EcuRunner(
            operator_bus, operator, role=Role.FOLLOWER, mode=Mode.LOCKSTEP, clock=lambda: 0, db=DB
        )
        self.parser = Parser(DB, ["DM1_VEHICLE", "DM1_OPERATOR"])
        self.seen: dict[str, list[tuple[int, int]]] = {"DM1_VEHICLE": [], "DM1_OPERATOR": []}

    def run(self, ticks: int, forge: Callable[[int], can.Message] | None = None) -> None:
        for _ in range(ticks):
            if forge is not None:
                self.impostor.send(forge(self.plant.ticks_run))
            self.plant.step()
            self.operator.step()
            while (msg := self.listener.recv(0.0)) is not None:
                name = self.parser.update(self.plant.ticks_run * TICK_NS, msg)
                if name in self.seen:
                    dm1 = self.parser.values(name)
                    spn = int(dm1["DTC1_SPN_Low"]) | (int(dm1["DTC1_SPN_High"]) << 16)
                    self.seen[name].append((self.plant.ticks_run, spn))

    def codes(self, name: str, since: int) -> set[int]:
        return {spn for k, spn in self.seen[name] if k >= since}

    def close(self) -> None:
        for b in self.buses:
            b.shutdown()


@pytest.fixture
def session() -> Session:
    s = Session()
    yield s  # type: ignore[misc]
    s.close()


def _eec1(rpm: float) -> Callable[[int], can.Message]:
    packer = Packer(DB)
    values = state_to_messages(MachineState(engine_speed_rpm=rpm))["EEC1"]
    return lambda _k: packer.pack("EEC1", values)


def test_a_healthy_session_has_no_foreign_sender(session: Session) -> None:
    session.run(300)
    assert session.plant.stats.foreign_frames == session.operator.stats.foreign_frames == 0
    codes = session.codes("DM1_VEHICLE", 0) | session.codes("DM1_OPERATOR", 0)
    assert int(Dtc.FOREIGN_SENDER_MACHINE) not in codes
    assert int(Dtc.FOREIGN_SENDER_OPERATOR) not in codes


def test_an_impostor_with_the_engines_address_is_reported_by_the_machine(
    session: Session,
) -> None:
    session.run(100)
    start = session.plant.ticks_run
    session.run(150, forge=_eec1(2100.0))  # 3 s of a second "engine" at source address 0
    assert session.plant.stats.foreign_frames >= 150
    assert session.operator.stats.foreign_frames == 0  # not the operator's address
    assert int(Dtc.FOREIGN_SENDER_MACHINE) in session.codes("DM1_VEHICLE", start)
    session.run(250)  # gone: cleared one watchdog timeout later, at the next DM1s
    assert session.seen["DM1_VEHICLE"][-1][1] != int(Dtc.FOREIGN_SENDER_MACHINE)
    assert session.plant.app.foreign_senders == 1  # type: ignore[attr-defined]


def test_a_second_operator_is_reported_by_the_operator(session: Session) -> None:
    packer = Packer(DB)
    values = status_to_messages(OperatorStatus(), [])["OPERATOR_STATUS"]
    session.run(100)
    start = session.plant.ticks_run
    session.run(150, forge=lambda _k: packer.pack("OPERATOR_STATUS", values))
    assert session.operator.stats.foreign_frames >= 150
    assert int(Dtc.FOREIGN_SENDER_OPERATOR) in session.codes("DM1_OPERATOR", start)
    session.run(250)  # gone: cleared foreign_hold later
    assert session.seen["DM1_OPERATOR"][-1][1] != int(Dtc.FOREIGN_SENDER_OPERATOR)
