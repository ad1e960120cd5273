"""The return leg, receiver to bank (not in the paper): leaving receiver (7), retardation
and reversing (8), towards bank (9), retardation at bank (10).

The same V-manoeuvre as the outbound leg in the mirrored frame (:mod:`operator_ecu.leg`):
reverse on the mirrored Eq. 5 arc, lower the bucket to carry height once clear of the
receiver, estimate (mirrored) when the remaining path suffices for the lowering (or stop
reversing once the forward arc begins to tighten again), shift while already steering
into the turn, approach the bank by the mirrored Eq. 8 and then onto the bank line by a
look-ahead point on it, square and straight ``return.final_straight`` before phase 10,
and roll into the pile with the bucket flat, squaring the whole machine.
"""

from __future__ import annotations

import math

from dbc.vectors import Controls, MachineState
from operator_ecu import estimation, geometry
from operator_ecu.context import Context
from operator_ecu.legs.unit import PhaseUnit
from operator_ecu.machine import Unit
from operator_ecu.phases import Phase
from operator_ecu.steering import Course


def lower_to_carry(op: Context, s: MachineState, clear: bool) -> tuple[float, float]:
    """``(lift, tilt)``: the bucket down to carry height (once ``clear`` of the receiver)
    and level for digging."""
    r = op.p.return_
    if not clear:
        return 0.0, op.skills.tilt_to(s, r.dig_angle)
    return op.skills.lift_to(s, r.carry_height), op.skills.tilt_to(s, r.dig_angle)


def bank_speed(op: Context, s: MachineState) -> float:
    """The speed (m/s) towards the bank (phase 9, and in again after a back-off): a
    tight turn onto the bank line is driven slowly (as towards the receiver)."""
    speed = op.steering.unwind_speed(op.leg, s, op.leg.straight)
    return min(max(speed, op.p.approach.creep_speed), op.p.return_.max_speed)


class LeavingReceiver(PhaseUnit):
    """7: reverse, lower the bucket once clear, mirrored Eq. 5 arc.

    Left (phase 8) once past the bank line z = a, when the straight-first Eq. 8-11 path to
    the bank (the line where phase 10 begins) is achievable and long enough for lowering
    to carry height at the current lowering/driving ratio (the estimation routine,
    mirrored), or once that path's arc, drivable at the articulation limit, begins to
    tighten again (:meth:`closing`). All judged where the machine will stand once braked
    to the shift (``return.stop_decel``), not where it is.
    """

    phase = Phase.P7_LEAVING_RECEIVER

    def enter(self, seen: MachineState | None, interrupted: Unit | None) -> None:
        self.widest = 0.0  # m, the widest r_c of the path to the bank seen so far

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        op = self.op
        r = self.p.return_
        throttle, brake = self.skills.drive(abs(s.speed_mps), r.max_speed)
        clear = s.z_m >= self.p.approach.safe_distance
        lift, tilt = lower_to_carry(op, s, clear)
        c = Controls(
            throttle=throttle,
            brake=brake,
            direction=-1,
            steering=self.skills.steer(s, op.reversing.articulation(op.leg, s)),
            lift=lift,
            tilt=tilt,
        )
        x, z, th = op.leg.pose(s)
        # judged where the machine will stand once braked to the shift (phase 8): it
        # rolls on backwards along its heading meanwhile
        d = s.speed_mps * s.speed_mps / (2.0 * r.stop_decel)
        x, z = x + d * math.cos(th), z + d * math.sin(th)
        if x <= op.leg.b + self.p.estimation.pass_offset:
            return c, None
        # the estimation routine, mirrored: the remaining path must suffice for lowering
        ratio = op.ratio.ratio(s.speed_mps)
        est = estimation.estimate(
            x,
            z - op.leg.stop,
            th,
            op.leg.b,
            r_min=op.r_min,
            ratio=None if ratio is None else -ratio,
            height=-s.bucket_height_m,
            dump_height=-r.carry_height - self.p.style.lift_deadband,
            margin=self.p.estimation.margin,
        )
        op.last_estimate = est
        if est.ready:
            return c, "return_path_suffices_for_lowering"
        if self.closing(est.path):
            return c, "return_path_suffices_for_lowering"
        return c, None

    def closing(self, path: estimation.PathToReceiver) -> bool:
        """True once the forward arc to the bank, drivable at the articulation limit, has
        begun to tighten again: reversing on would only make it tighter (the reversing
        turned late: the planned arc was never reached). The operator then goes forward
        on the widest arc it will get, and lowers on the way (phase 9 lowers to the
        digging pose)."""
        drivable = self.op.r_min / self.p.perception.radius_margin  # at the very limit
        if not path.exists:
            return self.widest >= drivable
        if path.r_c > self.widest:
            self.widest = path.r_c
            return False
        return self.widest >= drivable and path.r_c < self.widest - self.p.return_.closing_margin


class RetardationAndReversing(PhaseUnit):
    """8: brake, articulation to zero, then (once slow enough: sub-state) forward, steering
    into the turn towards the bank."""

    phase = Phase.P8_RETARDATION_AND_REVERSING

    def enter(self, seen: MachineState | None, interrupted: Unit | None) -> None:
        self.shifted = False

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        r = self.p.retardation
        if not self.shifted and abs(s.speed_mps) <= r.shift_speed:
            self.shifted = True
        lift, tilt = lower_to_carry(self.op, s, True)
        gamma = 0.0
        if self.shifted:
            throttle, brake, direction = self.skills.engine_throttle(), 0.0, 1
            # slow enough: the operator already steers into the turn towards the bank (the
            # articulation phase 9 will want), so that the turn does not begin late
            op = self.op
            course = op.steering.plan_course(op.leg, s)
            gamma = op.leg.steer_sign * op.steering.approach_articulation(op.leg, course, s, dt)
        else:
            throttle, brake, direction = 0.0, r.brake, -1
        c = Controls(
            throttle=throttle,
            brake=brake,
            direction=direction,
            steering=self.skills.steer(s, gamma),
            lift=lift,
            tilt=tilt,
        )
        if self.shifted and s.speed_mps > self.p.reversing.forward_speed:
            return c, "moving_forward"
        return c, None


class TowardsBank(PhaseUnit):
    """9: mirrored Eq. 8 steering (or the path controller: the course fixed on entry),
    bucket down to the digging pose."""

    phase = Phase.P9_TOWARDS_BANK

    def enter(self, seen: MachineState | None, interrupted: Unit | None) -> None:
        assert seen is not None  # entered on an edge, never the first phase
        self.course = self.op.steering.plan_course(self.op.leg, seen)

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        op = self.op
        r = self.p.return_
        throttle, brake = self.skills.drive(s.speed_mps, bank_speed(op, s))
        gamma = op.steering.approach_articulation(op.leg, self.course, s, dt)
        c = Controls(
            throttle=throttle,
            brake=brake,
            direction=1,
            steering=self.skills.steer(s, op.leg.steer_sign * gamma),
            lift=self.skills.lift_to(s, r.dig_height),
            tilt=self.skills.tilt_to(s, r.dig_angle),
        )
        _x, z, _th = op.leg.pose(s)
        if z - op.leg.stop <= 0.0:
            return c, "near_bank"
        return c, None


class RetardationAtBank(PhaseUnit):
    """10: roll into the pile at entry speed, bucket flat on the ground, the whole machine
    squared to the bank (:meth:`operator_ecu.steering.Steering.bank_articulation`).

    Entered with the whole machine more than ``return.shunt_heading`` off square (the
    pile too near to take it out rolling in), the operator first backs off (sub-states):
    stops, reverses straight at ``return.shunt_speed`` for ``return.shunt_distance``,
    stops, and drives in again as towards the bank (phase 9's speed, at most the back-off's,
    and steering onto the bank line and square, on a course planned from there; at the
    rolling-in speed, such a re-approach took 18 s of a 67 s cycle) until it is back at
    this phase's line,
    then rolls in; still off square there, it backs off again, ``return.shunts`` times
    in all at most."""

    phase = Phase.P10_RETARDATION_AT_BANK

    def enter(self, seen: MachineState | None, interrupted: Unit | None) -> None:
        self.backing = False  # a back-off (sub-state) under way
        self.backed = 0.0  # m reversed in it
        self.course: Course | None = None  # the re-approach after it (sub-state)
        self.shunts = 0
        r = self.p.return_
        if seen is not None and r.shunts > 0:
            self.backing = self._off_square(seen)
            self.shunts = int(self.backing)  # back-offs begun

    def _off_square(self, s: MachineState) -> bool:
        """The whole machine is more than ``return.shunt_heading`` off square to the bank."""
        _x, _s_left, th = self.op.steering.machine_pose(self.op.leg, s)
        error = geometry.angle_difference(geometry.HALF_PI, th)
        return abs(error) > math.radians(self.p.return_.shunt_heading)

    def _room(self, s: MachineState) -> bool:
        """Far enough out to come onto the bank line square: the S-curve at the radius
        the operator plans on (``perception.limit_margin`` above its limit) from the
        hinge's offset beside the line fits before the square point. A return that came
        in 3.3 m beside its line and 12 deg off (a = 4.43, b = 7.3) backed off straight
        ``return.shunt_distance`` along its heading, further off, came in again 11 deg
        off, twice."""
        op = self.op
        x, s_left, _th = op.steering.machine_pose(op.leg, s)
        radius = op.r_min * self.p.perception.limit_margin
        return s_left >= geometry.s_curve_length(x - op.leg.b, radius)

    def _back_off(self, s: MachineState, dt: float) -> Controls | None:
        """The back-off's controls; None once it is over (far enough)."""
        r = self.p.return_
        if s.speed_mps < 0.0:
            self.backed -= s.speed_mps * dt
        if self.backed >= r.shunt_distance and self._room(s):
            self.backing = False
            self.course = self.op.steering.plan_course(self.op.leg, s)
            return None
        if s.speed_mps > self.p.reversing.forward_speed:  # still rolling in: stop first
            throttle, brake, direction = 0.0, self.p.retardation.brake, 1
        else:
            throttle, brake = self.skills.drive(-s.speed_mps, r.shunt_speed)
            direction = -1
        return Controls(
            throttle=throttle,
            brake=brake,
            direction=direction,
            steering=self.skills.steer(s, 0.0),
            lift=self.skills.lift_to(s, r.dig_height),
            tilt=self.skills.tilt_to(s, r.dig_angle),
        )

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        r = self.p.return_
        f = self.p.filling
        if self.backing:
            backing = self._back_off(s, dt)
            if backing is not None:
                return backing, None
        op = self.op
        _x, z, _th = op.leg.pose(s)
        again = self.course is not None and z - op.leg.stop > 0.0  # in again, as in 9
        if s.speed_mps < -self.p.reversing.forward_speed:  # backed off: stop, then in
            throttle, brake = 0.0, self.p.retardation.brake
        else:
            speed = min(bank_speed(op, s), r.shunt_speed) if again else f.entry_speed
            throttle, brake = self.skills.drive(s.speed_mps, speed)
        if again:
            assert self.course is not None
            gamma = op.steering.approach_articulation(op.leg, self.course, s, dt)
        else:
            if self.course is not None:  # back at this phase's line: square now?
                self.course = None
                if self._off_square(s) and self.shunts < r.shunts:
                    self.shunts += 1
                    self.backing, self.backed = True, 0.0
                    backing = self._back_off(s, dt)
                    if backing is not None:
                        return backing, None
            gamma = op.steering.bank_articulation(op.leg, s)
        gamma *= op.leg.steer_sign
        c = Controls(
            throttle=throttle,
            brake=brake,
            direction=1,
            steering=self.skills.steer(s, gamma),
            lift=self.skills.lift_to(s, r.dig_height),
            tilt=self.skills.tilt_to(s, r.dig_angle),
        )
        if s.x_m <= self.p.knowledge.bucket_reach:
            return c, "bucket_at_pile_face"
        return c, None
