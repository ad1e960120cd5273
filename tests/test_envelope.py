"""The envelope (issue 10), judged from the bus frames (:mod:`loaderbus.envelope`).

A grid over the envelope's corners and centre runs bus-less (the co-simulation master: the
same frames as over the bus, faster), one cycle each, with a sample over the in-process
bus; every point must finish its cycle with the bucket in the truck. Points 1-5 of the
issue are asserted where the operator meets them today; ``bench/envelope.py`` prints the
whole table with what each point misses.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import pytest

from dbc.parameters import ConfigError
from dbc.vectors import Controls
from dbc.workplace import load_workplace
from loaderbus.envelope import check_cycle, run_point
from loaderbus.summary import CycleSummary
from plant_ecu.environment import Site
from plant_ecu.loader import WheelLoader
from plant_ecu.params import load_machine, machine_params

CORNERS = [
    ("layout.a=4", "layout.b=7"),
    ("layout.a=4", "layout.b=18"),
    ("layout.a=16", "layout.b=7"),
    ("layout.a=16", "layout.b=18"),
]
MACHINES = [
    ("lift_control.scale=1.0", "engine.torque_scale=1.0"),
    ("lift_control.scale=0.35", "engine.torque_scale=0.7"),
]
SITES = [
    ("pile.density=1500", "receiver.height=2.5"),
    ("pile.density=2600", "receiver.height=2.98"),
]
STYLES = [
    ("style.mode=rough", "style.reaction_time=0.15"),
    ("style.mode=smooth", "style.reaction_time=0.4"),
]

GRID = [
    (*corner, *machine, *site, *style)
    for corner in CORNERS
    for machine in MACHINES
    for site, style in ((SITES[0], STYLES[0]), (SITES[1], STYLES[1]))
] + [
    ("layout.a=10", "layout.b=12.5", "lift_control.scale=0.7", "engine.torque_scale=0.85"),
    (
        "layout.a=10",
        "layout.b=12.5",
        "chassis.articulation_max=30",
        "knowledge.max_articulation=30",
    ),
    (
        "layout.a=10",
        "layout.b=12.5",
        "chassis.articulation_max=40",
        "knowledge.max_articulation=40",
    ),
    ("layout.a=10", "layout.b=12.5", "pile.density=2050", "style.reaction_time=0.3"),
    ("layout.a=4", "layout.b=12.5"),
    ("layout.a=16", "layout.b=12.5"),
    ("layout.a=10", "layout.b=7"),
    ("layout.a=10", "layout.b=18"),
    ("layout.a=10", "layout.b=10"),
    ("layout.a=7", "layout.b=15"),
    ("layout.a=13", "layout.b=9"),
    ("layout.a=10", "layout.b=12.5", "style.mode=smooth"),
    ("layout.a=10", "layout.b=12.5", "receiver.height=2.5"),
    ("layout.a=10", "layout.b=12.5", "lift_control.scale=0.35"),
]


@pytest.mark.parametrize("sets", GRID, ids=lambda s: " ".join(s))
def test_every_point_of_the_envelope_completes_its_cycle_into_the_truck(
    sets: tuple[str, ...],
) -> None:
    summary, cfg = run_point(sets, cycles=1)
    assert summary.end.reason == "finished", summary.end
    (c,) = summary.cycles
    assert c.completed
    assert c.payload_t > 0.8 * cfg["operator"]["filling"]["full_fraction"] * 7.8 * 0.9
    assert c.spilled_kg < 0.05 * 1000.0 * c.payload_t
    assert c.arrival is not None and abs(c.arrival.z_m - 1.5) < 2.5
    # points 1-4 (arrival, the paper's path, the harmony diagram, emptying) hold at every
    # point of the grid (one cycle: point 5, the return, is the multi-cycle tests')
    assert check_cycle(c, cfg, last=True) == []


def test_the_grid_covers_the_envelope() -> None:
    assert len(GRID) >= 30


def test_over_the_bus_a_corner_gives_what_the_bus_less_master_gives() -> None:
    sets = ("layout.a=16", "layout.b=18", "style.mode=smooth")
    bus, _ = run_point(sets, cycles=1, over_bus=True)
    fast, _ = run_point(sets, cycles=1)
    assert bus.to_dict() == fast.to_dict()


@pytest.mark.parametrize("sets", [(), ("layout.b=14",), ("layout.a=16", "layout.b=18")])
def test_points_1_to_4_hold_on_the_default_machine(sets: tuple[str, ...]) -> None:
    summary, cfg = run_point(sets, cycles=1)
    assert check_cycle(summary.cycles[0], cfg, last=True) == []


def test_a_truck_above_the_dump_clearance_is_refused_before_the_run() -> None:
    wp = load_workplace(sets=["receiver.height=3.1"])
    with pytest.raises(ConfigError, match=r"dump clearance, 2\.99 m"):
        WheelLoader(machine_params(load_machine()), wp)


def test_spill_is_booked_for_the_share_of_the_edge_past_the_body() -> None:
    wp = load_workplace()
    site = Site(wp)
    half = 1.6
    end = wp.receiver_x_max
    assert site.receiver_share(wp.b, -1.0, math.pi / 2, half) == pytest.approx(1.0)
    assert site.receiver_share(end, -1.0, math.pi / 2, half) == pytest.approx(0.5)
    assert site.receiver_share(end + 2 * half, -1.0, math.pi / 2, half) == 0.0


def test_a_bucket_dumped_half_past_the_bodys_end_spills_half() -> None:
    wp = load_workplace()
    plant = WheelLoader(machine_params(load_machine()), wp)
    # the front axle on the stop line (approach.stop_distance): the edge over the body
    plant.place(x=wp.receiver_x_max, z=1.5, theta_deg=90.0, pin_height=4.2, bucket_angle_deg=44.0)
    plant.place(payload_kg=7000.0)
    plant.step(Controls(tilt=-1.0, brake=1.0, throttle=1.0), 4.0)
    internals = plant.internals()
    spilled, landed = internals["spilled_kg"], plant.payload.receiver_kg
    dropped = 7000.0 - plant.payload.bucket_kg
    assert dropped > 0.9 * 7000.0 and spilled + landed == pytest.approx(dropped, abs=1.0)
    assert spilled == pytest.approx(0.5 * dropped, rel=0.1)


def _drawn_point(
    a: float,
    b: float,
    lift: float,
    torque: float,
    articulation: float,
    board: float,
    style: str,
    reaction: float,
    density: float,
) -> tuple[str, ...]:
    """A point as ``bench/envelope.py --random`` draws it (its parameters, in its order;
    the articulation limit on the machine and in the operator's knowledge alike)."""
    return (
        f"layout.a={a}",
        f"layout.b={b}",
        f"lift_control.scale={lift}",
        f"engine.torque_scale={torque}",
        f"chassis.articulation_max={articulation}",
        f"knowledge.max_articulation={articulation}",
        f"receiver.height={board}",
        f"style.mode={style}",
        f"style.reaction_time={reaction}",
        f"pile.density={density}",
    )


def test_a_limited_v_that_turns_a_hair_short_of_its_limit_does_not_reverse_for_ever() -> None:
    """A limited V (no aim through O) reverses on an arc planned to end tangent to the
    forward arc at the turning limit; where it ends a hair short of it, the estimation
    found the arc not drivable while the steering held the machine straight, and phase 2a
    reversed along that straight until the session gave up (found with bench/envelope.py
    --random 40 --seed 4 --cycles 3: the third cycle). In 2a the reversing arc is planned
    again to a wider forward arc."""
    sets = _drawn_point(6.67, 15.65, 0.779, 0.956, 38.9, 2.83, "rough", 0.374, 2274)
    summary, cfg = run_point(sets, cycles=3)
    assert summary.end.reason == "finished", summary.end
    assert len(summary.cycles) == 3
    for c in summary.cycles:
        assert not [m for m in check_cycle(c, cfg, last=True) if m.startswith("2:")]
        assert sum(p.end_s - p.start_s for p in c.phases if p.name == "P2A_TURN_LIMITED") < 3.0


def test_the_operator_learns_where_its_machine_arrives_and_fills_the_body_to_its_ends() -> None:
    """Every arrival used to end 0.4-0.5 m past its aim point (the terminal squaring turns
    tighter than the arc it ends), which put the last pass of a 4-pass spread with its
    edge past the body's end; following the arc within the terminal band, and the
    reversing arc planned again from each pose, left 0.14-0.26 m of it (the steering's
    lag). The operator sees each miss and aims the next pass short by it
    (perception.aim_learning): from the second pass on, each arrives near its aim, and
    every pass has its whole cutting edge over the body."""
    summary, cfg = run_point((), cycles=4)
    assert summary.end.reason == "finished", summary.end
    offsets = [c.arrival.lateral_offset_m for c in summary.cycles if c.arrival is not None]
    assert len(offsets) == 4
    assert all(abs(o) <= 0.15 for o in offsets[1:]), offsets
    for i, c in enumerate(summary.cycles):
        misses = check_cycle(c, cfg, last=i == 3)
        assert not [m for m in misses if m.startswith("1:")], misses
    # and without the learning the first pass's miss repeats, every pass past its aim,
    # by more in all than the learning leaves
    blind, cfg = run_point(("perception.aim_learning=0",), cycles=4)
    unlearnt = [c.arrival.lateral_offset_m for c in blind.cycles if c.arrival is not None]
    assert len(unlearnt) == 4 and min(unlearnt) > 0.1, unlearnt
    assert sum(map(abs, offsets[1:])) < 0.8 * sum(unlearnt[1:]), (offsets, unlearnt)


def test_lifting_on_the_last_metres_does_not_drive_the_machine_through_the_stop_line() -> None:
    """The paced lift may still be lifting on the last metres, where the operator keeps
    the throttle for the pump. With the drive engaged, that throttle drove the machine
    0.6 m through its stop line (arrival at z 0.92 m) and into the side board when it
    left (a collision, the session given up); the drive is declutched instead."""
    sets = _drawn_point(4.27, 14.15, 0.356, 0.964, 33.2, 2.83, "smooth", 0.331, 2080)
    summary, cfg = run_point(sets, cycles=2)
    assert summary.end.reason == "finished", summary.end
    stop = cfg["operator"]["approach"]["stop_distance"]
    tolerance = cfg["operator"]["approach"]["arrival_tolerance"]
    for c in summary.cycles:
        assert c.arrival is not None
        assert c.arrival.z_m >= stop - tolerance - 0.05, c.arrival
        assert c.wait_at_receiver_s <= 2.0


def test_the_default_session_meets_points_1_to_5_in_every_cycle() -> None:
    """Four passes onto the default truck, returns included (point 5: the bank reached
    on its line, square, straight). The return judges its phase 8 where the machine will
    stand once braked (``return.stop_decel``): judged where it was, the first return,
    with the shaken emptying's timing, stopped past its forward arc and reached the bank
    6.1 deg off square."""
    _every_cycle_meets_points_1_to_5((), 4)


def _every_cycle_meets_points_1_to_5(sets: tuple[str, ...], cycles: int) -> list[CycleSummary]:
    """Run ``sets`` for ``cycles`` cycles, all completed, each meeting points 1-5 (the
    last judged as the last): the cycles."""
    summary, cfg = run_point(sets, cycles=cycles)
    assert summary.end.reason == "finished", summary.end
    assert len(summary.cycles) == cycles
    for i, c in enumerate(summary.cycles):
        assert check_cycle(c, cfg, last=i == cycles - 1) == [], i
    return summary.cycles


def test_a_return_that_comes_in_off_square_backs_off_and_reaches_the_pile_square() -> None:
    """A receiver near the bank (b below 11 m): the return's limited V leaves the last
    approach too little room, and it came onto the bank line 10 deg off square. The
    operator now backs off straight (``return.shunt_distance``) and comes in again: the
    first return meets point 5; with the back-off disabled it does not."""
    sets = _drawn_point(5.39, 8.84, 0.507, 0.923, 34.2, 2.55, "smooth", 0.352, 2097)
    summary, cfg = run_point(sets, cycles=2)
    assert summary.end.reason == "finished", summary.end
    first = summary.cycles[0]
    assert check_cycle(first, cfg, last=False) == []
    bank = first.bank_arrival
    assert bank is not None and abs(bank.theta_deg) <= 5.0
    control, cfg0 = run_point((*sets, "return.shunt_heading=90"), cycles=2)
    assert any(m.startswith("5:") for m in check_cycle(control.cycles[0], cfg0, last=False))


def test_a_limited_v_close_to_the_receiver_line_gives_up_straight_instead_of_running_away() -> None:
    """Close to the receiver line (b = 7.3 m, a = 4.43 m) no V at the turning limit is
    drivable from where the hinge leaves the bank with the whole final straight: the
    reversing arc would have to be tighter than the machine turns. Planned as if it
    were, the reversing turn held full lock past the V's tangent, reversed 22 m and came
    in 1.9 m past its aim, the whole bucket over the truck's end (found with
    bench/envelope.py --random 40 --seed 1 --cycles 2). The operator gives up part of
    the straight before the stop line instead (:meth:`operator_ecu.leg.Leg.make`)."""
    sets = _drawn_point(4.43, 7.30, 0.652, 0.796, 32.7, 2.68, "rough", 0.290, 1760)
    for c in _every_cycle_meets_points_1_to_5(sets, 2):
        assert c.reverse_distance_m < 12.0


def test_a_limited_v_on_its_tangent_is_judged_against_the_machines_own_turn() -> None:
    """A limited V's forward arc is planned at the turning limit the operator plans on;
    on the V's tangent the straight-first Eq. 8 arc is that same radius wherever the
    machine is, so judged against it the second cycle here found it not drivable a hair
    off the tangent, reversed 46 m in phase 2a and came in 22 m past its aim (found with
    bench/envelope.py --random 40 --seed 2 --cycles 2). The estimation judges a limited V
    against the turn the operator knows the machine has, without its planning margin."""
    sets = _drawn_point(7.90, 8.50, 0.682, 1.0, 30.2, 2.82, "rough", 0.399, 1990)
    for c in _every_cycle_meets_points_1_to_5(sets, 2):
        assert sum(p.end_s - p.start_s for p in c.phases if p.name == "P2A_TURN_LIMITED") < 3.0


def test_the_smooth_hand_turns_in_as_early_as_its_steering_lags() -> None:
    """The smooth hand ramps the steering lever and closes on the articulation it wants
    proportionally, so its articulation builds later than a lever thrown at once. Turning
    in as early as the rough hand must, a smooth limited V at the turning limit came in
    late, overshot square and stopped 0.68 m past its first aim, the cutting edge beyond
    the body's near end (found with bench/envelope.py --random 40 --seed 2 --cycles 2).
    The operator counts its own hand's lag (``Steering.hand_lag``)."""
    sets = _drawn_point(8.48, 14.88, 0.441, 0.803, 31.2, 2.93, "smooth", 0.180, 1589)
    for c in _every_cycle_meets_points_1_to_5(sets, 2):
        assert c.arrival is not None and abs(c.arrival.lateral_offset_m) < 0.4


def test_a_machine_that_pulls_away_at_the_stop_line_is_braked_before_it_counts_as_arrived() -> None:
    """The smooth hand waits at the safe line while the bucket rises; once it is high the
    stop line moves on over the body and the machine pulls away again, gaining 0.06 m/s a
    tick. Seeing frames a tick old at 0.19 m/s, the operator counted the fifth of six
    passes arrived while the machine ran at 0.31 m/s (found with bench/envelope.py
    --random 40 --seeds 1-2 --cycles 6). It now judges the speed it will have by the time
    it acts, and brakes first (the truck is full after five)."""
    sets = _drawn_point(14.17, 15.40, 0.516, 0.849, 31.3, 2.72, "smooth", 0.347, 1603)
    summary, _cfg = run_point(sets, cycles=6)
    assert summary.end.reason == "finished", summary.end
    arrivals = [c.arrival for c in summary.cycles]
    assert len(arrivals) >= 5 and all(a is not None for a in arrivals)  # the truck full
    assert max(abs(a.speed_mps) for a in arrivals if a is not None) < 0.3, arrivals


def test_a_smooth_hand_that_squares_up_on_the_last_metre_comes_to_rest_straight() -> None:
    """a = 6.35 m, b = 11.07 m, smooth: the first pass came square on its last metre with
    the terminal rule still steering back; braking at the line, the lever stayed on that
    rule and the articulation swung on through zero, and the operator counted the pass
    arrived as it passed 1.5 deg: it came to rest at -3.1 deg (found with
    bench/envelope.py --random 40 --seeds 6-10 --cycles 2). At the line the operator now
    steers straight, and counts the machine arrived only once the articulation it will
    come to rest at is within approach.centre_articulation."""
    sets = _drawn_point(6.35, 11.07, 0.973, 0.954, 38.5, 2.65, "smooth", 0.249, 1922)
    summary, _cfg = run_point(sets, cycles=2)
    assert summary.end.reason == "finished", summary.end
    arrivals = [c.arrival for c in summary.cycles]
    assert len(arrivals) == 2 and all(a is not None for a in arrivals)
    # within the tolerance the operator keeps (1.5 deg) and the lever's deadband
    assert max(abs(a.articulation_deg) for a in arrivals if a is not None) <= 2.0, arrivals


def test_a_v_whose_forward_arc_tightens_as_it_reverses_on_goes_forward_instead() -> None:
    """Three passes at a = 4.43 m, b = 7.30 m: the second, aimed at 7.3 m, reversed at
    the turning limit with its steering lagging; the tangent it was planned for was out
    of reach and the forward arc only tightened as it reversed on. It reversed 37 m in
    phase 2a, until it was square, and came down 7.3 m beside its aim (found with
    bench/envelope.py --random 40 --seeds 1-2 --cycles 6). The operator goes forward
    once the forward arc begins to tighten (``outbound.closing``), as on the return: every
    pass keeps the paper's path (point 2) and comes in within 1.5 m of its aim (the
    second 1.3 m past it, the cutting edge a little past the body's end: the forward arc
    it got is tighter than the machine turns)."""
    sets = _drawn_point(4.43, 7.30, 0.652, 0.796, 32.7, 2.68, "rough", 0.290, 1760)
    summary, cfg = run_point(sets, cycles=3)
    assert summary.end.reason == "finished", summary.end
    assert len(summary.cycles) == 3
    for i, c in enumerate(summary.cycles):
        misses = check_cycle(c, cfg, last=i == 2)
        assert not [m for m in misses if m.startswith("2:")], (i, misses)
        assert c.reverse_distance_m < 12.0
        assert c.arrival is not None and abs(c.arrival.lateral_offset_m) < 1.5, c.arrival


def test_a_slow_lift_reverses_straight_on_and_drives_its_straight_first() -> None:
    """a = 5.77 m, b = 8.38 m, the lift at 0.425, six passes: the lift needs more path
    than the V at the turning limit gives, and the operator reverses on until it has it
    (the estimation routine). The fourth pass turned on while it did, towards the
    wider forward arc phase 2a had planned, until no forward path was left, and came
    down 8.4 m past its aim; the fifth reversed straight to 68 deg and squared up at once
    in the terminal band, 3.7 m short of its approach line (found with bench/envelope.py
    --random 40 --seeds 1-2 --cycles 6). It now reverses straight once the arc is
    achievable (outbound.holds_heading) and drives the straight first before it turns
    (Steering._closing_arc): every pass comes in over the body, on its aim."""
    sets = _drawn_point(5.77, 8.38, 0.425, 0.876, 39.9, 2.94, "rough", 0.293, 1746)
    for i, c in _six_passes_meeting(sets, ("1:", "2:"), at_least=5):
        assert c.arrival is not None and abs(c.arrival.lateral_offset_m) < 1.0, (i, c.arrival)


@functools.cache
def _tight_corner_six_passes() -> tuple[Any, dict[str, Any]]:
    """Six passes at a = 4.43 m, b = 7.30 m, a rough hand (bench/envelope.py --random 40
    --seeds 1-2 --cycles 6): bank and receiver close together, the V at the turning
    limit."""
    sets = _drawn_point(4.43, 7.30, 0.652, 0.796, 32.7, 2.68, "rough", 0.290, 1760)
    return run_point(sets, cycles=6)


def test_passes_at_the_turning_limit_come_in_on_their_aim_and_square() -> None:
    """Six passes at a = 4.43 m, b = 7.30 m: the last two reversals turned on while
    straightening out (phase 3), and their approaches, with no arc onto the line from
    that heading, squared up where they were: 3.6-4.1 m past their aim, the cutting edge
    past the body's end; earlier passes squared up from the turning limit 4-6 deg
    past square. Now an approach beside its line with no arc onto it drives an S-bend
    (Steering._onto_line), and one squaring up from the limit does not steer back in
    (approach.squaring_hold): every pass meets point 1, within 1 m of its aim."""
    summary, cfg = _tight_corner_six_passes()
    assert summary.end.reason == "finished", summary.end
    assert len(summary.cycles) >= 5  # the truck full
    for i, c in enumerate(summary.cycles):
        misses = check_cycle(c, cfg, last=i == len(summary.cycles) - 1)
        assert not [m for m in misses if m.startswith("1:")], (i, misses)
        assert c.arrival is not None and abs(c.arrival.lateral_offset_m) < 1.0, (i, c.arrival)


def test_a_limited_v_with_a_slow_lift_goes_forward_once_its_arc_is_achievable() -> None:
    """Four passes at a = 5.18 m, b = 7.07 m with a slow lift (0.43) and a smooth hand
    (bench/envelope.py --random 40 --seeds 11-14 --cycles 4, seed 12): the V is at the
    turning limit. Reversing on for the lift, the first two passes came down 1.6-2.0 m
    past their aim with the bucket past the body's end, and the fourth lost its arc while
    straightening out and reversed 37 m. Now each goes forward once its arc is
    achievable (judged from the hinge) and paces the approach to the lift: every pass
    meets points 1 and 2."""
    sets = _drawn_point(5.18, 7.07, 0.432, 0.818, 32.0, 2.73, "smooth", 0.267, 2197)
    for i, c in _four_passes_meeting_points_1_to_3(sets):
        assert c.reverse_distance_m < 15.0, (i, c.reverse_distance_m)


def test_a_limited_v_turns_in_at_the_turning_limit_when_its_planned_arc_is_tighter() -> None:
    """Four passes at a = 6.29 m, b = 13.30 m with a slow lift (0.37) and a rough hand
    (bench/envelope.py --random 40 --seeds 11-14 --cycles 4, seed 13): with the bucket
    still low, the approach's square point is before the safe line, and the straight-first
    arc onto the first pass's aim was tighter than the machine turns. Waiting for it, the
    pass turned in late and came in 0.7 m past its aim, the cutting edge off the body's
    start. Now it turns in for the tightest arc: every pass meets points 1-3 and comes in
    within 0.5 m of its aim."""
    sets = _drawn_point(6.29, 13.30, 0.372, 0.946, 34.8, 2.59, "rough", 0.151, 1646)
    for i, c in _four_passes_meeting_points_1_to_3(sets):
        assert c.arrival is not None and abs(c.arrival.lateral_offset_m) <= 0.5, (i, c.arrival)


def test_an_aim_the_v_cannot_reach_from_where_the_fill_ended_moves_out_along_the_body() -> None:
    """a = 4.26 m, b = 7.02 m, a heavy gravel (2575 kg/m3), six passes asked (a tight
    corner sweep, a in 4-5.5 m and b in 7-8.5 m, seed 101): the second pass aimed 1.7 m
    short (learnt from the first's overshoot), and the last two filled 1.2-1.6 m out of
    the pile; from there the V to their aims needed a reversing arc of 4.1-4.9 m against
    the machine's 6.7 m. Reversing on for it, three passes reversed 27-29 m, and two came
    down with the cutting edge 10 m beyond the truck's end. The operator now moves such
    an aim out along the body until the V is drivable (``Context.reachable``): every
    pass meets points 1 and 2."""
    sets = _drawn_point(4.26, 7.02, 0.988, 0.970, 32.5, 2.65, "rough", 0.220, 2575)
    for i, c in _six_passes_meeting(sets, ("1:", "2:"), at_least=4):
        assert c.reverse_distance_m < 12.0, (i, c.reverse_distance_m)


def test_a_partial_last_bucket_at_a_tight_corner_comes_in_over_the_body() -> None:
    """a = 4.39 m, b = 7.48 m, a slow lift (0.72), smooth, six passes asked (the truck is
    full after five; bench/envelope.py --random 40 --seeds 26-27 --cycles 6): the last,
    partial bucket filled 1.1 m out of the pile, and its V was at the turning limit. It
    lost the V's tangent, reversed 12.8 m and came in 1.3 m past its aim, the cutting
    edge over the body's end. Now the forward arc is judged where the machine will stand
    once braked (``Steering.stopping_pose``), and five passes are spread over the body
    (the buckets that fill it): every pass meets points 1-3."""
    sets = _drawn_point(4.39, 7.48, 0.719, 0.857, 33.9, 2.97, "smooth", 0.158, 1701)
    passes = _six_passes_meeting(sets, ("1:", "2:", "3:"), at_least=5)
    assert len(passes) == 5  # the truck full


def test_a_forward_arc_seen_while_reacting_to_its_loss_is_not_lost() -> None:
    """a = 4.35 m, b = 7.57 m, six passes asked (the truck full after four; the tight
    corner sweep, seed 101): reversing at the turning limit, the second pass saw its
    forward arc lost ("r_c not achievable"), and during the reaction time saw it
    achievable where it would stop. That arc lasted 0.2 s; the first event was acted on,
    and in phase 2a the arc never came back: it reversed 72.7 m. An event that leaves the
    manoeuvre now replaces a pending internal edge (``machine.supersedes``): every pass
    meets points 1-3 and reverses less than 12 m."""
    sets = _drawn_point(4.35, 7.57, 0.668, 0.817, 33.5, 2.55, "rough", 0.255, 2227)
    for i, c in _six_passes_meeting(sets, ("1:", "2:", "3:"), at_least=4):
        assert c.reverse_distance_m < 12.0, (i, c.reverse_distance_m)


def test_a_one_off_miss_is_learnt_only_as_far_as_a_machine_arrives_past() -> None:
    """a = 5.13 m, b = 7.28 m, a slow lift (0.52), rough, six passes asked (the truck
    full after four; the tight corner sweep, seed 102): the first pass came in 1.48 m
    past its aim. Learnt up to 1 m, the second pass aimed 1 m short of its dump position,
    a V tighter than the machine turns: it reversed 21.1 m, until it was square, and
    came straight in, 41.2 m outbound against 1.5 x the Eq. 5-7 path's 22.8 m. Learnt up
    to the 0.5 m a machine arrives past (``perception.aim_learning_limit``), every pass
    meets points 1-3."""
    sets = _drawn_point(5.13, 7.28, 0.519, 0.972, 36.9, 2.88, "rough", 0.180, 2396)
    passes = _six_passes_meeting(sets, ("1:", "2:", "3:"), at_least=4)
    first = passes[0][1].arrival
    assert first is not None and first.lateral_offset_m > 1.0  # the one-off miss


def test_a_long_limited_v_goes_forward_on_an_arc_with_the_margin_it_plans_on() -> None:
    """Four passes at a = 6.86 m, b = 14.75 m, a slow lift (0.52), smooth: a limited V
    with a long forward leg. Its forward arc judged where the machine will stand against
    the machine's own turn, the first pass went forward on an arc at the very limit and
    came in 0.5 m short of its aim, the cutting edge 0.07 m off the body's start (found
    with bench/envelope.py --random 40 --seeds 11-12 --cycles 4). Judged against the turn
    the operator plans on, every pass meets points 1-3 within 0.5 m of its aim."""
    sets = _drawn_point(6.86, 14.75, 0.517, 0.947, 39.6, 2.79, "smooth", 0.280, 2522)
    for i, c in _four_passes_meeting_points_1_to_3(sets):
        assert c.arrival is not None and abs(c.arrival.lateral_offset_m) <= 0.5, (i, c.arrival)


def _six_passes_meeting(
    sets: tuple[str, ...], points: tuple[str, ...], at_least: int
) -> list[tuple[int, CycleSummary]]:
    """Six passes asked at ``sets`` (the truck full after ``at_least`` or more), each
    asserted to meet ``points`` from its frames; the cycles, numbered from 0."""
    summary, cfg = run_point(sets, cycles=6)
    assert summary.end.reason == "finished", summary.end
    assert len(summary.cycles) >= at_least  # the truck full
    for i, c in enumerate(summary.cycles):
        misses = check_cycle(c, cfg, last=i == len(summary.cycles) - 1)
        assert not [m for m in misses if m.startswith(points)], (i, misses)
    return list(enumerate(summary.cycles))


def _four_passes_meeting_points_1_to_3(sets: tuple[str, ...]) -> list[tuple[int, CycleSummary]]:
    """Four passes at ``sets``, each asserted to meet points 1-3 from its frames; the
    cycles, numbered from 0."""
    summary, cfg = run_point(sets, cycles=4)
    assert summary.end.reason == "finished", summary.end
    assert len(summary.cycles) == 4
    for i, c in enumerate(summary.cycles):
        misses = check_cycle(c, cfg, last=i == len(summary.cycles) - 1)
        assert not [m for m in misses if m.startswith(("1:", "2:", "3:"))], (i, misses)
    return list(enumerate(summary.cycles))


def test_a_return_far_beside_its_line_backs_off_until_it_can_come_in_square() -> None:
    """Six passes at a = 4.43 m, b = 7.30 m: a return came onto the bank line 3.3 m
    beside it and 12 deg off square; its back-off went straight 8 m
    (``return.shunt_distance``) along that heading, further off, and both back-offs came
    in 11 deg off again (point 5; found with bench/envelope.py --random 40 --seeds 1-2
    --cycles 6). A back-off now goes on until the S-curve onto the bank line fits before
    the square point (``geometry.s_curve_length``): every return meets point 5."""
    summary, cfg = _tight_corner_six_passes()
    assert summary.end.reason == "finished", summary.end
    returns = summary.cycles[:-1]  # the last pass does not return
    assert len(returns) >= 4
    for i, c in enumerate(returns):
        misses = check_cycle(c, cfg, last=False)
        assert not [m for m in misses if m.startswith("5:")], (i, misses)
