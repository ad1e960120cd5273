"""Bucket emptying (6), and the end of the session (FINISHED) after the last one.

The operator creeps to the dump line, lifts and tilts forward together while the bucket's
cutting edge stays above the receiver's side board; the bucket counts as emptied below
``emptying.empty_fraction`` of rated payload, which completes the cycle.
"""

from __future__ import annotations

from dbc.vectors import Controls, MachineState
from operator_ecu.legs.unit import PhaseUnit
from operator_ecu.phases import Phase
from operator_ecu.skills import hold


class BucketEmptying(PhaseUnit):
    """6: creep to the dump line, lift and dump together; then the return leg, or
    FINISHED once ``session.cycles`` are done."""

    phase = Phase.P6_BUCKET_EMPTYING

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        op = self.op
        e = self.p.emptying
        k = self.p.knowledge
        remaining = s.z_m - self.p.approach.stop_distance
        if remaining > self.p.approach.arrival_tolerance:
            throttle, brake = self.skills.drive(s.speed_mps, e.creep_speed)
            direction = 1
        else:
            throttle, brake, direction = self.skills.engine_throttle(), 1.0, 0
        lift = e.lift if s.bucket_height_m < k.max_bucket_height else 0.0
        # tilt forward while the bucket's cutting edge stays above the side board, also
        # for the stroke the hand needs to let go of the lever (the dump rate is known)
        edge_floor = op.workplace.receiver_height + e.edge_clearance
        ahead = self.skills.stroke_time() * k.dump_rate
        tilt = -e.tilt if op.edge_height(s, -ahead) > edge_floor else 0.0
        if not self.skills.engine_ready(s):  # rev up first, then lift and dump
            lift, tilt = 0.0, 0.0
        c = Controls(
            throttle=throttle,
            brake=brake,
            direction=direction,
            lift=lift,
            tilt=tilt,
        )
        if s.bucket_payload_kg <= e.empty_fraction * op.rated:
            if op.cycles_target > 0 and op.cycle_count + 1 >= op.cycles_target:
                return c, "cycles_done"
            if op.room(s) < self.p.session.min_room * op.rated:
                return c, "receiver_full"
            return c, "bucket_emptied"
        return c, None


class NoProgress(PhaseUnit):
    """NO_PROGRESS: the operator gave up (no phase change for ``session.stall_time``):
    neutral, brakes on, no throttle, levers centred, for good."""

    phase = Phase.NO_PROGRESS

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        return hold(), None


class Finished(PhaseUnit):
    """FINISHED: neutral, brakes on, no throttle, levers centred, for good (no event)."""

    phase = Phase.FINISHED

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        return hold(), None
