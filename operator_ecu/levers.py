"""The operator's hands and feet: how a commanded lever position becomes a lever position.

The phases (:mod:`operator_ecu.legs`) decide, at every 20 ms decision step, where each
lever and pedal *should* be. A human does not move a lever at 50 Hz: :class:`Hand` sits
between that decision and the controls sent to the machine, one per lever or pedal.

- **No reversal within the reaction time** (both styles): a lever last pushed one way is
  not pushed the other way until ``reversal_time`` (the reaction time) has passed since;
  meanwhile it is held centred. An operator notices an overshoot only a reaction time
  after it happened.
- **Rough style** (the paper's on/off levers): every lever position, once taken, is held
  for at least ``dwell`` (about the reaction time) before the next change; together with
  the on/off hysteresis of the servos (:mod:`operator_ecu.skills`: engage outside the dead
  band, release only when the error is nearly gone) the levers move in deliberate strokes,
  not chatter.
- **Smooth style**: the lever follows the command at a limited rate (``rate``, full
  travel per second), the response of a hand moving a lever proportionally.

:class:`Hands` holds one :class:`Hand` per lever and pedal.
:meth:`Hand.force` puts a lever somewhere at once (the operator's hold when the machine
state is missing or the engine died: brakes on, levers centred); the rules above count
from there. Time is passed in; no clock, no randomness.

:func:`reversals` and :func:`quick_changes` measure a lever's time series (tests, bench).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

from dbc.vectors import Controls

#: The levers and pedals the operator moves by hand (one :class:`Hand` each).
HANDS = ("throttle", "brake", "steering", "lift", "tilt")


def _sign(v: float) -> int:
    return (v > 0.0) - (v < 0.0)


class Hand:
    """One lever or pedal as the operator moves it (see the module docstring).

    ``dwell``: least time (s) a position is held (rough style; 0 = no dwell).
    ``reversal_time``: least time (s) between pushing a lever one way and the other.
    ``rate``: largest lever speed (full travel per second; None = a step, rough style).
    """

    __slots__ = (
        "_dir",
        "_t_changed",
        "_t_last",
        "_t_pushed",
        "dwell",
        "position",
        "rate",
        "reversal_time",
    )

    def __init__(self, dwell: float, reversal_time: float, rate: float | None = None) -> None:
        self.dwell = dwell
        self.reversal_time = reversal_time
        self.rate = rate
        self.position = 0.0
        self._dir = 0  # direction the lever was last pushed
        self._t_pushed = -float("inf")  # when it was last pushed (non-centred)
        self._t_changed = -float("inf")  # when its position last changed
        self._t_last: float | None = None

    @property
    def direction(self) -> int:
        """Sign of the present lever position (-1, 0, +1)."""
        return _sign(self.position)

    def held_for(self, t_s: float) -> float:
        """How long (s) the lever has been where it is at ``t_s``."""
        return t_s - self._t_changed

    def force(self, t_s: float, position: float) -> float:
        """Put the lever at ``position`` now, whatever the rules say."""
        if position != self.position:
            self._t_changed = t_s
        self.position = position
        self._note(t_s)
        return position

    def apply(self, t_s: float, command: float) -> float:
        """The lever position at ``t_s`` for the commanded ``command``."""
        dt = 0.0 if self._t_last is None else max(0.0, t_s - self._t_last)
        target = command
        d = _sign(target)
        if d != 0 and d == -self._dir and t_s - self._t_pushed < self.reversal_time - 1e-9:
            target = 0.0  # not across yet: centred until a reaction time has passed
        if self.rate is None:
            if target != self.position and t_s - self._t_changed >= self.dwell - 1e-9:
                self.position = target
                self._t_changed = t_s
        else:
            step = self.rate * dt
            delta = target - self.position
            new = target if abs(delta) <= step else self.position + (step if delta > 0 else -step)
            if new != self.position:
                self.position = new
                self._t_changed = t_s
        self._note(t_s)
        return self.position

    def _note(self, t_s: float) -> None:
        self._t_last = t_s
        d = _sign(self.position)
        if d != 0:
            self._dir = d
            self._t_pushed = t_s


class Hands:
    """The operator's two hands and feet: one :class:`Hand` per lever or pedal of
    :data:`HANDS`, all with the same ``dwell``, ``reversal_time`` and ``rate``."""

    def __init__(self, dwell: float, reversal_time: float, rate: float | None = None) -> None:
        self._hands = {name: Hand(dwell, reversal_time, rate) for name in HANDS}

    def __getitem__(self, name: str) -> Hand:
        return self._hands[name]

    def move(self, t_s: float, c: Controls) -> Controls:
        """The controls as the hands and feet give them (dwell, reversal, rate)."""
        h = self._hands
        return Controls(
            throttle=h["throttle"].apply(t_s, c.throttle),
            brake=h["brake"].apply(t_s, c.brake),
            steering=h["steering"].apply(t_s, c.steering),
            direction=c.direction,
            gear_request=c.gear_request,
            kickdown=c.kickdown,
            lift=h["lift"].apply(t_s, c.lift),
            tilt=h["tilt"].apply(t_s, c.tilt),
        )

    def force(self, t_s: float, c: Controls) -> Controls:
        """Put every lever and pedal where ``c`` says at once (the operator's hold)."""
        for name in HANDS:
            self._hands[name].force(t_s, float(getattr(c, name)))
        return c


def reversals(t_s: Sequence[float], values: Sequence[float], within: float) -> int:
    """How often a lever was pushed one way less than ``within`` s after the other way.

    The gap is from the last sample pushed one way to the first pushed the other way
    (centred samples between count as part of the gap).
    """
    n = 0
    last_dir = 0
    last_t = -float("inf")
    for t, v in zip(t_s, values, strict=True):
        d = _sign(v)
        if d == 0:
            continue
        if last_dir != 0 and d != last_dir and t - last_t < within - 1e-9:
            n += 1
        last_dir, last_t = d, t
    return n


def quick_changes(t_s: Sequence[float], values: Sequence[float], within: float) -> int:
    """How many position changes followed the previous change in less than ``within`` s."""
    changes = [t_s[i] for i in range(1, len(values)) if values[i] != values[i - 1]]
    return sum(1 for a, b in itertools.pairwise(changes) if b - a < within - 1e-9)
