"""The engine that runs the operator's state machine, apart from its definition.

The definition is data (:mod:`operator_ecu.transitions`: the edges, the actions by name)
and small phase units (:mod:`operator_ecu.legs`: what the operator does in a phase and
which event it sees). :class:`PhaseMachine` runs them, one decision step at a time:

- **Events to edges.** A unit's ``act`` returns its controls and an event name or None;
  the engine looks the edge up in the table and refuses one that is not declared
  (:class:`operator_ecu.transitions.UndeclaredTransition`).
- **Reaction time.** When an event fires, the operator keeps the old phase's actions for
  ``reaction_time`` and then enters the target. Events are not re-evaluated meanwhile,
  except that one leaving the manoeuvre replaces a pending internal edge
  (:func:`supersedes`).
  With a zero reaction time the target is entered at once and acts in the same step; at
  most :data:`MAX_CHAIN` phases act within one step.
- **Entering a phase** logs a :class:`Transition`, runs the table's actions by name on
  ``actions`` (every-entry, the edge's, the target's entry actions unless the edge is
  internal) and creates the target's unit: its sub-state starts on entry.
- **Waiting for the machine** (:meth:`PhaseMachine.interrupt`): from any phase, a pending
  event is dropped and nothing acts until :meth:`PhaseMachine.resume`, which re-enters
  the interrupted phase (with its entry actions; its unit is given the interrupted one).

Time is passed in; no clock, no randomness.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

from dbc.vectors import Controls, MachineState
from operator_ecu.phases import Phase
from operator_ecu.transitions import (
    MACHINE_STATE_LOST,
    MACHINE_STATE_RETURNED,
    Edge,
    TransitionTable,
)

log = logging.getLogger(__name__)

#: Most phase changes handled within one step when the reaction time is zero.
MAX_CHAIN = 4


@dataclass(frozen=True)
class Transition:
    """One phase change, for logs and tests."""

    t_s: float
    source: Phase
    target: Phase
    reason: str


class Unit(Protocol):
    """One phase as it runs: created on entry, asked once per decision step."""

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        """The phase's controls and the event it sees (None: stay)."""
        ...


class UnitFactory(Protocol):
    """Creates a phase's unit on entry; ``interrupted`` is the unit that was running when
    the machine's state went missing (on resume only)."""

    def __call__(self, t_s: float, seen: MachineState, interrupted: Unit | None) -> Unit: ...


@dataclass(frozen=True)
class _Pending:
    edge: Edge
    due_s: float


def supersedes(edge: Edge, pending: Edge) -> bool:
    """Whether an event perceived while reacting to ``pending`` replaces it: an internal
    edge (the same manoeuvre carrying on, phases 2 and 2a) gives way to one that leaves
    the manoeuvre, whose reaction time then starts. A limited V's forward arc, achievable
    where the machine would stop, lasts 0.2-0.3 s while it reverses at the turning
    limit: perceived during the reaction to "r_c not achievable", it was lost, and
    a = 4.35, b = 7.57 reversed 72.7 m in phase 2a."""
    return pending.internal and not edge.internal


class PhaseMachine:
    """Runs a :class:`TransitionTable` over phase units (see the module docstring)."""

    def __init__(
        self,
        table: TransitionTable,
        units: Mapping[Phase, UnitFactory],
        actions: object,
        *,
        reaction_time: float,
        initial: Phase,
        initial_unit: Unit,
    ) -> None:
        self.table = table
        self.reaction_time = reaction_time
        self._units = dict(units)
        self._actions: dict[str, Callable[[float, MachineState], None]] = {}
        for name in sorted(table.action_names()):
            action = getattr(actions, name, None)
            if not callable(action):
                raise TypeError(f"the table names the action {name!r}; {actions!r} has none")
            self._actions[name] = action
        missing = {e.target for e in table.edges} - set(self._units) - {Phase.WAITING_FOR_MACHINE}
        if missing:
            raise TypeError(f"no unit for {', '.join(sorted(p.value for p in missing))}")
        self.phase = initial
        self.unit: Unit | None = initial_unit
        self.transitions: list[Transition] = []
        self._pending: _Pending | None = None
        self._interrupted: tuple[Phase, Unit | None] = (initial, initial_unit)

    def decide(self, t_s: float, seen: MachineState, dt: float) -> Controls:
        """The controls of the phase that acts at ``t_s`` (entering it first where a
        pending event is due)."""
        controls: Controls | None = None
        for _ in range(MAX_CHAIN):
            if self._pending is not None and t_s + 1e-9 >= self._pending.due_s:
                edge = self._pending.edge
                self._pending = None
                self._enter(t_s, edge, seen)
            if self.unit is None:
                raise RuntimeError(f"nothing acts in {self.phase.value}: resume first")
            controls, event = self.unit.act(t_s, seen, dt)
            if event is None:
                break
            edge = self.table.edge(self.phase, event)
            if self._pending is not None and not supersedes(edge, self._pending.edge):
                break  # still reacting to an earlier event
            self._pending = _Pending(edge, t_s + self.reaction_time)
            if self.reaction_time > 0.0:
                break
        assert controls is not None
        return controls

    @property
    def entered_s(self) -> float:
        """When the present phase was entered (0 before any change)."""
        return self.transitions[-1].t_s if self.transitions else 0.0

    def give_up(self, t_s: float, seen: MachineState, event: str) -> None:
        """Take ``event``'s edge from the present phase now (no reaction time)."""
        self._pending = None
        self._enter(t_s, self.table.edge(self.phase, event), seen)

    def interrupt(self, t_s: float) -> None:
        """The machine's state is missing: wait for it (once; again while waiting is a
        no-op). A pending event is dropped."""
        if self.phase is Phase.WAITING_FOR_MACHINE:
            return
        edge = self.table.edge(self.phase, MACHINE_STATE_LOST)
        self._interrupted = (self.phase, self.unit)
        self._pending = None
        self._log(t_s, edge)
        self.unit = None

    def resume(self, t_s: float, seen: MachineState) -> None:
        """The machine's state is back: re-enter the interrupted phase."""
        phase, unit = self._interrupted
        edge = self.table.edge(Phase.WAITING_FOR_MACHINE, MACHINE_STATE_RETURNED, phase)
        self._enter(t_s, edge, seen, interrupted=unit)

    def _log(self, t_s: float, edge: Edge) -> None:
        if edge.source is not self.phase:
            raise RuntimeError(f"{edge} taken from {self.phase.value}")
        self.transitions.append(Transition(t_s, edge.source, edge.target, edge.reason))
        log.debug("t=%.2f %s -> %s (%s)", t_s, edge.source, edge.target, edge.reason)
        self.phase = edge.target

    def _enter(
        self, t_s: float, edge: Edge, seen: MachineState, interrupted: Unit | None = None
    ) -> None:
        self._log(t_s, edge)
        names = [*self.table.every_entry, *edge.actions]
        if not edge.internal:
            names += self.table.on_entry.get(edge.target, ())
        for name in names:
            self._actions[name](t_s, seen)
        self.unit = self._units[edge.target](t_s, seen, interrupted)
