"""A peer that claims its address again, unasked, has restarted (J1939-81: a node claims at
power-up, otherwise only when asked or challenged).

The network layer tells such a claim from an answer to a Request for Address Claimed and
from the defence of a contested address; over the bus, the operator treats a machine node
that restarted as a machine restart even where neither its time nor its pose gives it
away (a real-time plant started again where the machine stood), and a plant restarted
under it in lock-step counts as one restart, not two.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass

import can
import pytest
from helpers.dm1 import BusReader
from helpers.lockstep import operator_runner, plant_runner

from bus.codec import Parser
from bus.j1939 import (
    GLOBAL,
    NULL,
    PGN_ADDRESS_CLAIMED,
    PGN_REQUEST,
    PRIORITY_CLAIM,
    REQUEST_WINDOW_S,
    Name,
    NetworkLayer,
    identifier,
)
from dbc import contract, workplace
from dbc.diagnostics import Dtc
from dbc.signals import signal_of
from dbc.workplace import Workplace
from operator_ecu.ecu import OperatorApplication
from operator_ecu.params import load_operator

DB = contract.load_database()
ENGINE = contract.source_address("ENGINE", DB)
SERVICE_TOOL = 0xF9


def _claim(source: int, name: Name) -> can.Message:
    can_id = identifier(PRIORITY_CLAIM, PGN_ADDRESS_CLAIMED, source)
    return can.Message(arbitration_id=can_id, data=name.to_bytes(), is_extended_id=True)


def _request_claims(requester: int, dest: int = GLOBAL) -> can.Message:
    can_id = identifier(6, PGN_REQUEST, requester, dest)
    data = PGN_ADDRESS_CLAIMED.to_bytes(3, "little")
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=True)


@pytest.fixture
def operator_net() -> NetworkLayer:
    return NetworkLayer(["OPERATOR"], DB)


def test_a_second_unasked_claim_of_the_same_name_is_a_restart(operator_net: NetworkLayer) -> None:
    engine = Name.of_node("ENGINE", DB)
    assert operator_net.on_frame(_claim(ENGINE, engine), 0.0).restarted == []  # power-up
    assert operator_net.on_frame(_claim(ENGINE, engine), 30.0).restarted == [ENGINE]
    assert operator_net.on_frame(_claim(ENGINE, engine), 60.0).restarted == [ENGINE]
    assert operator_net.stats.claims_again == 2


def test_claims_that_answer_a_request_are_no_restart(operator_net: NetworkLayer) -> None:
    engine = Name.of_node("ENGINE", DB)
    operator_net.on_frame(_claim(ENGINE, engine), 0.0)
    # a service tool asks, globally or the engine alone; the answers follow within T3
    for t, request in (
        (10.0, _request_claims(SERVICE_TOOL)),
        (20.0, _request_claims(NULL, ENGINE)),
    ):
        answers = operator_net.on_frame(request, t).send  # a global one: the operator too
        assert len(answers) == (1 if t == 10.0 else 0)
        assert operator_net.on_frame(_claim(ENGINE, engine), t + 0.2).restarted == []
        assert operator_net.on_frame(_claim(ENGINE, engine), t + REQUEST_WINDOW_S).restarted == []
    # the window is over: the next unasked claim is a restart again
    late = 20.0 + REQUEST_WINDOW_S + 0.1
    assert operator_net.on_frame(_claim(ENGINE, engine), late).restarted == [ENGINE]
    # a node's own request does not explain its own claim (it asks, then claims at start)
    operator_net.on_frame(_request_claims(ENGINE), 40.0)
    assert operator_net.on_frame(_claim(ENGINE, engine), 40.1).restarted == [ENGINE]


def test_the_defence_of_a_contested_address_is_no_restart(operator_net: NetworkLayer) -> None:
    engine = Name.of_node("ENGINE", DB)
    contender = Name.from_bytes((engine.value + 1).to_bytes(8, "little"))
    operator_net.on_frame(_claim(ENGINE, engine), 0.0)
    assert operator_net.on_frame(_claim(ENGINE, contender), 5.0).restarted == []
    assert operator_net.on_frame(_claim(ENGINE, engine), 5.01).restarted == []  # it defends
    assert operator_net.claimed[ENGINE] == engine
    assert operator_net.on_frame(_claim(ENGINE, engine), 9.0).restarted == [ENGINE]


def test_time_running_back_does_not_open_the_window(operator_net: NetworkLayer) -> None:
    """A lock-step peer restarted runs its time back: a request seen 'later' than the
    claim (by the old clock) explains nothing."""
    engine = Name.of_node("ENGINE", DB)
    operator_net.on_frame(_claim(ENGINE, engine), 0.0)
    operator_net.on_frame(_request_claims(SERVICE_TOOL), 14.0)
    assert operator_net.on_frame(_claim(ENGINE, engine), 0.0).restarted == [ENGINE]


# ---------------------------------------------------------------- over the bus, lock-step
OPERATOR = contract.source_address("OPERATOR", DB)
MACHINE = [
    contract.source_address(n, DB) for n in ("ENGINE", "TRANSMISSION", "IMPLEMENT", "VEHICLE")
]
PERIOD_S = contract.tick_period_s(DB)
_channels = itertools.count()


@dataclass
class Tick:
    """What the bus showed at one tick of the plant."""

    throttle: float
    brake: float
    x_m: float
    speed: float
    operator_dtcs: set[int]
    vehicle_dtcs: set[int]
    cycles: int


class Rig:
    """Plant and operator in lock-step on a virtual bus, with a test tool on it that
    sends network frames between ticks and an observer that reads the bus."""

    def __init__(self) -> None:
        self.site = Workplace.from_values(workplace.load_values())
        channel = f"peer-restart-{next(_channels)}"
        self.buses = [can.Bus(interface="virtual", channel=channel) for _ in range(4)]
        plant_bus, operator_bus, self.tool, observer = self.buses
        self.observer = observer
        self.app = OperatorApplication(load_operator(), self.site, cycles=1, db=DB)
        self.plant = plant_runner(plant_bus, self.site)
        self.operator = operator_runner(operator_bus, self.site, self.app)
        x_msg, self._x = signal_of("x_m")
        self._v_msg, self._v = signal_of("speed_mps")
        self._x_msg = x_msg
        names = [
            x_msg,
            self._v_msg,
            "MACHINE_CONTROLS",
            "OPERATOR_STATUS",
            "DM1_OPERATOR",
            "DM1_VEHICLE",
        ]
        self.reader = BusReader(Parser(DB, names), DB)
        self.ticks: list[Tick] = []

    def run(self, ticks: int) -> None:
        for _ in range(ticks):
            assert self.plant.step() and self.operator.step(), "lock-step stalled"
            k = len(self.ticks)
            while (msg := self.observer.recv(0.0)) is not None:
                self.reader.update(k * 1_000_000, msg)
            v = self.reader.parser.values
            mc = v("MACHINE_CONTROLS")
            self.ticks.append(
                Tick(
                    float(mc["ThrottleRequest"]),
                    float(mc["ServiceBrake"]),
                    float(v(self._x_msg)[self._x]),
                    float(v(self._v_msg)[self._v]),
                    {f.spn for f in self.reader.faults("DM1_OPERATOR")},
                    {f.spn for f in self.reader.faults("DM1_VEHICLE")},
                    int(v("OPERATOR_STATUS")["CycleCount"]),
                )
            )
            if self.app.done:
                return

    def close(self) -> None:
        for b in self.buses:
            b.shutdown()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    try:
        yield r
    finally:
        r.close()


def test_a_machine_node_that_claims_again_is_a_restarted_machine(rig: Rig) -> None:
    """A restarted ENGINE ECU's claim, with the machine where it was and its time going
    on (neither the pose nor the clock gives it away): the operator stops, reports
    MACHINE_RESTARTED, and starts its cycle again, which it completes."""
    rig.run(400)  # 8 s in: filling or leaving the bank
    x_before = rig.ticks[-1].x_m
    assert rig.app.restarts == 0
    at = len(rig.ticks)
    rig.tool.send(_claim(ENGINE, Name.of_node("ENGINE", DB)))
    hold_ticks = round(rig.app.supervision.restart_hold / PERIOD_S)
    rig.run(hold_ticks + 10)
    assert rig.app.restarts == 1
    after = rig.ticks[at:]
    reported = [k for k, t in enumerate(after) if int(Dtc.MACHINE_RESTARTED) in t.operator_dtcs]
    assert reported and reported[0] <= 3, "MACHINE_RESTARTED not reported at once"
    # held meanwhile: no throttle, full brake (two ticks for the frames under way)
    assert all(t.throttle == 0.0 and t.brake == 100.0 for t in after[3 : hold_ticks - 1])
    assert abs(after[hold_ticks - 1].x_m - x_before) < 3.0  # it stopped near where it was
    rig.run(6000)
    assert int(Dtc.MACHINE_RESTARTED) not in rig.ticks[-1].operator_dtcs  # cleared
    assert rig.app.done and rig.ticks[-1].cycles >= 1  # the cycle, started again, is done
    assert rig.app.restarts == 1


def test_claims_that_answer_a_tools_request_restart_nothing(rig: Rig) -> None:
    """A service tool asks every node for its claim: plant and operator answer, and
    neither takes the other's answer for a restart."""
    rig.run(300)
    rig.tool.send(_request_claims(SERVICE_TOOL))
    rig.run(200)
    assert rig.plant.network.stats.requests_answered >= len(MACHINE)
    assert rig.operator.network.stats.claims_seen >= 2 * len(MACHINE)  # start and answer
    assert rig.app.restarts == 0 and rig.operator.network.stats.claims_again == 0
    assert rig.plant.network.stats.claims_again == 0
    seen = set().union(*(t.operator_dtcs | t.vehicle_dtcs for t in rig.ticks))
    assert int(Dtc.MACHINE_RESTARTED) not in seen and int(Dtc.OPERATOR_RESTARTED) not in seen


def test_an_operator_that_claims_again_is_not_obeyed_for_a_watchdog_timeout() -> None:
    """The operator's node restarted: the plant holds its safe state (full brake) for one
    watchdog timeout, so nothing sent before the restart is carried over, and reports
    OPERATOR_RESTARTED meanwhile; then it obeys the operator again. Judged against the
    same run without the claim."""
    runs: list[list[Tick]] = []
    for claim in (False, True):
        rig = Rig()
        try:
            rig.run(400)  # 8 s in: on the move
            if claim:
                rig.tool.send(_claim(OPERATOR, Name.of_node("OPERATOR", DB)))
            rig.run(100)
            assert rig.app.restarts == 0  # the operator itself goes on
            runs.append(rig.ticks)
        finally:
            rig.close()
    plain, claimed = runs
    assert abs(plain[400].speed) > 0.8  # moving when the claim came
    hold = [k for k, t in enumerate(claimed) if int(Dtc.OPERATOR_RESTARTED) in t.vehicle_dtcs]
    assert hold and hold[0] <= 403, "OPERATOR_RESTARTED not reported at once"
    assert int(Dtc.OPERATOR_RESTARTED) not in claimed[-1].vehicle_dtcs  # cleared
    assert not any(int(Dtc.OPERATOR_RESTARTED) in t.vehicle_dtcs for t in plain)
    # braked: slower than the same machine obeying its operator, by 0.3 m/s at least
    k = 400 + round(0.1 / PERIOD_S) + 2  # the watchdog timeout (0.1 s) and the frames
    assert abs(claimed[k].speed) < abs(plain[k].speed) - 0.3, (claimed[k], plain[k])
    assert claimed[k].brake == plain[k].brake  # the operator asked for the same
    # afterwards the operator is obeyed again: the machine moves under its controls
    assert max(abs(t.speed) for t in claimed[k + 30 :]) > 0.5


def test_a_request_for_an_authenticator_is_nacked(operator_net: NetworkLayer) -> None:
    """SECOC_OPERATOR goes only just before the frame it authenticates (bus.secoc): a
    Request for it addressed to the operator is NACKed like any group it cannot give."""
    auth = contract.authenticator_of("OPERATOR", DB)
    assert auth is not None
    pgn = (auth.frame_id >> 8) & 0x3FFFF
    can_id = identifier(6, PGN_REQUEST, SERVICE_TOOL, OPERATOR)
    request = can.Message(arbitration_id=can_id, data=pgn.to_bytes(3, "little"))
    ev = operator_net.on_frame(request, 1.0)
    assert ev.resend == [] and len(ev.send) == 1
    assert operator_net.stats.nacks_sent == 1
