"""Bucket emptying (6), and the end of the session (FINISHED) after the last one.

Held where it arrived, the operator lifts and tilts forward together while the bucket's
cutting edge stays above the receiver's side board (a smooth hand feathers the last
degrees). Tilted out fully (past half the known dump angle and tilting no further, at
the stop or where the edge may go; or the bucket nearly empty), the style's
``emptying.shakes_rough`` / ``shakes_smooth`` shakes follow once the stream thins
(below ``shake_fraction`` of rated payload): roll back for
``shake_time``, dump into the stop again, each a flick of the lever
(:meth:`BucketEmptying._flick`), so that what clings to the bucket falls out. The
bucket counts as emptied below ``emptying.empty_fraction`` of rated payload, or, tilted
out, once the stream of material has stopped (less than ``stream_end`` of rated payload
per second over ``stream_window``), with the shakes done; that completes the cycle. A
bucket whose stream stopped with more than ``carry_fraction`` still in it (material
that clings, carried back from pass to pass) is shaken once more, up to
``extra_shakes`` times, in either style.
"""

from __future__ import annotations

from collections import deque

from dbc.vectors import Controls, MachineState
from operator_ecu.legs.unit import PhaseUnit
from operator_ecu.machine import Unit
from operator_ecu.phases import Phase
from operator_ecu.skills import hold

#: Tilt time (s) a smooth hand keeps in hand when it feathers the lever to the edge's
#: limit (about a decision step and a frame).
FEATHER_S = 0.04
#: Longest dump stroke of a shake (s): a stop that moved with the arm ends it here.
SHAKE_STROKE_S = 1.0
#: Bucket angle (deg) above the angle it had at the dump stop at which a shake's dump
#: stroke counts as back at the stop.
AT_STOP_DEG = 1.0


class BucketEmptying(PhaseUnit):
    """6: hold where it arrived, lift and dump together, shake; then the return leg, or
    FINISHED once ``session.cycles`` are done."""

    phase = Phase.P6_BUCKET_EMPTYING

    def enter(self, seen: MachineState | None, interrupted: Unit | None) -> None:
        e = self.p.emptying
        self.shakes_left = e.shakes_rough if self.skills.rough else e.shakes_smooth
        self.extra_left = e.extra_shakes  # when the bucket will not empty
        self._stroke = 0  # of a shake: +1 rolling back, -1 dumping again, 0 none
        self._stroke_s: float | None = None  # when the stroke's lever moved
        self._stop_deg = 0.0  # the bucket angle at the dump stop
        self._seen: deque[tuple[float, float]] = deque()  # (t, payload) over stream_window

    def _stream(self, t_s: float, payload: float) -> float | None:
        """The material falling from the bucket (kg/s) over the last ``stream_window``
        as the operator sees the payload go down; None until it has watched that long."""
        seen, window = self._seen, self.p.emptying.stream_window
        seen.append((t_s, payload))
        while len(seen) > 1 and t_s - seen[1][0] >= window:
            seen.popleft()
        t0, p0 = seen[0]
        if t_s - t0 < window - 1e-9:
            return None
        return (p0 - payload) / (t_s - t0)

    def _shake(
        self, t_s: float, s: MachineState, tilt: float, flick: float, tilted_out: bool
    ) -> float:
        """The tilt lever while shaking (``tilt``: the dump rule's, also what is given
        when not shaking; ``flick``: the dump rule's for a lever moved at once)."""
        if self.shakes_left <= 0:
            return tilt
        e = self.p.emptying
        if self._stroke == 0:
            if not tilted_out:
                return tilt
            self._stroke, self._stroke_s, self._stop_deg = 1, None, s.bucket_angle_deg
        if self._stroke == 1:  # flick back for shake_time
            if self._stroke_s is None:
                self._stroke_s = t_s
            if t_s - self._stroke_s < e.shake_time:
                return self._flick(t_s, e.tilt)
            self._stroke, self._stroke_s = -1, t_s
        # flick into the stop again, where the edge may go; back at the stop, the next
        back = s.bucket_angle_deg <= self._stop_deg + AT_STOP_DEG
        timed_out = self._stroke_s is not None and t_s - self._stroke_s > SHAKE_STROKE_S
        if flick == 0.0 or back or timed_out:
            self.shakes_left -= 1
            self._stroke = 1 if self.shakes_left > 0 else 0
            if not self._stroke:  # the stream is judged afresh (a roll back paused it)
                self._seen.clear()
            self._stroke_s, self._stop_deg = None, min(self._stop_deg, s.bucket_angle_deg)
            if self._stroke:
                self._stroke_s = t_s
                return self._flick(t_s, e.tilt)
            return tilt
        return self._flick(t_s, flick)

    def _flick(self, t_s: float, tilt: float) -> float:
        """A shake is a practised flick of the wrist, not a response to what is seen:
        the hand puts the tilt lever there at once, in either style (no reaction time
        before the reversal, no dwell, no lever rate)."""
        hand = self.op.hands["tilt"]
        if hand.position != tilt:
            hand.force(t_s, tilt)
        return tilt

    def act(self, t_s: float, s: MachineState, dt: float) -> tuple[Controls, str | None]:
        op = self.op
        e = self.p.emptying
        k = self.p.knowledge
        # held where it stopped, at the line or within approach.arrival_window short of
        # it (it counted as arrived there): creeping on to the line in gear at idle let
        # the engine run down to 690 rpm, which had to rev up again before the dump
        # (emptying 5.6 s at a = 4.81, b = 7.45)
        throttle, brake, direction = self.skills.engine_throttle(), 1.0, 0
        lift = e.lift if s.bucket_height_m < k.max_bucket_height else 0.0
        # tilt forward while the bucket's cutting edge stays above the side board, also
        # for the stroke the hand needs to let go of the lever (the dump rate is known):
        # a rough stroke's dwell (a lever held longer stops at once); a smooth hand
        # centring the lever from where it is (p / rate at a falling speed: 0.5 p^2 /
        # rate), so that it feathers the last degrees instead of stopping a stroke short
        edge_floor = op.workplace.receiver_height + e.edge_clearance
        if self.skills.rough:  # a stroke begun lasts the dwell; one held that long, not
            hand = op.hands["tilt"]
            held = hand.position < 0.0 and hand.held_for(t_s) >= self.skills.stroke_time()
            ahead = (FEATHER_S if held else self.skills.stroke_time()) * k.dump_rate
        else:
            p = min(0.0, op.hands["tilt"].position)  # dumping; a roll back carries none
            ahead = (0.5 * p * p * self.skills.stroke_time() + FEATHER_S) * k.dump_rate
        tilt = -e.tilt if op.edge_height(s, -ahead) > edge_floor else 0.0
        flick = -e.tilt if op.edge_height(s, -FEATHER_S * k.dump_rate) > edge_floor else 0.0
        # tilted out: past half the dump angle and tilting no further (the edge's rule or
        # the stop); emptied: below empty_fraction, or tilted out and the stream stopped
        tipped = s.bucket_angle_deg < 0.5 * k.dump_angle
        tilted_out = tipped and (tilt == 0.0 or op.end_stops.tilt.released)
        payload = s.bucket_payload_kg
        below = payload <= e.empty_fraction * op.rated
        stream = self._stream(t_s, payload)
        stopped = tilted_out and stream is not None and stream < e.stream_end * op.rated
        shaking = self.shakes_left > 0 or self._stroke != 0
        clinging = payload > e.carry_fraction * op.rated
        if stopped and clinging and not shaking and self.extra_left > 0:
            self.extra_left -= 1  # it will not come out: shake it once more
            self.shakes_left = 1
            self._seen.clear()
            stopped = False
        if not self.skills.engine_ready(s):  # rev up first, then lift and dump
            lift, tilt = 0.0, 0.0
        else:
            # the shakes once the stream thins (the loose material keeps falling first)
            thinning = payload <= e.shake_fraction * op.rated
            tilt = self._shake(t_s, s, tilt, flick, (tilted_out and thinning) or below)
        c = Controls(
            throttle=throttle,
            brake=brake,
            direction=direction,
            lift=lift,
            tilt=tilt,
        )
        if (below or stopped) and self.shakes_left <= 0 and self._stroke == 0:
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
