"""The operator lets go of a lever whose function has stopped moving.

A lift or tilt lever held while the bucket no longer moves (at an end stop, or against
the relief valve) only puts the pump at its relief pressure: real operators feel and see
that and release the lever. :class:`LeverRelease` watches what the operator perceives of
one function (bucket height for lift, bucket angle for tilt) while a lever is held in one
direction: when it has moved less than ``min_motion`` within ``hold_time``, the lever is
released, and stays released until the commanded direction changes (or the lever is
centred, or the phase changes: :meth:`reset`), or, where the caller asks for it
(``retry_after``: bucket filling, where the stall is the pile, not an end stop), until it
has been released that long: then the operator tries again ("pumping" the lever). Known
end positions (the spec sheet's maximum height, full roll back, full dump) release at once
and are not retried.

:class:`EndStops` holds the lift's and the tilt's. Time is passed in; no clock, no
randomness.
"""

from __future__ import annotations

import math

from dbc.vectors import Controls, MachineState
from operator_ecu.params import OperatorParams


class LeverRelease:
    """One lever's end-stop release (see the module docstring)."""

    __slots__ = ("_dir", "_p_ref", "_released", "_t_ref", "hold_time", "min_motion")

    def __init__(self, min_motion: float, hold_time: float) -> None:
        self.min_motion = min_motion
        self.hold_time = hold_time
        self._dir = 0
        self._t_ref = 0.0
        self._p_ref = 0.0
        self._released = False

    def reset(self) -> None:
        self._dir = 0
        self._released = False

    @property
    def released(self) -> bool:
        return self._released

    def apply(
        self,
        t_s: float,
        command: float,
        position: float,
        low_end: float = -math.inf,
        high_end: float = math.inf,
        retry_after: float = math.inf,
        lever: float | None = None,
    ) -> float:
        """The lever to give for ``command`` when the function is at ``position``.

        ``low_end``/``high_end``: end positions known to the operator; a lever pushing
        towards an end already reached is released at once. ``retry_after``: a lever
        released because its function stalled is held again after that long.
        ``lever``: where the hand has the lever now (None: where it was commanded); a
        function is judged stalled only while the lever really pushes it, not while the
        hand has yet to move it (a reversal waits a reaction time, a rough stroke its
        dwell).
        """
        direction = (command > 0.0) - (command < 0.0)
        if direction != self._dir:
            self._dir = direction
            self._released = False
            self._t_ref, self._p_ref = t_s, position
        if direction == 0:
            return command
        at_end = (direction > 0 and position >= high_end) or (direction < 0 and position <= low_end)
        if at_end:
            self._released = True
        if self._released:
            if at_end or t_s - self._t_ref < retry_after:
                return 0.0
            self._released = False  # try again
            self._t_ref, self._p_ref = t_s, position
            return command
        pushed = lever is None or (lever > 0.0) - (lever < 0.0) == direction
        if not pushed or abs(position - self._p_ref) >= self.min_motion:
            self._t_ref, self._p_ref = t_s, position
        elif t_s - self._t_ref >= self.hold_time:
            self._released = True
            self._t_ref = t_s  # released since
            return 0.0
        return command


class EndStops:
    """The lift and the tilt lever's :class:`LeverRelease`, with the end positions the
    operator knows (maximum height; full dump and full roll back)."""

    __slots__ = ("dump_angle", "lift", "max_height", "rollback_angle", "tilt")

    def __init__(self, p: OperatorParams) -> None:
        es, k = p.end_stops, p.knowledge
        self.lift = LeverRelease(es.lift_motion, es.hold_time)
        self.tilt = LeverRelease(es.tilt_motion, es.hold_time)
        self.max_height = k.max_bucket_height
        self.dump_angle = k.dump_angle
        self.rollback_angle = k.rollback_angle

    def reset(self) -> None:
        self.lift.reset()
        self.tilt.reset()

    def apply(
        self,
        t_s: float,
        c: Controls,
        s: MachineState,
        retry_after: float,
        levers: tuple[float, float] | None = None,
    ) -> Controls:
        """``c`` with the lift and tilt levers released where their function has stopped;
        ``levers``: where the hands have the lift and tilt levers now (see
        :meth:`LeverRelease.apply`)."""
        lift_now, tilt_now = (None, None) if levers is None else levers
        lift = self.lift.apply(
            t_s,
            c.lift,
            s.bucket_height_m,
            high_end=self.max_height,
            retry_after=retry_after,
            lever=lift_now,
        )
        tilt = self.tilt.apply(
            t_s,
            c.tilt,
            s.bucket_angle_deg,
            low_end=self.dump_angle,
            high_end=self.rollback_angle,
            retry_after=retry_after,
            lever=tilt_now,
        )
        if lift == c.lift and tilt == c.tilt:
            return c
        return Controls(
            throttle=c.throttle,
            brake=c.brake,
            steering=c.steering,
            direction=c.direction,
            gear_request=c.gear_request,
            kickdown=c.kickdown,
            lift=lift,
            tilt=tilt,
        )
