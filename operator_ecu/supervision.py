"""The operator's supervision of its own progress: it never pushes on for ever.

Checked every step on what the operator sees and on what it commanded the step before,
in this order (the first that holds is the event; :data:`~operator_ecu.transitions.GIVING_UP`
takes every phase of the cycle to ``NO_PROGRESS`` on it, where the operator holds the
machine, neutral and braked, for good, and reports the matching trouble code):

- ``COLLISION``: the machine reports a collision (VEHICLE_MOTION.Collision: the receiver,
  or the machine's body in the pile). A driver who hits the truck stops.
- ``PUSHING_AT_STANDSTILL``: for ``supervision.push_time`` the operator commanded at least
  ``supervision.push_throttle`` in gear with the brake released, and the machine stood
  (``|speed|`` below ``supervision.push_speed``): it is stuck or against an obstacle.
  Not in bucket filling, where pushing at a crawl into the pile is the job (the filling
  has its own limits).
- ``NO_PROGRESS``: no phase change for ``session.stall_time``.

Pure: time and states are passed in.
"""

from __future__ import annotations

from dbc.diagnostics import Dtc
from dbc.vectors import Controls, MachineState
from operator_ecu.params import OperatorParams
from operator_ecu.phases import Phase
from operator_ecu.transitions import COLLISION, NO_PROGRESS, PUSHING_AT_STANDSTILL

#: The trouble code the operator reports, once it gave up, for each event.
DTC_OF: dict[str, Dtc] = {
    COLLISION: Dtc.OPERATOR_COLLISION_STOP,
    PUSHING_AT_STANDSTILL: Dtc.OPERATOR_PUSHING,
    NO_PROGRESS: Dtc.OPERATOR_NO_PROGRESS,
}

#: Where pushing at standstill is the work, not a fault.
_PUSHING_IS_WORK = frozenset({Phase.P1_BUCKET_FILLING})

#: A brake pedal from this share on holds the machine: full throttle against it is not a push
#: (the rough operator's emptying, the hydraulics at full speed with the brake on).
_BRAKE_HELD = 0.05


class Supervision:
    """Decides when the operator gives up (module doc)."""

    def __init__(self, p: OperatorParams) -> None:
        self.push_time = p.supervision.push_time
        self.push_throttle = p.supervision.push_throttle
        self.push_speed = p.supervision.push_speed
        self.stall_time = p.session.stall_time
        self._push_since: float | None = None
        #: the event the operator gave up on, None while it has not
        self.event: str | None = None

    @property
    def dtc(self) -> Dtc | None:
        """The trouble code to report (once given up), else None."""
        return None if self.event is None else DTC_OF[self.event]

    def check(
        self,
        t_s: float,
        seen: MachineState,
        phase: Phase,
        entered_s: float,
        commanded: Controls | None,
    ) -> str | None:
        """The event to give up on at ``t_s`` (``phase`` entered at ``entered_s``;
        ``commanded``: the controls of the step before, None at the first), else None."""
        if seen.collision != "NONE":
            return self._give_up(COLLISION)
        pushing = (
            commanded is not None
            and phase not in _PUSHING_IS_WORK
            and commanded.direction != 0
            and commanded.throttle >= self.push_throttle
            and commanded.brake < _BRAKE_HELD
            and abs(seen.speed_mps) < self.push_speed
        )
        if not pushing:
            self._push_since = None
        elif self._push_since is None:
            self._push_since = t_s
        elif t_s - self._push_since >= self.push_time:
            return self._give_up(PUSHING_AT_STANDSTILL)
        if t_s - entered_s > self.stall_time:
            return self._give_up(NO_PROGRESS)
        return None

    def _give_up(self, event: str) -> str:
        self.event = event
        return event
