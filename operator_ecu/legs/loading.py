"""The loading leg: initialisation (0), bucket filling (1), tilt back (1a).

Phase 0 is the paper's Fig. 9: the bucket lifted and tilted to the pose at the end of
bucket filling, the engine at that speed, the machine held. Phase 1 (bucket filling,
after the paper's ref. [2]) fills it from the pile; phase 1a rolls it back before the
machine leaves the bank.
"""

from __future__ import annotations

from dbc.vectors import Controls, MachineState
from operator_ecu.legs.unit import PhaseUnit
from operator_ecu.machine import Unit
from operator_ecu.phases import Phase
from operator_ecu.skills import StallDetector, clip


class Initialisation(PhaseUnit):
    """0: bucket to the start pose, engine speed; machine held. With a full bucket (the
    paper's start) the pose at the end of filling (``phase0``); with an empty one (a real
    session's start, facing the pile) the digging pose (``return.dig_height``,
    ``return.dig_angle``)."""

    phase = Phase.P0_INITIALISATION

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        p0 = self.p.phase0
        full = s.bucket_payload_kg >= self.p.filling.full_fraction * self.op.rated
        height = p0.bucket_height if full else self.p.return_.dig_height
        angle = p0.bucket_angle if full else self.p.return_.dig_angle
        c = Controls(
            throttle=p0.throttle,
            brake=1.0,
            direction=0,
            lift=self.skills.lift_to(s, height),
            tilt=self.skills.tilt_to(s, angle),
        )
        # the arms down on their end stop count as at a digging height below their reach
        lowered = s.bucket_height_m > height and self.op.end_stops.lift.released
        ready = (
            (abs(s.bucket_height_m - height) <= p0.height_tolerance or lowered)
            and abs(s.bucket_angle_deg - angle) <= p0.angle_tolerance
            and s.engine_speed_rpm >= p0.engine_speed
        )
        if not ready:
            return c, None
        if full:
            return c, "start_pose_bucket_full"
        return c, "start_pose_bucket_empty"


class BucketFilling(PhaseUnit):
    """1 (paper ref. [2]): kick-down, throttle, drive into the pile, lift somewhat for
    front-axle load and traction, tilt progressively with the fill.

    The operator judges the fill from the on-board weighing, the resistance from the
    speed; the curl follows the fill (``curl_exponent``: flat while it penetrates, rolled
    back at full) and the bucket is curled further whenever the machine stalls in the pile
    (breaking out). Left for tilt back when the bucket is full, when it is curled in, or
    when the time is up (counted from entering the phase).
    """

    phase = Phase.P1_BUCKET_FILLING

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        f = self.p.filling
        k = self.p.knowledge
        min_x = k.bucket_reach - f.penetration
        advancing = s.x_m > min_x
        # the last bucket only with what the receiver still takes
        full = max(min(f.full_fraction * self.op.rated, self.op.room(s)), f.in_pile_payload)
        fill = clip(s.bucket_payload_kg / full, 0.0, 1.0)
        speed = abs(s.speed_mps)
        in_pile = s.bucket_payload_kg > f.in_pile_payload
        stalled = in_pile and speed < f.stall_speed
        lift = 0.0
        slowed = in_pile and speed < f.lift_speed
        if (slowed or not advancing) and s.bucket_height_m < f.max_height:
            lift = f.lift
        rollback = k.rollback_angle
        target = rollback * fill**f.curl_exponent
        tilt = 0.0
        if not advancing or (in_pile and (stalled or s.bucket_angle_deg < target)):
            tilt = f.tilt  # at the pile limit the bucket is in the pile anyway
        c = Controls(
            throttle=f.throttle,
            brake=0.0 if advancing else 1.0,
            direction=1 if advancing else 0,
            kickdown=True,
            steering=self.skills.steer(s, -self.p.approach.heading_gain * s.theta_deg),
            lift=lift,
            tilt=tilt,
        )
        curled = s.bucket_angle_deg >= rollback - f.angle_tolerance
        if s.bucket_payload_kg >= full:
            return c, "bucket_full"
        if t_s - self.entered_s >= f.max_time:
            return c, "filling_time_up"
        if curled:
            return c, "bucket_curled_in"
        return c, None


class TiltBack(PhaseUnit):
    """1a: roll the bucket back as far as it goes (to the believed angle, or until it
    stops: its end stop)."""

    phase = Phase.P1A_TILT_BACK

    def enter(self, seen: MachineState | None, interrupted: Unit | None) -> None:
        tb = self.p.tilt_back
        self.stall = StallDetector(tb.stall_rate, tb.stall_time)

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        k = self.p.knowledge
        tb = self.p.tilt_back
        c = Controls(
            throttle=self.skills.engine_throttle(), brake=1.0, direction=0, tilt=1.0, lift=0.0
        )
        if s.bucket_angle_deg >= k.rollback_angle - tb.angle_tolerance:
            return c, "fully_tilted_back"
        if self.stall.stalled(t_s, dt, s.bucket_angle_deg):
            return c, "tilt_at_end_stop"
        return c, None
