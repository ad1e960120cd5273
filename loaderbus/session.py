"""A loading session as one library call, in one process (for studies and tests).

The plant and the operator applications run on two :class:`~bus.ecu.EcuRunner` s in
lock-step over an in-process ``virtual`` bus, stepped alternately by one thread; a third
bus on the same channel observes every frame in bus order. The runners get a frozen
clock, so no wall-clock timeout or resend can fire: the result depends on the inputs
only, and two calls with the same inputs give identical frames.

Each recorded frame carries its tick by the one rule of :mod:`bus.ticks` (a machine-side
frame belongs to the ``SIM_TICK`` that follows it, an operator frame to the one before).
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import can

from bus.ecu import EcuRunner, Mode, Role, RunnerStats
from bus.ticks import TickAssigner
from dbc import contract
from dbc.errors import RunError
from dbc.vectors import OperatorStatus
from dbc.workplace import Workplace
from operator_ecu.ecu import OperatorApplication
from plant_ecu.ecu import PlantApplication

log = logging.getLogger(__name__)

_sessions = itertools.count()


@dataclass(frozen=True)
class FrameRecord:
    """One frame seen on the session's bus, with the tick it belongs to."""

    tick: int
    arbitration_id: int
    is_extended_id: bool
    data: bytes
    t_s: float  # simulated time the sender stamped it with


@dataclass
class SessionResult:
    """What a session did: every frame in bus order, how far it got, how long it took."""

    frames: list[FrameRecord]
    status: OperatorStatus  # the operator's status after its last tick
    ticks: int  # plant ticks run
    sim_time_s: float  # simulated time reached by the plant
    wall_time_s: float
    plant: RunnerStats
    operator: RunnerStats
    cycles_target: int

    @property
    def completed(self) -> bool:
        """True when the operator completed the requested cycles."""
        return self.status.cycle_count >= self.cycles_target

    @property
    def speed_up(self) -> float:
        """Simulated over wall-clock time."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf


class SessionStalled(RunError, RuntimeError):
    """Neither runner could make progress (a lock-step deadlock)."""


def _frozen_clock() -> int:
    return 0


def run_session(
    machine: Mapping[str, Any],
    operator: Mapping[str, Any],
    workplace: Mapping[str, Any],
    *,
    cycles: int,
    max_sim_time_s: float,
    listeners: Sequence[can.Listener] = (),
    secoc_key: bytes | None = None,
) -> SessionResult:
    """Run plant and operator in lock-step until ``cycles`` are done or the plant reaches
    ``max_sim_time_s``. ``machine``/``operator``/``workplace`` are plain parameter values
    (``load_machine()``, ``load_operator()``, ``dbc.workplace.load_values()``); every
    listener gets every frame (timestamped with simulated time) in bus order.
    ``secoc_key``: both runners in the authenticated mode (:mod:`bus.secoc`)."""
    db = contract.load_database()
    site = Workplace.from_values(workplace)
    period_s = contract.tick_period_s(db)
    max_ticks = math.floor(max_sim_time_s / period_s + 1e-9) + 1
    channel = f"loaderbus-session-{next(_sessions)}-{id(object())}"
    buses: list[can.BusABC] = []
    wall0 = time.perf_counter()
    try:
        for _ in range(3):
            buses.append(can.Bus(interface="virtual", channel=channel, preserve_timestamps=True))
        plant_bus, operator_bus, observer = buses
        plant_app = PlantApplication(machine, site, tick_period_s=period_s)
        operator_app = OperatorApplication(operator, site, cycles=cycles, db=db)
        plant = EcuRunner(
            plant_bus,
            plant_app,
            role=Role.MASTER,
            mode=Mode.LOCKSTEP,
            clock=_frozen_clock,
            db=db,
            secoc_key=secoc_key,
        )
        follower = EcuRunner(
            operator_bus,
            operator_app,
            role=Role.FOLLOWER,
            mode=Mode.LOCKSTEP,
            clock=_frozen_clock,
            db=db,
            secoc_key=secoc_key,
        )
        frames: list[FrameRecord] = []
        ticks: TickAssigner[can.Message] = TickAssigner(db)

        def record(assigned: list[tuple[can.Message, int]]) -> None:
            for msg, tick in assigned:
                frames.append(
                    FrameRecord(
                        tick, msg.arbitration_id, msg.is_extended_id, bytes(msg.data), msg.timestamp
                    )
                )

        def observe() -> None:
            while (msg := observer.recv(timeout=0.0)) is not None:
                record(ticks.feed(msg, msg))
                for listener in listeners:
                    listener.on_message_received(msg)

        while plant.ticks_run < max_ticks and not operator_app.done:
            progressed = plant.step()
            progressed = follower.step() or progressed
            observe()
            if not progressed:
                raise SessionStalled(
                    f"lock-step stalled after plant tick {plant.last_tick} "
                    f"(operator at {follower.last_tick})"
                )
        follower.step()
        observe()
        record(ticks.flush())
        wall = time.perf_counter() - wall0
        last = plant.last_tick if plant.last_tick is not None else 0
        return SessionResult(
            frames=frames,
            status=operator_app.status,
            ticks=plant.ticks_run,
            sim_time_s=last * period_s,
            wall_time_s=wall,
            plant=plant.stats,
            operator=follower.stats,
            cycles_target=cycles,
        )
    finally:
        for b in buses:
            b.shutdown()
