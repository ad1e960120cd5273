"""What every phase acts on: the operator's parameters, skills and knowledge, and what it
keeps in mind over the cycle.

- **Knowledge** (fixed): the smallest radius it plans on (``r_min``, the articulation
  limit with a margin), the dump height, the rated payload.
- **Working memory** (over the cycle): completed cycles, the dump position ``b_k`` and the
  leg being driven, the reversing steering's mode, the distance travelled and the
  lift/drive ratio over it, the last estimate, the end-stop watch of the lift and tilt
  levers.
- **Actions**, by name (:mod:`operator_ecu.transitions`): the methods below the line;
  each takes ``(t_s, seen)``.

**Dump position.** Cycle ``k`` dumps at ``b_k``, spread over the receiver length so that
``passes`` buckets load it evenly (:meth:`dbc.workplace.Workplace.dump_position`, with
the bucket width the operator knows; ``passes`` the session's cycles, or the receiver's),
keeping ``perception.placement_margin`` clear at each end of the body for how far an
arrival may end from its aim.

**Aim.** Each arrival shows the operator how far past the pass's dump position the bucket
came to rest; it aims the next approach short by ``perception.aim_learning`` of that
miss (learnt up to ``perception.aim_learning_limit``), so that a machine which always
ends a little past its aim, the terminal squaring being tighter than the arc it ends,
empties where it meant to. ``b_k`` stays the dump position (OPERATOR_STATUS.AimX).

**Receiver capacity.** The operator knows the receiver's capacity and, from the weighing,
what it has put in: the last bucket is filled only with what still fits, and the session
ends when the receiver is full (``session.min_room`` of a rated bucket left).
"""

from __future__ import annotations

import math

from dbc.vectors import MachineState
from dbc.workplace import Workplace
from operator_ecu import estimation, geometry
from operator_ecu.end_stops import EndStops
from operator_ecu.leg import Leg
from operator_ecu.levers import Hands
from operator_ecu.params import OperatorParams
from operator_ecu.skills import Skills
from operator_ecu.steering import ReversingSteer, Steering


class Context:
    """The operator's parameters, skills, knowledge and working memory (module docstring)."""

    def __init__(self, p: OperatorParams, workplace: Workplace) -> None:
        self.p = p
        self.workplace = workplace
        k = p.knowledge
        st = p.style
        rough = st.mode == "rough"
        dwell = st.lever_dwell if rough else 0.0
        rate = None if rough else st.lever_rate
        self.hands = Hands(dwell, st.reaction_time, rate)
        self.skills = Skills(p, self.hands)
        self.r_min = (
            geometry.radius_for_articulation(
                math.radians(k.max_articulation), k.hinge_to_front_axle, k.hinge_to_rear_axle
            )
            * p.perception.radius_margin
        )
        self.rated = k.rated_payload
        # high enough to tilt out fully over the side board (within the lift's reach), and
        # the height at which a tilted-back bucket clears it (the stop line over the body)
        reach = k.max_bucket_height - st.lift_deadband
        self.dump_height = min(workplace.receiver_height + k.dump_clearance, reach)
        self.carry_height = min(workplace.receiver_height + k.carry_clearance, self.dump_height)
        self.steering = Steering(p, self.carry_height)
        self.cycles_target = p.session.cycles
        self.end_stops = EndStops(p)
        # working memory
        self.cycle_count = 0
        self.travel = 0.0  # m, integrated |speed|
        est = p.estimation
        self.ratio = estimation.LiftDriveRatio(est.window, est.min_speed, est.min_lever)
        self.leg_travel = 0.0  # m, travelled when the leg began
        self.last_estimate: estimation.LiftEstimate | None = None
        self.widest_arc = 0.0  # m, the widest forward arc found reversing away (phases 2, 2a)
        self.short_path = False  # went forward on a path too short for the lift (this leg)
        self.widest_offset = math.inf  # m, how far beside its line that arc ends at the limit
        self.widest_length = 0.0  # m, the path to the receiver along it
        self.aim_correction = 0.0  # m, how far short of b_k the approach aims
        self.b_k = self.dump_position(0)
        self.leg = self.outbound_leg()
        self.reversing = ReversingSteer(self.steering)

    def dump_position(self, cycle: int) -> float:
        """b_k: where along the receiver cycle ``cycle`` empties its bucket."""
        k, pe = self.p.knowledge, self.p.perception
        return self.workplace.dump_position(cycle, k.bucket_width, self.passes, pe.placement_margin)

    @property
    def passes(self) -> int:
        """Passes the operator spreads over the receiver: the session's cycles when it has
        a target, else the receiver's ``passes``; never more than the buckets that fill
        the receiver's capacity, each ``filling.full_fraction`` of the rated payload (where
        it tilts back)."""
        target = self.cycles_target if self.cycles_target > 0 else self.workplace.passes
        bucket = self.p.filling.full_fraction * self.rated
        if bucket <= 0.0:
            return target
        return max(1, min(target, math.ceil(self.workplace.receiver_capacity / bucket)))

    def reachable(self, b_k: float, seen: MachineState) -> float:
        """``b_k``, or, where the V from where the hinge stands to its aim (``b_k`` less
        :attr:`aim_correction`) is not drivable with a reversing arc
        ``perception.limit_margin`` wider than the tightest the operator plans on, the
        whole final straight given up (:meth:`outbound_leg`), the nearest dump position
        from which it is, no further along the body than the spread's outermost pass may
        go. A fill that ends out of the pile (a heavy material, a partial last bucket)
        or an aim learnt short leaves the V tighter than the machine turns: reversing on
        for it, such passes reversed 27-29 m, two of them came down with the cutting
        edge 10 m beyond the truck's end (a = 4.26, b = 7.02, density 2575)."""
        k, pe, ap = self.p.knowledge, self.p.perception, self.p.approach
        wp = self.workplace
        lf = k.hinge_to_front_axle
        start = seen.x_m + lf * math.cos(math.radians(seen.theta_deg))
        bank = wp.a - (ap.stop_distance + lf)
        b = b_k - self.aim_correction
        r_min = self.r_min
        far = wp.dump_position(self.passes - 1, k.bucket_width, self.passes, pe.placement_margin)
        if b - start <= 0.0 or bank + (b - start) <= 0.0 or b_k >= far:
            return b_k
        reach = geometry.drivable_reach(bank, b - start, r_min, pe.limit_margin * r_min, far - b_k)
        return b_k + reach

    def room(self, seen: MachineState) -> float:
        """What the receiver still takes (kg): its capacity less what the weighing says
        is in it."""
        return self.workplace.receiver_capacity - seen.receiver_payload_kg

    def outbound_leg(self, seen: MachineState | None = None) -> Leg:
        """Bank to receiver: the whole machine square with its hinge
        ``approach.final_straight`` before the front axle's stop line
        (:meth:`Steering.machine_pose`); a limited V is planned from where the hinge is
        (``seen``), with less of that straight where it needs the room."""
        ap = self.p.approach
        stop = ap.stop_distance
        lf = self.p.knowledge.hinge_to_front_axle
        straight = ap.final_straight
        line = stop + lf + straight
        margin = self.p.perception.limit_margin
        b = self.b_k - self.aim_correction
        start = None
        if seen is not None:
            start = seen.x_m + lf * math.cos(math.radians(seen.theta_deg))
        a = self.workplace.a
        return Leg.make(False, a, b, stop, line, self.r_min, margin, straight, start)

    def return_leg(self) -> Leg:
        """Receiver to bank (mirrored), square on the bank line ``return.final_straight``
        before phase 10 begins (:meth:`Steering.machine_pose`)."""
        k = self.p.knowledge
        r = self.p.return_
        stop = k.bucket_reach + r.retard_distance
        line = stop + r.final_straight
        margin = self.p.perception.limit_margin
        a, b = self.b_k, self.workplace.a
        return Leg.make(True, a, b, stop, line, self.r_min, margin, r.final_straight)

    def edge_height(self, s: MachineState, tilt_deg: float = 0.0) -> float:
        """Height of the bucket's cutting edge as the operator judges it from the bucket
        (with the bucket tilted by another ``tilt_deg``)."""
        k = self.p.knowledge
        beta = math.radians(s.bucket_angle_deg + tilt_deg)
        fwd, below = k.edge_forward_of_pin, k.edge_below_pin
        return s.bucket_height_m + fwd * math.sin(beta) - below * math.cos(beta)

    # ------------------------------------------------------------------ actions, by name

    def rearm_end_stops(self, t_s: float, seen: MachineState) -> None:
        """Judge the lift's and tilt's end stops anew."""
        self.end_stops.reset()

    def count_cycle(self, t_s: float, seen: MachineState) -> None:
        """A cycle completes when its bucket has been emptied."""
        self.cycle_count += 1

    def judge_arrival(self, t_s: float, seen: MachineState) -> None:
        """How far past the dump position the machine arrived: aim the next pass short by
        the share of it the operator learns (:attr:`aim_correction`)."""
        pe = self.p.perception
        limit = pe.aim_learning_limit
        miss = max(-limit, min(limit, seen.x_m - self.b_k))
        corrected = self.aim_correction + pe.aim_learning * miss
        self.aim_correction = max(-limit, min(limit, corrected))

    def forget_lift_ratio(self, t_s: float, seen: MachineState) -> None:
        """The lift/drive ratio restarts from fresh samples."""
        self.ratio.clear()

    def plan_outbound_leg(self, t_s: float, seen: MachineState) -> None:
        """This cycle's dump position b_k and the leg from the bank to it."""
        self.b_k = self.reachable(self.dump_position(self.cycle_count), seen)
        self.leg = self.outbound_leg(seen)
        self.leg_travel = self.travel
        self.last_estimate = None
        self.widest_arc = 0.0
        self.short_path = False
        self.widest_offset = math.inf
        self.widest_length = 0.0

    def plan_return_leg(self, t_s: float, seen: MachineState) -> None:
        """The mirrored leg from the receiver back to the bank."""
        self.leg = self.return_leg()

    def reverse_on_eq5_arc(self, t_s: float, seen: MachineState) -> None:
        """Reversing away begins on the Eq. 5 arc (not yet on the bearing line)."""
        self.reversing = ReversingSteer(self.steering)

    def restart_lift_ratio(self, t_s: float, seen: MachineState) -> None:
        """The lift/drive ratio judged from here on."""
        self.ratio.clear()
        self.ratio.update(t_s, seen.bucket_height_m)
