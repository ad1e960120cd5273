"""The event-driven operator model (R. Filla, §4): a finite state machine over the phases.

``OperatorModel.step(t_s, seen)`` takes simulated time and what the operator sees of the
machine (a :class:`dbc.vectors.MachineState`, or None when the machine's state is missing
or invalid) and returns the operator's :class:`dbc.vectors.Controls`. It needs no bus, no
clock and no randomness: same inputs, bit-identical outputs.

Where things are:

- the phases (:mod:`operator_ecu.phases`) and every change between them, declared as data
  with the actions they run (:mod:`operator_ecu.transitions`, drawn in
  ``docs/operator_fsm.md``);
- the engine that runs that table (:mod:`operator_ecu.machine`): reaction time, chaining,
  waiting for the machine and resuming, the transition log;
- one small unit per phase, grouped by leg (:mod:`operator_ecu.legs`);
- what the phases act on (:mod:`operator_ecu.context`), the operator's skills
  (:mod:`operator_ecu.skills`), the legs' frames (:mod:`operator_ecu.leg`) and where to
  steer on them (:mod:`operator_ecu.steering`), the geometry (:mod:`operator_ecu.geometry`),
  the estimation routine (:mod:`operator_ecu.estimation`), the path controller
  (:mod:`operator_ecu.path_control`), the hands (:mod:`operator_ecu.levers`) and the
  end stops (:mod:`operator_ecu.end_stops`);
- the parameters, typed (:mod:`operator_ecu.params`).

What this module adds around the phases, every step:

- **Perception**: the distance travelled (integrated ``|speed|``) and the lift/drive
  ratio over it.
- **Styles.** ``rough`` (the paper's): levers on/off with a dead band, throttle at its
  maximum; ``smooth``: levers and pedals proportional to the error.
- **Levers at end stops** (:mod:`operator_ecu.end_stops`): whatever the phase commands,
  a lift or tilt lever is released when the bucket height / angle has stopped changing
  while it is held (end stop or relief), or has reached a known end position (maximum
  height, full roll back, full dump); held again only when the command changes.
- **Engine stalled** (the operator hears it: engine speed below
  ``perception.engine_stopped_speed``): the phase is kept, the operator holds the
  machine (neutral, brake, throttle released, levers centred: the restart action the
  plant's start interlock asks for) until the engine runs again, then carries on.
- **Machine state missing** (``seen is None``): neutral, brakes on, no throttle, levers
  centred, phase ``WAITING_FOR_MACHINE``. **Resume rule:** when state returns, the
  operator re-enters the phase that was interrupted, with that phase's entry actions
  and its exit events evaluated at once on the fresh state (the machine has been braked
  meanwhile, so e.g. an interrupted retardation goes straight on to reversing); the
  lift/drive estimation restarts from fresh samples. Before any state was seen the
  operator starts in phase 0.
- **Hands** (:mod:`operator_ecu.levers`): the controls as a human moves levers.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Any

from dbc.vectors import Controls, MachineState, OperatorStatus
from dbc.workplace import Workplace
from operator_ecu import estimation
from operator_ecu.context import Context
from operator_ecu.leg import Leg
from operator_ecu.legs import UNITS
from operator_ecu.legs.loading import Initialisation
from operator_ecu.levers import HANDS
from operator_ecu.machine import MAX_CHAIN, PhaseMachine, Transition, UnitFactory
from operator_ecu.params import OperatorParams, operator_params, plain_values
from operator_ecu.phases import Phase
from operator_ecu.skills import hold
from operator_ecu.supervision import Supervision
from operator_ecu.transitions import TABLE

__all__ = ["HANDS", "MAX_CHAIN", "Leg", "OperatorModel", "Transition"]


class OperatorModel:
    """R. Filla's event-driven operator, extended to complete, repeated loading cycles.

    ``params``: the typed :class:`OperatorParams`, or plain values (``load_operator()``),
    which are checked and typed here (``.p``; ``.params`` keeps the plain values).
    """

    def __init__(self, params: OperatorParams | Mapping[str, Any], workplace: Workplace) -> None:
        if isinstance(params, OperatorParams):
            self.p = params
            self.params: Mapping[str, Any] = plain_values(params)
        else:
            self.p = operator_params(params)
            self.params = params
        self.workplace = workplace
        self.context = Context(self.p, workplace)
        units: dict[Phase, UnitFactory] = {
            phase: functools.partial(unit, self.context) for phase, unit in UNITS.items()
        }
        self.machine = PhaseMachine(
            TABLE,
            units,
            self.context,
            reaction_time=self.p.style.reaction_time,
            initial=Phase.P0_INITIALISATION,
            initial_unit=Initialisation(self.context, 0.0),
        )
        self._t_last: float | None = None
        #: progress supervision (:mod:`operator_ecu.supervision`) and the controls of the
        #: step before, which it judges
        self.supervision = Supervision(self.p)
        self._commanded: Controls | None = None

    # ------------------------------------------------------------------ public API

    @property
    def phase(self) -> Phase:
        return self.machine.phase

    @property
    def transitions(self) -> list[Transition]:
        return self.machine.transitions

    @property
    def status(self) -> OperatorStatus:
        return OperatorStatus(
            phase=self.phase.value, cycle_count=self.cycle_count, aim_x_m=self.b_k
        )

    @property
    def finished(self) -> bool:
        """The session is over: the cycles done or the receiver full (FINISHED), or the
        operator gave up (NO_PROGRESS)."""
        return self.phase in (Phase.FINISHED, Phase.NO_PROGRESS)

    @property
    def cycle_count(self) -> int:
        return self.context.cycle_count

    @property
    def b_k(self) -> float:
        """This cycle's dump position (x of the approach line)."""
        return self.context.b_k

    @property
    def leg(self) -> Leg:
        """The leg being driven."""
        return self.context.leg

    @property
    def dump_height(self) -> float:
        return self.context.dump_height

    @property
    def r_min(self) -> float:
        """The smallest radius the operator plans on."""
        return self.context.r_min

    @property
    def last_estimate(self) -> estimation.LiftEstimate | None:
        return self.context.last_estimate

    def dump_position(self, cycle: int) -> float:
        """b_k: where along the receiver cycle ``cycle`` empties its bucket."""
        return self.context.dump_position(cycle)

    def edge_height(self, s: MachineState, tilt_deg: float = 0.0) -> float:
        """Height of the bucket's cutting edge as the operator judges it."""
        return self.context.edge_height(s, tilt_deg)

    def step(self, t_s: float, seen: MachineState | None) -> Controls:
        """One decision step at simulated time ``t_s`` on what the operator sees."""
        dt = 0.0 if self._t_last is None else max(0.0, t_s - self._t_last)
        self._t_last = t_s
        op, machine = self.context, self.machine
        commanded, self._commanded = self._commanded, None  # set again on a decision
        if self.finished:
            return op.hands.force(t_s, hold())
        if seen is None:
            machine.interrupt(t_s)
            return op.hands.force(t_s, hold())
        if machine.phase is Phase.WAITING_FOR_MACHINE:
            machine.resume(t_s, seen)
        else:
            op.travel += abs(seen.speed_mps) * dt
        op.ratio.update(t_s, seen.bucket_height_m, op.hands["lift"].position)
        if seen.engine_speed_rpm < self.p.perception.engine_stopped_speed:
            op.end_stops.reset()
            # the restart action; the phase carries on afterwards
            return op.hands.force(t_s, hold())
        event = self.supervision.check(t_s, seen, machine.phase, machine.entered_s, commanded)
        if event is not None:
            machine.give_up(t_s, seen, event)
            return op.hands.force(t_s, hold())
        controls = machine.decide(t_s, seen, dt)
        # in the pile a stalled function is the pile, not an end stop: pump the lever
        in_pile = machine.phase is Phase.P1_BUCKET_FILLING
        retry = self.p.filling.retry_time if in_pile else math.inf
        levers = (op.hands["lift"].position, op.hands["tilt"].position)
        released = op.end_stops.apply(t_s, controls, seen, retry, levers)
        self._commanded = op.hands.move(t_s, released)
        return self._commanded
