"""Closed loop over the bus: plant ECU and operator ECU in one process, lock-step 20 ms.

Every run here is a :func:`loaderbus.session.run_session` over the ``virtual`` bus; the tests
read what happened from its frames only (:mod:`helpers.closed_loop`): per tick the
machine state the operator perceived (decoded as the operator ECU decodes it), the
controls it sent and the phase it reported. From the paper's start pose the loader
completes phases 0-6 and full cycles, never enters the receiver or drives into the pile,
arrives perpendicular with the bucket at dump height; and the paper's adaptation results
hold as directions (Fig. 15-17). One bus-less test steps ``OperatorModel`` directly, as
an FMU co-simulation would.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import replace
from functools import cache

import pytest
from helpers.closed_loop import BusRecordError, Run, bus_run, direct_run, records_from_session

from bus.codec import Packer, Parser
from dbc import contract
from dbc.signals import (
    CONTROL_MESSAGES,
    CONTROLS,
    Carrier,
    controls_from_values,
    controls_to_messages,
)
from dbc.vectors import MachineState
from dbc.workplace import load_workplace
from operator_ecu.levers import quick_changes, reversals
from operator_ecu.model import OperatorModel
from operator_ecu.phases import PAPER_PHASES, Phase

#: Largest heading error on arrival at the receiver (deg), the stated tolerance.
PERPENDICULAR_TOL_DEG = 3.0
#: Largest articulation left on arrival (deg): the paper's "arrive with zero articulation
#: and perpendicular to the load receiver".
ARTICULATION_TOL_DEG = 3.0
#: Largest offset of the front axle from the dump position b_k on arrival (m).
APPROACH_LINE_TOL_M = 1.0
#: A refill may fall short of the operator's "full" by the weighing's last steps (kg).
REFILL_TOL_KG = 50.0


@cache
def run(
    machine: Sequence[str] = (),
    operator: Sequence[str] = (),
    workplace: Sequence[str] = (),
    cycles: int = 1,
    max_time: float = 60.0,
) -> Run:
    """A lock-step session over the virtual bus, as per-tick records (shared by tests)."""
    return bus_run(machine, operator, workplace, cycles, max_time)


def b_k(r: Run, cycle: int = 0) -> float:
    """The dump position of ``cycle``, planned from the run's parameters."""
    return r.plan.dump_position(cycle)


def _assert_safe(r: Run) -> None:
    collisions = {s.collision for s in r.states}
    assert collisions == {"NONE"}, "touched the receiver or drove the machine into the pile"
    assert min(s.z_m for s in r.states) > 0.0  # never in the receiver (z < 0)
    assert min(s.x_m for s in r.states) > 0.0  # front axle never past the bank face


def _arrival(r: Run, after: int = 0) -> tuple[MachineState, bool]:
    """State on arrival at the receiver (end of phase 5), and whether 5a was needed."""
    i5 = r.first(Phase.P5_TOWARDS_RECEIVER, after)
    i = next(j for j in range(i5, len(r.phases)) if r.phases[j] is not Phase.P5_TOWARDS_RECEIVER)
    return r.states[i], r.phases[i] is Phase.P5A_LIFT_AT_RECEIVER


def reversing_point(r: Run) -> tuple[float, float]:
    i = r.first(Phase.P4_REVERSING)
    return r.states[i].x_m, r.states[i].z_m


def loading_path(r: Run) -> float:
    """Distance driven from leaving the bank to arriving at the receiver."""
    return r.travelled(r.first(Phase.P2_LEAVING_BANK), _arrival_index(r))


def _arrival_index(r: Run) -> int:
    i5 = r.first(Phase.P5_TOWARDS_RECEIVER)
    return next(j for j in range(i5, len(r.phases)) if r.phases[j] is not Phase.P5_TOWARDS_RECEIVER)


def _assert_paper_cycle(r: Run) -> None:
    """Phases 0-6 in the paper's order, safe, square and high enough on arrival."""
    assert r.finished and r.cycle_count == 1
    seq = [p for p in r.sequence() if p in PAPER_PHASES]
    # the paper's order; 2a and 5a are intermediate phases that may appear
    core: list[Phase] = []
    for p in seq:
        if p not in (Phase.P2A_TURN_LIMITED, Phase.P5A_LIFT_AT_RECEIVER) and (
            not core or core[-1] is not p
        ):
            core.append(p)
    assert core[:2] == [Phase.P0_INITIALISATION, Phase.P1A_TILT_BACK]
    assert core[2:] == [
        Phase.P2_LEAVING_BANK,
        Phase.P3_RETARDATION,
        Phase.P4_REVERSING,
        Phase.P5_TOWARDS_RECEIVER,
        Phase.P6_BUCKET_EMPTYING,
    ]
    _assert_safe(r)
    arrival, needed_5a = _arrival(r)
    assert abs(arrival.theta_deg - 90.0) <= PERPENDICULAR_TOL_DEG
    assert abs(arrival.articulation_deg) <= ARTICULATION_TOL_DEG  # the machine straight
    assert abs(arrival.x_m - b_k(r)) < APPROACH_LINE_TOL_M  # on the approach line
    i6 = r.first(Phase.P6_BUCKET_EMPTYING)
    assert r.states[i6].bucket_height_m >= r.plan.dump_height  # on arrival or after 5a
    if not needed_5a:
        assert arrival.bucket_height_m >= r.plan.dump_height
    # the material went into the receiver, none spilled on the way
    loaded = r.states[r.first(Phase.P2_LEAVING_BANK)].bucket_payload_kg
    assert loaded > 0.0
    assert r.states[-1].receiver_payload_kg >= 0.9 * loaded
    # reversed beyond the receiver (x > b), where the estimation routine runs
    assert reversing_point(r)[0] > b_k(r)


def test_paper_cycle_phases_0_to_6() -> None:
    _assert_paper_cycle(run())


def test_operator_model_step_without_a_bus_completes_the_paper_cycle() -> None:
    """FMU-readiness, bus-less on purpose: ``OperatorModel.step`` driving
    ``WheelLoader.step`` directly (no codec, no DBC, no runner) completes the same cycle
    with the same tolerances, and the same phases as over the bus."""
    r = direct_run()
    _assert_paper_cycle(r)
    assert r.sequence() == run().sequence()


def test_reversing_leg_follows_the_v_pattern() -> None:
    r = run()
    i2, i4 = r.first(Phase.P2_LEAVING_BANK), r.first(Phase.P4_REVERSING)
    reverse = r.states[i2:i4]
    assert all(s.speed_mps <= 0.05 for s in reverse)
    # theta turns from facing the bank towards the receiver while reversing (arc a)
    assert reverse[-1].theta_deg > 15.0
    # the loader moves away from the bank and the receiver line
    assert reverse[-1].x_m > reverse[0].x_m and reverse[-1].z_m > reverse[0].z_m
    # lifting all the way (rough style: full lever) until dump height
    lifts = [c.lift for c in r.controls[i2:i4]]
    assert max(lifts) == 1.0


def test_full_cycles_load_the_receiver_evenly() -> None:
    r = run(cycles=3, max_time=150.0)
    assert r.finished and r.cycle_count == 3
    seq = r.sequence()
    for p in (
        Phase.P7_LEAVING_RECEIVER,
        Phase.P8_RETARDATION_AND_REVERSING,
        Phase.P9_TOWARDS_BANK,
        Phase.P10_RETARDATION_AT_BANK,
        Phase.P1_BUCKET_FILLING,
    ):
        assert p in seq
    _assert_safe(r)
    # each cycle dumps further along the receiver, spread over its length
    dumps = [
        i
        for i in range(1, len(r.phases))
        if r.phases[i] is Phase.P6_BUCKET_EMPTYING
        and r.phases[i - 1] is not Phase.P6_BUCKET_EMPTYING
    ]
    assert len(dumps) == 3
    xs = [r.states[i].x_m for i in dumps]
    assert xs == sorted(xs) and xs[-1] - xs[0] > 0.6
    wp = load_workplace()
    assert wp.receiver_x_min < xs[0] and xs[-1] < wp.receiver_x_max
    # the receiver's load grows every cycle; later buckets come from the pile (phase 1)
    loads = [r.states[i].receiver_payload_kg for i in dumps] + [r.states[-1].receiver_payload_kg]
    assert all(b > a + 1000.0 for a, b in itertools.pairwise(loads))
    # every refill is what the operator calls full (filling.full_fraction of rated)
    params = r.plan.params
    full = params["filling"]["full_fraction"] * params["knowledge"]["rated_payload"]
    refills = [
        r.states[i].bucket_payload_kg
        for i in range(1, len(r.phases))
        if r.phases[i] is Phase.P2_LEAVING_BANK and r.phases[i - 1] is Phase.P1A_TILT_BACK
    ]
    assert len(refills) == 3  # all from the pile: the session starts with an empty bucket
    assert all(kg >= full - REFILL_TOL_KG for kg in refills)
    # each dump delivered the bucket but what the operator leaves in an "empty" one
    left = params["emptying"]["empty_fraction"] * params["knowledge"]["rated_payload"]
    assert all(b - a >= full - left - REFILL_TOL_KG for a, b in itertools.pairwise(loads))
    # the session's first fill (facing the pile on the start pose) and two returns
    assert len(r.entries(Phase.P1_BUCKET_FILLING)) == 3


#: Largest heading error on arrival back at the bank (deg).
BANK_PERPENDICULAR_TOL_DEG = 8.0
#: Largest offset from the line z = a on arrival back at the bank (m).
BANK_LINE_TOL_M = 1.0


def _bank_arrival(r: Run, ret: int) -> MachineState:
    """State on arriving back at the bank (entry of phase 1) on return ``ret`` (the first
    entry is the session's first fill, from the start pose)."""
    return r.states[r.entries(Phase.P1_BUCKET_FILLING)[ret + 1]]


@pytest.mark.parametrize("ret", [0, 1])
def test_every_return_reaches_the_bank_on_its_line(ret: int) -> None:
    arrival = _bank_arrival(run(cycles=3, max_time=150.0), ret)
    assert abs(arrival.z_m - load_workplace().a) < BANK_LINE_TOL_M


@pytest.mark.parametrize(
    "ret",
    [0, 1],
)
def test_every_return_arrives_at_the_bank_perpendicular(ret: int) -> None:
    arrival = _bank_arrival(run(cycles=3, max_time=150.0), ret)
    assert abs(arrival.theta_deg) < BANK_PERPENDICULAR_TOL_DEG


def _cycle_arrival(r: Run, cycle: int) -> MachineState:
    """State on arrival at the receiver in ``cycle`` (end of its last phase 5 before its
    bucket emptying)."""
    i6 = r.entries(Phase.P6_BUCKET_EMPTYING)[cycle]
    i5 = max(i for i in r.entries(Phase.P5_TOWARDS_RECEIVER) if i < i6)
    return _arrival(r, after=i5)[0]


@pytest.mark.parametrize("cycle", [0, 1, 2])
def test_every_cycle_arrives_perpendicular_on_its_approach_line(cycle: int) -> None:
    r = run(cycles=3, max_time=150.0)
    arrival = _cycle_arrival(r, cycle)
    assert abs(arrival.theta_deg - 90.0) <= PERPENDICULAR_TOL_DEG
    assert abs(arrival.x_m - b_k(r, cycle)) < APPROACH_LINE_TOL_M
    # the bucket at dump height when emptying starts (on arrival, or 5a lifted it)
    i6 = r.entries(Phase.P6_BUCKET_EMPTYING)[cycle]
    assert r.states[i6].bucket_height_m >= r.plan.dump_height


@pytest.mark.parametrize(
    "cycle",
    [
        0,
        1,
        2,
    ],
)
def test_every_cycle_arrives_with_the_machine_straight(cycle: int) -> None:
    arrival = _cycle_arrival(run(cycles=3, max_time=150.0), cycle)
    assert abs(arrival.articulation_deg) <= ARTICULATION_TOL_DEG


def test_fig15_two_receiver_positions_two_successful_paths() -> None:
    near = run()
    far = run(workplace=("layout.b=14.0",))
    for r in (near, far):
        assert r.finished
        _assert_safe(r)
        arrival, _ = _arrival(r)
        assert abs(arrival.theta_deg - 90.0) <= PERPENDICULAR_TOL_DEG
        assert abs(arrival.articulation_deg) <= ARTICULATION_TOL_DEG
        assert abs(arrival.x_m - b_k(r)) < APPROACH_LINE_TOL_M
    assert b_k(far) - b_k(near) == pytest.approx(4.0)
    assert _arrival(far)[0].x_m > _arrival(near)[0].x_m + 3.0
    assert reversing_point(far) != reversing_point(near)


#: The paper's start (Fig. 14-17): where bucket filling ended, the bucket full and at the
#: phase-0 pose; a session otherwise starts facing the pile with an empty bucket.
PAPER_START = ("start.bucket_full=true", "start.x=2.6")


def test_fig16_slower_lift_reverses_later_on_a_longer_path() -> None:
    base = run(workplace=PAPER_START)
    slow = run(machine=("lift_control.scale=0.5",), workplace=PAPER_START)
    assert slow.finished
    _assert_safe(slow)
    assert math.hypot(*reversing_point(slow)) > math.hypot(*reversing_point(base)) + 0.5
    assert loading_path(slow) > loading_path(base) + 1.0
    # the slower lift still reaches dump height at the receiver (5a only if misjudged)
    assert (
        slow.states[slow.first(Phase.P6_BUCKET_EMPTYING)].bucket_height_m >= slow.plan.dump_height
    )


def test_fig17_higher_bucket_at_phase_2_gives_a_shorter_path() -> None:
    low = run(machine=("lift_control.scale=0.5",), workplace=PAPER_START)
    high = run(
        machine=("lift_control.scale=0.5",),
        operator=("phase0.bucket_height=1.8",),
        workplace=PAPER_START,
    )
    assert high.finished
    _assert_safe(high)
    h2 = [r.states[r.first(Phase.P2_LEAVING_BANK)].bucket_height_m for r in (low, high)]
    assert h2[1] > h2[0] + 0.5
    assert math.hypot(*reversing_point(high)) < math.hypot(*reversing_point(low)) - 0.5
    assert loading_path(high) < loading_path(low) - 1.0


def test_smooth_style_completes_the_cycle() -> None:
    r = run(operator=("style.mode=smooth",))
    assert r.finished
    _assert_safe(r)
    levers = {c.lift for c in r.controls} | {c.steering for c in r.controls}
    assert any(0.0 < abs(v) < 1.0 for v in levers)  # proportional, not only on/off


def test_path_controller_completes_the_cycle_and_arrives_square() -> None:
    r = run(operator=("path_control.enabled=true",))
    assert r.finished
    _assert_safe(r)
    arrival, _ = _arrival(r)
    assert abs(arrival.theta_deg - 90.0) <= PERPENDICULAR_TOL_DEG
    assert abs(arrival.articulation_deg) <= ARTICULATION_TOL_DEG
    assert abs(arrival.x_m - b_k(r)) < APPROACH_LINE_TOL_M


@pytest.mark.parametrize("style", ["rough", "smooth"])
def test_levers_move_like_a_human_no_chatter_no_quick_reversal(style: str) -> None:
    r = run(operator=(f"style.mode={style}",), cycles=2, max_time=150.0)
    assert r.finished and r.cycle_count == 2
    _assert_safe(r)
    st = r.plan.params["style"]
    reaction = st["reaction_time"]
    # the shakes of the emptying (phase 6) are a practised flick of the tilt lever, not a
    # correction of what the operator saw: there, and only there, it reverses quickly
    shaking = [p is Phase.P6_BUCKET_EMPTYING for p in r.phases]
    t_rest = [t for t, sh in zip(r.t, shaking, strict=True) if not sh]
    tilt_rest = [c.tilt for c, sh in zip(r.controls, shaking, strict=True) if not sh]
    tilt_shaking = [c.tilt for c, sh in zip(r.controls, shaking, strict=True) if sh]
    t_shaking = [t for t, sh in zip(r.t, shaking, strict=True) if sh]
    assert reversals(t_shaking, tilt_shaking, reaction) >= 2  # once a cycle at least
    for lever in ("steering", "lift", "tilt"):
        values = [getattr(c, lever) for c in r.controls]
        assert any(v > 0 for v in values) and any(v < 0 for v in values)  # used both ways
        if lever == "tilt":
            assert reversals(t_rest, tilt_rest, reaction) == 0, lever
        else:
            assert reversals(r.t, values, reaction) == 0, lever
    if style == "rough":  # on/off strokes: every position held at least the dwell
        for lever in ("throttle", "brake", "steering", "lift", "tilt"):
            values = [getattr(c, lever) for c in r.controls]
            if lever == "tilt":
                assert quick_changes(t_rest, tilt_rest, st["lever_dwell"]) == 0, lever
            else:
                assert quick_changes(r.t, values, st["lever_dwell"]) == 0, lever
    else:  # the hand's rate limit: no lever jumps
        for lever in ("steering", "lift", "tilt"):
            values = [getattr(c, lever) for c in r.controls]
            dt = r.t[1] - r.t[0]
            pairs = zip(itertools.pairwise(values), itertools.pairwise(shaking), strict=True)
            # the shake's flick (phase 6, above) is the one jump of the tilt lever
            steps = [abs(b - a) for (a, b), sh in pairs if not (lever == "tilt" and any(sh))]
            # on the bus each position is rounded to its signal's resolution
            assert max(steps) <= st["lever_rate"] * dt + _lever_resolution(lever) + 1e-9, lever


def _lever_resolution(lever: str) -> float:
    """One step of the DBC signal that carries ``lever`` (in lever units, -1..1)."""
    db = contract.load_database()
    carrier = next(c for c in CONTROLS if c.field == lever)
    if isinstance(carrier, Carrier):
        name, per_unit = carrier.signal, carrier.scale
    else:  # a BJM1 axis: its position in % of full stroke
        name, per_unit = f"{carrier.prefix}Position", 100.0
    step = db.get_message_by_name(carrier.message).get_signal_by_name(name).scale
    return float(step) / per_unit


def test_closed_loop_is_deterministic() -> None:
    a = run.__wrapped__()
    b = run()
    assert a.session is not None and b.session is not None
    assert a.session.frames == b.session.frames  # bit-identical on the bus
    assert a.states == b.states and a.controls == b.controls and a.phases == b.phases


def test_the_records_are_what_the_operator_perceived_and_sent() -> None:
    """A fresh operator model stepped on the decoded states reproduces, tick by tick, the
    phases on the bus and (through the codec) the controls: the records are the
    operator's view, not a reconstruction that differs from it."""
    r = run()
    assert r.session is not None
    # lock-step throughout: every tick acknowledged, no state or controls lost
    assert r.session.plant.ack_timeouts == 0 and r.session.plant.sim_tick_resends == 0
    assert r.session.ticks == len(r.t)
    assert all(not f for f in r.faults)  # DM1_OPERATOR: machine state never lost
    assert all(not s.faults for s in r.states)  # no machine-side DM1 (watchdog, engine)
    replay = OperatorModel(r.plan.params, r.plan.workplace)
    packer, parser = Packer(), Parser(messages=CONTROL_MESSAGES)
    period_ns = round(contract.tick_period_s() * 1e9)
    for k, (t, s) in enumerate(zip(r.t, r.states, strict=True)):
        c = replay.step(t, s)
        for name, values in controls_to_messages(c).items():
            parser.update(k * period_ns, packer.pack(name, values, timestamp=t))
        assert replay.phase is r.phases[k], k
        assert controls_from_values(parser.values) == r.controls[k], k
    assert replay.finished and replay.cycle_count == r.cycle_count


def test_a_tick_without_the_operators_controls_is_no_record() -> None:
    """The records come from the frames: drop one MACHINE_CONTROLS frame and the tick it
    belonged to cannot be rebuilt (no silent reuse of the previous tick's controls)."""
    r = run()
    assert r.session is not None
    controls_id = contract.load_database().get_message_by_name("MACHINE_CONTROLS").frame_id
    dropped = next(
        i
        for i, f in enumerate(r.session.frames)
        if f.arbitration_id == controls_id and f.tick == 300
    )
    frames = r.session.frames[:dropped] + r.session.frames[dropped + 1 :]
    with pytest.raises(BusRecordError, match="tick 300: no valid MACHINE_CONTROLS"):
        records_from_session(replace(r.session, frames=frames), Run(r.plan, r.machine))


def test_later_buckets_are_filled_from_the_pile_to_a_realistic_fill_factor() -> None:
    r = run(cycles=3, max_time=150.0)
    machine = r.machine
    heaped_kg = machine["bucket"]["heaped_capacity"] * load_workplace().pile_density
    starts = [
        i
        for i in range(1, len(r.phases))
        if r.phases[i] is Phase.P1_BUCKET_FILLING and r.phases[i - 1] is not Phase.P1_BUCKET_FILLING
    ]
    assert len(starts) == 3  # the session's first fill and two after returns
    for i in starts:
        j = r.first(Phase.P2_LEAVING_BANK, i)
        assert 0.9 * heaped_kg <= r.states[j].bucket_payload_kg <= 1.05 * heaped_kg
        assert 2.0 < r.t[j] - r.t[i] < 9.0  # filling and tilt back, seconds
    # the engine is never dragged near its stall speed by the hydraulics or the pile
    assert min(s.engine_speed_rpm for s in r.states) > machine["engine"]["stall_speed"] + 200.0
