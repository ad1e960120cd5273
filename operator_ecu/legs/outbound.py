"""The outbound leg, bank to receiver: leaving bank (2), turn limited (2a), retardation
(3), reversing (4), towards receiver (5), lift at receiver (5a). Paper §4.

Phases 2 and 2a are one reversing manoeuvre (the edges between them are internal): the
leg, the reversing steering's mode and the lift/drive ratio carry on. The estimation
routine starts once the loader is past the receiver (x > b).
"""

from __future__ import annotations

import dataclasses
import math

from dbc.vectors import Controls, MachineState
from operator_ecu import estimation
from operator_ecu.context import Context
from operator_ecu.legs.unit import PhaseUnit
from operator_ecu.machine import Unit
from operator_ecu.phases import Phase
from operator_ecu.skills import clip


def lift_up(op: Context, s: MachineState, remaining: float | None = None) -> float:
    """Lift towards dump height (full lever when rough), then hold; while reversing
    (``remaining`` None), to the carry height only.

    With ``remaining`` (the path still to drive to the stop line, m; phase 5) the lift is
    paced (the harmony diagram's ideal, paper Fig. 4): the lever is held back while the
    lift still needs less than the remaining path short of ``estimation.harmony_margin``
    of the outbound path, at the lifting/driving ratio at full lever, so that the bucket
    reaches dump height near the end of the path instead of being carried high all the
    way. While reversing (phases 2-3) the paper's operator lifts all the time: the
    estimation routine judges the reversing point on the height reached. It lifts to the
    carry height there (the bucket clears the side board), which is what the estimation
    judges; the rest is the approach's, paced: a fast lift carried on to dump height while
    reversing would have the bucket high for more than half of the outbound path (issue
    10, point 3: dump height within its last 30 %)."""
    # a little above dump height, never above the height the operator knows is the top
    top = op.dump_height if remaining is not None else op.carry_height
    target = min(top + op.p.approach.lift_overshoot, op.p.knowledge.max_bucket_height)
    if s.bucket_height_m >= target:
        return 0.0
    ratio = op.ratio.ratio(s.speed_mps)
    if remaining is not None and ratio is not None and ratio > 0.0:
        travelled = op.travel - op.leg_travel
        margin = op.p.estimation.harmony_margin * (travelled + max(remaining, 0.0))
        if target - s.bucket_height_m < ratio * (remaining - margin):
            return 0.0  # in time: not yet
    return 1.0 if op.skills.rough else op.skills.lift_to(s, target)


def estimate(op: Context, s: MachineState) -> estimation.LiftEstimate:
    """The estimation routine on the path the approach will steer: the hinge on the whole
    machine's heading to where it is square, then the final straight. The lift it judges
    is to the carry height (the bucket clears the side board): the rest to dump height is
    lifted on the approach, paced by :func:`lift_up`, or in 5a.

    A limited V's forward arc is judged achievable where the machine will stand once
    braked (:meth:`Steering.stopping_pose`), not where it is: reversing at the turning
    limit, it turns on 10-15 deg and rolls 1.5-2 m while it stops, and judged where it
    was, the arc it found was gone by the time it moved forward (the last pass of
    a = 4.43, b = 7.30 came square at 71 deg with 4 m left and came in 0.9 m past its
    aim, the cutting edge past the body's end; a = 4.39, b = 7.48, smooth, lost its V and
    came in 1.3 m past). It is judged there

    - at the least and at the most deceleration the operator expects
      (``retardation.stop_decel``, ``stop_decel_max``: a heavy or a light bucket): at
      the least alone, a light bucket's machine stopped 0.5 m short of where it was
      judged and its first pass came in 1.2 m short (a = 6.05, b = 11.99);
    - against the turn the operator plans on (``r_min``, with
      ``perception.radius_margin``), so that the arc it goes forward on keeps that margin
      for the steering's lag: against the machine's own turn, first passes at
      a = 6.7-7.3, b = 14.8-17.9 came in 0.4-0.5 m short of their aim, the cutting edge
      off the body's start."""
    ap = op.p.approach
    x, z, th = op.steering.machine_pose(op.leg, s, ap.stop_distance)
    # a limited V's forward arc is planned at r_min itself, and on the V's tangent the
    # straight-first Eq. 8 arc is that same r_min wherever the machine is: judged
    # against it, a hair off the tangent and 2a reversed on (20-50 m). It is judged
    # against the turn the operator knows the machine has (without
    # perception.radius_margin), so that the margin it was planned with is room for the
    # steering's lag, as the return's closing rule has it
    r_min = op.r_min / op.p.perception.radius_margin if op.leg.limited else op.r_min
    est = estimation.estimate(
        x,
        z,
        th,
        op.leg.b,
        straight_after=op.leg.straight,
        r_min=r_min,
        ratio=op.ratio.ratio(s.speed_mps)
        if abs(s.speed_mps) >= op.p.estimation.min_speed
        else None,
        height=s.bucket_height_m,
        dump_height=op.carry_height,
        margin=op.p.estimation.margin,
        turning_back=True,
    )
    if op.leg.limited:
        rt = op.p.retardation
        achievable = True
        for decel in (rt.stop_decel, rt.stop_decel_max):
            xs, zs, ths = op.steering.stopping_pose(op.leg, s, decel, ap.stop_distance)
            there = estimation.path_to_receiver(xs, zs, ths, op.leg.b)
            achievable = achievable and there.exists and there.r_c >= op.r_min
        est = dataclasses.replace(est, achievable=achievable)
    op.last_estimate = est
    return est


class LeavingBank(PhaseUnit):
    """2: reverse, full lift, steer to the Eq. 5 radius or along the bearing line; past the
    receiver, the estimation routine: 2a while r_c is not achievable, 3 once the remaining
    path suffices for the lift, or once it has reversed ``estimation.reverse_limit`` times
    the planned reversing arc with the path achievable (the approach then paces itself to
    the lift).

    A limited V (its forward arc planned at the turning limit: a bank close to the
    receiver line) goes forward as soon as its forward arc is achievable, and paces the
    approach to the lift: reversing on in the turn only tightens that arc, and the
    machine still turns on while the articulation comes out. It passes the receiver when
    its hinge does, the point its path is judged from. Reversing on for a slow lift
    (a = 5.18, b = 7.07, lift 0.43, smooth), passes came down 1.6-2.0 m past their aim
    (the bucket 0.15 m past the body's end), or lost the arc while straightening out and
    reversed 37 m in phase 2a."""

    phase = Phase.P2_LEAVING_BANK

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        op = self.op
        throttle, brake = self.skills.drive(abs(s.speed_mps), self.p.leaving_bank.max_speed)
        gamma = op.reversing.articulation(op.leg, s)
        if holds_heading(op):
            gamma = 0.0
        c = Controls(
            throttle=throttle,
            brake=brake,
            direction=-1,
            steering=self.skills.steer(s, gamma),
            lift=lift_up(op, s),
        )
        x, _z, _th = op.leg.pose(s)
        if op.leg.limited:  # judged where its path is judged from: the hinge
            x, _z, _th = op.steering.machine_pose(op.leg, s)
        if x <= op.leg.b + self.p.estimation.pass_offset:
            return c, None
        return c, self.judge(estimate(op, s))

    def judge(self, est: estimation.LiftEstimate) -> str | None:
        tightening = closing(self.op, est)
        if est.ready:
            return "path_suffices_for_lift"
        forward = goes_forward_paced(self.op, est, self.op.leg.limited or reversed_far(self.op))
        if forward is not None:
            return forward
        if tightening:
            return "forward_arc_closing"
        if not est.achievable:
            return "r_c_not_achievable"
        return None


class TurnLimited(LeavingBank):
    """2a: phase 2's actions while the required r_c is beyond the articulation limit;
    back to 2 once it is achievable (ready needs an achievable path, so 3 comes from 2)."""

    phase = Phase.P2A_TURN_LIMITED

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        # a limited V's reversing arc is planned to end tangent to a forward arc at
        # r_min, which the estimation judges against the machine's turn without the
        # radius margin (estimate); a reversing turn that still ends short of that (the
        # estimation judges the whole machine squared up at the stop line, the steering
        # the front of the hinge) would reverse straight on for ever. Once the
        # estimation finds the arc not drivable, the operator plans the reversing arc
        # again to a forward arc with the margin an Eq. 5-7 V must have
        op = self.op
        if op.leg.limited:
            op.reversing.replan(op.r_min * self.p.perception.limit_margin)
        return super().act(t_s, s, dt)

    def judge(self, est: estimation.LiftEstimate) -> str | None:
        tightening = closing(self.op, est)
        # a limited V goes straight to 3, not through 2 (two reaction times: at 3.3 m/s,
        # 1.9 m)
        forward = goes_forward_paced(self.op, est, self.op.leg.limited and not est.ready)
        if forward is not None:
            return forward
        if est.achievable:
            return "r_c_achievable"
        return "forward_arc_closing" if tightening else None


def goes_forward_paced(op: Context, est: estimation.LiftEstimate, far: bool) -> str | None:
    """Phases 2 and 2a: with the forward arc achievable and the reversing ``far`` enough
    (a limited V at once, any V after :func:`reversed_far`), the operator goes forward
    before the lift would need it to (the event ``reversed_far_enough``) and paces the
    approach to the lift (:meth:`TowardsReceiver.approach_speed`); None otherwise."""
    if not (est.achievable and far):
        return None
    op.short_path = True
    return "reversed_far_enough"


def reversed_far(op: Context) -> bool:
    """The reversing on this leg has gone ``estimation.reverse_limit`` times the planned
    V's reversing arc (issue 10, point 2): with the forward path achievable, the
    operator goes forward and paces the approach to the lift
    (:meth:`TowardsReceiver.approach_speed`) instead of reversing on for it."""
    leg = op.leg
    return op.travel - op.leg_travel >= op.p.estimation.reverse_limit * leg.r_reverse * leg.alpha


def holds_heading(op: Context) -> bool:
    """Phase 2 of a V whose reversing arc was planned again to a wider forward arc
    (phase 2a): once the estimation has found the forward arc achievable, the operator
    reverses straight on while the lift catches up. Reversing straight keeps the
    straight-first path's arc (the one circle touching the heading line and the
    approach line at the square point) and lengthens its straight one to one, the
    paper's rule while ``L_d < 0``; turning on towards the wider arc's tangent tightened
    the arc again until no forward path was left (a = 5.77, b = 8.38, a slow lift: the
    fourth of five passes reversed on to 42 deg and came down 8.4 m past its aim)."""
    est = op.last_estimate
    return op.reversing.replanned is not None and est is not None and est.achievable


def closing(op: Context, est: estimation.LiftEstimate) -> bool:
    """Phases 2 and 2a, past the receiver: go forward now on the widest arc the
    reversing found, as the return's closing rule has it (phase 7), once

    - the tangent the V was planned for has been out of reach on this leg (the reversing
      hinge within the forward arc's circle, where no reversing arc of the V's sense
      touches it: :attr:`ReversingSteer.out_of_reach`);
    - the forward arc has begun to tighten (``return.closing_margin`` below the widest
      it was, or gone after there was one): reversing on only makes it tighter;
    - that widest arc, driven at the turning limit where it was tighter, ends at most
      ``estimation.closing_offset`` beside the approach line
      (``(r_min - r_c)(1 - sin theta)``, little near square);
    - and the lift still to do fits the path along it and ``estimation.closing_wait``
      at the judging speed (``estimation.min_speed``).

    The steering lags behind a V planned at the turning limit (a bank and receiver close
    together, a pass aimed short of b): reversing on, the heading only turned further
    towards square while the arc tightened until no forward path was left. Such a V
    (a = 4.43, b = 7.30, the second of three passes) reversed 37 m in phase 2a, until it
    was square, and came down 7.3 m beside its line. Otherwise a tightening arc is left
    to the reversing arc planned again (phase 2a): a slow lift's V at a = 4, b = 7
    recovers from such a dip with the bucket up, where going forward at once left it
    3-7 s of lifting at the receiver."""
    path = est.path
    if path.exists and path.r_c > op.widest_arc:
        op.widest_arc = path.r_c
        op.widest_offset = max(0.0, est.r_min - path.r_c) * (1.0 - math.sin(est.theta))
        op.widest_length = path.length
        return False
    e = op.p.estimation
    past = not path.exists or path.r_c < op.widest_arc - op.p.return_.closing_margin
    near = op.widest_offset <= e.closing_offset
    lifted = est.lift_distance <= op.widest_length + e.closing_wait * e.min_speed
    return op.reversing.out_of_reach and past and near and lifted


class Retardation(PhaseUnit):
    """3: throttle off, articulation back to zero, brake; lift stays on."""

    phase = Phase.P3_RETARDATION

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        r = self.p.retardation
        c = Controls(
            throttle=0.0,
            brake=r.brake,
            direction=-1,
            steering=self.skills.steer(s, 0.0),
            lift=lift_up(self.op, s),
        )
        if abs(s.speed_mps) <= r.shift_speed:
            return c, "slow_enough_to_shift"
        return c, None


class Reversing(PhaseUnit):
    """4: brakes off, forward, throttle; lifting stopped until speed builds (phase 5)."""

    phase = Phase.P4_REVERSING

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        c = Controls(
            throttle=self.skills.engine_throttle(),
            brake=0.0,
            direction=1,
            steering=self.skills.steer(s, 0.0),
            lift=0.0,
        )
        if s.speed_mps > self.p.reversing.forward_speed:
            return c, "moving_forward"
        return c, None


class TowardsReceiver(PhaseUnit):
    """5: Eq. 8 steering (or the path controller), lift to dump height once speed has built
    up, stop perpendicular at the stop line (the safe line while the bucket is low).

    Sub-state: the course fixed on entry, and whether lifting has resumed; re-entered after
    waiting for the machine, lifting that had resumed stays resumed.
    """

    phase = Phase.P5_TOWARDS_RECEIVER

    def enter(self, seen: MachineState | None, interrupted: Unit | None) -> None:
        assert seen is not None  # entered on an edge, never the first phase
        self.course = self.op.steering.plan_course(self.op.leg, seen)
        resumed = isinstance(interrupted, TowardsReceiver) and interrupted.lift_resumed
        self.lift_resumed: bool = resumed
        self.last_speed = seen.speed_mps  # m/s, as seen the tick before
        self.last_articulation = seen.articulation_deg  # deg, as seen the tick before

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        op = self.op
        ap = self.p.approach
        if not self.lift_resumed and s.speed_mps >= self.p.reversing.lift_speed:
            self.lift_resumed = True
        speed = self.approach_speed(s)
        throttle, brake = self.skills.drive(s.speed_mps, speed)
        gamma = op.steering.approach_articulation(op.leg, self.course, s, dt)
        lift = lift_up(op, s, self.remaining(s)) if self.lift_resumed else 0.0
        direction = 1
        # paced to a slow lift, the machine crawls, and in gear the engine would idle
        # and the pump with it: within the speed band of the paced speed the operator
        # holds the throttle for the lift, in gear below that speed and declutched at or
        # above it, so that the machine rolls rather than speeds up (the slowest corner
        # lifted 0.1 m/s crawling, 0.3 m/s at the receiver, and waited 5.3 s there)
        if lift > 0.0 and op.short_path and speed < s.speed_mps + self.p.style.speed_band:
            throttle = max(throttle, self.skills.engine_throttle())
            direction = 0 if s.speed_mps >= speed else 1
        elif lift > 0.0 and throttle == 0.0:
            # lifting needs engine speed where the operator would let the machine roll or
            # brake: it keeps the throttle for the pump with the drive declutched (the
            # brake pedal's declutch of a wheel loader), so that the throttle does not
            # drive the machine through the stop line
            throttle = self.skills.engine_throttle()
            direction = 0
        c = Controls(
            throttle=throttle,
            brake=brake,
            direction=direction,
            steering=self.skills.steer(s, op.leg.steer_sign * gamma),
            lift=lift,
        )
        _x, z, _th = op.leg.pose(s)
        remaining = z - op.steering.stop_line(op.leg, s)
        at_line = remaining <= ap.arrival_tolerance
        # the speed the machine will have by the time the operator acts: the frames a
        # tick old, a machine that pulls away again (the stop line moved on as the bucket
        # rose) gains 0.06 m/s a tick at a tenth of the throttle
        rising = max(0.0, s.speed_mps - self.last_speed)
        self.last_speed = s.speed_mps
        # likewise the articulation it will come to rest at: a steering still moving
        # goes on for a tick and, under the smooth hand, for the lever's lag
        swing = s.articulation_deg - self.last_articulation
        self.last_articulation = s.articulation_deg
        resting = s.articulation_deg + swing * (1.0 + op.steering.hand_lag / max(dt, 1e-3))
        if at_line and abs(s.speed_mps) + rising >= ap.arrival_speed:
            # at the line still rolling (or about to be): the operator brakes to a stop
            # first (arrives below approach.arrival_speed), lifting on if it was, and
            # straightens out: there is no path left to square up on, an articulation
            # held on only swings the frames (a smooth hand that squared up on the last
            # metre came to rest at -3.7 deg)
            brake = 1.0
            throttle = self.skills.engine_throttle() if lift > 0.0 else 0.0
            c = Controls(
                throttle=throttle,
                brake=brake,
                direction=1,
                steering=self.skills.steer(s, 0.0),
                lift=lift,
            )
            return c, None
        arrived = at_line or (abs(s.speed_mps) < ap.stop_speed and remaining <= ap.arrival_window)
        # stopped at the line still articulated (or still swinging): straighten out at
        # standstill (the frames swing about the hinge, into line with each other),
        # lifting on; never finer than the steering's own deadband (the lever would not
        # move)
        tolerated = max(ap.centre_articulation, self.p.style.steering_deadband)
        if arrived and max(abs(s.articulation_deg), abs(resting)) > tolerated:
            throttle = self.skills.engine_throttle()
            c = Controls(
                throttle=throttle,
                brake=1.0,
                direction=0,
                steering=self.skills.steer(s, 0.0),
                lift=lift,
            )
            return c, None
        if arrived:
            # arrived: the machine held where it is, the steering lever centred (it holds
            # the articulation) for the reaction time before the next phase acts; the
            # approach's terminal rule, still acting, swung a machine stopped a hair past
            # square from -1.4 to -4.2 deg (the rough hand's lever dwell)
            c = Controls(
                throttle=self.skills.engine_throttle(),
                brake=1.0,
                direction=0,
                steering=0.0,
                lift=lift,
            )
            if s.bucket_height_m >= op.dump_height:
                return c, "at_receiver_bucket_high"
            return c, "at_receiver_bucket_low"
        return c, None

    def remaining(self, s: MachineState) -> float:
        """The path still to drive to the stop line (Eq. 8-11 from here), m; once there is
        no Eq. 8-11 path any more (squaring up on the last metres, or past the line), the
        straight distance to the stop line of a bucket at dump height. (It was the whole
        planned V's length, which kept a paced lift waiting to the very end: at a = 4,
        b = 7 the last 0.7 m were lifted in 5a.)"""
        length = estimate(self.op, s).path.length
        if math.isfinite(length):
            return length
        _x, z, _th = self.op.leg.pose(s)
        return max(0.0, z - self.p.approach.stop_distance)

    def approach_speed(self, s: MachineState) -> float:
        """Braking to the stop line at ``approach.decel``, within creep and travel speed;
        and no faster than lets the steering take the present articulation out (at the
        articulation rate the operator knows, after a reaction time) before the machine is
        to be square: a tight turn is driven slowly."""
        op = self.op
        ap = self.p.approach
        _x, z, _th = op.leg.pose(s)
        remaining = max(0.0, z - op.steering.stop_line(op.leg, s))
        target = math.sqrt(2.0 * ap.decel * remaining)
        target = min(target, op.steering.unwind_speed(op.leg, s, op.leg.straight))
        # gone forward on a path too short for the lift (outbound.reversed_far): no
        # faster than lets the lift, at full lever, reach dump height by the stop line,
        # rather than wait in 5a (the lift's own speed is known from its last strokes)
        rate = op.ratio.rate()
        left = op.dump_height - s.bucket_height_m
        paced = op.short_path and self.lift_resumed
        if paced and rate is not None and rate > 0.0 and left > 0.0:
            # by the line it may pass only with the bucket up (the safe line while it is
            # low: paced to the raised bucket's line, the slowest corner came to the safe
            # line 0.8 m short of dump height and waited 2.9 s there)
            short = op.steering.stop_line(op.leg, s) - ap.stop_distance
            target = min(target, max(0.0, self.remaining(s) - short) * rate / left)
        return clip(target, ap.creep_speed, ap.max_speed)


class LiftAtReceiver(PhaseUnit):
    """5a: hold the machine and lift to dump height (once the engine has revved up)."""

    phase = Phase.P5A_LIFT_AT_RECEIVER

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        lift = 1.0 if self.skills.engine_ready(s) else 0.0
        c = Controls(throttle=self.skills.engine_throttle(), brake=1.0, direction=0, lift=lift)
        if s.bucket_height_m >= self.op.dump_height:
            return c, "bucket_high_enough"
        return c, None
