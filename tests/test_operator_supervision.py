"""The operator never pushes on for ever (operator_ecu.supervision), judged from the bus.

A lock-step plant whose reported state freezes at a tick (as a machine against a wall
reports it: standing, wherever its wheels want to go) or that reports a collision there:
the operator stops (neutral, no throttle, full brake), reports why in DM1_OPERATOR, shows
NO_PROGRESS in OPERATOR_STATUS, and its session ends with that reason. The default
session, where the machine moves, never trips it (the goldens are the proof).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import can
import numpy as np
import pytest
from helpers.dm1 import BusReader
from helpers.lockstep import operator_runner

from bus.codec import Parser
from bus.ecu import EcuRunner, FrameValues, Mode, Role, TickInput
from dbc import contract, workplace
from dbc.diagnostics import Dtc
from dbc.workplace import Workplace
from loaderbus import summary
from loaderbus.analysis import PhaseSpan
from operator_ecu.ecu import OperatorApplication
from operator_ecu.params import load_operator, operator_params
from plant_ecu.ecu import PlantApplication
from plant_ecu.params import load_machine

DB = contract.load_database()
PERIOD_S = contract.tick_period_s(DB)
SUPERVISION = operator_params(load_operator()).supervision
FREEZE = 400  # 8 s in: reversing from the bank at full throttle (the rough style)
_channels = itertools.count()


class FrozenPlant:
    """The real plant, whose reported state stops changing at tick ``at``: every message
    keeps its values of that tick, the speeds 0 (``collision``: VEHICLE_MOTION reports
    that contact from then on)."""

    def __init__(self, site: Workplace, at: int, collision: str | None = None) -> None:
        self.real = PlantApplication(load_machine(), site, tick_period_s=PERIOD_S)
        self.at, self.collision = at, collision
        self._frozen: FrameValues | None = None

    @property
    def nodes(self) -> Sequence[str]:
        return self.real.nodes

    @property
    def receives(self) -> Sequence[str]:
        return self.real.receives

    @property
    def done(self) -> bool:
        return False

    def tick(self, inp: TickInput) -> FrameValues:
        values = self.real.tick(inp)
        if inp.tick < self.at:
            return values
        if self._frozen is None:
            frozen: dict[str, Mapping[str, Any]] = {k: dict(v) for k, v in values.items()}
            frozen["VEHICLE_MOTION"] = {**frozen["VEHICLE_MOTION"], "Speed": 0.0}
            if self.collision is not None:
                frozen["VEHICLE_MOTION"] = {
                    **frozen["VEHICLE_MOTION"],
                    "Collision": self.collision,
                }
            frozen["CCVS1"] = {**frozen["CCVS1"], "WheelBasedVehicleSpeed": 0.0}
            self._frozen = frozen
        return {**values, **self._frozen}


@dataclass
class Seen:
    k: int
    direction: str
    throttle: float
    brake: float
    phase: str
    dtcs: set[int]


def _session(collision: str | None, ticks: int) -> tuple[list[Seen], OperatorApplication]:
    site = Workplace.from_values(workplace.load_values())
    channel = f"supervision-{next(_channels)}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    plant_bus, operator_bus, observer = buses
    reader = BusReader(Parser(DB, ["MACHINE_CONTROLS", "OPERATOR_STATUS", "DM1_OPERATOR"]), DB)
    seen: list[Seen] = []
    done_at: int | None = None
    try:
        plant = EcuRunner(
            plant_bus,
            FrozenPlant(site, FREEZE, collision),
            role=Role.MASTER,
            mode=Mode.LOCKSTEP,
            clock=lambda: 0,
            db=DB,
        )
        app = OperatorApplication(load_operator(), site, db=DB)
        operator = operator_runner(operator_bus, site, app)
        for k in range(ticks):
            assert plant.step() and operator.step(), "lock-step stalled"
            while (msg := observer.recv(0.0)) is not None:
                reader.update(k * 1_000_000, msg)
            v = reader.parser.values
            mc = v("MACHINE_CONTROLS")
            seen.append(
                Seen(
                    k,
                    str(mc["Direction"]),
                    float(mc["ThrottleRequest"]),
                    float(mc["ServiceBrake"]),
                    str(v("OPERATOR_STATUS")["Phase"]),
                    {f.spn for f in reader.faults("DM1_OPERATOR")},
                )
            )
            if app.done:  # a second more: it holds the machine
                done_at = k if done_at is None else done_at
                if k >= done_at + round(1.0 / PERIOD_S):
                    break
    finally:
        for b in buses:
            b.shutdown()
    return seen, app


def _held(s: Seen) -> bool:
    return s.direction == "NEUTRAL" and s.throttle == 0.0 and s.brake == 100.0


def test_full_throttle_at_standstill_is_given_up_after_push_time() -> None:
    push_ticks = round(SUPERVISION.push_time / PERIOD_S)
    seen, app = _session(None, FREEZE + 3 * push_ticks)
    before = seen[FREEZE - 1]
    assert before.direction == "REVERSE" and before.throttle >= 90.0  # it was pushing
    gave_up = next(s.k for s in seen if s.phase == "NO_PROGRESS")
    # not before push_time of standing at full throttle, and soon after it (reaction)
    assert FREEZE + push_ticks <= gave_up <= FREEZE + push_ticks + 10
    # until then it pushed: that is what it is judged for
    assert all(s.throttle >= 90.0 and s.brake == 0.0 for s in seen[FREEZE + 5 : gave_up - 2])
    after = seen[gave_up + 2 :]
    assert after and all(_held(s) for s in after)
    assert all(int(Dtc.OPERATOR_PUSHING) in s.dtcs for s in after)
    assert app.done and app.model.finished


@pytest.mark.parametrize("contact", ["RECEIVER", "PILE"])
def test_a_collision_stops_the_operator_at_once(contact: str) -> None:
    seen, app = _session(contact, FREEZE + 200)
    gave_up = next(s.k for s in seen if s.phase == "NO_PROGRESS")
    assert FREEZE <= gave_up <= FREEZE + 3  # the next tick, with the frames under way
    after = seen[gave_up + 2 :]
    assert after and all(_held(s) for s in after)
    assert all(int(Dtc.OPERATOR_COLLISION_STOP) in s.dtcs for s in after)
    assert int(Dtc.OPERATOR_PUSHING) not in seen[-1].dtcs
    assert app.done


@dataclass
class _Series:
    t_s: np.ndarray
    signals: dict[str, np.ndarray]


@dataclass
class _Log:
    dbc_text: str
    messages: dict[str, _Series]


def _log_with_dm1(dtc: Dtc | None) -> _Log:
    spn = 0 if dtc is None else int(dtc)
    fmi = 0 if dtc is None else dtc.fmi
    values = {"DTC1_SPN_Low": spn & 0xFFFF, "DTC1_SPN_High": spn >> 16, "DTC1_FMI": fmi,
              "DTC1_OccurrenceCount": 1}  # fmt: skip
    series = _Series(np.array([9.0]), {k: np.array([v]) for k, v in values.items()})
    return _Log("", {"DM1_OPERATOR": series})


@pytest.mark.parametrize(
    ("dtc", "detail"),
    [
        (Dtc.OPERATOR_PUSHING, "full throttle in gear at standstill"),
        (Dtc.OPERATOR_COLLISION_STOP, "reported a collision"),
        (None, "no phase change for 6.0 s in P2_LEAVING_BANK"),
    ],
)
def test_the_summary_says_why_the_operator_gave_up(dtc: Dtc | None, detail: str) -> None:
    spans = [
        PhaseSpan(20, 2.0, 8.0, "P2_LEAVING_BANK"),
        PhaseSpan(252, 8.0, 9.0, "NO_PROGRESS"),
    ]
    end = summary._end(spans, _log_with_dm1(dtc))
    assert end.reason == "no progress" and end.last_phase == "P2_LEAVING_BANK"
    assert detail in end.detail
