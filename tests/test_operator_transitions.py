"""The operator's state machine as data (:mod:`operator_ecu.transitions`) and the engine
that runs it (:mod:`operator_ecu.machine`), apart from the phases' decisions."""

from __future__ import annotations

import ast
import itertools
import re
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from dbc import contract
from dbc.vectors import Controls, MachineState
from dbc.workplace import Workplace, load_values
from operator_ecu.legs import UNITS
from operator_ecu.machine import MAX_CHAIN, PhaseMachine, Transition, Unit, UnitFactory
from operator_ecu.model import OperatorModel
from operator_ecu.params import load_operator
from operator_ecu.phases import Phase
from operator_ecu.transitions import (
    INTERRUPTIBLE,
    MACHINE_STATE_LOST,
    MACHINE_STATE_RETURNED,
    TABLE,
    Edge,
    TransitionTable,
    UndeclaredTransition,
)
from plant_ecu.loader import WheelLoader
from plant_ecu.params import load_machine_params

P = Phase
SEEN = MachineState()


def _declared(t: Transition) -> bool:
    return any(
        (e.source, e.target, e.reason) == (t.source, t.target, t.reason) for e in TABLE.edges
    )


def test_every_declared_edge_joins_two_phases_on_a_named_event() -> None:
    for e in TABLE.edges:
        assert isinstance(e.source, Phase) and isinstance(e.target, Phase), e
        assert re.fullmatch(r"[a-z][a-z0-9_]*", e.event), e
        assert e.reason, e
    assert set(UNITS) == set(Phase) - {P.WAITING_FOR_MACHINE}
    assert all(unit.phase is phase for phase, unit in UNITS.items())


def test_every_phase_but_finished_has_an_exit_and_every_phase_is_reached() -> None:
    for phase in Phase:
        exits = TABLE.edges_from(phase)
        assert bool(exits) is (phase not in (P.FINISHED, P.NO_PROGRESS)), phase
    reached, todo = {P.P0_INITIALISATION}, deque([P.P0_INITIALISATION])
    while todo:
        for e in TABLE.edges_from(todo.popleft()):
            if e.target not in reached:
                reached.add(e.target)
                todo.append(e.target)
    assert reached == set(Phase)


def test_the_special_edges_wait_from_every_phase_and_resume_to_it() -> None:
    assert set(INTERRUPTIBLE) == set(Phase) - {P.WAITING_FOR_MACHINE, P.FINISHED, P.NO_PROGRESS}
    for phase in INTERRUPTIBLE:
        assert TABLE.edge(phase, MACHINE_STATE_LOST).target is P.WAITING_FOR_MACHINE
        back = TABLE.edge(P.WAITING_FOR_MACHINE, MACHINE_STATE_RETURNED, phase)
        assert back.actions == ("forget_lift_ratio",)
    assert {e.source for e in TABLE.edges if e.target is P.FINISHED} == {P.P6_BUCKET_EMPTYING}
    with pytest.raises(ValueError, match="name one"):
        TABLE.edge(P.WAITING_FOR_MACHINE, MACHINE_STATE_RETURNED)


def test_events_lead_to_one_target_each_and_tables_are_checked() -> None:
    edge = TABLE.edge(P.P5_TOWARDS_RECEIVER, "at_receiver_bucket_high")
    assert edge.target is P.P6_BUCKET_EMPTYING
    with pytest.raises(ValueError, match="twice"):
        TransitionTable([edge, edge])
    lost = Edge(P.P0_INITIALISATION, P.WAITING_FOR_MACHINE, MACHINE_STATE_LOST, "x", ("a",))
    with pytest.raises(ValueError, match="runs no actions"):
        TransitionTable([lost])


def test_the_default_two_cycle_session_takes_only_declared_edges() -> None:
    """Bus-less, as an FMU would step it; the engine refuses an undeclared edge."""
    o = load_operator(sets=["session.cycles=2"])
    wp = Workplace.from_values(load_values())
    plant, model = WheelLoader(load_machine_params(), wp), OperatorModel(o, wp)
    dt = contract.tick_period_s()
    k = 0
    while not model.finished and k < 12000:
        c = model.step(k * dt, plant.state())
        plant.step(c, dt)
        k += 1
    assert model.finished and model.cycle_count == 2
    assert all(_declared(t) for t in model.transitions)
    taken = {(t.source, t.target) for t in model.transitions}
    assert (P.P1A_TILT_BACK, P.P2_LEAVING_BANK) in taken
    assert (P.P10_RETARDATION_AT_BANK, P.P1_BUCKET_FILLING) in taken
    assert (P.P6_BUCKET_EMPTYING, P.FINISHED) in taken


# --- the engine on toy units ------------------------------------------------------------------


@dataclass
class Toy:
    """A unit that returns the events it is given, one per step (then None)."""

    phase: Phase
    events: deque[str | None] = field(default_factory=deque)
    interrupted: Unit | None = None
    acted: int = 0

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        self.acted += 1
        return Controls(throttle=0.1 * self.acted), self.events.popleft() if self.events else None


class Actions:
    def __init__(self) -> None:
        self.called: list[tuple[str, float]] = []

    def __getattr__(self, name: str) -> object:
        if name.startswith("_"):
            raise AttributeError(name)
        return lambda t_s, seen: self.called.append((name, t_s))


CHAIN = [P.P0_INITIALISATION, P.P1_BUCKET_FILLING, P.P1A_TILT_BACK, P.P2_LEAVING_BANK]
CHAIN += [P.P3_RETARDATION, P.P4_REVERSING, P.P5_TOWARDS_RECEIVER]


def toy_machine(
    reaction: float, script: dict[Phase, list[str | None]], extra: tuple[Edge, ...] = ()
) -> tuple[PhaseMachine, dict[Phase, list[Toy]], Actions]:
    edges = [Edge(a, b, "go", f"{a.value} done") for a, b in itertools.pairwise(CHAIN)]
    edges += extra
    edges += [Edge(p, P.WAITING_FOR_MACHINE, MACHINE_STATE_LOST, "lost") for p in CHAIN]
    edges += [
        Edge(P.WAITING_FOR_MACHINE, p, MACHINE_STATE_RETURNED, "back", ("forget",)) for p in CHAIN
    ]
    table = TransitionTable(edges, {P.P3_RETARDATION: ("on_three",)}, ("every",))
    made: dict[Phase, list[Toy]] = {p: [] for p in CHAIN}

    def factory(phase: Phase) -> UnitFactory:
        def make(t_s: float, seen: MachineState, interrupted: Unit | None) -> Unit:
            unit = Toy(phase, deque(script.get(phase, [])), interrupted)
            made[phase].append(unit)
            return unit

        return make

    first = Toy(P.P0_INITIALISATION, deque(script.get(P.P0_INITIALISATION, [])))
    made[P.P0_INITIALISATION].append(first)
    actions = Actions()
    machine = PhaseMachine(
        table,
        {p: factory(p) for p in CHAIN},
        actions,
        reaction_time=reaction,
        initial=P.P0_INITIALISATION,
        initial_unit=first,
    )
    return machine, made, actions


def test_an_undeclared_event_is_refused_naming_source_event_and_what_is_declared() -> None:
    machine, _, _ = toy_machine(0.2, {P.P0_INITIALISATION: ["teleport"]})
    with pytest.raises(UndeclaredTransition) as e:
        machine.decide(0.0, SEEN, 0.02)
    text = str(e.value)
    assert "P0_INITIALISATION" in text and "'teleport'" in text and "no target declared" in text
    assert "go -> P1_BUCKET_FILLING" in text
    with pytest.raises(UndeclaredTransition, match=r"P1_BUCKET_FILLING -> FINISHED on event"):
        TABLE.edge(P.P1_BUCKET_FILLING, "bucket_full", P.FINISHED)


def test_the_model_refuses_a_phase_that_returns_an_undeclared_event() -> None:
    model = OperatorModel(load_operator(), Workplace.from_values(load_values()))
    model.machine.unit = Toy(P.P0_INITIALISATION, deque(["jump_to_the_receiver"]))
    with pytest.raises(UndeclaredTransition, match="jump_to_the_receiver"):
        model.step(0.0, MachineState(engine_speed_rpm=800.0))


def test_an_engine_needs_every_unit_and_every_named_action() -> None:
    table = TransitionTable([Edge(P.P0_INITIALISATION, P.P1_BUCKET_FILLING, "go", "x", ("a",))])
    with pytest.raises(TypeError, match="no unit for P1_BUCKET_FILLING"):
        PhaseMachine(
            table,
            {},
            Actions(),
            reaction_time=0.0,
            initial=P.P0_INITIALISATION,
            initial_unit=Toy(P.P0_INITIALISATION),
        )
    with pytest.raises(TypeError, match="action 'a'"):
        PhaseMachine(
            table,
            {},
            object(),
            reaction_time=0.0,
            initial=P.P0_INITIALISATION,
            initial_unit=Toy(P.P0_INITIALISATION),
        )


def test_the_old_phase_acts_for_the_reaction_time_then_the_target_is_entered() -> None:
    machine, made, actions = toy_machine(0.2, {P.P0_INITIALISATION: ["go", "go", "go"]})
    for i in range(10):
        machine.decide(round(i * 0.02, 9), SEEN, 0.02)
        assert machine.phase is P.P0_INITIALISATION
    c = machine.decide(0.2, SEEN, 0.02)
    assert machine.phase is P.P1_BUCKET_FILLING and c.throttle == pytest.approx(0.1)
    assert made[P.P0_INITIALISATION][0].acted == 10  # events meanwhile are not re-evaluated
    assert machine.transitions == [Transition(0.2, CHAIN[0], CHAIN[1], "P0_INITIALISATION done")]
    assert actions.called == [("every", 0.2)]


#: An internal edge (the same manoeuvre carrying on, like phases 2 and 2a).
INNER = Edge(P.P0_INITIALISATION, P.P1A_TILT_BACK, "inner", "carry on", internal=True)


def test_an_event_leaving_the_manoeuvre_replaces_a_pending_internal_edge() -> None:
    machine, _, _ = toy_machine(0.2, {P.P0_INITIALISATION: ["inner", "go"]}, (INNER,))
    for i in range(11):
        machine.decide(round(i * 0.02, 9), SEEN, 0.02)
        assert machine.phase is P.P0_INITIALISATION  # the reaction runs from the 2nd event
    machine.decide(0.22, SEEN, 0.02)
    assert machine.transitions == [Transition(0.22, CHAIN[0], CHAIN[1], "P0_INITIALISATION done")]


def test_an_internal_event_does_not_replace_a_pending_edge_that_leaves() -> None:
    machine, _, _ = toy_machine(0.2, {P.P0_INITIALISATION: ["go", "inner"]}, (INNER,))
    for i in range(11):
        machine.decide(round(i * 0.02, 9), SEEN, 0.02)
    assert machine.transitions == [Transition(0.2, CHAIN[0], CHAIN[1], "P0_INITIALISATION done")]


def test_zero_reaction_time_chains_at_most_max_chain_phases_per_step() -> None:
    script: dict[Phase, list[str | None]] = {p: ["go"] for p in CHAIN[:-1]}
    machine, _, actions = toy_machine(0.0, script)
    machine.decide(0.0, SEEN, 0.02)
    assert machine.phase is CHAIN[MAX_CHAIN - 1]  # four phases acted; the fourth's event waits
    assert [t.target for t in machine.transitions] == CHAIN[1:MAX_CHAIN]
    assert ("on_three", 0.0) not in actions.called
    machine.decide(0.02, SEEN, 0.02)  # the pending edge first, then on
    assert [t.target for t in machine.transitions][MAX_CHAIN - 1] is CHAIN[MAX_CHAIN]
    assert ("on_three", 0.02) in actions.called and machine.phase is CHAIN[-1]


def test_waiting_for_the_machine_drops_the_pending_event_and_resumes_the_phase() -> None:
    machine, made, actions = toy_machine(0.2, {P.P0_INITIALISATION: ["go"]})
    machine.decide(0.0, SEEN, 0.02)
    interrupted = made[P.P0_INITIALISATION][0]
    machine.interrupt(0.1)
    machine.interrupt(0.12)  # once
    assert machine.phase is P.WAITING_FOR_MACHINE and machine.unit is None
    with pytest.raises(RuntimeError, match="resume first"):
        machine.decide(0.14, SEEN, 0.02)
    machine.resume(0.5, SEEN)
    assert machine.phase is P.P0_INITIALISATION
    fresh = made[P.P0_INITIALISATION][-1]
    assert fresh is not interrupted and fresh.interrupted is interrupted
    machine.decide(0.5, SEEN, 0.02)
    assert machine.phase is P.P0_INITIALISATION  # the event before the loss was dropped
    assert [(t.target, t.reason) for t in machine.transitions] == [
        (P.WAITING_FOR_MACHINE, "lost"),
        (P.P0_INITIALISATION, "back"),
    ]
    assert actions.called == [("every", 0.5), ("forget", 0.5)]


def _first_party_imports(module: str) -> set[str]:
    path = Path(__file__).resolve().parents[1] / (module.replace(".", "/") + ".py")
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    names |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    return {n for n in names if n.split(".")[0] in ("dbc", "bus", "operator_ecu")}


def test_the_definition_knows_no_engine_and_the_engine_no_phase() -> None:
    assert _first_party_imports("operator_ecu.transitions") == {"operator_ecu.phases"}
    assert _first_party_imports("operator_ecu.machine") == {
        "dbc.vectors",
        "operator_ecu.phases",
        "operator_ecu.transitions",
    }
