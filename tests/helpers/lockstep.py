"""The plant and operator ECU runners of an in-process lock-step run over the ``virtual``
bus, built as the daemons build them (frozen clock: simulated time only)."""

from __future__ import annotations

from typing import Any

import can

from bus.ecu import EcuRunner, Mode, Role
from dbc import contract
from dbc.workplace import Workplace
from loaderbus import scenario
from loaderbus.session import run_session
from operator_ecu.ecu import OperatorApplication
from operator_ecu.params import load_operator
from plant_ecu.ecu import PlantApplication
from plant_ecu.params import load_machine

DB = contract.load_database()


def plant_runner(bus: can.BusABC, site: Workplace, **app: Any) -> EcuRunner:
    """A lock-step master over ``bus`` with the default machine (``app``: more arguments
    of :class:`PlantApplication`, e.g. ``external``)."""
    plant = PlantApplication(load_machine(), site, tick_period_s=contract.tick_period_s(DB), **app)
    return EcuRunner(bus, plant, role=Role.MASTER, mode=Mode.LOCKSTEP, clock=lambda: 0, db=DB)


def operator_runner(
    bus: can.BusABC, site: Workplace, app: OperatorApplication | None = None
) -> EcuRunner:
    """A lock-step follower over ``bus`` with the default operator (or ``app``)."""
    app = app if app is not None else OperatorApplication(load_operator(), site, db=DB)
    return EcuRunner(bus, app, role=Role.FOLLOWER, mode=Mode.LOCKSTEP, clock=lambda: 0, db=DB)


class _Collect(can.Listener):
    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)


def model_session_frames(sim_s: float) -> list[can.Message]:
    """The frames of a real lock-step session of the default plant and operator (one
    cycle at most, ``sim_s`` simulated seconds), in bus order, stamped with simulated
    time by :func:`loaderbus.session.run_session`."""
    cfg = scenario.defaults()
    collect = _Collect()
    run_session(
        cfg.plant, cfg.operator, cfg.workplace, cycles=1, max_sim_time_s=sim_s,
        listeners=[collect],
    )  # fmt: skip
    return collect.frames
