"""The outbound approach's steering within ``approach.terminal_band`` (issue 10, point 1):
onto the approach line and square there, not square wherever the machine happens to be."""

from __future__ import annotations

import dataclasses
import math

import pytest

from dbc.vectors import MachineState
from operator_ecu import estimation, geometry
from operator_ecu.leg import Leg
from operator_ecu.params import load_operator, operator_params
from operator_ecu.steering import Steering

B = 9.0  # the approach line x = b of the leg


def _setup(
    theta_deg: float, off_line: float, to_square: float, speed: float = 2.5
) -> tuple[Steering, Leg, MachineState]:
    """A straight machine on the outbound approach, its whole machine ``theta_deg``, its
    hinge ``off_line`` metres from the approach line and ``to_square`` before the line
    where it is to be square, the bucket at dump height."""
    p = operator_params(load_operator())
    st = Steering(p, dump_height=4.0)
    ap = p.approach
    line = ap.stop_distance + st.lf + ap.final_straight
    leg = Leg(False, 12.0, B, ap.stop_distance, 20.0, 8.0, line, straight=ap.final_straight)
    th = math.radians(theta_deg)
    xh, zh = B + off_line, line + to_square
    seen = MachineState(
        x_m=xh - st.lf * math.cos(th),
        z_m=zh - st.lf * math.sin(th),
        theta_deg=theta_deg,
        speed_mps=speed,
        bucket_height_m=4.5,
    )
    return st, leg, seen


def _lands_at(st: Steering, x: float, theta: float, gamma_deg: float) -> float:
    """x where the hinge comes square (theta = 90 deg) holding ``gamma_deg``: a
    counter-clockwise circle of the articulation's radius, tangent to the heading."""
    r = geometry.radius_for_articulation(math.radians(gamma_deg), st.lf, st.lr)
    return x - r * (1.0 - math.sin(theta))


def _articulation(st: Steering, leg: Leg, seen: MachineState) -> float:
    return st.approach_articulation(leg, st.plan_course(leg, seen), seen, 0.02)


def test_within_the_terminal_band_a_wide_arc_is_followed_onto_the_line() -> None:
    # 20 deg short of square (inside the 30 deg band), 1.5 m off the line, room to turn
    st, leg, seen = _setup(70.0, 1.5, 12.0)
    x, _s_left, th = st.machine_pose(leg, seen)
    gamma = _articulation(st, leg, seen)
    assert gamma > 0.0
    assert _lands_at(st, x, th, gamma) == pytest.approx(B, abs=1e-3)
    # squaring up alone there comes square well before the line: the arrivals 1-2 m
    # past their aim of bench/envelope.py --random 40 (a reversal that ended with a
    # wide arc left)
    square = st.square_up(seen, geometry.HALF_PI - th)
    assert square > gamma
    assert _lands_at(st, x, th, square) - B > 1.0


def test_near_square_the_rule_with_its_reaction_time_takes_over_from_the_arc() -> None:
    # 5 deg short of square, 5 cm off the line: the arc onto it is tighter than the
    # operator can straighten out of in time
    st, leg, seen = _setup(85.0, 0.05, 6.0)
    _x, _s_left, th = st.machine_pose(leg, seen)
    psi = geometry.HALF_PI - th
    gamma = _articulation(st, leg, seen)
    reacting = st.square_up(seen, psi, reacting=True)
    assert gamma == pytest.approx(reacting)
    assert 0.0 < reacting < st.square_up(seen, psi)
    # held for a reaction time, then taken out at the articulation rate, that
    # articulation turns the machine just the heading left (small angles, L the wheelbase)
    p, g = st.p, math.radians(reacting)
    w, tau, wheelbase = (
        math.radians(p.knowledge.articulation_rate),
        p.style.reaction_time,
        st.lf + st.lr,
    )
    turned = seen.speed_mps * (g * tau + g * g / (2.0 * w)) / wheelbase
    assert turned == pytest.approx(psi - math.radians(p.approach.square_tolerance), rel=1e-9)


def test_turned_past_square_the_rule_alone_turns_it_back() -> None:
    st, leg, seen = _setup(93.0, -0.3, 6.0)
    _x, _s_left, th = st.machine_pose(leg, seen)
    gamma = _articulation(st, leg, seen)
    assert gamma < 0.0
    assert gamma == pytest.approx(st.square_up(seen, geometry.HALF_PI - th))


def test_the_smooth_hand_turns_in_earlier_by_its_lever_and_servo_lag() -> None:
    rough = Steering(operator_params(load_operator(sets=["style.mode=rough"])), 4.0)
    smooth = Steering(operator_params(load_operator(sets=["style.mode=smooth"])), 4.0)
    assert rough.hand_lag == 0.0
    st = smooth.p.style
    rate = smooth.p.knowledge.articulation_rate
    # 0.25 s to throw the lever from centre to full, 0.56 s the servo's time constant
    assert smooth.hand_lag == pytest.approx(1.0 / st.lever_rate + 1.0 / (st.steering_gain * rate))
    seen = MachineState(speed_mps=2.0)
    share = smooth.p.approach.turn_in_share
    gained = smooth.turn_in_lead(seen, 8.0) - rough.turn_in_lead(seen, 8.0)
    assert gained == pytest.approx(share * 2.0 * smooth.hand_lag)


def test_within_the_terminal_band_a_straight_first_path_is_driven_straight() -> None:
    # 20 deg short of square, 2 m off the line and 8 m before the square point: the
    # Eq. 8 arc from here would overshoot the line where it is to be square (L_d < 0),
    # so the paper drives straight on first and turns onto the line from there
    st, leg, seen = _setup(70.0, 2.0, 8.0)
    x, s_left, th = st.machine_pose(leg, seen)
    s, r_c, _length = geometry.straight_first_path(x, s_left, th, B)
    assert s > st.turn_in_lead(seen, r_c) and r_c > 0.0
    assert _articulation(st, leg, seen) == 0.0
    # squaring up alone from here came square 3.7 m before the approach line (a slow
    # lift's long reversal at a = 5.77, b = 8.38, bench/envelope.py --cycles 6)
    square = st.square_up(seen, geometry.HALF_PI - th)
    assert _lands_at(st, x, th, square) - B > 1.0
    # the arc after the straight lands on the line
    xs = x - s * math.cos(th)
    assert _lands_at(
        st, xs, th, math.degrees(geometry.articulation_for_radius(r_c, st.lf, st.lr))
    ) == pytest.approx(B, abs=1e-6)


def test_once_squaring_up_has_begun_the_operator_does_not_steer_back_in() -> None:
    # 12 deg short of square, 30 deg articulated towards the receiver, on the line: the
    # rule has the operator take articulation out
    st, leg, seen = _setup(78.0, 0.0, 4.0, speed=1.3)
    seen = dataclasses.replace(seen, articulation_deg=30.0 * leg.steer_sign)
    _x, _s, th = st.machine_pose(leg, seen)  # the whole machine's heading, front at 78
    seen = dataclasses.replace(seen, theta_deg=seen.theta_deg + 78.0 - math.degrees(th))
    course = st.plan_course(leg, seen)
    first = st.approach_articulation(leg, course, seen, 0.02)
    assert first < 30.0 - st.p.style.steering_deadband
    # braking for the stop line: at 0.7 m/s the rule alone asks for more than the
    # machine has (g ~ 1/sqrt(v)); a rough hand steered in again, and the heading ran on
    # past square (a = 6.08, b = 15.25: 94-95 deg)
    slower = dataclasses.replace(seen, speed_mps=0.7, articulation_deg=28.0 * leg.steer_sign)
    fresh = st.approach_articulation(leg, st.plan_course(leg, slower), slower, 0.02)
    assert fresh > 28.0 + st.p.style.steering_deadband
    assert st.approach_articulation(leg, course, slower, 0.02) == pytest.approx(28.0)
    # it still takes the articulation out as the machine comes square
    squarer = dataclasses.replace(slower, theta_deg=slower.theta_deg + 8.0)
    assert st.approach_articulation(leg, course, squarer, 0.02) < 28.0
    # a few degrees left on, below approach.squaring_hold of the limit, a hand that took
    # out too much steers back in
    assert st.p.approach.squaring_hold * st.gamma_max > 3.0
    low = dataclasses.replace(slower, articulation_deg=3.0 * leg.steer_sign)
    _x, _s, th = st.machine_pose(leg, low)
    low = dataclasses.replace(low, theta_deg=low.theta_deg + 85.0 - math.degrees(th))
    assert st.approach_articulation(leg, course, low, 0.02) > 3.0 + st.p.style.steering_deadband


def test_beside_the_line_with_no_arc_onto_it_the_machine_drives_an_s_bend() -> None:
    # 10 deg short of square, the hinge 3 m past the line and 8 m to go: no arc from
    # this heading (a straight first included) reaches the line square
    st, leg, seen = _setup(80.0, 3.0, 8.0, speed=1.5)
    x, s_left, th = st.machine_pose(leg, seen)
    assert not estimation.path_to_receiver(x, s_left, th, leg.b).exists
    assert st.square_up(seen, geometry.HALF_PI - th) > 0.0  # squaring up stays beside it
    gamma = _articulation(st, leg, seen)
    assert gamma < -st.p.style.steering_deadband  # first away from square, onto the line
    # on the line, or with an arc onto it, it does not
    st, leg, on = _setup(80.0, 0.2, 8.0, speed=1.5)
    assert _articulation(st, leg, on) > 0.0


def test_braked_from_reversing_straight_the_machine_stops_its_braking_distance_back() -> None:
    """Reversing straight at 3 m/s, braked at 2.5 m/s^2: the hinge rolls on
    v^2 / (2 a) = 1.8 m along its heading (reversing: away from the receiver's side and
    the approach line), the heading unchanged."""
    st, leg, seen = _setup(50.0, 2.0, 3.0, speed=-3.0)
    x0, s0, th0 = st.machine_pose(leg, seen)
    x, s_left, th = st.stopping_pose(leg, seen, 2.5)
    d = 3.0**2 / (2.0 * 2.5)
    assert th == pytest.approx(th0, abs=1e-12)
    assert x - x0 == pytest.approx(d * math.cos(th0), rel=1e-6)
    assert s_left - s0 == pytest.approx(d * math.sin(th0), rel=1e-6)


def test_braked_from_a_reversing_turn_the_machine_turns_on_while_it_stops() -> None:
    """Reversing at 3 m/s with 30 deg of articulation (leg frame -30: the heading
    growing), braked at 2.5 m/s^2 while the articulation comes out at the rate the
    operator knows: the whole machine turns on by (1/L) x integral of v(t) g(t) dt,
    v = 3 - 2.5 t and g = 30 deg - w t, until it stands (1.2 s), and comes to rest
    short of where it would reversing straight (the arc's chord)."""
    st, leg, seen = _setup(50.0, 2.0, 3.0, speed=-3.0)
    seen = dataclasses.replace(seen, articulation_deg=-30.0)
    _x0, _s0, th0 = st.machine_pose(leg, seen)
    _x, _s, th = st.stopping_pose(leg, seen, 2.5)
    w = math.radians(st.p.knowledge.articulation_rate)
    g0, v0, a = math.radians(30.0), 3.0, 2.5
    t1 = min(v0 / a, g0 / w)
    area = v0 * g0 * t1 - (v0 * w + a * g0) * t1**2 / 2.0 + a * w * t1**3 / 3.0
    assert th - th0 == pytest.approx(area / (st.lf + st.lr), rel=0.01)
    assert th > th0  # reversing with the articulation towards the bank: turning up
    xs, ss, _ = st.stopping_pose(leg, dataclasses.replace(seen, articulation_deg=0.0), 2.5)
    assert math.hypot(_x - _x0, _s - _s0) < math.hypot(xs - _x0, ss - _s0)
