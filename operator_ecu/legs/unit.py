"""The base of a phase unit: one phase of the cycle, its sub-state created on entry."""

from __future__ import annotations

from typing import ClassVar

from dbc.vectors import Controls, MachineState
from operator_ecu.context import Context
from operator_ecu.machine import Unit
from operator_ecu.phases import Phase


class PhaseUnit:
    """One phase: constructing it is its entry (:meth:`enter` sets up the phase's own
    sub-state), :meth:`act` is asked once per decision step and returns the controls and
    an event name (None: stay). The events are the table's
    (:mod:`operator_ecu.transitions`)."""

    phase: ClassVar[Phase]

    def __init__(
        self,
        op: Context,
        t_s: float,
        seen: MachineState | None = None,
        interrupted: Unit | None = None,
    ) -> None:
        self.op = op
        self.p = op.p
        self.skills = op.skills
        self.entered_s = t_s
        self.enter(seen, interrupted)

    def enter(self, seen: MachineState | None, interrupted: Unit | None) -> None:
        """The phase's sub-state on entry: ``seen`` is the machine state the edge fired on
        (None only for the initial phase), ``interrupted`` the unit a wait for the
        machine interrupted (re-entry after it). Nothing by default."""

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        raise NotImplementedError
