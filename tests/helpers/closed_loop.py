"""Closed-loop runs as per-tick records, over the bus (the tests' way) or direct (FMU-style).

:func:`bus_run` runs plant and operator ECU in one process with
:func:`loaderbus.session.run_session` (lock-step over the ``virtual`` bus) and rebuilds, from
the frames on the bus only, what happened at every tick k:

- ``states[k]``: the :class:`MachineState` the operator perceived, decoded exactly as
  :mod:`operator_ecu.ecu` does it: one :class:`~bus.codec.Parser` over the
  machine-state messages (and ``SIM_TICK``), fed the machine-side frames of tick k with
  the simulated time ``k * T`` when ``SIM_TICK(k)`` arrives, then
  ``state_from_values(parser.values)`` if every one of them is valid;
- ``controls[k]``: the :class:`Controls` the operator sent at tick k (MACHINE_CONTROLS
  and BJM1 decoded with ``controls_from_values``, i.e. what the plant applies);
- ``phases[k]`` and ``cycle_counts[k]``: OPERATOR_STATUS of tick k
  (``status_from_values``), and ``faults[k]`` its DM1_OPERATOR.

Operator-internal planning values (dump height, the dump position b_k of cycle k, the
parameters) come from :attr:`Run.plan`, a fresh :class:`OperatorModel` with the same
parameters and workplace that is never stepped: the model's planning is a function of
them, and the session's own objects stay private.

:func:`direct_run` steps ``WheelLoader`` and ``OperatorModel`` directly (no codec, no
DBC, no runner): the way an FMU co-simulation would call ``OperatorModel.step``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from bus.codec import Parser
from bus.schedule import Schedule
from dbc import contract
from dbc.diagnostics import Fault, dm1_message_of
from dbc.signals import (
    CONTROL_MESSAGES,
    controls_from_values,
    operator_nodes,
    state_from_values,
    status_from_values,
)
from dbc.vectors import Controls, MachineState
from dbc.workplace import Workplace, load_values
from loaderbus.session import FrameRecord, SessionResult, run_session
from operator_ecu.ecu import machine_state_messages
from operator_ecu.model import OperatorModel
from operator_ecu.params import load_operator
from operator_ecu.phases import Phase
from plant_ecu.loader import WheelLoader
from plant_ecu.params import load_machine, machine_params

#: The message carrying the operator's phase and cycle count.
STATUS_MESSAGE = "OPERATOR_STATUS"


class BusRecordError(AssertionError):
    """A tick's frames do not make up a complete record (a message missing or invalid)."""


@dataclass
class Run:
    """One closed-loop run, tick by tick (index i is tick i, time ``t[i] = i * T``)."""

    plan: OperatorModel  # a fresh model with the run's parameters: planning values only
    machine: dict[str, Any]  # the plant's parameter values
    t: list[float] = field(default_factory=list)
    states: list[MachineState] = field(default_factory=list)
    controls: list[Controls] = field(default_factory=list)
    phases: list[Phase] = field(default_factory=list)
    cycle_counts: list[int] = field(default_factory=list)
    faults: list[list[Fault]] = field(default_factory=list)
    session: SessionResult | None = None  # the bus run's frames (None for a direct run)

    @property
    def finished(self) -> bool:
        """The operator reported FINISHED (its target number of cycles done)."""
        return bool(self.phases) and self.phases[-1] is Phase.FINISHED

    @property
    def cycle_count(self) -> int:
        """Completed cycles as the operator last reported them."""
        return self.cycle_counts[-1] if self.cycle_counts else 0

    def sequence(self) -> list[Phase]:
        """The phases in the order they were entered (consecutive repeats merged)."""
        out: list[Phase] = []
        for p in self.phases:
            if not out or out[-1] is not p:
                out.append(p)
        return out

    def first(self, phase: Phase, after: int = 0) -> int:
        """Index of the first step in ``phase`` at or after ``after``."""
        return next(i for i in range(after, len(self.phases)) if self.phases[i] is phase)

    def entries(self, phase: Phase) -> list[int]:
        """Indices where ``phase`` is entered (from another phase)."""
        return [
            i
            for i in range(1, len(self.phases))
            if self.phases[i] is phase and self.phases[i - 1] is not phase
        ]

    def travelled(self, i0: int, i1: int) -> float:
        """Distance driven between two steps, from the perceived speed."""
        dt = self.t[1] - self.t[0]
        return sum(abs(s.speed_mps) * dt for s in self.states[i0:i1])


def _params(
    machine: Sequence[str], operator: Sequence[str], workplace: Sequence[str], cycles: int
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    return (
        load_machine(sets=list(machine)),
        load_operator(sets=[f"session.cycles={cycles}", *operator]),
        load_values(sets=list(workplace)),
    )


def records_from_session(result: SessionResult, run: Run) -> Run:
    """Fill ``run`` with the per-tick records of ``result``'s frames (see module doc)."""
    db = contract.load_database()
    schedule = Schedule(db=db)
    period_ns = schedule.tick_period_ns
    state_names = machine_state_messages(db)
    tick_id = db.get_message_by_name(contract.SIM_TICK).frame_id
    operator_ids = {m.frame_id for m in contract.messages_sent_by(*operator_nodes(db), db=db)}
    # as the operator ECU's runner: its parser, frames stamped with the tick they precede
    seen = Parser(db, messages=[*state_names, contract.SIM_TICK])
    # as the plant ECU's runner: the control messages, plus the operator's status
    dm1 = dm1_message_of(operator_nodes(db)[0])
    sent = Parser(db, messages=[*CONTROL_MESSAGES, STATUS_MESSAGE, dm1])
    buffered: list[can.Message] = []
    pending: MachineState | None = None
    tick: int | None = None

    def close(k: int) -> None:
        t_ns = k * period_ns
        for name in (*CONTROL_MESSAGES, STATUS_MESSAGE):
            if not sent.valid(name, t_ns) or sent.last_seen_ns(name) != t_ns:
                raise BusRecordError(f"tick {k}: no valid {name} sent at this tick")
        assert pending is not None
        status, faults = status_from_values(sent.values)
        run.t.append(schedule.tick_time_s(k))  # the time the operator ECU steps on
        run.states.append(pending)
        run.controls.append(controls_from_values(sent.values))
        run.phases.append(Phase(status.phase))
        run.cycle_counts.append(status.cycle_count)
        run.faults.append(faults)

    for f in result.frames:
        msg = _message(f)
        if f.arbitration_id == tick_id:
            if tick is not None:
                close(tick)
            tick = f.tick
            t_ns = tick * period_ns
            for m in buffered:
                seen.update(t_ns, m)
            buffered.clear()
            seen.update(t_ns, msg)
            if not seen.all_valid(t_ns, state_names):
                raise BusRecordError(f"tick {tick}: the machine state was not valid")
            pending = state_from_values(seen.values)
        elif f.arbitration_id in operator_ids:
            sent.update(f.tick * period_ns, msg)
        else:
            buffered.append(msg)
    if tick is not None:
        close(tick)
    if run.t != [schedule.tick_time_s(k) for k in range(len(run.t))]:
        raise BusRecordError("ticks missing from the session's frames")
    run.session = result
    return run


def _message(f: FrameRecord) -> can.Message:
    return can.Message(
        timestamp=f.t_s,
        arbitration_id=f.arbitration_id,
        is_extended_id=f.is_extended_id,
        data=f.data,
    )


def bus_run(
    machine: Sequence[str] = (),
    operator: Sequence[str] = (),
    workplace: Sequence[str] = (),
    cycles: int = 1,
    max_time: float = 60.0,
) -> Run:
    """A lock-step session over the ``virtual`` bus, as per-tick records from its frames.

    ``machine``/``operator``/``workplace`` are ``section.key=value`` overrides.
    """
    m, o, w = _params(machine, operator, workplace, cycles)
    run = Run(plan=OperatorModel(o, Workplace.from_values(w)), machine=m)
    result = run_session(m, o, w, cycles=cycles, max_sim_time_s=max_time)
    return records_from_session(result, run)


def direct_run(
    machine: Sequence[str] = (),
    operator: Sequence[str] = (),
    workplace: Sequence[str] = (),
    cycles: int = 1,
    max_time: float = 60.0,
) -> Run:
    """``OperatorModel.step`` driving ``WheelLoader.step`` directly, no bus (FMU-style)."""
    m, o, w = _params(machine, operator, workplace, cycles)
    wp = Workplace.from_values(w)
    plant = WheelLoader(machine_params(m), wp)
    model = OperatorModel(o, wp)
    run = Run(plan=OperatorModel(o, wp), machine=m)
    dt = contract.tick_period_s()
    schedule = Schedule()
    k = 0
    while schedule.tick_time_s(k) < max_time and not model.finished:
        s = plant.state()
        t = schedule.tick_time_s(k)  # as the runners: k * T from integer milliseconds
        c = model.step(t, s)
        run.t.append(t)
        run.states.append(s)
        run.controls.append(c)
        run.phases.append(model.phase)
        run.cycle_counts.append(model.cycle_count)
        run.faults.append([])
        plant.step(c, dt)
        k += 1
    return run
