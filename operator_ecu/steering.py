"""Where the operator steers on a leg (:mod:`operator_ecu.leg`): the articulation to aim
for while reversing away (phases 2, 2a, 7) and on the way to the stop line (phases 5, 9).

How the lever gets there is a skill (:meth:`operator_ecu.skills.Skills.steer`); this module
decides the target. All articulations are in degrees; leg-frame unless said otherwise.

- **Reversing** (:class:`ReversingSteer`): outbound, the reversing arc planned again from
  each pose to end tangent to the V's forward arc; on the return, steer to the Eq. 5
  radius and, once the loader aims at O (beta = theta), follow that bearing line instead.
- **Approach** (:meth:`Steering.approach_articulation`): on both legs the operator plans
  on the whole machine's heading (front and rear frame weighted by their lengths, which
  articulating alone does not change): the Eq. 8 arc (or the PI path controller's plan)
  to where the machine is to be square, a final straight before the stop line
  (``approach.final_straight``, ``return.final_straight``), while the heading error is
  large. Outbound, within ``approach.terminal_band`` the terminal rule
  (:meth:`Steering.square_up`), which takes the articulation out just as the machine comes
  square: it arrives with zero articulation, perpendicular; while the machine is short of
  square and an Eq. 8 arc onto the approach line is wider, it follows that arc until the
  rule, with its reaction time, takes over (so it comes square on the line, not wherever
  it was), after driving straight on first where that arc would overshoot the line
  (the paper's rule while L_d < 0); where no arc reaches the line from the heading and
  the machine is beside it, an S-bend onto it (pure pursuit). Once squaring up from a
  tight turn has begun, it does not steer back in (``approach.squaring_hold``). Towards
  the bank, within
  ``return.pursuit_band`` (or turned past square), pure pursuit of a look-ahead point on
  the bank line (:meth:`Steering.pursue_line`), which brings the machine onto the line
  as well as square; never more articulated than can be taken out before the pile, and
  near it never steeper onto the line than the machine can still come square from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dbc.vectors import MachineState
from operator_ecu import estimation, geometry
from operator_ecu.leg import Leg
from operator_ecu.params import OperatorParams
from operator_ecu.path_control import PIController, PlannedPath
from operator_ecu.skills import clip


@dataclass
class Course:
    """The forward approach's path control (phases 5 and 9): the path fixed on entry (None
    when there is none) and the PI controller on its cross-track error."""

    plan: PlannedPath | None
    pi: PIController
    squaring: bool = False  # the terminal rule has begun taking the articulation out


#: Steps of :meth:`Steering.stopping_pose`'s integration.
STOPPING_STEPS = 20


class Steering:
    """The steering decisions on a leg, from what the operator knows of the machine."""

    def __init__(self, p: OperatorParams, dump_height: float) -> None:
        self.p = p
        k = p.knowledge
        self.gamma_max = k.max_articulation
        self.lf = k.hinge_to_front_axle
        self.lr = k.hinge_to_rear_axle
        # m, the tightest front-axle radius, at the believed articulation limit
        self.r_tightest = geometry.radius_for_articulation(
            math.radians(self.gamma_max), self.lf, self.lr
        )
        self.dump_height = dump_height
        st = p.style
        # the smooth hand ramps the lever (1/lever_rate from centre to full) and closes
        # on its target proportionally (the servo's time constant, 1/(steering_gain x
        # articulation_rate)): its articulation comes that much later than a lever
        # thrown at once (the rough hand)
        self.hand_lag = (
            0.0
            if st.rough
            else 1.0 / (st.steering_gain * k.articulation_rate) + 1.0 / st.lever_rate
        )

    def stop_line(self, leg: Leg, seen: MachineState) -> float:
        """z' of the stop line of ``leg``: the safe line while the bucket is low."""
        if leg.mirrored:
            return leg.stop
        ap = self.p.approach
        if seen.bucket_height_m >= self.dump_height:
            return ap.stop_distance
        return ap.safe_distance

    def machine_pose(
        self, leg: Leg, seen: MachineState, stop: float | None = None
    ) -> tuple[float, float, float]:
        """The hinge's ``x``, its distance to where it is to be straight and square (the
        leg's final straight before the stop line; ``stop``: that line's z instead of the
        present one) and the whole machine's heading.

        The hinge moves along the whole machine's heading (exactly so for a hinge
        centred between the axles), which articulating alone does not change; when the
        machine is straight and square, the hinge is on the front axle's line x = b.
        """
        x, z, th_front = leg.pose(seen)
        th = self.machine_heading(leg, seen)
        xh = x + self.lf * math.cos(th_front)
        zh = z + self.lf * math.sin(th_front)
        stop_z = self.stop_line(leg, seen) if stop is None else stop
        # square a straight run before the stop line (the return leg's V was planned so)
        line = stop_z + self.lf + leg.straight
        return xh, zh - line, th

    def stopping_pose(
        self, leg: Leg, seen: MachineState, decel: float, stop: float | None = None
    ) -> tuple[float, float, float]:
        """:meth:`machine_pose` where the machine will stand once the operator brakes
        now: it slows at ``decel`` (m/s^2) to a stop while the articulation comes out at
        the rate the operator knows; the whole machine turns by ``v g / L`` per second
        meanwhile (``L`` the wheelbase, ``g`` the leg-frame articulation) and the hinge
        moves along its heading (:data:`STOPPING_STEPS` steps)."""
        x, s_left, th = self.machine_pose(leg, seen, stop)
        v0 = abs(seen.speed_mps)
        if v0 <= 0.0 or decel <= 0.0:
            return x, s_left, th
        w = math.radians(self.p.knowledge.articulation_rate)
        g0 = leg.steer_sign * math.radians(seen.articulation_deg)
        wheelbase = self.lf + self.lr
        # forward, the hinge moves along -(cos, sin) of the heading and turns by +g;
        # reversing, along +(cos, sin), turning by -g
        sense = 1.0 if seen.speed_mps >= 0.0 else -1.0
        dt = v0 / decel / STOPPING_STEPS
        for i in range(STOPPING_STEPS):
            t = (i + 0.5) * dt
            v = sense * (v0 - decel * t)
            turn = v * math.copysign(max(0.0, abs(g0) - w * t), g0) / wheelbase * dt
            mid = th + turn / 2.0
            x -= v * dt * math.cos(mid)
            s_left -= v * dt * math.sin(mid)
            th += turn
        return x, s_left, th

    def machine_heading(self, leg: Leg, seen: MachineState) -> float:
        """The whole machine's heading (rad, leg frame): the front frame's, less the
        rear's share of the articulation (front and rear weighted by their lengths)."""
        _x, _z, th_front = leg.pose(seen)
        art = leg.steer_sign * math.radians(seen.articulation_deg)  # leg frame
        return th_front - self.lr / (self.lf + self.lr) * art

    def unwind_speed(self, leg: Leg, seen: MachineState, extra: float = 0.0) -> float:
        """The speed (m/s) at which the steering, at the articulation rate the operator
        knows and after a reaction time, takes the present articulation out before the
        machine is to be square (``extra`` metres after that point): a tight turn is
        driven slowly."""
        _xh, s_left, _th = self.machine_pose(leg, seen)
        unwind = abs(seen.articulation_deg) / self.p.knowledge.articulation_rate
        unwind += self.p.style.reaction_time
        return (max(s_left, 0.0) + extra) / max(unwind, 1e-3)

    def plan_course(self, leg: Leg, seen: MachineState) -> Course:
        """The approach's path control from the pose on entry: from the hinge on the
        whole machine's heading, as steered, to the square point (outbound, before the
        stop line of a bucket at dump height)."""
        pc = self.p.path_control
        pi = PIController(pc.kp, pc.ki, pc.limit)
        x, zr, th = self.machine_pose(leg, seen, self._plan_stop(leg))
        return Course(PlannedPath.plan(x, zr, th, leg.b), pi)

    def _plan_stop(self, leg: Leg) -> float:
        """The stop line the path control plans for: outbound, that of a bucket at dump
        height; on the return leg, the leg's own (where phase 10 begins)."""
        return leg.stop if leg.mirrored else self.p.approach.stop_distance

    def approach_articulation(
        self, leg: Leg, course: Course, seen: MachineState, dt: float
    ) -> float:
        """Leg-frame articulation (deg) on the way to the stop line (phases 5 and 9)."""
        ap = self.p.approach
        x, s_left, th = self.machine_pose(leg, seen)
        psi = geometry.HALF_PI - th
        machine_error = math.degrees(psi)
        if leg.mirrored and machine_error <= self.p.return_.pursuit_band:
            return self.pursue_line(leg, seen)
        square = self.square_up(seen, psi)
        if abs(machine_error) <= ap.terminal_band:
            arc = None if leg.mirrored else self._closing_arc(leg, seen, x, s_left, th)
            onto = None if arc is not None or leg.mirrored else self._onto_line(leg, seen)
            if onto is not None:
                return onto
            if arc is None:
                rule = gamma = square
            else:
                rule = self.square_up(seen, psi, reacting=True)
                gamma = min(arc, rule)
        else:
            rule = square
            gamma = _cap(self._arc_articulation(leg, course, seen, x, s_left, th, dt), square)
        return gamma if leg.mirrored else self._squaring(course, seen, leg, gamma, rule)

    def _squaring(
        self, course: Course, seen: MachineState, leg: Leg, gamma: float, rule: float
    ) -> float:
        """Outbound: once the terminal rule has the operator take out an articulation of
        more than ``approach.squaring_hold`` of its limit towards the receiver, it does
        not steer back in on that approach; it holds the articulation it has while the
        rule asks for more. The rule's articulation grows as the machine slows
        (``1/sqrt(v)``): braking for the stop line from the turning limit, a rough hand
        steered in again for half a second at 34-37 deg, the heading ran on 6 deg past
        square and the pass came in 94-95 deg (a = 6.08, b = 15.25; a = 5.77, b = 8.38).
        A few degrees left on, a hand that took out too much still steers back in."""
        present = leg.steer_sign * seen.articulation_deg
        if present <= self.p.approach.squaring_hold * self.gamma_max:
            return gamma
        if gamma == rule and gamma < present - self.p.style.steering_deadband:
            course.squaring = True
        if course.squaring and gamma > present:
            return present
        return gamma

    def _arc_articulation(
        self,
        leg: Leg,
        course: Course,
        seen: MachineState,
        x: float,
        s_left: float,
        th: float,
        dt: float,
    ) -> float:
        """Outbound Eq. 8 arc (or the PI plan, in its own frame: the stop line of a bucket
        at dump height) from the hinge pose to the square point."""
        ap = self.p.approach
        k_heading = ap.heading_gain
        machine_error = math.degrees(geometry.HALF_PI - th)
        if self.p.path_control.enabled and course.plan is not None:
            xp, zp, thp = self.machine_pose(leg, seen, self._plan_stop(leg))
            return self._follow_plan(course, xp, zp, thp, dt)
        # the arc ends a straight run before the stop line: room to take the articulation
        # out before the machine stops
        path = estimation.path_to_receiver(x, s_left, th, leg.b)
        if not path.exists:
            return clip(k_heading * machine_error, -self.gamma_max, self.gamma_max)
        if self._holds_straight(seen, leg, x, th, path):
            return 0.0
        r_c = path.r_c if path.straight == 0.0 else geometry.remaining_path(x, s_left, th, leg.b)[0]
        return math.degrees(geometry.articulation_for_radius(r_c, self.lf, self.lr))

    def _closing_arc(
        self, leg: Leg, seen: MachineState, x: float, s_left: float, th: float
    ) -> float | None:
        """Outbound within ``approach.terminal_band``: the articulation (deg, towards the
        receiver) of the Eq. 8 arc from the hinge pose onto the approach line, square at
        its end, when the machine is short of square; zero while that path has a
        straight first longer than the turn-in lead (the paper's rule while L_d < 0);
        None otherwise (the terminal rule alone). Squaring up alone there, the machine
        came square wherever it was: from a wide arc's start, 1-2 m before the line; from
        a long reversal (a slow lift's, 68 deg), 3.7 m before it, its straight not
        driven."""
        if th >= geometry.HALF_PI:
            return None
        path = estimation.path_to_receiver(x, s_left, th, leg.b)
        if not path.exists or path.r_c <= 0.0:
            return None
        if path.straight > self.turn_in_lead(seen, path.r_c):
            return 0.0
        return math.degrees(geometry.articulation_for_radius(path.r_c, self.lf, self.lr))

    def _onto_line(self, leg: Leg, seen: MachineState) -> float | None:
        """Outbound within ``approach.terminal_band``, short of square, with no Eq. 8 path
        onto the approach line from the heading (a straight first included), the hinge
        more than ``approach.line_tolerance`` beside it and room left for the S-curve
        (:func:`geometry.s_curve_run`): an S-bend onto the line,
        pure pursuit of the point on it ``approach.look_ahead`` (plus
        ``approach.look_ahead_time`` at the present speed) ahead of the hinge
        (:meth:`_pursuit`), never more articulated than can be taken out before the
        machine is to be square. None otherwise. Squaring up at once there, the machine
        came square where it was: a reversal that turned on while straightening out
        (phase 3, the heading 6 deg further) left a = 4.43, b = 7.30's last two passes
        3.6-4.1 m past their aim."""
        ap = self.p.approach
        x, s_left, th = self.machine_pose(leg, seen)
        if th >= geometry.HALF_PI or abs(x - leg.b) <= ap.line_tolerance:
            return None
        if estimation.path_to_receiver(x, s_left, th, leg.b).exists:
            return None
        # room for the S-curve at the tightest radius (from the heading it has onto the
        # line), after a reaction time, before the stop line: with less the machine
        # squares up where it is (pursuing the line with no room left held it straight,
        # 7 deg short of square: a = 5.51, b = 9.33, smooth)
        r_min = self.r_tightest
        toward = math.copysign(geometry.HALF_PI - th, x - leg.b)
        room = s_left + leg.straight - abs(seen.speed_mps) * self.p.style.reaction_time
        if room < geometry.s_curve_run(x - leg.b, r_min, toward):
            return None
        ahead = ap.look_ahead + abs(seen.speed_mps) * ap.look_ahead_time
        return self._pursuit(leg, seen, x, th, ahead, s_left)

    def _pursuit(
        self, leg: Leg, seen: MachineState, x: float, th: float, ahead: float, room: float
    ) -> float:
        """Outbound pure pursuit with ``room`` metres left to come square in: never
        steeper onto the line than the machine can still come square from turning back
        at the limit (the path left after a reaction time over twice the tightest
        radius), never more articulated than it can take out in that room."""
        r_min = self.r_tightest
        v = max(abs(seen.speed_mps), self.p.approach.creep_speed)
        left = max(0.0, room - v * self.p.style.reaction_time)
        limit = min(self.gamma_max, self.p.knowledge.articulation_rate * left / v)
        return self._pure_pursuit(x, th, leg.b, ahead, left / (2.0 * r_min), limit)

    def _pure_pursuit(
        self, x: float, th: float, b: float, ahead: float, cut: float, limit: float
    ) -> float:
        """Leg-frame articulation (deg) of the pure pursuit of the point on the line x = b
        ``ahead`` of the hinge: the arc through it (curvature ``2 sin eta / D``, eta the
        angle from the whole machine's heading to the point, D its distance), the
        direction to the point no more than ``cut`` (rad) off square, the articulation
        within ``limit`` (deg)."""
        target = math.atan2(ahead, x - b)  # theta of the direction to the point
        target = clip(target, geometry.HALF_PI - cut, geometry.HALF_PI + cut)
        eta = geometry.angle_difference(target, th)
        dist = math.hypot(x - b, ahead)
        curvature = 2.0 * math.sin(eta) / dist
        if abs(curvature) < 1e-9:
            return 0.0
        gamma = math.degrees(geometry.articulation_for_radius(1.0 / curvature, self.lf, self.lr))
        return clip(gamma, -limit, limit)

    def _holds_straight(
        self,
        seen: MachineState,
        leg: Leg,
        x: float,
        th: float,
        path: estimation.PathToReceiver,
    ) -> bool:
        """Whether the operator drives straight on first (the paper's rule while
        L_d < 0): while the straight left is longer than the turn-in lead.

        Outbound, where the straight-first arc is tighter than the machine turns (a
        limited V, most often with a slow lift: while the bucket is low, the square point
        is before the safe line, 2 m further out), the operator plans the tightest arc
        instead: straight on only until the arc from there at the turning limit comes
        square on the line, further in than planned (the lift is paced to it), turned in
        by the same lead. Waiting for the straight-first arc, such a pass turned in with
        30 deg, needed more than the limit from then on and came in 0.7 m past its aim,
        the cutting edge 0.08 m off the body (a = 6.29, b = 13.30, lift 0.37). Turned in
        by the whole spiral into the arc (half its length) instead, the first passes came
        in 0.4 m early. The return's turn onto the bank line ends in its pure pursuit:
        planned so there, the default's first return backed off, 10 s longer. Within
        the terminal band (:meth:`_closing_arc`) the straight-first rule is left as it
        is: near square, a small offset beside the line makes that arc tight, and
        planned so there the default's first of four passes held straight and came in
        0.4 m early."""
        if path.straight <= 0.0:
            return False
        outbound = not leg.mirrored
        r_t = self.r_tightest
        if path.r_c >= r_t or not outbound or th >= geometry.HALF_PI:
            return path.straight > self.turn_in_lead(seen, path.r_c, outbound)
        # straight on until the arc from there (Eq. 8, turning now) is the tightest one
        straight = geometry.straight_to_radius(x, th, leg.b, r_t)
        return straight > self.turn_in_lead(seen, r_t)

    def turn_in_lead(self, seen: MachineState, r_c: float, hand: bool = True) -> float:
        """How far (m) before the straight's end the operator starts the arc ``r_c``
        (the paper's rule while L_d < 0): the steering needs a reaction time and then
        ``gamma / articulation_rate`` to reach the arc's articulation (the smooth hand
        :attr:`hand_lag` more), during which the machine turns along a spiral that
        enters the arc late (by half that distance for a spiral into a fixed arc; less
        here, since the arc is planned again from each pose): the operator starts
        ``approach.turn_in_share`` of it early. At least ``approach.steer_lead``.
        ``hand``: count the hand's lag (outbound; the return's turn onto the bank line
        ends in its pure pursuit, whose look-ahead allows for the lag: counted there as
        well, the smooth default's first return turned in early, came 4 deg off square
        and backed off, a cycle 15 s longer)."""
        k = self.p.knowledge
        gamma = math.degrees(abs(geometry.articulation_for_radius(r_c, self.lf, self.lr)))
        build = self.p.style.reaction_time + abs(gamma - abs(seen.articulation_deg)) / (
            k.articulation_rate
        )
        if hand:
            build += self.hand_lag
        ap = self.p.approach
        return max(ap.steer_lead, ap.turn_in_share * abs(seen.speed_mps) * build)

    def _follow_plan(self, course: Course, x: float, z: float, th: float, dt: float) -> float:
        """The PI path controller (leg frame, deg): the plan's feed-forward articulation,
        heading error against its tangent, PI on its cross-track error."""
        plan = course.plan
        assert plan is not None
        ff = plan.feed_forward_radius(x, z)
        gamma_ff = math.degrees(geometry.articulation_for_radius(ff, self.lf, self.lr))
        heading_error = math.degrees(geometry.angle_difference(plan.tangent(x, z), th))
        k_heading = self.p.path_control.heading_gain
        err = plan.cross_track_error(x, z)
        return gamma_ff + k_heading * heading_error + course.pi.update(err, dt)

    def articulation_for(self, radius: float) -> float:
        """Articulation (rad) for a front-axle turning radius, within the believed limit."""
        g = geometry.articulation_for_radius(radius, self.lf, self.lr)
        lim = math.radians(self.gamma_max)
        return max(-lim, min(lim, g))

    def unwind_turn(self, seen: MachineState) -> float:
        """How much (rad, signed like the heading change) the machine still turns while the
        operator straightens out from the present articulation at the steering's speed:
        about ``v g^2 / (2 w L)`` (see :meth:`square_up`); reversing with the front frame
        articulated by ``g`` turns the heading by ``-g`` per ``L`` travelled."""
        w = math.radians(self.p.knowledge.articulation_rate)
        g = math.radians(seen.articulation_deg)
        turn = abs(seen.speed_mps) * g * g / (2.0 * w * (self.lf + self.lr))
        direction = 1.0 if seen.speed_mps >= 0.0 else -1.0
        return math.copysign(turn, g) * direction

    def square_up(self, seen: MachineState, psi: float, reacting: bool = False) -> float:
        """The terminal rule: the articulation (deg) from which straightening out at the
        steering's speed turns the whole machine just the remaining ``psi`` (rad).

        Straightening out from ``g`` at the articulation rate ``w`` still turns the machine
        by about ``v g^2 / (2 w L)`` (``L`` the wheelbase): the operator holds
        ``g = sqrt(2 w L |psi| / v)`` towards the receiver, which comes down to zero
        articulation just as the machine is square (within ``approach.square_tolerance``,
        taken off ``|psi|``). ``reacting``: the operator holds ``g`` until it decides to
        straighten out and begins a reaction time ``tau`` later, in which the machine
        turns ``v g tau / L`` more: ``g^2 + 2 w tau g = 2 w L |psi| / v`` (an arc held
        at its articulation to the end; articulation already coming down with the
        machine's heading, as under the rule alone, needs no such allowance).
        """
        k = self.p.knowledge
        ap = self.p.approach
        w = math.radians(k.articulation_rate)
        v = max(abs(seen.speed_mps), ap.creep_speed)
        left = max(0.0, abs(psi) - math.radians(ap.square_tolerance))
        wt = w * self.p.style.reaction_time if reacting else 0.0
        g = math.sqrt(wt * wt + 2.0 * w * (self.lf + self.lr) * left / v) - wt
        return math.copysign(min(math.degrees(g), self.gamma_max), psi)

    def bank_articulation(self, leg: Leg, seen: MachineState) -> float:
        """Leg-frame articulation (deg) while rolling into the pile (phase 10): the
        terminal rule on the whole machine's heading (:meth:`square_up`), which takes the
        articulation out as the machine comes square to the bank; too close to the pile
        to move onto the bank line any more."""
        _x, _s_left, th = self.machine_pose(leg, seen)
        limit = self.straightenable(leg, seen, self.rolling_in(seen))
        return clip(self.square_up(seen, geometry.HALF_PI - th), -limit, limit)

    def pursue_line(self, leg: Leg, seen: MachineState) -> float:
        """Leg-frame articulation (deg) onto the approach line x = b and along it (the
        return leg's last part, phases 9 and 10): pure pursuit of the point on the line
        ``return.look_ahead`` (plus ``return.look_ahead_time`` at the present speed) ahead
        of the hinge, which moves along the whole machine's heading. The arc through that
        point (curvature ``2 sin eta / D``, eta the angle from the heading to the point,
        D its distance) flattens as the machine comes onto the line: it arrives on the
        line, square, with the articulation out; the look-ahead keeps the steering's lag
        (reaction time, articulation rate) from making it weave."""
        r = self.p.return_
        x, _s_left, th = self.machine_pose(leg, seen)
        ahead = r.look_ahead + abs(seen.speed_mps) * r.look_ahead_time
        # near the pile, no steeper onto the line than the machine can still come
        # square from before the bucket reaches the face (an S-bend at the turning limit)
        cut = self.squarable(leg, seen)
        limit = min(self.gamma_max, self.straightenable(leg, seen, self.rolling_in(seen)))
        return self._pure_pursuit(x, th, leg.b, ahead, cut, limit)

    def rolling_in(self, seen: MachineState) -> float:
        """The speed (m/s) the articulation is judged at near the pile: the present one,
        or the speed phase 10 rolls in at (``filling.entry_speed``), which the machine
        speeds up to. Judged at a crawl, a slow turn onto the bank line entered phase 10
        at 0.6 m/s with 30 deg on and reached the pile 5.6 deg off square with 5 deg
        left (a = 12.59, b = 9.69, rough)."""
        return max(abs(seen.speed_mps), self.p.filling.entry_speed)

    def squarable(self, leg: Leg, seen: MachineState) -> float:
        """The heading error (rad) from which the machine can still come square, turning
        back at the articulation limit, before the bucket reaches the pile face: the
        path left, after a reaction time at the present speed, over twice the tightest
        radius (in and out of the turn)."""
        k = self.p.knowledge
        _x, z, _th = leg.pose(seen)
        r = self.r_tightest
        left = z - k.bucket_reach - abs(seen.speed_mps) * self.p.style.reaction_time
        return max(0.0, left) / (2.0 * r)

    def straightenable(self, leg: Leg, seen: MachineState, speed: float | None = None) -> float:
        """The articulation (deg) the operator can still take out, after a reaction time
        and at the articulation rate it knows, before the bucket reaches the pile face at
        the present speed (or ``speed``, m/s): never more articulated than that on the way
        in."""
        k = self.p.knowledge
        _x, z, _th = leg.pose(seen)
        v = abs(seen.speed_mps) if speed is None else speed
        v = max(v, self.p.approach.creep_speed)
        left = max(0.0, z - k.bucket_reach) / v - self.p.style.reaction_time
        return k.articulation_rate * max(0.0, left)


def _cap(gamma: float, square: float) -> float:
    """``gamma``, but never more towards the receiver than the terminal rule allows."""
    if square >= 0.0:
        return min(gamma, square)
    return max(gamma, square)


class ReversingSteer:
    """Real articulation (deg) while reversing away (phases 2, 2a, 7).

    Outbound, every V's reversing arc is planned again from wherever the machine is, to
    end tangent to the V's forward arc (Eq. 6, or the turning limit for a limited V):
    driven open-loop, the Eq. 5 arc lagged behind the steering, met the bearing line to
    O early at a flatter heading than the V's tangent, and reversing along that line
    never made the forward arc drivable (a = 8.12, b = 15.76: 67 m reversed). After
    :meth:`replan` (phase 2a of a limited V), to a wider forward arc: reversing on along
    a straight never widens the forward arc (with the paper's straight-first rule its
    radius is that of the one circle touching the line and the receiver's approach line
    at the square point), so a turn that ends a hair short of the limit would be reversed
    along for ever.

    The return (mirrored) reverses on the planned radius (Eq. 5), then on the bearing
    line once the loader aims at the leg's aim point (O on the line where the V ends,
    :mod:`operator_ecu.leg`; from then on, for this leg), the paper's rule."""

    __slots__ = ("on_bearing_line", "out_of_reach", "replanned", "steering")

    def __init__(self, steering: Steering) -> None:
        self.steering = steering
        self.on_bearing_line = False
        self.replanned: float | None = None  # the forward arc replanned to, m
        self.out_of_reach = False  # has been within the forward arc's circle (this leg)

    def replan(self, r_forward: float) -> None:
        """From now on (this leg), reverse on the arc planned again from here to end
        tangent to a forward arc of ``r_forward`` (m)."""
        self.replanned = r_forward

    def articulation(self, leg: Leg, seen: MachineState) -> float:
        st = self.steering
        pe = st.p.perception
        x, z, th = leg.pose(seen)
        if not leg.mirrored:  # outbound, the V is planned for the hinge
            x, z = x + st.lf * math.cos(th), z + st.lf * math.sin(th)
        x, z = leg.from_aim(x, z)
        tol = math.radians(pe.aim_tolerance)
        # the operator judges the heading the machine will have once straightened out
        ahead = th + st.unwind_turn(seen) * leg.steer_sign
        # outbound (and a limited V, with no aim through O): the reversing arc goes on,
        # planned again, until the forward arc is achievable (the estimation routine
        # ends phase 2)
        replans = leg.limited or not leg.mirrored
        if not self.on_bearing_line and not replans:
            self.on_bearing_line = ahead >= geometry.bearing(x, z) - tol
        if self.replanned is not None or (replans and not self.on_bearing_line):
            # the Eq. 1-2 path at the turning limit (or to the forward arc replanned to),
            # planned again from here
            r_b = leg.r_forward if self.replanned is None else self.replanned
            b = leg.b - leg.aim_x
            r = geometry.reversing_radius_to_limit(x, z, th, b, r_b)
            # within the forward arc's circle no reversing arc reaches its tangent (once
            # so, the V planned has been lost for this leg)
            self.out_of_reach |= r <= 0.0 and math.hypot(x - b - r_b, z) < r_b
            gamma = 0.0 if r <= 0.0 else -math.degrees(st.articulation_for(r))
            # outbound, square to the receiver or past it, reversing on in a turn only
            # takes the machine further past (a V's tangent is short of square):
            # straight back (the return has its own rule: phase 7's closing arc)
            if not leg.mirrored and st.machine_heading(leg, seen) >= geometry.HALF_PI:
                gamma = max(gamma, 0.0)
        elif self.on_bearing_line:
            line = geometry.bearing(x, z)
            err = math.degrees(geometry.angle_difference(line, ahead))
            gamma = -pe.bearing_gain * err
        else:
            gamma = -math.degrees(geometry.articulation_for_radius(leg.r_reverse, st.lf, st.lr))
        return leg.steer_sign * gamma
