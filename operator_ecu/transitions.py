"""The operator's state machine as data: every phase change it may make, declared once.

An :class:`Edge` is ``(source phase, target phase, event name)`` with what the operator
perceives (the transition log's reason) and the actions the change runs, by name. A
phase (:mod:`operator_ecu.legs`) returns an event name; the engine
(:mod:`operator_ecu.machine`) looks the edge up here and refuses any it does not find
(:class:`UndeclaredTransition`). :mod:`operator_ecu.diagram` draws this table
(``docs/operator_fsm.md``).

Entering a phase runs, in this order: :data:`EVERY_ENTRY`; the edge's own ``actions``;
the target's :data:`ON_ENTRY` actions, unless the edge is ``internal`` (2 <-> 2a: one
reversing manoeuvre, evaluated on, not begun anew); then the phase's own sub-state is
created (its unit's constructor). The actions are methods of
:class:`operator_ecu.context.Context` of the same name.

The special edges: from every phase of the cycle to ``WAITING_FOR_MACHINE`` when the
machine's state is missing (no actions run on entering it), and back to the phase that
was interrupted when it returns (:data:`INTERRUPTIONS`); ``FINISHED`` after the last
emptying (the session's cycles done, or the receiver full), with no way out; and
``NO_PROGRESS`` from every phase of the cycle when the engine's supervision sees no
progress (:data:`GIVING_UP`: no phase change for ``session.stall_time``, full throttle in
gear at standstill for ``supervision.push_time``, or a collision the machine reports:
the operator gives up and holds the machine, which ends the session with that reason).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from operator_ecu.phases import Phase

P = Phase

#: Event of the engine: the machine's state is missing or invalid.
MACHINE_STATE_LOST = "machine_state_lost"
#: Event of the engine: the machine's state is valid again (resume the interrupted phase).
MACHINE_STATE_RETURNED = "machine_state_returned"


class UndeclaredTransition(RuntimeError):
    """A phase change that the table does not declare (a bug in a phase, never input)."""

    def __init__(self, source: Phase, event: str, target: Phase | None, declared: str) -> None:
        to = target.value if target is not None else "(no target declared)"
        super().__init__(
            f"undeclared transition {source.value} -> {to} on event {event!r}; "
            f"declared from {source.value}: {declared or 'nothing'}"
        )
        self.source = source
        self.event = event
        self.target = target


@dataclass(frozen=True)
class Edge:
    """One declared phase change."""

    source: Phase
    target: Phase
    event: str
    reason: str  # what the operator perceives: the transition log's reason
    actions: tuple[str, ...] = ()  # run on this edge (before the target's entry actions)
    internal: bool = False  # the target's entry actions do not run


#: The loading cycle: the phases' events (paper §2 and §4; phases 1, 7-10 beyond it).
CYCLE: tuple[Edge, ...] = (
    Edge(
        P.P0_INITIALISATION,
        P.P1A_TILT_BACK,
        "start_pose_bucket_full",
        "start pose reached, bucket full",
    ),
    Edge(
        P.P0_INITIALISATION,
        P.P1_BUCKET_FILLING,
        "start_pose_bucket_empty",
        "start pose reached, bucket empty",
    ),
    Edge(P.P1_BUCKET_FILLING, P.P1A_TILT_BACK, "bucket_full", "bucket full"),
    Edge(P.P1_BUCKET_FILLING, P.P1A_TILT_BACK, "filling_time_up", "filling time up"),
    Edge(P.P1_BUCKET_FILLING, P.P1A_TILT_BACK, "bucket_curled_in", "bucket curled in"),
    Edge(P.P1A_TILT_BACK, P.P2_LEAVING_BANK, "fully_tilted_back", "bucket fully tilted back"),
    Edge(P.P1A_TILT_BACK, P.P2_LEAVING_BANK, "tilt_at_end_stop", "bucket at its end stop"),
    Edge(
        P.P2_LEAVING_BANK,
        P.P2A_TURN_LIMITED,
        "r_c_not_achievable",
        "r_c not achievable",
        internal=True,
    ),
    Edge(
        P.P2A_TURN_LIMITED,
        P.P2_LEAVING_BANK,
        "r_c_achievable",
        "turn achievable",
        internal=True,
    ),
    Edge(
        P.P2_LEAVING_BANK,
        P.P3_RETARDATION,
        "path_suffices_for_lift",
        "remaining path suffices for the lift",
    ),
    Edge(
        P.P2_LEAVING_BANK,
        P.P3_RETARDATION,
        "reversed_far_enough",
        "reversed as far as the path allows; the approach paces itself to the lift",
    ),
    Edge(
        P.P2_LEAVING_BANK,
        P.P3_RETARDATION,
        "forward_arc_closing",
        "reversing on only tightens the forward arc",
    ),
    Edge(
        P.P2A_TURN_LIMITED,
        P.P3_RETARDATION,
        "reversed_far_enough",
        "a limited V's forward arc achievable: forward now, the approach paced to the lift",
    ),
    Edge(
        P.P2A_TURN_LIMITED,
        P.P3_RETARDATION,
        "forward_arc_closing",
        "reversing on only tightens the forward arc",
    ),
    Edge(P.P3_RETARDATION, P.P4_REVERSING, "slow_enough_to_shift", "speed low enough to shift"),
    Edge(P.P4_REVERSING, P.P5_TOWARDS_RECEIVER, "moving_forward", "moving forward"),
    Edge(
        P.P5_TOWARDS_RECEIVER,
        P.P6_BUCKET_EMPTYING,
        "at_receiver_bucket_high",
        "at the receiver, bucket high enough",
        actions=("judge_arrival",),
    ),
    Edge(
        P.P5_TOWARDS_RECEIVER,
        P.P5A_LIFT_AT_RECEIVER,
        "at_receiver_bucket_low",
        "at the receiver, bucket too low",
        actions=("judge_arrival",),
    ),
    Edge(P.P5A_LIFT_AT_RECEIVER, P.P6_BUCKET_EMPTYING, "bucket_high_enough", "bucket high enough"),
    Edge(
        P.P6_BUCKET_EMPTYING,
        P.P7_LEAVING_RECEIVER,
        "bucket_emptied",
        "bucket emptied",
        actions=("count_cycle",),
    ),
    Edge(
        P.P6_BUCKET_EMPTYING,
        P.FINISHED,
        "cycles_done",
        "target number of cycles done",
        actions=("count_cycle",),
    ),
    Edge(
        P.P6_BUCKET_EMPTYING,
        P.FINISHED,
        "receiver_full",
        "the receiver is full",
        actions=("count_cycle",),
    ),
    Edge(
        P.P7_LEAVING_RECEIVER,
        P.P8_RETARDATION_AND_REVERSING,
        "return_path_suffices_for_lowering",
        "return path achievable, bucket down",
    ),
    Edge(P.P8_RETARDATION_AND_REVERSING, P.P9_TOWARDS_BANK, "moving_forward", "moving forward"),
    Edge(P.P9_TOWARDS_BANK, P.P10_RETARDATION_AT_BANK, "near_bank", "near the bank"),
    Edge(
        P.P10_RETARDATION_AT_BANK,
        P.P1_BUCKET_FILLING,
        "bucket_at_pile_face",
        "bucket at the pile face",
    ),
)

#: Event of the engine: no phase change for ``session.stall_time`` (liveness).
NO_PROGRESS = "no_progress"
#: Event of the engine: full throttle in gear, brake released, and the machine standing
#: for ``supervision.push_time`` outside the pile (stuck, or against an obstacle).
PUSHING_AT_STANDSTILL = "pushing_at_standstill"
#: Event of the engine: the machine reports a collision (VEHICLE_MOTION.Collision).
COLLISION = "collision"
#: The supervision's events and what the operator perceived, in the order it checks them.
SUPERVISION_EVENTS: Mapping[str, str] = {
    COLLISION: "the machine reports a collision",
    PUSHING_AT_STANDSTILL: "full throttle in gear at standstill",
    NO_PROGRESS: "no progress",
}

#: The phases the machine's state can go missing in: all but the waiting and the ends.
INTERRUPTIBLE: tuple[Phase, ...] = tuple(
    p for p in Phase if p not in (P.WAITING_FOR_MACHINE, P.FINISHED, P.NO_PROGRESS)
)

#: The operator gives up (holds the machine for good) when its supervision says so.
GIVING_UP: tuple[Edge, ...] = tuple(
    Edge(p, P.NO_PROGRESS, event, reason)
    for event, reason in SUPERVISION_EVENTS.items()
    for p in INTERRUPTIBLE
)

#: Waiting for the machine, and back to the phase that was interrupted (a shallow-history
#: resume; the lift/drive ratio restarts from fresh samples).
INTERRUPTIONS: tuple[Edge, ...] = (
    *(
        Edge(p, P.WAITING_FOR_MACHINE, MACHINE_STATE_LOST, "machine state missing")
        for p in INTERRUPTIBLE
    ),
    *(
        Edge(
            P.WAITING_FOR_MACHINE,
            p,
            MACHINE_STATE_RETURNED,
            "machine state returned",
            actions=("forget_lift_ratio",),
        )
        for p in INTERRUPTIBLE
    ),
)

#: Every declared edge.
TRANSITIONS: tuple[Edge, ...] = CYCLE + INTERRUPTIONS + GIVING_UP

#: Actions run on entering any phase (the end stops are judged anew in every phase).
EVERY_ENTRY: tuple[str, ...] = ("rearm_end_stops",)

#: Entry actions of a phase, by name, in order (not over an internal edge).
ON_ENTRY: Mapping[Phase, tuple[str, ...]] = {
    P.P2_LEAVING_BANK: ("plan_outbound_leg", "reverse_on_eq5_arc", "restart_lift_ratio"),
    P.P7_LEAVING_RECEIVER: ("plan_return_leg", "reverse_on_eq5_arc"),
    P.P9_TOWARDS_BANK: ("plan_return_leg",),
}


class TransitionTable:
    """The declared edges with their lookups; checked once when built."""

    def __init__(
        self,
        edges: Iterable[Edge] = TRANSITIONS,
        on_entry: Mapping[Phase, tuple[str, ...]] = ON_ENTRY,
        every_entry: tuple[str, ...] = EVERY_ENTRY,
    ) -> None:
        self.edges = tuple(edges)
        self.on_entry = dict(on_entry)
        self.every_entry = every_entry
        self._by_event: dict[tuple[Phase, str], list[Edge]] = {}
        for e in self.edges:
            same = self._by_event.setdefault((e.source, e.event), [])
            if any(o.target is e.target for o in same):
                raise ValueError(f"{e.source.value} -> {e.target.value} on {e.event!r} twice")
            same.append(e)
        if self.on_entry.get(P.WAITING_FOR_MACHINE) or any(
            e.actions for e in self.edges if e.target is P.WAITING_FOR_MACHINE
        ):
            raise ValueError("entering WAITING_FOR_MACHINE runs no actions")

    def edge(self, source: Phase, event: str, target: Phase | None = None) -> Edge:
        """The edge ``event`` takes from ``source`` (to ``target``, where one event leads to
        several: the resume); :class:`UndeclaredTransition` when there is none."""
        found = [
            e
            for e in self._by_event.get((source, event), [])
            if target is None or e.target is target
        ]
        if len(found) == 1:
            return found[0]
        if len(found) > 1:
            targets = ", ".join(e.target.value for e in found)
            raise ValueError(f"{event!r} from {source.value} leads to {targets}: name one")
        raise UndeclaredTransition(source, event, target, self.describe_from(source))

    def edges_from(self, source: Phase) -> list[Edge]:
        return [e for e in self.edges if e.source is source]

    def describe_from(self, source: Phase) -> str:
        return ", ".join(f"{e.event} -> {e.target.value}" for e in self.edges_from(source))

    def action_names(self) -> set[str]:
        """Every action the table names (entry, edge and every-entry actions)."""
        names = set(self.every_entry)
        for e in self.edges:
            names.update(e.actions)
        for actions in self.on_entry.values():
            names.update(actions)
        return names


#: The operator's table.
TABLE = TransitionTable()
