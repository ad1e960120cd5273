"""The operator ECU application: the event-driven operator model behind the OPERATOR node.

Per tick k (in lock-step on ``SIM_TICK(k)``, after the machine's frames of that tick):
when every machine-state message the operator reads is valid, the model steps on what
it sees, ``OperatorModel.step(k * T, state_from_values(parser.values))``; otherwise it
steps with ``None`` (the model then commands neutral, brakes and no throttle, and waits;
the rule for re-entering a phase is the model's) and, once a state was seen,
``Dtc.MACHINE_STATE_LOST`` is reported in DM1_OPERATOR while it is missing
(:class:`MachineStateWatch`: before the first state the operator waits without a fault).
The application sends MACHINE_CONTROLS, BJM1, OPERATOR_STATUS and DM1_OPERATOR (the
runner adds SIM_TICK_ACK).

With ``cycles`` set (it then also sets the model's ``session.cycles``) the application is
done at the tick whose OPERATOR_STATUS first reports that many completed cycles (that
status frame is still sent); without it, when the model has finished.

A machine that was restarted (simulated time running back, as a plant restarted in
lock-step does; one of its nodes claiming its address again unasked, J1939-81, as every
restarted node does, :mod:`bus.j1939`) or whose pose jumps further than it can move
(``supervision.max_speed`` x the time passed + ``position_margin``: a plant restarted in
real time is back at its start pose) is never driven on in the interrupted phase: the
operator holds neutral and the brakes for ``supervision.restart_hold``, reports
``Dtc.MACHINE_RESTARTED`` meanwhile, then starts its cycle again with a fresh model from
what it sees (signs seen together are one restart). Completed cycles are
kept across restarts.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping
from typing import Any

from cantools.database.can import Database

from bus.ecu import FrameValues, TickInput
from dbc import contract
from dbc.diagnostics import Dtc, Fault, HeldFault
from dbc.signals import (
    controls_to_messages,
    machine_nodes,
    operator_nodes,
    state_from_values,
    status_to_messages,
)
from dbc.vectors import Controls, MachineState, OperatorStatus
from dbc.workplace import Workplace
from operator_ecu.model import OperatorModel
from operator_ecu.params import operator_params


def hold() -> Controls:
    """What the operator commands while it holds after a machine restart: neutral, no
    throttle, full brake, levers centred."""
    return Controls(direction=0, throttle=0.0, brake=1.0)


log = logging.getLogger(__name__)


def machine_state_messages(db: Database | None = None) -> tuple[str, ...]:
    """The machine-state messages the operator reads (from the DBC: cyclic, sent by a
    machine node, received by the operator's node; not the SecOC authenticators, which
    :mod:`bus.secoc` takes before the parser)."""
    db = db or contract.load_database()
    me = operator_nodes(db)
    return tuple(
        m.name
        for m in contract.messages_sent_by(*machine_nodes(db), db=db)
        if contract.is_cyclic(m) and any(n in m.receivers for n in me)
    )


class MachineStateWatch:
    """Whether the machine's state is there, as DM1_OPERATOR reports it.

    ``Dtc.MACHINE_STATE_LOST`` means a state that was there went missing or invalid: an
    operator started before the machine waits for its first state without a fault (its
    OPERATOR_STATUS says WAITING_FOR_MACHINE), as a J1939 node does not report a timeout
    for a message it has never received. ``occurrences`` counts the losses.
    """

    def __init__(self) -> None:
        self.seen = False
        self.lost = False
        self.occurrences = 0

    def update(self, valid: bool, t_s: float) -> None:
        if valid:
            if self.lost:
                log.warning("machine state valid again at t = %.2f s", t_s)
            elif not self.seen:
                log.info("the machine's first state at t = %.2f s", t_s)
            self.seen, self.lost = True, False
        elif self.seen and not self.lost:
            self.lost = True
            self.occurrences += 1
            log.warning("machine state missing or invalid at t = %.2f s", t_s)

    def faults(self) -> list[Fault]:
        if not self.lost:
            return []
        return [Dtc.MACHINE_STATE_LOST.fault(occurrences=min(self.occurrences, 126))]


class OperatorApplication:
    """The operator as a runner application (:class:`bus.ecu.Application`)."""

    nodes = operator_nodes()

    def __init__(
        self,
        params: Mapping[str, Any],
        workplace: Workplace,
        *,
        cycles: int | None = None,
        model: OperatorModel | None = None,
        db: Database | None = None,
    ) -> None:
        if cycles is not None and "cycles" in params.get("session", {}):
            # the model's own session length follows the requested cycles
            params = {**params, "session": {**params["session"], "cycles": cycles}}
        self.model = model if model is not None else OperatorModel(params, workplace)
        self._params, self._workplace = params, workplace
        self.supervision = operator_params(params).supervision
        self.cycles = cycles
        self.receives = machine_state_messages(db)
        self.state = MachineStateWatch()
        self.controls = Controls()
        self._done = False
        #: Machine restarts (or pose jumps) seen, and cycles completed before the last one.
        self.restarts = 0
        self._cycles_before = 0
        self._hold_until: float | None = None
        #: frames from the operator's address by another sender (a second operator)
        self.foreign = HeldFault(Dtc.FOREIGN_SENDER_OPERATOR, self.supervision.foreign_hold)
        self._last: tuple[float, float, float] | None = None  # t, x, z of the last state
        #: the machine's nodes by source address (its state and its ticks come from them)
        db = db or contract.load_database()
        senders = [n for name in (*self.receives, contract.SIM_TICK)
                   for n in db.get_message_by_name(name).senders]  # fmt: skip
        self._machine_at = {contract.source_address(n, db): n for n in dict.fromkeys(senders)}
        self._claimed_again: str | None = None  # a machine node restarted, not yet acted on

    @property
    def status(self) -> OperatorStatus:
        st = self.model.status
        if not self._cycles_before:
            return st
        return dataclasses.replace(st, cycle_count=st.cycle_count + self._cycles_before)

    def _restarted(self, t_s: float, state: MachineState) -> str | None:
        """Why the machine is not the one of the last tick, or None."""
        last, self._last = self._last, (t_s, state.x_m, state.z_m)
        if last is None:
            return None
        t0, x0, z0 = last
        if t_s < t0 - 1e-9:
            return f"its time ran back from {t0:.2f} s to {t_s:.2f} s"
        moved = math.hypot(state.x_m - x0, state.z_m - z0)
        limit = self.supervision.max_speed * (t_s - t0) + self.supervision.position_margin
        if moved > limit:
            return f"its pose jumped {moved:.1f} m in {t_s - t0:.2f} s"
        return None

    def _start_again(self, t_s: float, why: str) -> None:
        self.restarts += 1
        self._cycles_before = self.status.cycle_count
        log.warning(
            "the machine was restarted (%s) at t = %.2f s: holding, then starting the cycle "
            "again from what is seen",
            why,
            t_s,
        )
        self.model = OperatorModel(self._params, self._workplace)
        self._hold_until = t_s + self.supervision.restart_hold

    @property
    def done(self) -> bool:
        return self._done

    def faults(self) -> list[Fault]:
        out = []
        if (foreign := self.foreign.fault()) is not None:
            out.append(foreign)
        if self._hold_until is not None:
            out.append(Dtc.MACHINE_RESTARTED.fault(occurrences=min(self.restarts, 126)))
        if (gave_up := self.model.supervision.dtc) is not None:  # the operator gave up
            out.append(gave_up.fault())
        return out + self.state.faults()

    def tick(self, inp: TickInput) -> FrameValues:
        self.foreign.update(inp.t_s, inp.foreign > 0)
        valid = inp.rx.all_valid(inp.now_ns, self.receives)
        self.state.update(valid, inp.t_s)
        nodes = [self._machine_at[sa] for sa in inp.restarted if sa in self._machine_at]
        if nodes and self._claimed_again is None:
            self._claimed_again = f"{', '.join(nodes)} claimed its address again"
        if valid:
            state = state_from_values(inp.rx.values, inp.rx.payload)
            why = self._restarted(inp.t_s, state) or self._claimed_again  # one restart
            self._claimed_again = None
            if why is not None:
                self._start_again(inp.t_s, why)
            if self._hold_until is not None and inp.t_s < self._hold_until:
                self.controls = hold()
            else:
                self._hold_until = None
                self.controls = self.model.step(inp.t_s, state)
        else:
            self.controls = self.model.step(inp.t_s, None)
        status = self.status
        reached = self.cycles is not None and status.cycle_count >= self.cycles
        if reached or self.model.finished:
            self._done = True
        return {**controls_to_messages(self.controls), **status_to_messages(status, self.faults())}
